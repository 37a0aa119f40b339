"""Request-to-PlanResult latency over Zenoh on loopback (a real service and client session), and the
first request to a freshly started ``scancell serve`` process against its second.

Run: ``.venv/bin/python benchmarks/bench_service.py [--repeat N]``. Tasks as in examples/ (the paper
task with its 50 x 200 NSGA-II settings, the scan task with the cell's default optimiser).
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import zenoh

from scancell.cell import model as cell_model
from scancell.schemas.transport.client import PlannerClient
from scancell.schemas.transport.session import free_port, wait_alive, zenoh_config
from scancell.service.adapters.zenoh_service import PlannerService

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    ep = f"tcp/127.0.0.1:{free_port()}"
    cell = cell_model.load()
    server = zenoh.open(zenoh_config(listen=[ep]))
    service = PlannerService(cell, server, workers=1, queue=4, start_from="task")
    client_session = zenoh.open(zenoh_config(connect=[ep]))
    client = PlannerClient(client_session)
    time.sleep(0.5)
    rows = []
    try:
        for name in ("paper_joints", "scan_door_panel"):
            task = json.loads((EXAMPLES / f"{name}.json").read_text())
            task["selection"] = {"mode": "operator"}
            lat, inner = [], []
            for i in range(args.repeat + 1):
                task["task_id"] = f"bench-{name}-{i}"
                t = time.perf_counter()
                ok, doc = client.plan(json.dumps(task).encode(), 600)
                if not ok:
                    raise SystemExit(f"{name}: {doc}")
                if i:  # the first run warms caches
                    lat.append(time.perf_counter() - t)
                    inner.append(sum(doc["timings_ms"].values()) / 1e3)
            rows.append((name, statistics.median(lat), statistics.median(inner), len(doc["candidates"])))
    finally:
        service.close(5)
        client_session.close()
        server.close()
    print(f"## Request to PlanResult over Zenoh loopback (median of {args.repeat})\n")
    print("| task | request-to-result [s] | of which planning [s] | candidates |")
    print("|---|---:|---:|---:|")
    for name, a, b, n in rows:
        print(f"| {name} | {a:.2f} | {b:.2f} | {n} |")
    print()
    first_request()


def first_request() -> None:
    """`scancell serve` as its own process (it warms before it declares itself): the scan example's
    first request against its second, same process, same task apart from its id."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    exe = Path(sys.executable).with_name("scancell")
    with tempfile.TemporaryDirectory() as tmp:
        t_start = time.perf_counter()
        proc = subprocess.Popen([str(exe), "serve", "--listen", ep, "--start-from", "task", "--workers", "1",
                                 "--state", os.path.join(tmp, "state.sqlite3")],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        session = zenoh.open(zenoh_config(connect=[ep]))
        try:
            wait_alive(session, "cell1", {"planner"}, 120)
            ready = time.perf_counter() - t_start
            client = PlannerClient(session)
            task = json.loads((EXAMPLES / "scan_door_panel.json").read_text())
            task["selection"] = {"mode": "operator"}
            lat = []
            for i in range(2):
                task["task_id"] = f"first-{i}"
                t = time.perf_counter()
                ok, doc = client.plan(json.dumps(task).encode(), 600)
                if not ok:
                    raise SystemExit(f"first request: {doc}")
                lat.append(time.perf_counter() - t)
        finally:
            session.close()
            proc.terminate()
            proc.wait(60)
    print("## First request to a new `scancell serve` (scan_door_panel)\n")
    print("| serve start to liveliness [s] | first request [s] | second request [s] | first / second |")
    print("|---:|---:|---:|---:|")
    print(f"| {ready:.2f} | {lat[0]:.2f} | {lat[1]:.2f} | {lat[0] / lat[1]:.2f} |")


if __name__ == "__main__":
    main()
