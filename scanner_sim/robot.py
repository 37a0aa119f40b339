"""Simulated EC66 controller: verifies every trajectory on its own, executes accepted ones on a
clock and streams JointState / RobotStatus.

Like a real controller's safety layer it refuses, with a fault naming the check, joint, time,
value and limit: trajectories that break the cell's joint limits (position, velocity,
acceleration, jerk, torque), that do not start where the arm is, or that collide. A refused
trajectory never moves the arm. A new trajectory while executing is refused; a stop request
brings the arm to rest within the limits.
"""
from __future__ import annotations

import threading
import time
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin
import zenoh

from scancell.cell.dynamics import inverse_dynamics
from scancell.cell.errors import CellConfigError
from scancell.cell.motion.trajectory import Trajectory
from scancell.cell.motion.verify import verify
from scancell.scanner_sim.cell_state import SimCells
from scancell.scanner_sim.replay import ReplayMemory
from scancell.schemas.errors import ErrorCode, PlanError
from scancell.schemas.keys import CellKeys, Component
from scancell.schemas.messages import JointState, JointTrajectory, RobotState, RobotStatus, StopRequest
from scancell.schemas.signing import Role, TrustStore
from scancell.schemas.transport.session import encoding_for, undeclare
from scancell.schemas.wire import loads, now_ns

if TYPE_CHECKING:
    from scancell.cell.model import CellModel



def _plain(obj):
    """The reason as JSON can carry it: non-finite numbers as text, numpy as Python, tuples as lists."""
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        return float(obj) if np.isfinite(obj) else str(float(obj))
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.ndarray):
        return _plain(obj.tolist())
    return obj


def _claimed_id(payload: bytes) -> str | None:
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
        c5 = q_end
        c4 = c5
        c3 = c5
        C = np.stack([c0, c1, c2, c3, c4, c5])
        knots = np.r_[np.zeros(6), np.full(6, T)]
        traj = Trajectory(knots, C)
        rep = verify(traj, limits, cell, rest_tol=np.inf)
        if rep.ok:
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
    import hashlib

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


