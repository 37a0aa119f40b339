"""The scan section of a ``JointTrajectory``: what each measured section must do (re-checked by the
controller before motion), the region it covers, the workpiece it was planned for and the task's
inspection section (for the assembler's verdict). Typed here, once, for the planner that writes it
and the robot, scanner and assembler that read it."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from scancell.schemas.wire import rows_in, rows_out

POINT = ("x", "y", "z")        # a point of a path on the wire (arrays of objects, never of arrays)


def _points(path: list) -> np.ndarray:
    """(M, 3) from the wire's ``[{x, y, z}, ...]`` (or the ``[[x, y, z], ...]`` of recordings before 0.5)."""
    return np.asarray(rows_in(path, POINT), float).reshape(-1, 3)


@dataclass(frozen=True)
class PassSpec:
    """What a scan pass's measured section must do: from ``window_s[0]`` to ``window_s[1]`` the tcp
    follows ``path_m`` (M, 3, world) within ``path_tolerance_m`` at ``speed_m_s`` within
    ``speed_tolerance`` (a fraction), and the laser centre meets the workpiece at ``standoff_m``
    within ``standoff_tolerance_m``."""

    window_s: tuple[float, float]
    path_m: np.ndarray
    speed_m_s: float
    standoff_m: float
    path_tolerance_m: float
    speed_tolerance: float
    standoff_tolerance_m: float
    max_normal_angle_deg: float            # the pass spec carries the task's; the verifier holds it

    def to_dict(self) -> dict:
        return {"window_s": [float(v) for v in self.window_s], "path_m": rows_out(np.round(self.path_m, 7).tolist(), POINT),
                "speed_m_s": float(self.speed_m_s), "standoff_m": float(self.standoff_m),
                "path_tolerance_m": float(self.path_tolerance_m), "speed_tolerance": float(self.speed_tolerance),
                "standoff_tolerance_m": float(self.standoff_tolerance_m),
                "max_normal_angle_deg": float(self.max_normal_angle_deg)}

    @staticmethod
    def from_dict(d: dict) -> PassSpec:
        a, b = d["window_s"]
        return PassSpec((float(a), float(b)), _points(d["path_m"]), float(d["speed_m_s"]),
                        float(d["standoff_m"]), float(d["path_tolerance_m"]), float(d["speed_tolerance"]),
                        float(d["standoff_tolerance_m"]), float(d["max_normal_angle_deg"]))


@dataclass(frozen=True)
class WorkpieceRef:
    """The workpiece a plan was made for: its mesh source, scale and pose in world (a 4x4 or a pose)."""

    source: str | None
    scale: float | None
    X_WP: Any

    def to_dict(self) -> dict:
        return {"source": self.source, "scale": self.scale, "X_WP": self.X_WP}

    @staticmethod
    def from_dict(d: dict) -> WorkpieceRef:
        return WorkpieceRef(d.get("source"), d.get("scale"), d["X_WP"])


@dataclass(frozen=True)
class TrajectoryScan:
    """A scan trajectory's section: its passes as verifier specs, the task's region (as sent in the
    task), the planned coverage, the workpiece and the inspection section."""

    passes: tuple[PassSpec, ...]
    region: dict | None = None
    coverage: float | None = None
    workpiece: WorkpieceRef | None = None
    inspection: dict | None = None

    def to_dict(self) -> dict:
        out: dict = {"passes": [p.to_dict() for p in self.passes]}
        if self.region is not None:
            out["region"] = self.region
        if self.coverage is not None:
            out["coverage"] = float(self.coverage)
        if self.workpiece is not None:
            out["workpiece"] = self.workpiece.to_dict()
        if self.inspection is not None:
            out["inspection"] = dict(self.inspection)
        return out

    @staticmethod
    def from_dict(d: dict) -> TrajectoryScan:
        """From the wire form (validated by its schema, so only KeyError or ValueError on a form that
        skipped validation)."""
        wp = d.get("workpiece")
        return TrajectoryScan(tuple(PassSpec.from_dict(p) for p in d.get("passes", [])), d.get("region"),
                              None if d.get("coverage") is None else float(d["coverage"]),
                              WorkpieceRef.from_dict(wp) if isinstance(wp, dict) and "X_WP" in wp else None,
                              d.get("inspection"))
