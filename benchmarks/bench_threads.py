"""The thread policy measured: plan() of the door example in 1 or 2 concurrent worker processes, with
each numeric library on 1 thread (the policy) or 2 (the libraries' default on this machine), and the
population's evaluation on a compute pool of 1 or 2 threads (SCANCELL_COMPUTE_THREADS).

    .venv/bin/python benchmarks/bench_threads.py [--repeat N]

Prints a Markdown table: median plan time per configuration and its ratio to the policy's.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PLAN_ONCE = r"""
import json, sys, time
from scancell.cell import model
from scancell.service.planning.plan import plan
cell = model.load()
task = json.loads(open(sys.argv[1]).read())
task["optimizer"] = {"population": 24, "generations": 20, "seed": 1}
plan(dict(task, task_id="warm"), cell)            # numba and caches warm
t = time.perf_counter()
plan(task, cell)
print(json.dumps({"plan_s": time.perf_counter() - t}))
"""


def run(threads: int, workers: int, compute: int) -> list[float]:
    env = {k: v for k, v in os.environ.items() if not k.endswith("_NUM_THREADS")}
    env["SCANCELL_NUMERIC_THREADS"] = str(threads)
    env["SCANCELL_COMPUTE_THREADS"] = str(compute)
    procs = [subprocess.Popen([sys.executable, "-c", PLAN_ONCE, str(ROOT / "examples" / "scan_door_panel.json")],
                              stdout=subprocess.PIPE, text=True, env=env) for _ in range(workers)]
    return [json.loads(p.communicate()[0])["plan_s"] for p in procs]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args()
    print(f"## plan() of examples/scan_door_panel.json (population 24, 20 generations), {os.cpu_count()} cores\n")
    print("| concurrent plans (processes) | numeric threads each | compute pool threads each | median plan time [s] "
          "| ratio to 1 numeric thread, no pool |")
    print("|---:|---:|---:|---:|---:|")
    for workers in (1, 2):
        base = None
        for threads, compute in ((1, 1), (2, 1), (1, 2)):
            times = [t for _ in range(args.repeat) for t in run(threads, workers, compute)]
            med = statistics.median(times)
            base = base or med
            print(f"| {workers} | {threads} | {compute} | {med:.2f} | {med / base:.2f} |", flush=True)


if __name__ == "__main__":
    main()
