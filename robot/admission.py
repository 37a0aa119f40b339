"""What every arm of the cell checks before it moves, whichever controller drives it: the message, the
planner's signature and the selection it refers to, freshness, replay, joints, the spline, the limits
for all t, torque, the start against the measured joints, collision and the scan passes.

The simulated EC66 (``scanner_sim/robot.py``) and the real one's adapter (``robot/ec66.py``) both admit
trajectories here, so the two refuse the same things with the same reasons.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from scancell.cell.errors import CellConfigError
from scancell.cell.motion.trajectory import Trajectory
from scancell.cell.motion.verify import verify
from scancell.cell.placements import PlannedCells
from scancell.robot.replay import ReplayMemory
from scancell.schemas.errors import ErrorCode, PlanError
from scancell.schemas.messages import JointTrajectory
from scancell.schemas.signing import Role, TrustStore
from scancell.schemas.wire import loads, now_ns

if TYPE_CHECKING:
    from scancell.cell.model import CellModel


def plain(obj):
    """A reason as JSON can carry it: non-finite numbers as text, numpy as Python, tuples as lists."""
    if isinstance(obj, dict):
        return {str(k): plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [plain(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        return float(obj) if np.isfinite(obj) else str(float(obj))
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.ndarray):
        return plain(obj.tolist())
    return obj


def claimed_id(payload: bytes) -> str | None:
    """The trajectory id a refused message claims, if it is readable (so its sender sees the fault)."""
    try:
        doc = loads(payload, JointTrajectory.MAX_BYTES)
    except PlanError:
        return None
    tid = doc.get("trajectory_id") if isinstance(doc, dict) else None
    return tid[:128] if isinstance(tid, str) else None


def stop_trajectory(q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, limits, cell: CellModel) -> Trajectory:
    """The shortest rest-to-rest-at-the-end quintic from the state (q, qd, qdd) to a stop that the
    verifier accepts: a degree-5 Bezier segment with the current state at the start."""
    for T in np.geomspace(0.05, 20.0, 60):
        q_end = q + qd * T / 2.0
        # Bezier control points matching position, velocity and acceleration at both ends
        c0 = q
        c1 = q + qd * T / 5.0
        c2 = q + 2 * qd * T / 5.0 + qdd * T * T / 20.0
        C = np.stack([c0, c1, c2, q_end, q_end, q_end])
        knots = np.r_[np.zeros(6), np.full(6, T)]
        traj = Trajectory(knots, C)
        if verify(traj, limits, cell, rest_tol=np.inf).ok:
            return traj
    raise PlanError(ErrorCode.INTERNAL, "no stopping trajectory within the limits")


def _auto_chain(msg: JointTrajectory, sel: dict, trust: TrustStore) -> dict | None:
    """Why an automatic selection may not run: it must carry the task as the cell controller signed
    it, for this task, asking for an automatic selection by the policy the planner applied. So the
    planner's key alone cannot move the arm: it needs a task the controller signed."""
    task = sel.get("task")
    if not isinstance(task, dict):
        return {"check": "selection", "message": "an automatic selection must carry the controller-signed task "
                "that asked for it; none is in the trajectory"}
    check = trust.verify(task, Role.CONTROLLER)
    if not check.ok:
        return {"check": "selection", "verdict": check.verdict.value, "key_id": check.key_id,
                "message": f"the task of the automatic selection is not the controller's: {check.detail}"}
    if task.get("task_id") != msg.task_id:
        return {"check": "selection", "message": f"the trajectory is for task {msg.task_id!r} but carries the "
                f"controller's task {task.get('task_id')!r}"}
    asked: dict = task["selection"] if isinstance(task.get("selection"), dict) else {}
    if asked.get("mode") != "auto":
        return {"check": "selection", "message": f"task {msg.task_id!r} asked for an operator's selection, not an "
                "automatic one: an operator must sign it"}
    policy = asked.get("policy", "knee")
    if sel.get("operator") != f"auto:{policy}" or sel.get("policy", policy) != policy:
        return {"check": "selection", "message": f"the task asked for the '{policy}' policy, the selection says "
                f"{sel.get('operator')!r}"}
    return None


