"""When a plan must stop: the task's deadline and the service's cancellation, as one object.

The facade checks it between stages and between connections; the optimiser hands it to pymoo as
part of its termination criterion, so NSGA-II stops at the next generation once it has expired.
"""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

from scancell.schemas.errors import ErrorCode, PlanError


@dataclass
class Termination:
    """``deadline_s`` after ``started`` (perf_counter seconds), and a cancellation event."""

    deadline_s: float | None = None
    cancel: threading.Event | None = None
    started: float = field(default_factory=time.perf_counter)

    def __deepcopy__(self, memo) -> Termination:
        return self            # a shared stop signal: copies (pymoo copies its termination) must see it

    def remaining_s(self) -> float:
        if self.deadline_s is None:
            return float("inf")
        return self.deadline_s - (time.perf_counter() - self.started)

    @property
    def cancelled(self) -> bool:
        return self.cancel is not None and self.cancel.is_set()

    @property
    def expired(self) -> bool:
        return self.cancelled or self.remaining_s() <= 0.0

    def check(self, stage: str) -> None:
        """Raise SHUTTING_DOWN when cancelled, TIMEOUT past the deadline, naming the stage."""
        if self.cancelled:
            raise PlanError(ErrorCode.SHUTTING_DOWN, "the planner shut down while planning; resend the task",
                            {"reason": "shutting down", "stage": stage})
        if self.remaining_s() <= 0.0:
            raise PlanError(ErrorCode.TIMEOUT, f"planning passed the task's deadline of {self.deadline_s:g} s in "
                            f"stage '{stage}'; allow more time or plan fewer generations",
                            {"deadline_s": self.deadline_s, "stage": stage})


NEVER = Termination()
