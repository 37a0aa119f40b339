"""The planner's view of the arm, alone: recent and at rest, or a clear NO_ARM_STATE / START_MISMATCH."""
import threading

import numpy as np
import pytest

from scancell.cell.config import PlanningConfig
from scancell.schemas.errors import ErrorCode, PlanError
from scancell.schemas.messages import JointState
from scancell.service.adapters.arm_monitor import ArmMonitor

NAMES = [f"joint{i}" for i in range(1, 7)]


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def state(q, qd=0.0, names=NAMES):
    return JointState(0, list(names), list(q), [qd] * len(q), [0.0] * len(q))


def test_no_state_stale_state_and_foreign_states_are_no_arm_state():
    clock = Clock()
    arm = ArmMonitor(NAMES, PlanningConfig(arm_state_max_age_s=2.0, arm_rest_wait_s=0.0), "k", clock)
    clock.t += 3.0                                               # started long enough ago: no wait
    with pytest.raises(PlanError) as exc:
        arm.q()
    assert exc.value.code is ErrorCode.NO_ARM_STATE and exc.value.details["key"] == "k"
    assert not arm.on_state(state([0.0] * 5, names=NAMES[:5]))   # another arm's
    assert not arm.on_state(state([np.nan] + [0.0] * 5))         # not finite
    assert arm.on_state(state([0.1] * 6))
    assert np.allclose(arm.q(), 0.1)
    clock.t += 2.5
    with pytest.raises(PlanError) as exc:
        arm.q()
    assert exc.value.code is ErrorCode.NO_ARM_STATE and exc.value.details["age_s"] == pytest.approx(2.5)


def test_a_moving_arm_is_waited_for_until_it_rests():
    arm = ArmMonitor(NAMES, PlanningConfig(arm_rest_wait_s=60.0))
    arm.on_state(state([0.0] * 6, qd=0.2))
    asked = threading.Event()
    got = {}

    def ask():
        asked.set()
        got["q"] = arm.q()

    t = threading.Thread(target=ask)
    t.start()
    asked.wait(10)
    arm.on_state(state([0.3] * 6, qd=0.1))                       # still moving
    arm.on_state(state([0.5] * 6))                               # at rest
    t.join(30)
    assert np.allclose(got["q"], 0.5)
    # and one that never rests answers its latest state after arm_rest_wait_s
    brief = ArmMonitor(NAMES, PlanningConfig(arm_rest_wait_s=0.05))
    brief.on_state(state([0.7] * 6, qd=0.2))
    assert np.allclose(brief.q(), 0.7)


def test_a_plan_that_does_not_start_where_the_arm_is_is_start_mismatch():
    arm = ArmMonitor(NAMES, PlanningConfig(start_tolerance_rad=1e-3))
    arm.on_state(state([0.0] * 6))
    arm.check_start("t", [0.0005] * 6)
    with pytest.raises(PlanError) as exc:
        arm.check_start("t", [0.0, 0.0, 0.002, 0.0, 0.0, 0.0])
    assert exc.value.code is ErrorCode.START_MISMATCH and exc.value.details["joint"] == "joint3"