def provenance(msg: JointTrajectory, trust: TrustStore) -> dict | None:
    """Why a planner-signed trajectory may still not run: the selection it refers to must be signed
    by an operator of the cell, or be an automatic selection that a controller-signed task asked
    for, for this task. None when it may run."""
    sel = msg.selection
    if sel is None:
        return {"check": "selection", "message": "the trajectory refers to no selection"}
    if sel.get("task_id") != msg.task_id:
        return {"check": "selection", "message": f"the trajectory is for task {msg.task_id!r} but refers to a "
                f"selection of {sel.get('task_id')!r}"}
    if "signature" not in sel and str(sel.get("operator", "")).startswith("auto:"):
        return _auto_chain(msg, sel, trust)
    check = trust.verify(sel, Role.OPERATOR)
    if not check.ok:
        return {"check": "selection", "verdict": check.verdict.value, "key_id": check.key_id,
                "message": f"the selection it refers to is not an operator's: {check.detail}"}
    return None


def grant_of(msg: JointTrajectory) -> str:
    """What a trajectory's selection grants, once: an operator's signed selection (by its signature)
    or a controller-signed task's automatic selection (by its task). A stolen planner key and a
    recorded selection or task therefore cannot make the arm run a second trajectory for it."""
    sel = msg.selection or {}
    sig = sel.get("signature")
    if isinstance(sig, dict) and isinstance(sig.get("value"), str):
        return "selection:" + hashlib.sha256(sig["value"].encode()).hexdigest()
    return f"auto:{msg.task_id}"


def freshness(msg: JointTrajectory, now: int, skew_s: float, required: bool) -> dict | None:
    """Why a trajectory is too old or too new to start: past its ``expires_ns``, or issued (``stamp_ns``)
    further ahead of this clock than the cell's clock skew. ``required``: in a cell with keys a
    trajectory without an expiry is refused too. None when it may start."""
    if msg.expires_ns is None:
        return {"check": "expiry", "message": "the trajectory has no expiry (expires_ns); the cell's planner "
                "stamps one"} if required else None
    if now > msg.expires_ns:
        return {"check": "expiry", "value": (now - msg.expires_ns) / 1e9, "limit": 0.0,
                "message": f"the trajectory expired {(now - msg.expires_ns) / 1e9:.1f} s ago: select again"}
    if msg.stamp_ns is not None and msg.stamp_ns > now + skew_s * 1e9:
        return {"check": "expiry", "value": (msg.stamp_ns - now) / 1e9, "limit": skew_s,
                "message": f"the trajectory is stamped {(msg.stamp_ns - now) / 1e9:.1f} s in the future (the cell's "
                f"clocks agree to {skew_s:g} s)"}
    return None


@dataclass(frozen=True)
class Admitted:
    """A trajectory that passed every check, in the cell it was planned in."""
    msg: JointTrajectory
    traj: Trajectory
    trajectory_id: str
    cell: CellModel
    grant: str | None


@dataclass(frozen=True)
class Refused:
    """Why a message does not move the arm. ``trajectory_id`` is the id the fault is published under:
    None when the message is not (or no longer) the planner's to send, so a forgery cannot fail the
    real task of the id it claims (that id is then in the reason, as ``claimed_trajectory_id``)."""
    trajectory_id: str | None
    reason: dict


