"""What the console shows, kept from the cell's Zenoh traffic: every task with its live state, its
front and result, its selection (and refused ones), the robot, the scan quality and the cloud.

:class:`Board` is the state (no transport: it is fed decoded documents and tells its listeners
what changed); :class:`CellLink` is the Zenoh side: it subscribes to what the operator role may
read, asks the planner's late-joiner queryables for the current state when it starts and
whenever the link to the router comes back, checks the planner's signatures in a cell with keys,
and sends selections for a logged-in operator.
"""
from __future__ import annotations

import json
import threading
import time
from collections import OrderedDict, deque
from dataclasses import dataclass, field

import numpy as np
import zenoh

from scancell.schemas.errors import PlanError
from scancell.schemas.keys import CHANNELS, CellKeys
from scancell.schemas.messages import (
    JointState,
    ParetoFront,
    PlanProgress,
    PointCloud,
    RobotStatus,
    ScanQuality,
    SelectionAck,
    SelectionRefusal,
    Stage,
    StopRequest,
    for_key,
)
from scancell.schemas.results import PlanResult
from scancell.schemas.signing import Role, TrustStore
from scancell.schemas.transport.client import PlannerClient
from scancell.schemas.transport.session import the_cell_now, undeclare
from scancell.schemas.wire import plain

MAX_TASKS = 64                 # tasks kept (the oldest finished ones are dropped first)
MAX_CLOUD_POINTS = 20000       # the point view's cloud is down-sampled to at most this many points
STATUS_RATE_HZ = 5.0           # robot status shown at most this often while nothing changes state
KEEP_FULL_CLOUDS = 4           # tasks whose whole cloud is kept (for their scanned coverage map)
LINK_POLL_S = 0.5              # how often the link to the router is looked at
ARM_RATE_HZ = 10.0             # the live arm (joint states) is shown at most this often
MAX_EVENTS = 200               # events kept (the oldest acknowledged ones are dropped first)

PLANNING = {Stage.QUEUED: "queued", Stage.WAYPOINTS: "planning", Stage.OPTIMISE: "planning",
            Stage.VERIFY: "planning", Stage.PLANNED: "front_ready", Stage.DONE: "front_ready", Stage.FAILED: "failed",
            Stage.SELECTED: "selected", Stage.REFUSED: "refused", Stage.EXECUTING: "executing",
            Stage.EXECUTED: "executed", Stage.FAULT: "fault", Stage.SCANNED: "done"}
ORDER = ["queued", "planning", "front_ready", "selected", "executing", "executed", "done", "refused", "fault",
         "failed"]


@dataclass
class TaskView:
    """One task as the page sees it."""

    task_id: str
    state: str = "queued"
    stage: str | None = None
    updated_ns: int = 0
    elapsed_ms: float | None = None
    generation: int | None = None
    generations: int | None = None
    best: list | None = None
    via_points: int | None = None
    code: str | None = None
    message: str | None = None
    reason: dict | None = None
    candidate: int | None = None
    operator: str | None = None
    auto: bool | None = None
    trajectory_id: str | None = None
    progress: float | None = None
    quality: dict | None = None
    front: dict | None = None
    result: PlanResult | None = None
    ack: dict | None = None
    refusals: list = field(default_factory=list)
    cloud: np.ndarray | None = None          # (N, 3) down-sampled for the point view, world
    cloud_full: np.ndarray | None = None     # (M, 3) float32, the whole cloud (scanned coverage; newest few tasks)
    cloud_points: int | None = None
    deviation: np.ndarray | None = None      # (N,) m per point of ``cloud`` from the nominal part (NaN: not inspected)
    inspection: dict | None = None           # the verdict on the part (the quality report's inspection)

    def summary(self) -> dict:
        """The task card: its state and figures (no arrays)."""
        d = {k: getattr(self, k) for k in ("task_id", "state", "stage", "updated_ns", "elapsed_ms", "generation",
                                           "generations", "best", "via_points", "code", "message", "reason",
                                           "candidate", "operator", "auto", "trajectory_id", "progress", "quality")}
        d["refusals"] = list(self.refusals)
        d["has_front"] = self.front is not None or self.result is not None
        d["has_result"] = self.result is not None
        d["has_cloud"] = self.cloud is not None
        d["cloud_points"] = self.cloud_points
        d["verdict"] = (self.inspection or {}).get("verdict")
        if self.result is not None:
            d["candidates"], d["recommended"] = len(self.result.candidates), self.result.recommended
        elif self.front is not None:
            d["candidates"], d["recommended"] = len(self.front["candidates"]), self.front["recommended"]
        if self.front is not None:
            d["selection_mode"] = self.front.get("selection_mode")
        if self.ack is not None:
            d["ack"] = {k: self.ack.get(k) for k in ("candidate", "operator", "trajectory_id", "stamp_ns",
                                                     "robot_alive")}
        return plain(d)


