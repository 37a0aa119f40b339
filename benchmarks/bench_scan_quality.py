"""Scan quality on the scan-quality set (tests/parts.py) and the door example: per part the
warm plan time, passes, planned vs simulated coverage, worst path deviation, standoff error and
speed variation (the verifier at 1 ms), the fastest candidate's execution time and what is not
covered and why.

Run: ``.venv/bin/python benchmarks/bench_scan_quality.py [--parts NAME ...] [--generations N]``.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from scancell.cell import model as cell_model  # noqa: E402
from scancell.scanner_sim.assembler import quality  # noqa: E402
from scancell.scanner_sim.scanner import simulate_scan  # noqa: E402
from scancell.schemas.errors import PlanError  # noqa: E402
from scancell.schemas.task import parse  # noqa: E402
from scancell.service.planning.plan import chosen_trajectory, plan, task_cell  # noqa: E402
from tests.parts import case_cells  # noqa: E402
from tests.service.planning.test_scan_quality import scan_task  # noqa: E402


def run(name: str, cell, doc: dict) -> str:
    with contextlib.suppress(PlanError):
        plan(doc, cell)                                     # warm: numba, open3d, caches
    t = time.perf_counter()
    try:
        res = plan(doc, cell)
    except PlanError as exc:
        return f"| {name} | {time.perf_counter() - t:.2f} | – | {exc.code.value}: {exc.message[:90]} | | | | | |"
    dt = time.perf_counter() - t
    task = parse(doc)
    tc = task_cell(task, cell)
    traj, windows, _ = chosen_trajectory(res)
    sim = simulate_scan(tc, traj, windows, np.random.default_rng(1))
    q = quality(tc, sim["points"], sim["pass_ids"], sim["profile_ids"], task.waypoints)
    sc = res.scan
    rep = sc.report
    short = ", ".join(f"{k} {v['fraction']:.1%}" for k, v in sc.uncovered.items() if v["fraction"] >= 0.001)
    return (f"| {name} | {dt:.2f} | {sc.pass_count} | {sc.coverage:.1%} / {q['coverage']:.1%} "
            f"| {max(f.path_deviation_m for f in rep) * 1e3:.3f} | {max(f.standoff_error_m for f in rep) * 1e3:.3f} "
            f"| ±{max(f.speed_variation for f in rep):.2%} | {min(c.time_s for c in res.candidates):.1f} "
            f"| {short or '–'} |")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--parts", nargs="*", help="case names (default: all, and the door example)")
    ap.add_argument("--generations", type=int, default=None, help="NSGA-II generations (default: the cell's)")
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as d:
        cases = case_cells(Path(d))
        names = args.parts or [*cases, "door_example"]
        for name in names:
            if name == "door_example":
                cell = cell_model.load()
                doc = json.loads((ROOT / "examples" / "scan_door_panel.json").read_text())
                required = doc["waypoints"]["scan"]["coverage"]
            else:
                cell, region, over = cases[name]
                doc = scan_task(name, region, over)
                required = doc["waypoints"]["scan"]["coverage"]
                doc.pop("optimizer")
            if args.generations:
                doc["optimizer"] = {"generations": args.generations}
            rows.append(run(name, cell, doc) + f" {required:.0%} |")
            print(rows[-1], file=sys.stderr)
    print("## Scan quality per part (warm plan; planned vs simulated coverage; verifier at 1 ms)\n")
    print("| part | plan [s] | passes | coverage planned / simulated | path dev [mm] | standoff err [mm] "
          "| speed var | fastest [s] | not covered | required |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---|---:|")
    for r in rows:
        print(r)


if __name__ == "__main__":
    main()