class Admission:
    """The checks before motion and the replay memory they consult (kept across restarts when given a
    path). One per arm; thread-safe through the memory."""

    def __init__(self, cell: CellModel, limits, replay_db: str | None = None, start_tol: float = 1e-3):
        self.cell, self.limits, self.start_tol = cell, limits, start_tol
        self.trust = TrustStore.of(cell.config.trust)
        self.executed = ReplayMemory(replay_db)
        self.cells = PlannedCells(cell)
        self.names = list(cell.joint_names)

    @staticmethod
    def _claim(traj_id, reason: dict) -> Refused:
        return Refused(None, {**reason, "claimed_trajectory_id": traj_id})

    def check(self, payload: bytes, q_now: np.ndarray, busy_with: str | None) -> Admitted | Refused:
        """Every check in order, the first that fails refuses; ``busy_with``: the trajectory the arm is
        executing (a new one is refused), None when it is free."""
        try:
            msg, check = JointTrajectory.from_wire_signed(payload, self.trust, Role.PLANNER)
            traj_id = msg.trajectory_id
        except (PlanError, ValueError, TypeError) as exc:
            return Refused(claimed_id(payload), {"check": "message", "message": getattr(exc, "message", str(exc))})
        if self.trust.enabled:
            if not check.ok:
                return self._claim(traj_id, {"check": "signature", "verdict": check.verdict.value,
                                             "key_id": check.key_id,
                                             "message": f"not signed by the cell's planner: {check.detail}"})
            why = provenance(msg, self.trust)
            if why is not None:
                return self._claim(traj_id, why)
        why = freshness(msg, now_ns(), self.cell.config.planning.clock_skew_s, self.trust.enabled)
        if why is not None:
            return self._claim(traj_id, why)
        if traj_id in self.executed:
            return self._claim(traj_id, {"check": "replay", "message": f"trajectory {traj_id!r} was accepted "
                                         "before; a trajectory runs once (select again for a new one)"})
        try:
            traj = Trajectory.from_message(msg)
        except (PlanError, ValueError, TypeError) as exc:
            return Refused(traj_id, {"check": "message", "message": getattr(exc, "message", str(exc))})
        if list(msg.joint_names) != self.names:
            return Refused(traj_id, {"check": "joints", "message": f"joint names {msg.joint_names} differ from the "
                                     f"arm's {self.names} (same names, same order)"})
        if busy_with is not None:
            return Refused(traj_id, {"check": "busy", "message": f"executing {busy_with}; send a stop request first"})
        try:
            cell = self.cells.for_message(msg)
            passes = list(msg.scan.passes) if msg.scan is not None else []
        except (CellConfigError, ValueError, KeyError) as exc:
            return Refused(traj_id, {"check": "message", "message": f"scan section: {exc}"})
        rep = verify(traj, self.limits, cell, start_q=q_now, start_tol=self.start_tol, certify_collision=True,
                     passes=passes)
        if not rep.ok:
            v = rep.violations[0]
            reason: dict[str, object] = {
                "check": v.kind, "joint": v.joint, "t_s": v.t_s, "value": v.value, "limit": v.limit,
                "message": v.describe(), "violations": [x.to_dict() for x in rep.violations]}
            if v.bodies:
                reason["bodies"] = list(v.bodies)
            return Refused(traj_id, reason)
        return Admitted(msg, traj, traj_id, cell, grant_of(msg) if self.trust.enabled else None)

    def commit(self, adm: Admitted) -> Refused | None:
        """Remember the trajectory and its grant (durably, before the arm moves); a refusal if either was
        used since the check (one trajectory, one selection, one run)."""
        if adm.grant is not None and adm.grant in self.executed:
            return self._claim(adm.trajectory_id, {"check": "replay", "message": "the selection this trajectory "
                                                   "refers to was used for another trajectory before: one "
                                                   "selection, one run"})
        if not self.executed.add(adm.trajectory_id):
            return self._claim(adm.trajectory_id, {"check": "replay",
                                                   "message": f"trajectory {adm.trajectory_id!r} was accepted before"})
        if adm.grant is not None:
            self.executed.add(adm.grant)
        return None

    def close(self) -> None:
        self.executed.close()
