"""The timing problem: choose segment durations h (n,) of the quintic spline through fixed via-points.

Objectives (DESIGN §4): time F1 = sum(h) [s]; jerk F2 = sum_j sqrt(1/T int jerk_j^2 dt) [deg/s^3]
(the paper's eq. 12); energy F3 = sum_j int |tau_j qd_j| dt [J] (eq. 13, rigid-body inverse dynamics
with the scanner payload), or the ``motor`` model (:mod:`service.energy`).

Constraints hold for all t, not only at samples:
- jerk is quadratic per segment, acceleration cubic and velocity quartic: their peaks are computed
  exactly (ends, vertex of the jerk, real roots of the jerk and of the acceleration);
- position is sampled at spacing d = h/S including the segment ends, plus the interpolation bound
  d^2/8 * max|q''| (the exact acceleration peak of that segment): an upper bound of the true range;
- torque is sampled at the same points with a relative margin (the verifier checks it at 1 ms).

Beyond the joint limits the problem composes :class:`SegmentConstraint` objects: the collision tube
around certified chords and, for scan tasks, the tracking of each measured section (path and speed)
and its speed ceiling. The decision vector maps to the durations through a :class:`VariableMap`
(a scan pass's segments share its pace, a transition's its duration).

Everything is evaluated for a whole population (P, m) at once.
"""
from __future__ import annotations

from typing import Any

from dataclasses import dataclass, field, fields
from functools import cached_property

import numpy as np

from numba import njit, prange

from scancell.cell import threads
from scancell.cell.dynamics import rnea_point
from scancell.cell.kinematics import tcp_state
from scancell.cell.limits import JointLimits
from scancell.cell.motion import spline
from scancell.service.planning.energy import EnergyModel



@dataclass(frozen=True)
class TimingProblem:
    """Via-points (n+1, J), joint limits, bounds (m,) of the decision variables and evaluation settings.

    The decision vector x (m,) gives the segment durations h (n,) through ``variables``: segment i
    lasts ``coeff[i] * x[var[i]]``. By default every segment is its own variable (m = n, h = x); a
    scan pass shares one variable, its pace (s/m), over all its segments (see :mod:`service.scan_path`).
    ``constraints`` are the per-segment constraints beyond the joint limits (:class:`SegmentConstraint`).
    """

    via_points: np.ndarray
    limits: JointLimits
    lower_s: np.ndarray
    upper_s: np.ndarray
    rnea_params: Any
    energy: EnergyModel
    samples_per_segment: int = 8
    torque_margin: float = 0.05        # sampled torque times (1 + margin) must stay within the limit
    kinematic_margin: float = 1e-3     # planned peaks stay below (1 - margin) x limit, so the verifier's
                                       # inter-sample bound at 1 ms never flips a tight constraint
    name: str = "timing"
    constraints: tuple = ()
    variables: "VariableMap | None" = None

    @property
    def n_segments(self) -> int:
        return self.via_points.shape[0] - 1

    @property
    def n_variables(self) -> int:
        return self.n_segments if self.variables is None else self.variables.n

    @property
    def extra_kinds(self) -> tuple[str, ...]:
        return tuple(c.kind for c in self.constraints)

    @property
    def n_constraints(self) -> int:
        return len(KINDS) * self.via_points.shape[1] + len(self.constraints)

    @property
    def time_weights(self) -> np.ndarray:
        """(m,) w with total time w @ x."""
        if self.variables is None:
            return np.ones(self.n_segments)
        return np.bincount(self.variables.var, self.variables.coeff, minlength=self.variables.n)

    def durations(self, X: np.ndarray) -> np.ndarray:
        """Segment durations (P, n) of decision vectors X (P, m)."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        return X if self.variables is None else self.variables.durations(X)

    def variables_from(self, h: np.ndarray) -> np.ndarray:
        """The decision vector (m,) whose segments last at least h (n,) each."""
        return np.asarray(h, float) if self.variables is None else self.variables.covering(h)

    def evaluate(self, x: np.ndarray, samples_per_segment: int | None = None) -> "Evaluation":
        return evaluate(self, np.atleast_2d(np.asarray(x, dtype=float)),
                        samples_per_segment or self.samples_per_segment)


@dataclass(frozen=True)
class VariableMap:
    """Segment i lasts ``coeff[i] * x[var[i]]``; ``n`` variables."""

    var: np.ndarray       # (n_segments,) int
    coeff: np.ndarray     # (n_segments,)
    n: int

    def durations(self, X: np.ndarray) -> np.ndarray:
        return X[:, self.var] * self.coeff[None, :]

    def covering(self, h: np.ndarray) -> np.ndarray:
        x = np.zeros(self.n)
        np.maximum.at(x, self.var, np.asarray(h, float) / self.coeff)
        return x

    def per_variable_max(self, A: np.ndarray) -> np.ndarray:
        """(P, m) the largest of per-segment values A (P, n) over each variable's segments."""
        out = np.full((A.shape[0], self.n), -np.inf)
        for k in range(self.n):
            m = self.var == k
            if m.any():
                out[:, k] = A[:, m].max(axis=1)
        return out


