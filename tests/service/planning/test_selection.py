"""Selection as a pure stage: the policy's or the given candidate, verified in the task's own cell,
built as the wire message; nothing is sent."""
from dataclasses import replace

import numpy as np
import pytest

from scancell.schemas.errors import ErrorCode, PlanError
from scancell.schemas.messages import JointTrajectory
from scancell.service.planning import decision
from scancell.service.planning.selection import choose, select
from tests.helpers import small_joint_result


def test_the_selected_candidate_is_verified_and_becomes_the_message(cell):
    res = small_joint_result(cell)
    sel = select(res, cell, res.limits, candidate=0, operator="ann", trajectory_id="small-0-x")
    assert sel.candidate == 0 and sel.report.ok
    assert sel.ack.trajectory_id == sel.trajectory.trajectory_id == "small-0-x" and sel.ack.operator == "ann"
    back = JointTrajectory.from_wire(sel.trajectory.to_wire())
    assert back.knots[-1] == pytest.approx(res.candidates[0].time_s)
    assert sel.ack.verification["min_clearance_m"] >= cell.config.collision_margin_m


@pytest.mark.parametrize("policy", list(decision.Policy))
def test_a_policy_picks_what_the_decision_stage_picks(cell, policy):
    res = small_joint_result(cell)
    assert choose(res, None, policy.value) == decision.select(res.F, policy)


@pytest.mark.parametrize("candidate", [-1, 10_000])
def test_a_candidate_out_of_range_is_an_invalid_request(cell, candidate):
    res = small_joint_result(cell)
    with pytest.raises(PlanError) as exc:
        select(res, cell, res.limits, candidate=candidate)
    assert exc.value.code is ErrorCode.INVALID_REQUEST and exc.value.details["field"] == "candidate"


def test_a_candidate_that_breaks_tighter_limits_fails_verification(cell):
    """Verification uses the limits it is given (the task's), not the optimiser's word."""
    res = small_joint_result(cell)
    tight = replace(res.limits, velocity_rad_s=res.limits.velocity_rad_s * 0.1)
    with pytest.raises(PlanError) as exc:
        select(res, cell, tight, candidate=0)
    assert exc.value.code is ErrorCode.INTERNAL and "verification" in exc.value.message
    assert exc.value.details["violations"][0]["kind"] == "velocity"
    assert np.all(res.limits.velocity_rad_s > tight.velocity_rad_s)


def test_an_auto_selection_right_after_planning_keeps_the_plan_s_own_verification(cell, monkeypatch):
    """plan()'s report on its recommended candidate is the very check a selection makes
    (verify_candidate on the same trajectory): it equals a fresh run, and for the auto selection of that
    candidate in the planning process it stands; any other candidate, or a result not planned here,
    is verified again."""
    from scancell.service.planning import plan as plan_module
    from scancell.service.planning import selection

    res = small_joint_result(cell)
    fresh = plan_module.verify_candidate(res, res.recommended, cell, res.limits)
    v = res.verification
    assert v.candidate == res.recommended and v.ok and fresh.ok
    assert (v.n_samples, v.min_clearance_m, v.passes) == (fresh.n_samples, fresh.min_clearance_m, tuple(fresh.passes))
    assert {k: np.asarray(x).tolist() for k, x in v.peaks.items()} == \
        {k: np.asarray(x).tolist() for k, x in fresh.peaks.items()}

    calls = []
    real = selection.verify_candidate
    monkeypatch.setattr(selection, "verify_candidate", lambda *a: calls.append(a[1]) or real(*a))
    kept = select(res, cell, res.limits, None, "knee", "auto:knee", planned_here=True)
    assert kept.candidate == res.recommended and calls == [] and kept.report.ok
    assert kept.ack.verification["min_clearance_m"] == v.min_clearance_m
    select(res, cell, res.limits, None, "knee", "auto:knee")                      # not known to be planned here
    other = next(i for i in range(len(res.candidates)) if i != res.recommended)
    select(res, cell, res.limits, other, None, "ann", planned_here=True)          # another candidate
    assert calls == [res.recommended, other]
