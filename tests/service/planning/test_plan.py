"""The whole pipeline through plan(task, cell): real OMPL, FCL, pymoo and the verifier."""
import json
from pathlib import Path

import numpy as np
import pytest

from scancell.cell import model as cell_model
from scancell.cell import transforms as tf
from scancell.cell.config import load_cell
from scancell.cell.kinematics import ik
from scancell.cell.motion.verify import verify
from scancell.schemas.errors import ErrorCode, PlanError
from scancell.schemas.task import parse
from scancell.service.planning.plan import chosen_trajectory, plan

EXAMPLES = Path(__file__).resolve().parents[3] / "examples"
SMALL = {"population": 16, "generations": 12, "seed": 3}


def q_above(cell, x, y, z=0.3):
    X = tf.make(np.diag([1.0, -1.0, -1.0]), [x, y, z])
    return ik(cell, X, "tcp", q_near=np.array([0.5, -1.2, 1.4, -1.8, -1.57, 0.0])).solutions[0]


@pytest.fixture(scope="module")
def across_bridge(cell):
    """Two configurations either side of the clamp bridge: straight joint motion hits it."""
    return q_above(cell, 0.4, 0.3), q_above(cell, 0.6, 0.3)


def clearance_1ms(cell, traj):
    ws = cell.workspace()
    t = traj.times(1e-3)
    Q = traj.evaluate(t)
    assert not ws.collision.in_collision_batch(Q).any()
    return min(ws.collision.clearance(q).distance_m for q in Q[::1])


def test_straight_motion_collides_but_the_plan_does_not(cell, across_bridge):
    qa, qb = across_bridge
    ws = cell.workspace()
    s = np.linspace(0, 1, 200)
    assert ws.collision.in_collision_batch(qa + (qb - qa) * s[:, None]).any()
    res = plan({"task_id": "bridge", "waypoints": {"joints": [qa.tolist(), qb.tolist()]}, "optimizer": SMALL}, cell)
    assert res.transitions[0].method == "rrtstar"
    for i in {res.recommended, 0, len(res.candidates) - 1}:
        traj, _, _ = chosen_trajectory(res, i)
        assert clearance_1ms(cell, traj) >= cell.config.collision_margin_m
        assert res.candidates[i].min_clearance_m >= cell.config.collision_margin_m
        assert verify(traj, res_limits(cell, res), cell, start_q=qa, end_q=qb).ok


def res_limits(cell, res):
    return res.limits


@pytest.fixture(scope="module")
def scan_result(cell):
    task = json.loads((EXAMPLES / "scan_door_panel.json").read_text())
    task["optimizer"] = {"population": 20, "generations": 15, "seed": 2}
    return plan(task, cell)


def test_scan_task_plans_collision_free_and_within_scan_speed(cell, scan_result):
    res = scan_result
    scan = res.scan
    assert scan.coverage >= 0.75 and scan.pass_count >= 4
    # what the bridge takes away is said, with where and why
    assert scan.uncovered["occluded"]["fraction"] > 0.05 and "fixture" in scan.uncovered
    assert scan.coverage + sum(v["fraction"] for v in scan.uncovered.values()) == pytest.approx(1.0)
    assert any(t.method == "rrtstar" for t in res.transitions)
    for i in {res.recommended, 0}:
        traj, windows, specs = chosen_trajectory(res, i)
        rep = verify(traj, res_limits(cell, res), cell, start_q=res.via_points[0], certify_collision=True,
                     scan_windows=windows, max_tcp_speed_m_s=scan.max_tcp_speed_m_s, passes=specs)
        assert rep.ok, rep.summary()
        assert rep.peaks["tcp_speed"][0] <= scan.max_tcp_speed_m_s
        assert len(rep.passes) == scan.pass_count
        for f, v in zip(rep.passes, res.candidates[i].pass_speeds_m_s):
            assert f.path_deviation_m <= 5e-4 and f.standoff_error_m <= 1e-3 and f.speed_variation <= 0.02
            assert f.speed_m_s == pytest.approx(v) and v <= scan.max_tcp_speed_m_s
    for f in scan.report:
        assert f.profile_spacing_m <= 0.001 + 1e-12
    assert set(res.timings_ms) >= {"validate", "waypoints", "path_planning", "anchor", "optimise", "verify"}


def test_scan_passes_hold_one_ik_branch(cell, scan_result):
    from scancell.cell.kinematics import fk_batch

    res = scan_result
    Q = np.asarray(res.via_points)
    for a, b in res.scan.pass_windows:
        steps = np.abs(np.diff(Q[a:b + 1], axis=0)).max(axis=1)
        assert steps.max() < 0.6
        branches = set()
        for q in Q[a:b + 1]:
            X = fk_batch(cell, q[None])[1][0]
            r = ik(cell, X, "tcp", q_near=q)
            k = int(np.argmin(np.abs(r.solutions - q).max(axis=1)))
            assert np.abs(r.solutions[k] - q).max() < 1e-6
            branches.add(r.branches[k])
        assert len(branches) == 1


