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

import numpy as np
import zenoh
import pinocchio as pin

from scancell.cell.dynamics import inverse_dynamics

from scancell.service.adapters.zenoh_session import undeclare
from scancell.service.contract.errors import ErrorCode, PlanError
from scancell.service.contract.keys import CellKeys, Component
from scancell.service.contract.messages import JointState, JointTrajectory, RobotState, RobotStatus
from scancell.service.planning.trajectory import Trajectory
from scancell.service.planning.verify import PassSpec, verify
from scancell.cell.errors import CellConfigError
from scancell.scanner_sim.cell_state import SimCells


def stop_trajectory(q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, limits, cell) -> Trajectory:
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


class RobotSimulator:
    def __init__(self, cell, session, rate_hz: float = 250.0, speed: float = 1.0, idle_rate_hz: float = 10.0,
                 q0: np.ndarray | None = None, log=lambda m: None):
        self.cell, self.session, self.log = cell, session, log
        self.rate_hz, self.speed, self.idle_rate_hz = rate_hz, speed, idle_rate_hz
        k = CellKeys(cell.cell_id)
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
        self.pub_js = session.declare_publisher(k.joint_states, congestion_control=zenoh.CongestionControl.BLOCK)
        self.pub_st = session.declare_publisher(k.robot_status, congestion_control=zenoh.CongestionControl.BLOCK)
        self.sub = session.declare_subscriber(k.trajectory, self._on_trajectory)
        self.sub_stop = session.declare_subscriber(k.robot_stop, self._on_stop)
        self.token = session.liveliness().declare_token(k.alive(Component.ROBOT))
        self.counts = {"accepted": 0, "refused": 0, "states": 0}
        self.thread = threading.Thread(target=self._loop, name="robot-sim", daemon=True)
        self.thread.start()
        self._status("idle", None, 0.0, None)

    def _status(self, state: str, traj_id, progress: float, reason) -> None:
        msg = RobotStatus(time.time_ns(), RobotState(state), traj_id, float(progress), reason)
        self.pub_st.put(msg.to_wire())

    def _fault(self, traj_id, reason: dict) -> None:
        with self.lock:
            self.counts["refused"] += 1
        self.log(f"refused {traj_id}: {reason}")
        self._status("fault", traj_id, 0.0, reason)

    def _on_trajectory(self, sample) -> None:
        traj_id = None
        try:
            msg = JointTrajectory.from_wire(sample.payload.to_bytes())
            traj_id = msg.trajectory_id
            traj = Trajectory.from_message(msg)
        except PlanError as exc:
            self._fault(traj_id, {"check": "message", "message": exc.message})
            return
        with self.lock:
            busy = self.state == "executing"
            q_now = self.q.copy()
        if busy:
            self._fault(traj_id, {"check": "busy", "message": f"executing {self.traj_id}; send a stop request first"})
            return
        try:
            cell = self.cells.for_message(msg)
            passes = [PassSpec.from_dict(p) for p in (msg.scan or {}).get("passes", [])]
        except (CellConfigError, ValueError, KeyError) as exc:
            self._fault(traj_id, {"check": "message", "message": f"scan section: {exc}"})
            return
        rep = verify(traj, self.limits, cell, start_q=q_now, start_tol=1e-3, certify_collision=True, passes=passes)
        if not rep.ok:
            v = rep.violations[0]
            reason = {"check": v.kind, "joint": v.joint, "t_s": v.t_s, "value": v.value, "limit": v.limit,
                      "message": v.describe(), "violations": [x.to_dict() for x in rep.violations]}
            if v.bodies:
                reason["bodies"] = list(v.bodies)
            self._fault(traj_id, reason)
            return
        with self.lock:
            self._set(traj, traj_id)
            self.counts["accepted"] += 1
        self.log(f"executing {traj_id} ({traj.duration_s:.2f} s)")
        self._status("executing", traj_id, 0.0, None)

    def _on_stop(self, sample) -> None:
        with self.lock:
            if self.state != "executing":
                return
            stop = stop_trajectory(self.q, self.qd, self.qdd, self.limits, self.cell)
            self._set(stop, f"{self.traj_id}:stop")
        self.log("protective stop")

    def _set(self, traj: Trajectory, traj_id: str) -> None:
        """Sample the whole trajectory at the controller period once (positions, velocities,
        accelerations and the efforts of the payload model): the control loop then only streams."""
        period = 1.0 / self.rate_hz
        n = int(np.ceil(traj.duration_s / period - 1e-9))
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
        epoch_ns = time.time_ns()
        idle_every = max(1, int(self.rate_hz / self.idle_rate_hz))
        k = 0
        while not self.stop_flag.is_set():
            with self.lock:
                executing = self.state == "executing"
                if executing:
                    i = self.tick
                    self.tick += 1
                    t = float(self.plan_t[i])
                    self.t_sim = t
                    q, qd, qdd, tau = self.plan
                    self.q, self.qd, self.qdd = q[i], qd[i], qdd[i]
                    done = i == len(self.plan_t) - 1
                    traj_id, progress = self.traj_id, t / self.traj.duration_s
                    stamp = epoch_ns + int(round(k * period * 1e9))
                    self._publish_state(stamp, t, tau[i])
                    if done:
                        self.q = np.asarray(self.traj.evaluate([self.traj.duration_s])[0])
                        self.qd = np.zeros(6)
                        self.qdd = np.zeros(6)
                        self.state = "done"
                elif k % idle_every == 0:
                    self._publish_state(epoch_ns + int(round(k * period * 1e9)))
            if executing:
                if done:
                    self._status("done", traj_id, 1.0, None)
                    self.log(f"done {traj_id}")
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

    def close(self) -> None:
        self.stop_flag.set()
        self.thread.join(5)
        undeclare(self.sub, self.sub_stop, self.pub_js, self.pub_st, self.token)
