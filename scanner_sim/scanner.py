"""Simulated laser line profiler on the tcp frame, driven by the robot's joint states.

Each exposure casts a fan of rays (points per profile, fan angle) in the tcp x-z plane with
open3d's RaycastingScene against the workpiece, the table and the fixtures. A return is kept when
it lies in the measuring range and the incidence angle is below the grazing limit; its range gets
Gaussian noise growing linearly from ``sigma_at_near_m`` to ``sigma_at_far_m`` over the range.
Exposures are triggered at the profile rate of trajectory time, as the robot's joint states report
its progress along the trajectory, and posed by that trajectory (FK) at the exposure's time: like
a profiler triggered by the controller, the scan density does not depend on how often joint states
arrive. Profiles are published only inside the measured sections of the executing trajectory.
"""
from __future__ import annotations

import base64
import threading
import time
from typing import TYPE_CHECKING

import numpy as np
import zenoh

from scancell.cell import transforms as tf
from scancell.cell.kinematics import fk_batch
from scancell.cell.motion.trajectory import Trajectory
from scancell.cell.placements import PlannedCells
from scancell.cell.raycast import CellScene, LaserOptics
from scancell.schemas.errors import PlanError
from scancell.schemas.keys import CellKeys, Component
from scancell.schemas.messages import JointState, JointTrajectory, LaserProfile
from scancell.schemas.signing import Role, TrustStore
from scancell.schemas.transport.session import encoding_for, undeclare

if TYPE_CHECKING:
    from scancell.cell.model import CellModel


BATCH = 64   # exposures cast and published per round
PUT_ATTEMPTS = 50   # a profile whose put keeps failing this many times (0.1 s apart) is counted as lost


