"""The cell a trajectory was planned in: the part lies where the trajectory's task put it.

A JointTrajectory of a scan task names the workpiece it was planned for (source, scale, X_WP); the
simulators model that part, so a task that moves the workpiece is executed and scanned against the
moved part. Cells are cached per workpiece.
"""
from __future__ import annotations

import json
import threading
from typing import TYPE_CHECKING

from scancell.cell import transforms as tf
from scancell.cell.model import with_workpiece

if TYPE_CHECKING:
    from scancell.cell.model import CellModel



class PlannedCells:
    """The base cell and its variants with other workpieces, built once each."""

    def __init__(self, cell: CellModel, capacity: int = 8) -> None:
        self.cell, self.capacity = cell, capacity
        self._cache: dict[str, object] = {}
        self._lock = threading.Lock()

    def for_message(self, msg):
        """The cell a JointTrajectory was planned in (its scan section names the workpiece)."""
        ref = msg.scan.workpiece if msg.scan is not None else None
        if ref is None:
            return self.cell
        wp = ref.to_dict()
        key = json.dumps(wp, sort_keys=True)
        with self._lock:
            if key not in self._cache:
                if len(self._cache) >= self.capacity:
                    self._cache.pop(next(iter(self._cache)))
                tf.from_pose(wp["X_WP"])
                self._cache[key] = with_workpiece(self.cell, wp.get("source"), wp["X_WP"], wp.get("scale"))
            return self._cache[key]
