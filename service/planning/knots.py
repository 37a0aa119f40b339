"""Free interior knots: past the optimum of one quintic per segment.

Through fixed via-points with one quintic per segment, the durations alone decide the shape between
two via-points, and the time optimum of that form (12.01 s on the paper's problem) is the form's,
not the arm's. Inserting knots inside the segments whose limits bind, each a free joint configuration
with its own share of the time, lets the path bend between the via-points where the limits ask it to.
The result is still the C4 quintic spline, rest to rest, through every knot (given and free), so the
evaluation (exact velocity, acceleration and jerk peaks, bounded position, sampled torque) and the
independent verifier apply to it unchanged.

The search starts from the time-optimal anchor with every new knot placed on the anchor's own
trajectory at equal fractions of its segment: the same trajectory, since a quintic interpolates
itself. SLSQP then minimises the total time over the sub-segment durations (as logarithms: the peaks
scale as powers of them) and the free knots' positions. Its constraints are smooth where they bind:
jerk, the limit that binds on a time-optimal quintic, at every knot and at each sub-segment's
extreme; every limit also enters as each sub-segment's tightest exact peak, a guard against steps
that would break one the smooth set leaves out. The Jacobian is by forward
differences from one batched evaluation. A round ends by stretching the result to feasibility under
the evaluation's exact peaks (the factor the kinematic limits ask for, then up until torque agrees);
the next round starts there, until a round gains nothing. The given via-points never move.

Only for problems without segment constraints (via-point tasks in free space, the paper): the
collision tube and the scan-pass constraints are built on the chords between fixed via-points.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from enum import Enum

import numpy as np
from scipy.optimize import minimize as scipy_minimize

from scancell.cell.motion import spline
from scancell.service.planning import timing
from scancell.service.planning.termination import NEVER, Termination
from scancell.service.planning.timing import Evaluation, TimingProblem


class KnotStatus(str, Enum):
    IMPROVED = "improved"         # faster than the anchor, every limit held
    NO_GAIN = "no_gain"           # the search found nothing faster: the anchor is returned
    NO_BINDING = "no_binding"     # no segment's limits bind at the anchor: nothing to free


@dataclass(frozen=True)
class KnotSettings:
    """``per_segment`` free knots in every segment whose tightest limit is at ``binding`` or more of
    its value at the anchor; SLSQP for at most ``max_iterations``."""

    per_segment: int = 3
    binding: float = 0.95
    max_iterations: int = 200
    rounds: int = 4
    step: float = 1e-7            # forward-difference step (log duration, rad)

    def __post_init__(self):
        if self.per_segment < 1:
            raise ValueError(f"per_segment must be at least 1, got {self.per_segment}")


@dataclass(frozen=True)
class FreeKnotResult:
    """Via-points (n'+1, J) with the free knots at their optimum, durations (n',), ``given`` (n'+1,)
    True at the problem's own via-points, the anchor's time, the evaluation of the result."""

    status: KnotStatus
    via_points: np.ndarray
    durations_s: np.ndarray
    given: np.ndarray
    anchor_s: float
    evaluation: Evaluation
    iterations: int = 0
    timings_ms: dict = field(default_factory=dict)

    @property
    def time_s(self) -> float:
        return float(self.durations_s.sum())

    @property
    def free_knots(self) -> int:
        return int((~self.given).sum())


def _ratios(ev: Evaluation) -> np.ndarray:
    """(n,) per segment of the first individual: its tightest limit as a fraction of the limit."""
    return ev.G_segments[0].max(axis=(1, 2)) + 1.0


def refine(problem: TimingProblem, anchor_h: np.ndarray, settings: KnotSettings = KnotSettings(),
           termination: Termination = NEVER) -> FreeKnotResult:
    """The fastest trajectory through the problem's via-points with free knots in its binding segments,
    starting from the anchor's durations ``anchor_h`` (n,)."""
    if problem.constraints or problem.variables is not None:
        raise ValueError("free knots need a plain via-point problem (no segment constraints, one variable "
                         "per segment)")
    t0 = time.perf_counter()
    Q = np.asarray(problem.via_points, float)
    h = np.asarray(anchor_h, float)
    n, J = len(h), Q.shape[1]
    ev0 = problem.evaluate(h[None])
    binding = np.flatnonzero(_ratios(ev0) >= settings.binding)
    if not len(binding):
        return FreeKnotResult(KnotStatus.NO_BINDING, Q, h, np.ones(n + 1, bool), float(h.sum()), ev0)
    k = settings.per_segment
    u = np.arange(1, k + 1) / (k + 1)
    pp = spline.population(Q, h[None])
    rows, durations, given = [Q[0]], [], [True]
    for i in range(n):
        if i in binding:
            inner = pp.segments(np.array([i])).evaluate(u)[0, 0]          # (k, J) on the anchor's trajectory
            rows += list(inner)
            given += [False] * k
            durations += [h[i] / (k + 1)] * (k + 1)
        else:
            durations.append(h[i])
        rows.append(Q[i + 1])
        given.append(True)
    Q1, H1, given_mask = np.array(rows), np.array(durations), np.array(given)
    free = np.flatnonzero(~given_mask)
    n1, F = len(H1), len(free)
    refined = replace(problem, via_points=Q1, lower_s=np.full(n1, 1e-3), upper_s=np.full(n1, np.inf))
    lo, hi = problem.limits.position_rad[:, 0], problem.limits.position_rad[:, 1]

    def unpack(Z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Decision vectors (P, n' + F J): log durations, then the free knots' positions."""
        Qp = np.broadcast_to(Q1, (len(Z),) + Q1.shape).copy()
        Qp[:, free] = Z[:, n1:].reshape(len(Z), F, J)
        return np.exp(Z[:, :n1]), Qp

    def run(Z: np.ndarray) -> Evaluation:
        H, Qp = unpack(Z)
        return timing.evaluate(refined, H, refined.samples_per_segment, Qp)

    z0 = np.concatenate([np.log(H1), Q1[free].ravel()])
    m = len(z0)
    steps = np.full(m, settings.step)
    jerk_limit = (1.0 - problem.kinematic_margin) * np.asarray(problem.limits.jerk_rad_s3, float)

    def smooth(Z: np.ndarray) -> np.ndarray:
        """(P, c) constraints <= 0: jerk (the limit that binds on a time-optimal quintic) at every knot
        and at each sub-segment's extreme, against its limit, smooth where it binds; then, as a guard,
        each sub-segment's tightest limit of any kind (the evaluation's exact peaks), last (n',)."""
        H, Qp = unpack(Z)
        c = spline.population(Qp, H).coeffs                                  # (P, n', J, 6)
        e0, e1, e2 = 6.0 * c[..., 3], 24.0 * c[..., 4], 60.0 * c[..., 5]
        h = H[:, :, None]
        s_v = np.clip(np.divide(-e1, 2.0 * e2, out=np.zeros_like(e1), where=e2 != 0.0), 0.0, h)
        ends = e0[:, -1:] + e1[:, -1:] * h[:, -1:] + e2[:, -1:] * h[:, -1:] ** 2
        jerk = np.concatenate([e0, e0 + e1 * s_v + e2 * s_v ** 2, ends], axis=1)   # (P, 2n'+1, J)
        rest = run(Z).G_segments.max(axis=(2, 3))                             # (P, n')
        g = np.concatenate([(np.abs(jerk) / jerk_limit - 1.0).reshape(len(Z), -1), rest], axis=1)
        return np.nan_to_num(g, nan=1e3, posinf=1e3, neginf=-1e3)

    def total(z: np.ndarray) -> float:
        return float(np.exp(z[:n1]).sum())

    def total_grad(z: np.ndarray) -> np.ndarray:
        return np.concatenate([np.exp(z[:n1]), np.zeros(F * J)])

    bounds = [(np.log(1e-3), None)] * n1 + [(float(lo[j]), float(hi[j])) for _ in range(F) for j in range(J)]
    value = _last_value(smooth)

    def jacobian(x: np.ndarray) -> np.ndarray:
        return (smooth(x[None] + np.diag(steps)) - value(x)[None]) / steps[:, None]

    z, iterations = z0, 0
    for _ in range(settings.rounds):
        res = scipy_minimize(total, z, jac=total_grad, method="SLSQP", bounds=bounds,
                             constraints=[{"type": "ineq", "fun": lambda x: -value(x),
                                           "jac": lambda x: -jacobian(x).T}],
                             options={"maxiter": settings.max_iterations, "ftol": 1e-10},
                             callback=lambda zk: termination.check("knots"))
        iterations += int(res.nit)
        x = np.concatenate([res.x[:n1], np.clip(res.x[n1:], np.tile(lo, F), np.tile(hi, F))])
        stretched = _feasible(run, x, n1)
        if stretched is None or total(stretched) >= total(z) * (1.0 - 1e-4):
            break
        z = stretched
    timings = {"knots": (time.perf_counter() - t0) * 1e3}
    if total(z) >= h.sum() * (1.0 - 1e-9) or not run(z[None]).feasible[0]:
        return FreeKnotResult(KnotStatus.NO_GAIN, Q, h, np.ones(n + 1, bool), float(h.sum()), ev0,
                              iterations, timings)
    H, Qp = unpack(z[None])
    return FreeKnotResult(KnotStatus.IMPROVED, Qp[0], H[0], given_mask, float(h.sum()), run(z[None]),
                          iterations, timings)


def _last_value(f):
    """``x -> f(x[None])[0]``, remembering the last x only (SLSQP asks for the value and the jacobian
    at the same point in turn)."""
    last: dict = {}

    def value(x: np.ndarray) -> np.ndarray:
        key = x.tobytes()
        if key not in last:
            last.clear()
            last[key] = f(x[None])[0]
        return last[key]

    return value


def _feasible(run, z: np.ndarray, n1: int) -> np.ndarray | None:
    """z with its durations stretched by the least factor (at most 1.2) that makes it feasible: the
    factor its kinematic limits ask for (peaks scale as 1 / factor^order for the same path), then
    small steps up until the evaluation, torque included, agrees."""
    ev = run(z[None])
    if ev.feasible[0]:
        return z
    G = ev.G_segments[0]
    factor = 1.0
    for k, c in enumerate(timing.JOINT_LIMITS):
        if c.order:
            factor = max(factor, float(np.maximum(G[:, k, :].max() + 1.0, 1e-9) ** (1.0 / c.order)))
    scales = factor * np.geomspace(1.0 + 1e-6, 1.2 / factor, 200) if factor < 1.2 else np.ones(0)
    if not len(scales):
        return None
    Z = np.repeat(z[None], len(scales), axis=0)
    Z[:, :n1] += np.log(scales)[:, None]
    ok = run(Z).feasible
    return Z[int(np.argmax(ok))] if ok.any() else None
