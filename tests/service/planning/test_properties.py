"""Seeded randomized properties (hypothesis) of the numerical core: the spline interpolates and rests,
the timing problem's exact peaks bound the trajectory for all t and are attained, IK inverts FK."""
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from scancell.cell import transforms as tf
from scancell.cell.kinematics import fk_batch, ik
from scancell.cell.motion.trajectory import Trajectory
from scancell.service.planning.energy import RigidEnergy
from scancell.service.planning.timing import TimingProblem

SETTINGS = settings(max_examples=60, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.function_scoped_fixture])


@st.composite
def routes(draw, max_points=9):
    """Via-points (n+1, 6) as random joint steps and segment durations (n,)."""
    n = draw(st.integers(1, max_points - 1))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    Q = np.cumsum(rng.normal(0.0, draw(st.floats(0.01, 0.6)), (n + 1, 6)), axis=0)
    H = rng.uniform(draw(st.floats(0.05, 1.0)), 3.0, n)
    return Q, H


@SETTINGS
@given(routes())
def test_the_spline_passes_through_every_via_point_and_rests_at_both_ends(route):
    Q, H = route
    traj = Trajectory.through(Q, H)
    t = np.r_[0.0, np.cumsum(H)]
    assert np.abs(traj.evaluate(t) - Q).max() < 1e-8 * max(1.0, np.abs(Q).max())
    for order in (1, 2):
        assert np.abs(traj.evaluate([0.0, t[-1]], order)).max() < 1e-6 * max(1.0, np.abs(Q).max() / H.min() ** order)
    assert traj.duration_s == np.float64(t[-1]) or abs(traj.duration_s - t[-1]) < 1e-12


@SETTINGS
@given(routes(max_points=6))
def test_the_exact_peaks_bound_dense_samples_and_are_attained(cell, route):
    """Velocity, acceleration and jerk peaks per joint: no 0.1 ms sample exceeds them, and the
    densest sample comes within 0.1 % of them (they are peaks of the true curve, not loose bounds)."""
    Q, H = route
    prob = TimingProblem(Q, cell.limits_vendor, H * 0.1, H * 10, cell.rnea, RigidEnergy(), samples_per_segment=4)
    ev = prob.evaluate(H[None])
    traj = Trajectory.through(Q, H)
    t = traj.times(1e-4)
    for order, kind in ((1, "velocity_rad_s"), (2, "acceleration_rad_s2"), (3, "jerk_rad_s3")):
        sampled = np.abs(traj.evaluate(t, order)).max(axis=0)
        peak = ev.peaks[kind][0]
        scale = max(peak.max(), 1e-9)
        assert np.all(sampled <= peak + 1e-9 * scale), kind
        assert np.all(sampled >= peak - 1e-3 * scale - 1e-9), kind


@SETTINGS
@given(st.integers(0, 2**32 - 1))
def test_ik_inverts_fk_on_every_branch_it_returns(cell, seed):
    rng = np.random.default_rng(seed)
    lo, hi = cell.robot.position_rad[:, 0], cell.robot.position_rad[:, 1]
    q = rng.uniform(np.maximum(lo, -np.pi), np.minimum(hi, np.pi))
    X_WF, X_WT = fk_batch(cell, q[None])
    for frame, X in (("flange", X_WF[0]), ("tcp", X_WT[0])):
        res = ik(cell, X, frame, q_near=q)
        if not res.ok:          # a wrist singularity has a continuum of solutions, not a branch
            assert abs(np.sin(q[4])) < 1e-6
            continue
        assert np.abs(res.solutions[0] - q).max() < 1e-6            # the nearest branch is the one we started on
        Xb = fk_batch(cell, res.solutions)[0 if frame == "flange" else 1]
        for Xs in Xb:
            dp, dr = tf.pose_error(Xs, X)
            assert dp < 1e-9 and dr < 1e-9
