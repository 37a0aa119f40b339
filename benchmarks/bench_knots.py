"""Beyond one quintic per segment: the fastest trajectory through the paper's via-points with K free
knots per segment (those the reference frees: ``cell/reference/paper.yaml``), against the one-quintic
optimum (12.01 s) and the direct-collocation reference (10.36 s), each verified independently at 1 ms.

Run: ``.venv/bin/python benchmarks/bench_knots.py [--knots 1 2 3]``. Prints a Markdown table.
"""
from __future__ import annotations

import argparse
import time

from scancell.cell import model as cell_model
from scancell.cell.motion.trajectory import Trajectory
from scancell.cell.motion.verify import verify
from scancell.service.planning.knots import KnotSettings, refine
from scancell.service.planning.optimize import time_optimal
from scancell.service.reports import paper


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--knots", type=int, nargs="+", default=[1, 2, 3])
    args = ap.parse_args()
    cell = cell_model.load()
    ref = paper.reference()
    reference_s = float(ref["free_knots"]["collocation_reference_s"])
    prob = paper.problem(cell, ref=ref)
    t = time.perf_counter()
    anchor = time_optimal(prob)
    t_anchor = time.perf_counter() - t
    T0 = float(anchor.durations_s.sum())
    print("## Free knots on the paper's problem (Table 2 via-points, Table 1 limits)\n")
    print(f"| knots per segment | free knots | T [s] | vs one quintic per segment | vs {reference_s:g} s "
          "collocation | SLSQP iterations | time [s] | verifier (1 ms) |")
    print("|---:|---:|---:|---:|---:|---:|---:|---|")
    print(f"| 0 (one quintic per segment) | 0 | {T0:.3f} | 1.000 | {T0 / reference_s:.3f} | | {t_anchor:.2f} | |")
    for k in args.knots:
        t = time.perf_counter()
        r = refine(prob, anchor.durations_s, KnotSettings(per_segment=k, binding=float(ref["free_knots"]["binding"])))
        dt = time.perf_counter() - t
        rep = verify(Trajectory.through(r.via_points, r.durations_s), prob.limits, cell)
        print(f"| {k} | {r.free_knots} | {r.time_s:.3f} | {r.time_s / T0:.3f} | {r.time_s / reference_s:.3f} | "
              f"{r.iterations} | {dt:.2f} | {'ok' if rep.ok else rep.summary()} |")


if __name__ == "__main__":
    main()
