"""Whole-part inspection: face groups, their views, and parts scanned on every side the arm can see.

Every part is planned, its published trajectory verified pass by pass at 1 ms (path, speed and
standoff tolerances), scanned in simulation and assembled: planned coverage equals simulated
coverage within 2 points, overall and per face group, and each reaches the request or the plan is
a structured UNREACHABLE naming what is missing and why.
"""
import numpy as np
import pytest

from scancell.cell.geometry import coverage as cov
from scancell.cell.geometry.views import face_groups
from scancell.cell.motion.trajectory import Trajectory
from scancell.cell.motion.verify import verify_passes
from scancell.cell.raycast import CellScene
from scancell.scanner_sim.assembler import build_cloud, quality
from scancell.scanner_sim.scanner import simulate_scan
from scancell.schemas.errors import ErrorCode, PlanError
from scancell.schemas.task import ScanSpec, parse
from scancell.service.planning.plan import plan, task_cell, trajectory_message
from tests.parts import cell_with, pose


def _task(name: str, faces, coverage: float, **region) -> dict:
    return {"task_id": f"v-{name}", "waypoints": {"scan": {"region": {"faces": faces, **region}, "coverage": coverage}},
            "end": "start", "optimizer": {"population": 16, "generations": 8, "seed": 3}}


def _groups(cell, faces, **kw):
    scene = CellScene(cell)
    return cov.sample_region(cell, ScanSpec(faces=faces, **kw), scene, np.random.default_rng(0))


def test_all_visible_cuts_the_part_by_nearest_axis_and_leaves_out_the_bottom():
    cell = cell_with("builtin:box", pose((0.4, 0.3, 0.0), yaw_deg=30.0), fixtures=[])
    region = _groups(cell, "all_visible")
    assert region.group_names == ("+z", "+x", "-x", "+y", "-y")
    area = {g: region.weights[region.of_group(i)].sum() for i, g in enumerate(region.group_names)}
    assert area["+z"] == pytest.approx(0.22 * 0.16, rel=0.05)
    assert area["+x"] == pytest.approx(0.16 * 0.12, rel=0.05) and area["-y"] == pytest.approx(0.22 * 0.12, rel=0.05)
    assert region.area_m2 == pytest.approx(0.22 * 0.16 + 2 * 0.12 * (0.22 + 0.16), rel=0.03)
    yaw = np.radians(30.0)
    plus_x = region.groups[1]
    assert plus_x.normal_W == pytest.approx([np.cos(yaw), np.sin(yaw), 0.0], abs=1e-6)
    # a wall is offered its own normal and views raised towards +z; each view frame is right-handed
    assert [v.elevation_deg for v in plus_x.views] == [0.0, 30.0, 55.0]
    for v in plus_x.views:
        assert np.linalg.det(v.R_WV) == pytest.approx(1.0) and v.R_WV[:, 2] == pytest.approx(v.z_W)
        assert v.R_W @ plus_x.normal_W == pytest.approx(v.z_W)
    # "top" is the workpiece frame itself, as single-view tasks always were
    top = _groups(cell, "top").groups[0]
    assert pytest.approx(cell.X_WP[:3, :3]) == top.views[0].R_WV


def test_named_groups_are_clustered_by_normal_and_claim_each_triangle_once():
    cell = cell_with("builtin:housing", pose((0.4, 0.3, 0.0)), fixtures=[])
    region = _groups(cell, ["walls", "+z"])
    names = region.group_names
    assert set(names) == {"walls+x", "walls-x", "walls+y", "walls-y", "+z"}
    walls = sum(region.weights[region.of_group(i)].sum() for i, n in enumerate(names) if n.startswith("walls"))
    assert walls == pytest.approx(2 * 0.085 * (0.20 + 0.14), rel=0.06)
    scene = CellScene(cell)
    area, normals = cov.triangle_frame(scene.V, scene.T)
    groups = face_groups(cell, ScanSpec(faces=("walls", "+z")), scene.V, scene.T, normals, area)
    claimed = np.sum([g.triangles for g in groups], axis=0)
    assert claimed.max() == 1


