import numpy as np
import pytest

from scancell.cell.motion import spline
from scancell.cell.motion.trajectory import Trajectory
from scancell.schemas.messages import JointTrajectory
from tests.conftest import PAPER, PAPER_VIA_POINTS

A = np.array(PAPER["points"]["A"]["durations_s"])


def random_case(rng, n_points):
    Q = np.cumsum(rng.normal(0, 0.3, (n_points, 6)), axis=0)
    H = rng.uniform(0.2, 3.0, (7, n_points - 1))
    return Q, H


def test_passes_through_via_points_at_knots_and_rests_at_ends():
    tr = Trajectory.through(PAPER_VIA_POINTS, A)
    t = spline.knots_from_durations(A)
    assert np.max(np.abs(tr.evaluate(t) - PAPER_VIA_POINTS)) < 1e-9
    for order in (1, 2):
        assert np.max(np.abs(tr.evaluate([0.0, t[-1]], order))) < 1e-9
    pp = spline.population(PAPER_VIA_POINTS, A[None])
    assert np.max(np.abs(pp.evaluate(np.array([0.0]), 0)[0, :, 0] - PAPER_VIA_POINTS[:-1])) < 1e-12
    assert np.max(np.abs(pp.evaluate(np.array([1.0]), 0)[0, :, 0] - PAPER_VIA_POINTS[1:])) < 1e-9


def test_derivatives_match_finite_differences():
    tr = Trajectory.through(PAPER_VIA_POINTS, A)
    t = np.linspace(0.05, tr.duration_s - 0.05, 400)
    h = 1e-5
    for order in (1, 2, 3):
        fd = (tr.evaluate(t + h, order - 1) - tr.evaluate(t - h, order - 1)) / (2 * h)
        assert np.allclose(tr.evaluate(t, order), fd, atol=1e-6 * max(1.0, np.abs(fd).max()))


@pytest.mark.parametrize("n_points", [2, 3, 5, 13, 60])
def test_population_equals_scipy_bspline(rng, n_points):
    """The vectorised piecewise form is the same C4 quintic as scipy's make_interp_spline."""
    for _ in range(20):
        Q, H = random_case(rng, n_points)
        pp = spline.population(Q, H)
        u = np.linspace(0, 1, 5)
        for p in range(len(H)):
            bs = spline.bspline(Q, H[p])
            t = spline.knots_from_durations(H[p])
            tt = (t[:-1, None] + H[p][:, None] * u[None]).ravel()
            for order in range(5):   # the 5th derivative jumps at the knots
                ours = pp.evaluate(u, order)[p].reshape(-1, 6)
                ref = bs(tt, nu=order)
                scale = max(1.0, np.abs(ref).max())
                assert np.max(np.abs(ours - ref)) < 1e-8 * scale


def test_sample_orders_agree_with_evaluate(rng):
    Q, H = random_case(rng, 9)
    pp = spline.population(Q, H)
    u = np.linspace(0, 1, 9)
    q, qd, qdd = pp.sample(u)
    assert np.allclose(qd, pp.evaluate(u, 1)) and np.allclose(qdd, pp.evaluate(u, 2))
    assert q.shape == (7, 8, 9, 6)


def test_wire_form_round_trip():
    tr = Trajectory.through(PAPER_VIA_POINTS, A)
    msg = JointTrajectory.from_wire(tr.to_message("t1", "task", [f"joint{i}" for i in range(1, 7)], 0.05).to_wire())
    back = Trajectory.from_message(msg)
    assert msg.degree == 5 and msg.knots[0] == 0.0
    assert len(msg.control_points) == len(msg.knots) - 6
    t = np.linspace(0, tr.duration_s, 50)
    assert np.allclose(back.evaluate(t), tr.evaluate(t))
    assert msg.samples[-1]["t"] == pytest.approx(tr.duration_s)


def test_mismatched_lengths_are_refused():
    with pytest.raises(ValueError, match="durations"):
        spline.population(PAPER_VIA_POINTS, np.ones((1, 5)))


def test_the_fifth_derivative_is_each_segment_s_constant(rng):
    Q, H = random_case(rng, 9)
    pp = spline.population(Q, H)
    assert np.allclose(pp.evaluate(np.array([0.3, 0.7]), 5), 120.0 * pp.coeffs[..., 5][:, :, None, :])
