"""Inspection of as-built parts against the nominal, on clouds made by real open3d ray casting of
the as-built mesh (vertical rays 0.8 mm apart, 20 µm of range noise): a defect-free part passes
though it lies a few mm off; a 0.5 mm deep, 10 mm wide dent is found where it is with its depth
within 0.1 mm; a bump is a bump; a dent where nothing was measured is not found and its area is
reported not inspected; a cloud that is not the part gives no verdict."""
import numpy as np
import open3d as o3d
import pytest

from scancell.cell.geometry import coverage as cov
from scancell.cell.geometry import inspection as ins
from scancell.cell.raycast import CellScene
from scancell.scanner_sim import as_built as ab
from scancell.schemas.task import ScanSpec


def _scene(V, T):
    s = o3d.t.geometry.RaycastingScene()
    s.add_triangles(o3d.core.Tensor(np.asarray(V, np.float32)), o3d.core.Tensor(np.asarray(T, np.uint32)))
    return s


def on_top(cell, x: float, y: float) -> np.ndarray:
    """The point of the nominal part's top surface above (x, y) of the workpiece frame."""
    wp = cell.workpiece
    hit = _scene(wp.vertices, wp.triangles).cast_rays(o3d.core.Tensor(np.array([[x, y, 1.0, 0, 0, -1]], np.float32)))
    return np.array([x, y, 1.0 - float(hit["t_hit"].numpy()[0])])


def scan(cell, built: ab.AsBuilt, rng: np.random.Generator, x_max_W: float = np.inf) -> np.ndarray:
    """A cloud of the as-built part where it lies, from above, up to ``x_max_W`` in world x."""
    V = built.workpiece.transformed(cell.X_WP @ built.X_PA)
    lo, hi = V.min(axis=0), V.max(axis=0)
    xs, ys = np.meshgrid(np.arange(lo[0], min(hi[0], x_max_W), 8e-4), np.arange(lo[1], hi[1], 8e-4))
    rays = np.zeros((xs.size, 6), np.float32)
    rays[:, 0], rays[:, 1], rays[:, 2], rays[:, 5] = xs.ravel(), ys.ravel(), hi[2] + 0.2, -1.0
    t = _scene(V, built.workpiece.triangles).cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
    ok = np.isfinite(t)
    r = t[ok] + rng.normal(0.0, 2e-5, ok.sum())
    return (rays[ok, :3] + r[:, None] * rays[ok, 3:]).astype(float)


@pytest.fixture(scope="module")
def region(cell):
    return cov.sample_region(cell, ScanSpec(), CellScene(cell), np.random.default_rng(0))


def _fixture_sides(cell, rng, n: int = 20_000) -> np.ndarray:
    """Points on the clamp bridge's two long sides from the part's top up: what a scanner leaning
    past it sees (its foot, a few mm above the panel, would pass for bumps on it)."""
    f = cell.config.fixtures[0]
    c, h = np.asarray(f.center), np.asarray(f.size) / 2
    y = rng.uniform(c[1] - h[1], c[1] + h[1], n)
    z = rng.uniform(0.05, 0.09, n)
    x = np.where(rng.random(n) < 0.5, c[0] - h[0], c[0] + h[0])
    return np.column_stack([x, y, z])


def test_a_defect_free_part_placed_off_passes(cell, region):
    rng = np.random.default_rng(1)
    built = ab.build(cell.workpiece, (), ab.placement(rng, 0.003, 1.0))
    r = ins.inspect(cell, np.vstack([scan(cell, built, rng), _fixture_sides(cell, rng)]), region, ins.InspectionSpec())
    assert r.verdict == "pass" and not r.defects, r.summary()
    assert r.registration.ok and r.registration.rmse_m < 4e-5 and r.registration.majority is None
    # what lies inside the clamp bridge's box (the strip under it, 9 %) is the fixture's: not inspected
    assert 0.88 < r.inspected < 0.93 and r.groups[0].out_of_tolerance < 1e-3
    # registration undid the placement: the registered cloud lies on the nominal within the noise
    assert np.nanpercentile(np.abs(r.deviation_m), 99) < 1e-4


@pytest.mark.parametrize("part, xy, kind", [("door_panel", (0.05, 0.03), "dent"), ("door_panel", (0.05, 0.03), "bump"),
                                           ("plate", (0.06, -0.05), "dent"), ("box", (0.03, 0.02), "bump")])
