"""Audit of an MCAP recording: the chain of a task, readable by a person, and the file's integrity.

The file is read record by record (``mcap.stream_reader``) with CRC validation, so a truncated
file (a recorder killed mid-chunk) still yields everything up to its last complete chunk and is
reported as truncated, and a modified one is reported as corrupt.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TypeVar

import numpy as np
from mcap import records as R
from mcap.stream_reader import CRCValidationError, StreamReader
from zstandard import ZstdError

from scancell.cell.motion.trajectory import Trajectory
from scancell.schemas.errors import PlanError
from scancell.schemas.messages import (
    JointState,
    JointTrajectory,
    Message,
    ParetoFront,
    PlanRequest,
    PointCloud,
    RobotStatus,
    SelectionAck,
    SelectionRefusal,
    for_key,
)
from scancell.schemas.results import PlanResult
from scancell.schemas.signing import Check, Role, TrustStore

M = TypeVar("M", bound=Message)
# what ran equals what was chosen: every joint state within this of the trajectory at its stamped time
# (a simulated arm replays the spline to 1e-9; the EC66 behind its protocol follows it to ~1e-6 at 1 ms,
# benchmarks/bench_ec66.py; 1e-4 rad is 0.08 mm at the scanner 0.8 m out)
EXECUTED_TOL_RAD = 1e-4
SIGNED = (PlanResult, ParetoFront, SelectionAck, JointTrajectory, SelectionRefusal)   # the planner signs these


@dataclass
class Recording:
    messages: list = field(default_factory=list)       # (topic, log_ns, data: bytes)
    attachments: list = field(default_factory=list)    # (name, media_type, size)
    metadata: dict = field(default_factory=dict)
    complete: bool = False
    error: str | None = None
    corrupt: bool = False                              # a CRC check failed
    malformed: dict = field(default_factory=dict)      # topic -> count of messages that do not parse
    cell_yaml: bytes | None = None                     # the recorded cell description (its trust section)
    trust: TrustStore = field(default_factory=TrustStore)
    flagged: list = field(default_factory=list)        # records whose signature is not the planner's
    verdicts: dict = field(default_factory=dict)       # verdict -> count over the signed kinds

    def _kind(self, topic: str):
        cache = self.__dict__.setdefault("_kinds", {})
        if topic not in cache:
            cache[topic] = for_key(_relative(topic))
        return cache[topic]

    def has(self, cls: type[Message]) -> bool:
        """Whether any message of that type was recorded (not parsed)."""
        return any(self._kind(topic) is cls for topic, _, _ in self.messages)

    def of(self, cls: type[M]) -> list[tuple[int, M]]:
        """(log time, message) of every recorded message of that type that parses and validates, and,
        for the kinds the planner signs, whose signature is valid when the cell has keys; the others
        are counted in ``malformed`` or listed in ``flagged``."""
        signed = cls in SIGNED
        cache = self.__dict__.setdefault("_of", {})
        if cls in cache:
            return cache[cls]
        out = []
        for topic, t, data in self.messages:
            if self._kind(topic) is not cls:
                continue
            try:
                if signed:
                    msg, check = cls.from_wire_signed(data, self.trust, Role.PLANNER)
                else:
                    msg, check = cls.from_wire(data), None
            except (PlanError, TypeError, KeyError, ValueError):
                self.malformed[topic] = self.malformed.get(topic, 0) + 1
                continue
            if check is not None:
                self.verdicts[check.verdict.value] = self.verdicts.get(check.verdict.value, 0) + 1
                if self.trust.enabled and not check.ok:
                    self.flagged.append({"topic": topic, "log_ns": t, "task_id": getattr(msg, "task_id", None),
                                         **check.to_dict()})
                    continue
            out.append((t, msg))
        cache[cls] = out
        return out


def _relative(topic: str) -> str:
    """A recorded topic relative to its cell's root (``scancell/{cell_id}/``)."""
    parts = topic.split("/", 2)
    return parts[2] if len(parts) == 3 else topic


