"""The timing problem: choose segment durations h (n,) of the quintic spline through fixed via-points.

Objectives (DESIGN §4): time F1 = sum(h) [s]; jerk F2 = sum_j sqrt(1/T int jerk_j^2 dt) [deg/s^3]
(the paper's eq. 12); energy F3 = sum_j int |tau_j qd_j| dt [J] (eq. 13, rigid-body inverse dynamics
with the scanner payload), or the ``motor`` model (:mod:`service.energy`).

Constraints hold for all t, not only at samples:
- jerk is quadratic per segment and acceleration cubic: their peaks are computed exactly (vertex and
  roots of the jerk);
- velocity and position are sampled at spacing d = h/S including the segment ends, plus the
  interpolation bound d^2/8 * max|f''| (f'' being the exact jerk or acceleration peak of that segment),
  so the reported peak is an upper bound of the true one;
- torque is sampled at the same points with a relative margin (the verifier checks it at 1 ms).

Everything is evaluated for a whole population (P, n) at once.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from numba import njit, prange

from cell.dynamics import rnea_point
from cell.limits import JointLimits
from service import spline
from service.energy import EnergyModel

KINDS = ("position", "velocity", "acceleration", "jerk", "torque")


@dataclass(frozen=True)
class TimingProblem:
    """Via-points (n+1, 6), joint limits, duration bounds (n,) and evaluation settings."""

    via_points: np.ndarray
    limits: JointLimits
    lower_s: np.ndarray
    upper_s: np.ndarray
    rnea_params: object
    energy: EnergyModel
    samples_per_segment: int = 8
    torque_margin: float = 0.05
    name: str = "timing"

    @property
    def n_segments(self) -> int:
        return self.via_points.shape[0] - 1

    @property
    def n_constraints(self) -> int:
        return len(KINDS) * self.via_points.shape[1]

    def evaluate(self, durations: np.ndarray, samples_per_segment: int | None = None) -> "Evaluation":
        return evaluate(self, np.atleast_2d(np.asarray(durations, dtype=float)),
                        samples_per_segment or self.samples_per_segment)


@dataclass(frozen=True)
class Evaluation:
    """Objectives F (P, 3) = [time_s, jerk_deg_s3, energy_j], constraints G (P, 5*J) <= 0 when feasible,
    and the per-joint peaks (P, J) of each kind (upper bounds for position/velocity/acceleration/jerk)."""

    F: np.ndarray
    G: np.ndarray
    peaks: dict = field(default_factory=dict)
    min_position: np.ndarray | None = None
    max_position: np.ndarray | None = None

    @property
    def feasible(self) -> np.ndarray:
        return np.all(self.G <= 0.0, axis=1)

    def binding(self, p: int, joint_names) -> tuple[str, str, float]:
        """(kind, joint, ratio) of the most violated (or tightest) constraint of individual p."""
        J = len(joint_names)
        k = int(np.argmax(self.G[p]))
        return KINDS[k // J], joint_names[k % J], float(self.G[p, k] + 1.0)


def _quadratic_peak(e: np.ndarray, h: np.ndarray) -> np.ndarray:
    """max |e0 + e1 s + e2 s^2| over s in [0, h]; e (..., 3), h (...)."""
    e0, e1, e2 = e[..., 0], e[..., 1], e[..., 2]
    peak = np.maximum(np.abs(e0), np.abs(e0 + e1 * h + e2 * h * h))
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(np.abs(e2) > 0, -e1 / (2.0 * e2), -1.0)
    inside = (s > 0) & (s < h)
    v = e0 + e1 * s + e2 * s * s
    return np.where(inside, np.maximum(peak, np.abs(v)), peak)


def _cubic_peak(c: np.ndarray, e: np.ndarray, h: np.ndarray) -> np.ndarray:
    """max |c0 + c1 s + c2 s^2 + c3 s^3| over [0, h] where e is its derivative (e0 + e1 s + e2 s^2)."""
    def val(s):
        return c[..., 0] + s * (c[..., 1] + s * (c[..., 2] + s * c[..., 3]))

    peak = np.maximum(np.abs(val(np.zeros_like(h))), np.abs(val(h)))
    e0, e1, e2 = e[..., 0], e[..., 1], e[..., 2]
    disc = e1 * e1 - 4.0 * e0 * e2
    with np.errstate(divide="ignore", invalid="ignore"):
        sq = np.sqrt(np.maximum(disc, 0.0))
        quad = np.abs(e2) > 1e-300
        # numerically stable roots of the quadratic; linear fallback when e2 == 0
        qq = -0.5 * (e1 + np.copysign(sq, e1))
        r1 = np.where(quad, qq / e2, -e0 / e1)
        r2 = np.where(quad, e0 / qq, -1.0)
    for r in (r1, r2):
        ok = (disc >= 0) & np.isfinite(r) & (r > 0) & (r < h)
        peak = np.where(ok, np.maximum(peak, np.abs(val(np.where(ok, r, 0.0)))), peak)
    return peak


@njit(cache=True, nogil=True, fastmath=True, parallel=True)
def _sampled_kernel(R_parent, p_parent, mass, com, inertia_c, armature, gravity,
                    q, cq, sq, qd, qdd, w, H, motor, copper, coulomb, viscous,
                    qd_max, q_max, q_min, tau_max, energy):  # pragma: no cover
    """Per-sample inverse dynamics and power, reduced in place: per segment max|qd|, max q, min q
    (P, n, J); per individual max|tau| (P, J) and energy (P,) by the weights w (S,) of the rule."""
    P, n, S, J = q.shape
    for p in prange(P):
        F = np.empty((J, 3))
        M = np.empty((J, 3))
        tau = np.empty(J)
        e = 0.0
        for j in range(J):
            tau_max[p, j] = 0.0
        for i in range(n):
            seg = 0.0
            for j in range(J):
                qd_max[p, i, j] = 0.0
                q_max[p, i, j] = -np.inf
                q_min[p, i, j] = np.inf
            for k in range(S):
                rnea_point(R_parent, p_parent, mass, com, inertia_c, armature, gravity,
                           cq[p, i, k], sq[p, i, k], qd[p, i, k], qdd[p, i, k], F, M, tau)
                power = 0.0
                for j in range(J):
                    v = qd[p, i, k, j]
                    t = tau[j]
                    if motor:
                        sgn = 1.0 if v > 0.0 else (-1.0 if v < 0.0 else 0.0)
                        tm = t + coulomb[j] * sgn + viscous[j] * v
                        power += max(tm * v, 0.0) + copper[j] * tm * tm
                    else:
                        power += abs(t * v)
                    qd_max[p, i, j] = max(qd_max[p, i, j], abs(v))
                    q_max[p, i, j] = max(q_max[p, i, j], q[p, i, k, j])
                    q_min[p, i, j] = min(q_min[p, i, j], q[p, i, k, j])
                    tau_max[p, j] = max(tau_max[p, j], abs(t))
                seg += w[k] * power
            e += seg * H[p, i]
        energy[p] = e


def evaluate(problem: TimingProblem, H: np.ndarray, S: int) -> Evaluation:
    Q = problem.via_points
    P, n = H.shape
    J = Q.shape[1]
    pp = spline.population(Q, H)
    lim = problem.limits
    T = H.sum(axis=1)

    # jerk: exact peak and exact integral of its square (quadratic per segment)
    e = pp.jerk_coeffs()                                    # (P, n, J, 3)
    h = H[:, :, None]
    jerk_peak_seg = _quadratic_peak(e, h)                   # (P, n, J)
    e0, e1, e2 = e[..., 0], e[..., 1], e[..., 2]
    int_j2 = (e0 * e0 * h + e0 * e1 * h ** 2 + (e1 * e1 + 2 * e0 * e2) * h ** 3 / 3.0
              + e1 * e2 * h ** 4 / 2.0 + e2 * e2 * h ** 5 / 5.0).sum(axis=1)  # (P, J)
    jerk_obj = np.degrees(np.sqrt(np.maximum(int_j2, 0.0) / T[:, None])).sum(axis=1)

    # acceleration: exact peak (cubic; extremes at roots of the jerk)
    c = pp.coeffs
    acc_c = np.stack([2 * c[..., 2], 6 * c[..., 3], 12 * c[..., 4], 20 * c[..., 5]], axis=-1)
    acc_peak_seg = _cubic_peak(acc_c, e, h)

    # sampled velocity/position/torque at S+1 points per segment (ends included)
    u = np.linspace(0.0, 1.0, S + 1)
    q, qd, qdd = pp.sample(u)                                # (P, n, S+1, J) each
    qd_seg = np.empty((P, n, J))
    qmax_seg = np.empty((P, n, J))
    qmin_seg = np.empty((P, n, J))
    tau_peak = np.empty((P, J))
    energy = np.empty(P)
    rp, em = problem.rnea_params, problem.energy
    _sampled_kernel(rp.R_parent, rp.p_parent, rp.mass, rp.com, rp.inertia_c, rp.armature, rp.gravity,
                    q, np.cos(q), np.sin(q), qd, qdd, em.weights(u), H, em.name == "motor",
                    *em.kernel_arrays(J), qd_seg, qmax_seg, qmin_seg, tau_peak, energy)
    d2 = (h / S) ** 2 / 8.0                                  # (P, n, 1)
    vel_peak = (qd_seg + d2 * jerk_peak_seg).max(axis=1)
    pos_slack = d2 * acc_peak_seg
    q_max = (qmax_seg + pos_slack).max(axis=1)
    q_min = (qmin_seg - pos_slack).min(axis=1)

    peaks = {
        "velocity_rad_s": vel_peak,
        "acceleration_rad_s2": acc_peak_seg.max(axis=1),
        "jerk_rad_s3": jerk_peak_seg.max(axis=1),
        "torque_nm": tau_peak,
    }
    lo, hi = lim.position_rad[:, 0], lim.position_rad[:, 1]
    half = (hi - lo) / 2.0
    G = np.concatenate([
        np.maximum(q_max - hi, lo - q_min) / half,
        peaks["velocity_rad_s"] / lim.velocity_rad_s - 1.0,
        peaks["acceleration_rad_s2"] / lim.acceleration_rad_s2 - 1.0,
        peaks["jerk_rad_s3"] / lim.jerk_rad_s3 - 1.0,
        tau_peak * (1.0 + problem.torque_margin) / lim.torque_nm - 1.0,
    ], axis=1)
    F = np.stack([T, jerk_obj, energy], axis=1)
    bad = ~np.all(np.isfinite(F), axis=1) | ~np.all(np.isfinite(G), axis=1)
    if bad.any():
        F = np.where(bad[:, None], np.inf, F)
        G = np.where(bad[:, None], np.inf, G)
    return Evaluation(F, G, peaks, q_min, q_max)
