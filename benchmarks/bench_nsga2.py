"""NSGA-II on the paper problem: our vectorised evaluation vs a naive baseline, what pymoo spends on
itself, and scaling in n.

Run: ``.venv/bin/python benchmarks/bench_nsga2.py [--baseline-generations N]``. Prints Markdown tables.
The baseline is what one writes first: a pymoo ElementwiseProblem, scipy's make_interp_spline per
individual, ``pinocchio.rnea`` in a Python loop, peaks from the same samples.
"""
from __future__ import annotations

import argparse
import statistics
import time
from dataclasses import replace

import numpy as np
import pinocchio as pin
from pymoo.algorithms.moo.nsga2 import NSGA2
from pymoo.core.problem import ElementwiseProblem, Problem
from pymoo.operators.crossover.sbx import SBX
from pymoo.operators.mutation.pm import PM
from pymoo.optimize import minimize

from scancell.cell import model as cell_model
from scancell.cell.motion import spline
from scancell.service.planning.energy import EnergyModel
from scancell.service.planning.optimize import nsga2, time_optimal
from scancell.service.planning.timing import TimingProblem
from scancell.service.reports import paper


class NaiveProblem(ElementwiseProblem):
    def __init__(self, prob: TimingProblem, cell, S: int = 8):
        super().__init__(n_var=prob.n_segments, n_obj=3, n_ieq_constr=prob.n_constraints,
                         xl=prob.lower_s, xu=prob.upper_s)
        self.p, self.cell, self.S = prob, cell, S
        self.data = cell.pin_model.createData()

    def _evaluate(self, h, out, *args, **kwargs):
        bs = spline.bspline(self.p.via_points, h)
        knots = spline.knots_from_durations(h)
        t = np.concatenate([np.linspace(a, b, self.S + 1) for a, b in zip(knots[:-1], knots[1:])])
        q, qd, qdd, jerk = (bs(t, nu=k) for k in range(4))
        tau = np.array([pin.rnea(self.cell.pin_model, self.data, a, b, c) for a, b, c in zip(q, qd, qdd)])
        T = knots[-1]
        F2 = np.degrees(np.sqrt(np.trapezoid(jerk ** 2, t, axis=0) / T)).sum()
        F3 = np.trapezoid(np.abs(tau * qd).sum(axis=1), t)
        lim = self.p.limits
        lo, hi = lim.position_rad[:, 0], lim.position_rad[:, 1]
        G = np.concatenate([np.maximum(q.max(0) - hi, lo - q.min(0)) / ((hi - lo) / 2),
                            np.abs(qd).max(0) / lim.velocity_rad_s - 1, np.abs(qdd).max(0) / lim.acceleration_rad_s2 - 1,
                            np.abs(jerk).max(0) / lim.jerk_rad_s3 - 1, np.abs(tau).max(0) / lim.torque_nm - 1])
        out["F"] = [T, F2, F3]
        out["G"] = G


class TrivialProblem(Problem):
    """The paper problem's shape (12 variables, 3 objectives, 30 constraints) at almost no cost: what
    pymoo's NSGA-II spends on itself."""

    def __init__(self, prob: TimingProblem):
        super().__init__(n_var=prob.n_segments, n_obj=3, n_ieq_constr=prob.n_constraints, xl=prob.lower_s,
                         xu=prob.upper_s)

    def _evaluate(self, X, out, *args, **kwargs):
        out["F"] = np.stack([X.sum(axis=1), (1.0 / X ** 2).sum(axis=1), np.sqrt(X).sum(axis=1)], axis=1)
        out["G"] = np.repeat(0.5 - X[:, :1], self.n_ieq_constr, axis=1)


def run_pymoo_alone(prob, settings, duplicates: str = "hash") -> float:
    """pymoo's NSGA-II on the trivial problem, with duplicate elimination by ``duplicates``: hash (ours),
    none, or pymoo's default (distance-based)."""
    from pymoo.core.duplicate import HashDuplicateElimination

    eliminate = {"hash": HashDuplicateElimination(), "none": False, "default": True}[duplicates]
    algo = NSGA2(pop_size=settings.population, crossover=SBX(prob=settings.crossover, eta=15),
                 mutation=PM(prob=1.0, prob_var=settings.mutation, eta=20), eliminate_duplicates=eliminate)
    t = time.perf_counter()
    minimize(TrivialProblem(prob), algo, ("n_gen", settings.generations), seed=settings.seed, verbose=False)
    return time.perf_counter() - t