def read(path: str | Path) -> Recording:
    rec = Recording()
    channels: dict[int, str] = {}
    try:
        with open(path, "rb") as f:
            for r in StreamReader(f, validate_crcs=True).records:
                if isinstance(r, R.Channel):
                    channels[r.id] = r.topic
                elif isinstance(r, R.Message):
                    rec.messages.append((channels.get(r.channel_id, "?"), r.log_time, r.data))
                elif isinstance(r, R.Attachment):
                    rec.attachments.append((r.name, r.media_type, len(r.data)))
                    if r.name == "cell.yaml":
                        rec.cell_yaml = bytes(r.data)
                elif isinstance(r, R.Metadata):
                    rec.metadata[r.name] = dict(r.metadata)
                elif isinstance(r, R.Footer):
                    rec.complete = True
    except (CRCValidationError, ZstdError) as exc:     # a record whose bytes changed: CRC or compression
        rec.error, rec.corrupt = f"{type(exc).__name__}: {exc}", True
    except Exception as exc:  # noqa: BLE001 - every reader failure is a finding about the file
        rec.error = f"{type(exc).__name__}: {exc}"
    return rec


def integrity(rec: Recording) -> str:
    if rec.corrupt:
        return f"CORRUPT: a CRC check failed ({rec.error}); {len(rec.messages)} messages read before it"
    if rec.error or not rec.complete:
        why = rec.error or "no footer"
        return (f"TRUNCATED ({why}): recovered {len(rec.messages)} messages up to the last complete chunk")
    return f"OK: complete, CRCs valid, {len(rec.messages)} messages"


def recorded_trust(rec: Recording) -> TrustStore:
    """The trust section of the cell description in the recording (open if there is none)."""
    import yaml

    try:
        doc = yaml.safe_load(rec.cell_yaml) if rec.cell_yaml else None
        return TrustStore.of(doc.get("trust") if isinstance(doc, dict) else None)
    except (yaml.YAMLError, ValueError, TypeError):
        return TrustStore()


def _selector(traj: JointTrajectory, trust: TrustStore, acked: str | None) -> dict:
    """Who the trajectory says selected it (else who the ack names), and whether that is proven
    (the operator's signature)."""
    sel = traj.selection or {}
    who = sel.get("operator", acked)
    if not trust.enabled:
        return {"operator": who, "proof": "open cell: not verified"}
    if "signature" not in sel:
        auto = isinstance(who, str) and who.startswith("auto:")
        if not auto:
            return {"operator": who, "proof": "UNSIGNED selection"}
        task = sel.get("task")
        check = trust.verify(task, Role.CONTROLLER) if isinstance(task, dict) else None
        if check is not None and check.ok:
            return {"operator": who, "proof": "auto-selection asked for by the controller-signed task"}
        return {"operator": who, "proof": "auto-selection WITHOUT a controller-signed task" +
                (f" ({check.verdict.value.upper()}: {check.detail})" if check is not None else "")}
    op: Check = trust.verify(sel, Role.OPERATOR)
    return {"operator": op.signer if op.ok else who,
            "proof": "operator signature valid" if op.ok else f"{op.verdict.value.upper()}: {op.detail}"}


def _sender(task: dict, trust: TrustStore) -> dict:
    """Whether the recorded task carries the cell controller's signature."""
    if not trust.enabled:
        return {"verdict": "open cell: not verified"}
    check = trust.verify(task, Role.CONTROLLER)
    return {"verdict": check.verdict.value, "key_id": check.key_id, "detail": check.detail}


def stops(rec: Recording) -> list[dict]:
    """Every stop the recorder saw, at its arrival, with the verdict on its sender (the recorder's
    note on ``recorder/stops``): obeyed by the robot whether signed or not."""
    import json

    out = []
    for topic, _, data in rec.messages:
        if topic.endswith("/recorder/stops"):
            try:
                note = json.loads(data)
            except ValueError:
                continue
            if isinstance(note, dict):
                out.append(note)
    return out


