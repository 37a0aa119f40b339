"""Figures of a plan result: joint profiles against limits, tcp speed, the 3-D path, the Pareto front
and, for scan tasks, the coverage map of the region."""
from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from scancell.cell.geometry import coverage as cov
from scancell.cell.raycast import CellScene
from scancell.schemas.results import PlanResult
from scancell.schemas.task import ScanSpec, ScanTask
from scancell.service.planning.plan import chosen_trajectory, resolve_limits, task_cell
from scancell.service.reports import plots

if TYPE_CHECKING:
    from scancell.cell.model import CellModel



def write_figures(result: PlanResult, cell: CellModel, out, task: ScanTask | None = None) -> list[str]:
    """Joint, TCP and 3-D path plots of the recommended candidate, the Pareto front and, for scan
    tasks (given the task), the coverage map of the region."""
    out = Path(out)
    traj, windows, specs = chosen_trajectory(result)
    c = result.candidates[result.recommended]
    title = f"{result.task_id}: candidate {c.index}, T = {c.time_s:.2f} s, jerk {c.jerk_deg_s3:.2f} deg/s³, " \
            f"energy {c.energy_j:.1f} J"
    limits = result.limits if result.limits is not None else \
        resolve_limits(task, cell) if task is not None else cell.limits_vendor
    plots.joint_profiles(out / "joints.png", traj, limits, title, traj.knots[5:-5])
    vmax = None if result.scan is None else result.scan.max_tcp_speed_m_s
    plots.tcp_profile(out / "tcp.png", traj, cell, windows, vmax, title, specs)
    plots.path_3d(out / "path3d.png", traj, cell, windows, title)
    plots.pareto(out / "pareto.png", result.F, {"recommended": result.recommended}, None,
                 f"{result.task_id}: Pareto front")
    names = ["joints.png", "tcp.png", "path3d.png", "pareto.png"]
    scan = result.scan
    if task is not None and isinstance(task.waypoints, ScanSpec) and scan is not None:
        tc = task_cell(task, cell)
        region = cov.sample_region(tc, task.waypoints, CellScene(tc), np.random.default_rng(0))   # as planned
        state = scan.state
        if len(state) == region.n:
            plots.coverage_map(out / "coverage.png", tc, region, state,
                               f"{result.task_id}: {scan.coverage:.1%} of the region covered")
            names.append("coverage.png")
    return names
