"""The as-built generator: a defect has its depth at its centre, nothing beyond its rim, and only
on the face it is on; a warp bends the corners; what is not a defect is refused."""
import numpy as np
import open3d as o3d
import pytest

from scancell.scanner_sim import as_built as ab


def _height(wp, x: float, y: float) -> float:
    s = o3d.t.geometry.RaycastingScene()
    s.add_triangles(o3d.core.Tensor(np.asarray(wp.vertices, np.float32)),
                    o3d.core.Tensor(np.asarray(wp.triangles, np.uint32)))
    hit = s.cast_rays(o3d.core.Tensor(np.array([[x, y, 1.0, 0, 0, -1]], np.float32)))
    return 1.0 - float(hit["t_hit"].numpy()[0])


def test_a_dent_has_its_depth_at_its_centre_and_none_beyond_its_rim(cell):
    wp = cell.workpiece
    c = np.array([0.05, 0.03, _height(wp, 0.05, 0.03)])
    built = ab.build(wp, (ab.Defect("dent", c, 0.010, 0.0005),))
    # 0.5 mm along the surface's normal: seen from above, 0.5 mm / n_z on this sloped spot
    n = ab._normals(np.asarray(built.workpiece.vertices), np.asarray(built.workpiece.triangles, np.int64))[
        int(np.argmin(np.linalg.norm(np.asarray(wp.vertices) - c, axis=1)))]
    assert _height(built.workpiece, 0.05, 0.03) == pytest.approx(c[2] - 0.0005 / n[2], abs=2e-5)
    assert _height(built.workpiece, 0.05 + 0.006, 0.03) == pytest.approx(_height(wp, 0.056, 0.03), abs=1e-6)
    bottom = built.workpiece.vertices[:, 2].min()
    assert bottom == pytest.approx(wp.vertices[:, 2].min(), abs=1e-9)        # the face behind is untouched
    assert len(built.workpiece.vertices) > len(wp.vertices)                   # refined where the dent is


def test_a_warp_lifts_opposite_corners_and_keeps_the_middle(cell):
    wp = cell.workpiece
    built = ab.build(wp, (), warp_m=0.001)
    lo, hi = wp.vertices.min(axis=0), wp.vertices.max(axis=0)
    x, y = hi[0] - 0.02, hi[1] - 0.02
    assert _height(built.workpiece, x, y) - _height(wp, x, y) > 0.0005
    assert _height(built.workpiece, lo[0] + 0.02, hi[1] - 0.02) - _height(wp, lo[0] + 0.02, hi[1] - 0.02) < -0.0005
    assert _height(built.workpiece, 0.0, 0.0) == pytest.approx(_height(wp, 0.0, 0.0), abs=1e-6)


def test_what_is_not_a_defect_is_refused(cell):
    with pytest.raises(ValueError, match="positive depth"):
        ab.build(cell.workpiece, (ab.Defect("dent", np.zeros(3), 0.01, -1e-3),))
    with pytest.raises(ValueError, match="dent or a bump"):
        ab.build(cell.workpiece, (ab.Defect("crack", np.zeros(3), 0.01, 1e-3),))


def test_a_placement_error_is_seeded_and_within_its_bounds():
    a, b = ab.placement(np.random.default_rng(7)), ab.placement(np.random.default_rng(7))
    assert np.array_equal(a, b)
    assert np.abs(a[:2, 3]).max() <= 0.003 and abs(np.degrees(np.arctan2(a[1, 0], a[0, 0]))) <= 1.0


def test_the_scanner_sees_the_part_as_built_and_other_parts_as_they_are(cell):
    from scancell.cell.model import with_workpiece
    from scancell.scanner_sim.scanner import ScannerSimulator
    from tests.helpers import LoopbackPair

    built = ab.seeded(cell, 3)
    assert len(built.defects) == 2 and np.abs(built.X_PA[:2, 3]).max() <= 0.003
    net = LoopbackPair()
    sim = ScannerSimulator(cell, net.client, as_built=built)
    try:
        seen = sim._scanned(cell)
        assert seen.workpiece is not cell.workpiece
        assert np.allclose(seen.workpiece.vertices, built.workpiece.transformed(built.X_PA))
        moved = with_workpiece(cell, None, {"position": [0.55, 0.3, 0.0], "quaternion": [0, 0, 0.0872, 0.9962]})
        assert sim._scanned(moved).workpiece.vertices.shape == built.workpiece.vertices.shape   # the same part
        plate = with_workpiece(cell, "builtin:plate")
        assert sim._scanned(plate) is plate                                                       # another part
    finally:
        sim.close()
        net.close()


