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

from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from scancell.cell import threads
from scancell.cell.limits import JointLimits
from scancell.cell.motion import spline
from scancell.service.planning.constraints import (
    JOINT_LIMITS,
    KINDS,
    JointConstraint,
    Samples,
    SegmentConstraint,
    SegmentPeaks,
)
from scancell.service.planning.energy import EnergyModel
from scancell.service.planning.kernels import _sampled_kernel, _segment_kernel

__all__ = ["JOINT_LIMITS", "KINDS", "Evaluation", "JointConstraint", "SegmentConstraint", "TimingProblem",
           "VariableMap", "evaluate"]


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
    variables: VariableMap | None = None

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

    def evaluate(self, x: np.ndarray, samples_per_segment: int | None = None) -> Evaluation:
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

    def take(self, idx: np.ndarray) -> Evaluation:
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
