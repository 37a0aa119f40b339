"""The planning service over Zenoh (DESIGN §5): a thin adapter that moves bytes around ``plan()``
and ``select()``; the tasks and their states live in :class:`scancell.service.tasks.TaskRegistry`.

Queryables ``scancell/{cell}/planner/plan`` (ScanTask -> PlanResult or an error reply) and
``.../planner/select`` (Selection -> SelectionAck, then the JointTrajectory on
``.../robot/trajectory``); ``PlanProgress`` on ``.../planner/progress/{task_id}``; ``ParetoFront``
on ``.../pareto/{task_id}``, also answered by a queryable there for operator screens that start
late; a liveliness token ``.../alive/planner``. Planning runs in a bounded worker pool off the
Zenoh callback threads; a full queue answers BUSY at once. The robot's status moves a selected
task to executing, done or failed.
"""
from __future__ import annotations

import dataclasses
import hashlib
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from typing import TYPE_CHECKING, Any

import numpy as np
import zenoh

from scancell.cell.limits import JointLimits
from scancell.schemas.errors import ErrorCode, PlanError
from scancell.schemas.keys import CellKeys, Component
from scancell.schemas.messages import (
    ErrorReply,
    JointState,
    ParetoFront,
    PlanProgress,
    PlanRequest,
    RobotStatus,
    ScanQuality,
    Selection,
    SelectionAck,
    SelectionMode,
    SelectionRefusal,
    Stage,
)
from scancell.schemas.results import PlanResult
from scancell.schemas.signing import PLANNER_KEY_ID, Role, SigningKey, TrustStore
from scancell.schemas.signing import digest as signed_digest
from scancell.schemas.task import parse
from scancell.schemas.transport.session import encoding_for, json_encoding, undeclare
from scancell.schemas.wire import dumps, loads, now_ns
from scancell.service.adapters.arm_monitor import ArmMonitor
from scancell.service.adapters.late_joiners import LateJoiners
from scancell.service.adapters.progress_throttle import ProgressThrottle
from scancell.service.planning import selection
from scancell.service.planning.adapt import AdaptStatus, adapt
from scancell.service.planning.plan import TaskContext, plan, resolve_limits, task_cell
from scancell.service.planning.reuse import plan_keys, reuse
from scancell.service.planning.termination import Termination
from scancell.service.tasks import TaskRecord, TaskRegistry, TaskState

if TYPE_CHECKING:
    from scancell.cell.model import CellModel


PROGRESS_PERIOD_S = 0.2      # generations are reported at most this often (the first and last always)
RESULT = json_encoding(PlanResult.NAME)
ACK = json_encoding(SelectionAck.NAME)
ERROR = json_encoding(ErrorReply.NAME)


def planner_key(cell: CellModel, signer: SigningKey | None) -> SigningKey | None:
    """The planner's signing key, checked against the cell's trust section: a cell that lists a
    planner key gets its messages signed by exactly that key, or the planner does not start."""
    trust = TrustStore.of(cell.config.trust)
    if not trust.enabled:
        return signer
    want = str((cell.config.trust or {}).get("planner"))
    if signer is None:
        raise PlanError(ErrorCode.INVALID_REQUEST, f"cell '{cell.cell_id}' lists a planner key in its trust "
                        "section: start the planner with that key (--signing-key FILE, from `scancell secure init`)",
                        {"field": "--signing-key"})
    if signer.key_id != PLANNER_KEY_ID or signer.public_b64 != want:
        raise PlanError(ErrorCode.INVALID_REQUEST, f"the signing key ({signer.key_id}, {signer.public_b64[:12]}...) "
                        f"is not the planner key of cell '{cell.cell_id}' ({want[:12]}...)", {"field": "--signing-key"})
    return signer


