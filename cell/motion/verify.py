"""Independent trajectory verifier: checks any B-spline trajectory against its limits for all t (the
kinematic ones exactly, torque at 1 ms or finer), its clearance and its scan passes.

It shares no code with the optimiser's evaluation: positions and derivatives come from scipy's
BSpline, torques from Pinocchio's RNEA on the cell's payload model (``pinocchio.rneaInParallel``: every
sample in one C++ call), contacts and clearance from
the python-fcl scene, and the clearance certificate from the smaller of the python-fcl and the coal
distance of each pair (the planner searches with coal alone).

Kinematic limits (position, velocity, acceleration, jerk) hold for all t: the spline is cut into its
polynomial pieces and each quantity's exact extremes are taken over every piece's ends and its
stationary points (the real roots of the next derivative, as companion-matrix eigenvalues). A torque
passes when its magnitude at every 1 ms sample is within its limit. Collision is checked at every sample and the
clearance at ``clearance_period_s`` must be at least ``clearance_margin_m``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin
from numba import njit

from scancell.cell.limits import JointLimits
from scancell.cell.motion.trajectory import Trajectory

if TYPE_CHECKING:
    from scancell.cell.model import CellModel


MIN_KNOT_INTERVAL_S = 1e-3     # interior knots at least this far apart: no degenerate (NaN-derivative) spans
MAX_DURATION_S = 3600.0         # a trajectory longer than this is refused before it is sampled


Peaks = dict[str, np.ndarray]
"""A limit kind (velocity, acceleration, jerk, torque, tcp_speed) to its peak per joint, (J,) SI."""


@dataclass(frozen=True)
class Violation:
    kind: str          # position | velocity | acceleration | jerk | torque | rest | start | end | collision
                       # | clearance | scan_speed | shape | non_finite
    joint: str | None
    t_s: float
    value: float
    limit: float
    bodies: tuple[str, str] | None = None   # for collision: the touching pair
    detail: str = ""                         # for shape: what is wrong with the spline

    def describe(self) -> str:
        if self.kind == "collision" and self.bodies:
            return f"collision of {self.bodies[0]} with {self.bodies[1]} at t = {self.t_s:.4f} s"
        if self.detail:
            return f"{self.kind}: {self.detail}"
        where = f" of {self.joint}" if self.joint else ""
        return f"{self.kind}{where} at t = {self.t_s:.4f} s: {self.value:.6g} beyond {self.limit:.6g}"

    def to_dict(self) -> dict:
        """Plain JSON (a non-finite figure becomes its text, so a refusal can always be sent)."""
        d = {"kind": self.kind, "joint": self.joint, "t_s": _json_number(self.t_s), "value": _json_number(self.value),
             "limit": _json_number(self.limit)}
        if self.bodies:
            d["bodies"] = list(self.bodies)
        if self.detail:
            d["detail"] = self.detail
        return d


def _json_number(x: float):
    return float(x) if np.isfinite(x) else str(x)


def shape_problem(traj: Trajectory, n_joints: int, max_duration_s: float = MAX_DURATION_S) -> str | None:
    """What makes the spline unsafe to sample, or None: degree 5, (m - 6, J) finite control points,
    m finite knots clamped at 0 and T, interior knots strictly increasing by at least
    ``MIN_KNOT_INTERVAL_S``, 0 < T <= ``max_duration_s``. Checked before any number is compared."""
    c = np.asarray(traj.control_points)
    k = np.asarray(traj.knots)
    if traj.degree != 5:
        return f"degree {traj.degree}, expected 5"
    if k.ndim != 1 or c.ndim != 2 or c.shape[1] != n_joints:
        return f"control points of shape {c.shape}, expected (m - 6, {n_joints})"
    if len(k) != len(c) + 6 or len(c) < 6:
        return f"{len(k)} knots for {len(c)} control points; expected control points + 6, at least 12"
    if not np.all(np.isfinite(k)) or not np.all(np.isfinite(c)):
        return "knots and control points must be finite"
    T = float(k[-1])
    if abs(k[0]) > 0.0 or np.any(k[:6] != k[0]) or np.any(k[-6:] != T):
        return "knots must be clamped: six at 0 s and six at the end"
    inner = k[5:-5]
    if np.any(np.diff(inner) < MIN_KNOT_INTERVAL_S):
        i = int(np.argmax(np.diff(inner) < MIN_KNOT_INTERVAL_S))
        return f"knot interval {i} is {inner[i + 1] - inner[i]:.3g} s; intervals must be at least {MIN_KNOT_INTERVAL_S:g} s"
    if not 0.0 < T <= max_duration_s:
        return f"duration {T:.6g} s outside (0, {max_duration_s:g}] s"
    return None


@dataclass(frozen=True)
class PassFigures:
    """What the verifier measured on one scan pass's measured section at 1 ms (the bounds between
    samples included); ``length_m`` and ``profile_spacing_m`` are the planner's, added to its report."""

    index: int
    window_s: tuple[float, float]
    samples: int
    path_deviation_m: float           # tcp from the planned path, at most
    speed_m_s: float                  # the pass speed
    speed_mean_m_s: float
    speed_variation: float            # |speed / pass speed - 1|, at most
    speed_cv: float
    standoff_error_m: float           # |range - standoff| where the laser centre meets the part; NaN if nowhere
    standoff_checked: float           # the share of samples where it does
    length_m: float | None = None
    profile_spacing_m: float | None = None

    def to_dict(self) -> dict:
        d = {k: getattr(self, k) for k in self.__dataclass_fields__ if getattr(self, k) is not None}
        d["window_s"] = [float(v) for v in self.window_s]
        return d

    @staticmethod
    def from_dict(d: dict) -> PassFigures:
        return PassFigures(int(d["index"]), (float(d["window_s"][0]), float(d["window_s"][1])), int(d["samples"]),
                           float(d["path_deviation_m"]), float(d["speed_m_s"]), float(d["speed_mean_m_s"]),
                           float(d["speed_variation"]), float(d["speed_cv"]),
                           float("nan") if d.get("standoff_error_m") is None else float(d["standoff_error_m"]),
                           float(d["standoff_checked"]), d.get("length_m"), d.get("profile_spacing_m"))


