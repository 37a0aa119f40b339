from dataclasses import replace

import numpy as np
import pytest

from scancell.cell.limits import JointLimits
from scancell.cell.motion.trajectory import Trajectory
from scancell.cell.motion.verify import verify
from tests.conftest import PAPER, PAPER_VIA_POINTS

B = np.array(PAPER["points"]["B"]["durations_s"])


def test_feasible_trajectory_passes(cell):
    rep = verify(Trajectory.through(PAPER_VIA_POINTS, B), cell.limits_paper, cell, start_q=PAPER_VIA_POINTS[0])
    assert rep.ok, rep.summary()
    assert rep.period_s == 1e-3 and rep.n_samples >= 19920


def test_paper_point_a_violates_jerk_named(cell):
    A = np.array(PAPER["points"]["A"]["durations_s"])
    rep = verify(Trajectory.through(PAPER_VIA_POINTS, A), cell.limits_paper, cell)
    assert not rep.ok
    v = rep.violations[0]
    assert (v.kind, v.joint) == ("jerk", "joint1")
    assert v.t_s == pytest.approx(0.0) and v.value > v.limit == pytest.approx(np.radians(60))
    assert "jerk of joint1 at t = 0.0000 s" in rep.summary()


@pytest.mark.parametrize("kind,limits_change", [
    ("velocity", {"velocity_rad_s": np.full(6, 0.2)}),
    ("acceleration", {"acceleration_rad_s2": np.full(6, 0.1)}),
    ("torque", {"torque_nm": np.array([150, 150, 150, 0.5, 28, 28])}),
])
def test_each_limit_kind_is_caught(cell, kind, limits_change):
    lim = replace(cell.limits_paper, **limits_change)
    rep = verify(Trajectory.through(PAPER_VIA_POINTS, B), lim, cell)
    assert not rep.ok
    assert kind in {v.kind for v in rep.violations}
    v = next(v for v in rep.violations if v.kind == kind)
    assert v.joint.startswith("joint") and 0.0 <= v.t_s <= 19.92


def test_position_range_violation(cell):
    lim = replace(cell.limits_paper, position_rad=np.array([[-3.2, 3.2]] * 4 + [[-2.0, 2.0]] + [[-3.2, 3.2]]))
    rep = verify(Trajectory.through(PAPER_VIA_POINTS, B), lim, cell)
    v = next(v for v in rep.violations if v.kind == "position")
    assert v.joint == "joint5" and v.limit == 2.0 and v.value > 2.0


def test_not_at_rest_and_wrong_start(cell):
    tr = Trajectory.through(PAPER_VIA_POINTS, B)
    c = np.array(tr.control_points)
    c[1] += 0.01  # breaks zero velocity at the start
    rep = verify(Trajectory(tr.knots, c), cell.limits_paper, cell, start_q=PAPER_VIA_POINTS[0] + 0.1)
    kinds = {v.kind for v in rep.violations}
    assert "rest" in kinds and "start" in kinds


def test_malformed_trajectories_are_refused(cell):
    tr = Trajectory.through(PAPER_VIA_POINTS, B)
    bad_c = np.array(tr.control_points)
    bad_c[3, 2] = np.nan
    for t in (Trajectory(tr.knots, bad_c), Trajectory(tr.knots[:-1], tr.control_points),
              Trajectory(tr.knots, tr.control_points, 3), Trajectory(tr.knots[::-1], tr.control_points)):
        rep = verify(t, cell.limits_paper, cell)
        assert not rep.ok and rep.violations[0].kind == "shape"


def test_collision_is_caught(cell):
    """Straight down through the table: FCL stops it at the first colliding sample."""
    up = np.array([0.0, -1.5708, 1.5708, 0.0, 0.0, 0.0])
    down = np.array([1.0, 0.3, 0.5, 0.0, 0.0, 0.0])
    tr = Trajectory.through(np.stack([up, down]), np.array([6.0]))
    rep = verify(tr, cell.limits_vendor, cell, check_collision=True)
    v = next(v for v in rep.violations if v.kind == "collision")
    assert v.bodies[1] in ("table", "workpiece", "fixture:clamp_bridge") and 0 < v.t_s < 6.0
    assert "collision of" in v.describe()
    assert rep.min_clearance_m == 0.0


def test_sampling_coarser_than_1ms_is_refused(cell):
    with pytest.raises(ValueError):
        verify(Trajectory.through(PAPER_VIA_POINTS, B), cell.limits_paper, cell, period_s=0.01)


