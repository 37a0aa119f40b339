"""Wire messages of DESIGN §5 built from core results, and their validation (pure: no transport)."""
from __future__ import annotations

import json
import time

import numpy as np

from scancell.service.contract.errors import ErrorCode, PlanError
from scancell.service.contract.task import validate_message

OBJECTIVES = ["time_s", "jerk_deg_s3", "energy_j"]


def now_ns() -> int:
    return time.time_ns()


def dumps(doc: dict) -> bytes:
    return json.dumps(doc, allow_nan=False, default=_default).encode()


def _default(o):
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"{type(o).__name__} is not JSON serialisable")


def pareto_front(result_doc: dict, selection_mode: str) -> dict:
    return {"task_id": result_doc["task_id"], "stamp_ns": now_ns(), "objectives": OBJECTIVES,
            "recommended": result_doc["recommended"], "selection_mode": selection_mode,
            "candidates": [{k: c[k] for k in ("index", "time_s", "jerk_deg_s3", "energy_j", "min_clearance_m",
                                               "pseudo_weights") if k in c} for c in result_doc["candidates"]]}


def progress(task_id: str, stage: str, elapsed_ms: float, **info) -> dict:
    doc = {"task_id": task_id, "stamp_ns": now_ns(), "stage": stage, "elapsed_ms": float(elapsed_ms)}
    for k in ("generation", "generations", "best", "via_points", "code", "message"):
        if info.get(k) is not None:
            doc[k] = info[k]
    return doc


def error(exc: PlanError, task_id: str | None = None) -> dict:
    d = exc.to_dict()
    d["task_id"] = d["task_id"] or task_id
    return json.loads(dumps(d))


def checked(doc: dict, schema_name: str) -> dict:
    """The document, after validating what we emit against its schema (an emitter bug is INTERNAL)."""
    try:
        validate_message(json.loads(dumps(doc)), schema_name)
    except PlanError as exc:
        raise PlanError(ErrorCode.INTERNAL, f"emitted {schema_name} does not match its schema: {exc.message}",
                        exc.details) from exc
    return doc
