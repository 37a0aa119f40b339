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

from scancell.cell.dynamics import inverse_dynamics
from scancell.cell.motion.trajectory import Trajectory
from scancell.robot.admission import Admission, Admitted, stop_trajectory
from scancell.robot.link import RobotLink, stop_sender
from scancell.schemas.messages import JointState

if TYPE_CHECKING:
    from scancell.cell.model import CellModel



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
        self.limits = cell.limits_vendor
        self.admission = Admission(cell, self.limits, replay_db)
        self.trust = self.admission.trust
        self.executed = self.admission.executed      # accepted trajectory ids
        self.stops: list[dict] = []                  # who each stop was from (the newest 100)
        self.rate_hz, self.speed, self.idle_rate_hz = rate_hz, speed, idle_rate_hz
        self.q = np.array(cell.robot.home_q if q0 is None else q0, dtype=float)
        self.qd = np.zeros(6)
        self.qdd = np.zeros(6)
        self.model, self.data = cell.pin_model, cell.pin_model.createData()
        self.names = list(cell.joint_names)
        self.last_idle_state = 0.0
        self.lock = threading.RLock()
        self.traj: Trajectory | None = None
        self.traj_id: str | None = None
        self.t_sim = 0.0
        self.state = "idle"
        self.stop_flag = threading.Event()
        self.link = RobotLink(session, cell.cell_id, self._on_trajectory, self._on_stop)
        self.counts = {"accepted": 0, "refused": 0, "states": 0, "stops": 0}
        self.thread = threading.Thread(target=self._loop, name="robot-sim", daemon=True)
        self.thread.start()
        self._status("idle", None, 0.0, None)

    def _status(self, state: str, traj_id, progress: float, reason) -> None:
        self.link.status(state, traj_id, progress, reason)

    def _fault(self, traj_id, reason: dict) -> None:
        with self.lock:
            self.counts["refused"] += 1
        self.log(f"refused {traj_id!r}: {reason!r}")
        self._status("fault", traj_id, 0.0, reason)

    def _on_trajectory(self, sample) -> None:
        try:
            self._consider(sample.payload.to_bytes())
        except Exception as exc:  # noqa: BLE001 - whatever arrives, the answer is a fault and no motion
            self._fault(None, {"check": "internal", "message": f"could not check the trajectory: {exc!r}"})

    def _consider(self, payload: bytes) -> None:
        """Refuse a trajectory on the first check it fails (``robot/admission.py``); execute it otherwise."""
        with self.lock:
            busy = self.traj_id if self.state == "executing" else None
            q_now = self.q.copy()
        adm = self.admission.check(payload, q_now, busy)
        if isinstance(adm, Admitted):
            with self.lock:
                refused = self.admission.commit(adm)      # written (durably) before the arm moves
                if refused is None:
                    self._set(adm.traj, adm.trajectory_id)
                    self.counts["accepted"] += 1
            if refused is None:
                self.log(f"executing {adm.trajectory_id!r} ({adm.traj.duration_s:.2f} s)")
                self._status("executing", adm.trajectory_id, 0.0, None)
                return
            adm = refused
        self._fault(adm.trajectory_id, adm.reason)

    def _on_stop(self, sample) -> None:
        """Obey every stop (never blocked by its form or signature); note who it says it is from."""
        sender = stop_sender(sample.payload.to_bytes(), self.trust)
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
        self.link.pub_js.put(msg.to_wire(check=False))
        self.counts["states"] += 1

    def _loop(self) -> None:
        period = 1.0 / self.rate_hz
        next_wall = time.monotonic()
        last_status = 0.0
        k = 0
        while not self.stop_flag.is_set():
            try:
                k, next_wall, last_status = self._step(k, period, next_wall, last_status)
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
        self.link.redeclare_token()

    def _step(self, k: int, period: float, next_wall: float, last_status: float) -> tuple[int, float, float]:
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
            elif time.monotonic() - self.last_idle_state >= 1.0 / self.idle_rate_hz:
                # by the wall clock, not by ticks: a tick never bursts, so on a busy machine at a high
                # --speed ticks come slower than simulated and a count of them would thin the idle states
                self.last_idle_state = time.monotonic()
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
        else:
            next_wall = time.monotonic()  # behind: run slower than commanded, never burst to catch up
        return k, next_wall, last_status

    def close(self) -> None:
        self.stop_flag.set()
        self.thread.join(5)
        self.link.close()
        self.admission.close()
