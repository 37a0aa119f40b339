import numpy as np
import pytest

from scancell.cell.geometry import coverage as cov
from scancell.cell.raycast import CellScene
from scancell.schemas.errors import ErrorCode, PlanError
from scancell.schemas.task import ScanSpec
from scancell.service.planning.scan_path import generate
from tests.parts import cell_with, plate_mesh


@pytest.fixture(scope="module")
def door(cell):
    return generate(cell, ScanSpec())


def test_passes_cover_what_they_say_and_name_the_rest(cell, door):
    assert len(door.passes) >= 4
    fr = cov.fractions(door.region, door.state)
    assert sum(fr.values()) == pytest.approx(1.0)
    assert door.coverage == pytest.approx(fr["covered"]) and door.coverage > 0.7
    short = door.shortfall(cell)
    # the clamp bridge hides the panel under it; beside it, views leant away from the bridge reach
    # what a vertical view could not (its body would meet the bridge: a 10.7 % strip before)
    assert short["occluded"]["fraction"] > 0.05 and short.get("fixture", {"fraction": 0.0})["fraction"] < 0.02
    assert door.coverage > 0.85
    away = [v for v in door.views if v.get("away_from") == "clamp_bridge"]
    assert len(away) == 2 and sorted(np.sign(v["view_W"][0]) for v in away) == [-1.0, 1.0]
    lo, hi = np.array(short["occluded"]["bounds_m"])
    assert lo[0] > -0.05 and hi[0] < 0.05          # under the bridge, across the panel's middle


def test_measured_sections_run_at_the_standoff_with_the_laser_square_to_the_pass(cell, door):
    scene = CellScene(cell)
    for p in door.passes:
        a, b = p.measured
        X = p.X_WT[a:b + 1]
        hit = scene.cast(X[:, :3, 3], X[:, :3, 2])
        on = hit["geometry_ids"] == scene.wp_id
        assert on.mean() > 0.9
        assert np.allclose(hit["t_hit"][on], door.standoff_m, atol=1e-3)
        travel = np.diff(X[:, :3, 3], axis=0)
        travel /= np.linalg.norm(travel, axis=1, keepdims=True)
        assert np.abs((X[:-1, :3, 0] * travel).sum(axis=1)).max() < 0.05    # laser line across the pass
        R = p.X_WT[:, :3, :3]
        assert np.allclose(np.linalg.det(R), 1.0) and np.allclose(R.transpose(0, 2, 1) @ R, np.eye(3), atol=1e-9)


def test_run_in_and_out_bring_the_tcp_up_to_speed_outside_the_measured_section(door):
    run = ScanSpec().run_in_m
    for p in door.passes:
        a, b = p.measured
        P = p.X_WT[:, :3, 3]
        assert p.pace_coeff_m[:a].sum() == pytest.approx(2 * run) and p.pace_coeff_m[b:].sum() == pytest.approx(2 * run)
        for lead in (P[:a + 1], P[b:][::-1]):
            steps = np.linalg.norm(np.diff(lead, axis=0), axis=1)
            assert steps.sum() == pytest.approx(run, rel=0.05)
            assert steps[0] < 0.1 * steps[-1] and np.all(np.diff(steps) > -1e-9)   # from near rest, speeding up
        lines = p.measured_lines()
        assert len(lines) == b - a
        assert np.allclose(lines[0][0], P[a]) and np.allclose(lines[-1][-1], P[b])
        assert np.allclose(p.path_W[0], P[a]) and np.allclose(p.path_W[-1], P[b])


def test_passes_keep_the_scanner_away_from_fixtures(cell, door):
    f = cell.config.fixtures[0]
    lo, hi = np.asarray(f.center) - np.asarray(f.size) / 2, np.asarray(f.center) + np.asarray(f.size) / 2
    half = np.asarray(cell.config.scanner.body_size)[:2].max() / 2
    for p in door.passes:
        gap = np.maximum(np.maximum(lo[:2] - p.X_WT[:, :2, 3], p.X_WT[:, :2, 3] - hi[:2]), 0)
        assert np.linalg.norm(gap, axis=1).min() >= half


def test_passes_across_a_fixture_are_trimmed_only_at_the_end_that_meets_it(cell):
    """Raster lines across the clamp bridge: each piece either side keeps its free end (only the
    run-in or run-out towards the bridge is shortened), so no "fixture" strip lies at the panel's ends."""
    sp = generate(cell, ScanSpec(direction_deg=0.0))
    P = (sp.region.points - cell.X_WP[:3, 3]) @ cell.X_WP[:3, :3]
    f = cell.config.fixtures[0]
    x_bridge = float(((np.asarray(f.center) - cell.X_WP[:3, 3]) @ cell.X_WP[:3, :3])[0])
    fixture = sp.state == cov.FIXTURE
    assert fixture.any()
    far = np.abs(P[:, 0] - x_bridge) > 0.12                 # the bridge is 4 cm wide; a run-in, the body and room
    assert far.sum() > 0.3 * len(P) and not fixture[far].any()
    assert (sp.state[far] == cov.COVERED).mean() > 0.97


def test_region_bounds_and_given_direction(cell):
    spec = ScanSpec(bounds_m=((-0.2, -0.14), (-0.04, 0.14)), direction_deg=90.0)
    sp = generate(cell, spec)
    assert sp.direction_deg == 90.0
    P = (sp.region.points - cell.X_WP[:3, 3]) @ cell.X_WP[:3, :3]
    assert P[:, 0].max() <= -0.04 + 1e-9 and P[:, 0].min() >= -0.2 - 1e-9
    assert sp.region_area_m2 == pytest.approx(0.16 * 0.28, rel=0.08)   # crowned skin: a little more than flat
    for p in sp.passes:
        d = np.diff(p.path_W[:, :2], axis=0)
        assert np.all(np.abs(d[:, 1]) > np.abs(d[:, 0]))      # along y
    assert sp.coverage > 0.85


@pytest.mark.parametrize("subdivisions", [0, 3])
def test_coverage_does_not_depend_on_the_tessellation(tmp_path, subdivisions):
    """The same plate as 12 triangles and as 768: the same region area and the same coverage."""
    cell = cell_with(plate_mesh(tmp_path, 0.30, 0.22, 0.02, subdivisions), fixtures=[])
    sp = generate(cell, ScanSpec(direction_deg=0.0))
    assert sp.region_area_m2 == pytest.approx(0.30 * 0.22, rel=0.02)
    assert sp.coverage > 0.97
    assert all(abs(p.X_WT[p.measured[0], 2, 3] - (0.02 + sp.standoff_m)) < 1e-6 for p in sp.passes)


def test_empty_region_and_bad_standoff(cell):
    with pytest.raises(PlanError) as exc:
        generate(cell, ScanSpec(bounds_m=((5.0, 5.0), (6.0, 6.0))))
    assert exc.value.code is ErrorCode.UNREACHABLE
    with pytest.raises(PlanError) as exc:
        generate(cell, ScanSpec(standoff_m=0.9))
    assert exc.value.code is ErrorCode.INVALID_REQUEST and "measuring range" in exc.value.message