@dataclass
class VerificationReport:
    ok: bool
    period_s: float
    n_samples: int
    violations: list[Violation] = field(default_factory=list)
    peaks: Peaks = field(default_factory=dict)
    min_clearance_m: float | None = None
    passes: list[PassFigures] = field(default_factory=list)     # per scan pass: its tracking figures

    def summary(self) -> str:
        if self.ok:
            return f"verified: {self.n_samples} samples at {self.period_s * 1e3:g} ms, all limits hold"
        return "; ".join(v.describe() for v in self.violations[:5])

    def to_dict(self) -> dict:
        return {"ok": self.ok, "period_s": self.period_s, "n_samples": self.n_samples,
                "violations": [v.to_dict() for v in self.violations], "min_clearance_m": self.min_clearance_m,
                "peaks": {k: np.asarray(v).tolist() for k, v in self.peaks.items()},
                "passes": [p.to_dict() for p in self.passes]}


def _first_exceed(values: np.ndarray, bound: np.ndarray, t: np.ndarray, kind: str, names, limits) -> list[Violation]:
    out = []
    over = values > bound[None, :]
    for j in np.flatnonzero(over.any(axis=0)):
        k = int(np.argmax(over[:, j]))
        out.append(Violation(kind, names[j], float(t[k]), float(values[k, j]), float(limits[j])))
    return out


def _exceed_at(peak: np.ndarray, at: np.ndarray, bound: np.ndarray, kind: str, names, limits) -> list[Violation]:
    """A violation per joint whose exact peak (J,) at times ``at`` is beyond ``bound``."""
    return [Violation(kind, names[j], float(at[j]), float(peak[j]), float(limits[j]))
            for j in np.flatnonzero(peak > bound)]


