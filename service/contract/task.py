"""Scan tasks: validation against ``schemas/scan_task.schema.json`` and a typed, immutable view.

Every failure is a :class:`service.errors.PlanError` with code INVALID_REQUEST, the offending field
as a dotted path in ``details["field"]`` and a message that says how to fix it.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field

import jsonschema
import numpy as np

from scancell.cell import transforms as tf
from scancell.cell.config import schema
from scancell.service.contract.errors import ErrorCode, PlanError
from scancell.service.planning.scan_path import ScanSpec

MAX_PAYLOAD_BYTES = 1 << 20


def _path(p) -> str:
    out = ""
    for part in p:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "(root)"


def _reject_constant(name: str):
    raise ValueError(f"{name} is not a number JSON allows")


def loads(payload: bytes | str, max_bytes: int = MAX_PAYLOAD_BYTES) -> object:
    """Strict JSON: no NaN/Infinity, bounded size, UTF-8."""
    raw = payload.encode() if isinstance(payload, str) else bytes(payload)
    if len(raw) > max_bytes:
        raise PlanError(ErrorCode.INVALID_REQUEST, f"payload is {len(raw)} bytes; the limit is {max_bytes} bytes",
                        {"field": "(payload)", "size_bytes": len(raw), "limit_bytes": max_bytes})
    try:
        return json.loads(raw.decode("utf-8"), parse_constant=_reject_constant)
    except RecursionError as exc:
        raise PlanError(ErrorCode.INVALID_REQUEST, "payload is nested too deeply; send a flat ScanTask object",
                        {"field": "(payload)"}) from exc
    except UnicodeDecodeError as exc:
        raise PlanError(ErrorCode.INVALID_REQUEST, "payload is not UTF-8 text; send a JSON object",
                        {"field": "(payload)"}) from exc
    except ValueError as exc:
        raise PlanError(ErrorCode.INVALID_REQUEST, f"payload is not valid JSON ({exc}); send a JSON object",
                        {"field": "(payload)"}) from exc


def _check_finite(obj, path="") -> None:
    if isinstance(obj, float) and not math.isfinite(obj):
        raise PlanError(ErrorCode.INVALID_REQUEST, f"{path or '(root)'} is {obj}; numbers must be finite",
                        {"field": path or "(root)"})
    if isinstance(obj, dict):
        for k, v in obj.items():
            _check_finite(v, f"{path}.{k}" if path else str(k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            _check_finite(v, f"{path}[{i}]")


def validate_message(doc: object, schema_name: str) -> None:
    """Raise INVALID_REQUEST naming the field if doc does not satisfy the named schema."""
    if not isinstance(doc, dict):
        raise PlanError(ErrorCode.INVALID_REQUEST, f"expected a JSON object ({schema_name}), got "
                        f"{type(doc).__name__}", {"field": "(root)", "schema": f"{schema_name}.schema.json"})
    try:
        _check_finite(doc)
    except RecursionError as exc:
        raise PlanError(ErrorCode.INVALID_REQUEST, "payload is nested too deeply", {"field": "(payload)"}) from exc
    validator = jsonschema.Draft202012Validator(schema(schema_name))
    err = jsonschema.exceptions.best_match(validator.iter_errors(doc))
    if err is not None:
        where = _path(err.absolute_path)
        raise PlanError(ErrorCode.INVALID_REQUEST, f"{where}: {err.message}",
                        {"field": where, "schema": f"{schema_name}.schema.json", "rule": err.validator})


@dataclass(frozen=True)
class ScanTask:
    task_id: str
    kind: str                              # joints | tool_poses | scan
    joints: np.ndarray | None = None       # (n, 6)
    tool_poses: np.ndarray | None = None   # (K, 4, 4) tcp poses in world (converted from the task's frame)
    pose_frame: str = "world"
    scan: ScanSpec | None = None
    start_joints: np.ndarray | None = None
    end: str = "last"
    workpiece: dict | None = None
    limits: dict = field(default_factory=dict)
    energy_model: str = "rigid"
    optimizer: dict = field(default_factory=dict)
    selection: dict = field(default_factory=lambda: {"mode": "operator"})
    deadline_s: float | None = None
    operator: str | None = None
    raw: dict = field(default_factory=dict)


def parse(doc: object) -> ScanTask:
    """A validated ScanTask from a decoded JSON document."""
    validate_message(doc, "scan_task")
    wp = doc["waypoints"]
    kind = next(iter(k for k in ("joints", "tool_poses", "scan") if k in wp))
    start = np.asarray(doc["start_joints"], float) if "start_joints" in doc else None
    common = dict(task_id=doc["task_id"], kind=kind, start_joints=start, workpiece=doc.get("workpiece"),
                  limits=dict(doc.get("limits", {})), energy_model=doc.get("objectives", {}).get("energy_model", "rigid"),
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
