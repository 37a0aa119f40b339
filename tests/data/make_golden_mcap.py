"""Write tests/data/golden.mcap: one small task's whole audit chain (request, progress, result, front,
selection, trajectory, joint states along it, robot status) as the recorder writes it.

Run from the project root to regenerate (then update the figures in tests/service/test_audit.py):
    .venv/bin/python tests/data/make_golden_mcap.py
"""
from __future__ import annotations

import hashlib
import json
import shutil
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from scancell.cell import model as cell_model
from scancell.cell.motion.trajectory import Trajectory
from scancell.schemas.keys import CellKeys
from scancell.schemas.messages import (
    JointState,
    ParetoFront,
    PlanProgress,
    PlanRequest,
    RobotState,
    RobotStatus,
    SelectionMode,
    Stage,
)
from scancell.schemas.task import parse
from scancell.schemas.wire import dumps
from scancell.service.planning.plan import plan, task_cell
from scancell.service.planning.selection import select
from scancell.service.recorder import McapLog

OUT = Path(__file__).resolve().parent / "golden.mcap"
T0 = 1_797_000_000_000_000_000          # fixed stamps: the file's content does not depend on when it was made


def main() -> None:
    task = json.loads((Path(__file__).resolve().parents[2] / "examples" / "paper_joints.json").read_text())
    task.update(task_id="golden", operator="ann", optimizer={"population": 8, "generations": 4, "seed": 1},
                selection={"mode": "operator"}, workpiece={"name": "plate"})      # a small mesh attachment
    cell = task_cell(parse(task), cell_model.load())
    k = CellKeys(cell.cell_id)
    result = plan(task, cell)
    chosen = select(result, cell, result.limits, candidate=result.recommended, operator="ann",
                    trajectory_id="golden-traj")
    traj = Trajectory.from_message(chosen.trajectory)
    sent = replace(traj.to_message("golden-traj", "golden", cell.joint_names, 0.05),
                   stamp_ns=T0, scan_windows_s=chosen.trajectory.scan_windows_s)   # samples every 50 ms: small
    tmp = Path(tempfile.mkdtemp())
    log = McapLog(tmp, cell, chunk_s=0.0)
    t = T0

    def put(key, payload: bytes, dt_ns: int = 1_000_000) -> None:
        nonlocal t
        t += dt_ns
        log.write(key, k.relative(key), payload, t)

    digest = hashlib.sha256(dumps(task)).hexdigest()
    put(k.request("golden"), PlanRequest("golden", t, digest, task, "ann", k.plan).to_wire())
    put(k.progress("golden"), PlanProgress("golden", t, Stage.QUEUED, 0.0).to_wire())
    put(k.progress("golden"), PlanProgress("golden", t, Stage.DONE, 1234.5).to_wire())
    put(k.result("golden"), result.to_wire())
    put(k.pareto("golden"), ParetoFront.of(result, SelectionMode.OPERATOR, t).to_wire())
    put(k.selection("golden"), replace(chosen.ack, stamp_ns=t).to_wire())
    put(k.trajectory, sent.to_wire())
    put(k.robot_status, RobotStatus(t, RobotState.EXECUTING, "golden-traj", 0.0, None).to_wire())
    for ti in np.linspace(0.0, traj.duration_s, 40):
        q, qd = traj.evaluate([ti])[0], traj.evaluate([ti], 1)[0]
        put(k.joint_states, JointState(t, list(cell.joint_names), q.tolist(), qd.tolist(), [0.0] * 6,
                                       "golden-traj", float(ti)).to_wire(), 100_000_000)
    put(k.robot_status, RobotStatus(t, RobotState.DONE, "golden-traj", 1.0, None).to_wire())
    log.close()
    shutil.move(str(log.path), OUT)
    print(f"wrote {OUT} ({OUT.stat().st_size} bytes): candidate {chosen.candidate}, "
          f"{len(result.candidates)} candidates, T {result.candidates[chosen.candidate].time_s:.4f} s")


if __name__ == "__main__":
    main()
