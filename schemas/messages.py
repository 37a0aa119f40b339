"""Typed wire messages of DESIGN §5: one frozen class per schema in ``schemas/`` (pure: no transport).

Every class knows its schema; ``to_wire()`` validates what is sent (an emitter bug is INTERNAL)
and ``from_wire()`` parses strictly and validates what arrives (INVALID_REQUEST naming the field).
Optional fields that are None are left out of the wire form; a required field that is None is sent
as null. ``for_key`` tells the recorder and the audit which message a key carries.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from enum import Enum
from functools import cache
from typing import Any, ClassVar, TypeVar

import numpy as np

from scancell.cell.config import schema
from scancell.schemas.errors import ErrorCode, PlanError
from scancell.schemas.keys import channel
from scancell.schemas.task import SelectionMode  # noqa: F401 - part of the message vocabulary
from scancell.schemas.trajectory_scan import POINT, TrajectoryScan
from scancell.schemas.wire import (
    MAX_PAYLOAD_BYTES,
    checked,
    dumps,
    loads,
    now_ns,
    plain,
    rows_in,
    rows_out,
    validate_message,
)

OBJECTIVES = ("time_s", "jerk_deg_s3", "energy_j")
M = TypeVar("M", bound="Message")


class Stage(str, Enum):
    """A task's life as published on its progress key: planning (queued .. done, or failed), then
    what happened to it (selected, refused by the robot, executing, executed, fault, scanned)."""

    QUEUED = "queued"
    WAYPOINTS = "waypoints"
    OPTIMISE = "optimise"
    VERIFY = "verify"
    PLANNED = "planned"            # the PlanResult is stored and out: a selection may follow
    DONE = "done"                  # what planners before 0.2 sent for PLANNED (read, never sent)
    FAILED = "failed"              # planning (or an auto-selection) failed: code and message
    SELECTED = "selected"          # candidate, operator (or auto:<policy>), trajectory id; sent to the robot
    REFUSED = "refused"            # the robot refused the trajectory before moving: reason
    EXECUTING = "executing"        # progress 0..1
    EXECUTED = "executed"          # the robot finished the trajectory
    FAULT = "fault"                # the robot faulted while executing: reason
    SCANNED = "scanned"            # the cloud is assembled: scan quality


FINAL_STAGES = frozenset({Stage.FAILED, Stage.REFUSED, Stage.FAULT, Stage.SCANNED})


class RobotState(str, Enum):
    IDLE = "idle"
    EXECUTING = "executing"
    DONE = "done"
    FAULT = "fault"


_PLAIN = (str, int, float, bool, type(None))


def _wire_value(v: Any) -> Any:
    """Plain JSON types of a field value (enums, nested dataclasses, numpy)."""
    if type(v) in _PLAIN:
        return v
    if isinstance(v, Enum):
        return v.value
    if isinstance(v, Message):
        return v.to_doc()
    if isinstance(v, TrajectoryScan):
        return v.to_dict()
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return {f.name: _wire_value(getattr(v, f.name)) for f in dataclasses.fields(v)
                if getattr(v, f.name) is not None}
    if isinstance(v, (list, tuple)):
        if all(type(x) in _PLAIN for x in v):
            return list(v)
        return [_wire_value(x) for x in v]
    if isinstance(v, dict):
        return {k: _wire_value(x) for k, x in v.items()}
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    return v


def _without_nulls(doc: object) -> object:
    """The document with every null member of an object left out (a new document; ``doc`` is kept
    as it is for signature checks). Recordings and peers from before the schemas dropped null
    types still read."""
    if isinstance(doc, dict):
        return {k: _without_nulls(v) for k, v in doc.items() if v is not None}
    if isinstance(doc, list):
        return [_without_nulls(v) for v in doc]
    return doc


_FIELD_NAMES: dict[type, tuple[str, ...]] = {}


def _field_names(cls: type) -> tuple[str, ...]:
    names = _FIELD_NAMES.get(cls)
    if names is None:
        names = _FIELD_NAMES[cls] = tuple(f.name for f in dataclasses.fields(cls))
    return names


def _old_rows(value: object, keys: tuple[str, ...]) -> object:
    """An array of arrays (the form before 0.5) as the wire's objects, so that it validates."""
    if (isinstance(value, list) and value and all(isinstance(r, list) for r in value)
            and (len(keys) == 1 or all(len(r) == len(keys) for r in value))):
        return rows_out(value, keys)
    return value


