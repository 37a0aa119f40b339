"""Free interior knots on the paper's problem: faster than one quintic per segment, every limit held
(checked by the independent verifier at 1 ms), the given via-points untouched."""
from dataclasses import replace

import numpy as np
import pytest

from scancell.cell.motion.trajectory import Trajectory
from scancell.cell.motion.verify import verify
from scancell.service.planning.constraints import ClearanceTube
from scancell.service.planning.knots import KnotSettings, KnotStatus, refine
from scancell.service.planning.optimize import time_optimal


@pytest.fixture(scope="module")
def anchor(paper_problem):
    return time_optimal(paper_problem).durations_s


def test_free_knots_beat_the_one_quintic_optimum_and_hold_every_limit(cell, paper_problem, anchor):
    r = refine(paper_problem, anchor, KnotSettings(per_segment=1, max_iterations=40, rounds=1))
    assert r.status is KnotStatus.IMPROVED
    assert r.time_s < 0.97 * anchor.sum()                 # 12.01 s -> under 11.66 s in 40 iterations
    assert r.anchor_s == pytest.approx(anchor.sum())
    assert r.free_knots >= 6 and len(r.via_points) == len(paper_problem.via_points) + r.free_knots
    assert np.array_equal(r.via_points[r.given], paper_problem.via_points)
    lo, hi = paper_problem.limits.position_rad.T
    assert np.all((r.via_points >= lo) & (r.via_points <= hi))
    assert r.evaluation.feasible[0]
    rep = verify(Trajectory.through(r.via_points, r.durations_s), paper_problem.limits, cell)
    assert rep.ok, rep.summary()
    # the result's knots, fixed, are a plain via-point problem whose evaluation is the result's
    n1 = len(r.durations_s)
    fixed = replace(paper_problem, via_points=r.via_points, lower_s=np.full(n1, 1e-3), upper_s=np.full(n1, 4.0))
    again = fixed.evaluate(r.durations_s[None])
    assert again.feasible[0] and again.F[0, 0] == pytest.approx(r.time_s)
    assert np.array_equal(again.G, r.evaluation.G)


def test_a_slow_anchor_has_nothing_binding_and_a_constrained_problem_is_refused(paper_problem, anchor):
    r = refine(paper_problem, 3.0 * anchor)
    assert r.status is KnotStatus.NO_BINDING and r.time_s == pytest.approx(3.0 * anchor.sum())
    n = paper_problem.n_segments
    tube = ClearanceTube(np.full((n, 1), 0.1), np.zeros((n, 1, 6)), np.zeros((1, 6, 6)), 0.01)
    with pytest.raises(ValueError, match="plain via-point problem"):
        refine(replace(paper_problem, constraints=(tube,)), anchor)
    with pytest.raises(ValueError, match="per_segment"):
        KnotSettings(per_segment=0)