def test_joint_torques_equal_pinocchio_rnea_sample_by_sample(cell):
    """The verifier's batched RNEA gives what ``pinocchio.rnea`` gives one sample at a time."""
    import pinocchio as pin

    from scancell.cell.motion.verify import joint_torques

    rng = np.random.default_rng(11)
    q, qd, qdd = (rng.uniform(-3, 3, (257, 6)) for _ in range(3))
    data = cell.pin_model.createData()
    want = np.array([pin.rnea(cell.pin_model, data, *x) for x in zip(q, qd, qdd)])
    got = joint_torques(cell.pin_model, q, qd, qdd)
    assert got.shape == (257, 6)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-10)


def _random_trajectory(rng, n_via: int) -> Trajectory:
    """A rest-to-rest quintic through random via-points, one joint held still and one piece short."""
    via = rng.uniform(-2.5, 2.5, (n_via, 6))
    via[:, rng.integers(6)] = 0.3                      # a joint that never moves: constant pieces
    h = rng.uniform(0.05, 2.0, n_via - 1)
    h[rng.integers(n_via - 1)] = 2e-3                  # a very short segment
    return Trajectory.through(via, h)


def test_exact_extremes_bound_every_dense_sample_and_are_attained():
    """Seeded property over 120 random splines: the exact extremes of position .. jerk are never
    below what 0.2 ms sampling sees, are attained at the time they name, and exceed the densest
    sample by no more than the sampling can miss."""
    from scancell.cell.motion.verify import exact_extremes, piecewise

    rng = np.random.default_rng(2026)
    for _ in range(120):
        tr = _random_trajectory(rng, int(rng.integers(2, 7)))
        x, C = piecewise(tr)
        t = tr.times(2e-4)
        for r in range(4):
            lo, t_lo, hi, t_hi = exact_extremes(x, C, r)
            d = tr.evaluate(t, r)
            scale = np.abs(d).max() + 1e-9
            assert np.all(hi >= d.max(axis=0) - 1e-9 * scale) and np.all(lo <= d.min(axis=0) + 1e-9 * scale)
            at_hi = tr.evaluate(t_hi, r)[np.arange(6), np.arange(6)]
            at_lo = tr.evaluate(t_lo, r)[np.arange(6), np.arange(6)]
            np.testing.assert_allclose(at_hi, hi, rtol=0, atol=1e-9 * scale)
            np.testing.assert_allclose(at_lo, lo, rtol=0, atol=1e-9 * scale)
            slack = (2e-4) ** 2 / 8 * np.abs(tr.evaluate(t, r + 2)).max(axis=0) + 1e-9 * scale
            assert np.all(hi - d.max(axis=0) <= slack) and np.all(d.min(axis=0) - lo <= slack)


def test_a_limit_crossed_between_samples_is_caught():
    """A velocity peak between two 1 ms samples, 1e-6 above the limit, is a violation at its time."""
    tr = Trajectory.through(np.array([[0.0] * 6, [0.5] * 6]), np.array([1.0005]))
    peak = np.abs(tr.evaluate(tr.times(1e-6), 1)).max()
    lim = JointLimits(np.array([[-6.0, 6.0]] * 6), np.full(6, peak - 1e-6), np.full(6, 100.0), np.full(6, 1e4),
                      np.full(6, 1e4))
    samples = np.abs(tr.evaluate(tr.times(1e-3), 1)).max()
    rep = verify(tr, lim)
    v = next(v for v in rep.violations if v.kind == "velocity")
    assert v.t_s == pytest.approx(1.0005 / 2, abs=1e-9) and v.value == pytest.approx(peak, abs=1e-12)
    assert samples < peak     # the samples alone would not have seen all of it


def test_clearance_certificate_is_a_tight_lower_bound(cell):
    """The certified lower bound is below the distance at every 1 ms sample, and within the stated
    tolerance of the least of them; a motion through the table is not certified."""
    from scancell.cell.motion.verify import certify_clearance

    ws = cell.workspace()
    a = np.array([0.0, -1.5708, 1.5708, 0.0, 0.0, 0.0])
    b = np.array([1.0, -1.2, 1.6, -0.4, 0.8, 0.5])
    tr = Trajectory.through(np.stack([a, b, a]), np.array([2.5, 2.0]))
    ok, lower, t_low = certify_clearance(tr, ws, 0.005, tol_m=1e-2)
    dense = np.array([ws.collision.checked_pair_distances(q).min() for q in tr.evaluate(tr.times(1e-3))])
    assert ok and lower <= dense.min() + 1e-12 and lower >= dense.min() - 1e-2 and 0 <= t_low <= 4.5
    down = np.array([1.0, 0.3, 0.5, 0.0, 0.0, 0.0])
    ok, lower, t_low = certify_clearance(Trajectory.through(np.stack([a, down]), np.array([6.0])), ws, 0.005)
    assert not ok and lower < 0.005 and 0 < t_low <= 6.0
