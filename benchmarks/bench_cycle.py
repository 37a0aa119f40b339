"""Fastest executed scan time against a stated lower bound (service/planning/cycle.py): the measured
sections at the task's top tcp speed, every other segment at its largest joint displacement over the
joint's velocity limit. Plans each example once from scratch (warm), in this process.

Run: ``.venv/bin/python benchmarks/bench_cycle.py [--examples scan_door_panel.json scan_housing.json]``.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from scancell.cell import model as cell_model
from scancell.service.planning.cycle import lower_bound
from scancell.service.planning.plan import plan

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--examples", nargs="+", default=["scan_door_panel.json", "scan_housing.json"])
    args = ap.parse_args()
    cell = cell_model.load()
    plan(dict(json.loads((EXAMPLES / "paper_joints.json").read_text()), task_id="warm",
              optimizer={"population": 8, "generations": 2}), cell)               # compile and cache first
    rows = []
    for name in args.examples:
        task = json.loads((EXAMPLES / name).read_text())
        t0 = time.perf_counter()
        res = plan({**task, "task_id": name.removesuffix(".json")}, cell)
        planned = time.perf_counter() - t0
        b = lower_bound(res)
        fastest = min(c.time_s for c in res.candidates)
        rec = res.candidates[res.recommended].time_s
        passes = 0 if res.scan is None else len(res.scan.passes)
        rows.append((name, passes, planned, fastest, rec, b))
    print("| task | passes | plan (s) | fastest (s) | recommended (s) | lower bound (s): passes + rest | fastest / bound |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for name, passes, planned, fastest, rec, b in rows:
        print(f"| {name} | {passes} | {planned:.1f} | {fastest:.2f} | {rec:.2f} | {b.total_s:.2f} = "
              f"{b.passes_s:.2f} + {b.transitions_s:.2f} | {fastest / b.total_s:.2f} |")


if __name__ == "__main__":
    main()
