"""Where the arm is, as the planner knows it: the latest joint state, its age, and whether the arm is
at rest (pure: the adapter feeds it the decoded states; no transport).

A task without ``start_joints`` is planned from here and a selection is checked against it, so it
answers only with a position that is recent (``planning.arm_state_max_age_s``) and at rest: while
the latest state shows motion (the end of a trajectory may still be on its way) it waits up to
``planning.arm_rest_wait_s`` for a state at rest. No state, or a stale one, is NO_ARM_STATE, and a
plan that does not start where the arm is, START_MISMATCH.
"""
from __future__ import annotations

import threading
import time

import numpy as np

from scancell.cell.config import PlanningConfig
from scancell.schemas.errors import ErrorCode, PlanError
from scancell.schemas.messages import JointState

REST_RAD_S = 1e-6      # a joint state with every velocity below this is the arm at rest


class ArmMonitor:
    """The arm's latest joint state for one cell. Thread-safe: states arrive on a transport thread,
    questions on planning threads."""

    def __init__(self, joint_names, planning: PlanningConfig, source: str = "robot/joint_states",
                 clock=time.monotonic):
        """``source`` names where the states come from (for the messages); ``clock`` is monotonic."""
        self.names = list(joint_names)
        self.planning, self.source, self.clock = planning, source, clock
        self.started = clock()
        self.latest: tuple[np.ndarray, float] | None = None    # (q, receipt time)
        self.moving = False                                     # the latest state has a velocity
        self._changed = threading.Condition()

    def on_state(self, js: JointState) -> bool:
        """Take a decoded joint state; False (and ignored) when it is not this arm's or not finite."""
        q = np.asarray(js.position, float)
        if list(js.name) != self.names or q.shape != (len(self.names),) or not np.isfinite(q).all():
            return False
        qd = np.asarray(js.velocity, float)
        with self._changed:
            self.latest = (q, self.clock())
            self.moving = bool(qd.shape == q.shape and np.abs(qd).max() > REST_RAD_S)
            self._changed.notify_all()
        return True

    def q(self) -> np.ndarray:
        """The arm's configuration at rest (see the module); NO_ARM_STATE when it is unknown."""
        p = self.planning
        with self._changed:
            if self.latest is None:
                # just started: the arm may not have been heard yet; later, no state is an answer
                self._changed.wait_for(lambda: self.latest is not None,
                                       max(0.0, self.started + p.arm_state_max_age_s - self.clock()))
            self._changed.wait_for(lambda: not self.moving, p.arm_rest_wait_s)
            arm = self.latest
        if arm is None:
            raise PlanError(ErrorCode.NO_ARM_STATE, f"no joint state from the arm on {self.source}: start the robot, "
                            "or give the task's start_joints", {"field": "start_joints", "key": self.source})
        q, t = arm
        age = self.clock() - t
        if age > p.arm_state_max_age_s:
            raise PlanError(ErrorCode.NO_ARM_STATE, f"the arm's latest joint state is {age:.1f} s old (more than "
                            f"{p.arm_state_max_age_s:g} s): where the arm is is unknown; check the robot, or give "
                            "start_joints", {"field": "start_joints", "age_s": age, "max_age_s": p.arm_state_max_age_s})
        return q.copy()

    def check_start(self, task_id: str, q0) -> None:
        """START_MISMATCH when a plan starting at ``q0`` does not start where the arm is now."""
        q = self.q()
        q0 = np.asarray(q0, float)
        diff = np.abs(q - q0)
        tol = self.planning.start_tolerance_rad
        if diff.max() > tol:
            j = int(diff.argmax())
            raise PlanError(ErrorCode.START_MISMATCH, f"task '{task_id}' was planned from a configuration the arm "
                            f"is not in ({self.names[j]} differs by {diff[j]:.4f} rad, tolerance {tol:g} rad): plan "
                            "it again from where the arm is",
                            {"arm_q": q.tolist(), "plan_start_q": q0.tolist(), "joint": self.names[j],
                             "max_difference_rad": float(diff[j]), "tolerance_rad": tol})
