"""Timing truth of the EC66 adapter: a planned scan trajectory streamed through Elite's protocol to the
simulated controller (real TCP on loopback, real time), and what the controller executed compared with
the plan at 1 ms.

Reports: the delay between the stream and the motion against the configured lookahead; the position
error of the executed arm against the plan at the same time (joints and tcp); the error of the adapter's
joint-state stamps (the tcp where the plan says the arm is at the stamped trajectory time, against where
the arm really was: what the scanner's exposures inherit); and the scan passes' path, speed and standoff
checks run again on the executed motion.

Run: ``.venv/bin/python benchmarks/bench_ec66.py [--task examples/scan_door_panel.json] [--policy min_time]``.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import zenoh
from scipy.interpolate import make_interp_spline

from scancell.cell import model as cell_model
from scancell.cell.kinematics import fk_batch
from scancell.cell.motion.trajectory import Trajectory
from scancell.cell.motion.verify import verify_passes
from scancell.cell.placements import PlannedCells
from scancell.robot.ec66 import EC66Robot, with_endpoint
from scancell.scanner_sim.ec_controller import EliteControllerSim
from scancell.schemas.transport.session import free_port, wait_alive, zenoh_config
from scancell.service.planning.plan import plan
from scancell.service.planning.selection import select

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--task", default=str(ROOT / "examples" / "scan_door_panel.json"))
    ap.add_argument("--policy", default="min_time")
    args = ap.parse_args()
    cell = cell_model.load()
    task = json.loads(Path(args.task).read_text())
    t0 = time.perf_counter()
    result = plan(task, cell)
    chosen = select(result, cell, result.limits, policy=args.policy, operator="bench")
    msg = chosen.trajectory
    print(f"planned {task['task_id']} in {time.perf_counter() - t0:.1f} s; candidate {chosen.candidate} "
          f"({msg.knots[-1]:.2f} s)")

    sim = EliteControllerSim(cell, cmd_port=0, monitor_port=0, q0=np.asarray(msg.samples[0]["q"]))
    cfg = with_endpoint(cell.config.controller, "127.0.0.1", sim.cmd_port, sim.monitor_port)
    ep = f"tcp/127.0.0.1:{free_port()}"
    a, b = zenoh.open(zenoh_config(listen=[ep])), zenoh.open(zenoh_config(connect=[ep]))
    robot = EC66Robot(cell, a, cfg)
    states, status = [], []
    subs = [b.declare_subscriber("scancell/cell1/robot/joint_states",
                                 lambda s: states.append(json.loads(s.payload.to_bytes()))),
            b.declare_subscriber("scancell/cell1/robot/status", lambda s: status.append(json.loads(s.payload.to_bytes())))]
    pub = b.declare_publisher("scancell/cell1/robot/trajectory", congestion_control=zenoh.CongestionControl.BLOCK)
    wait_alive(b, "cell1", {"robot"}, 60)
    while not pub.matching_status.matching or robot.latest is None:
        time.sleep(0.05)
    tid = msg.trajectory_id
    pub.put(msg.to_wire())
    while not [s for s in status if s.get("trajectory_id") == tid and s["state"] in ("done", "fault")]:
        time.sleep(0.1)
    final = [s for s in status if s.get("trajectory_id") == tid][-1]
    t, q = sim.executed()
    start = sim.stream_starts[-1]
    first = start - cfg.lookahead_ms / 1000.0
    robot.close()
    sim.close()
    for s in subs:
        s.undeclare()
    b.close()
    a.close()
    if final["state"] != "done":
        raise SystemExit(f"the trajectory did not run: {final}")

    traj = Trajectory.from_message(msg)
    rel = t - start
    plan_q = traj.evaluate(rel)
    err = np.abs(q - plan_q)
    tcp_err = np.linalg.norm(fk_batch(cell, q)[1][:, :3, 3] - fk_batch(cell, plan_q)[1][:, :3, 3], axis=1)
    # the delay the motion shows: the shift of the plan that fits the executed arm best
    shifts = np.arange(-0.02, 0.02, 0.0005)
    fit = [np.max(np.abs(q - traj.evaluate(rel - d))) for d in shifts]
    delay = (start - first) + shifts[int(np.argmin(fit))]
    run = [s for s in states if s.get("trajectory_id") == tid and s.get("trajectory_time_s") is not None]
    pos = np.array([s["position"] for s in run])
    at = traj.evaluate([s["trajectory_time_s"] for s in run])
    stamp_mm = np.linalg.norm(fk_batch(cell, pos)[1][:, :3, 3] - fk_batch(cell, at)[1][:, :3, 3], axis=1) * 1e3
    # the scan passes on what the controller executed (a quintic through its 1 ms states)
    tt = np.r_[0.0, rel]
    qq = np.vstack([traj.evaluate([0.0]), q])
    keep = np.r_[True, np.diff(tt) > 1e-6]
    bs = make_interp_spline(tt[keep], qq[keep], k=5)
    executed = Trajectory(np.asarray(bs.t), np.asarray(bs.c), 5)
    passes = list(msg.scan.passes) if msg.scan is not None else []
    pcell = PlannedCells(cell).for_message(msg)
    v_plan, f_plan = verify_passes(traj, pcell, passes)
    v_exec, f_exec = verify_passes(executed, pcell, passes)

    print("\n| figure | value |\n|---|---:|")
    print(f"| trajectory | {traj.duration_s:.2f} s, {len(msg.scan.passes) if msg.scan else 0} passes, "
          f"{len(t)} executed 1 ms states |")
    print(f"| lookahead configured / delay measured | {cfg.lookahead_ms} ms / {delay * 1e3:.1f} ms |")
    print(f"| joint error at 1 ms, max / rms | {err.max():.2e} / {np.sqrt(np.mean(err ** 2)):.2e} rad |")
    print(f"| tcp error at 1 ms, max | {tcp_err.max() * 1e3:.4f} mm |")
    print(f"| joint states / their stamp error (tcp), max / median | {len(run)} / {stamp_mm.max():.3f} / "
          f"{np.median(stamp_mm):.3f} mm |")
    print(f"| pass violations planned / executed | {len(v_plan)} / {len(v_exec)} |")
    if f_plan:
        dev = max(f.path_deviation_m for f in f_exec) * 1e3, max(f.path_deviation_m for f in f_plan) * 1e3
        spd = max(f.speed_variation for f in f_exec), max(f.speed_variation for f in f_plan)
        print(f"| pass path deviation executed / planned, max | {dev[0]:.3f} / {dev[1]:.3f} mm |")
        print(f"| pass speed variation executed / planned, max | {spd[0]:.3%} / {spd[1]:.3%} |")
    for v in v_exec[:5]:
        print(f"  executed pass violation: {v.describe()}")


if __name__ == "__main__":
    main()
