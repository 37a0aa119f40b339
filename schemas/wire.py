"""The wire encoding of the contract: strict JSON in, validated JSON out (pure: no transport).

Incoming payloads are UTF-8 JSON objects of at most 1 MiB with finite numbers only; a payload that
is not is INVALID_REQUEST naming the field. What we emit is validated against its schema too: an
emitter bug is INTERNAL, never a malformed message on the wire.
"""
from __future__ import annotations

import json
import math
import re
import time
from functools import cache

import jsonschema
import jsonschema_rs
import numpy as np

from scancell.cell.config import field_path, schema
from scancell.schemas.errors import ErrorCode, PlanError

MAX_PAYLOAD_BYTES = 1 << 20
MAX_DEPTH = 32                      # arrays and objects inside each other; the contract's deepest is 6
MAX_INT_DIGITS = 19                 # integers within 64 bits (a joint of 10**400 is no number the cell takes)
_STRING = re.compile(rb'"(?:[^"\\]|\\.)*"', re.S)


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


def nesting_depth(raw: bytes) -> int:
    """How deep arrays and objects nest in a JSON text, counted before parsing (brackets inside
    strings left out), so that no deep payload reaches a recursive parser or validator."""
    if b"[" not in raw and b"{" not in raw:
        return 0
    a = np.frombuffer(_STRING.sub(b'""', raw), dtype=np.uint8)
    step = np.isin(a, (0x5B, 0x7B)).astype(np.int32) - np.isin(a, (0x5D, 0x7D)).astype(np.int32)
    return int(np.cumsum(step).max(initial=0))


def _bounded_int(text: str) -> int:
    if len(text.lstrip("-")) > MAX_INT_DIGITS:
        raise ValueError(f"the integer {text[:12]}... has {len(text.lstrip('-'))} digits; at most "
                         f"{MAX_INT_DIGITS} are taken")
    return int(text)


def _reject_constant(name: str):
    raise ValueError(f"{name} is not a number JSON allows")


def loads(payload: bytes | str, max_bytes: int = MAX_PAYLOAD_BYTES) -> object:
    """Strict JSON: no NaN/Infinity, bounded size, UTF-8."""
    raw = payload.encode() if isinstance(payload, str) else bytes(payload)
    if len(raw) > max_bytes:
        raise PlanError(ErrorCode.INVALID_REQUEST, f"payload is {len(raw)} bytes; the limit is {max_bytes} bytes",
                        {"field": "(payload)", "size_bytes": len(raw), "limit_bytes": max_bytes})
    depth = nesting_depth(raw)
    if depth > MAX_DEPTH:
        raise PlanError(ErrorCode.INVALID_REQUEST, f"payload nests arrays and objects {depth} deep; the limit is "
                        f"{MAX_DEPTH}", {"field": "(payload)", "depth": depth, "limit": MAX_DEPTH})
    try:
        return json.loads(raw.decode("utf-8"), parse_constant=_reject_constant, parse_int=_bounded_int)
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


@cache
def _validator(schema_name: str) -> jsonschema.Draft202012Validator:
    return jsonschema.Draft202012Validator(schema(schema_name))


@cache
def _fast_validator(schema_name: str):
    """The same schema compiled by jsonschema-rs: a valid document (every outgoing message, nearly every
    incoming one) is passed in microseconds where the reference validator takes ~0.1 s on a plan's
    front; only a document it finds invalid goes to the reference, whose error names the field."""
    return jsonschema_rs.validator_for(schema(schema_name))


def _fast_valid(doc: dict, schema_name: str) -> bool:
    try:
        return bool(_fast_validator(schema_name).is_valid(doc))
    except (ValueError, TypeError, OverflowError):     # a value it cannot take in (a huge integer): the reference decides
        return False


def validate_message(doc: object, schema_name: str) -> None:
    """Raise INVALID_REQUEST naming the field if doc does not satisfy the named schema."""
    if not isinstance(doc, dict):
        raise PlanError(ErrorCode.INVALID_REQUEST, f"expected a JSON object ({schema_name}), got "
                        f"{type(doc).__name__}", {"field": "(root)", "schema": f"{schema_name}.schema.json"})
    try:
        _check_finite(doc)
    except RecursionError as exc:
        raise PlanError(ErrorCode.INVALID_REQUEST, "payload is nested too deeply", {"field": "(payload)"}) from exc
    if _fast_valid(doc, schema_name):
        return
    err = jsonschema.exceptions.best_match(_validator(schema_name).iter_errors(doc))
    if err is not None:
        where = field_path(err.absolute_path)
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


def rows_out(value: list, keys: tuple[str, ...]) -> list[dict]:
    """Rows of a table as the wire's objects: one key holds the whole row (``("q",)``), or one key
    per column (``("start_s", "end_s")``). Foxglove-family loaders take arrays of objects, never an
    array of arrays."""
    if len(keys) == 1:
        return [{keys[0]: list(r)} for r in value]
    return [dict(zip(keys, r, strict=True)) for r in value]


def rows_in(value: list, keys: tuple[str, ...]) -> list[list]:
    """The rows of a table from the wire's objects, or as they are when a recording or a peer from
    before the objects sends arrays."""
    if len(keys) == 1:
        return [r[keys[0]] if isinstance(r, dict) else r for r in value]
    return [[r[k] for k in keys] if isinstance(r, dict) else r for r in value]