@cache
def _required(schema_name: str) -> frozenset[str]:
    return frozenset(schema(schema_name).get("required", ()))


@dataclass(frozen=True)
class Message:
    """Base of the typed messages; subclasses set ``SCHEMA`` (file stem) and ``NAME`` (for recordings)."""

    SCHEMA: ClassVar[str] = ""
    NAME: ClassVar[str] = ""
    MAX_BYTES: ClassVar[int] = MAX_PAYLOAD_BYTES
    ROWS: ClassVar[dict[str, tuple[str, ...]]] = {}   # table fields: in memory rows, on the wire objects

    @classmethod
    def required(cls) -> frozenset[str]:
        return _required(cls.SCHEMA)

    def to_doc(self) -> dict:
        req = self.required()
        out = {}
        for name in _field_names(type(self)):
            v = getattr(self, name)
            if v is not None or name in req:
                out[name] = _wire_value(v)
        return self._rows_to_wire(out)

    @classmethod
    def _rows_to_wire(cls, doc: dict) -> dict:
        for name, keys in cls.ROWS.items():
            if doc.get(name) is not None:
                doc[name] = rows_out(doc[name], keys)
        return doc

    @classmethod
    def _from_older(cls, doc: dict) -> dict:
        """The document in today's wire form when an older peer or recording sent an earlier one
        (a new document: ``doc`` is kept as it is for signature checks)."""
        if not cls.ROWS:
            return doc
        return {k: _old_rows(v, cls.ROWS[k]) if k in cls.ROWS else v for k, v in doc.items()}

    def to_wire(self, check: bool = True, signer=None) -> bytes:
        """The JSON payload; ``check`` validates it against the schema (hot streams built from typed
        numbers may skip it: NaN and Infinity are refused by the encoder either way); ``signer``
        (a :class:`~scancell.schemas.signing.SigningKey`) signs it."""
        doc = self.to_doc()
        if signer is not None:
            doc = signer.sign(plain(doc))
        return dumps(checked(doc, self.SCHEMA) if check else doc)

    @classmethod
    def from_doc(cls: type[M], doc: object, check: bool = True) -> M:
        doc = _without_nulls(doc)             # null was "absent" before the schemas dropped null types
        if isinstance(doc, dict):
            doc = cls._from_older(doc)
        if check:
            validate_message(doc, cls.SCHEMA)
        assert isinstance(doc, dict)
        for name, keys in cls.ROWS.items():
            if isinstance(doc.get(name), list):
                doc[name] = rows_in(doc[name], keys)
        # an optional field left out of the wire form is None, whether or not the class gives a default
        return cls._build({f.name: doc.get(f.name) for f in dataclasses.fields(cls)
                           if f.name in doc or (f.default is dataclasses.MISSING
                                                and f.default_factory is dataclasses.MISSING)})

    @classmethod
    def _build(cls: type[M], values: dict) -> M:
        return cls(**values)

    @classmethod
    def from_wire(cls: type[M], payload: bytes | str, check: bool = True) -> M:
        """Strictly parsed and (with ``check``) validated; without it a missing required field is a
        PlanError too, only types and ranges are not checked (for high-rate streams)."""
        doc = loads(payload, cls.MAX_BYTES)
        if not check:
            missing = cls.required() - set(doc) if isinstance(doc, dict) else {"(root)"}
            if missing:
                raise PlanError(ErrorCode.INVALID_REQUEST, f"{cls.SCHEMA}: missing {sorted(missing)}",
                                {"field": sorted(missing)[0]})
        return cls.from_doc(doc, check)

    @classmethod
    def from_wire_signed(cls: type[M], payload: bytes | str, trust, role) -> tuple[M, Any]:
        """Parsed and validated, with the verification of its signature against ``trust`` (a
        :class:`~scancell.schemas.signing.TrustStore`) for ``role``: (message, Check)."""
        doc = loads(payload, cls.MAX_BYTES)
        msg = cls.from_doc(doc)
        return msg, trust.verify(doc, role)


