import numpy as np
import pytest

from service.errors import ErrorCode, PlanError
from service.scan_path import ScanSpec, _Scene, coverage, generate, keep_out_m


@pytest.fixture(scope="module")
def passes(cell):
    return generate(cell, ScanSpec())


def test_passes_cover_the_region(cell, passes):
    assert passes.coverage >= ScanSpec().coverage
    assert len(passes.passes) >= 4
    assert coverage(cell, passes) == pytest.approx(passes.coverage)


def test_standoff_and_tilt(cell, passes):
    """A ray along each pose's laser axis meets the part at the standoff, within the tilt limit."""
    spec = ScanSpec()
    scene = _Scene(cell)
    for p in passes.passes:
        o, d = p.X_WT[:, :3, 3], p.X_WT[:, :3, 2]
        hit = scene.cast(o, d)
        assert np.all(hit["geometry_ids"] == scene.wp_id)
        assert np.allclose(hit["t_hit"], passes.standoff_m, atol=2e-3)
        n = hit["primitive_normals"]
        tilt = np.degrees(np.arccos(np.clip(-(n * d).sum(axis=1), -1, 1)))
        assert tilt.max() <= spec.max_tilt_deg
        assert p.tilt_deg <= spec.max_tilt_deg


def test_pose_frames_are_right_handed_and_aligned(passes):
    for p in passes.passes:
        R = p.X_WT[:, :3, :3]
        assert np.allclose(np.linalg.det(R), 1.0)
        assert np.allclose(R.transpose(0, 2, 1) @ R, np.eye(3), atol=1e-9)
        # laser line (x) across the pass, y along the common raster direction
        assert np.all(R[:, 0, 1] > 0.9)


def test_passes_avoid_fixtures(cell, passes):
    f = cell.config.fixtures[0]
    lo, hi = np.asarray(f.center) - np.asarray(f.size) / 2, np.asarray(f.center) + np.asarray(f.size) / 2
    for p in passes.passes:
        gap = np.maximum(np.maximum(lo[:2] - p.surface_points[:, :2], p.surface_points[:, :2] - hi[:2]), 0)
        assert np.linalg.norm(gap, axis=1).min() >= keep_out_m(cell) - 1e-9


def test_ordering_keeps_transitions_short(passes):
    ends = [np.linalg.norm(a.X_WT[-1, :3, 3] - b.X_WT[0, :3, 3]) for a, b in zip(passes.passes[:-1], passes.passes[1:])]
    assert np.median(ends) < 0.15


def test_region_bounds_and_direction(cell):
    spec = ScanSpec(bounds_m=((-0.2, -0.14), (-0.04, 0.14)), direction_deg=90.0)
    sp = generate(cell, spec)
    for p in sp.passes:
        P = (p.surface_points - cell.X_WP[:3, 3]) @ cell.X_WP[:3, :3]
        assert P[:, 0].max() <= -0.04 + 1e-6
        d = np.diff(p.surface_points[:, :2], axis=0)
        assert np.all(np.abs(d[:, 1]) > np.abs(d[:, 0]))      # along y now
    assert sp.coverage >= 0.85


def test_empty_region_and_bad_standoff(cell):
    with pytest.raises(PlanError) as exc:
        generate(cell, ScanSpec(bounds_m=((5.0, 5.0), (6.0, 6.0))))
    assert exc.value.code is ErrorCode.UNREACHABLE
    with pytest.raises(PlanError) as exc:
        generate(cell, ScanSpec(standoff_m=0.9))
    assert exc.value.code is ErrorCode.INVALID_REQUEST and "measuring range" in exc.value.message
