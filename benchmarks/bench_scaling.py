"""How plan() grows: via-point tasks of 13, 50 and 200 points and scan tasks of about 9, 18, 36 and
72 passes, with the time of every stage.

    .venv/bin/python benchmarks/bench_scaling.py [--generations N]

Via-point tasks are smooth random joint paths near the paper's (free of the cell's obstacles, so the
connections are straight); scan tasks are the door example's region with the line width (and so the
number of raster passes) scaled and 50 % coverage asked. Prints one Markdown table per kind; the first plan of each kind
only warms caches.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from scancell.cell import model as cell_model
from scancell.schemas.errors import PlanError
from scancell.service.planning.plan import plan

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
STAGES = ("waypoints", "path_planning", "anchor", "optimise", "verify")


def free_path(cell, n: int, rng: np.random.Generator) -> np.ndarray:
    """n via-points (n, 6): the paper's Table 2 path resampled to n points (a cubic through its 13),
    each point moved at random by up to 0.05 rad per joint and kept when it is 2 cm clear."""
    from scipy.interpolate import CubicSpline

    from scancell.service.reports import paper

    ws = cell.workspace()
    base = paper.problem(cell).via_points
    path = CubicSpline(np.linspace(0.0, 1.0, len(base)), base)(np.linspace(0.0, 1.0, n))
    out = path.copy()
    for i in range(1, n - 1):
        for _ in range(20):
            q = path[i] + rng.uniform(-0.05, 0.05, 6)
            if ws.collision.has_clearance(q, 0.02):
                out[i] = q
                break
    return out


def row(label: str, r, seconds: float) -> str:
    t = r.timings_ms
    stages = " | ".join(f"{t.get(s, 0.0) / 1e3:.2f}" for s in STAGES)
    return f"| {label} | {len(r.via_points)} | {len(r.candidates)} | {stages} | {seconds:.2f} |"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--generations", type=int, default=None, help="NSGA-II generations (default: the cell's)")
    args = ap.parse_args()
    cell = cell_model.load()
    opt = {} if args.generations is None else {"generations": args.generations}
    head = ("| {} | via-points | candidates | " + " | ".join(f"{s} [s]" for s in STAGES) + " | total [s] |\n"
            "|---|---:|---:|" + "---:|" * (len(STAGES) + 1))

    rng = np.random.default_rng(13)
    print("## Via-point tasks (joints, cell limits)\n")
    print(head.format("points"))
    for k, n in enumerate((13, 13, 50, 200)):
        task = {"task_id": f"joints-{n}", "waypoints": {"joints": free_path(cell, n, rng).tolist()}, "optimizer": opt}
        t = time.perf_counter()
        r = plan(task, cell)
        if k:
            print(row(str(n), r, time.perf_counter() - t))

    base = json.loads((EXAMPLES / "scan_door_panel.json").read_text())
    sc = cell.config.scanner
    width = 2.0 * sc.standoff_m * np.tan(np.radians(sc.fan_angle_deg) / 2.0)
    print("\n## Scan tasks (the door example's region, the line width scaled for the number of passes)\n")
    print(head.format("line width / passes"))
    for k, scale in enumerate((1.0, 1.0, 0.5, 0.25, 0.125)):
        task = json.loads(json.dumps(base))
        task["waypoints"]["scan"].update(line_width_m=float(width * scale), coverage=0.5)
        task["optimizer"] = opt
        t = time.perf_counter()
        try:
            r = plan(task, cell)
        except PlanError as exc:
            print(f"| {width * scale * 1e3:.1f} mm | {exc.code.value}: {exc.message[:120]} |")
            continue
        if k:
            passes = r.scan.pass_count if r.scan is not None else 0
            print(row(f"{width * scale * 1e3:.1f} mm / {passes}", r, time.perf_counter() - t))


if __name__ == "__main__":
    main()