@dataclass(frozen=True)
class ErrorReply(Message):
    SCHEMA: ClassVar[str] = "error"
    NAME: ClassVar[str] = "scancell.Error"
    task_id: str | None
    code: str
    message: str
    details: dict
    signature: dict | None = None        # the planner's, in a cell with keys

    @staticmethod
    def of(exc: PlanError, task_id: str | None = None) -> ErrorReply:
        return ErrorReply(exc.task_id or task_id, exc.code.value, exc.message, plain(exc.details))

    def error(self) -> PlanError:
        return PlanError(ErrorCode(self.code), self.message, self.details, self.task_id)


@dataclass(frozen=True)
class PlanProgress(Message):
    SCHEMA: ClassVar[str] = "plan_progress"
    NAME: ClassVar[str] = "scancell.PlanProgress"
    task_id: str
    stamp_ns: int
    stage: Stage
    elapsed_ms: float
    generation: int | None = None
    generations: int | None = None
    best: list | None = None
    via_points: int | None = None
    code: str | None = None
    message: str | None = None
    candidate: int | None = None
    operator: str | None = None
    auto: bool | None = None
    trajectory_id: str | None = None
    progress: float | None = None
    reason: dict | None = None
    quality: dict | None = None

    @classmethod
    def _build(cls, values):
        return cls(**{**values, "stage": Stage(values["stage"])})


@dataclass(frozen=True)
class FrontCandidate:
    """A candidate as the front shows it (the full figures are in the PlanResult)."""

    index: int
    time_s: float
    jerk_deg_s3: float
    energy_j: float
    min_clearance_m: float | None = None
    pseudo_weights: list | None = None


@dataclass(frozen=True)
class ParetoFront(Message):
    SCHEMA: ClassVar[str] = "pareto_front"
    NAME: ClassVar[str] = "scancell.ParetoFront"
    task_id: str
    stamp_ns: int
    objectives: tuple
    recommended: int
    candidates: tuple
    selection_mode: SelectionMode | None = None
    signature: dict | None = None

    @staticmethod
    def of(result, mode: SelectionMode | str, stamp_ns: int | None = None) -> ParetoFront:
        """The front of a PlanResult."""
        cands = tuple(FrontCandidate(c.index, c.time_s, c.jerk_deg_s3, c.energy_j, c.min_clearance_m,
                                     None if c.pseudo_weights is None else [float(x) for x in c.pseudo_weights])
                      for c in result.candidates)
        return ParetoFront(result.task_id, now_ns() if stamp_ns is None else stamp_ns, OBJECTIVES,
                           int(result.recommended), cands, SelectionMode(mode))

    @classmethod
    def _build(cls, values):
        cands = tuple(FrontCandidate(**c) for c in values["candidates"])
        mode = values.get("selection_mode")
        return cls(**{**values, "objectives": tuple(values["objectives"]), "candidates": cands,
                      "selection_mode": None if mode is None else SelectionMode(mode)})


@dataclass(frozen=True)
class PlanRequest(Message):
    """The audit trail's copy of an accepted task."""

    SCHEMA: ClassVar[str] = "plan_request"
    NAME: ClassVar[str] = "scancell.PlanRequest"
    task_id: str
    received_ns: int
    digest: str
    task: dict
    operator: str | None = None
    source: str | None = None