def run_naive(prob, cell, settings):
    algo = NSGA2(pop_size=settings.population, crossover=SBX(prob=settings.crossover, eta=15),
                 mutation=PM(prob=1.0, prob_var=settings.mutation, eta=20))
    t = time.perf_counter()
    minimize(NaiveProblem(prob, cell), algo, ("n_gen", settings.generations), seed=settings.seed, verbose=False)
    return time.perf_counter() - t


def via_points(n: int, rng: np.random.Generator) -> np.ndarray:
    """A smooth random path of n joint via-points, like a scan's dense via-points."""
    base = np.array([0.5, -1.2, 0.6, -1.0, 1.8, 0.1])
    steps = rng.normal(0, 0.04, (n - 1, 6))
    return np.vstack([base, base + np.cumsum(steps, axis=0)])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--baseline-generations", type=int, default=200)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    cell = cell_model.load()
    prob = paper.problem(cell)
    settings = paper.paper_settings()
    nsga2(prob, replace(settings, generations=3))  # compile and warm caches

    runs = [nsga2(prob, settings) for _ in range(args.repeat)]
    ours = [r.timings_ms["nsga2"] / 1e3 for r in runs]
    anchors = [r.timings_ms["anchors"] / 1e3 for r in runs]
    alone = statistics.median(run_pymoo_alone(prob, settings) for _ in range(args.repeat))
    base_settings = replace(settings, generations=args.baseline_generations)
    t_base = run_naive(prob, cell, base_settings)
    scale = settings.generations / base_settings.generations
    ours_med = statistics.median(ours)
    print("## NSGA-II, paper problem (13 via-points, population 50, 200 generations, 3 objectives, 30 constraints)\n")
    print("| run | time [s] | ratio to ours |")
    print("|---|---:|---:|")
    print(f"| ours: NSGA-II (median of {args.repeat}) | {ours_med:.3f} | 1.0 |")
    print(f"| ours: time-optimal anchor before it (median) | {statistics.median(anchors):.3f} | |")
    print(f"| pymoo's NSGA-II alone: the same run on a trivial problem of the same shape (median) | {alone:.3f} | "
          f"{alone / ours_med:.2f} |")
    for how in ("none", "default"):
        t_how = statistics.median(run_pymoo_alone(prob, settings, how) for _ in range(args.repeat))
        print(f"| pymoo's NSGA-II alone, duplicate elimination {how} (median) | {t_how:.3f} | {t_how / ours_med:.2f} |")
    label = "" if scale == 1 else f" ({base_settings.generations} generations, scaled x{scale:g})"
    print(f"| naive baseline{label} | {t_base * scale:.3f} | {t_base * scale / ours_med:.1f} |")
    r = runs[0]
    print(f"\nfront: {len(r.X)} candidates; fastest {r.F[:, 0].min():.3f} s "
          f"(time-optimal {r.fastest.durations_s.sum():.3f} s); smoothest {r.F[:, 1].min():.3f} deg/s³\n")

    print("## Scaling with the number of via-points (population 50, 200 generations)\n")
    print("| via-points | NSGA-II [s] | per segment [ms] | per segment vs 13 |")
    print("|---:|---:|---:|---:|")
    rng = np.random.default_rng(3)
    ref = None
    for n in (13, 50, 200):
        Q = via_points(n, rng)
        p = TimingProblem(Q, cell.limits_vendor, np.full(n - 1, 0.02), np.full(n - 1, 2.0), cell.rnea,
                          EnergyModel.rigid())
        anchor = time_optimal(p)
        t = []
        for _ in range(max(1, args.repeat - 1)):
            res = nsga2(p, settings)
            t.append(res.timings_ms["nsga2"] / 1e3)
        med = statistics.median(t)
        per = med / (n - 1) * 1e3
        ref = ref or per
        print(f"| {n} | {med:.3f} | {per:.2f} | {per / ref:.2f} |")
        del anchor


if __name__ == "__main__":
    main()
