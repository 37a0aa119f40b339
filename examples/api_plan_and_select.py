"""The Python API in a few lines: load the cell, plan the paper's task, pick a candidate by policy,
verify it independently and get the message a robot would receive.

    .venv/bin/python examples/api_plan_and_select.py [--generations N]
"""
import argparse
import json
from pathlib import Path

from scancell.cell import model
from scancell.service.planning import decision
from scancell.service.planning.plan import plan
from scancell.service.planning.selection import select

ap = argparse.ArgumentParser()
ap.add_argument("--generations", type=int, default=30)
args = ap.parse_args()

cell = model.load()                                               # the immutable cell model, loaded once
task = json.loads((Path(__file__).parent / "paper_joints.json").read_text())
task["optimizer"] = {"population": 24, "generations": args.generations, "seed": 1}

result = plan(task, cell)                                          # PlanResult: the front and how it was made
print(f"{len(result.candidates)} candidates; stage times (ms):",
      {k: round(v) for k, v in result.timings_ms.items()})
for c in result.candidates[:5]:
    print(f"  {c.index:2d}: T {c.time_s:6.2f} s  jerk {c.jerk_deg_s3:7.2f} deg/s³  energy {c.energy_j:7.1f} J")

for policy in decision.Policy:
    print(f"{policy.value:>10}: candidate {decision.select(result.F, policy)}")

chosen = select(result, cell, result.limits, policy="knee", operator="example")
print(f"selected candidate {chosen.candidate}: {chosen.report.summary()}")
print(f"trajectory {chosen.trajectory.trajectory_id}: {len(chosen.trajectory.samples)} samples, "
      f"{chosen.trajectory.knots[-1]:.2f} s, {len(chosen.trajectory.to_wire()) / 1024:.0f} KiB on the wire")