def test_tool_pose_task(cell):
    task = json.loads((EXAMPLES / "tool_poses.json").read_text())
    task["optimizer"] = SMALL
    res = plan(task, cell)
    traj, _, _ = chosen_trajectory(res)
    assert verify(traj, res_limits(cell, res), cell, certify_collision=True).ok
    # every tool pose is reached: the via-points include the IK of each pose
    X = cell.X_WP @ parse(task).waypoints.X_FT
    from scancell.cell.kinematics import fk_batch

    _, X_WT = fk_batch(cell, np.asarray(res.via_points))
    for Xi in X:
        assert np.min(np.linalg.norm(X_WT[:, :3, 3] - Xi[:3, 3], axis=1)) < 1e-6


def test_unreachable_pose_names_its_index(cell):
    poses = [{"position": [0.4, 0.2, 0.3], "quaternion": [1, 0, 0, 0]},
             {"position": [2.0, 0, 0.3], "quaternion": [1, 0, 0, 0]}]
    with pytest.raises(PlanError) as exc:
        plan({"task_id": "far", "waypoints": {"tool_poses": poses}}, cell)
    assert exc.value.code is ErrorCode.UNREACHABLE and exc.value.details["pose_index"] == 1


def test_start_in_collision(cell):
    with pytest.raises(PlanError) as exc:
        plan({"task_id": "hit", "waypoints": {"joints": [[1.0, 0.3, 0.5, 0, 0, 0], [0, -1.57, 1.57, 0, 0, 0]]}}, cell)
    assert exc.value.code is ErrorCode.IN_COLLISION and "table" in exc.value.message


def test_no_path_within_budget_names_the_transition(across_bridge):
    doc = dict(load_cell().raw)
    doc["planning"] = dict(doc["planning"], rrt_time_budget_s=0.003)
    tight = cell_model.from_document(doc)
    qa, qb = across_bridge
    with pytest.raises(PlanError) as exc:
        plan({"task_id": "nopath", "waypoints": {"joints": [qa.tolist(), qb.tolist()]}}, tight)
    assert exc.value.code is ErrorCode.NO_PATH and "via-point 0 -> 1" in exc.value.details["transition"]


def test_infeasible_names_the_binding_limit(cell, across_bridge):
    from tests.conftest import PAPER_VIA_POINTS

    task = {"task_id": "weak", "waypoints": {"joints": PAPER_VIA_POINTS[:3].tolist()},
            "limits": {"torque_nm": [0.5] * 6}}
    with pytest.raises(PlanError) as exc:
        plan(task, cell)
    assert exc.value.code is ErrorCode.INFEASIBLE and exc.value.details["limit"] == "torque"


@pytest.mark.parametrize("task,field", [
    ({"waypoints": {"joints": [[0] * 6, [0] * 6]}}, "(root)"),
    ({"task_id": "a b", "waypoints": {"joints": [[0] * 6, [0] * 6]}}, "task_id"),
    ({"task_id": "x", "waypoints": {"joints": [[0] * 5, [0] * 6]}}, "waypoints.joints[0]"),
    ({"task_id": "x", "waypoints": {"joints": [[0] * 6, [0] * 6]}, "colour": 1}, "(root)"),
    ({"task_id": "x", "waypoints": {"joints": [[0.0] * 6, [0, 0, 3.0, 0, 0, 0]]}}, "waypoints.joints[1][2]"),
    ({"task_id": "x", "waypoints": {"joints": [[0.0] * 6, [0.0] * 6]}, "limits": {"velocity_rad_s": [9] * 6}},
     "limits.velocity_rad_s[0]"),
    ({"task_id": "x", "waypoints": {"scan": {"overlap": 2}}}, "waypoints.scan.overlap"),
    ({"task_id": "x", "waypoints": {"joints": [[float("nan")] * 6, [0] * 6]}}, "waypoints.joints[0][0]"),
    ({"task_id": "x", "waypoints": {"scan": {}}, "inspection": {"tolerance_mm": -0.1}}, "inspection.tolerance_mm"),
    ({"task_id": "x", "waypoints": {"scan": {}}, "inspection": {"tolerance_mm": 0}}, "inspection.tolerance_mm"),
    ({"task_id": "x", "waypoints": {"scan": {}}, "inspection": {"tolerance_mm": "0.3"}}, "inspection.tolerance_mm"),
    ({"task_id": "x", "waypoints": {"scan": {}}, "inspection": {"tolerance_mm": 1e6}}, "inspection.tolerance_mm"),
    ({"task_id": "x", "waypoints": {"scan": {}}, "inspection": {"group_tolerance_mm": {"top": -1}}},
     "inspection.group_tolerance_mm.top"),
    ({"task_id": "x", "waypoints": {"scan": {}}, "inspection": {"tolerance": 0.3}}, "inspection"),
])
def test_invalid_tasks_name_the_field(cell, task, field):
    with pytest.raises(PlanError) as exc:
        plan(task, cell)
    assert exc.value.code is ErrorCode.INVALID_REQUEST
    assert exc.value.details["field"].startswith(field), exc.value.details