def test_a_step_raises_its_face_beyond_its_line_only(cell):
    wp = cell.workpiece
    o = np.array([0.08, 0.0, _height(wp, 0.08, 0.0)])
    built = ab.build(wp, step=ab.Step(o, np.array([1.0, 0.0, 0.0]), 4e-4))
    n = ab._normals(np.asarray(wp.vertices), np.asarray(wp.triangles, np.int64))[
        int(np.argmin(np.linalg.norm(np.asarray(wp.vertices) - o, axis=1)))]
    assert _height(built.workpiece, 0.12, 0.0) - _height(wp, 0.12, 0.0) == pytest.approx(4e-4 * n[2], abs=5e-5)
    assert _height(built.workpiece, 0.04, 0.0) == pytest.approx(_height(wp, 0.04, 0.0), abs=1e-9)
    assert built.workpiece.vertices[:, 2].min() == pytest.approx(wp.vertices[:, 2].min(), abs=1e-9)
    with pytest.raises(ValueError, match="non-zero height"):
        ab.build(wp, step=ab.Step(o, np.array([0.0, 0.0, 1.0]), 4e-4))      # no direction along the face


def test_roughness_is_seeded_and_as_large_as_asked(cell):
    wp = cell.workpiece
    a = ab.build(wp, roughness_m=2e-5, rng=np.random.default_rng(3))
    b = ab.build(wp, roughness_m=2e-5, rng=np.random.default_rng(3))
    assert np.array_equal(a.workpiece.vertices, b.workpiece.vertices)
    d = np.linalg.norm(np.asarray(a.workpiece.vertices) - np.asarray(wp.vertices), axis=1)
    assert np.sqrt(np.mean(d ** 2)) == pytest.approx(2e-5, rel=0.1)
    with pytest.raises(ValueError, match="seeded generator"):
        ab.build(wp, roughness_m=2e-5)                                          # never an unseeded draw


def test_a_hole_as_built_is_missing_or_moved_and_the_part_stays_closed():
    from scancell.cell import workpiece as w
    from tests.cell.test_workpiece import closed_and_outward

    nominal = w.bolted_housing()
    h = nominal.holes[1]
    shift = np.array([0.002, -0.001, 0.0])
    built = ab.build(nominal, holes=(ab.HoleChange("hole_1", "missing"), ab.HoleChange(h.name, "shifted", shift)))
    filled = np.pi * (nominal.holes[0].diameter_m / 2) ** 2 * nominal.holes[0].center_P[2]
    assert closed_and_outward(built.workpiece) == pytest.approx(closed_and_outward(nominal) + filled, rel=1e-6)
    V = np.asarray(built.workpiece.vertices)
    rim = V[h.ring[0]]
    assert np.allclose(np.linalg.norm(rim[:, :2] - (h.center_P + shift)[:2], axis=1), h.diameter_m / 2)
    # the patch's edge (the mesh outside the rings) did not move
    outside = np.setdiff1d(np.arange(len(nominal.vertices)), h.patch)
    assert np.array_equal(V[outside], np.asarray(nominal.vertices)[outside])
    assert built.holes[1].to_dict()["shift_P"] == pytest.approx(shift.tolist())


@pytest.mark.parametrize("change, match", [(("hole_9", "missing", None), "no hole 'hole_9'"),
                                           (("hole_1", "bent", None), "'missing' or 'shifted'"),
                                           (("hole_1", "shifted", [0.01, 0.0, 0.0]), "within its patch"),
                                           (("hole_1", "shifted", [np.nan, 0.0, 0.0]), "within its patch")])
def test_a_hole_change_that_cannot_be_built_is_refused(change, match):
    from scancell.cell import workpiece as w

    name, kind, shift = change
    with pytest.raises(ValueError, match=match):
        ab.build(w.bolted_housing(), holes=(ab.HoleChange(name, kind, None if shift is None else np.array(shift)),))