@dataclass(frozen=True)
class Selection(Message):
    """An operator's choice, bound to what it chooses: a ``nonce`` the planner accepts once per task,
    an expiry, and the digest of the signed PlanResult it chooses from (:func:`Selection.bound`)."""

    SCHEMA: ClassVar[str] = "selection"
    NAME: ClassVar[str] = "scancell.Selection"
    task_id: str
    candidate: int | None = None
    policy: str | None = None
    operator: str | None = None
    nonce: str | None = None
    expires_ns: int | None = None
    result_digest: str | None = None
    signature: dict | None = None

    @staticmethod
    def bound(task_id: str, result_doc: dict | None, candidate: int | None = None, policy: str | None = None,
              operator: str | None = None, lifetime_s: float = 60.0, now: int | None = None) -> Selection:
        """A selection of ``result_doc`` (the signed PlanResult as received; None when there is none to
        choose from) with a fresh 128-bit nonce, valid for ``lifetime_s`` from ``now`` (ns since the
        epoch, the wall clock by default)."""
        import secrets

        from scancell.schemas.signing import digest

        now = now_ns() if now is None else now
        return Selection(task_id, candidate, policy, operator, secrets.token_urlsafe(16),
                         int(now + lifetime_s * 1e9), None if result_doc is None else digest(result_doc))


@dataclass(frozen=True)
class SelectionAck(Message):
    SCHEMA: ClassVar[str] = "selection_ack"
    NAME: ClassVar[str] = "scancell.SelectionAck"
    task_id: str
    candidate: int
    trajectory_id: str
    operator: str | None = None
    stamp_ns: int | None = None
    verification: dict | None = None
    robot_alive: bool | None = None
    signature: dict | None = None


@dataclass(frozen=True)
class SelectionRefusal(Message):
    """A selection the planner refused, for the audit trail (who tried what, and why not)."""

    SCHEMA: ClassVar[str] = "selection_refusal"
    NAME: ClassVar[str] = "scancell.SelectionRefusal"
    task_id: str
    stamp_ns: int
    code: str
    message: str
    request: dict
    signature_seen: dict | None = None
    signature: dict | None = None

    @staticmethod
    def request_of(doc: dict) -> tuple[dict, dict]:
        """(the request as recorded, what was seen of its signature): the fields that arrived, less
        those sent as null and less the signature, which is replaced by its key id and digest, so a
        refusal anyone may read never carries a signed request that could be replayed."""
        import hashlib

        request = {k: v for k, v in doc.items() if v is not None and k != "signature"}
        sig = doc.get("signature")
        if not isinstance(sig, dict):
            return request, {"verdict": "unsigned"}
        seen: dict = {"verdict": "forged"}
        if isinstance(sig.get("key_id"), str):
            seen["key_id"] = sig["key_id"][:200]
        if isinstance(sig.get("value"), str):
            seen["sha256"] = hashlib.sha256(sig["value"].encode("utf-8", "replace")).hexdigest()
        return request, seen


