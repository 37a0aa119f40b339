"""Simulated hardware on the example scan task: real-time factor of the robot at --speed, laser
rays per second, assembly time, and the scan's coverage and accuracy.

Run: ``.venv/bin/python benchmarks/bench_sim.py [--speed 20]``.
"""
from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import zenoh

from scancell.cell import model as cell_model
from scancell.scanner_sim.assembler import Assembler
from scancell.scanner_sim.robot import RobotSimulator
from scancell.scanner_sim.scanner import LaserModel, ScannerSimulator
from scancell.schemas.transport.client import PlannerClient
from scancell.schemas.transport.session import free_port, wait_alive, zenoh_config
from scancell.service.adapters.zenoh_service import PlannerService

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--speed", type=float, default=20.0)
    ap.add_argument("--out", default="out/bench_sim")
    ap.add_argument("--processes", action=argparse.BooleanOptionalAction, default=True,
                    help="run the robot and scanner simulators as separate processes (as deployed)")
    args = ap.parse_args()
    cell = cell_model.load()

    laser = LaserModel(cell)
    rng = np.random.default_rng(0)
    X = np.tile(np.eye(4), (200, 1, 1))
    X[:, :3, :3] = np.diag([1.0, -1.0, -1.0])
    X[:, :3, 3] = [0.4, 0.25, 0.27]
    laser.profiles(X, rng)
    t = time.perf_counter()
    for _ in range(5):
        laser.profiles(X, rng)
    rays = 5 * 200 * laser.n / (time.perf_counter() - t)

    ep = f"tcp/127.0.0.1:{free_port()}"
    S = [zenoh.open(zenoh_config(listen=[ep]))] + [zenoh.open(zenoh_config(connect=[ep])) for _ in range(4)]
    svc = PlannerService(cell, S[0])
    asm = Assembler(cell, S[3], Path(args.out))
    procs, robot, scanner = [], None, None
    if args.processes:
        # deployed as in compose: the robot and the scanner are processes of their own
        exe = str(Path(sys.executable).parent / "scancell")
        for comp in ("robot", "scanner"):
            procs.append(subprocess.Popen([exe, "sim", comp, "--connect", ep, "--speed", str(args.speed)],
                                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        wait_alive(S[4], cell.cell_id, {"robot", "scanner"}, 60)
    else:
        robot = RobotSimulator(cell, S[1], speed=args.speed)
        scanner = ScannerSimulator(cell, S[2])
    status = []
    S[4].declare_subscriber("scancell/cell1/robot/status",
                            lambda x: status.append((time.perf_counter(), json.loads(x.payload.to_bytes()))))
    time.sleep(0.5)
    task = json.loads((EXAMPLES / "scan_door_panel.json").read_text())
    ok, result = PlannerClient(S[4]).plan(json.dumps(task).encode(), 300)
    assert ok, result
    t_end = time.time() + 300
    while time.time() < t_end and not asm.results:
        time.sleep(0.1)
    starts = [t for t, d in status if d["state"] == "executing"]
    dones = [(t, d) for t, d in status if d["state"] == "done"]
    t_exec = dones[0][0] - starts[0]
    traj_id = dones[0][1]["trajectory_id"]
    q = asm.results[traj_id]
    for x in (asm, scanner, robot):
        if x is not None:
            x.close()
    for p in procs:
        p.send_signal(signal.SIGTERM)
        p.wait(30)
    svc.close(2)
    for s in S:
        s.close()
    cand = result["candidates"][result["recommended"]]
    where = "robot and scanner as separate processes" if args.processes else "all components in one process"
    print(f"## Simulated scan of examples/scan_door_panel.json at --speed {args.speed:g} ({where})\n")
    print("| figure | value |")
    print("|---|---:|")
    print(f"| trajectory duration (simulated) | {cand['time_s']:.2f} s |")
    print(f"| execution wall time | {t_exec:.2f} s |")
    print(f"| real-time factor | {cand['time_s'] / t_exec:.1f}x |")
    print(f"| laser rays per second (batched open3d casting) | {rays:,.0f} |")
    print(f"| profiles | {q['profiles']} |")
    print(f"| assembly (filters, normals, PLY, quality) | {q['assembly_s']:.2f} s |")
    print(f"| cloud points (after voxel and outlier filters) | {q['cloud_points']:,} |")
    print(f"| coverage (within {q['coverage_radius_m'] * 1e3:g} mm) | {q['coverage']:.1%} |")
    print(f"| accuracy RMS / 95th percentile | {q['accuracy_rms_m'] * 1e6:.0f} µm / {q['accuracy_p95_m'] * 1e6:.0f} µm |")
    print(f"| spacing along / across passes | {q['spacing_along_pass_m'] * 1e3:.2f} mm / {q['spacing_across_pass_m'] * 1e3:.2f} mm |")


if __name__ == "__main__":
    main()