class LaserModel:
    """The optics (cell.raycast.LaserOptics, shared with the planner's coverage prediction) and the
    noise of the profiler (pure; no transport)."""

    def __init__(self, cell: CellModel):
        sc = cell.config.scanner
        self.cell = cell
        self.optics = LaserOptics(sc)
        self.scene = CellScene(cell)
        self.n = self.optics.n
        self.dirs_T = self.optics.dirs_T
        self.near, self.far = self.optics.near, self.optics.far
        self.s_near, self.s_far = sc.sigma_at_near_m, sc.sigma_at_far_m

    def sigma(self, r: np.ndarray) -> np.ndarray:
        a = np.clip((r - self.near) / (self.far - self.near), 0.0, 1.0)
        return self.s_near + a * (self.s_far - self.s_near)

    def profile(self, X_WT: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Points (n, 3) in the tcp frame (0 where invalid) and validity (n,) for one exposure."""
        pts, valid = self.profiles(X_WT[None], rng)
        return pts[0], valid[0]

    def profiles(self, X_WT: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Points (E, n, 3) in each tcp frame and validity (E, n) for E exposures at poses X_WT (E, 4, 4),
        cast in one batch."""
        E = len(X_WT)
        c = self.optics.cast(self.scene, X_WT)
        valid = c["valid"]
        tt = np.where(valid, c["t"], self.near)
        r = np.where(valid, tt + rng.normal(0.0, 1.0, (E, self.n)) * self.sigma(tt), 0.0)
        pts = self.dirs_T[None] * r[:, :, None]
        pts[~valid] = 0.0
        return pts, valid


def simulate_scan(cell: CellModel, traj, windows, rng: np.random.Generator, model: LaserModel | None = None) -> dict:
    """The scanner on an ideal controller: exposures at the profile rate inside each window
    [(t0, t1), ...] of the trajectory, in world. Returns ``points`` (M, 3), ``pass_ids`` (M,),
    ``profile_ids`` (M,), ``origins`` (profiles, 3) where each profile was exposed from, and the
    exposure count, as the assembler accumulates them."""
    model = model or LaserModel(cell)
    period = 1.0 / cell.config.scanner.profile_rate_hz
    pts_all, pass_ids, prof_ids, origins, n_prof = [], [], [], [], 0
    for k, (a, b) in enumerate(windows):
        t = np.arange(a, b + 1e-12, period)
        if not len(t):
            continue
        X = fk_batch(cell, traj.evaluate(t))[1]
        for i in range(0, len(X), 512):
            P, V = model.profiles(X[i:i + 512], rng)
            for j in range(len(P)):
                W = P[j][V[j]] @ X[i + j][:3, :3].T + X[i + j][:3, 3]
                pts_all.append(W)
                pass_ids.append(np.full(len(W), k))
                prof_ids.append(np.full(len(W), n_prof))
                origins.append(X[i + j][:3, 3])
                n_prof += 1
    if not pts_all:
        return {"points": np.zeros((0, 3)), "pass_ids": np.zeros(0, int), "profile_ids": np.zeros(0, int),
                "origins": np.zeros((0, 3)), "profiles": 0}
    return {"points": np.vstack(pts_all), "pass_ids": np.concatenate(pass_ids), "profile_ids": np.concatenate(prof_ids),
            "origins": np.asarray(origins), "profiles": n_prof}


def encode_profile(pts: np.ndarray, valid: np.ndarray) -> tuple[str, str]:
    return (base64.b64encode(np.ascontiguousarray(pts, dtype="<f4").tobytes()).decode(),
            base64.b64encode(valid.astype(np.uint8).tobytes()).decode())


def decode_profile(msg: LaserProfile) -> tuple[np.ndarray, np.ndarray]:
    """Points (n, 3) in the tcp frame and their validity (n,) of a LaserProfile."""
    return msg.decoded()


class ScannerSimulator:
    """Zenoh component: joint states in, LaserProfile out during scan passes."""

    def __init__(self, cell: CellModel, session, seed: int = 0, log=lambda m: None, as_built=None):
        """``as_built`` (:class:`scanner_sim.as_built.AsBuilt`): scan that part, as built and where it
        lies, in place of the cell's nominal workpiece (tasks with their own workpiece stay nominal)."""
        self.cell, self.session, self.log = cell, session, log
        self.as_built = as_built
        self.model = LaserModel(self._scanned(cell))
        self.cells = PlannedCells(cell)
        self.trust = TrustStore.of(cell.config.trust)
        self.models: dict[int, LaserModel] = {id(cell): self.model}
        self.model_of: dict[str, LaserModel] = {}
        self.traj_of: dict[str, Trajectory] = {}
        self.last_t: dict[str, tuple[float, int]] = {}    # per trajectory: time and pass of the last exposure
        self.clock_of: dict[str, tuple[int, float]] = {}   # per trajectory: (stamp_ns, trajectory time) last seen
        self.rng = np.random.default_rng(seed)
        k = CellKeys(cell.cell_id)
        self.period_ns = int(round(1e9 / cell.config.scanner.profile_rate_hz))
        self.windows: dict[str, list] = {}
        self.task_of: dict[str, str] = {}
        self.lock = threading.Lock()
        self.count = 0
        self.lost = 0                 # profiles whose put failed PUT_ATTEMPTS times
        self.pending: list = []
        self.wake = threading.Event()
        self.stopping = threading.Event()
        self.pub = session.declare_publisher(k.profile, congestion_control=zenoh.CongestionControl.BLOCK,
                                             encoding=encoding_for(k.profile))
        self.worker = threading.Thread(target=self._work, name="scanner-sim", daemon=True)
        self.worker.start()
        self.sub_traj = session.declare_subscriber(k.trajectory, self._on_trajectory)
        self.sub_js = session.declare_subscriber(k.joint_states, self._on_state)
        self.token = session.liveliness().declare_token(k.alive(Component.SCANNER))

    def _scanned(self, cell: CellModel) -> CellModel:
        """What the scanner sees of ``cell``: its part as built when one is set and the cell's part is
        the one it was built from (a task may name the cell's own part again, in its own pose)."""
        if self.as_built is None:
            return cell
        nominal = self.cell.workpiece
        if cell.workpiece.name != nominal.name or len(cell.workpiece.vertices) != len(nominal.vertices):
            return cell
        from scancell.scanner_sim.as_built import as_built_cell

        return as_built_cell(cell, self.as_built)

    def _on_trajectory(self, sample) -> None:
        try:
            msg, check = JointTrajectory.from_wire_signed(sample.payload.to_bytes(), self.trust, Role.PLANNER)
            if self.trust.enabled and not check.ok:
                return                        # not the planner's: the robot refuses it too
            cell = self.cells.for_message(msg)
            model = self.models.get(id(cell)) or self.models.setdefault(id(cell), LaserModel(self._scanned(cell)))
            traj = Trajectory.from_message(msg)
            tid = msg.trajectory_id
            with self.lock:
                self.windows[tid] = [tuple(w) for w in msg.scan_windows_s or []]
                self.task_of[tid] = msg.task_id
                self.model_of[tid] = model
                self.traj_of[tid] = traj
                for store in (self.windows, self.task_of, self.model_of, self.traj_of, self.last_t, self.clock_of):
                    while len(store) > 32:
                        store.pop(next(iter(store)))
        except Exception:  # noqa: BLE001 - a malformed trajectory is the robot's to refuse
            return

    def _on_state(self, sample) -> None:
        """Exposures at the profile rate of trajectory time up to this joint state's time, posed by the
        trajectory the robot follows: the scanner is triggered at its own rate, whatever the rate at
        which joint states arrive (a fast simulated clock or a congested link thins the states, not
        the profiles)."""
        try:
            js = JointState.from_wire(sample.payload.to_bytes(), check=False)
        except (PlanError, TypeError):
            return
        tid, t = js.trajectory_id, js.trajectory_time_s
        if tid is None or t is None:
            return
        with self.lock:
            windows = self.windows.get(tid, [])
            traj = self.traj_of.get(tid)
            last = self.last_t.get(tid)
            if traj is None:
                return
            stamp = int(js.stamp_ns)
            prev = self.clock_of.get(tid)
            self.clock_of[tid] = (stamp, t)
            # wall-clock ns per second of trajectory time (the simulation may run faster than real time)
            rate = (stamp - prev[0]) / (t - prev[1]) if prev is not None and t > prev[1] and stamp > prev[0] else 1e9
            period = self.period_ns / 1e9
            times, passes = [], []
            t_from = -np.inf if last is None else last[0] + period
            for i, (a, b) in enumerate(windows):
                lo, hi = max(a, t_from), min(b, t)
                if hi < lo:
                    continue
                n0 = np.ceil((lo - a) / period - 1e-9)
                ts = a + period * np.arange(n0, np.floor((hi - a) / period + 1e-9) + 1)
                times += ts.tolist()
                passes += [i] * len(ts)
            if not times:
                return
            self.last_t[tid] = (times[-1], passes[-1])
            for ti, i in zip(times, passes):
                self.pending.append((stamp - int(round((t - ti) * rate)), ti, tid, self.task_of.get(tid), int(i)))
        self.wake.set()

    def _work(self) -> None:
        """Exposures queued by the joint-state callback, cast in batches (the callback stays short)."""
        while not self.stopping.is_set():
            self.wake.wait(0.05)
            self.wake.clear()
            with self.lock:             # small batches: profiles flow steadily, none waits on a long cast
                batch, self.pending = self.pending[:BATCH], self.pending[BATCH:]
                if self.pending:
                    self.wake.set()
            if not batch:
                continue
            with self.lock:
                model = self.model_of.get(batch[0][2], self.model)
                traj = self.traj_of.get(batch[0][2])
            if traj is None:
                continue
            X_WT = fk_batch(self.cell, traj.evaluate(np.array([b[1] for b in batch])))[1]
            pts, valid = model.profiles(X_WT, self.rng)
            for (stamp, _, tid, task, k), X, p, v in zip(batch, X_WT, pts, valid):
                p64, v64 = encode_profile(p, v)
                msg = LaserProfile(stamp, tid, len(v), p64, v64, tf.to_pose(X), task, k)
                wire = msg.to_wire(check=False)
                for _ in range(PUT_ATTEMPTS):   # a congested or re-opening link: retry before losing the profile
                    try:
                        self.pub.put(wire)
                        self.count += 1
                        break
                    except Exception:  # noqa: BLE001 - zenoh raises its own error type
                        if self.stopping.is_set():
                            return
                        time.sleep(0.1)
                else:
                    self.lost += 1

    @property
    def backlog(self) -> int:
        with self.lock:
            return len(self.pending)

    def close(self) -> None:
        self.stopping.set()
        self.worker.join(5)
        undeclare(self.sub_traj, self.sub_js, self.pub, self.token)
