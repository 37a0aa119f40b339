"""Path planning and the whole pipeline: RRT* over seeded transitions, collision-check rates, and
plan() per stage for the example scan task.

Run: ``.venv/bin/python benchmarks/bench_planning.py [--transitions N] [--repeat R]``.
"""
from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np

from scancell.cell import model as cell_model
from scancell.schemas.errors import PlanError
from scancell.service.planning.path_planning import PlannerSettings, connect
from scancell.service.planning.plan import plan


def rate(fn, items) -> float:
    t = time.perf_counter()
    for x in items:
        fn(x)
    return len(items) / (time.perf_counter() - t)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--transitions", type=int, default=20)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--budget", type=float, help="RRT* budget per transition (default: the cell's)")
    args = ap.parse_args()
    cell = cell_model.load()
    ws = cell.workspace()
    rng = np.random.default_rng(2026)

    Q = rng.uniform(cell.robot.position_rad[:, 0], cell.robot.position_rad[:, 1], (400, 6))
    print("## Collision queries (default cell: 10 robot bodies, table, 20k-triangle part, clamp bridge; "
          "contact and minimum clearance by python-fcl, the rest by coal: see bench_collision.py)\n")
    print("| query | per second |")
    print("|---|---:|")
    print(f"| contact (FCL collide, all checked pairs) | {rate(ws.collision.in_collision, Q):,.0f} |")
    print(f"| clearance >= 2 cm (early exit) | {rate(lambda q: ws.collision.has_clearance(q, 0.02), Q):,.0f} |")
    print(f"| minimum clearance | {rate(ws.collision.clearance, Q):,.0f} |")
    print(f"| per-pair distances (certification) | {rate(ws.collision.pair_distances, Q):,.0f} |")

    # seeded transitions between free configurations whose straight joint motion is blocked
    pairs = []
    home = np.asarray(cell.robot.home_q)
    while len(pairs) < args.transitions:
        lo, hi = cell.robot.position_rad[:, 0], cell.robot.position_rad[:, 1]
        qa = np.clip(home + rng.normal(0, 0.8, 6), lo, hi)
        qb = np.clip(home + rng.normal(0, 0.8, 6), lo, hi)
        if not (ws.collision.has_clearance(qa, 0.025) and ws.collision.has_clearance(qb, 0.025)):
            continue
        s = np.linspace(0, 1, 60)
        if not ws.collision.in_collision_batch(qa + (qb - qa) * s[:, None]).any():
            continue
        pairs.append((qa, qb))
    settings = PlannerSettings.from_cell(cell)
    if args.budget:
        from dataclasses import replace

        settings = replace(settings, time_budget_s=args.budget)
    times, ok, checks, failures, methods = [], 0, [], [], []
    for i, (qa, qb) in enumerate(pairs):
        t = time.perf_counter()
        try:
            c = connect(cell, ws, qa, qb, settings, cell.robot.position_rad, f"transition {i}")
            ok += 1
            checks.append(c.states_checked)
            methods.append(c.method)
        except PlanError as exc:
            failures.append(exc.message)
        times.append(time.perf_counter() - t)
    print(f"\n## RRT* transitions (seeded, {len(pairs)} blocked straight motions; RRT* to convergence, at most "
          f"{settings.max_iterations} iterations per sampling box, wall-clock bound {settings.time_budget_s:g} s)\n")
    print("| success | by RRT* | by RRT-Connect fallback | median time [s] | 95th percentile [s] | median states checked |")
    print("|---:|---:|---:|---:|---:|---:|")
    print(f"| {ok}/{len(pairs)} | {methods.count('rrtstar')} | {methods.count('rrtconnect')} | "
          f"{statistics.median(times):.3f} | {np.percentile(times, 95):.3f} | "
          f"{int(statistics.median(checks)) if checks else 0} |")
    for f in failures:
        print(f"- failed: {f}")

    task = json.loads((Path(__file__).resolve().parents[1] / "examples" / "scan_door_panel.json").read_text())
    runs = []
    for _ in range(args.repeat):
        t = time.perf_counter()
        r = plan(task, cell)
        runs.append((time.perf_counter() - t, r.timings_ms, len(r.via_points), len(r.candidates), r))
    print(f"\n## plan() of examples/scan_door_panel.json (median of {args.repeat})\n")
    stages = list(runs[0][1])
    print("| stage | ms |")
    print("|---|---:|")
    for s in stages:
        print(f"| {s} | {statistics.median(r[1][s] for r in runs):.0f} |")
    print(f"| **total** | {statistics.median(r[0] for r in runs) * 1e3:.0f} |")
    print(f"\n{runs[0][2]} via-points, {runs[0][3]} candidates on the front")
    first = runs[0][4]
    same = all(np.array_equal(r[4].via_points, first.via_points)
               and [c.durations_s.tolist() for c in r[4].candidates] == [c.durations_s.tolist() for c in first.candidates]
               for r in runs[1:])
    print(f"\nthe same task {len(runs)} times: {'identical' if same else 'DIFFERENT'} via-points and candidates")


if __name__ == "__main__":
    main()
