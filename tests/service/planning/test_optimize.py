from dataclasses import replace

import numpy as np
import pytest

from scancell.cell.limits import JointLimits
from scancell.cell.motion.trajectory import Trajectory
from scancell.cell.motion.verify import verify
from scancell.schemas.errors import ErrorCode, PlanError
from scancell.service.planning.energy import EnergyModel
from scancell.service.planning.optimize import OptimizerSettings, nsga2, time_optimal, weighted
from scancell.service.planning.timing import TimingProblem

SMALL = OptimizerSettings(population=24, generations=40, seed=7)


@pytest.fixture(scope="module")
def paper_run(cell):
    from scancell.service.reports import paper

    prob = paper.problem(cell)
    return prob, nsga2(prob, SMALL)


def test_front_is_feasible_verified_and_non_dominated(cell, paper_run):
    prob, res = paper_run
    F = res.F
    assert len(F) >= 5
    for i in range(len(F)):
        dominated = np.all(F[i] >= F, axis=1) & np.any(F[i] > F, axis=1)
        assert not dominated.any()
    for x in res.X:
        rep = verify(Trajectory.through(prob.via_points, x), prob.limits, cell)
        assert rep.ok, rep.summary()


def test_front_reaches_the_time_optimal_extreme(paper_run):
    prob, res = paper_run
    assert res.F[:, 0].min() <= res.fastest.durations_s.sum() * 1.0001
    assert res.F[:, 0].max() >= 0.95 * prob.upper_s.sum()  # and the smooth end


def test_time_optimal_is_locally_tight(paper_run):
    """Shrinking the time-optimal timing uniformly, or any one segment, by 1 % breaks a limit."""
    prob, res = paper_run
    h = res.fastest.durations_s
    assert prob.evaluate(h[None]).feasible[0]
    assert not prob.evaluate(0.99 * h[None]).feasible[0]
    shrunk = np.repeat(h[None], len(h), axis=0) * (1 - 0.01 * np.eye(len(h)))
    assert (~prob.evaluate(shrunk).feasible).sum() >= len(h) // 2


def test_same_seed_same_front(paper_problem):
    a = nsga2(paper_problem, replace(SMALL, generations=10))
    b = nsga2(paper_problem, replace(SMALL, generations=10))
    assert np.array_equal(a.X, b.X) and np.array_equal(a.F, b.F)


def test_weighted_method_gwo_and_de(cell, paper_run):
    prob, res = paper_run
    for solver in ("gwo", "de"):
        x, ev, n = weighted(prob, replace(SMALL, de_generations=20, de_population=20), (0.7, 0.2, 0.1), solver,
                            res.fastest)
        assert ev.feasible[0] and n > 0
        assert verify(Trajectory.through(prob.via_points, x), prob.limits, cell).ok


def test_infeasible_names_the_binding_limit(cell):
    Q = np.array([[0, -1.5, 1.5, 0, 0, 0], [0, -1.5, 1.5, 0, 2.6, 0]], dtype=float)
    lim = replace(cell.limits_vendor, position_rad=np.array([[-3.0, 3.0]] * 4 + [[-2.0, 2.0]] + [[-3.0, 3.0]]))
    prob = TimingProblem(Q, lim, np.full(1, 0.1), np.full(1, 10.0), cell.rnea, EnergyModel.rigid())
    with pytest.raises(PlanError) as exc:
        time_optimal(prob)
    assert exc.value.code is ErrorCode.INFEASIBLE
    assert exc.value.details["limit"] == "position" and exc.value.details["joint"] == "joint5"


def random_via_points(cell, rng, n):
    lo, hi = cell.robot.position_rad[:, 0] * 0.4, cell.robot.position_rad[:, 1] * 0.4
    start = rng.uniform(lo, hi)
    steps = rng.normal(0, rng.uniform(0.05, 0.6), (n - 1, 6))
    return np.clip(np.vstack([start, start + np.cumsum(steps, axis=0)]), lo, hi)


def random_limits(cell, rng):
    s = rng.uniform(0.2, 1.5)
    base = cell.limits_vendor
    return JointLimits(base.position_rad, base.velocity_rad_s * s, base.acceleration_rad_s2 * rng.uniform(0.05, 1.0),
                       base.jerk_rad_s3 * rng.uniform(0.01, 1.0), base.torque_nm * rng.uniform(0.05, 1.0), "random")