def test_an_unknown_face_group_is_refused_with_the_names_that_exist():
    cell = cell_with("builtin:housing", pose((0.4, 0.3, 0.0)), fixtures=[])
    with pytest.raises(PlanError) as exc:
        plan(_task("bad", ["top", "wals"], 0.5), cell)
    assert exc.value.code is ErrorCode.INVALID_REQUEST
    assert exc.value.details["field"] == "waypoints.scan.region.faces[1]"
    assert "walls" in exc.value.details["known"] and "+x" in exc.value.details["known"]
    with pytest.raises(PlanError) as exc:                     # coverage is reported by name: names are unique
        plan(_task("dup", [{"name": "a", "normal": [1, 0, 0]}, {"name": "a", "normal": [0, 1, 0]}], 0.5), cell)
    assert exc.value.code is ErrorCode.INVALID_REQUEST and exc.value.details["field"] == "waypoints.scan.region.faces[1]"
    with pytest.raises(PlanError) as exc:                     # the schema refuses a malformed group
        parse(_task("bad", [{"normal": [1, 0]}], 0.5))
    assert exc.value.code is ErrorCode.INVALID_REQUEST


@pytest.mark.parametrize("bottom", ["-z", {"name": "underside", "normal": [0, 0, -1]}])
def test_a_face_on_the_table_is_reported_occluded_and_the_rest_is_planned(bottom):
    # the bottom has no side to rise from: its only view looks into the table, so none of it is visible
    cell = cell_with("builtin:box", pose((0.4, 0.3, 0.0), yaw_deg=30.0), fixtures=[])
    result = plan(_task("table", ["+z", bottom], 0.45), cell)
    groups = {g["name"]: g for g in result.scan.groups}
    under = groups["-z" if bottom == "-z" else "underside"]
    assert under["coverage"] == 0.0 and under["uncovered"] == {"occluded": pytest.approx(1.0)}
    assert under["passes"] == [] and groups["+z"]["coverage"] >= 0.95
    assert result.scan.uncovered["occluded"]["fraction"] == pytest.approx(0.5, abs=0.03)


def test_top_inside_a_list_is_the_top_as_alone():
    # on a mesh without a group of its own called "top" (a named one is used where the mesh has it)
    cell = cell_with("builtin:box", pose((0.4, 0.3, 0.0), yaw_deg=20.0), fixtures=[])
    alone, listed = _groups(cell, "top"), _groups(cell, ["top", "+x"])
    assert listed.group_names == ("top", "+x")
    assert np.array_equal(alone.groups[0].triangles, listed.groups[0].triangles)
    assert pytest.approx(alone.groups[0].views[0].R_WV) == listed.groups[0].views[0].R_WV


def test_a_group_the_part_does_not_have_is_unreachable_with_no_visible_surface():
    cell = cell_with("builtin:housing", pose((0.4, 0.3, 0.0)), fixtures=[])
    with pytest.raises(PlanError) as exc:
        plan(_task("none", [{"normal": [1, 0, 1], "max_normal_angle_deg": 20}], 0.5), cell)
    assert exc.value.code is ErrorCode.UNREACHABLE and "no visible surface" in exc.value.message


def _scan(doc, cell):
    """Plan, verify each pass at 1 ms, scan in simulation: (result, quality, cloud, verifier figures)."""
    result = plan(doc, cell)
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
    cloud = build_cloud(sim["points"], viewpoints=sim["origins"][sim["profile_ids"]])
    return result, q, cloud, tc


def _agree(result, q, required: float):
    scan = result.scan
    assert abs(q["coverage"] - scan.coverage) <= 0.02, (q["coverage"], scan.coverage)
    assert scan.coverage >= required
    planned = {g["name"]: g for g in scan.groups}
    assert set(planned) == set(q["groups"])
    for name, g in planned.items():
        assert abs(q["groups"][name]["coverage"] - g["coverage"]) <= 0.02, (name, q["groups"][name], g)
        covered = g["coverage"] + sum(g["uncovered"].values())
        assert covered == pytest.approx(1.0)
        for i in g["passes"]:
            assert scan.passes[i].face_group == name
    return planned


