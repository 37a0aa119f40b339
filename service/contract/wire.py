"""The wire encoding of the contract: strict JSON in, validated JSON out (pure: no transport).

Incoming payloads are UTF-8 JSON objects of at most 1 MiB with finite numbers only; a payload that
is not is INVALID_REQUEST naming the field. What we emit is validated against its schema too: an
emitter bug is INTERNAL, never a malformed message on the wire.
"""
from __future__ import annotations

import json
import math
import time
from functools import lru_cache

import jsonschema
import numpy as np

from scancell.cell.config import schema
from scancell.service.contract.errors import ErrorCode, PlanError

MAX_PAYLOAD_BYTES = 1 << 20


def now_ns() -> int:
    return time.time_ns()


def _default(o):
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"{type(o).__name__} is not JSON serialisable")


def dumps(doc: dict) -> bytes:
    return json.dumps(doc, allow_nan=False, default=_default).encode()


def plain(doc: dict) -> dict:
    """The document as plain JSON types (numpy arrays and scalars converted)."""
    return json.loads(dumps(doc))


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
        raise PlanError(ErrorCode.INVALID_REQUEST, "payload is nested too deeply; send a flat JSON object",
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


@lru_cache(maxsize=None)
def _validator(schema_name: str) -> jsonschema.Draft202012Validator:
    return jsonschema.Draft202012Validator(schema(schema_name))


def validate_message(doc: object, schema_name: str) -> None:
    """Raise INVALID_REQUEST naming the field if doc does not satisfy the named schema."""
    if not isinstance(doc, dict):
        raise PlanError(ErrorCode.INVALID_REQUEST, f"expected a JSON object ({schema_name}), got "
                        f"{type(doc).__name__}", {"field": "(root)", "schema": f"{schema_name}.schema.json"})
    try:
        _check_finite(doc)
    except RecursionError as exc:
        raise PlanError(ErrorCode.INVALID_REQUEST, "payload is nested too deeply", {"field": "(payload)"}) from exc
    err = jsonschema.exceptions.best_match(_validator(schema_name).iter_errors(doc))
    if err is not None:
        where = _path(err.absolute_path)
        raise PlanError(ErrorCode.INVALID_REQUEST, f"{where}: {err.message}",
                        {"field": where, "schema": f"{schema_name}.schema.json", "rule": err.validator})


def checked(doc: dict, schema_name: str) -> dict:
    """The document as plain JSON, after validating what we emit against its schema."""
    doc = plain(doc)
    try:
        validate_message(doc, schema_name)
    except PlanError as exc:
        raise PlanError(ErrorCode.INTERNAL, f"emitted {schema_name} does not match its schema: {exc.message}",
                        exc.details) from exc
    return doc
