"""Whole-part inspection: per example part (a box on all visible faces, a pipe round, the housing
example in the default cell) the plan time, passes, trajectory time of the recommended and fastest
candidates, and per face group the planned and simulated coverage, its accuracy and what is not
covered and why. Writes each part's coverage map (PNG) to ``--out``.

Run: ``.venv/bin/python benchmarks/bench_views.py [--out DIR] [--generations N]``.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from scancell.cell import model as cell_model  # noqa: E402
from scancell.cell.geometry import coverage as cov  # noqa: E402
from scancell.cell.raycast import CellScene  # noqa: E402
from scancell.scanner_sim.assembler import quality  # noqa: E402
from scancell.scanner_sim.scanner import simulate_scan  # noqa: E402
from scancell.schemas.task import parse  # noqa: E402
from scancell.service.planning.plan import chosen_trajectory, plan, task_cell  # noqa: E402
from scancell.service.reports import plots  # noqa: E402
from tests.parts import cell_with, pose  # noqa: E402


def cases() -> dict:
    housing = json.loads((ROOT / "examples" / "scan_housing.json").read_text())
    return {
        "box (all_visible)": (cell_with("builtin:box", pose((0.38, 0.3, 0.0)), fixtures=[]), "all_visible", 0.9, None),
        "pipe (+z, +y, -y)": (cell_with("builtin:pipe", pose((0.45, 0.05, 0.0)), fixtures=[]), ["+z", "+y", "-y"],
                              0.85, None),
        "housing example": (cell_model.load(), housing["waypoints"]["scan"]["region"]["faces"],
                            housing["waypoints"]["scan"]["coverage"], housing["workpiece"]),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/bench_views")
    ap.add_argument("--population", type=int, default=24)
    ap.add_argument("--generations", type=int, default=20)
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows, groups = [], []
    for name, (cell, faces, need, wp) in cases().items():
        doc = {"task_id": name.split()[0], "waypoints": {"scan": {"region": {"faces": faces}, "coverage": need}},
               "end": "start", "optimizer": {"population": args.population, "generations": args.generations, "seed": 1}}
        if wp:
            doc["workpiece"] = wp
        t0 = time.perf_counter()
        res = plan(doc, cell)
        t_plan = time.perf_counter() - t0
        task = parse(doc)
        tc = task_cell(task, cell)
        traj, windows, specs = chosen_trajectory(res)
        sim = simulate_scan(tc, traj, windows, np.random.default_rng(7))
        q = quality(tc, sim["points"], sim["pass_ids"], sim["profile_ids"], task.waypoints)
        fastest = min(c.time_s for c in res.candidates)
        stage = {k: v / 1e3 for k, v in res.timings_ms.items()}
        rows.append(f"| {name} | {t_plan:.1f} | {stage.get('waypoints', 0):.1f} | {res.scan.pass_count} | "
                    f"{res.candidates[res.recommended].time_s:.1f} | {fastest:.1f} | {res.scan.coverage:.1%} | "
                    f"{q['coverage']:.1%} |")
        for g in res.scan.groups:
            sg = q["groups"][g["name"]]
            why = ", ".join(f"{k} {v:.1%}" for k, v in sorted(g["uncovered"].items(), key=lambda kv: -kv[1]))
            groups.append(f"| {name} | {g['name']} | {g['area_m2'] * 1e4:.0f} | {len(g['passes'])} | "
                          f"{g['coverage']:.1%} | {sg['coverage']:.1%} | "
                          f"{(sg['accuracy_rms_m'] or 0) * 1e6:.0f} | {why or '-'} |")
        region = cov.sample_region(tc, task.waypoints, CellScene(tc), np.random.default_rng(0))
        plots.coverage_map(out / f"{name.split()[0]}_coverage.png", tc, region, res.scan.state,
                           f"{name}: {res.scan.coverage:.1%} covered")
        print(f"{name}: planned in {t_plan:.1f} s", file=sys.stderr, flush=True)
    print(f"NSGA-II {args.population} x {args.generations}; plan = plan() wall time, waypoints = its view-planning stage\n")
    print("| part | plan [s] | waypoints [s] | passes | recommended T [s] | fastest T [s] | planned | simulated |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    print("\n".join(rows))
    print("\n| part | face group | area [cm²] | passes | planned | simulated | accuracy RMS [µm] | uncovered |")
    print("|---|---|---:|---:|---:|---:|---:|---|")
    print("\n".join(groups))
    print(f"\ncoverage maps in {out}/")


if __name__ == "__main__":
    main()