@dataclass(frozen=True)
class JointTrajectory(Message):
    """The authoritative spline (clamped degree-5 B-spline) and its streaming samples."""

    SCHEMA: ClassVar[str] = "joint_trajectory"
    NAME: ClassVar[str] = "scancell.JointTrajectory"
    MAX_BYTES: ClassVar[int] = 64 << 20          # streaming samples of a long trajectory
    ROWS: ClassVar[dict[str, tuple[str, ...]]] = {"control_points": ("q",), "scan_windows_s": ("start_s", "end_s")}
    trajectory_id: str
    task_id: str
    joint_names: list
    degree: int
    knots: list
    control_points: list
    sample_period_s: float
    samples: list
    scan_windows_s: list | None = None
    stamp_ns: int | None = None
    scan: TrajectoryScan | None = None
    selection: dict | None = None
    expires_ns: int | None = None
    signature: dict | None = None

    @classmethod
    def _from_older(cls, doc: dict) -> dict:
        doc = super()._from_older(doc)
        scan = doc.get("scan")
        if isinstance(scan, dict) and isinstance(scan.get("passes"), list):
            passes = [{**p, "path_m": _old_rows(p["path_m"], POINT)} if isinstance(p, dict) and "path_m" in p else p
                      for p in scan["passes"]]
            doc = {**doc, "scan": {**scan, "passes": passes}}
        return doc

    @classmethod
    def _build(cls, values):
        scan = values.get("scan")
        if isinstance(scan, dict):
            try:
                values = {**values, "scan": TrajectoryScan.from_dict(scan)}
            except (KeyError, TypeError, ValueError) as exc:     # only an unvalidated form gets here
                raise PlanError(ErrorCode.INVALID_REQUEST, f"joint_trajectory: scan: {exc}",
                                {"field": "scan"}) from exc
        return cls(**values)


@dataclass(frozen=True)
class JointState(Message):
    SCHEMA: ClassVar[str] = "joint_state"
    NAME: ClassVar[str] = "scancell.JointState"
    stamp_ns: int
    name: list
    position: list
    velocity: list
    effort: list
    trajectory_id: str | None = None
    trajectory_time_s: float | None = None


@dataclass(frozen=True)
class RobotStatus(Message):
    SCHEMA: ClassVar[str] = "robot_status"
    NAME: ClassVar[str] = "scancell.RobotStatus"
    stamp_ns: int
    state: RobotState
    trajectory_id: str | None
    progress: float
    reason: dict | None

    @classmethod
    def _build(cls, values):
        return cls(**{**values, "state": RobotState(values["state"])})


@dataclass(frozen=True)
class LaserProfile(Message):
    SCHEMA: ClassVar[str] = "laser_profile"
    NAME: ClassVar[str] = "scancell.LaserProfile"
    stamp_ns: int
    trajectory_id: str | None
    n_points: int
    points_f32_b64: str
    valid_u8_b64: str
    X_WT: dict
    task_id: str | None = None
    pass_index: int | None = None

    def decoded(self) -> tuple[np.ndarray, np.ndarray]:
        """Points (n, 3) in the tcp frame (m) and their validity (n,)."""
        import base64

        pts = np.frombuffer(base64.b64decode(self.points_f32_b64), dtype="<f4").reshape(self.n_points, 3)
        valid = np.frombuffer(base64.b64decode(self.valid_u8_b64), dtype=np.uint8).astype(bool)
        return pts.astype(float), valid


