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
    BUSY = "BUSY"
    TIMEOUT = "TIMEOUT"
    INTERNAL = "INTERNAL"
    UNAUTHORIZED = "UNAUTHORIZED"      # a selection not signed by an operator key of the cell
    NO_ARM_STATE = "NO_ARM_STATE"      # the arm's joint state is missing or stale: where it is is unknown
    START_MISMATCH = "START_MISMATCH"  # the plan does not start where the arm is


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
