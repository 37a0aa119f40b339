"""Collision queries: the planner's coal workspace (all pairs of a configuration in one Pinocchio call)
against the python-fcl one (pair by pair, the verifier's), in one process on the same configurations.

    .venv/bin/python benchmarks/bench_collision.py [--n 100000] [--distances 5000]

Prints a Markdown table: states per second for clearance checks and for every pair's distance,
before (python-fcl) and after (coal), their ratio, and how often the two agree.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from scancell.cell import model as cell_model
from scancell.cell.collision import CoalWorkspace, CollisionWorkspace


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100_000, help="random configurations for the clearance check")
    ap.add_argument("--distances", type=int, default=5000, help="of them, for every pair's distance")
    ap.add_argument("--clearance", type=float, default=0.02, help="m: the clearance asked of each state")
    args = ap.parse_args()
    cell = cell_model.load()
    coal_ws, fcl_ws = CoalWorkspace(cell.scene), CollisionWorkspace(cell.scene)
    lim = np.asarray(cell.limits_vendor.position_rad, float)
    Q = np.random.default_rng(7).uniform(lim[:, 0], lim[:, 1], size=(args.n, 6))
    rows, answers = [], {}
    for name, ws in (("python-fcl", fcl_ws), ("coal", coal_ws)):
        t0 = time.perf_counter()
        answers[name] = np.array([ws.has_clearance(q, args.clearance) for q in Q])
        t_clear = time.perf_counter() - t0
        D = Q[:args.distances]
        pd = CollisionWorkspace.pair_distances if name == "python-fcl" else CoalWorkspace.pair_distances
        t0 = time.perf_counter()
        answers[name + ":d"] = np.array([pd(ws, q) for q in D])
        t_dist = time.perf_counter() - t0
        rows.append((name, len(Q) / t_clear, len(D) / t_dist))
    agree = (answers["python-fcl"] == answers["coal"]).mean()
    dc, df = answers["coal:d"], answers["python-fcl:d"]
    near = np.minimum(dc, df) < 0.08
    diff = (dc - df)[near]
    print(f"\n{len(cell.scene.pair_names())} pairs, {len(cell.workpiece.triangles)} workpiece triangles, "
          f"{args.n} random configurations ({answers['coal'].mean():.1%} with {args.clearance} m clearance)\n")
    print("| implementation | clearance checks / s | all-pair distances / s |")
    print("|---|---:|---:|")
    for name, a, b in rows:
        print(f"| {name} | {a:,.0f} | {b:,.0f} |")
    print(f"| ratio coal / python-fcl | {rows[1][1] / rows[0][1]:.1f}x | {rows[1][2] / rows[0][2]:.1f}x |")
    print(f"\nclearance answers agree on {agree:.4%} of {args.n}; pair distances below 8 cm "
          f"({near.sum()} pairs): coal - python-fcl from {diff.min() * 1e3:+.3f} to {diff.max() * 1e3:+.3f} mm")


if __name__ == "__main__":
    main()