def test_a_half_millimetre_defect_is_found_where_it_is_with_its_depth(cell, region, part, xy, kind):
    """On the door panel and on parts the method was not tuned on (a plate and a box: flat tops whose
    registration seen from above is barely held in the plane, so points end up beyond their edges)."""
    if part != "door_panel":
        from scancell.cell.model import with_workpiece

        cell = with_workpiece(cell, f"builtin:{part}")
        region = cov.sample_region(cell, ScanSpec(), CellScene(cell), np.random.default_rng(0))
    rng = np.random.default_rng(2)
    c = on_top(cell, *xy)
    built = ab.build(cell.workpiece, (ab.Defect(kind, c, 0.010, 0.0005),), ab.placement(rng, 0.003, 1.0))
    r = ins.inspect(cell, scan(cell, built, rng), region, ins.InspectionSpec(tolerance_m=3e-4))
    assert r.verdict == "fail" and len(r.defects) == 1 and r.registration.majority is None, r.summary()
    d = r.defects[0]
    assert d.kind == kind and d.face_group == "top"
    assert abs(abs(d.peak_deviation_m) - 0.0005) <= 1e-4
    assert np.sign(d.peak_deviation_m) == (-1 if kind == "dent" else 1)
    c_W = (cell.X_WP @ np.r_[c, 1.0])[:3]
    assert np.linalg.norm(d.center_W[:2] - c_W[:2]) < 0.002
    assert 0.002 < d.extent_m.max() < 0.010                    # the part of it beyond the tolerance
    if part in ("plate", "box"):                               # a flat top seen from above holds only z: said so
        weak = [f for f in r.findings if "holds the part only weakly" in f]
        assert len(weak) == 1 and r.registration.held < 0.01 and abs(r.registration.weak_axis_W[2]) < 0.1, r.findings
    # the verdict travels in ScanQuality, checked against its schema both ways
    from scancell.scanner_sim.assembler import inspection_doc
    from scancell.schemas.messages import ScanQuality

    doc = {**inspection_doc(r), "tolerance_m": 3e-4}
    back = ScanQuality.from_wire(ScanQuality(1, "t", {"coverage": 1.0, "inspection": doc}, "task").to_wire())
    assert back.quality["inspection"]["defects"][0]["kind"] == kind and back.quality["inspection"]["verdict"] == "fail"


def test_a_defect_where_nothing_was_measured_is_not_inspected_never_passed(cell, region):
    rng = np.random.default_rng(3)
    c = on_top(cell, 0.12, 0.0)                                 # in the half the scan leaves out
    built = ab.build(cell.workpiece, (ab.Defect("dent", c, 0.010, 0.0005),))
    x_cut = (cell.X_WP @ np.r_[0.05, 0.0, 0.0, 1.0])[0]
    r = ins.inspect(cell, scan(cell, built, rng, x_max_W=x_cut), region, ins.InspectionSpec())
    assert not r.defects
    assert 0.3 < r.inspected < 0.8 and r.groups[0].inspected < 0.8 and r.groups[0].not_inspected_m2 > 0.02
    c_W = (cell.X_WP @ np.r_[c, 1.0])[:3]
    biggest = r.not_inspected[0]
    lo = np.asarray(biggest["center_W"]) - np.asarray(biggest["extent_m"]) / 2
    hi = np.asarray(biggest["center_W"]) + np.asarray(biggest["extent_m"]) / 2
    assert np.all(c_W[:2] >= lo[:2]) and np.all(c_W[:2] <= hi[:2])   # the dent lies in what was not inspected


def test_a_cloud_that_is_not_the_part_gives_no_verdict(cell, region):
    rng = np.random.default_rng(4)
    built = ab.build(cell.workpiece, (), ab.placement(rng, 0.0, 0.0))
    P = scan(cell, built, rng)
    P[:, 2] += 0.004 * np.sin(P[:, 0] * 200.0)                  # a part of another shape: ripples of 4 mm
    r = ins.inspect(cell, P, region, ins.InspectionSpec())
    assert r.verdict == "undetermined" and not r.registration.ok and r.findings
    assert "does not register" in r.findings[0]


