"""Error codes of the wire contract (DESIGN §5) and the exception that carries one.

Pure: no transport imports. Every stage raises :class:`PlanError` with one code per cause and a
message that says how to fix the input; adapters turn it into an error reply or an exit status.
"""
from __future__ import annotations

from enum import Enum


class ErrorCode(str, Enum):
    INVALID_REQUEST = "INVALID_REQUEST"
    UNREACHABLE = "UNREACHABLE"
    IN_COLLISION = "IN_COLLISION"
    NO_PATH = "NO_PATH"
    INFEASIBLE = "INFEASIBLE"
    UNKNOWN_TASK = "UNKNOWN_TASK"
    BUSY = "BUSY"                      # every planning slot is taken: retry shortly
    TIMEOUT = "TIMEOUT"
    INTERNAL = "INTERNAL"
    UNAUTHORIZED = "UNAUTHORIZED"      # not signed by the key of the role that must sign it (or not bound)
    NO_ARM_STATE = "NO_ARM_STATE"      # the arm's joint state is missing or stale: where it is is unknown
    START_MISMATCH = "START_MISMATCH"  # the plan does not start where the arm is
    # state conflicts, one code per cause (they were INVALID_REQUEST, and SHUTTING_DOWN was BUSY,
    # before scancell 0.2: an old client that matched those codes matches these)
    TASK_ID_REUSED = "TASK_ID_REUSED"      # a different task under a task_id the cell has used
    STILL_PLANNING = "STILL_PLANNING"      # the task is being planned: wait for its result
    ALREADY_SELECTED = "ALREADY_SELECTED"  # the task was selected (it runs once): plan it again under a new id
    NOTHING_TO_SELECT = "NOTHING_TO_SELECT"  # the task failed to plan: there is no front to select from
    SHUTTING_DOWN = "SHUTTING_DOWN"        # the planner is shutting down: send the task to another planner

# what each new code was before it (README "Error codes")
REPLACED = {ErrorCode.TASK_ID_REUSED: ErrorCode.INVALID_REQUEST, ErrorCode.STILL_PLANNING: ErrorCode.INVALID_REQUEST,
            ErrorCode.ALREADY_SELECTED: ErrorCode.INVALID_REQUEST, ErrorCode.NOTHING_TO_SELECT: ErrorCode.INVALID_REQUEST,
            ErrorCode.SHUTTING_DOWN: ErrorCode.BUSY}


class PlanError(Exception):
    """A failure with its contract code, a human message and machine-readable details."""

    def __init__(self, code: ErrorCode, message: str, details: dict | None = None, task_id: str | None = None):
        super().__init__(message)
        self.code = ErrorCode(code)
        self.message = message
        self.details = dict(details or {})
        self.task_id = task_id

    def to_dict(self) -> dict:
        return {"task_id": self.task_id, "code": self.code.value, "message": self.message, "details": self.details}