def _outward(cloud, cell) -> float:
    """The fraction of cloud normals (above the table) on the outside of the workpiece mesh."""
    import open3d as o3d

    from scancell.cell.raycast import tensor

    scene = CellScene(cell)
    rc = o3d.t.geometry.RaycastingScene()
    rc.add_triangles(tensor(o3d, scene.V, np.float32), tensor(o3d, scene.T, np.uint32))
    P, N = np.asarray(cloud.points), np.asarray(cloud.normals)
    keep = P[:, 2] > cell.config.table_top_z + 2e-3
    ans = rc.compute_closest_points(tensor(o3d, P[keep], np.float32))
    near = rc.compute_distance(tensor(o3d, P[keep], np.float32)).numpy() < 1e-3
    return float(((N[keep] * ans["primitive_normals"].numpy()).sum(axis=1) > 0)[near].mean())


@pytest.mark.slow
def test_a_box_is_scanned_on_its_top_and_four_sides():
    cell = cell_with("builtin:box", pose((0.38, 0.3, 0.0)), fixtures=[])
    result, q, cloud, tc = _scan(_task("box", "all_visible", 0.9), cell)
    planned = _agree(result, q, 0.9)
    assert set(planned) == {"+z", "+x", "-x", "+y", "-y"}
    for name, g in planned.items():       # every side is scanned, by passes of its own
        assert g["passes"], name
        assert q["groups"][name]["accuracy_rms_m"] < 1e-4
    for name in ("+z", "-x", "+y", "-y"):
        assert planned[name]["coverage"] >= 0.95, (name, planned[name])
    # what is missing is said with its cause: the wall facing away from the robot is partly out of reach
    assert planned["+x"]["coverage"] >= 0.8 and set(planned["+x"]["uncovered"]) <= {"reach", "collision", "incidence"}
    assert _outward(cloud, tc) > 0.99


@pytest.mark.slow
def test_a_pipe_is_scanned_round_as_far_as_the_table_allows():
    cell = cell_with("builtin:pipe", pose((0.45, 0.05, 0.0)), fixtures=[])
    doc = _task("pipe", ["+z", "+y", "-y"], 0.85)
    result, q, cloud, tc = _scan(doc, cell)
    planned = _agree(result, q, 0.85)
    assert all(planned[n]["passes"] for n in ("+z", "+y", "-y"))
    # the sides reach down to 45 degrees below the axis: what the lowest part lacks is said with its cause
    for n in ("+y", "-y"):
        missing = planned[n]["uncovered"]
        assert planned[n]["coverage"] >= 0.7 and set(missing) <= {"occluded", "incidence", "reach", "collision",
                                                                   "range", "gap"}, (n, planned[n])
    assert _outward(cloud, tc) > 0.99
    # the pipe's underside faces the table: asked for, it is refused as occluded (not silently dropped)
    with pytest.raises(PlanError) as exc:
        plan(_task("under", ["-z"], 0.5), cell)
    assert exc.value.code is ErrorCode.UNREACHABLE


@pytest.mark.slow
def test_a_housing_whose_walls_hide_the_flange_from_oblique_views():
    cell = cell_with("builtin:housing", pose((0.4, 0.3, 0.0)), fixtures=[])
    result, q, cloud, tc = _scan(_task("housing", ["top", "walls", "flange"], 0.85), cell)
    planned = _agree(result, q, 0.85)
    assert {"top", "flange", "walls-x", "walls-y"} <= set(planned)
    assert planned["flange"]["coverage"] >= 0.95 and planned["top"]["coverage"] >= 0.95
    # the flange strip along each wall is seen although an oblique fan would meet the wall first
    region = _groups(tc, ["top", "walls", "flange"])
    state = result.scan.state
    P = (region.points - tc.X_WP[:3, 3]) @ tc.X_WP[:3, :3]
    strip = (region.group == region.group_names.index("flange")) & \
        (np.abs(np.abs(P[:, 0]) - 0.10) < 0.01) & (np.abs(P[:, 1]) < 0.06)
    assert strip.sum() > 50 and (state[strip] == cov.COVERED).mean() >= 0.9
    assert _outward(cloud, tc) > 0.99