@pytest.fixture(scope="module")
def housing_scan(cell):
    """The housing example planned once on the bolted housing (the housing with four holes through
    its flange), its trajectory and its region (the simulated scanner scans each as-built part
    along it)."""
    import json

    from scancell.scanner_sim.assembler import task_region
    from scancell.schemas.task import parse
    from scancell.service.planning.plan import chosen_trajectory, plan, task_cell
    from tests.helpers import SMALL, example

    doc = example("scan_housing.json", task_id="housing-reg", optimizer=SMALL)
    doc["workpiece"]["source"] = "builtin:bolted_housing"
    task = parse(json.loads(json.dumps(doc)))
    tc = task_cell(task, cell)
    result = plan(doc, cell)
    traj, windows, _ = chosen_trajectory(result)
    return tc, traj, windows, task_region(tc, task.waypoints), result


@pytest.mark.parametrize("seed, shift_mm", [(3, (-1.65, -1.91)), (5, (2.95, -2.42))])
def test_a_part_with_walls_that_lies_mm_off_registers(housing_scan, seed, shift_mm):
    """The housing's walls see a 2-3 mm shift in the table plane along their normals: a kernel as
    narrow as the tolerance from the start counted them outliers and held the part where it lay
    (residual 1.0-1.4 mm, no verdict, on 3 of 6 seeded placements in bench_detection.py)."""
    from scancell.scanner_sim.scanner import simulate_scan

    tc, traj, windows, region, _ = housing_scan
    rng = np.random.default_rng(seed)
    X_PA = ab.placement(rng)
    X_PA[:2, 3] = np.asarray(shift_mm) * 1e-3
    built = ab.build(tc.workpiece, (), X_PA)
    sim = simulate_scan(ab.as_built_cell(tc, built), traj, windows, rng)
    r = ins.inspect(tc, sim["points"], region, ins.InspectionSpec(tolerance_m=2e-4))
    assert r.registration.ok and r.registration.rmse_m < 6e-5, r.summary()
    assert r.verdict == "pass" and not r.defects, r.summary()
    assert r.registration.held > 0.05 and not r.findings      # walls all round hold it in every direction
    # the registration undid the placement (measured -> nominal is the placement's inverse, in world)
    expected = tc.X_WP @ np.linalg.inv(X_PA) @ np.linalg.inv(tc.X_WP)
    assert np.allclose(r.registration.X_NC[:3, 3], expected[:3, 3], atol=2e-4)


def test_the_wall_facing_the_clamp_bridge_is_scanned_from_beside_it(housing_scan):
    """The housing's +y wall faces the clamp bridge 0.28 m away: a view along its normal puts the
    scanner body against the bridge (23 % of the wall lost to "fixture"); views turned 35 degrees
    aside reach it all. The walls facing away get no such views."""
    groups = {g["name"]: g for g in housing_scan[4].scan.groups}
    assert groups["walls+y"]["coverage"] > 0.95 and groups["walls+y"]["uncovered"].get("fixture", 0.0) < 0.01
    assert any(v.get("away_from") == "clamp_bridge" for v in groups["walls+y"]["views"])
    assert not any(v.get("away_from") for n in ("walls-y", "walls-x", "walls+x") for v in groups[n]["views"])


def test_a_missing_or_shifted_hole_fails_its_face_group_and_good_holes_measure_where_they_are(housing_scan):
    """One hole never drilled, one 1.8 mm off and one 0.3 mm off (within the 0.5 mm tolerance), on a
    part placed off in its fixture: the first two fail the flange, the others are found within
    0.15 mm of where they were drilled."""
    from scancell.scanner_sim.assembler import inspection_doc
    from scancell.scanner_sim.scanner import simulate_scan
    from scancell.schemas.messages import ScanQuality

    tc, traj, windows, region, _ = housing_scan
    rng = np.random.default_rng(7)
    shifts = {"hole_2": np.array([0.0015, -0.001, 0.0]), "hole_4": np.array([0.0, 0.0003, 0.0])}
    built = ab.build(tc.workpiece, (), ab.placement(rng), holes=(
        ab.HoleChange("hole_1", "missing"), *(ab.HoleChange(k, "shifted", v) for k, v in shifts.items())))
    sim = simulate_scan(ab.as_built_cell(tc, built), traj, windows, rng)
    r = ins.inspect(tc, sim["points"], region, ins.InspectionSpec(tolerance_m=2e-4))
    assert r.registration.ok, r.summary()
    status = {h.name: h.status for h in r.holes}
    assert status == {"hole_1": "missing", "hole_2": "shifted", "hole_3": "ok", "hole_4": "ok"}, r.summary()
    assert r.verdict == "fail" and not r.defects          # the filled hole is no bump: it is the missing hole
    flange = next(g for g in r.groups if g.name == "flange")
    assert flange.verdict == "fail" and flange.defects == 2
    assert all(g.verdict == "pass" for g in r.groups if g.name != "flange")
    R = tc.X_WP[:3, :3]
    for h in r.holes[1:]:
        true_W = h.center_W + R @ shifts.get(h.name, np.zeros(3))
        assert np.linalg.norm(h.measured_center_W - true_W) < 1.5e-4, (h.name, h.measured_center_W - true_W)
        # the rim's points lie just outside it: the diameter reads large by less than the profile spacing
        assert 0.0 <= h.measured_diameter_m - h.diameter_m < 1e-3
    doc = {**inspection_doc(r), "tolerance_m": 2e-4}
    doc = ScanQuality.from_wire(ScanQuality(1, "t", {"inspection": doc}, "task").to_wire()).quality["inspection"]
    assert [x["status"] for x in doc["holes"]] == ["missing", "shifted", "ok", "ok"]
    assert "measured_center_W" not in doc["holes"][0] and doc["holes"][1]["position_error_m"] > 1.5e-3


