import numpy as np
import pinocchio as pin
import pytest

from scancell.cell.motion.trajectory import Trajectory
from scancell.service.planning.energy import EnergyModel
from scancell.service.planning.timing import TimingProblem
from tests.conftest import PAPER, PAPER_VIA_POINTS

ABC = np.array([PAPER["points"][k]["durations_s"] for k in "ABC"])


def test_paper_execution_times_are_exact(paper_problem):
    ev = paper_problem.evaluate(ABC)
    assert ev.F[:, 0].tolist() == pytest.approx([14.86, 19.92, 34.79], abs=1e-12)


def test_peaks_bound_the_dense_truth(paper_problem, rng):
    """Exact jerk/acceleration peaks equal the dense maximum; velocity/position bounds are above it."""
    H = rng.uniform(0.5, 4.0, (20, 12))
    ev = paper_problem.evaluate(H)
    for p in range(len(H)):
        tr = Trajectory.through(PAPER_VIA_POINTS, H[p])
        t = tr.times(1e-3)
        for key, order in (("velocity_rad_s", 1), ("acceleration_rad_s2", 2), ("jerk_rad_s3", 3)):
            dense = np.abs(tr.evaluate(t, order)).max(axis=0)
            assert np.all(ev.peaks[key][p] >= dense - 1e-9)
            tol = 1e-5  # the 1 ms samples miss the true peak by up to dt^2/8 max|f"|
            assert np.all(ev.peaks[key][p] <= dense * (1 + tol) + 1e-9)
        q = tr.evaluate(t)
        assert np.all(ev.max_position[p] >= q.max(axis=0) - 1e-12)
        assert np.all(ev.min_position[p] <= q.min(axis=0) + 1e-12)


def test_jerk_objective_is_eq12(paper_problem):
    """F2 = sum_j sqrt(1/T int jerk_j^2) in deg/s^3, against dense quadrature of the B-spline."""
    ev = paper_problem.evaluate(ABC)
    for p, h in enumerate(ABC):
        tr = Trajectory.through(PAPER_VIA_POINTS, h)
        t = np.linspace(0, tr.duration_s, 200001)
        j = np.degrees(tr.evaluate(t, 3))
        ref = np.sqrt(np.trapezoid(j ** 2, t, axis=0) / tr.duration_s).sum()
        assert ev.F[p, 1] == pytest.approx(ref, rel=1e-6)


def test_energy_is_eq13_from_pinocchio(cell, paper_problem):
    """F3 = sum_j int |tau_j qd_j| dt with tau from pinocchio.rnea (payload model), 1 ms trapezoid."""
    ev = paper_problem.evaluate(ABC, samples_per_segment=64)
    data = cell.pin_model.createData()
    for p, h in enumerate(ABC):
        tr = Trajectory.through(PAPER_VIA_POINTS, h)
        t = tr.times(1e-3)
        q, qd, qdd = (tr.evaluate(t, k) for k in range(3))
        tau = np.array([pin.rnea(cell.pin_model, data, a, b, c) for a, b, c in zip(q, qd, qdd)])
        ref = np.trapezoid(np.abs(tau * qd).sum(axis=1), t)
        assert ev.F[p, 2] == pytest.approx(ref, rel=2e-3)


def test_motor_energy_model(cell):
    """At rest holding a pose the motor model pays copper losses; the rigid model pays nothing."""
    Q = np.array([cell.robot.home_q, cell.robot.home_q])
    motor = EnergyModel.motor(cell.robot)
    for model, expect_zero in ((EnergyModel.rigid(), True), (motor, False)):
        prob = TimingProblem(Q, cell.limits_vendor, np.full(1, 0.1), np.full(1, 10.0), cell.rnea, model)
        e = prob.evaluate(np.array([[2.0], [4.0]])).F[:, 2]
        if expect_zero:
            assert np.allclose(e, 0.0)
        else:
            assert e[1] == pytest.approx(2 * e[0], rel=1e-9) and e[0] > 0
    tau = np.array([[10.0, 0, 0, 0, 0, 0]])
    qd = np.array([[1.0, 0, 0, 0, 0, 0]])
    expected = (10 + motor.coulomb_nm[0] + motor.viscous_nms[0]) * (1 + motor.copper_coeff[0] * 0) + \
        motor.copper_coeff[0] * (10 + motor.coulomb_nm[0] + motor.viscous_nms[0]) ** 2
    assert motor.power(tau, qd)[0] == pytest.approx(expected)


def test_feasibility_and_binding(cell, paper_problem):
    ev = paper_problem.evaluate(ABC)
    assert ev.feasible.tolist() == [False, True, True]
    kind, joint, ratio = ev.binding(0, cell.joint_names)
    assert (kind, joint) == ("jerk", "joint1") and ratio > 1.2


def test_bad_durations_give_infinite_objectives_not_nan(paper_problem):
    H = np.vstack([np.full(12, 1.0), np.full(12, 1e-12), np.r_[np.full(11, 1.0), np.nan]])
    ev = paper_problem.evaluate(H)
    assert not np.isnan(ev.F).any() and not np.isnan(ev.G).any()
    assert ev.feasible.tolist() == [False, False, False]     # 1 s segments break the 60 deg/s^3 jerk limit
    assert np.isinf(ev.F[2]).all() and np.isinf(ev.G[2]).all()


