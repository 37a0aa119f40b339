"""Warm start: plan a tiny scan task once so every numba kernel is compiled into its cache.

Run at image build (the Dockerfile's ``scancell warmup``) so no container pays the compilation on
its first task; ``numba``'s on-disk cache then serves every later process.
"""
from __future__ import annotations

import time
from typing import TYPE_CHECKING

from scancell.service.planning.plan import plan

if TYPE_CHECKING:
    from scancell.cell.model import CellModel


TASK = {"task_id": "warmup", "end": "start", "optimizer": {"population": 4, "generations": 1, "seed": 1},
        "waypoints": {"scan": {"region": {"bounds_m": [[0.1, -0.05], [0.16, 0.05]]}, "coverage": 0.3}}}


def warm(cell: CellModel) -> float:
    """Plan the tiny task in ``cell``; returns the seconds it took (long once, short when cached)."""
    t = time.perf_counter()
    plan(TASK, cell)
    return time.perf_counter() - t
