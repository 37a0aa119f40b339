from dataclasses import replace

import numpy as np
import pytest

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
