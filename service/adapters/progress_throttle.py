"""How often a task's optimiser generations are published: at most once per ``period_s`` (a front
of 200 generations would otherwise be 200 messages a second), the first and the last always; every
other stage passes."""
from __future__ import annotations

import time
from collections.abc import Callable

from scancell.schemas.messages import Stage


class ProgressThrottle:
    """``admit(stage, info)`` says whether a progress step of one task is published now."""

    def __init__(self, period_s: float, clock: Callable[[], float] = time.perf_counter):
        self.period_s, self.clock = period_s, clock
        self._last: float | None = None

    def admit(self, stage: Stage, info: dict) -> bool:
        now = self.clock()
        if stage is Stage.OPTIMISE and "generation" in info and info["generation"] != info.get("generations") \
                and self._last is not None and now - self._last < self.period_s:
            return False
        self._last = now
        return True