class RobotSimulator:
    def __init__(self, cell: CellModel, session, rate_hz: float = 250.0, speed: float = 1.0, idle_rate_hz: float = 10.0,
                 q0: np.ndarray | None = None, log=lambda m: None, max_state_hz: float | None = None,
                 replay_db: str | None = None):
        """``max_state_hz`` caps the joint-state stream in wall-clock time when the simulation runs
        faster than real time (every tick is still simulated and checked; the scanner poses its
        exposures from the trajectory, so a thinner stream loses no profile); None sends every tick.
        ``replay_db``: the SQLite file of the accepted trajectory ids (kept across restarts), None
        to keep them in memory."""
        self.cell, self.session, self.log = cell, session, log
        self.state_every = 1 if not max_state_hz else max(1, int(np.ceil(rate_hz * speed / max_state_hz - 1e-9)))
        self.trust = TrustStore.of(cell.config.trust)
        self.executed = ReplayMemory(replay_db)      # accepted trajectory ids
        self.stops: list[dict] = []                  # who each stop was from (the newest 100)
        self.rate_hz, self.speed, self.idle_rate_hz = rate_hz, speed, idle_rate_hz
        self.keys = k = CellKeys(cell.cell_id)
        self.limits = cell.limits_vendor
        self.q = np.array(cell.robot.home_q if q0 is None else q0, dtype=float)
        self.qd = np.zeros(6)
        self.qdd = np.zeros(6)
        self.model, self.data = cell.pin_model, cell.pin_model.createData()
        self.cells = SimCells(cell)
        self.names = list(cell.joint_names)
        self.lock = threading.RLock()
        self.traj: Trajectory | None = None
        self.traj_id: str | None = None
        self.t_sim = 0.0
        self.state = "idle"
        self.stop_flag = threading.Event()
        self.pub_js = session.declare_publisher(k.joint_states, congestion_control=zenoh.CongestionControl.BLOCK,
                                                encoding=encoding_for(k.joint_states))
        self.pub_st = session.declare_publisher(k.robot_status, congestion_control=zenoh.CongestionControl.BLOCK,
                                                encoding=encoding_for(k.robot_status))
        self.sub = session.declare_subscriber(k.trajectory, self._on_trajectory)
        self.sub_stop = session.declare_subscriber(k.robot_stop, self._on_stop)
        self.token = session.liveliness().declare_token(k.alive(Component.ROBOT))
        self.counts = {"accepted": 0, "refused": 0, "states": 0, "stops": 0}
        self.thread = threading.Thread(target=self._loop, name="robot-sim", daemon=True)
        self.thread.start()
        self._status("idle", None, 0.0, None)

    def _status(self, state: str, traj_id, progress: float, reason) -> None:
        """Publish a RobotStatus; a reason that cannot be sent as it is (non-finite figures, odd types)
        is sent as text, so a fault is always published."""
        try:
            payload = RobotStatus(time.time_ns(), RobotState(state), traj_id, float(progress), _plain(reason)).to_wire()
        except PlanError:
            payload = RobotStatus(time.time_ns(), RobotState(state), None if traj_id is None else str(traj_id)[:128],
                                  float(progress), None if reason is None else {"message": repr(reason)[:2000]}
                                  ).to_wire()
        self.pub_st.put(payload)

    def _fault(self, traj_id, reason: dict) -> None:
        with self.lock:
            self.counts["refused"] += 1
        self.log(f"refused {traj_id!r}: {reason!r}")
        self._status("fault", traj_id, 0.0, reason)

    def _refuse_claim(self, claimed_id, reason: dict) -> None:
        """A refusal of a message that is not (or no longer) the planner's to send: the fault names
        the id it claims in its reason only, so a forgery cannot fail the real task of that id."""
        self._fault(None, {**reason, "claimed_trajectory_id": claimed_id})

    def _on_trajectory(self, sample) -> None:
        try:
            self._consider(sample.payload.to_bytes())
        except Exception as exc:  # noqa: BLE001 - whatever arrives, the answer is a fault and no motion
            self._fault(None, {"check": "internal", "message": f"could not check the trajectory: {exc!r}"})

    def _consider(self, payload: bytes) -> None:
        """Refuse a trajectory on the first check it fails (message, signature and selection, replay,
        joints, spline shape, the limits for all t, torque, start, collision, scan passes); execute it
        otherwise."""
        traj_id = None
        try:
            msg, check = JointTrajectory.from_wire_signed(payload, self.trust, Role.PLANNER)
            traj_id = msg.trajectory_id
        except (PlanError, ValueError, TypeError) as exc:
            self._fault(_claimed_id(payload), {"check": "message", "message": getattr(exc, "message", str(exc))})
            return
        if self.trust.enabled:
            if not check.ok:
                self._refuse_claim(traj_id, {"check": "signature", "verdict": check.verdict.value, "key_id": check.key_id,
                                      "message": f"not signed by the cell's planner: {check.detail}"})
                return
            why = provenance(msg, self.trust)
            if why is not None:
                self._refuse_claim(traj_id, why)
                return
        why = freshness(msg, now_ns(), self.cell.config.planning.clock_skew_s, self.trust.enabled)
        if why is not None:
            self._refuse_claim(traj_id, why)
            return
        replay = traj_id in self.executed
        if replay:
            self._refuse_claim(traj_id, {"check": "replay", "message": f"trajectory {traj_id!r} was accepted before; "
                                  "a trajectory runs once (select again for a new one)"})
            return
        try:
            traj = Trajectory.from_message(msg)
        except (PlanError, ValueError, TypeError) as exc:
            self._fault(traj_id, {"check": "message", "message": getattr(exc, "message", str(exc))})
            return
        if list(msg.joint_names) != self.names:
            self._fault(traj_id, {"check": "joints", "message": f"joint names {msg.joint_names} differ from the "
                                  f"arm's {self.names} (same names, same order)"})
            return
        with self.lock:
            busy = self.state == "executing"
            q_now = self.q.copy()
        if busy:
            self._fault(traj_id, {"check": "busy", "message": f"executing {self.traj_id}; send a stop request first"})
            return
        try:
            cell = self.cells.for_message(msg)
            passes = list(msg.scan.passes) if msg.scan is not None else []
        except (CellConfigError, ValueError, KeyError) as exc:
            self._fault(traj_id, {"check": "message", "message": f"scan section: {exc}"})
            return
        rep = verify(traj, self.limits, cell, start_q=q_now, start_tol=1e-3, certify_collision=True, passes=passes)
        if not rep.ok:
            v = rep.violations[0]
            reason: dict[str, object] = {
                "check": v.kind, "joint": v.joint, "t_s": v.t_s, "value": v.value, "limit": v.limit,
                "message": v.describe(), "violations": [x.to_dict() for x in rep.violations]}
            if v.bodies:
                reason["bodies"] = list(v.bodies)
            self._fault(traj_id, reason)
            return
        grant = grant_of(msg) if self.trust.enabled else None
        with self.lock:
            if grant is not None and grant in self.executed:
                self._refuse_claim(traj_id, {"check": "replay", "message": "the selection this trajectory refers to "
                                             "was used for another trajectory before: one selection, one run"})
                return
            if not self.executed.add(traj_id):        # written (durably) before the arm moves
                self._refuse_claim(traj_id,
                                   {"check": "replay", "message": f"trajectory {traj_id!r} was accepted before"})
                return
            if grant is not None:
                self.executed.add(grant)
            self._set(traj, traj_id)
            self.counts["accepted"] += 1
        self.log(f"executing {traj_id!r} ({traj.duration_s:.2f} s)")
        self._status("executing", traj_id, 0.0, None)

    def _on_stop(self, sample) -> None:
        """Obey every stop (never blocked by its form or signature); note who it says it is from."""
        try:
            sender = StopRequest.sender(sample.payload.to_bytes(), self.trust)
        except Exception as exc:  # noqa: BLE001 - the stop is obeyed whatever its payload does
            sender = {"verdict": "unreadable", "detail": repr(exc)[:200]}
        try:
            with self.lock:
                self.counts["stops"] += 1
                self.stops = [*self.stops[-99:], sender]
                if self.trust.enabled and sender["verdict"] != "valid":
                    self.log(f"stop from an unverified sender ({sender['verdict']}): obeyed")
                if self.state != "executing":
                    return
                stop = stop_trajectory(self.q, self.qd, self.qdd, self.limits, self.cell)
                self._set(stop, f"{self.traj_id}:stop")
            self.log("protective stop")
        except Exception as exc:  # noqa: BLE001 - a stop that cannot be planned holds the arm where it is
            with self.lock:
                traj_id = self.traj_id
                self._hold()
            self._fault(traj_id, {"check": "stop", "message": f"no stopping trajectory within the limits ({exc!r}); "
                                  "the arm is held"})

    def _hold(self) -> None:
        """Stop following any trajectory and hold the current position (the lock is held)."""
        self.traj, self.state = None, "idle"
        self.qd = np.zeros(6)
        self.qdd = np.zeros(6)

    def _set(self, traj: Trajectory, traj_id: str) -> None:
        """Sample the whole trajectory at the controller period once (positions, velocities,
        accelerations and the efforts of the payload model): the control loop then only streams."""
        period = 1.0 / self.rate_hz
        n = max(1, int(np.ceil(traj.duration_s / period - 1e-9)))
        t = np.minimum(np.arange(1, n + 1) * period, traj.duration_s)
        q, qd, qdd = (traj.evaluate(t, r) for r in range(3))
        tau = inverse_dynamics(self.cell, q, qd, qdd)
        self.traj, self.traj_id, self.t_sim, self.state = traj, traj_id, 0.0, "executing"
        self.plan_t, self.plan = t, (q, qd, qdd, tau)
        self.tick = 0

    def _publish_state(self, stamp_ns: int, t_traj: float | None = None, tau=None) -> None:
        if tau is None:
            tau = pin.rnea(self.model, self.data, self.q, self.qd, self.qdd)
        msg = JointState(int(stamp_ns), self.names, self.q.tolist(), self.qd.tolist(), np.asarray(tau).tolist(),
                         self.traj_id, t_traj)
        self.pub_js.put(msg.to_wire(check=False))
        self.counts["states"] += 1

    def _loop(self) -> None:
        period = 1.0 / self.rate_hz
        next_wall = time.monotonic()
        last_status = 0.0
        # idle states at idle_rate_hz of wall time
        idle_every = max(1, int(self.rate_hz * self.speed / self.idle_rate_hz))
        k = 0
        while not self.stop_flag.is_set():
            try:
                k, next_wall, last_status = self._step(k, period, next_wall, last_status, idle_every)
            except Exception as exc:  # noqa: BLE001 - a crash of the loop is a fault, never a frozen robot
                self._crashed(exc)
                next_wall = time.monotonic()
                k += 1

    def _crashed(self, exc: Exception) -> None:
        """The control loop failed: hold the arm, publish the fault, and re-declare liveliness (observers
        see the controller drop and come back)."""
        with self.lock:
            traj_id = self.traj_id
            self._hold()
        self.log(f"control loop fault: {exc!r}")
        self._fault(traj_id, {"check": "controller", "message": f"control loop fault: {exc!r}; the arm is held"})
        try:
            self.token.undeclare()
        finally:
            self.token = self.session.liveliness().declare_token(self.keys.alive(Component.ROBOT))

    def _step(self, k: int, period: float, next_wall: float, last_status: float,
              idle_every: int) -> tuple[int, float, float]:
        """One control period: the next state of the trajectory (or the idle state), its status."""
        with self.lock:
            traj = self.traj
            executing = self.state == "executing" and traj is not None
            if executing and traj is not None:
                i = self.tick
                self.tick += 1
                t = float(self.plan_t[i])
                self.t_sim = t
                q, qd, qdd, tau = self.plan
                self.q, self.qd, self.qdd = q[i], qd[i], qdd[i]
                done = i == len(self.plan_t) - 1
                traj_id, progress = self.traj_id, t / traj.duration_s
                if done or i % self.state_every == 0:
                    self._publish_state(time.time_ns(), t, tau[i])  # the wall clock: one time base for all
                if done:
                    self.q = np.asarray(traj.evaluate([traj.duration_s])[0])
                    self.qd = np.zeros(6)
                    self.qdd = np.zeros(6)
                    self.state = "done"
            elif k % idle_every == 0:
                self._publish_state(time.time_ns())
        if executing:
            if done:
                self._status("done", traj_id, 1.0, None)
                self.log(f"done {traj_id!r}")
            elif time.monotonic() - last_status > 0.1:
                self._status("executing", traj_id, progress, None)
                last_status = time.monotonic()
        k += 1
        next_wall += period / self.speed
        delay = next_wall - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        elif delay < -0.05:
            next_wall = time.monotonic()  # far behind: run slower than commanded rather than burst
        return k, next_wall, last_status

    def close(self) -> None:
        self.stop_flag.set()
        self.thread.join(5)
        undeclare(self.sub, self.sub_stop, self.pub_js, self.pub_st, self.token)
        self.executed.close()
