"""The scan-quality set: varied parts and poses, each planned and then scanned in simulation.

For every part: the plan reaches the required coverage or is UNREACHABLE naming the shortfall and
its causes; planned coverage equals the simulated scan's within 2 points; on every measured section
of the published trajectory (read back from its wire form) the tcp stays within 0.5 mm of the path,
the standoff within 1 mm and the speed within 2 %, checked at 1 ms by the verifier, not the optimiser.
"""
import numpy as np
import pytest

from scancell.cell.motion.trajectory import Trajectory
from scancell.cell.motion.verify import verify_passes
from scancell.scanner_sim.assembler import quality
from scancell.scanner_sim.scanner import simulate_scan
from scancell.schemas.errors import ErrorCode, PlanError
from scancell.schemas.task import parse
from scancell.service.planning.plan import plan, task_cell, trajectory_message
from tests.parts import case_cells

NAMES = ["sloped_plate", "rotated_plate", "stepped_bracket", "pipe_along", "pipe_across", "concave_trough",
         "convex_shell", "dome", "torus", "tall_box_far", "small_block", "block_pose_override", "flange_mm_clamps",
         "door_sub_region"]
UNREACHABLE = {"tall_box_far": "reach"}     # beyond the arm: the answer must say so, with the cause


@pytest.fixture(scope="module")
def cases(tmp_path_factory):
    return case_cells(tmp_path_factory.mktemp("parts"))


def scan_task(name: str, region: dict, over: dict, coverage: float = 0.8) -> dict:
    task = {"task_id": f"q-{name}", "waypoints": {"scan": {"region": {"faces": "top", **region}, "coverage": coverage}},
            "end": "start", "optimizer": {"population": 16, "generations": 8, "seed": 3}}
    task.update(over)
    return task


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_part_is_planned_and_scanned_as_promised(cases, name):
    cell, region, over = cases[name]
    doc = scan_task(name, region, over)
    if name in UNREACHABLE:
        with pytest.raises(PlanError) as exc:
            plan(doc, cell)
        assert exc.value.code is ErrorCode.UNREACHABLE, exc.value.message
        d = exc.value.details
        assert d["coverage"] < 0.8 and UNREACHABLE[name] in d["uncovered"], d
        assert "0.0% covered" in exc.value.message and "reach" in exc.value.message
        return
    result = plan(doc, cell)
    scan = result.scan
    assert scan.coverage >= 0.8
    task = parse(doc)
    tc = task_cell(task, cell)
    msg = trajectory_message(result, result.recommended, "t", tc)
    traj = Trajectory.from_message(msg)
    specs = list(msg.scan.passes)
    violations, figures = verify_passes(traj, tc, specs, 1e-3)
    assert not violations, [v.describe() for v in violations]
    for f in figures:
        assert f.path_deviation_m <= 5e-4 and f.speed_variation <= 0.02
        assert not f.standoff_checked or f.standoff_error_m <= 1e-3
    sim = simulate_scan(tc, traj, [s.window_s for s in specs], np.random.default_rng(7))
    q = quality(tc, sim["points"], sim["pass_ids"], sim["profile_ids"], task.waypoints)
    assert abs(q["coverage"] - scan.coverage) <= 0.02, (q["coverage"], scan.coverage)
    # no joint winds round on the way: over the whole task each joint stays within half a turn
    Q = np.asarray(result.via_points)
    assert np.ptp(Q, axis=0).max() < np.pi
