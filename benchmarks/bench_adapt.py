"""The same part displaced: a stored plan adapted to the part moved (as a fixture or a registration step
reports it) against planning the displaced part from scratch, in one process (one machine, one load:
read the ratios).

Run: ``.venv/bin/python benchmarks/bench_adapt.py [--task examples/scan_door_panel.json] [--poses 5]
[--fresh 2] [--seed 1]``. Poses are drawn with ``numpy.random.default_rng(seed)``: the part's origin
moved up to the cell's bound in the table plane and turned up to its bound about the vertical. For
``--fresh`` of them the displaced part is also planned from scratch: its time and its fastest candidate
beside the adapted one's (for the first ``--fresh`` poses adapted).
"""
from __future__ import annotations

import argparse
import copy
import json
import statistics
import time
from pathlib import Path

import numpy as np

from scancell.cell import model as cell_model
from scancell.cell import transforms as tf
from scancell.schemas.task import parse
from scancell.service.planning.adapt import adapt
from scancell.service.planning.plan import TaskContext, plan
from scancell.service.planning.reuse import reuse

ROOT = Path(__file__).resolve().parents[1]


def moved_task(doc: dict, X_WP: np.ndarray, rng: np.random.Generator, max_m: float, max_deg: float, i: int) -> dict:
    r, phi = max_m * np.sqrt(rng.uniform(0.0, 0.95)), rng.uniform(0.0, 2 * np.pi)
    yaw = rng.uniform(-0.95, 0.95) * max_deg
    X = tf.make(tf.rpy_matrix(np.radians([0.0, 0.0, yaw])) @ X_WP[:3, :3],
                X_WP[:3, 3] + np.array([r * np.cos(phi), r * np.sin(phi), 0.0]))
    out = copy.deepcopy(doc)
    out["task_id"] = f"moved-{i}"
    out["workpiece"] = {**(doc.get("workpiece") or {}), "pose": tf.to_pose(X)}
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--task", default=str(ROOT / "examples" / "scan_door_panel.json"))
    ap.add_argument("--poses", type=int, default=5)
    ap.add_argument("--fresh", type=int, default=2)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    cell = cell_model.load()
    doc = json.loads(Path(args.task).read_text())
    plan(copy.deepcopy(doc) | {"task_id": "warm"}, cell)                         # numba's kernels loaded
    t0 = time.perf_counter()
    stored = plan(copy.deepcopy(doc), cell)
    planned_s = time.perf_counter() - t0
    ctx0 = TaskContext.of(parse(copy.deepcopy(doc)), cell)
    again = []
    for i in range(3):
        task = parse(copy.deepcopy(doc) | {"task_id": f"again-{i}"})
        t0 = time.perf_counter()
        assert reuse(stored, task, ctx0.cell, ctx0.limits) is not None
        again.append(time.perf_counter() - t0)
    rng = np.random.default_rng(args.seed)
    cfg = cell.config.planning
    rows = []
    for i in range(args.poses):
        d = moved_task(doc, ctx0.cell.X_WP, rng, cfg.adapt_max_translation_m, cfg.adapt_max_rotation_deg, i)
        ctx = TaskContext.of(parse(d), cell)
        t0 = time.perf_counter()
        out = adapt(stored, ctx0.cell.X_WP, ctx)
        took = time.perf_counter() - t0
        fresh = None
        if out.ok and sum(r[3] is not None for r in rows) < args.fresh:
            t0 = time.perf_counter()
            f = plan(copy.deepcopy(d), cell)
            fresh = (time.perf_counter() - t0, float(f.F[:, 0].min()))
        rows.append((i, out, took, fresh))
    print(f"Task {Path(args.task).name}: planned from scratch in {planned_s:.2f} s, fastest "
          f"{stored.F[:, 0].min():.2f} s; the same part again (reuse, verified) median "
          f"{statistics.median(again):.3f} s\n")
    print("| pose | moved (mm) | turned (deg) | outcome | adapt (s) | ik / certify / retime / verify (s) "
          "| retimed / dropped | fastest adapted (s) | planned afresh (s) | its fastest (s) | fresh / adapt |")
    print("|---|---:|---:|---|---:|---|---|---:|---:|---:|---:|")
    for i, out, took, fresh in rows:
        ms = out.timings_ms
        stages = " / ".join(f"{ms.get(k, 0.0) / 1e3:.2f}" for k in ("adapt_ik", "adapt_certify", "adapt_retime",
                                                                        "adapt_verify"))
        r = out.result
        counts = f"{r.adapted['retimed']} / {r.adapted['dropped']}" if r is not None else "-"
        fastest = f"{r.F[:, 0].min():.2f}" if r is not None else "-"
        fr = ("-", "-", "-") if fresh is None else (f"{fresh[0]:.2f}", f"{fresh[1]:.2f}", f"{fresh[0] / took:.1f}x")
        print(f"| {i} | {out.translation_m * 1e3:.2f} | {out.rotation_deg:.2f} | {out.status.value} | {took:.2f} | "
              f"{stages} | {counts} | {fastest} | {fr[0]} | {fr[1]} | {fr[2]} |")


if __name__ == "__main__":
    main()