def task_chain(rec: Recording, task_id: str | None = None) -> dict:
    """Request -> front -> selection -> trajectory -> execution -> cloud, for one task."""
    requests = [m for _, m in rec.of(PlanRequest)]
    if task_id is None and requests:
        task_id = requests[-1].task_id
    pick = [r for r in requests if r.task_id == task_id]
    out: dict = {"task_id": task_id, "request": None}
    if pick:
        r = pick[-1]
        out["request"] = {"operator": r.operator, "received_ns": r.received_ns, "source": r.source,
                          "kind": next(iter(r.task.get("waypoints", {"?": 0}))), "digest": r.digest,
                          "signed_by": _sender(r.task, rec.trust)}
    results = [m for _, m in rec.of(PlanResult) if m.task_id == task_id]
    result = results[-1] if results else None
    fronts = [m for _, m in rec.of(ParetoFront) if m.task_id == task_id]
    if fronts:
        f = fronts[-1]
        c = f.candidates[f.recommended]
        out["front"] = {"candidates": len(f.candidates), "recommended": f.recommended,
                        "recommended_objectives": [c.time_s, c.jerk_deg_s3, c.energy_j]}
    out["refused_selections"] = [
        {"code": m.code, "message": m.message, "stamp_ns": m.stamp_ns, "claimed_operator": m.request.get("operator"),
         "key_id": (m.signature_seen or {}).get("key_id"), "signature": (m.signature_seen or {}).get("verdict")}
        for _, m in rec.of(SelectionRefusal) if m.task_id == task_id]
    out["stops"] = stops(rec)
    sels = [(t, m) for t, m in rec.of(SelectionAck) if m.task_id == task_id]
    out["selections"] = [{"operator": m.operator, "candidate": m.candidate, "trajectory_id": m.trajectory_id,
                          "stamp_ns": m.stamp_ns or t, "robot_alive": m.robot_alive} for t, m in sels]
    if sels:
        t, s = sels[-1]
        out["selection"] = {"operator": s.operator, "candidate": s.candidate, "trajectory_id": s.trajectory_id,
                            "stamp_ns": s.stamp_ns or t, "robot_alive": s.robot_alive}
        tid = s.trajectory_id
        trajs = [m for _, m in rec.of(JointTrajectory) if m.trajectory_id == tid]
        if trajs:
            out["selection"]["selected_by"] = _selector(trajs[-1], rec.trust, s.operator)
        if trajs and result is not None:
            sent = Trajectory.from_message(trajs[-1])
            cand = result.candidates[s.candidate]
            chosen = Trajectory.through(result.via_points, cand.durations_s)
            same_shape = sent.control_points.shape == chosen.control_points.shape
            diff = float(np.abs(sent.control_points - chosen.control_points).max()) if same_shape else float("inf")
            out["trajectory"] = {"trajectory_id": tid, "duration_s": sent.duration_s,
                                 "equals_selected_candidate": bool(same_shape and diff < 1e-9), "max_difference": diff}
            states = [m for _, m in rec.of(JointState) if m.trajectory_id == tid and m.trajectory_time_s is not None]
            if states:
                tt = np.array([m.trajectory_time_s for m in states])
                q = np.array([m.position for m in states])
                dev = float(np.abs(q - sent.evaluate(tt)).max())
                out["execution"] = {"joint_states": len(states), "max_deviation_rad": dev,
                                    "tolerance_rad": EXECUTED_TOL_RAD, "executed_equals_selected": dev < EXECUTED_TOL_RAD,
                                    "span_s": [float(tt.min()), float(tt.max())],
                                    "max_gap_s": float(np.diff(np.sort(tt)).max(initial=0.0))}
        status = [m for _, m in rec.of(RobotStatus) if m.trajectory_id == tid]
        final = status[-1].state.value if status else None
        out["robot"] = {"final_state": final, "complete": final == "done",
                        "faults": [m.reason for m in status if m.state.value == "fault"]}
    clouds = [m for _, m in rec.of(PointCloud) if m.task_id == task_id]
    if clouds:
        out["scan_quality"] = clouds[-1].quality
    return out