@dataclass
class Event:
    """Something an operator must see and acknowledge: a fault, a refusal, a failed plan, the link lost."""

    id: int
    stamp_ns: int
    severity: str                    # "fault" (the arm or the cell stopped), "warning", "info"
    text: str
    task_id: str | None = None
    acked_by: str | None = None
    acked_ns: int | None = None

    def view(self) -> dict:
        return plain(self.__dict__)


class Board:
    """The tasks of one cell, thread-safe; listeners get ``{"type": ..., ...}`` events.

    ``arm_points``: joint positions (rad, (6,)) -> the arm's link origins in world ((K, 3) m), for the
    live arm (None: joint states are not shown)."""

    def __init__(self, cell_id: str, max_tasks: int = MAX_TASKS, arm_points=None):
        self.cell_id, self.max_tasks, self.arm_points = cell_id, max_tasks, arm_points
        self.tasks: OrderedDict[str, TaskView] = OrderedDict()
        self.robot: dict | None = None
        self.arm: dict | None = None
        self._arm_sent = 0.0
        self.events: deque[Event] = deque()
        self._event_ids = 0
        self._status_sent = 0.0
        self.lag_ms: deque = deque(maxlen=1000)     # a message's age when the board had it (stamped messages)
        self.alive: set[str] = set()
        self.link = {"zenoh": False, "routers": 0, "since_ns": time.time_ns()}
        self._link_was_up = False
        self.dropped = {"unsigned": 0, "invalid": 0}
        self.lock = threading.RLock()
        self.listeners: list = []

    # --- listeners --------------------------------------------------------------------------
    def subscribe(self, fn) -> None:
        with self.lock:
            self.listeners.append(fn)

    def unsubscribe(self, fn) -> None:
        with self.lock:
            if fn in self.listeners:
                self.listeners.remove(fn)

    def _emit(self, event: dict) -> None:
        for fn in list(self.listeners):
            try:
                fn(event)
            except Exception:  # noqa: BLE001 - a broken listener must not stop the board
                self.unsubscribe(fn)

    def _event(self, severity: str, text: str, task_id: str | None = None, stamp_ns: int | None = None) -> None:
        """Add an event (the lock is held) and tell the listeners."""
        self._event_ids += 1
        ev = Event(self._event_ids, int(stamp_ns or time.time_ns()), severity, text, task_id)
        self.events.append(ev)
        while len(self.events) > MAX_EVENTS:
            old = next((e for e in self.events if e.acked_by), self.events[0])
            self.events.remove(old)
        self._emit({"type": "event", "event": ev.view()})

    def ack_event(self, event_id: int, operator: str) -> Event | None:
        """Acknowledge an event for ``operator`` (the first acknowledgement stands); None: no such event."""
        with self.lock:
            ev = next((e for e in self.events if e.id == event_id), None)
            if ev is None:
                return None
            if ev.acked_by is None:
                ev.acked_by, ev.acked_ns = operator, time.time_ns()
                self._emit({"type": "event", "event": ev.view()})
            return ev

    def _task(self, task_id: str) -> TaskView:
        t = self.tasks.get(task_id)
        if t is None:
            t = self.tasks[task_id] = TaskView(task_id)
            while len(self.tasks) > self.max_tasks:
                done = [k for k, v in self.tasks.items() if v.state in ("done", "failed", "refused", "fault")]
                self.tasks.pop(done[0] if done else next(iter(self.tasks)))
        return t

    def _changed(self, t: TaskView, stamp_ns: int | None = None) -> None:
        """Tell the listeners; ``stamp_ns``: when the message that changed the task was stamped."""
        ev: dict = {"type": "task", "task": t.summary()}
        if stamp_ns is not None:
            ev["stamp_ns"] = int(stamp_ns)
            self.lag_ms.append((time.time_ns() - int(stamp_ns)) / 1e6)
        self._emit(ev)

    # --- what the cell says -----------------------------------------------------------------
    def on_progress(self, p: PlanProgress) -> None:
        with self.lock:
            t = self._task(p.task_id)
            if p.stamp_ns < t.updated_ns:          # an older step (a late-joiner reply after a live one)
                return
            before_stage = t.stage
            new = PLANNING.get(p.stage, "planning")
            if new == "front_ready" and t.state in ORDER[3:]:   # the planner's 'done' after the auto-selection
                new = t.state
            t.state, t.stage, t.updated_ns, t.elapsed_ms = new, p.stage.value, p.stamp_ns, p.elapsed_ms
            for k in ("generation", "generations", "best", "via_points", "candidate", "operator", "auto",
                      "trajectory_id", "progress", "quality", "code", "message", "reason"):
                v = getattr(p, k)
                if v is not None or k in ("generation", "generations"):
                    setattr(t, k, v)
            if p.stage is Stage.EXECUTED:
                t.progress = 1.0
            if p.stage in (Stage.FAILED, Stage.REFUSED, Stage.FAULT) and p.stage.value != before_stage:
                what = {Stage.FAILED: "planning failed", Stage.REFUSED: "the robot refused the trajectory",
                        Stage.FAULT: "the robot faulted while executing"}[p.stage]
                self._event("warning" if p.stage is Stage.FAILED else "fault",
                            f"{p.task_id}: {what}: {p.code or ''} {p.message or ''}".strip(), p.task_id, p.stamp_ns)
            self._changed(t, p.stamp_ns)

    def on_front(self, front: dict) -> None:
        with self.lock:
            t = self._task(front["task_id"])
            t.front = front
            if t.state in ("queued", "planning"):
                t.state = "front_ready"
            self._changed(t, front.get("stamp_ns"))

    def on_result(self, result: PlanResult) -> None:
        with self.lock:
            t = self._task(result.task_id)
            t.result = result
            if t.state in ("queued", "planning"):
                t.state = "front_ready"
            self._changed(t)

    def on_ack(self, ack: dict) -> None:
        with self.lock:
            t = self._task(ack["task_id"])
            t.ack = ack
            t.candidate, t.operator, t.trajectory_id = ack["candidate"], ack.get("operator"), ack["trajectory_id"]
            if t.state in ORDER[:3]:
                t.state = "selected"
            self._changed(t)              # (an ack is stamped before the selection's verification, not when sent)

    def on_refusal(self, r: dict) -> None:
        with self.lock:
            t = self._task(r["task_id"])
            req: dict = r["request"] if isinstance(r.get("request"), dict) else {}
            # who, by the key the planner saw (a refusal carries no signature, only what it found of it)
            sig: dict = r["signature_seen"] if isinstance(r.get("signature_seen"), dict) else \
                req["signature"] if isinstance(req.get("signature"), dict) else {}
            who = req.get("operator") or str(sig.get("key_id", "")).removeprefix("operator:") or None
            entry = {"stamp_ns": r["stamp_ns"], "code": r["code"], "message": r["message"], "operator": who,
                     "candidate": req.get("candidate"), "policy": req.get("policy")}
            if entry not in t.refusals:
                t.refusals.append(entry)
                del t.refusals[:-20]
                what = f"candidate {entry['candidate']}" if entry["candidate"] is not None else f"policy {entry['policy']}"
                self._event("warning", f"{t.task_id}: a selection of {what} by {who or 'an unnamed sender'} was "
                            f"refused: {entry['code']}: {entry['message']}", t.task_id, entry["stamp_ns"])
            self._changed(t)

    def on_status(self, st: RobotStatus) -> None:
        """The robot's status; while it runs, the page hears of it at most STATUS_RATE_HZ (and on
        every change of state)."""
        with self.lock:
            before = self.robot
            self.robot = plain(st.to_doc())
            if st.state.value == "fault" and (before is None or before.get("state") != "fault"
                                              or before.get("reason") != self.robot.get("reason")):
                reason = st.reason or {}
                self._event("fault", "robot fault" + (f" on trajectory {st.trajectory_id}" if st.trajectory_id else "")
                            + f": {reason.get('check', '')} {reason.get('message', '')}".rstrip(": "), None, st.stamp_ns)
            now = time.monotonic()
            if before is not None and before.get("state") == self.robot.get("state") and \
                    now - self._status_sent < 1.0 / STATUS_RATE_HZ:
                return
            self._status_sent = now
            for t in self.tasks.values():
                if st.trajectory_id and t.trajectory_id == st.trajectory_id and st.state.value == "executing" \
                        and t.state in ("selected", "executing"):
                        t.state, t.progress = "executing", st.progress
                        self._changed(t, st.stamp_ns)
        self._emit({"type": "robot", "robot": self.robot})

    def on_quality(self, q: ScanQuality) -> None:
        with self.lock:
            for t in self.tasks.values():
                if t.trajectory_id == q.trajectory_id or (q.task_id and t.task_id == q.task_id):
                    t.quality = {k: v for k, v in q.quality.items() if isinstance(v, (int, float, str, bool))}
                    t.inspection = inspection_view(q.quality.get("inspection"))
                    t.state = "done"
                    self._changed(t, q.stamp_ns)

    def on_cloud(self, msg: PointCloud, rng: np.random.Generator) -> None:
        full = cloud_points(msg).astype(np.float32)
        dev = msg.deviation_m()
        pts = full
        if len(pts) > MAX_CLOUD_POINTS:
            pick = np.sort(rng.choice(len(pts), MAX_CLOUD_POINTS, replace=False))
            pts, dev = pts[pick], None if dev is None else dev[pick]
        with self.lock:
            for t in self.tasks.values():
                if (msg.trajectory_id and t.trajectory_id == msg.trajectory_id) or \
                        (msg.task_id and t.task_id == msg.task_id):
                    t.cloud, t.cloud_full, t.cloud_points, t.deviation = pts, full, int(len(full)), dev
                    if msg.quality and msg.quality.get("inspection"):
                        t.inspection = inspection_view(msg.quality["inspection"])
                    if msg.quality:
                        t.quality = {**(t.quality or {}), **{k: v for k, v in msg.quality.items()
                                                            if isinstance(v, (int, float, str, bool))}}
                    self._changed(t)
            with_full = [t for t in self.tasks.values() if t.cloud_full is not None]
            for t in with_full[:-KEEP_FULL_CLOUDS]:
                t.cloud_full = None

    def on_joint_state(self, js: JointState) -> None:
        """The arm as it moves, for the live view: at most ARM_RATE_HZ, and the joint cursor's time."""
        if self.arm_points is None:
            return
        now = time.monotonic()
        if now - self._arm_sent < 1.0 / ARM_RATE_HZ:
            return
        self._arm_sent = now
        q = np.asarray(js.position, float)
        arm = plain({"stamp_ns": js.stamp_ns, "q": q, "trajectory_id": js.trajectory_id,
                     "t": js.trajectory_time_s, "points_W": np.round(np.asarray(self.arm_points(q)), 5)})
        with self.lock:
            self.arm = arm
        self._emit({"type": "arm", "arm": arm})

    def on_alive(self, component: str, up: bool) -> None:
        with self.lock:
            (self.alive.add if up else self.alive.discard)(component)
        self._emit({"type": "alive", "alive": sorted(self.alive)})

    def on_link(self, up: bool, routers: int) -> None:
        with self.lock:
            changed = up != self.link["zenoh"]
            if changed and self._link_was_up:        # lost or back after it was up once (not the first connect)
                self._event("info" if up else "fault", "the console's link to the cell's Zenoh router is back" if up
                            else "the console lost its link to the cell's Zenoh router (it reconnects by itself)")
            self._link_was_up |= up
            self.link = {"zenoh": up, "routers": routers,
                         "since_ns": time.time_ns() if changed else self.link["since_ns"]}
        if changed:
            self._emit({"type": "link", "link": dict(self.link)})

    # --- what the page asks -----------------------------------------------------------------
    def snapshot(self) -> dict:
        with self.lock:
            tasks = [t.summary() for t in reversed(self.tasks.values())]
            lag = sorted(self.lag_ms)
            return {"type": "snapshot", "cell_id": self.cell_id, "tasks": tasks, "robot": self.robot,
                    "arm": self.arm, "events": [e.view() for e in self.events],
                    "alive": sorted(self.alive), "link": dict(self.link), "dropped": dict(self.dropped),
                    "lag_ms": {"n": len(lag), "median": lag[len(lag) // 2] if lag else None,
                               "max": lag[-1] if lag else None}}

    def get(self, task_id: str) -> TaskView | None:
        with self.lock:
            return self.tasks.get(task_id)


def inspection_view(doc) -> dict | None:
    """What the page shows of the verdict on the part: verdict, share inspected, tolerance, findings,
    per face group its verdict, the defects and the holes measured (at most 50 each)."""
    if not isinstance(doc, dict):
        return None
    groups = [{k: g.get(k) for k in ("name", "verdict", "inspected", "defects", "out_of_tolerance", "tolerance_m")}
              for g in doc.get("groups") or [] if isinstance(g, dict)]
    defects = [{k: d.get(k) for k in ("kind", "center_W", "extent_m", "peak_deviation_m", "face_group", "area_m2")}
               for d in (doc.get("defects") or [])[:50] if isinstance(d, dict)]
    holes = [{k: h.get(k) for k in ("name", "face_group", "status", "position_error_m", "diameter_m",
                                    "measured_diameter_m")} for h in (doc.get("holes") or [])[:50] if isinstance(h, dict)]
    reg = doc.get("registration")
    reg = reg if isinstance(reg, dict) else {}
    return {"verdict": doc.get("verdict"), "inspected": doc.get("inspected"), "tolerance_m": doc.get("tolerance_m"),
            "findings": [str(f) for f in doc.get("findings") or []], "groups": groups, "defects": defects,
            "holes": holes,
            "registration": {k: reg.get(k) for k in ("fitness", "rmse_m", "ok")}}


def cloud_points(msg: PointCloud) -> np.ndarray:
    """(N, 3) float points of the contract's PointCloud (x, y, z float32 at offsets 0, 4, 8)."""
    return msg.points_W()


class CellLink:
    """The console's Zenoh side for one cell (the operator role's reads, and its selections)."""

    SUBSCRIBE = tuple(c.selector for c in CHANNELS if c.screen)     # what an operator's screen follows

    def __init__(self, board: Board, session: zenoh.Session, trust: TrustStore | None = None, log=lambda m: None,
                 rng: np.random.Generator | None = None):
        self.board, self.session, self.log = board, session, log
        self.trust = trust or TrustStore()
        self.k = CellKeys(board.cell_id)
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.stop = threading.Event()
        self.subs = [session.declare_subscriber(f"{self.k.root}/{rel}", self._on_sample) for rel in self.SUBSCRIBE]
        if board.arm_points is not None:          # the live arm
            self.subs.append(session.declare_subscriber(self.k.joint_states, self._on_sample))
        self.alive_sub = session.liveliness().declare_subscriber(self.k.alive_all, self._on_token, history=True)
        self.catch_up()
        self.thread = threading.Thread(target=self._watch_link, name="console-link", daemon=True)
        self.thread.start()

    # --- receiving --------------------------------------------------------------------------
    def _authentic(self, key: str, doc: dict) -> bool:
        if not self.trust.enabled:
            return True
        check = self.trust.verify(doc, Role.PLANNER)
        if not check.ok:
            self.board.dropped["unsigned"] += 1
            self.log(f"console: dropped {key}: {check.detail}")
        return check.ok

    def handle(self, key: str, data: bytes) -> None:
        """One message of the cell (a sample or a late-joiner reply)."""
        rel = self.k.relative(key)
        cls = for_key(rel)
        if cls is None:
            return
        try:
            if cls is JointState:
                self.board.on_joint_state(JointState.from_wire(data, check=False))
            elif cls is PlanProgress:
                self.board.on_progress(PlanProgress.from_wire(data))
            elif cls is RobotStatus:
                self.board.on_status(RobotStatus.from_wire(data))
            elif cls is ScanQuality:
                self.board.on_quality(ScanQuality.from_wire(data))
            elif cls is PointCloud:
                self.board.on_cloud(PointCloud.from_wire(data), self.rng)
            elif cls in (ParetoFront, PlanResult, SelectionAck, SelectionRefusal):
                doc = json.loads(data)
                if not self._authentic(key, doc):
                    return
                if cls is PlanResult:
                    self.board.on_result(PlanResult.from_doc(doc))
                    return
                typed = plain(cls.from_doc(doc).to_doc())       # schema-checked, nulls dropped
                if cls is ParetoFront:
                    self.board.on_front(typed)
                elif cls is SelectionAck:
                    self.board.on_ack(typed)
                else:
                    self.board.on_refusal(typed)
        except (PlanError, ValueError, KeyError, TypeError) as exc:
            self.board.dropped["invalid"] += 1
            self.log(f"console: {key}: not shown ({getattr(exc, 'message', exc)})")

    def _on_sample(self, sample) -> None:
        self.handle(str(sample.key_expr), sample.payload.to_bytes())

    def _on_token(self, sample) -> None:
        self.board.on_alive(str(sample.key_expr).rsplit("/", 1)[-1], sample.kind == zenoh.SampleKind.PUT)

    def catch_up(self, timeout: float = 3.0) -> int:
        """Ask the planner's late-joiner queryables for the fronts, results, selections and the
        latest step of every task, and the robot for its status now; returns how many replies came."""
        replies = the_cell_now(self.session, self.k, timeout, lambda m: self.log(f"console: {m}"))
        for key, payload in replies:
            self.handle(key, payload)
        n = len(replies)
        for comp in self._alive_now():
            self.board.on_alive(comp, True)
        return n

    def _alive_now(self) -> set[str]:
        try:
            return {str(r.ok.key_expr).rsplit("/", 1)[-1]
                    for r in self.session.liveliness().get(self.k.alive_all, timeout=1.0) if r.ok is not None}
        except Exception:  # noqa: BLE001
            return set()

    def _watch_link(self) -> None:
        """Watch the link to the router; when it comes back, catch up on what was missed."""
        was = None
        while not self.stop.wait(LINK_POLL_S):
            try:
                routers = len(list(self.session.info.routers_zid()))
            except Exception:  # noqa: BLE001 - the session is closing
                return
            up = routers > 0
            self.board.on_link(up, routers)
            if up and was is False:
                self.log("console: link to the router is back: catching up")
                self.catch_up()
            elif not up and was:
                self.log("console: link to the router lost; Zenoh reconnects by itself")
                for comp in list(self.board.alive):
                    self.board.on_alive(comp, False)
            was = up

    # --- selecting --------------------------------------------------------------------------
    def select(self, task_id: str, candidate: int | None, policy: str | None, operator: str, signer,
               timeout: float = 30.0) -> tuple[bool, dict]:
        """The planner's SelectionAck, or its error document (refusals also reach the board)."""
        client = PlannerClient(self.session, self.board.cell_id, signer=signer, trust=self.trust)
        ok, doc = client.select(task_id, candidate, policy, operator, timeout)
        if ok:
            self.board.on_ack(plain(SelectionAck.from_doc(doc).to_doc()))
        return ok, doc

    def stop_robot(self, operator: str, signer=None) -> None:
        """A protective stop: the robot brings the arm to rest within its limits (it obeys any put on
        ``robot/stop``); the operator's name, the time and, with the operator's key, its signature go
        with it, so the recording tells who stopped the arm."""
        msg = StopRequest(time.time_ns(), operator, "protective stop from the operator console", "console")
        self.session.put(self.k.robot_stop, msg.to_wire(signer=signer),
                         congestion_control=zenoh.CongestionControl.BLOCK, priority=zenoh.Priority.REAL_TIME)

    def close(self) -> None:
        self.stop.set()
        undeclare(*self.subs, self.alive_sub)

