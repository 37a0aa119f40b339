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

__all__ = ["MAX_PAYLOAD_BYTES", "ScanSpec", "ScanTask", "TaskKind", "loads", "parse", "parse_payload", "validate_message"]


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
    def from_dict(d: dict) -> "ScanSpec":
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
class ScanTask:
    task_id: str
    kind: TaskKind
    joints: np.ndarray | None = None       # (n, 6)
    tool_poses: np.ndarray | None = None   # (K, 4, 4) tcp poses in world (converted from the task's frame)
    pose_frame: str = "world"
    scan: ScanSpec | None = None
    start_joints: np.ndarray | None = None
    end: str = "last"
    workpiece: dict | None = None
    limits: dict = field(default_factory=dict)
    energy_model: str = "rigid"            # scan tasks default to "motor" (see :func:`default_energy_model`)
    optimizer: dict = field(default_factory=dict)
    selection: dict = field(default_factory=lambda: {"mode": "operator"})
    deadline_s: float | None = None
    operator: str | None = None
    raw: dict = field(default_factory=dict)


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
    common = dict(task_id=doc["task_id"], kind=kind, start_joints=start, workpiece=doc.get("workpiece"),
                  limits=dict(doc.get("limits", {})),
                  energy_model=doc.get("objectives", {}).get("energy_model", default_energy_model(kind)),
                  optimizer=dict(doc.get("optimizer", {})), selection=dict(doc.get("selection", {"mode": "operator"})),
                  deadline_s=doc.get("deadline_s"), operator=doc.get("operator"), raw=doc,
                  end=doc.get("end", "last" if kind == "joints" else "start"))
    if kind == "joints":
        return ScanTask(joints=np.asarray(wp["joints"], float), **common)
    if kind == "tool_poses":
        poses = []
        for i, p in enumerate(wp["tool_poses"]):
            try:
                poses.append(tf.from_pose(p))
            except ValueError as exc:
                raise PlanError(ErrorCode.INVALID_REQUEST, f"waypoints.tool_poses[{i}].quaternion: {exc}",
                                {"field": f"waypoints.tool_poses[{i}].quaternion"}) from exc
        return ScanTask(tool_poses=np.array(poses), pose_frame=wp.get("frame", "world"), **common)
    spec = ScanSpec.from_dict(wp["scan"])
    b = spec.bounds_m
    if b is not None and not (b[0][0] < b[1][0] and b[0][1] < b[1][1]):
        raise PlanError(ErrorCode.INVALID_REQUEST, "waypoints.scan.region.bounds_m must be [[xmin, ymin], [xmax, ymax]] "
                        "with min < max", {"field": "waypoints.scan.region.bounds_m"})
    return ScanTask(scan=spec, **common)


def parse_payload(payload: bytes | str) -> ScanTask:
    return parse(loads(payload))