def authenticity(rec: Recording) -> dict:
    """Signature verdicts over every signed record (results, fronts, acks, trajectories)."""
    for cls in SIGNED:
        rec.of(cls)
    return {"trust": "cell keys" if rec.trust.enabled else "open cell (no keys): nothing verified",
            "ok": not rec.flagged, "verdicts": dict(rec.verdicts), "flagged": list(rec.flagged)}


def report(path: str | Path, task_id: str | None = None, trust: TrustStore | None = None) -> tuple[str, dict]:
    """The person's report and the machine-readable chain; ``trust`` (default: the recorded cell's
    keys) verifies the signatures."""
    rec = read(path)
    rec.trust = trust if trust is not None else recorded_trust(rec)
    chain = task_chain(rec, task_id)
    chain["authenticity"] = auth = authenticity(rec)
    lines = [f"MCAP {path}", f"  integrity: {integrity(rec)}"]
    meta = rec.metadata.get("scancell", {})
    lines.append(f"  recorded by scancell {meta.get('version', '?')} for cell {meta.get('cell_id', '?')}; "
                 f"attachments: {', '.join(a[0] for a in rec.attachments) or 'none'}")
    lines.append(f"task {_p(chain['task_id'])}")
    r = chain.get("request")
    if r:
        sb = r["signed_by"]
        proof = {"valid": "signed by the cell controller"}.get(sb["verdict"], f"{sb['verdict'].upper()}: "
                                                                         f"{sb.get('detail') or 'not verified'}")
        lines.append(f"  request: {_p(r['kind'])} task from {_p(r['operator'] or 'unnamed sender')} ({_p(proof)}) at "
                     f"{_t(r['received_ns'])} (digest {_p(r['digest'][:12])})")
    else:
        lines.append("  request: not in the recording")
    f = chain.get("front")
    if f:
        o = f["recommended_objectives"]
        lines.append(f"  Pareto front: {f['candidates']} candidates; recommended {f['recommended']} "
                     f"(T {o[0]:.2f} s, jerk {o[1]:.1f} deg/s³, energy {o[2]:.1f} J)")
    by = auth["verdicts"]
    lines.append(f"  signatures ({auth['trust']}): " + (", ".join(f"{n} {v}" for v, n in sorted(by.items())) or "none"))
    for f_ in auth["flagged"][:20]:
        lines.append(f"  {f_['verdict'].upper()}: {_p(f_['topic'])} at {_t(f_['log_ns'])}: {_p(f_['detail'])} "
                     "(left out of the chain)")
    s = chain.get("selection")
    if s:
        by_ = s.get("selected_by") or {}
        lines.append(f"  selection: candidate {s['candidate']} by {_p(by_.get('operator', s['operator']))} "
                     f"({_p(by_.get('proof', 'no trajectory recorded'))}) at {_t(s['stamp_ns'])} -> "
                     f"trajectory {_p(s['trajectory_id'])}")
        if s.get("robot_alive") is False:
            lines.append("  WARNING: the selection was acknowledged while no robot was alive")
    else:
        lines.append("  selection: none recorded")
    for x in chain.get("refused_selections", [])[:20]:
        who = x["claimed_operator"] or "an unnamed sender"
        lines.append(f"  REFUSED selection by {_p(who)} (key {_p(x['key_id'] or 'none')}, signature "
                     f"{_p(x['signature'] or '?')}) at {_t(x['stamp_ns'])}: {_p(x['code'])}: {_p(x['message'][:200])}")
    if len(chain.get("selections", [])) > 1:
        lines.append(f"  WARNING: {len(chain['selections'])} selections recorded for this task: " + "; ".join(
            f"candidate {x['candidate']} by {_p(x['operator'])} -> {_p(x['trajectory_id'])}" for x in chain["selections"]))
    tr = chain.get("trajectory")
    if tr:
        lines.append(f"  trajectory sent: {tr['duration_s']:.2f} s; equals the selected candidate: "
                     f"{'yes' if tr['equals_selected_candidate'] else 'NO'} (max difference {tr['max_difference']:.2e})")
    ex = chain.get("execution")
    if ex:
        span = ex.get("span_s")
        cover = (f" at t = {span[0]:.2f}..{span[1]:.2f} s of {tr['duration_s']:.2f} s (largest gap "
                 f"{ex['max_gap_s']:.3f} s)" if span and tr else "")
        lines.append(f"  executed: {ex['joint_states']} joint states{cover}; executed equals selected: "
                     f"{'yes' if ex['executed_equals_selected'] else 'NO'} (max deviation {ex['max_deviation_rad']:.2e} rad, "
                     f"tolerance {ex.get('tolerance_rad', EXECUTED_TOL_RAD):.0e})")
    rb = chain.get("robot")
    if rb:
        lines.append(f"  robot: final state {rb['final_state']}; faults: {_p(rb['faults']) if rb['faults'] else 'none'}"
                     + ("" if rb["complete"] else "; INCOMPLETE: the run ended without 'done'"))
    for x in chain.get("stops", [])[:20]:
        v = x.get("verdict")
        who = f"signed by {x.get('key_id')}" if v == "valid" else f"{str(v).upper()} (claims {x.get('operator')!r})"
        lines.append(f"  stop at {_t(int(x.get('received_ns', 0)))} ({x.get('bytes')} bytes): {_p(who)}; obeyed")
    q = chain.get("scan_quality")
    if q:
        se = q.get("coverage_se")
        pm = f" ± {se * 100:.1f}" if isinstance(se, (int, float)) else ""
        lines.append(f"  scan quality: coverage {q['coverage']:.1%}{pm} (within {q['coverage_radius_m'] * 1e3:g} mm), "
                     f"accuracy RMS {q['accuracy_rms_m'] * 1e6:.0f} µm / p95 {q['accuracy_p95_m'] * 1e6:.0f} µm, "
                     f"{q.get('cloud_points', 0)} cloud points")
        insp = q.get("inspection")
        if isinstance(insp, dict) and insp.get("verdict"):
            defects = insp.get("defects") or []
            holes = [h for h in insp.get("holes") or [] if isinstance(h, dict) and h.get("status") != "ok"]
            what = "; ".join([*(f"{d.get('kind')} {abs(float(d.get('peak_deviation_m', 0.0))) * 1e3:.2f} mm on "
                                f"{_p(d.get('face_group'))}" for d in defects[:5]),
                              *(f"{_p(h.get('name'))} {_p(h.get('status'))}" for h in holes[:5])])
            lines.append(f"  inspection: {_p(str(insp['verdict']).upper())}, {len(defects)} defect(s)"
                         f"{': ' + what if what else ''}; {float(insp.get('inspected', 0.0)):.1%} of the region "
                         "inspected (the rest not inspected, not passed)"
                         + "".join(f"; {_p(x)}" for x in insp.get("findings", [])[:3]))
    invalid: dict = {}
    for topic, _, _ in rec.messages:
        if "/_invalid/" in topic:
            invalid[topic] = invalid.get(topic, 0) + 1
    if invalid:
        lines.append(f"  invalid messages the recorder kept apart (not part of the chain): {_p(invalid)}")
    if rec.malformed:
        lines.append(f"  malformed messages (not parsed): {_p(rec.malformed)}")
    chain["invalid"] = invalid
    chain["integrity"] = integrity(rec)
    chain["malformed"] = dict(rec.malformed)
    chain["messages"] = len(rec.messages)
    chain["topics"] = sorted({m[0] for m in rec.messages})
    return "\n".join(lines), chain


def _p(value) -> str:
    """Recorded text as one printable line: control characters escaped, so no recorded string can
    forge a line of the report."""
    text = value if isinstance(value, str) else repr(value)
    return "".join(ch if ch.isprintable() else ch.encode("unicode_escape").decode() for ch in text)


def _t(ns: int) -> str:
    import time

    return time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(ns / 1e9)) + f".{int(ns % 1e9 / 1e6):03d} UTC"