def test_the_clearance_tube_kernel_is_the_bound_it_documents(rng):
    """Against the formula written with numpy: chord deviation (sampled plus the interpolation bound),
    then the least over pairs of clearance - W dev - dev U dev."""
    from types import SimpleNamespace

    from scancell.service.planning.constraints import ClearanceTube

    P, n, S1, J, K = 5, 7, 9, 6, 11
    Q = rng.normal(size=(n + 1, J))
    u = np.linspace(0, 1, S1)
    q = Q[None, :-1, None, :] + u[None, None, :, None] * np.diff(Q, axis=0)[None, :, None, :] \
        + rng.normal(scale=0.01, size=(P, n, S1, J))
    d2, acc = rng.random((P, n, 1)) * 1e-3, rng.random((P, n, J))
    C, W, U = rng.random((n, K)) * 0.1, rng.random((n, K, J)), rng.random((K, J, J))
    tube = ClearanceTube(C, W, U, 0.01)
    g, info = tube.evaluate(SimpleNamespace(via_points=Q), SimpleNamespace(H=np.ones((P, n)), q=q, u=u, d2=d2,
                                                                           acc_peak=acc))
    lerp = Q[None, :-1, None, :] + u[None, None, :, None] * np.diff(Q, axis=0)[None, :, None, :]
    dev = np.abs(q - lerp).max(axis=2) + d2 * acc
    ref = (C[None] - np.einsum("pnj,nkj->pnk", dev, W) - np.einsum("pnj,kji,pni->pnk", dev, U, dev)).min(axis=2)
    assert np.allclose(info["clearance_bound_m"], ref, rtol=1e-12, atol=1e-14)
    assert np.allclose(g, (0.01 - ref) / 0.01)


def test_the_clearance_tube_skips_only_pairs_that_cannot_be_the_least(rng):
    """Many pairs with clearances from 1 mm to 1 m (most are pruned) and deviations from none to large:
    the least is the one over every pair, exactly."""
    from types import SimpleNamespace

    from scancell.service.planning.constraints import ClearanceTube

    P, n, S1, J, K = 30, 9, 5, 6, 60
    Q = rng.normal(size=(n + 1, J))
    u = np.linspace(0, 1, S1)
    lerp = Q[None, :-1, None, :] + u[None, None, :, None] * np.diff(Q, axis=0)[None, :, None, :]
    scale = np.geomspace(1e-6, 0.3, P)[:, None, None, None]
    q = lerp + scale * rng.normal(size=(P, n, S1, J))
    d2, acc = rng.random((P, n, 1)) * 1e-3, rng.random((P, n, J))
    C = np.exp(rng.uniform(np.log(1e-3), 0.0, (n, K)))
    W, U = rng.random((n, K, J)) * rng.random((n, K, 1)), rng.random((K, J, J)) * rng.random((K, 1, 1))
    g, info = ClearanceTube(C, W, U, 0.01).evaluate(
        SimpleNamespace(via_points=Q), SimpleNamespace(H=np.ones((P, n)), q=q, u=u, d2=d2, acc_peak=acc))
    dev = np.abs(q - lerp).max(axis=2) + d2 * acc
    ref = (C[None] - np.einsum("pnj,nkj->pnk", dev, W) - np.einsum("pnj,kji,pni->pnk", dev, U, dev)).min(axis=2)
    assert np.allclose(info["clearance_bound_m"], ref, rtol=1e-12, atol=1e-14)
    # a NaN sample or peak bounds nothing: that segment's bound and constraint are NaN, never clear
    q[3, 2, 1, 4], acc[5, 6, 0] = np.nan, np.nan
    g, info = ClearanceTube(C, W, U, 0.01).evaluate(
        SimpleNamespace(via_points=Q), SimpleNamespace(H=np.ones((P, n)), q=q, u=u, d2=d2, acc_peak=acc))
    bad = np.zeros((P, n), bool)
    bad[3, 2] = bad[5, 6] = True
    assert np.isnan(info["clearance_bound_m"][bad]).all() and np.isnan(g[bad]).all()
    assert np.isfinite(info["clearance_bound_m"][~bad]).all()


def _assert_same_evaluation(a, b) -> None:
    """Every field of two Evaluations equal, arrays and the arrays of dict fields alike."""
    from dataclasses import fields

    for f in fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, dict):
            assert x.keys() == y.keys() and all(np.array_equal(x[k], y[k]) for k in x), f.name
        else:
            assert (x is None and y is None) or np.array_equal(x, y), f.name


def test_a_large_population_evaluated_in_chunks_is_the_same_as_in_one(paper_problem, rng, monkeypatch):
    from scancell.service.planning import timing

    H = rng.uniform(0.5, 4.0, (401, 12))
    monkeypatch.setenv("SCANCELL_COMPUTE_THREADS", "3")
    assert timing.SPLIT_MIN_SEGMENTS <= 401 * 12
    _assert_same_evaluation(timing._evaluate(paper_problem, H, 8), paper_problem.evaluate(H))


def test_taking_individuals_of_an_evaluation_is_evaluating_them(paper_problem, rng):
    H = rng.uniform(0.5, 4.0, (9, 12))
    idx = np.array([7, 2, 2, 0])
    _assert_same_evaluation(paper_problem.evaluate(H).take(idx), paper_problem.evaluate(H[idx]))
    assert len(paper_problem.evaluate(H).take(np.array([], int)).F) == 0