def test_a_hole_outside_the_region_is_not_checked_and_one_not_scanned_is_not_inspected(cell):
    """The bolted housing's top alone in the region: its holes lie in the flange, so none is checked;
    with the flange in the region but a cloud that stops short of the two holes at +x, those are not
    inspected and the part passes on what was measured (the two others are ok)."""
    import dataclasses

    from scancell.cell import workpiece as w

    tc = dataclasses.replace(cell, workpiece=w.bolted_housing())
    rng = np.random.default_rng(2)
    x_mid_W = float((tc.X_WP @ np.r_[0.0, 0.0, 0.0, 1.0])[0])
    P = scan(tc, ab.build(tc.workpiece), rng, x_max_W=x_mid_W + 0.1)
    top = cov.sample_region(tc, ScanSpec(), CellScene(tc), np.random.default_rng(0))
    assert not ins.inspect(tc, P, top, ins.InspectionSpec()).holes
    both = cov.sample_region(tc, ScanSpec(faces=("top", "flange")), CellScene(tc), np.random.default_rng(0))
    r = ins.inspect(tc, P, both, ins.InspectionSpec())
    status = {h.name: h.status for h in r.holes}
    assert status == {"hole_1": "ok", "hole_2": "not_inspected", "hole_3": "ok", "hole_4": "not_inspected"}, status
    assert r.verdict == "pass", r.summary()


def test_holes_are_measured_where_the_part_lies_turned_on_the_table(cell):
    """The bolted housing turned 30 degrees at another place, seen from above: the holes' nominal
    centres follow the pose, a hole 1.1 mm off is shifted by what it is, a missing one is missing."""
    from scancell.cell.model import with_workpiece

    a = np.radians(15.0)                                      # a quaternion's half angle: the part turns 30 degrees
    tc = with_workpiece(cell, "builtin:bolted_housing",
                        {"position": [0.45, -0.2, 0.0], "quaternion": [0.0, 0.0, float(np.sin(a)), float(np.cos(a))]})
    rng = np.random.default_rng(3)
    shift = np.array([0.001, 0.0005, 0.0])
    built = ab.build(tc.workpiece, (), ab.placement(rng),
                     holes=(ab.HoleChange("hole_3", "shifted", shift), ab.HoleChange("hole_2", "missing")))
    region = cov.sample_region(tc, ScanSpec(faces=("top", "flange")), CellScene(tc), np.random.default_rng(0))
    r = ins.inspect(tc, scan(tc, built, rng), region, ins.InspectionSpec(tolerance_m=2e-4))
    assert [h.status for h in r.holes] == ["ok", "missing", "shifted", "ok"], r.summary()
    hole_3 = r.holes[2]
    assert hole_3.position_error_m == pytest.approx(np.linalg.norm(shift), abs=1e-4)
    assert np.linalg.norm(hole_3.measured_center_W - (hole_3.center_W + tc.X_WP[:3, :3] @ shift)) < 1e-4


@pytest.mark.parametrize("section", [{"tolerance_mm": -0.1}, {"tolerance_mm": float("nan")}, {"tolerance_mm": True},
                                     {"tolerance_mm": "0.3"}, {"group_tolerance_mm": {"top": 0}},
                                     {"hole_position_tolerance_mm": -0.5}, {"hole_position_tolerance_mm": None}])