def joint_torques(model: pin.Model, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
    """(N, nv) inverse-dynamics torques of N samples (N, nq), (N, nv), (N, nv) by Pinocchio's RNEA, all
    samples in one call on one thread (the thread policy: numerics single-threaded in a worker)."""
    pool = pin.ModelPool(model, 1)
    return np.asarray(pin.rneaInParallel(1, pool, np.asfortranarray(q.T), np.asfortranarray(qd.T),
                                         np.asfortranarray(qdd.T))).T


def piecewise(traj: Trajectory) -> tuple[np.ndarray, np.ndarray]:
    """The spline as polynomial pieces: breakpoints x (P+1,) and coefficients C (6, P, J), highest
    power first in the local time s = t - x_i (scipy's PPoly convention), from the B-spline's
    derivatives at each piece's start."""
    k = traj.degree
    x = np.unique(traj.knots)
    bs = traj.bspline
    left = x[:-1]
    C = np.empty((k + 1, len(left), traj.control_points.shape[1]))
    fact = 1.0
    for r in range(k + 1):
        C[k - r] = bs(left, nu=r) / fact
        fact *= r + 1
    return x, C


def _derivative(C: np.ndarray, r: int) -> np.ndarray:
    """Coefficients (deg - r + 1, P, J) of the r-th derivative of the pieces C (deg + 1, P, J)."""
    for _ in range(r):
        n = C.shape[0] - 1
        C = C[:-1] * np.arange(n, 0, -1)[:, None, None]
    return C


def _horner(C: np.ndarray, s: np.ndarray) -> np.ndarray:
    """The pieces C (deg + 1, P, J) at local times s (n, P, J)."""
    out = np.broadcast_to(C[0], s.shape).copy()
    for c in C[1:]:
        out = out * s + c
    return out


def _stationary(D: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Candidate local times (n, P, J) in [0, h] where the pieces D (deg + 1, P, J) may be extreme: the
    real parts of every root of their derivative (companion-matrix eigenvalues, in u = s / h so the
    coefficients are of one scale) clipped into the piece. A derivative whose leading coefficients
    vanish is solved at the degree it has."""
    E = _derivative(D, 1)                               # roots of E: stationary points of D
    n = E.shape[0] - 1
    P, J = E.shape[1:]
    if n < 1:
        return np.zeros((0, P, J))
    U = E * (h[None, :, None] ** np.arange(n, -1, -1)[:, None, None])     # E(h u) in u
    U = U.reshape(n + 1, -1).T                                             # (P J, n + 1)
    scale = np.abs(U).max(axis=1, keepdims=True)
    U = np.where(scale > 0, U / np.where(scale > 0, scale, 1.0), 0.0)
    roots = np.full((U.shape[0], n), 0.5)
    lead = np.argmax(np.abs(U) > 1e-12, axis=1)         # the first coefficient that counts
    for first in np.unique(lead):
        deg = n - int(first)
        rows = np.flatnonzero((lead == first) & (np.abs(U).max(axis=1) > 0))
        if deg < 1 or len(rows) == 0:
            continue
        a = U[rows, first:]
        comp = np.zeros((len(rows), deg, deg))
        comp[:, 0, :] = -a[:, 1:] / a[:, :1]
        comp[:, np.arange(1, deg), np.arange(deg - 1)] = 1.0
        roots[rows, :deg] = np.linalg.eigvals(comp).real
    u = np.clip(roots, 0.0, 1.0)
    return (u * np.repeat(h, J)[:, None]).T.reshape(n, P, J)


def _candidates(x: np.ndarray, C: np.ndarray, r: int) -> tuple[np.ndarray, np.ndarray]:
    """The r-th derivative of the pieces (x, C) at every candidate for an extreme, each piece's two
    ends and the stationary points inside it: values and times, (n, P, J) each."""
    D = _derivative(C, r)
    h = np.diff(x)
    P, J = D.shape[1:]
    s = np.concatenate([np.zeros((1, P, J)), np.broadcast_to(h[None, :, None], (1, P, J)), _stationary(D, h)])
    return _horner(D, s), s + x[:-1][None, :, None]


def exact_extremes(x: np.ndarray, C: np.ndarray, r: int, candidates: tuple | None = None
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The exact minimum and maximum over all t of the r-th derivative of the pieces (x, C), per
    joint, with their times: (min (J,), t_min (J,), max (J,), t_max (J,)). ``candidates``: that
    derivative's :func:`_candidates`, when the caller has them."""
    v, t = candidates if candidates is not None else _candidates(x, C, r)
    J = v.shape[2]
    v2, t2 = v.reshape(-1, J), t.reshape(-1, J)
    lo, hi = np.argmin(v2, axis=0), np.argmax(v2, axis=0)
    cols = np.arange(J)
    return v2[lo, cols], t2[lo, cols], v2[hi, cols], t2[hi, cols]


def piece_peaks(x: np.ndarray, C: np.ndarray, r: int, candidates: tuple | None = None) -> np.ndarray:
    """(P, J) the exact largest magnitude of the r-th derivative on each piece (``candidates`` as in
    :func:`exact_extremes`)."""
    return np.abs((candidates if candidates is not None else _candidates(x, C, r))[0]).max(axis=0)


def certify_clearance(traj: Trajectory, ws, required_m: float, tol_m: float = 1e-2,
                      max_step_s: float = 0.25, min_step_s: float = 1e-3, pieces: tuple | None = None,
                      v_peak: np.ndarray | None = None) -> tuple[bool, float, float]:
    """Clearance of the trajectory for all t by conservative advancement per checked pair.

    Between times a < b a pair's distance changes by at most L = W @ (max|qd| on [a, b]) (b - a), the
    velocity bound being the exact peak of the polynomial pieces [a, b] meets, so it is at least
    (d_a + d_b - L) / 2 there. The samples advance by the step that keeps the nearest pair above
    ``required_m`` (from ``min_step_s`` to ``max_step_s``: dense near obstacles, sparse away from
    them); an interval is bisected while its bound is below ``required_m`` or more than ``tol_m``
    below the smallest distance sampled anywhere, so the certified lower bound is within ``tol_m``
    of the true minimum. ``pieces`` (x, C) and ``v_peak`` (P, J): :func:`piecewise` and the pieces'
    velocity peaks, when the caller has them. Returns (certified, certified lower bound, time of the
    lowest bound)."""
    x, C = piecewise(traj) if pieces is None else pieces
    if v_peak is None:
        v_peak = piece_peaks(x, C, 1)                 # (P, J)
    W = ws.collision.spec.pair_weights
    T, P = traj.duration_s, len(x) - 1

    def rate(a: float, b: float) -> np.ndarray:
        i0 = min(max(int(np.searchsorted(x, a, side="right")) - 1, 0), P - 1)
        i1 = min(max(int(np.searchsorted(x, b, side="left")) - 1, i0), P - 1)
        return W @ v_peak[i0:i1 + 1].max(axis=0)

    def dist(t: float) -> np.ndarray:
        return ws.collision.checked_pair_distances(traj.evaluate([t])[0])

    times, dists = [0.0], [dist(0.0)]
    floor = float(dists[0].min())                      # the smallest distance sampled, lowered as found
    while times[-1] < T:
        a, da = times[-1], dists[-1]
        if da.min() < required_m:
            return False, max(float(da.min()), 0.0), a
        r = rate(a, min(a + max_step_s, T))
        target = max(required_m, floor - tol_m)        # the step that keeps the nearest pair above it
        step = 2.0 * np.min(np.where(r > 0, (da - target) / np.where(r > 0, r, 1.0), np.inf))
        b = min(a + float(np.clip(step, min_step_s, max_step_s)), T)
        if T - b < min_step_s:
            b = T
        times.append(b)
        dists.append(dist(b))
        floor = min(floor, float(dists[-1].min()))
    stack = [(times[i], times[i + 1], dists[i], dists[i + 1]) for i in range(len(times) - 1)]
    lower, t_low = np.inf, 0.0
    while stack:
        a, b, da, db = stack.pop()
        lb = (da + db - rate(a, b) * (b - a)) / 2.0
        worst_sample = min(da.min(), db.min())
        if worst_sample < required_m:
            return False, max(float(worst_sample), 0.0), float(a if da.min() < db.min() else b)
        if (lb.min() >= required_m and lb.min() >= floor - tol_m) or (b - a) < 1e-4:
            if lb.min() < lower:
                lower, t_low = float(lb.min()), (a + b) / 2.0
            continue
        m = (a + b) / 2.0
        dm = dist(m)
        floor = min(floor, float(dm.min()))
        stack += [(a, m, da, dm), (m, b, dm, db)]
    return bool(lower >= required_m), float(max(lower, 0.0)), float(t_low)


def verify(traj: Trajectory, limits: JointLimits, cell: CellModel | None = None, period_s: float = 1e-3, start_q=None,
           check_collision: bool = False, clearance_margin_m: float | None = None,
           clearance_period_s: float = 0.01, rest_tol: float = 1e-6, start_tol: float = 1e-6,
           certify_collision: bool = False, scan_windows=None, max_tcp_speed_m_s: float | None = None,
           end_q=None, passes=None) -> VerificationReport:
    """Check ``traj`` at ``period_s`` (<= 1 ms) against ``limits``; torque and collision need ``cell``.

    ``check_collision`` tests FCL contact at every sample and clearance every ``clearance_period_s``;
    ``certify_collision`` proves clearance >= the margin for all t (:func:`certify_clearance`).
    ``scan_windows`` [(t0, t1), ...] with ``max_tcp_speed_m_s``: the tcp speed (Pinocchio frame
    velocity) at every sample inside a window must stay within it.
    ``passes`` (:class:`PassSpec`): path, speed and standoff of each measured section (:func:`verify_passes`).
    """
    if period_s > 1e-3:
        raise ValueError("the verifier samples at 1 ms or finer")
    names = tuple(cell.joint_names) if cell is not None else tuple(f"joint{i + 1}" for i in range(6))
    viol: list[Violation] = []
    problem = shape_problem(traj, len(names))
    if problem is not None:
        return VerificationReport(False, period_s, 0, [Violation("shape", None, 0.0, 0.0, 0.0, detail=problem)])
    t = traj.times(period_s)
    d = [traj.evaluate(t, r) for r in range(3)]  # position, velocity, acceleration at the samples
    x, C = piecewise(traj)
    if not (np.all(np.isfinite(C)) and all(np.all(np.isfinite(v)) for v in d)):
        bad = next((r for r in range(3) if not np.all(np.isfinite(d[r]))), 0)
        at = int(np.argmax(~np.all(np.isfinite(d[bad]), axis=1))) if not np.all(np.isfinite(d[bad])) else 0
        return VerificationReport(False, period_s, len(t), [Violation(
            "non_finite", None, float(t[at]), 0.0, 0.0, detail=f"derivative {bad} is not finite at t = {t[at]:.4f} s")])
    lo, hi = limits.position_rad[:, 0], limits.position_rad[:, 1]
    q_min, t_min, q_max, t_max = exact_extremes(x, C, 0)
    viol += _exceed_at(q_max, t_max, hi, "position", names, hi)
    viol += _exceed_at(-q_min, t_min, -lo, "position", names, lo)
    peaks = {}
    v_peak = None
    for r, kind, lim in ((1, "velocity", limits.velocity_rad_s), (2, "acceleration", limits.acceleration_rad_s2),
                         (3, "jerk", limits.jerk_rad_s3)):
        cand = _candidates(x, C, r)
        if r == 1:
            v_peak = piece_peaks(x, C, r, cand)             # for the clearance certificate
        v_min, tv_min, v_max, tv_max = exact_extremes(x, C, r, cand)
        below = -v_min > v_max
        peak, t_peak = np.where(below, -v_min, v_max), np.where(below, tv_min, tv_max)
        peaks[f"{kind}"] = peak
        viol += _exceed_at(peak, t_peak, np.asarray(lim) * (1 + 1e-9), kind, names, lim)
    for _end, idx in (("start", 0), ("end", -1)):
        for r in (1, 2):
            v = np.abs(d[r][idx])
            if v.max() > rest_tol:
                j = int(np.argmax(v))
                viol.append(Violation("rest", names[j], float(t[idx]), float(v[j]), rest_tol))
    for q_expect, idx, kind in ((start_q, 0, "start"), (end_q, -1, "end")):
        if q_expect is None:
            continue
        dev = np.abs(d[0][idx] - np.asarray(q_expect, dtype=float))
        if not dev.max() <= start_tol:                  # a NaN in the expected joints fails too
            dev = np.where(np.isfinite(dev), dev, np.inf)
            j = int(np.argmax(dev))
            viol.append(Violation(kind, names[j], float(t[idx]), float(d[0][idx][j]), float(np.asarray(q_expect)[j])))
    min_clear = None
    motions: dict = {}               # a scan window's samples and tcp motion, shared by the speed and pass checks
    if cell is not None:
        tau = joint_torques(cell.pin_model, d[0], d[1], d[2])
        peaks["torque"] = np.abs(tau).max(axis=0)
        viol += _first_exceed(np.abs(tau), np.asarray(limits.torque_nm) * (1 + 1e-9), t, "torque", names,
                              limits.torque_nm)
        margin = cell.config.collision_margin_m if clearance_margin_m is None else clearance_margin_m
        if scan_windows and max_tcp_speed_m_s is not None:
            top, t_top = 0.0, 0.0
            for window in scan_windows:
                w_key = (float(window[0]), float(window[1]))
                if w_key not in motions and 0.0 <= w_key[0] < w_key[1] <= traj.duration_s + 1e-9:
                    tw = pass_times(w_key, period_s)
                    motions[w_key] = (tw, *tcp_motion(traj, cell, tw))
                if w_key in motions:
                    tw, _, _, vw = motions[w_key]
                    sp = np.linalg.norm(vw, axis=1)
                    if sp.max() > top:
                        top, t_top = float(sp.max()), float(tw[int(np.argmax(sp))])
            peaks["tcp_speed"] = np.array([top])
            if top > max_tcp_speed_m_s * (1 + 1e-9):
                viol.append(Violation("scan_speed", None, t_top, top, max_tcp_speed_m_s))
        if certify_collision:
            ok, lower, t_low = certify_clearance(traj, cell.workspace(), margin, pieces=(x, C), v_peak=v_peak)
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
                w = int(np.argmin(clear))
                viol.append(Violation("clearance", None, float(tc[w]), min_clear, margin))
    figures: list[PassFigures] = []
    if passes and cell is not None:
        more, figures = verify_passes(traj, cell, passes, period_s, motions=motions)
        viol += more
    return VerificationReport(not viol, period_s, len(t), viol, peaks, min_clear, figures)


def simplify_path(path: np.ndarray, tol_m: float = 1e-5) -> np.ndarray:
    """Ramer-Douglas-Peucker: the fewest points of ``path`` (M, 3) whose polyline stays within
    ``tol_m`` of it (for the wire: straight passes keep two points)."""
    keep = np.zeros(len(path), bool)
    keep[[0, -1]] = True
    stack = [(0, len(path) - 1)]
    while stack:
        a, b = stack.pop()
        if b - a < 2:
            continue
        seg = path[b] - path[a]
        r = path[a + 1:b] - path[a]
        L2 = seg @ seg
        t = np.clip(r @ seg / L2, 0.0, 1.0) if L2 > 0 else np.zeros(len(r))
        d = np.linalg.norm(r - t[:, None] * seg, axis=1)
        k = int(np.argmax(d))
        if d[k] > tol_m:
            keep[a + 1 + k] = True
            stack += [(a, a + 1 + k), (a + 1 + k, b)]
    return path[keep]


@njit(cache=True, nogil=True)
def _polyline_distances(points, line, out):  # pragma: no cover
    for i in range(points.shape[0]):
        best = np.inf
        for k in range(line.shape[0] - 1):
            ab0, ab1, ab2 = line[k + 1, 0] - line[k, 0], line[k + 1, 1] - line[k, 1], line[k + 1, 2] - line[k, 2]
            p0, p1, p2 = points[i, 0] - line[k, 0], points[i, 1] - line[k, 1], points[i, 2] - line[k, 2]
            L2 = ab0 * ab0 + ab1 * ab1 + ab2 * ab2
            u = (p0 * ab0 + p1 * ab1 + p2 * ab2) / L2 if L2 > 0.0 else 0.0
            u = min(max(u, 0.0), 1.0)
            d0, d1, d2 = p0 - u * ab0, p1 - u * ab1, p2 - u * ab2
            best = min(best, d0 * d0 + d1 * d1 + d2 * d2)
        out[i] = np.sqrt(best)


def distance_to_polyline(points: np.ndarray, line: np.ndarray) -> np.ndarray:
    """(N,) distance of points (N, 3) to the polyline ``line`` (M, 3), every segment tried (compiled)."""
    points, line = np.ascontiguousarray(points, float), np.ascontiguousarray(line, float)
    out = np.full(len(points), np.inf)
    if len(line) == 1:
        return np.linalg.norm(points - line[0], axis=1)
    if len(line) > 1:
        _polyline_distances(points, line, out)
    return out


def pass_times(window_s: tuple[float, float], period_s: float) -> np.ndarray:
    """A measured section's samples: from its start at ``period_s`` to its end."""
    t0, t1 = window_s
    t = np.arange(t0, t1 + 1e-12, period_s)
    return t if len(t) >= 2 else np.array([t0, t1])


def tcp_motion(traj: Trajectory, cell: CellModel, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The tcp at times t by Pinocchio's kinematics: its position, z axis and linear velocity in world,
    (N, 3) each."""
    model = cell.pin_model
    data = model.createData()
    q, qd = traj.evaluate(t, 0), traj.evaluate(t, 1)
    fid = cell.tcp_frame
    p = np.empty((len(t), 3))
    z = np.empty((len(t), 3))
    v = np.empty((len(t), 3))
    frame = pin.LOCAL_WORLD_ALIGNED
    for i in range(len(t)):
        pin.forwardKinematics(model, data, q[i], qd[i])
        M = pin.updateFramePlacement(model, data, fid)
        p[i] = M.translation
        z[i] = M.rotation[:, 2]
        v[i] = pin.getFrameVelocity(model, data, fid, frame).linear
    R, o = cell.X_WB[:3, :3], cell.X_WB[:3, 3]
    return p @ R.T + o, z @ R.T, v @ R.T


def verify_passes(traj: Trajectory, cell: CellModel, passes, period_s: float = 1e-3,
                  scene=None, motions: dict | None = None) -> tuple[list, list[PassFigures]]:
    """Check every pass's measured section at ``period_s`` (<= 1 ms) with Pinocchio kinematics and
    open3d ray casting: (violations, per-pass figures). ``motions``: the windows' samples and tcp motion
    already computed ({window: (t, p, z, v)}, as :func:`verify` shares them with its speed check).

    Stated bounds between samples: the path deviation is raised by max|v| dt / 2 (the tcp moves at
    most that far from a sample), the speed deviation by max|d|v|| / 2 between neighbouring samples.
    The standoff is the range along the tcp z axis to the workpiece where the laser centre meets a
    surface of the region's slope, at every sample."""
    from scancell.cell.raycast import CellScene

    if period_s > 1e-3:
        raise ValueError("the verifier samples at 1 ms or finer")
    scene = scene or CellScene(cell)
    viol: list[Violation] = []
    figures: list[PassFigures] = []
    for k, ps in enumerate(passes):
        t0, t1 = ps.window_s
        if not 0.0 <= t0 < t1 <= traj.duration_s + 1e-9:
            viol.append(Violation("shape", None, float(t0), 0.0, 0.0, detail=f"pass {k}'s window [{t0:.6g}, "
                                  f"{t1:.6g}] s is not an interval inside the trajectory's {traj.duration_s:.6g} s"))
            nan = float("nan")            # nothing measured: the window is not the trajectory's
            figures.append(PassFigures(k, (float(t0), float(t1)), 0, nan, float(ps.speed_m_s), nan, nan, nan, nan, 0.0))
            continue
        known = (motions or {}).get((float(t0), float(t1)))
        if known is not None:
            t, p, z, v = known
        else:
            t = pass_times(ps.window_s, period_s)
            p, z, v = tcp_motion(traj, cell, t)
        speed = np.linalg.norm(v, axis=1)
        dt = float(np.diff(t).max())
        dev = distance_to_polyline(p, ps.path_m) + speed.max() * dt / 2.0
        rel = np.abs(speed / ps.speed_m_s - 1.0) + np.abs(np.diff(speed)).max(initial=0.0) / 2.0 / ps.speed_m_s
        hit = scene.cast(p, z)
        r = hit["t_hit"].astype(float)
        n = hit["primitive_normals"].astype(float)
        on = (hit["geometry_ids"] == scene.wp_id) & np.isfinite(r) & \
            (-(n * z).sum(axis=1) >= np.cos(np.radians(ps.max_normal_angle_deg)))
        stand = np.abs(r - ps.standoff_m)
        stand_max = float(stand[on].max()) if on.any() else float("nan")
        fig = PassFigures(k, (float(t0), float(t1)), int(len(t)), float(dev.max()), float(ps.speed_m_s),
                          float(speed.mean()), float(rel.max()), float(speed.std() / max(speed.mean(), 1e-12)),
                          stand_max, float(on.mean()))
        figures.append(fig)
        if not np.all(np.isfinite(dev)) or dev.max() > ps.path_tolerance_m:
            i = int(np.nanargmax(np.where(np.isfinite(dev), dev, np.inf)))
            viol.append(Violation("path", None, float(t[i]), float(dev[i]), ps.path_tolerance_m))
        if not np.all(np.isfinite(rel)) or rel.max() > ps.speed_tolerance:
            i = int(np.nanargmax(np.where(np.isfinite(rel), rel, np.inf)))
            viol.append(Violation("pass_speed", None, float(t[i]), float(speed[i]), ps.speed_m_s))
        if on.any() and stand_max > ps.standoff_tolerance_m:
            i = int(np.flatnonzero(on)[np.argmax(stand[on])])
            viol.append(Violation("standoff", None, float(t[i]), float(r[i]), ps.standoff_m))
    return viol, figures