def test_auto_selection_policy(cell, across_bridge):
    qa, qb = across_bridge
    res = plan({"task_id": "fast", "waypoints": {"joints": [qa.tolist(), qb.tolist()]}, "optimizer": SMALL,
                "selection": {"mode": "auto", "policy": "min_time"}}, cell)
    assert res.recommended == int(np.argmin([c.time_s for c in res.candidates]))


@pytest.mark.parametrize("field, value", [("standoff_tolerance_m", 1e-6), ("speed_tolerance", 1e-5),
                                          ("path_tolerance_m", 1e-7)])
def test_tolerances_no_pass_can_keep_give_a_structured_shortfall(cell, field, value):
    task = {"task_id": f"tight-{field}", "waypoints": {"scan": {"region": {"bounds_m": [[0.1, -0.1], [0.2, 0.1]]},
                                                                 field: value, "coverage": 0.5}},
            "optimizer": SMALL}
    with pytest.raises(PlanError) as exc:
        plan(task, cell)
    assert exc.value.code is ErrorCode.UNREACHABLE
    assert "tracking" in exc.value.details["uncovered"] and "tolerances" in exc.value.message


def test_a_task_context_is_made_once_and_planned_in(cell, monkeypatch):
    """plan() given a TaskContext plans in its cell and limits without building them again (a task
    with its own workpiece loads its mesh once per task, not once per stage that needs it)."""
    from scancell.service.planning import plan as plan_mod
    from tests.helpers import paper_task

    ctx = plan_mod.TaskContext.of(paper_task("ctx-once"), cell)
    calls = []
    real = plan_mod.task_cell
    monkeypatch.setattr(plan_mod, "task_cell", lambda *a, **k: calls.append(a) or real(*a, **k))
    result = plan_mod.plan(ctx, cell)
    assert calls == [] and result.task_id == "ctx-once"
    assert result.limits is not None and result.limits.as_dict() == ctx.limits.as_dict()


def test_the_inspection_section_travels_to_the_trajectory_and_names_only_the_region_s_groups(cell):
    """A task's tolerances reach the assembler on the trajectory; a face group the region does not
    have is INVALID_REQUEST naming it."""
    from scancell.cell.geometry.inspection import InspectionSpec
    from scancell.service.planning.candidate import trajectory_message

    strip = {"region": {"bounds_m": [[0.1, -0.1], [0.2, 0.1]]}, "coverage": 0.5}
    section = {"tolerance_mm": 0.2, "group_tolerance_mm": {"top": 0.25}, "hole_position_tolerance_mm": 0.3}
    result = plan({"task_id": "insp-1", "end": "start", "optimizer": SMALL, "waypoints": {"scan": strip},
                   "inspection": section}, cell)
    assert result.scan.inspection == section
    msg = trajectory_message(result, result.recommended, "insp-1-t", cell)
    assert msg.scan.inspection == section
    spec = InspectionSpec.from_dict(msg.scan.inspection)
    assert spec.tolerance_of("top") == pytest.approx(2.5e-4) and spec.tolerance_of("walls") == pytest.approx(2e-4)
    assert spec.hole_position_tolerance_m == pytest.approx(3e-4)
    with pytest.raises(PlanError) as exc:
        plan({"task_id": "insp-3", "end": "start", "optimizer": SMALL, "waypoints": {"scan": strip},
              "inspection": {"hole_position_tolerance_mm": -0.5}}, cell)
    assert exc.value.details["field"] == "inspection.hole_position_tolerance_mm"
    with pytest.raises(PlanError) as exc:
        plan({"task_id": "insp-2", "end": "start", "optimizer": SMALL, "waypoints": {"scan": strip},
              "inspection": {"group_tolerance_mm": {"flange": 0.2}}}, cell)
    assert exc.value.code is ErrorCode.INVALID_REQUEST
    assert exc.value.details["field"] == "inspection.group_tolerance_mm.flange"
