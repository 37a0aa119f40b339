"""Plans reused: the key of everything a plan depends on, and a stored plan brought back as the answer
to a new task after a fresh independent verification (pure: the store is the adapter's).

A production cell scans the same part, in the same fixture, from the same rest pose, again and again;
planning it from scratch each time costs seconds the arm waits for. The key is a SHA-256 over the
software version, the cell as configured (robot, base pose, fixtures, scanner, planning settings,
trust left out), the URDF, the workpiece's mesh and pose, the limits, the start configuration, the
recommendation policy and the task's own parameters (its id, sender, deadline and signature left
out), so a changed cell, mesh, pose or limit never meets a stale plan. A plan found under the key is
still verified again (limits for all t, collision certified, scan passes) before it is answered.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import time
from importlib.metadata import PackageNotFoundError, version
from typing import TYPE_CHECKING

import numpy as np

from scancell.cell.limits import JointLimits
from scancell.schemas.results import PlanResult, Verification
from scancell.schemas.task import ScanTask

if TYPE_CHECKING:
    from scancell.cell.model import CellModel


# the task's fields that do not change the plan (who sent it, when it must be done, how it is signed)
VOLATILE = ("task_id", "operator", "deadline_s", "selection", "signature", "start_joints", "adaptation")


def _software() -> str:
    try:
        return version("scancell")
    except PackageNotFoundError:
        return "unknown"


def _sha(*arrays) -> str:
    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(str(a.dtype).encode() + str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _key_doc(task: ScanTask, cell: CellModel, limits: JointLimits) -> dict:
    start = None if task.start_joints is None else np.asarray(task.start_joints, float)
    return {"software": _software(),
            "cell": {k: v for k, v in cell.config.raw.items() if k != "trust"},
            "urdf": hashlib.sha256(cell.urdf.encode()).hexdigest(),
            "mesh": _sha(cell.workpiece.vertices, cell.workpiece.triangles),
            "limits": limits.as_dict(),
            "start": None if start is None else start.tolist(),
            "policy": task.selection.policy,
            "task": {k: v for k, v in task.raw.items() if k not in VOLATILE}}


def _digest(doc: dict) -> str:
    body = json.dumps(doc, sort_keys=True, separators=(",", ":"), default=str, allow_nan=False)
    return hashlib.sha256(body.encode()).hexdigest()


def plan_key(task: ScanTask, cell: CellModel, limits: JointLimits) -> str:
    """The content address of ``task``'s plan in ``cell`` (its own workpiece) under ``limits``."""
    return _digest(_key_doc(task, cell, limits))


def _without_pose(doc: dict) -> dict:
    """The key document less the workpiece's pose (the cell's X_WP and the task's workpiece.pose)."""
    wp = dict(doc["cell"].get("workpiece") or {})
    wp.pop("X_WP", None)
    out = {**doc, "cell": {**doc["cell"], "workpiece": wp}}
    if isinstance(doc["task"].get("workpiece"), dict):
        rest = {k: v for k, v in doc["task"]["workpiece"].items() if k != "pose"}
        out["task"] = {k: v for k, v in doc["task"].items() if k != "workpiece"} | ({"workpiece": rest} if rest else {})
    return {"family": out}


def family_key(task: ScanTask, cell: CellModel, limits: JointLimits) -> str:
    """The address of the plans of ``task``'s part wherever it lies: the content address without the
    workpiece's pose, under which a plan is adapted to a moved part."""
    return _digest(_without_pose(_key_doc(task, cell, limits)))


def plan_keys(task: ScanTask, cell: CellModel, limits: JointLimits) -> tuple[str, str]:
    """(:func:`plan_key`, :func:`family_key`) from one key document (the mesh hashed once)."""
    doc = _key_doc(task, cell, limits)
    return _digest(doc), _digest(_without_pose(doc))


def reuse(stored: PlanResult, task: ScanTask, cell: CellModel, limits: JointLimits) -> PlanResult | None:
    """``stored`` as the answer to ``task``, verified again here (its recommended candidate: limits at
    1 ms, start and end, clearance certified, the scan passes); None when it does not verify."""
    from scancell.service.planning.plan import verify_candidate

    if task.start_joints is not None and not np.allclose(stored.via_points[0], task.start_joints, rtol=0, atol=1e-9):
        return None
    t0 = time.perf_counter()
    k = int(stored.recommended)
    report = verify_candidate(stored, k, cell, limits)
    if not report.ok:
        return None
    return dataclasses.replace(stored, task_id=task.task_id, reused_from=stored.task_id, signature=None,
                               timings_ms={"reuse_verify": (time.perf_counter() - t0) * 1e3},
                               verification=Verification.of(report, k))