@dataclass(frozen=True)
class SegmentPeaks:
    """What the kernels find per individual, segment and joint (P, n, J): exact |qd|, |qdd| and
    |qddd| peaks, upper and lower position bounds (samples plus the interpolation bound), sampled |tau|."""

    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray
    q_max: np.ndarray
    q_min: np.ndarray
    torque: np.ndarray


class JointConstraint:
    """A per-joint limit, g (P, n, J) <= 0 when it holds for all t on the segment; ``order`` is how
    g + 1 scales with 1 / duration (the anchor's rebalancing uses it). The verifier checks the same
    limit independently at 1 ms (:func:`scancell.cell.motion.verify.verify`, ``kind``)."""

    kind: str = "joint"
    order: float = 0.0

    def evaluate(self, problem: "TimingProblem", peaks: SegmentPeaks) -> np.ndarray:
        raise NotImplementedError


class PositionRange(JointConstraint):
    kind, order = "position", 0.0

    def evaluate(self, problem, peaks):
        lo, hi = problem.limits.position_rad[:, 0], problem.limits.position_rad[:, 1]
        return np.maximum(peaks.q_max - hi, lo - peaks.q_min) / ((hi - lo) / 2.0) + problem.kinematic_margin


@dataclass(frozen=True)
class KinematicLimit(JointConstraint):
    """The exact per-segment peak of a derivative (``SegmentPeaks.<kind>``) stays below
    (1 - kinematic margin) x its limit (``JointLimits.<limit>``); g + 1 scales as 1 / h^order."""

    limit: str
    kind: str = "kinematic"
    order: float = 1.0

    def evaluate(self, problem, peaks):
        return getattr(peaks, self.kind) / ((1.0 - problem.kinematic_margin) * getattr(problem.limits, self.limit)) - 1.0


class TorqueLimit(JointConstraint):
    """Sampled torque with a relative margin (the peak between samples is not bounded exactly)."""

    kind, order = "torque", 2.0

    def evaluate(self, problem, peaks):
        return peaks.torque * (1.0 + problem.torque_margin) / problem.limits.torque_nm - 1.0


JOINT_LIMITS: tuple[JointConstraint, ...] = (
    PositionRange(), KinematicLimit("velocity_rad_s", kind="velocity", order=1.0),
    KinematicLimit("acceleration_rad_s2", kind="acceleration", order=2.0),
    KinematicLimit("jerk_rad_s3", kind="jerk", order=3.0), TorqueLimit())
KINDS = tuple(c.kind for c in JOINT_LIMITS)


