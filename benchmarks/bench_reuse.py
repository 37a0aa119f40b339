"""The same part again: a task planned from scratch against the same task content under a new id,
answered from the planner's store of plans (content-addressed, verified again) through a real
service and client on loopback Zenoh, in one process (one machine, one load: read the ratio).

Run: ``.venv/bin/python benchmarks/bench_reuse.py [--repeat N]``. Tasks: the paper task with its
50 x 200 NSGA-II and the door example (the cell's default optimiser).
"""
from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import zenoh

from scancell.cell import model as cell_model
from scancell.schemas.transport.client import PlannerClient
from scancell.schemas.transport.session import free_port, wait_alive, zenoh_config
from scancell.service.adapters.task_store import TaskStore
from scancell.service.adapters.zenoh_service import PlannerService

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    cell = cell_model.load()
    ep = f"tcp/127.0.0.1:{free_port()}"
    server = zenoh.open(zenoh_config(listen=[ep]))
    with tempfile.TemporaryDirectory() as tmp:
        service = PlannerService(cell, server, workers=1, queue=4, store=TaskStore(Path(tmp) / "s.sqlite3"),
                                 start_from="task")
        client = PlannerClient(zenoh.open(zenoh_config(connect=[ep])))
        wait_alive(client.session, "cell1", {"planner"}, 60)
        rows = []
        for name in ("paper_joints.json", "scan_door_panel.json"):
            task = json.loads((EXAMPLES / name).read_text())
            task["selection"] = {"mode": "operator"}
            t0 = time.perf_counter()
            ok, first = client.plan(json.dumps({**task, "task_id": f"{name[:-5]}-0"}).encode(), 600)
            fresh = time.perf_counter() - t0
            assert ok, first
            again = []
            for i in range(args.repeat):
                t0 = time.perf_counter()
                ok, doc = client.plan(json.dumps({**task, "task_id": f"{name[:-5]}-{i + 1}"}).encode(), 600)
                again.append(time.perf_counter() - t0)
                assert ok and doc["reused_from"] == f"{name[:-5]}-0", doc
            verify_ms = doc["timings_ms"]["reuse_verify"]
            rows.append((name, fresh, statistics.median(again), verify_ms / 1e3))
        service.close(1.0)
        service.store.close()
        client.session.close()
    server.close()
    print("| task | planned (s) | the same part again (s, median) | of which verification (s) | ratio |")
    print("|---|---:|---:|---:|---:|")
    for name, fresh, again, ver in rows:
        print(f"| {name} | {fresh:.2f} | {again:.2f} | {ver:.2f} | {fresh / again:.1f}x |")


if __name__ == "__main__":
    main()