def test_a_tolerance_that_is_no_tolerance_is_refused(section):
    """What a trajectory from outside the planner may carry: never a silent zero or NaN tolerance."""
    with pytest.raises(ValueError, match="is not a tolerance"):
        ins.InspectionSpec.from_dict(section)
    assert ins.InspectionSpec.from_dict(None).tolerance_m == pytest.approx(3e-4)


def test_what_the_scanner_sees_of_a_fixture_is_not_the_part(cell):
    f = cell.config.fixtures[0]
    c, h = np.asarray(f.center), np.asarray(f.size) / 2
    P = np.array([c + [h[0] + 0.001, 0.0, 0.0],                # on its side, within the crop margin
                  c + [0.0, 0.0, h[2]],                        # on its top
                  c + [h[0] + 0.01, 0.0, 0.0],                 # a centimetre off: not the fixture
                  [c[0] + 0.15, c[1], 0.05]])                  # the part, beside the bridge
    assert ins.on_fixtures(cell, P).tolist() == [True, True, False, False]


def test_a_perfectly_flat_top_is_held_not_at_all_and_its_report_is_still_valid(cell):
    """Exact normals of a flat top: the in-plane eigenvalues are 0 (eigh can return -1e-20, which
    the ScanQuality schema refused: the two-cell deployment lost its plate's cloud)."""
    from scancell.cell.model import with_workpiece
    from scancell.scanner_sim.assembler import inspection_doc
    from scancell.schemas.messages import ScanQuality

    cell = with_workpiece(cell, "builtin:box")
    region = cov.sample_region(cell, ScanSpec(), CellScene(cell), np.random.default_rng(0))
    top = region.points[region.normals[:, 2] > 0.99]
    r = ins.inspect(cell, top, region, ins.InspectionSpec())
    assert 0.0 <= r.registration.held < 0.005 and r.verdict == "pass"
    ScanQuality(1, "t", {"inspection": {**inspection_doc(r), "tolerance_m": 3e-4}}, "task").to_wire()


def test_roughness_well_within_the_tolerance_is_no_defect(cell, region):
    rng = np.random.default_rng(6)
    rough = ab.build(cell.workpiece, (), ab.placement(rng, 0.002, 0.5), roughness_m=2e-5, rng=rng)
    r = ins.inspect(cell, scan(cell, rough, rng), region, ins.InspectionSpec(tolerance_m=3e-4))
    assert r.verdict == "pass" and not r.defects and r.registration.rmse_m < 6e-5, r.summary()


@pytest.mark.parametrize("height_mm", [0.5, -0.4])
def test_a_step_over_a_quarter_of_the_part_is_found_on_its_side_at_its_height(cell, region, height_mm):
    """A face raised (or sunk) beyond a line over the door panel's last quarter: a robust fit alone
    split the step with a tilt (each side half of it off: 19-35 small dents and bumps over the whole
    panel, residual 114-142 µm); the fit that lays most of the part on the nominal finds the step
    as what it is, on the stepped side only, at its height, and says how it registered."""
    rng = np.random.default_rng(4)
    x_line = 0.105                                            # workpiece frame: the door spans +-0.21 m in x
    step = ab.Step(on_top(cell, x_line, 0.0), np.array([1.0, 0.0, 0.0]), height_mm * 1e-3)
    built = ab.build(cell.workpiece, (), ab.placement(rng), step=step)
    r = ins.inspect(cell, scan(cell, built, rng), region, ins.InspectionSpec(tolerance_m=2e-4))
    assert r.verdict == "fail" and r.registration.ok and 0.7 < r.registration.majority < 0.9, r.summary()
    assert any("registered by the" in f for f in r.findings)
    kind = "bump" if height_mm > 0 else "dent"
    big = [d for d in r.defects if d.area_m2 > 1e-4]
    assert big and all(d.kind == kind for d in r.defects), r.summary()
    assert all(abs(abs(d.peak_deviation_m) - abs(height_mm) * 1e-3) < 5e-5 for d in big), r.summary()
    X_PW = np.linalg.inv(cell.X_WP)
    assert all((X_PW @ np.r_[d.center_W, 1.0])[0] > x_line for d in r.defects), "a defect on the nominal side"
    assert sum(d.area_m2 for d in big) > 0.02                 # most of the stepped face (0.3 x 0.105 m, crowned)

