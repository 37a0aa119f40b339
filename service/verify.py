"""Independent trajectory verifier: checks any B-spline trajectory against limits at 1 ms or finer.

It shares no code with the optimiser's evaluation: positions and derivatives come from scipy's
BSpline, torques from ``pinocchio.rnea`` on the cell's payload model, collisions from the FCL scene.

Stated margin: a kinematic quantity f passes when, at every sample, |f| + dt^2/8 * max|f''| <= limit
(max|f''| over the samples), which bounds the excursion between samples of spacing dt; a torque
passes when its sampled magnitude is within its limit. Collision is checked at every sample and the
clearance at ``clearance_period_s`` must be at least ``clearance_margin_m``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from cell.limits import JointLimits
from service.trajectory import Trajectory


@dataclass(frozen=True)
class Violation:
    kind: str          # position | velocity | acceleration | jerk | torque | rest | start | end | collision
                       # | clearance | scan_speed | shape
    joint: str | None
    t_s: float
    value: float
    limit: float
    bodies: tuple[str, str] | None = None   # for collision: the touching pair

    def describe(self) -> str:
        if self.kind == "collision":
            return f"collision of {self.bodies[0]} with {self.bodies[1]} at t = {self.t_s:.4f} s"
        where = f" of {self.joint}" if self.joint else ""
        return f"{self.kind}{where} at t = {self.t_s:.4f} s: {self.value:.6g} beyond {self.limit:.6g}"

    def to_dict(self) -> dict:
        d = {"kind": self.kind, "joint": self.joint, "t_s": self.t_s, "value": self.value, "limit": self.limit}
        if self.bodies:
            d["bodies"] = list(self.bodies)
        return d


@dataclass
class VerificationReport:
    ok: bool
    period_s: float
    n_samples: int
    violations: list = field(default_factory=list)
    peaks: dict = field(default_factory=dict)
    min_clearance_m: float | None = None

    def summary(self) -> str:
        if self.ok:
            return f"verified: {self.n_samples} samples at {self.period_s * 1e3:g} ms, all limits hold"
        return "; ".join(v.describe() for v in self.violations[:5])

    def to_dict(self) -> dict:
        return {"ok": self.ok, "period_s": self.period_s, "n_samples": self.n_samples,
                "violations": [v.to_dict() for v in self.violations], "min_clearance_m": self.min_clearance_m,
                "peaks": {k: np.asarray(v).tolist() for k, v in self.peaks.items()}}


def _first_exceed(values: np.ndarray, bound: np.ndarray, t: np.ndarray, kind: str, names, limits) -> list[Violation]:
    out = []
    over = values > bound[None, :]
    for j in np.flatnonzero(over.any(axis=0)):
        k = int(np.argmax(over[:, j]))
        out.append(Violation(kind, names[j], float(t[k]), float(values[k, j]), float(limits[j])))
    return out


def certify_clearance(traj: Trajectory, ws, required_m: float, period_s: float = 0.05,
                      tol_m: float = 2e-3) -> tuple[bool, float, float]:
    """Clearance of the trajectory for all t by conservative advancement per checked pair: between
    samples t_k, t_k+1 a pair's distance changes by at most L = W @ (max|qd| (t_k+1 - t_k)), so it is
    at least (d_k + d_k+1 - L) / 2 there; intervals whose bound is below ``required_m`` are bisected.
    Returns (certified, certified lower bound, time of the lowest bound)."""
    t = traj.times(period_s)
    jerk_peak = np.abs(traj.evaluate(traj.times(1e-3), 3)).max(axis=0) * 1.01
    W = ws.collision.spec.pair_weights
    d = [ws.collision.pair_distances(q) for q in traj.evaluate(t)]
    qd = {float(ti): np.abs(v) for ti, v in zip(t, traj.evaluate(t, 1))}

    def rate(a, b):
        # |qd| on [a, b] is at most the larger end value plus (b - a)^2 / 8 max|jerk|
        bound = np.maximum(qd[a], qd[b]) + (b - a) ** 2 / 8.0 * jerk_peak
        return W @ bound

    stack = [(float(t[i]), float(t[i + 1]), d[i], d[i + 1]) for i in range(len(t) - 1)]
    lower, t_low = np.inf, 0.0
    while stack:
        a, b, da, db = stack.pop()
        lb = (da + db - rate(a, b) * (b - a)) / 2.0
        worst_sample = min(da.min(), db.min())
        if worst_sample < required_m:
            return False, max(float(worst_sample), 0.0), float(a if da.min() < db.min() else b)
        if (lb.min() >= required_m and lb.min() >= min(da.min(), db.min()) - tol_m) or (b - a) < 1e-4:
            if lb.min() < lower:
                lower, t_low = float(lb.min()), (a + b) / 2.0
            continue
        m = (a + b) / 2.0
        dm = ws.collision.pair_distances(traj.evaluate([m])[0])
        qd[m] = np.abs(traj.evaluate([m], 1)[0])
        stack += [(a, m, da, dm), (m, b, dm, db)]
    return bool(lower >= required_m), float(max(lower, 0.0)), float(t_low)


def verify(traj: Trajectory, limits: JointLimits, cell=None, period_s: float = 1e-3, start_q=None,
           check_collision: bool = False, clearance_margin_m: float | None = None,
           clearance_period_s: float = 0.01, rest_tol: float = 1e-6, start_tol: float = 1e-6,
           certify_collision: bool = False, scan_windows=None, max_tcp_speed_m_s: float | None = None,
           end_q=None) -> VerificationReport:
    """Check ``traj`` at ``period_s`` (<= 1 ms) against ``limits``; torque and collision need ``cell``.

    ``check_collision`` tests FCL contact at every sample and clearance every ``clearance_period_s``;
    ``certify_collision`` proves clearance >= the margin for all t (:func:`certify_clearance`).
    ``scan_windows`` [(t0, t1), ...] with ``max_tcp_speed_m_s``: the tcp speed (Pinocchio frame
    velocity) at every sample inside a window must stay within it.
    """
    if period_s > 1e-3:
        raise ValueError("the verifier samples at 1 ms or finer")
    names = tuple(cell.joint_names) if cell is not None else tuple(f"joint{i + 1}" for i in range(6))
    viol: list[Violation] = []
    c = np.asarray(traj.control_points)
    k = np.asarray(traj.knots)
    J = c.shape[1] if c.ndim == 2 else 0
    if (traj.degree != 5 or c.ndim != 2 or J != len(names) or len(k) != len(c) + 6 or not np.all(np.isfinite(c))
            or not np.all(np.isfinite(k)) or np.any(np.diff(k) < 0) or abs(k[0]) > 1e-12 or traj.duration_s <= 0):
        return VerificationReport(False, period_s, 0, [Violation("shape", None, 0.0, float("nan"), float("nan"))])
    t = traj.times(period_s)
    d = [traj.evaluate(t, r) for r in range(6)]  # position .. 5th derivative
    dt2 = period_s ** 2 / 8.0
    lo, hi = limits.position_rad[:, 0], limits.position_rad[:, 1]
    slack_q = dt2 * np.abs(d[2]).max(axis=0)
    viol += _first_exceed(d[0] + slack_q, hi, t, "position", names, hi)
    viol += _first_exceed(-(d[0] - slack_q), -lo, t, "position", names, lo)
    peaks = {}
    for r, kind, lim in ((1, "velocity", limits.velocity_rad_s), (2, "acceleration", limits.acceleration_rad_s2),
                         (3, "jerk", limits.jerk_rad_s3)):
        bound = np.abs(d[r]) + dt2 * np.abs(d[r + 2]).max(axis=0)
        peaks[f"{kind}"] = bound.max(axis=0)
        viol += _first_exceed(bound, np.asarray(lim) * (1 + 1e-9), t, kind, names, lim)
    for end, idx in (("start", 0), ("end", -1)):
        for r in (1, 2):
            v = np.abs(d[r][idx])
            if v.max() > rest_tol:
                j = int(np.argmax(v))
                viol.append(Violation("rest", names[j], float(t[idx]), float(v[j]), rest_tol))
    for q_expect, idx, kind in ((start_q, 0, "start"), (end_q, -1, "end")):
        if q_expect is None:
            continue
        dev = np.abs(d[0][idx] - np.asarray(q_expect, dtype=float))
        if dev.max() > start_tol:
            j = int(np.argmax(dev))
            viol.append(Violation(kind, names[j], float(t[idx]), float(d[0][idx][j]), float(np.asarray(q_expect)[j])))
    min_clear = None
    if cell is not None:
        model = cell.pin_model
        data = model.createData()
        tau = np.array([pin.rnea(model, data, q, v, a) for q, v, a in zip(d[0], d[1], d[2])])
        peaks["torque"] = np.abs(tau).max(axis=0)
        viol += _first_exceed(np.abs(tau), np.asarray(limits.torque_nm) * (1 + 1e-9), t, "torque", names,
                              limits.torque_nm)
        margin = cell.config.collision_margin_m if clearance_margin_m is None else clearance_margin_m
        if scan_windows and max_tcp_speed_m_s is not None:
            inside = np.zeros(len(t), dtype=bool)
            for a, b in scan_windows:
                inside |= (t >= a) & (t <= b)
            speeds = np.zeros(len(t))
            for i in np.flatnonzero(inside):
                pin.forwardKinematics(model, data, d[0][i], d[1][i])
                speeds[i] = np.linalg.norm(pin.getFrameVelocity(model, data, cell.tcp_frame,
                                                                pin.LOCAL_WORLD_ALIGNED).linear)
            peaks["tcp_speed"] = np.array([speeds.max()])
            if speeds.max() > max_tcp_speed_m_s * (1 + 1e-9):
                i = int(np.argmax(speeds > max_tcp_speed_m_s * (1 + 1e-9)))
                viol.append(Violation("scan_speed", None, float(t[i]), float(speeds[i]), max_tcp_speed_m_s))
        if certify_collision:
            ok, lower, t_low = certify_clearance(traj, cell.workspace(), margin)
            min_clear = lower
            if not ok:
                viol.append(Violation("clearance", None, t_low, lower, margin))
        if check_collision:
            ws = cell.workspace()
            for ti, q in zip(t, d[0]):
                contact = ws.collision.first_contact(q)
                if contact is not None:
                    viol.append(Violation("collision", None, float(ti), 0.0, 0.0, (contact.body_a, contact.body_b)))
                    break
            tc = traj.times(clearance_period_s)
            clear = ws.collision.clearance_batch(traj.evaluate(tc))
            min_clear = float(clear.min()) if min_clear is None else min(min_clear, float(clear.min()))
            if float(clear.min()) < margin:
                i = int(np.argmin(clear))
                viol.append(Violation("clearance", None, float(tc[i]), min_clear, margin))
    return VerificationReport(not viol, period_s, len(t), viol, peaks, min_clear)
