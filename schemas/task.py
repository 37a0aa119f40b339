"""Scan tasks: validation against ``schemas/scan_task.schema.json`` and a typed, immutable view.

Every failure is a :class:`service.errors.PlanError` with code INVALID_REQUEST, the offending field
as a dotted path in ``details["field"]`` and a message that says how to fix it.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from scancell.cell import transforms as tf
from scancell.schemas.errors import ErrorCode, PlanError
from scancell.schemas.wire import MAX_PAYLOAD_BYTES, loads, validate_message

__all__ = ["MAX_PAYLOAD_BYTES", "JointWaypoints", "LimitsSpec", "PoseWaypoints", "ScanSpec", "ScanTask",
           "SelectionMode", "SelectionSpec", "TaskKind", "Waypoints", "loads", "parse", "parse_payload", "validate_message"]


class TaskKind(str, Enum):
    JOINTS = "joints"
    TOOL_POSES = "tool_poses"
    SCAN = "scan"


@dataclass(frozen=True)
class ScanSpec:
    """The scan section of a task: the region, the scanner geometry and the tolerances of a pass."""

    faces: str | tuple = "top"             # "top", "all_visible" or a tuple of groups (cell.geometry.views)
    max_normal_angle_deg: float = 40.0
    bounds_m: tuple | None = None          # ((xmin, ymin), (xmax, ymax)) in the workpiece frame
    standoff_m: float | None = None        # default: the scanner's nominal standoff
    line_width_m: float | None = None      # default: the laser line's width at the standoff
    overlap: float = 0.2
    direction_deg: float | None = None     # default: the region's long axis or its normal, whichever covers more
    max_tilt_deg: float = 20.0
    profile_spacing_m: float = 0.001       # required spacing of profiles along a pass
    pose_spacing_m: float = 0.03           # largest spacing of tcp via-poses along a measured section
    coverage: float = 0.85                 # required covered fraction of the region
    path_tolerance_m: float = 5e-4         # tcp within this of the planned path on measured sections
    standoff_tolerance_m: float = 1e-3     # laser centre range within this of the standoff
    speed_tolerance: float = 0.02          # tcp speed within this fraction of the pass speed
    run_in_m: float = 0.03                 # run-in and run-out length outside the measured section

    @staticmethod
    def from_dict(d: dict) -> ScanSpec:
        region = d.get("region", {})
        b = region.get("bounds_m")
        keys = ("standoff_m", "line_width_m", "overlap", "direction_deg", "max_tilt_deg", "profile_spacing_m",
                "pose_spacing_m", "coverage", "path_tolerance_m", "standoff_tolerance_m", "speed_tolerance",
                "run_in_m")
        faces = region.get("faces", "top")
        if isinstance(faces, (list, tuple)):
            faces = tuple(dict(f) if isinstance(f, dict) else str(f) for f in faces)
        return ScanSpec(faces=faces,
                        max_normal_angle_deg=float(region.get("max_normal_angle_deg", 40.0)),
                        bounds_m=None if b is None else (tuple(b[0]), tuple(b[1])),
                        **{k: d[k] for k in keys if k in d})

    def to_dict(self) -> dict:
        faces = self.faces if isinstance(self.faces, str) else [dict(f) if isinstance(f, dict) else f for f in self.faces]
        region: dict = {"faces": faces, "max_normal_angle_deg": self.max_normal_angle_deg}
        if self.bounds_m is not None:
            region["bounds_m"] = [list(self.bounds_m[0]), list(self.bounds_m[1])]
        d: dict = {"region": region}
        for k in ("standoff_m", "line_width_m", "overlap", "direction_deg", "max_tilt_deg", "profile_spacing_m",
                  "pose_spacing_m", "coverage", "path_tolerance_m", "standoff_tolerance_m", "speed_tolerance",
                  "run_in_m"):
            v = getattr(self, k)
            if v is not None:
                d[k] = float(v)
        return d


@dataclass(frozen=True)
class JointWaypoints:
    """Via-points given in joint space (the paper's task)."""

    joints: np.ndarray                     # (n, 6) rad


@dataclass(frozen=True)
class PoseWaypoints:
    """Tcp via-poses, reached through the IK."""

    X_FT: np.ndarray                       # (K, 4, 4) tcp poses in ``frame``
    frame: str = "world"                   # "world" or "workpiece"

    def X_WT(self, X_WP: np.ndarray) -> np.ndarray:
        """The poses in the world frame (``X_WP``: the workpiece in the world)."""
        return self.X_FT if self.frame == "world" else X_WP @ self.X_FT


Waypoints = JointWaypoints | PoseWaypoints | ScanSpec
"""A task's waypoints: one of three kinds, told apart by type."""


class SelectionMode(str, Enum):
    OPERATOR = "operator"
    AUTO = "auto"


@dataclass(frozen=True)
class SelectionSpec:
    """Who chooses the candidate: an operator, or the planner by ``policy`` (an operator is shown the
    knee as the recommendation)."""

    mode: SelectionMode = SelectionMode.OPERATOR
    policy: str = "knee"                   # "knee", "min_time", "min_jerk" or "min_energy"

    @staticmethod
    def from_dict(d: dict) -> SelectionSpec:
        mode = SelectionMode(d.get("mode", "operator"))
        return SelectionSpec(mode, str(d.get("policy", "knee")) if mode is SelectionMode.AUTO else "knee")

    def to_dict(self) -> dict:
        return {"mode": self.mode.value} | ({"policy": self.policy} if self.mode is SelectionMode.AUTO else {})


@dataclass(frozen=True)
class LimitsSpec:
    """A task's limits: a named profile of the cell (None: the cell's default) and per-joint
    overrides by limit name (``velocity_rad_s``: six values)."""

    profile: str | None = None
    overrides: dict[str, tuple[float, ...]] = field(default_factory=dict)

    @staticmethod
    def from_dict(d: dict) -> LimitsSpec:
        return LimitsSpec(d.get("profile"), {k: tuple(float(x) for x in v) for k, v in d.items() if k != "profile"})


@dataclass(frozen=True)
class ScanTask:
    task_id: str
    waypoints: Waypoints
    start_joints: np.ndarray | None = None
    end: str = "last"
    workpiece: dict | None = None
    limits: LimitsSpec = field(default_factory=LimitsSpec)
    energy_model: str = "rigid"            # scan tasks default to "motor" (see :func:`default_energy_model`)
    optimizer: dict[str, object] = field(default_factory=dict)   # overrides of the cell's optimiser settings
    selection: SelectionSpec = field(default_factory=SelectionSpec)
    deadline_s: float | None = None
    operator: str | None = None
    inspection: dict | None = None         # the inspection section (tolerance_mm, group_tolerance_mm), as sent
    adaptation: str = "auto"               # a stored plan of the part at another pose: adapt it (auto | require | off)
    raw: dict = field(default_factory=dict)

    @property
    def kind(self) -> TaskKind:
        w = self.waypoints
        return (TaskKind.JOINTS if isinstance(w, JointWaypoints) else
                TaskKind.TOOL_POSES if isinstance(w, PoseWaypoints) else TaskKind.SCAN)


def default_energy_model(kind: TaskKind) -> str:
    """A scan task's front trades the drives' electrical energy (``motor``: copper and friction losses,
    no regeneration unless the robot's drive figures say so), which changes by tens of per cent with
    the timing; the paper's eq. 13 (``rigid``: gravity work along a fixed path, within about 1 % across
    a scan front) stays the default for via-point tasks, the paper reproduction among them."""
    return "motor" if kind is TaskKind.SCAN else "rigid"


def parse(doc: object) -> ScanTask:
    """A validated ScanTask from a decoded JSON document."""
    validate_message(doc, "scan_task")
    assert isinstance(doc, dict)
    wp = doc["waypoints"]
    kind = next(iter(k for k in TaskKind if k.value in wp))
    start = np.asarray(doc["start_joints"], float) if "start_joints" in doc else None
    waypoints: Waypoints
    if kind is TaskKind.JOINTS:
        waypoints = JointWaypoints(np.asarray(wp["joints"], float))
    elif kind is TaskKind.TOOL_POSES:
        poses = []
        for i, p in enumerate(wp["tool_poses"]):
            try:
                poses.append(tf.from_pose(p))
            except ValueError as exc:
                raise PlanError(ErrorCode.INVALID_REQUEST, f"waypoints.tool_poses[{i}].quaternion: {exc}",
                                {"field": f"waypoints.tool_poses[{i}].quaternion"}) from exc
        waypoints = PoseWaypoints(np.array(poses), wp.get("frame", "world"))
    else:
        waypoints = ScanSpec.from_dict(wp["scan"])
        b = waypoints.bounds_m
        if b is not None and not (b[0][0] < b[1][0] and b[0][1] < b[1][1]):
            raise PlanError(ErrorCode.INVALID_REQUEST, "waypoints.scan.region.bounds_m must be [[xmin, ymin], "
                            "[xmax, ymax]] with min < max", {"field": "waypoints.scan.region.bounds_m"})
    return ScanTask(task_id=doc["task_id"], waypoints=waypoints, start_joints=start, workpiece=doc.get("workpiece"),
                    limits=LimitsSpec.from_dict(doc.get("limits", {})),
                    energy_model=doc.get("objectives", {}).get("energy_model", default_energy_model(kind)),
                    optimizer=dict(doc.get("optimizer", {})),
                    selection=SelectionSpec.from_dict(doc.get("selection", {})),
                    deadline_s=doc.get("deadline_s"), operator=doc.get("operator"),
                    inspection=dict(doc["inspection"]) if "inspection" in doc else None,
                    adaptation=doc.get("adaptation", "auto"), raw=doc,
                    end=doc.get("end", "last" if kind is TaskKind.JOINTS else "start"))


def parse_payload(payload: bytes | str) -> ScanTask:
    return parse(loads(payload))
