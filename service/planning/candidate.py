"""A candidate of a PlanResult as a motion: its trajectory, its pass specifications, its independent
verification and its wire form (the JointTrajectory the robot executes)."""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from scancell.cell.limits import JointLimits
from scancell.cell.motion.trajectory import Trajectory
from scancell.cell.motion.verify import VerificationReport, verify
from scancell.schemas.messages import JointTrajectory
from scancell.schemas.results import Candidate, PlanResult, ScanSummary
from scancell.schemas.trajectory_scan import PassSpec, TrajectoryScan, WorkpieceRef
from scancell.service.planning.timing import Evaluation

if TYPE_CHECKING:
    from scancell.cell.model import CellModel



def candidates_from(H: np.ndarray, ev: Evaluation, clearances=None, weights=None, speeds=None) -> list[Candidate]:
    """Candidates from segment durations H (K, n) and their evaluation."""
    out = []
    for i in range(len(H)):
        peaks = {k: np.asarray(v[i]) for k, v in ev.peaks.items()}
        out.append(Candidate(i, np.asarray(H[i]), float(ev.F[i, 0]), float(ev.F[i, 1]), float(ev.F[i, 2]), peaks,
                             None if clearances is None else float(clearances[i]),
                             None if weights is None else np.asarray(weights[i]),
                             None if speeds is None else np.asarray(speeds[i])))
    return out


def pass_specs(scan: ScanSummary | None, knots_s: np.ndarray, speeds_m_s) -> list[PassSpec]:
    """The passes of a scan result as verifier specs for one candidate (its knot times and pass speeds)."""
    if scan is None:
        return []
    out = []
    for p, v in zip(scan.passes, speeds_m_s):
        a, b = p.via_window
        out.append(PassSpec((float(knots_s[a]), float(knots_s[b])), np.asarray(p.path_m, float), float(v),
                            p.standoff_m, p.path_tolerance_m, p.speed_tolerance, p.standoff_tolerance_m,
                            p.max_normal_angle_deg))
    return out


def chosen_trajectory(result: PlanResult, index: int | None = None) -> tuple[Trajectory, list, list]:
    """The trajectory of a candidate (default: the recommended one), its scan windows in seconds and
    its passes as verifier specs."""
    i = result.recommended if index is None else index
    c = result.candidates[i]
    traj = Trajectory.through(result.via_points, c.durations_s)
    specs = pass_specs(result.scan, traj.knots[5:-5], c.pass_speeds_m_s)
    return traj, [s.window_s for s in specs], specs


def verify_candidate(result: PlanResult, k: int, cell: CellModel, limits: JointLimits) -> VerificationReport:
    """The independent verification of candidate k of ``result``: limits at 1 ms, start and end,
    clearance certified for all t, the scan speed and every pass's tracking (what plan() reports on
    its recommended candidate and what a selection checks)."""
    traj, windows, specs = chosen_trajectory(result, k)
    vmax = None if result.scan is None else result.scan.max_tcp_speed_m_s
    return verify(traj, limits, cell, start_q=result.via_points[0], end_q=result.via_points[-1],
                  certify_collision=True, scan_windows=windows, max_tcp_speed_m_s=vmax, passes=specs)


def trajectory_message(result: PlanResult, candidate: int, trajectory_id: str, cell: CellModel,
                       stamp_ns: int | None = None) -> JointTrajectory:
    """The wire JointTrajectory of a candidate: the spline, streaming samples, the scan windows and,
    for scan tasks, what each measured section must do and the workpiece it was planned for."""
    traj, windows, specs = chosen_trajectory(result, candidate)
    scan = None
    if result.scan is not None:
        wp = WorkpieceRef(cell.config.workpiece_source, cell.config.workpiece_scale,
                          cell.config.raw["workpiece"]["X_WP"])
        scan = TrajectoryScan(tuple(specs), result.scan.region, result.scan.coverage, wp,
                              None if result.scan.inspection is None else dict(result.scan.inspection))
    return traj.to_message(trajectory_id, result.task_id, cell.joint_names, stamp_ns=stamp_ns,
                           scan_windows_s=[[float(a), float(b)] for a, b in windows], scan=scan)