@dataclass(frozen=True)
class Samples:
    """What a constraint sees of a population: durations H (P, n), decision vectors X (P, m), the
    sample fractions u (S+1,), sampled q, qd, qdd (P, n, S+1, J), the exact per-segment acceleration
    peaks (P, n, J) and the position interpolation factor d2 (P, n, 1)."""

    H: np.ndarray
    X: np.ndarray
    u: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    acc_peak: np.ndarray
    d2: np.ndarray
    spline: Any = None          # the population's spline (service.spline.PiecewiseQuintic), for finer sampling


class SegmentConstraint:
    """A constraint per segment, g (P, n) <= 0 when it holds; ``order`` is how g + 1 scales with
    1 / duration (0 when it does not scale monotonically), used to rebalance the anchor."""

    kind: str = "constraint"
    order: float = 0.0

    def evaluate(self, problem: TimingProblem, s: Samples) -> tuple[np.ndarray, dict]:
        raise NotImplementedError


@dataclass(frozen=True)
class ClearanceTube(SegmentConstraint):
    """Per segment i and checked pair k the chord is certified ``pair_clearance_m[i, k]`` clear; the
    spline's deviation dq from the chord changes that pair's distance by at most
    ``pair_weights[i, k] @ |dq| + |dq| @ pair_quadratic[k] @ |dq|`` (see
    cell.collision.CollisionWorkspace.segment_weights), and the result must stay >= ``margin_m``."""

    pair_clearance_m: np.ndarray     # (n, pairs)
    pair_weights: np.ndarray         # (n, pairs, J)
    pair_quadratic: np.ndarray       # (pairs, J, J)
    margin_m: float
    kind: str = "clearance"

    def evaluate(self, problem, s):
        bound = np.empty(s.H.shape)                                               # (P, n)
        order, linear, quadratic = self._pruning
        _tube_kernel(s.q, np.ascontiguousarray(problem.via_points), s.u, np.ascontiguousarray(s.d2[..., 0]),
                     np.ascontiguousarray(s.acc_peak), self.pair_clearance_m, self.pair_weights,
                     self.pair_quadratic, order, linear, quadratic, bound)
        return (self.margin_m - bound) / 0.01, {"clearance_bound_m": bound}

    @cached_property
    def _pruning(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per segment the pairs by increasing clearance (n, pairs), and what bounds each pair's loss for
        a deviation of at most d in every joint: linear[i, k] d + quadratic[k] d^2."""
        order = np.ascontiguousarray(np.argsort(self.pair_clearance_m, axis=1, kind="stable"))
        linear = np.ascontiguousarray(np.abs(self.pair_weights).sum(axis=2))
        quadratic = np.ascontiguousarray(np.abs(self.pair_quadratic).sum(axis=(1, 2)))
        return order, linear, quadratic


@njit(cache=True, nogil=True)
def _tube_kernel(q, Q, u, d2, acc_peak, clearance, weights, quad, order, linear, quadratic, out):  # pragma: no cover
    """out (P, n): per individual and segment the least over pairs k of clearance[i, k] - w.dev -
    dev.U.dev, where dev (J,) bounds the spline's deviation from the chord Q[i] -> Q[i+1] for all t:
    the largest sampled deviation (samples q (P, n, S+1, J) at fractions u) plus d2 (P, n) times
    the segment's acceleration peak (P, n, J). Pairs go by increasing clearance (``order``); one whose
    loss bound (``linear``, ``quadratic`` at the largest deviation) cannot bring it below the least so
    far is skipped, and the rest once the nearest remaining pair's clearance, less the largest bound,
    is no lower: the least is the same as over every pair. A segment with a NaN sample or peak is NaN."""
    P, n, S1, J = q.shape
    K = clearance.shape[1]
    dev = np.empty(J)
    qmax = 0.0
    for k in range(K):
        qmax = max(qmax, quadratic[k])
    for p in range(P):
        for i in range(n):
            dmax = 0.0
            finite = True
            for j in range(J):
                a = Q[i, j]
                b = Q[i + 1, j] - a
                m = 0.0
                for k in range(S1):
                    d = abs(q[p, i, k, j] - (a + u[k] * b))
                    if d > m:
                        m = d
                    elif d != d:
                        finite = False
                dev[j] = m + d2[p, i] * acc_peak[p, i, j]
                if dev[j] != dev[j]:
                    finite = False
                dmax = max(dmax, dev[j])
            if not finite:
                out[p, i] = np.nan          # a NaN sample or peak bounds nothing: never a clear segment
                continue
            lmax = 0.0
            for k in range(K):
                lmax = max(lmax, linear[i, k])
            worst = lmax * dmax + qmax * dmax * dmax
            best = 1e300
            for r in range(K):
                k = order[i, r]
                v = clearance[i, k]
                if v - worst >= best:
                    break
                if v - (linear[i, k] * dmax + quadratic[k] * dmax * dmax) >= best:
                    continue
                for j in range(J):
                    t = weights[i, k, j]
                    for m in range(J):
                        t += quad[k, j, m] * dev[m]
                    v -= t * dev[j]
                if v < best:
                    best = v
            out[p, i] = best


@dataclass(frozen=True)
class PassSpeedCeiling(SegmentConstraint):
    """A pass's speed 1 / pace, raised by the tracking tolerance, stays within profile rate x spacing."""

    segments: np.ndarray             # (k,) measured segments
    pace_var: np.ndarray             # (k,)
    max_m_s: float
    speed_tol: np.ndarray            # (k,)
    kind: str = "pass_speed"
    order: float = 1.0

    def evaluate(self, problem, s):
        g = np.full(s.H.shape, -1.0)
        g[:, self.segments] = (1.0 + self.speed_tol[None]) / (s.X[:, self.pace_var] * self.max_m_s) - 1.0
        return g, {}


@njit(cache=True, nogil=True)
def _polyline_distance(pos, lines, counts, out):  # pragma: no cover
    """out (P, n, S) distance of tcp positions pos (P, n, S, 3) to each segment's planned polyline
    lines (n, L, 3) of counts[i] points."""
    P, n, S, _ = pos.shape
    for p in range(P):
        for i in range(n):
            for k in range(S):
                best = 1e300
                for m in range(counts[i] - 1):
                    ax, ay, az = lines[i, m, 0], lines[i, m, 1], lines[i, m, 2]
                    bx, by, bz = lines[i, m + 1, 0] - ax, lines[i, m + 1, 1] - ay, lines[i, m + 1, 2] - az
                    px, py, pz = pos[p, i, k, 0] - ax, pos[p, i, k, 1] - ay, pos[p, i, k, 2] - az
                    bb = bx * bx + by * by + bz * bz
                    t = (px * bx + py * by + pz * bz) / bb if bb > 0.0 else 0.0
                    t = min(1.0, max(0.0, t))
                    dx, dy, dz = px - t * bx, py - t * by, pz - t * bz
                    d = dx * dx + dy * dy + dz * dz
                    if d < best:
                        best = d
                out[p, i, k] = np.sqrt(best)


@dataclass(frozen=True)
class PassTracking(SegmentConstraint):
    """Measured sections of scan passes: the tcp stays within ``path_tol_m`` of the planned path and
    its speed within ``speed_tol`` of the pass speed 1 / x[pace_var] at every sample."""

    segments: np.ndarray             # (k,) indices of measured segments
    pace_var: np.ndarray             # (k,) the pass's pace variable of each
    lines: np.ndarray                # (k, L, 3) planned tcp path between the segment's ends
    counts: np.ndarray               # (k,) points of each line
    path_tol_m: np.ndarray           # (k,)
    speed_tol: np.ndarray            # (k,)
    cell: Any
    samples: int = 8                 # per segment, whatever the problem's sampling
    kind: str = "pass_tracking"

    def evaluate(self, problem, s):
        idx = self.segments
        q, qd = s.spline.segments(idx).sample(np.linspace(0.0, 1.0, self.samples + 1), (0, 1))
        pos, vel = tcp_state(self.cell, q, qd)                            # (P, k, S+1, 3)
        speed = np.linalg.norm(vel, axis=3)
        pace = s.X[:, self.pace_var]                                      # (P, k)
        speed_dev = np.abs(speed * pace[:, :, None] - 1.0).max(axis=2)    # (P, k)
        dist = np.empty(speed.shape)
        _polyline_distance(np.ascontiguousarray(pos), self.lines, self.counts, dist)
        path_dev = dist.max(axis=2)
        g = np.full(s.H.shape, -1.0)
        g[:, idx] = np.maximum(speed_dev / self.speed_tol, path_dev / self.path_tol_m) - 1.0
        return g, {"speed_deviation": speed_dev, "path_deviation_m": path_dev}


@dataclass(frozen=True)
class Evaluation:
    """Objectives F (P, 3) = [time_s, jerk_deg_s3, energy_j], constraints G (P, 5*J) <= 0 when feasible,
    and the per-joint peaks (P, J) of each kind (upper bounds for position/velocity/acceleration/jerk)."""

    F: np.ndarray
    G: np.ndarray
    peaks: dict[str, np.ndarray]           # limit name -> (P, J) peak over the trajectory
    min_position: np.ndarray               # (P, J)
    max_position: np.ndarray               # (P, J)
    G_segments: np.ndarray                 # (P, n, 5, J): the same constraints per segment
    G_extra_segments: np.ndarray           # (P, n, k): the problem's SegmentConstraints per segment
    clearance_bound_m: np.ndarray | None   # (P, n) certified lower bound of the clearance per segment
    tcp_speed_m_s: np.ndarray | None       # (P,) peak sampled tcp speed on scan segments
    H: np.ndarray                          # (P, n) segment durations
    info: dict = field(default_factory=dict)  # what the constraints report (e.g. pass tracking deviations)

    @property
    def feasible(self) -> np.ndarray:
        return np.all(self.G <= 0.0, axis=1)

    def clearance_m(self) -> np.ndarray:
        """(P, n) the certified clearance bound per segment; only a problem with a ClearanceTube has it."""
        if self.clearance_bound_m is None:
            raise ValueError("the problem has no ClearanceTube: no clearance bound was evaluated")
        return self.clearance_bound_m

    def take(self, idx: np.ndarray) -> "Evaluation":
        """The evaluation of individuals ``idx`` (k,) only, in that order."""
        idx = np.asarray(idx, dtype=np.int64)

        def pick(v):
            if v is None:
                return None
            if isinstance(v, dict):
                return {k: pick(x) for k, x in v.items()}
            return v[idx]

        return Evaluation(*(pick(getattr(self, f.name)) for f in fields(Evaluation)))

    def binding(self, p: int, joint_names, extra_kinds=("clearance", "scan_speed")) -> tuple[str, str | None, float]:
        """(kind, joint, ratio) of the most violated (or tightest) constraint of individual p."""
        J = len(joint_names)
        k = int(np.argmax(self.G[p]))
        if k >= len(KINDS) * J:
            return extra_kinds[k - len(KINDS) * J], None, float(self.G[p, k] + 1.0)
        return KINDS[k // J], joint_names[k % J], float(self.G[p, k] + 1.0)


@njit(cache=True, nogil=True, inline="always")
def _cubic_roots(a3, a2, a1, a0, roots):  # pragma: no cover
    """Real roots of a3 s^3 + a2 s^2 + a1 s + a0 into roots (3,); returns their count. Closed form
    (trigonometric / Cardano), then two Newton steps each for full precision."""
    scale = max(abs(a3), abs(a2), abs(a1), abs(a0))
    if scale == 0.0:
        return 0
    if abs(a3) <= 1e-12 * scale:
        if abs(a2) <= 1e-12 * scale:
            if a1 == 0.0:
                return 0
            roots[0] = -a0 / a1
            return 1
        disc = a1 * a1 - 4.0 * a2 * a0
        if disc < 0.0:
            return 0
        sq = np.sqrt(disc)
        qq = -0.5 * (a1 + (sq if a1 >= 0.0 else -sq))
        roots[0] = qq / a2
        if qq == 0.0:
            return 1
        roots[1] = a0 / qq
        return 2
    b, c, d = a2 / a3, a1 / a3, a0 / a3
    p = c - b * b / 3.0
    q = 2.0 * b * b * b / 27.0 - b * c / 3.0 + d
    shift = -b / 3.0
    disc = q * q / 4.0 + p * p * p / 27.0
    if disc > 0.0:
        sq = np.sqrt(disc)
        u = np.cbrt(-q / 2.0 + sq)
        v = np.cbrt(-q / 2.0 - sq)
        roots[0] = u + v + shift
        count = 1
    elif p == 0.0:
        roots[0] = shift
        count = 1
    else:
        r = 2.0 * np.sqrt(-p / 3.0)
        arg = 3.0 * q / (p * r)
        arg = min(1.0, max(-1.0, arg))
        phi = np.arccos(arg) / 3.0
        for k in range(3):
            roots[k] = r * np.cos(phi - 2.0 * np.pi * k / 3.0) + shift
        count = 3
    for k in range(count):
        x = roots[k]
        for _ in range(2):
            f = ((a3 * x + a2) * x + a1) * x + a0
            df = (3.0 * a3 * x + 2.0 * a2) * x + a1
            if df != 0.0:
                x -= f / df
        roots[k] = x
    return count


@njit(cache=True, nogil=True)
def _segment_kernel(coeffs, H, vel_peak, jerk_peak, acc_peak, jerk_sq):  # pragma: no cover
    """Exact per-segment peaks of |velocity| (quartic, extremes at the real roots of the acceleration),
    |acceleration| (cubic, at the roots of the jerk) and |jerk| (quadratic), and the exact integral of
    jerk^2, from power coefficients (P, n, J, 6)."""
    P, n, J, _ = coeffs.shape
    roots = np.empty(3)
    for p in range(P):
        for i in range(n):
            h = H[p, i]
            for j in range(J):
                c1, c2, c3, c4, c5 = (coeffs[p, i, j, 1], coeffs[p, i, j, 2], coeffs[p, i, j, 3],
                                      coeffs[p, i, j, 4], coeffs[p, i, j, 5])
                e0, e1, e2 = 6.0 * c3, 24.0 * c4, 60.0 * c5           # jerk = e0 + e1 s + e2 s^2
                jp = max(abs(e0), abs(e0 + e1 * h + e2 * h * h))
                if e2 != 0.0:
                    sv = -e1 / (2.0 * e2)
                    if 0.0 < sv < h:
                        jp = max(jp, abs(e0 + e1 * sv + e2 * sv * sv))
                jerk_peak[p, i, j] = jp
                a0, a1, a2, a3 = 2.0 * c2, 6.0 * c3, 12.0 * c4, 20.0 * c5  # acc = a0 + a1 s + a2 s^2 + a3 s^3
                ap = max(abs(a0), abs(a0 + h * (a1 + h * (a2 + h * a3))))
                if e2 != 0.0:
                    disc = e1 * e1 - 4.0 * e0 * e2
                    if disc >= 0.0:
                        sq = np.sqrt(disc)
                        qq = -0.5 * (e1 + (sq if e1 >= 0.0 else -sq))
                        for r in (qq / e2, e0 / qq if qq != 0.0 else -1.0):
                            if 0.0 < r < h:
                                ap = max(ap, abs(a0 + r * (a1 + r * (a2 + r * a3))))
                elif e1 != 0.0:
                    r = -e0 / e1
                    if 0.0 < r < h:
                        ap = max(ap, abs(a0 + r * (a1 + r * (a2 + r * a3))))
                acc_peak[p, i, j] = ap
                vp = max(abs(c1), abs(c1 + h * (2.0 * c2 + h * (3.0 * c3 + h * (4.0 * c4 + h * 5.0 * c5)))))
                nr = _cubic_roots(a3, a2, a1, a0, roots)
                for k in range(nr):
                    r = roots[k]
                    if 0.0 < r < h:
                        vp = max(vp, abs(c1 + r * (2.0 * c2 + r * (3.0 * c3 + r * (4.0 * c4 + r * 5.0 * c5)))))
                vel_peak[p, i, j] = vp
                h2 = h * h
                jerk_sq[p, i, j] = (e0 * e0 * h + e0 * e1 * h2 + (e1 * e1 + 2.0 * e0 * e2) * h2 * h / 3.0
                                    + e1 * e2 * h2 * h2 / 2.0 + e2 * e2 * h2 * h2 * h / 5.0)


@njit(cache=True, nogil=True, fastmath=True, parallel=True)
def _sampled_kernel(R_parent, p_parent, mass, com, inertia_c, armature, gravity,
                    q, qd, qdd, qd_max, q_max, q_min, tau_max, tau_all):  # pragma: no cover
    """Per-sample inverse dynamics into tau_all (P, n, S, J), reduced in place: per segment max|qd|,
    max q, min q, max|tau| (P, n, J)."""
    P, n, S, J = q.shape
    for p in prange(P):
        F = np.empty((J, 3))
        M = np.empty((J, 3))
        tau = np.empty(J)
        cq = np.empty(J)
        sq = np.empty(J)
        for i in range(n):
            for j in range(J):
                tau_max[p, i, j] = 0.0
                qd_max[p, i, j] = 0.0
                q_max[p, i, j] = -np.inf
                q_min[p, i, j] = np.inf
            for k in range(S):
                for j in range(J):
                    cq[j] = np.cos(q[p, i, k, j])
                    sq[j] = np.sin(q[p, i, k, j])
                rnea_point(R_parent, p_parent, mass, com, inertia_c, armature, gravity,
                           cq, sq, qd[p, i, k], qdd[p, i, k], F, M, tau)
                for j in range(J):
                    v = qd[p, i, k, j]
                    t = tau[j]
                    tau_all[p, i, k, j] = t
                    qd_max[p, i, j] = max(qd_max[p, i, j], abs(v))
                    q_max[p, i, j] = max(q_max[p, i, j], q[p, i, k, j])
                    q_min[p, i, j] = min(q_min[p, i, j], q[p, i, k, j])
                    tau_max[p, i, j] = max(tau_max[p, i, j], abs(t))


SPLIT_MIN_SEGMENTS = 4000   # individuals x segments below which a population is evaluated in one piece


def evaluate(problem: TimingProblem, X: np.ndarray, S: int, via_points: np.ndarray | None = None) -> Evaluation:
    """The population X (P, m) evaluated in chunks of individuals on the compute pool
    (:func:`scancell.cell.threads.compute_map`) when it is large enough to be worth splitting;
    ``via_points`` (P, n+1, J) as in :func:`_evaluate`."""
    P = X.shape[0]
    parts = min(P, threads.compute_threads())
    if parts < 2 or P * problem.n_segments < SPLIT_MIN_SEGMENTS:
        return _evaluate(problem, X, S, via_points)
    chunks = np.array_split(np.arange(P), parts)
    return _concatenate(threads.compute_map(
        lambda idx: _evaluate(problem, X[idx], S, None if via_points is None else via_points[idx]), chunks))


def _concatenate(evs: list[Evaluation]) -> Evaluation:
    """One Evaluation of the individuals of several, in order (every field has individuals first)."""
    def cat(values):
        if values[0] is None:
            return None
        if isinstance(values[0], dict):
            return {k: cat([v[k] for v in values]) for k in values[0]}
        return np.concatenate(values, axis=0)

    return Evaluation(*(cat([getattr(e, f.name) for e in evs]) for f in fields(Evaluation)))


def _evaluate(problem: TimingProblem, X: np.ndarray, S: int, via_points: np.ndarray | None = None) -> Evaluation:
    """``via_points`` (P, n+1, J): each individual's own, in place of the problem's (only for a problem
    with no segment constraints: those are built on the problem's via-points)."""
    if via_points is not None and problem.constraints:
        raise ValueError("per-individual via-points need a problem without segment constraints")
    Q = problem.via_points if via_points is None else via_points
    H = problem.durations(X)
    P, n = H.shape
    J = Q.shape[-1]
    pp = spline.population(Q, H)
    T = H.sum(axis=1)

    # jerk and acceleration: exact peaks per segment, exact integral of jerk^2
    h = H[:, :, None]
    vel_seg = np.empty((P, n, J))
    jerk_peak_seg = np.empty((P, n, J))
    acc_peak_seg = np.empty((P, n, J))
    jerk_sq = np.empty((P, n, J))
    _segment_kernel(pp.coeffs, H, vel_seg, jerk_peak_seg, acc_peak_seg, jerk_sq)
    int_j2 = jerk_sq.sum(axis=1)
    jerk_obj = np.degrees(np.sqrt(np.maximum(int_j2, 0.0) / T[:, None])).sum(axis=1)

    # sampled velocity/position/torque at S+1 points per segment (ends included)
    u = np.linspace(0.0, 1.0, S + 1)
    q, qd, qdd = pp.sample(u)                                # (P, n, S+1, J) each
    qd_seg = np.empty((P, n, J))
    qmax_seg = np.empty((P, n, J))
    qmin_seg = np.empty((P, n, J))
    tau_seg = np.empty((P, n, J))
    tau = np.empty(q.shape)
    rp = problem.rnea_params
    _sampled_kernel(rp.R_parent, rp.p_parent, rp.mass, rp.com, rp.inertia_c, rp.armature, rp.gravity,
                    q, qd, qdd, qd_seg, qmax_seg, qmin_seg, tau_seg, tau)
    energy = problem.energy.energy(tau, qd, H)
    d2 = (h / S) ** 2 / 8.0                                  # (P, n, 1)
    pos_slack = d2 * acc_peak_seg
    qmax_seg = qmax_seg + pos_slack
    qmin_seg = qmin_seg - pos_slack
    vel_peak = vel_seg.max(axis=1)
    q_max = qmax_seg.max(axis=1)
    q_min = qmin_seg.min(axis=1)
    tau_peak = tau_seg.max(axis=1)

    peaks = {
        "velocity_rad_s": vel_peak,
        "acceleration_rad_s2": acc_peak_seg.max(axis=1),
        "jerk_rad_s3": jerk_peak_seg.max(axis=1),
        "torque_nm": tau_peak,
    }
    seg_peaks = SegmentPeaks(vel_seg, acc_peak_seg, jerk_peak_seg, qmax_seg, qmin_seg, tau_seg)
    G_seg = np.stack([c.evaluate(problem, seg_peaks) for c in JOINT_LIMITS], axis=2)     # (P, n, 5, J)
    G = G_seg.max(axis=1).reshape(P, -1)
    samples = Samples(H, X, u, q, qd, qdd, acc_peak_seg, d2, pp)
    extra, info = [], {}
    for c in problem.constraints:
        g, more = c.evaluate(problem, samples)
        extra.append(g)
        info.update(more)
    G_extra = np.stack(extra, axis=2) if extra else np.zeros((P, n, 0))
    G = np.concatenate([G, G_extra.max(axis=1)], axis=1)
    F = np.stack([T, jerk_obj, energy], axis=1)
    bad = ~np.all(np.isfinite(F), axis=1) | ~np.all(np.isfinite(G), axis=1)
    if bad.any():
        F = np.where(bad[:, None], np.inf, F)
        G = np.where(bad[:, None], np.inf, G)
        G_seg = np.where(bad[:, None, None, None], np.inf, G_seg)
        G_extra = np.where(bad[:, None, None], np.inf, G_extra)
    return Evaluation(F, G, peaks, q_min, q_max, G_seg, G_extra, info.get("clearance_bound_m"),
                      info.get("tcp_speed_m_s"), H, info)
