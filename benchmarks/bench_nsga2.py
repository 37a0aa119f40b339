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
from scancell.service.planning import nsga2_loop
from scancell.service.planning.energy import EnergyModel
from scancell.service.planning.optimize import nsga2, nsga2_pymoo, time_optimal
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


def run_loop_alone(prob, settings) -> float:
    """The vectorised loop (pymoo's operators on arrays) on the same trivial problem."""
    trivial = TrivialProblem(prob)

    def evaluate(X):
        out: dict = {}
        trivial._evaluate(X, out)
        return out["F"], out["G"]

    rng = np.random.default_rng(settings.seed)
    X0 = prob.lower_s + (prob.upper_s - prob.lower_s) * rng.random((settings.population, prob.n_segments))
    t = time.perf_counter()
    nsga2_loop.run(evaluate, X0, prob.lower_s, prob.upper_s, settings.generations, settings.crossover,
                   settings.mutation, rng)
    return time.perf_counter() - t


def loop_against_pymoo(prob, settings, repeat: int) -> None:
    """The product's NSGA-II (the vectorised loop) against the same algorithm through pymoo's
    ``minimize``, same anchor, same seeds; hypervolume over one normalisation of every front."""
    from pymoo.indicators.hv import HV

    fastest = time_optimal(prob)
    runs: dict = {"loop": [], "pymoo": []}
    for seed in range(1, repeat + 1):
        for name, f in (("loop", nsga2), ("pymoo", nsga2_pymoo)):
            runs[name].append(f(prob, replace(settings, seed=seed), fastest=fastest))
    F_all = np.vstack([r.F for rs in runs.values() for r in rs])
    lo, hi = F_all.min(axis=0), F_all.max(axis=0)
    hv = HV(ref_point=np.full(3, 1.1))
    print("## The vectorised loop against pymoo's minimize (same operators, anchor and seeds)\n")
    print("| NSGA-II | time [s] (median) | evaluations | hypervolume (median, min) | "
          "front size | fastest [s] |")
    print("|---|---:|---:|---:|---:|---:|")
    med = {}
    for name, rs in runs.items():
        t = statistics.median(r.timings_ms["nsga2"] / 1e3 for r in rs)
        med[name] = t
        hvs = [float(hv((r.F - lo) / (hi - lo))) for r in rs]
        print(f"| {name} | {t:.3f} | {statistics.median(r.n_evaluations for r in rs) / 1e4:.1f} x 10^4 evaluations | "
              f"{statistics.median(hvs):.4f}, {min(hvs):.4f} | {statistics.median(len(r.X) for r in rs):.0f} | "
              f"{min(r.F[:, 0].min() for r in rs):.3f} |")
    print(f"\nloop / pymoo time: {med['loop'] / med['pymoo']:.2f}\n")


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
    loop_alone = statistics.median(run_loop_alone(prob, settings) for _ in range(args.repeat))
    print(f"| the vectorised loop alone on that trivial problem (median) | {loop_alone:.3f} | "
          f"{loop_alone / ours_med:.2f} |")
    for how in ("none", "default"):
        t_how = statistics.median(run_pymoo_alone(prob, settings, how) for _ in range(args.repeat))
        print(f"| pymoo's NSGA-II alone, duplicate elimination {how} (median) | {t_how:.3f} | {t_how / ours_med:.2f} |")
    label = "" if scale == 1 else f" ({base_settings.generations} generations, scaled x{scale:g})"
    print(f"| naive baseline{label} | {t_base * scale:.3f} | {t_base * scale / ours_med:.1f} |")
    r = runs[0]
    print(f"\nfront: {len(r.X)} candidates; fastest {r.F[:, 0].min():.3f} s "
          f"(time-optimal {r.fastest.durations_s.sum():.3f} s); smoothest {r.F[:, 1].min():.3f} deg/s³\n")

    loop_against_pymoo(prob, settings, args.repeat)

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