class PlannerService:
    """One cell's planner on a Zenoh session. Thread-safe; ``close()`` drains or cancels work."""

    def __init__(self, cell: CellModel, session: zenoh.Session, workers: int = 2, queue: int = 2, max_tasks: int = 256,
                 log=lambda msg: None, store=None, signer: SigningKey | None = None, start_from: str = "arm"):
        """``start_from``: ``arm`` plans a task without ``start_joints`` from the robot's latest joint
        state and refuses a selection whose plan does not start where the arm is; ``task`` plans from
        the task alone (its first via-point, or home: a planning station with no arm)."""
        if start_from not in ("arm", "task"):
            raise ValueError(f"start_from is 'arm' or 'task', not {start_from!r}")
        self.cell, self.session, self.log = cell, session, log
        self.start_from = start_from
        self._life_sent: dict[str, float] = {}                # task id -> when executing progress was last published
        self.signer = planner_key(cell, signer)
        self.trust = TrustStore.of(cell.config.trust)
        self.k = CellKeys(cell.cell_id)
        self.arm = ArmMonitor(cell.joint_names, cell.config.planning, self.k.joint_states)
        self.pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="planner")
        self.slots = threading.BoundedSemaphore(workers + queue)
        self.capacity = workers + queue
        self.tasks = TaskRegistry(max_tasks, store)   # store: durable state (adapters.task_store.TaskStore)
        self.store = store                            # ... and the plans by content address (planning.reuse)
        self.lock = threading.RLock()
        self.closing = threading.Event()
        self.cancel = threading.Event()
        self.counts = {"plan_requests": 0, "busy": 0, "errors": 0, "planned": 0, "selected": 0, "reused": 0,
                       "adapted": 0}
        self._q_plan = session.declare_queryable(self.k.plan, self._on_plan)
        self._q_select = session.declare_queryable(self.k.select, self._on_select)
        self._pub_traj = session.declare_publisher(self.k.trajectory, congestion_control=zenoh.CongestionControl.BLOCK,
                                                   encoding=encoding_for(self.k.trajectory))
        self._sub_status = session.declare_subscriber(self.k.robot_status, self._on_robot_status)
        self._sub_joints = session.declare_subscriber(self.k.joint_states, self._on_joint_state)
        self._sub_quality = session.declare_subscriber(self.k.quality(), self._on_quality)
        self.late_joiners = LateJoiners(session, self.k, self.tasks, self.signer)
        self._robot_alive = False
        self._sub_robot = session.liveliness().declare_subscriber(self.k.alive(Component.ROBOT), self._on_robot_token,
                                                                  history=True)
        self._token = session.liveliness().declare_token(self.k.alive(Component.PLANNER))

    def _on_robot_token(self, sample) -> None:
        self._robot_alive = sample.kind == zenoh.SampleKind.PUT

    def _put_record(self, key: str, payload: bytes) -> None:
        """A message of the audit trail (request, front, result, selection): blocks rather than drops."""
        self.session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK, encoding=encoding_for(key))

    def _count(self, what: str) -> None:
        with self.lock:
            self.counts[what] += 1

    def _reply_err(self, query, exc: PlanError, task_id=None) -> None:
        self._count("errors")
        try:
            query.reply_err(ErrorReply.of(exc, task_id).to_wire(signer=self.signer), encoding=ERROR)
        finally:
            query.drop()

    # --- plan -----------------------------------------------------------------------------
    def _on_plan(self, query) -> None:
        self._count("plan_requests")
        task_id = None
        try:
            doc = loads(query.payload.to_bytes() if query.payload is not None else b"")
            if isinstance(doc, dict) and isinstance(doc.get("task_id"), str):
                task_id = doc["task_id"][:64]
            task = parse(doc)
            task_id = task.task_id
            self._check_sender(task, doc)
            digest = hashlib.sha256(dumps(task.raw)).hexdigest()
            known = self.tasks.find(task.task_id)
            if known is not None and known.digest == digest and (known.result is not None or known.error is not None):
                self._answer_known(query, known)       # a retry gets its stored answer, wherever the arm is now
                return
            if self.start_from == "arm" and task.start_joints is None:
                task = dataclasses.replace(task, start_joints=self.arm_q())
            if self.closing.is_set():
                raise PlanError(ErrorCode.SHUTTING_DOWN, "the planner is shutting down; send the task to another planner",
                                {"reason": "shutting down"})
            rec, new = self.tasks.admit(task, digest)
            if not new:
                self._answer_known(query, rec)
                return
            if not self.slots.acquire(blocking=False):
                self.tasks.forget(rec)
                self._count("busy")
                raise PlanError(ErrorCode.BUSY, f"all {self.capacity} planning slots are taken; retry shortly",
                                {"capacity": self.capacity})
            req = PlanRequest(task.task_id, now_ns(), digest, task.raw, task.operator, str(query.key_expr))
            self._put_record(self.k.request(task.task_id), req.to_wire())
            self._progress(task.task_id, Stage.QUEUED, 0.0)
            self.pool.submit(self._run, query, rec)
        except PlanError as exc:
            self._reply_err(query, exc, task_id)
        except Exception as exc:  # noqa: BLE001 - the service must answer whatever happens
            self._reply_err(query, PlanError(ErrorCode.INTERNAL, f"unexpected error: {exc!r}"), task_id)

    def _check_sender(self, task, doc: object) -> None:
        """In a cell whose trust section has the controller's key, a task must carry the controller's
        signature (UNAUTHORIZED otherwise); an automatic selection needs one, as the robot checks it."""
        mode = task.selection.mode
        if self.trust.has_controller:
            check = self.trust.verify(doc, Role.CONTROLLER)
            if not check.ok:
                raise PlanError(ErrorCode.UNAUTHORIZED, f"task refused: not signed by the controller of cell "
                                f"'{self.cell.cell_id}': {check.detail}; sign it with the controller's key "
                                "(scancell plan --signing-key <bundle>/<cell>/controller.key)",
                                {"field": "signature", "verdict": check.verdict.value, "key_id": check.key_id})
        elif self.trust.enabled and mode == "auto":
            raise PlanError(ErrorCode.UNAUTHORIZED, f"task refused: an automatic selection needs a task signed by the "
                            f"cell controller, and the trust section of cell '{self.cell.cell_id}' has no controller "
                            "key; regenerate the bundle (scancell secure init) or select as an operator",
                            {"field": "selection.mode"})

    def _reused(self, task, rec: TaskRecord, key: str | None, progress) -> PlanResult | None:
        """The stored plan of the same task content (another task id: the same part again), verified
        again for this task; None when there is none or it no longer verifies."""
        if key is None:
            return None
        raw = self.store.plan_get(key)
        stored = None if raw is None else self._stored_plan(raw, f"stored plan {key[:12]}", task.task_id)
        if stored is None:
            return None
        progress(Stage.VERIFY, {})
        result = reuse(stored, task, *self._task_context(rec))
        if result is None:
            self.log(f"stored plan of {stored.task_id} does not verify for {task.task_id}; planning it afresh")
            return None
        self._count("reused")
        self.log(f"{task.task_id}: the plan of {stored.task_id} reused (verified again in "
                 f"{result.timings_ms['reuse_verify'] / 1e3:.2f} s)")
        return result

    def _stored_plan(self, raw: bytes, what: str, task_id: str) -> PlanResult | None:
        """A stored plan read back, or None (said) when it does not read: the task is planned afresh."""
        try:
            return PlanResult.from_wire(raw, check=False)
        except PlanError as exc:
            self.log(f"{what} does not read ({exc.message}); planning {task_id} afresh")
            return None

    def _adapted(self, ctx, family: str | None, progress, termination) -> PlanResult | None:
        """The stored plan of the same part at another pose, adapted to where this task has it
        (planning.adapt); None to plan afresh. A task asking for ``adaptation: require`` is refused
        (INVALID_REQUEST) when there is nothing to adapt or the part moved beyond the cell's bound."""
        task = ctx.task
        if family is None or task.adaptation == "off":
            return None
        found = self.store.plan_of_family(family)
        if found is None:
            if task.adaptation == "require":
                raise PlanError(ErrorCode.INVALID_REQUEST, "adaptation: require, but the cell has no plan of this part "
                                "at any pose; send it once with adaptation auto or off to plan it",
                                {"field": "adaptation"})
            return None
        raw, pose = found
        stored = self._stored_plan(raw, f"stored plan of family {family[:12]}", task.task_id)
        X_WP_old = np.asarray(pose, float) if isinstance(pose, list) else np.zeros(0)
        if stored is not None and (X_WP_old.shape != (4, 4) or not np.all(np.isfinite(X_WP_old))):
            self.log(f"stored pose of family {family[:12]} is not a finite 4x4 transform; planning {task.task_id} "
                     "afresh")
            stored = None
        if stored is None:
            return None
        progress(Stage.VERIFY, {})
        outcome = adapt(stored, X_WP_old, ctx, termination)
        if outcome.ok:
            self._count("adapted")
            self.log(f"{task.task_id}: the plan of {stored.task_id} adapted to the part moved "
                     f"{outcome.translation_m * 1e3:.2f} mm, {outcome.rotation_deg:.2f} deg "
                     f"({sum(outcome.timings_ms.values()) / 1e3:.2f} s)")
            return outcome.result
        if task.adaptation == "require" and outcome.status is AdaptStatus.BEYOND_BOUND:
            raise PlanError(ErrorCode.INVALID_REQUEST, f"adaptation: require, but {outcome.detail}",
                            {"field": "workpiece.pose", "translation_mm": outcome.translation_m * 1e3,
                             "rotation_deg": outcome.rotation_deg})
        if task.adaptation == "require":
            raise PlanError(ErrorCode.INVALID_REQUEST, f"adaptation: require, but the stored plan of {stored.task_id} "
                            f"cannot be adapted ({outcome.status.value}): {outcome.detail}; send the task with "
                            "adaptation auto to plan it afresh", {"field": "adaptation", "reason": outcome.status.value})
        self.log(f"{task.task_id}: the plan of {stored.task_id} not adapted ({outcome.status.value}: "
                 f"{outcome.detail}); planning afresh")
        return None

    def _answer_known(self, query, rec: TaskRecord) -> None:
        """The stored answer of a task sent again."""
        try:
            if rec.result is not None:
                query.reply(self.k.plan, rec.result.to_wire(check=False, signer=self.signer), encoding=RESULT)
            elif rec.error is not None:
                query.reply_err(rec.error.to_wire(signer=self.signer), encoding=ERROR)
        finally:
            query.drop()

    def _progress(self, task_id: str, stage: Stage, elapsed_ms: float, **info) -> None:
        msg = PlanProgress(task_id, now_ns(), stage, float(elapsed_ms),
                           **{k: info[k] for k in ("generation", "generations", "best", "via_points", "code", "message",
                                                   "candidate", "operator", "auto", "trajectory_id", "progress",
                                                   "reason", "quality")
                              if info.get(k) is not None})
        wire = msg.to_wire()
        self.tasks.note_progress(task_id, wire)
        self.session.put(self.k.progress(task_id), wire, congestion_control=zenoh.CongestionControl.BLOCK,
                         encoding=encoding_for(self.k.progress(task_id)))

    def _life(self, rec: TaskRecord, stage: Stage, **info) -> None:
        """A step of the task's life after planning, on its progress key (kept for late joiners)."""
        elapsed = (time.perf_counter() - rec.received_s) * 1e3
        self._progress(rec.task_id, stage, max(elapsed, 0.0), **info)

    # --- where the arm is (adapters/arm_monitor.py) ----------------------------------------
    def _on_joint_state(self, sample) -> None:
        try:
            self.arm.on_state(JointState.from_wire(sample.payload.to_bytes(), check=False))
        except (PlanError, TypeError, ValueError):
            return

    def arm_q(self) -> np.ndarray:
        """Where the arm is, at rest (:meth:`ArmMonitor.q`)."""
        return self.arm.q()

    def _check_start(self, rec: TaskRecord, result) -> None:
        """Refuse (START_MISMATCH) a plan that does not start where the arm is now."""
        if self.start_from == "arm":
            self.arm.check_start(rec.task_id, result.via_points[0])

    def _run(self, query, rec: TaskRecord) -> None:
        t0 = time.perf_counter()
        task = rec.task
        termination = Termination(task.deadline_s, self.cancel, rec.received_s)   # queued time counts
        throttle = ProgressThrottle(PROGRESS_PERIOD_S)

        def progress(stage: Stage, info: dict) -> None:
            if throttle.admit(stage, info):
                self._progress(task.task_id, Stage(stage), (time.perf_counter() - t0) * 1e3, **info)

        try:
            self.tasks.move(rec, TaskState.PLANNING)
            ctx = TaskContext.of(task, self.cell)           # the task's cell and limits, made once
            rec.cell, rec.limits = ctx.cell, ctx.limits
            key, family = plan_keys(task, rec.cell, rec.limits) if self.store is not None else (None, None)
            result = self._reused(task, rec, key, progress)
            if result is None:
                result = self._adapted(ctx, family, progress, termination)
            if result is None:
                result = plan(ctx, self.cell, progress, termination)
            if key is not None and result.reused_from is None:
                self.store.plan_put(key, task.task_id, result.to_wire(check=False), family=family,
                                    pose=np.asarray(rec.cell.X_WP, float).tolist())
            wire = result.to_wire(signer=self.signer)
            self.tasks.planned(rec, result)
            self._count("planned")
            mode = task.selection.mode
            if mode is SelectionMode.AUTO:
                # reserved before anyone hears of the result: a selection racing it gets the auto one
                self.tasks.reserve(rec)
            self._put_record(self.k.pareto(task.task_id), ParetoFront.of(result, mode).to_wire(signer=self.signer))
            self._put_record(self.k.result(task.task_id), wire)
            # stored, then said: a selection that follows PLANNED finds the result
            self._progress(task.task_id, Stage.PLANNED, (time.perf_counter() - t0) * 1e3)
            query.reply(self.k.plan, wire, encoding=RESULT)
            query.drop()
            self.log(f"planned {task.task_id}: {len(result.candidates)} candidates in {(time.perf_counter() - t0):.2f} s")
            if mode is SelectionMode.AUTO:
                policy = task.selection.policy
                origin: dict[str, object] = {"task_id": task.task_id, "policy": policy, "operator": f"auto:{policy}"}
                if self.trust.enabled:
                    origin["task"] = task.raw     # the controller-signed task that asked for it: the robot checks it
                self.select_and_publish(rec, None, policy, f"auto:{policy}", origin, reserved=True, planned_here=True)
        except Exception as exc:  # noqa: BLE001 - every failure is answered with its code
            err = exc if isinstance(exc, PlanError) else \
                PlanError(ErrorCode.INTERNAL, f"unexpected error while planning: {exc!r}")
            reply = ErrorReply.of(err, task.task_id)
            if rec.state in (TaskState.RECEIVED, TaskState.PLANNING):
                self.tasks.failed(rec, reply)
                self._count("errors")
                self._progress(task.task_id, Stage.FAILED, (time.perf_counter() - t0) * 1e3, code=reply.code,
                               message=reply.message)
                query.reply_err(reply.to_wire(signer=self.signer), encoding=ERROR)
                query.drop()
            else:
                self.log(f"auto-selection of {task.task_id} failed: {reply.code}: {reply.message}")
                self._life(rec, Stage.FAILED, code=reply.code, message=f"auto-selection: {reply.message}")
        finally:
            self.slots.release()

    # --- select ---------------------------------------------------------------------------
    def _on_select(self, query) -> None:
        task_id = None
        try:
            doc = loads(query.payload.to_bytes() if query.payload is not None else b"")
            if isinstance(doc, dict) and isinstance(doc.get("task_id"), str):
                task_id = doc["task_id"][:64]
            req = Selection.from_doc(doc)
            assert isinstance(doc, dict)
            try:
                operator = self._operator(req, doc)
                rec = self.tasks.get(req.task_id)
                if self.trust.enabled:
                    self._check_binding(rec, req)
                ack = self.select_and_publish(rec, req.candidate, req.policy, operator, doc)
            except PlanError as exc:
                self._record_refusal(req.task_id, exc, doc)
                raise
            query.reply(self.k.select, ack, encoding=ACK)
            query.drop()
        except PlanError as exc:
            self._reply_err(query, exc, task_id)
        except Exception as exc:  # noqa: BLE001
            self._reply_err(query, PlanError(ErrorCode.INTERNAL, f"unexpected error: {exc!r}"), task_id)

    def _result_digest(self, rec: TaskRecord) -> str:
        """What a selection of the task binds to: the digest of its PlanResult as the planner publishes it."""
        if rec.result_digest is None:
            import json

            if rec.result is None:
                raise PlanError(ErrorCode.STILL_PLANNING, f"task {rec.task_id!r} has no result yet",
                                {"task_id": rec.task_id})
            rec.result_digest = signed_digest(json.loads(rec.result.to_wire(check=False)))
        return rec.result_digest

    def _check_binding(self, rec: TaskRecord, req: Selection) -> None:
        """A signed selection is valid once, until it expires, for the result it names (UNAUTHORIZED
        naming the field otherwise): a refused or recorded selection cannot be replayed later, and a
        selection made for another result (another planner's, an older plan) cannot choose from this one."""
        # (a task with no result yet is refused by its state: there is nothing to bind to)
        fields = ("nonce", "expires_ns", "result_digest") if rec.result is not None else ("nonce", "expires_ns")
        missing = [f for f in fields if getattr(req, f) is None]
        if missing:
            raise PlanError(ErrorCode.UNAUTHORIZED, f"selection refused: it is not bound to what it chooses (no "
                            f"{', '.join(missing)}); select with `scancell select` or the console, which bind it",
                            {"field": missing[0]})
        now, p = now_ns(), self.cell.config.planning
        assert req.expires_ns is not None and req.nonce is not None      # checked just above
        if req.expires_ns <= now:
            raise PlanError(ErrorCode.UNAUTHORIZED, f"selection refused: it expired {(now - req.expires_ns) / 1e9:.1f} s "
                            "ago; select again", {"field": "expires_ns", "now_ns": now})
        ahead = (req.expires_ns - now) / 1e9
        if ahead > p.selection_lifetime_s + p.clock_skew_s:
            raise PlanError(ErrorCode.UNAUTHORIZED, f"selection refused: it expires {ahead:.0f} s from now, more than "
                            f"the cell's selection_lifetime_s ({p.selection_lifetime_s:g} s)",
                            {"field": "expires_ns", "limit_s": p.selection_lifetime_s})
        if not self.tasks.spend_nonce(rec, req.nonce):
            raise PlanError(ErrorCode.UNAUTHORIZED, f"selection refused: its nonce was seen before for task "
                            f"'{rec.task_id}' (a replay); a selection is accepted once: select again",
                            {"field": "nonce"})
        if rec.result is not None and req.result_digest != self._result_digest(rec):
            raise PlanError(ErrorCode.UNAUTHORIZED, f"selection refused: it chooses from another result than task "
                            f"'{rec.task_id}' has; read the task's result again and select from it",
                            {"field": "result_digest"})

    def _record_refusal(self, task_id: str, exc: PlanError, doc: dict) -> None:
        """A refused selection goes on the audit trail (signed, so the audit can tell it is the planner's),
        as it arrived less the fields sent as null, and without its signature: only its key id and
        digest, so a refusal anyone may read is no signed selection that could be replayed."""
        request, seen = SelectionRefusal.request_of(doc)
        if "sha256" in seen:
            seen["verdict"] = self.trust.verify(doc, Role.OPERATOR).verdict.value if self.trust.enabled else "unsigned"
        try:
            msg = SelectionRefusal(task_id, now_ns(), exc.code.value, exc.message[:4000], request, seen)
            self._put_record(self.k.refused(task_id), msg.to_wire(signer=self.signer))
        except PlanError as err:
            self.log(f"could not record the refused selection of {task_id}: {err.message}")

    def _operator(self, req: Selection, doc: dict) -> str | None:
        """Who selects: in a cell with a trust section the operator whose key signed the selection
        (UNAUTHORIZED otherwise); in an open cell the name the selection gives."""
        if not self.trust.enabled:
            return req.operator
        check = self.trust.verify(doc, Role.OPERATOR)
        if not check.ok:
            raise PlanError(ErrorCode.UNAUTHORIZED, f"selection refused: {check.detail}; sign it with an operator key "
                            f"listed in cell '{self.cell.cell_id}' (scancell select --signing-key FILE)",
                            {"field": "signature", "verdict": check.verdict.value, "key_id": check.key_id,
                             "operators": self.trust.operators})
        if req.operator is not None and req.operator != check.signer:
            raise PlanError(ErrorCode.UNAUTHORIZED, f"selection names operator '{req.operator}' but is signed by "
                            f"'{check.signer}'", {"field": "operator", "signer": check.signer})
        return check.signer

    def _task_context(self, rec: TaskRecord) -> tuple[Any, JointLimits]:
        """The task's own cell (its workpiece) and limits; rebuilt for a record restored from the store."""
        if rec.cell is None or rec.limits is None:
            rec.cell = task_cell(rec.task, self.cell)
            rec.limits = resolve_limits(rec.task, rec.cell)
        return rec.cell, rec.limits

    def select_and_publish(self, rec: TaskRecord, candidate: int | None, policy: str | None,
                           operator: str | None, origin: dict | None = None, reserved: bool = False,
                           planned_here: bool = False) -> bytes:
        """Reserve the task, run the selection stage in the task's own cell and limits, publish the
        JointTrajectory (carrying ``origin``, the selection it was made for); returns the signed
        SelectionAck's payload. ``planned_here``: the auto selection right after this process planned
        the task (its verification of the recommended candidate stands: :func:`selection.select`)."""
        result = rec.result if reserved else self.tasks.reserve(rec)
        try:
            if result is None:
                raise PlanError(ErrorCode.STILL_PLANNING, f"task {rec.task_id!r} is still being planned",
                                {"task_id": rec.task_id})
            self._check_start(rec, result)
            chosen = selection.select(result, *self._task_context(rec), candidate, policy, operator, origin=origin,
                                      planned_here=planned_here)
        except Exception:
            self.tasks.release(rec)
            raise
        chosen = dataclasses.replace(chosen, ack=dataclasses.replace(chosen.ack, robot_alive=self._robot_alive))
        self.tasks.selected(rec, chosen.ack)          # stored before the trajectory leaves: never twice
        try:
            self._pub_traj.put(chosen.trajectory.to_wire(signer=self.signer))
        except Exception:
            self.tasks.withdraw(rec)
            raise
        self._count("selected")
        self.log(f"selected {rec.task_id} candidate {chosen.candidate} ({operator!r}): trajectory "
                 f"{chosen.ack.trajectory_id}")
        ack = chosen.ack.to_wire(signer=self.signer)
        self._put_record(self.k.selection(rec.task_id), ack)
        self._life(rec, Stage.SELECTED, candidate=chosen.candidate, operator=operator, auto=reserved,
                   trajectory_id=chosen.ack.trajectory_id)
        return ack

    # --- the robot ------------------------------------------------------------------------
    def _on_robot_status(self, sample) -> None:
        try:
            st = RobotStatus.from_wire(sample.payload.to_bytes())
        except PlanError:
            return
        if st.trajectory_id is None:
            return
        before = self.tasks.by_trajectory(st.trajectory_id)
        was = None if before is None else before.state
        rec = self.tasks.robot(st.trajectory_id, st.state.value, st.reason)
        if rec is None:
            return
        tid = st.trajectory_id
        if st.state.value == "executing":
            now = time.monotonic()
            if now - self._life_sent.get(rec.task_id, 0.0) >= 1.0 or was is not TaskState.EXECUTING:
                self._life_sent[rec.task_id] = now
                self._life(rec, Stage.EXECUTING, trajectory_id=tid, progress=min(max(st.progress, 0.0), 1.0))
        elif st.state.value == "done" and was is not TaskState.DONE:
            self._life_sent.pop(rec.task_id, None)
            self._life(rec, Stage.EXECUTED, trajectory_id=tid, progress=1.0)
        elif st.state.value == "fault" and was in (TaskState.SELECTED, TaskState.EXECUTING):
            self._life_sent.pop(rec.task_id, None)
            self._life(rec, Stage.REFUSED if was is TaskState.SELECTED else Stage.FAULT, trajectory_id=tid,
                       reason=st.reason or {}, message=str((st.reason or {}).get("message", ""))[:500])

    def _on_quality(self, sample) -> None:
        try:
            q = ScanQuality.from_wire(sample.payload.to_bytes())
        except PlanError:
            return
        rec = self.tasks.by_trajectory(q.trajectory_id)
        if rec is not None:
            self._life(rec, Stage.SCANNED, trajectory_id=q.trajectory_id,
                       quality={k: v for k, v in q.quality.items() if isinstance(v, (int, float, str, bool))})

    # --- late joiners ---------------------------------------------------------------------
    # --- lifecycle ------------------------------------------------------------------------
    def close(self, drain_s: float = 30.0) -> None:
        """Stop accepting, let running work finish for up to ``drain_s``, cancel the rest, undeclare."""
        self.closing.set()
        t_end = time.monotonic() + drain_s
        while time.monotonic() < t_end and self.tasks.busy():
            time.sleep(0.05)
        self.cancel.set()
        self.pool.shutdown(wait=True, cancel_futures=False)
        self.late_joiners.close()
        undeclare(self._q_plan, self._q_select, self._pub_traj, self._sub_status, self._sub_joints, self._sub_quality,
                  self._sub_robot, self._token)