@dataclass(frozen=True)
class PointCloud(Message):
    """``foxglove.PointCloud`` with the task, trajectory and scan-quality report beside it."""

    SCHEMA: ClassVar[str] = "point_cloud"
    NAME: ClassVar[str] = "scancell.PointCloud"   # the JSON layout of foxglove.PointCloud, with the task beside it
    MAX_BYTES: ClassVar[int] = 256 << 20         # the assembled cloud
    timestamp: dict
    frame_id: str
    pose: dict
    point_stride: int
    fields: list
    data: str
    task_id: str | None = None
    trajectory_id: str | None = None
    quality: dict | None = None

    def _rows(self) -> np.ndarray:
        import base64

        raw = np.frombuffer(base64.b64decode(self.data), dtype=np.uint8)
        stride = int(self.point_stride)
        return raw[:len(raw) // stride * stride].reshape(-1, stride)

    def points_W(self) -> np.ndarray:
        """(N, 3) float32 x, y, z (offsets 0, 4, 8)."""
        return np.ascontiguousarray(self._rows()[:, :12]).view("<f4").reshape(-1, 3)

    def deviation_offset(self) -> int | None:
        """The byte offset of the FLOAT32 ``deviation`` field, if there is one that fits the points
        (after x, y, z, within the stride, 4-aligned); None otherwise."""
        for f in self.fields:
            if isinstance(f, dict) and f.get("name") == "deviation":
                o, t = f.get("offset"), f.get("type")
                ok = isinstance(o, int) and t == 7 and o >= 12 and o % 4 == 0 and o + 4 <= int(self.point_stride)
                return o if ok else None
        return None

    def deviation_m(self) -> np.ndarray | None:
        """(N,) each point's deviation from the nominal part (m, NaN where not inspected), or None."""
        o = self.deviation_offset()
        if o is None:
            return None
        return np.ascontiguousarray(self._rows()[:, o:o + 4]).view("<f4").ravel().astype(float)


@dataclass(frozen=True)
class ScanQuality(Message):
    """The assembler's report on a scanned trajectory (the figures beside the cloud, small enough to
    follow a task by)."""

    SCHEMA: ClassVar[str] = "scan_quality"
    NAME: ClassVar[str] = "scancell.ScanQuality"
    stamp_ns: int
    trajectory_id: str
    quality: dict
    task_id: str | None = None
    cloud_key: str | None = None


@dataclass(frozen=True)
class FrameTransform(Message):
    SCHEMA: ClassVar[str] = "frame_transform"
    NAME: ClassVar[str] = "scancell.FrameTransform"
    timestamp: dict
    parent_frame_id: str
    child_frame_id: str
    translation: dict
    rotation: dict

    @staticmethod
    def of(stamp_ns: int, parent: str, child: str, position, quaternion) -> FrameTransform:
        return FrameTransform({"sec": int(stamp_ns) // 1_000_000_000, "nsec": int(stamp_ns) % 1_000_000_000},
                              parent, child, dict(zip("xyz", map(float, position))),
                              dict(zip("xyzw", map(float, quaternion))))


@dataclass(frozen=True)
class StopRequest(Message):
    """A protective stop. The robot obeys every put on its stop key, signed or not (a stop must never
    be blocked); a signature (an operator's or the controller's) tells the record who sent it."""

    SCHEMA: ClassVar[str] = "stop_request"
    NAME: ClassVar[str] = "scancell.StopRequest"
    MAX_BYTES: ClassVar[int] = 4096
    stamp_ns: int
    operator: str | None = None
    reason: str | None = None
    source: str | None = None
    signature: dict | None = None

    @staticmethod
    def sender(payload: bytes, trust) -> dict:
        """Who a stop says it is from, as far as it can be told (``trust``: the cell's TrustStore): the
        verdict on its signature (an operator's or the controller's key), the signer and the name it
        gives; ``unreadable`` for a payload that is no StopRequest. Obeyed whatever this says."""
        from scancell.schemas.signing import Role

        try:
            doc = loads(payload, StopRequest.MAX_BYTES)
            msg = StopRequest.from_doc(doc)
        except PlanError as exc:
            return {"verdict": "unreadable", "detail": exc.message[:200]}
        if not trust.enabled:
            return {"verdict": "unsigned" if msg.signature is None else "unchecked", "operator": msg.operator}
        check = trust.verify_any(doc, (Role.OPERATOR, Role.CONTROLLER))
        return {"verdict": check.verdict.value, "key_id": check.key_id, "signer": check.signer,
                "operator": msg.operator, "detail": check.detail}


@cache
def _by_schema() -> dict[str, type[Message]]:
    """Every message class of the contract by its schema name."""
    from scancell.schemas.results import PlanResult

    classes = (PlanRequest, PlanResult, SelectionAck, SelectionRefusal, PlanProgress, ParetoFront, JointTrajectory,
               StopRequest, JointState, RobotStatus, LaserProfile, PointCloud, ScanQuality, FrameTransform)
    return {c.SCHEMA: c for c in classes}


def for_key(relative_key: str) -> type[Message] | None:
    """The message class a key carries (relative to ``scancell/{cell_id}/``), None if not in the contract."""
    ch = channel(relative_key)
    return None if ch is None else _by_schema()[ch.schema]
