"""The constraints of the timing problem (:mod:`scancell.service.planning.timing`): the per-joint
limits, evaluated on the exact per-segment peaks the kernels find, and the per-segment constraints a
problem composes (the collision tube around certified chords; for scan tasks the tracking of each
measured section and its speed ceiling). A new constraint is a class here and its use where the
problem is built."""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING, Any

import numpy as np
from numba import njit

from scancell.cell.kinematics import tcp_state

if TYPE_CHECKING:
    from scancell.service.planning.timing import TimingProblem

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

    def evaluate(self, problem: TimingProblem, peaks: SegmentPeaks) -> np.ndarray:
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