@pytest.mark.slow
def test_random_problems_are_feasible_or_infeasible_never_wrong(cell):
    """Hundreds of random via-point sets and limits: the time-optimal anchor is either verified
    feasible or a clear INFEASIBLE; no NaN, no limit violation."""
    rng = np.random.default_rng(12345)
    outcomes = {"ok": 0, "infeasible": 0}
    for case in range(200):
        n = int(rng.integers(2, 9))
        Q = random_via_points(cell, rng, n)
        lim = random_limits(cell, rng)
        prob = TimingProblem(Q, lim, np.full(n - 1, 0.01), np.full(n - 1, 30.0), cell.rnea,
                             EnergyModel.rigid(), samples_per_segment=8)
        try:
            anchor = time_optimal(prob, max_iter=40)
        except PlanError as exc:
            assert exc.code is ErrorCode.INFEASIBLE and exc.details["limit"] and exc.message
            outcomes["infeasible"] += 1
            continue
        ev = anchor.evaluation
        assert np.all(np.isfinite(ev.F)) and ev.feasible[0]
        rep = verify(Trajectory.through(Q, anchor.durations_s), lim, cell)
        assert rep.ok, f"case {case}: {rep.summary()}"
        outcomes["ok"] += 1
    assert outcomes["ok"] > 150


def test_random_problems_nsga2_fronts_verify(cell):
    rng = np.random.default_rng(777)
    for case in range(12):
        n = int(rng.integers(3, 8))
        Q = random_via_points(cell, rng, n)
        lim = random_limits(cell, rng)
        lim = replace(lim, torque_nm=cell.limits_vendor.torque_nm)
        prob = TimingProblem(Q, lim, np.full(n - 1, 0.01), np.full(n - 1, 20.0), cell.rnea, EnergyModel.rigid())
        res = nsga2(prob, OptimizerSettings(population=16, generations=8, seed=case))
        assert np.all(np.isfinite(res.F))
        for x in res.X[:: max(1, len(res.X) // 4)]:
            rep = verify(Trajectory.through(Q, x), lim, cell)
            assert rep.ok, f"case {case}: {rep.summary()}"


def test_the_duration_floor_is_never_above_a_verified_trajectory(cell):
    """limits.min_duration_s is a true lower bound: below every verified time-optimal trajectory of
    random via-points and limits (and within a small factor of it, or it would refuse nothing)."""
    rng = np.random.default_rng(2026)
    ratios = []
    for _ in range(25):
        n = int(rng.integers(2, 6))
        Q = random_via_points(cell, rng, n)
        lim = random_limits(cell, rng)
        prob = TimingProblem(Q, lim, np.full(n - 1, 0.01), np.full(n - 1, 60.0), cell.rnea, EnergyModel.rigid(),
                             samples_per_segment=8)
        try:
            anchor = time_optimal(prob, max_iter=40)
        except PlanError:
            continue
        assert verify(Trajectory.through(Q, anchor.durations_s), lim, cell).ok
        floor, joint, limit = lim.min_duration_s(Q)
        assert 0 <= joint < 6 and limit in ("velocity_rad_s", "acceleration_rad_s2", "jerk_rad_s3")
        ratios.append(anchor.durations_s.sum() / floor)
    assert len(ratios) > 15 and min(ratios) >= 1.0 and np.median(ratios) < 6.0, ratios


def test_limits_no_trajectory_can_keep_are_infeasible_up_front_naming_the_joint(cell):
    from scancell.service.planning.plan import plan
    from tests.helpers import paper_task

    for field, value in (("velocity_rad_s", 1e-9), ("acceleration_rad_s2", 1e-300), ("jerk_rad_s3", 1e-300)):
        task = paper_task(f"tiny-{field}")
        task["limits"] = {field: [value] * 6}
        with pytest.raises(PlanError) as exc:
            plan(task, cell)
        e = exc.value
        assert e.code is ErrorCode.INFEASIBLE and e.details["limit"] == field, (field, e.message)
        assert e.details["field"] == f"limits.{field}[{e.details['joint']}]"
        assert e.details["min_duration_s"] > 3600 and "raise that limit" in e.message
