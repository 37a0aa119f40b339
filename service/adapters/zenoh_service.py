"""The planning service over Zenoh (DESIGN §5): a thin adapter around ``plan()``.

Queryables ``scancell/{cell}/planner/plan`` (ScanTask -> PlanResult or an error reply) and
``.../planner/select`` (Selection -> SelectionAck, then the JointTrajectory on
``.../robot/trajectory``); ``PlanProgress`` on ``.../planner/progress/{task_id}``; ``ParetoFront``
on ``.../pareto/{task_id}``, also answered by a queryable there for operator screens that start
late; a liveliness token ``.../alive/planner``. Planning runs in a bounded worker pool off the
Zenoh callback threads; a full queue answers BUSY at once.
"""
from __future__ import annotations

import hashlib
import json
import threading
import time
import uuid
from collections import OrderedDict
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np
import zenoh

from scancell.service.planning import decision
from scancell.service.contract import messages
from scancell.service.contract.errors import ErrorCode, PlanError
from scancell.service.planning.plan import chosen_trajectory, plan, resolve_limits, task_cell, trajectory_message
from scancell.service.contract.task import loads, parse, validate_message
from scancell.service.planning.verify import verify

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


def zenoh_config(listen: list[str] | None = None, connect: list[str] | None = None, config_file: str | None = None,
                 mode: str = "peer") -> zenoh.Config:
    """Embedded default: a peer with multicast scouting off, listening or connecting on explicit endpoints."""
    conf = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
    if not config_file:
        conf.insert_json5("mode", json.dumps(mode))
        conf.insert_json5("scouting/multicast/enabled", "false")
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    return conf


def free_port() -> int:
    """A free TCP port on loopback, for an explicit endpoint."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def alive(session: zenoh.Session, cell_id: str, timeout: float = 1.0) -> set[str]:
    """Components of the cell whose liveliness tokens are declared now."""
    return {str(r.ok.key_expr).rsplit("/", 1)[-1]
            for r in session.liveliness().get(f"scancell/{cell_id}/alive/**", timeout=timeout) if r.ok is not None}


def wait_alive(session: zenoh.Session, cell_id: str, want, timeout: float = 90.0) -> set[str]:
    """Wait until every component in ``want`` has declared its liveliness token."""
    deadline = time.time() + timeout
    found: set[str] = set()
    while time.time() < deadline:
        found = alive(session, cell_id)
        if set(want) <= found:
            return found
        time.sleep(0.2)
    raise TimeoutError(f"components not alive after {timeout:g} s: missing {sorted(set(want) - found)}")


def undeclare(*entities) -> None:
    """Undeclare Zenoh entities on shutdown; an entity already gone with its session is fine."""
    for ent in entities:
        try:
            ent.undeclare()
        except Exception:  # noqa: BLE001
            pass


def keys(cell_id: str) -> dict:
    root = f"scancell/{cell_id}"
    return {"plan": f"{root}/planner/plan", "select": f"{root}/planner/select",
            "progress": f"{root}/planner/progress", "pareto": f"{root}/pareto", "trajectory": f"{root}/robot/trajectory",
            "alive": f"{root}/alive/planner", "root": root}


@dataclass
class TaskRecord:
    task_id: str
    digest: str
    state: str = "queued"              # queued | planning | planned | failed | executed
    result: object = None
    result_doc: dict | None = None
    error: dict | None = None
    task: object = None
    trajectory_id: str | None = None
    candidate: int | None = None
    operator: str | None = None
    selected_ns: int | None = None
    created_ns: int = field(default_factory=time.time_ns)


class PlannerService:
    """One cell's planner on a Zenoh session. Thread-safe; ``close()`` drains or cancels work."""

    def __init__(self, cell, session: zenoh.Session, workers: int = 2, queue: int = 2, max_tasks: int = 256,
                 log=lambda msg: None):
        self.cell, self.session, self.log = cell, session, log
        self.k = keys(cell.cell_id)
        self.pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="planner")
        self.slots = threading.BoundedSemaphore(workers + queue)
        self.capacity = workers + queue
        self.tasks: OrderedDict[str, TaskRecord] = OrderedDict()
        self.max_tasks = max_tasks
        self.lock = threading.RLock()
        self.closing = threading.Event()
        self.cancel = threading.Event()
        self.counts = {"plan_requests": 0, "busy": 0, "errors": 0, "planned": 0, "selected": 0}
        self._q_plan = session.declare_queryable(self.k["plan"], self._on_plan)
        self._q_select = session.declare_queryable(self.k["select"], self._on_select)
        self._q_pareto = session.declare_queryable(self.k["pareto"] + "/**", self._on_pareto_query)
        self._pub_traj = session.declare_publisher(self.k["trajectory"], congestion_control=zenoh.CongestionControl.BLOCK)
        self._token = session.liveliness().declare_token(self.k["alive"])

    # --- plan -----------------------------------------------------------------------------
    def _reply_err(self, query, exc: PlanError, task_id=None) -> None:
        with self.lock:
            self.counts["errors"] += 1
        doc = messages.checked(messages.error(exc, task_id), "error")
        try:
            query.reply_err(messages.dumps(doc))
        finally:
            query.drop()

    def _on_plan(self, query) -> None:
        with self.lock:
            self.counts["plan_requests"] += 1
        task_id = None
        try:
            raw = query.payload.to_bytes() if query.payload is not None else b""
            doc = loads(raw)
            if isinstance(doc, dict) and isinstance(doc.get("task_id"), str):
                task_id = doc["task_id"][:64]
            task = parse(doc)
            task_id = task.task_id
            digest = hashlib.sha256(messages.dumps(doc)).hexdigest()
            if self.closing.is_set():
                raise PlanError(ErrorCode.BUSY, "the planner is shutting down; send the task to another planner",
                                {"reason": "shutting down"})
            with self.lock:
                rec = self.tasks.get(task.task_id)
                if rec is not None:
                    self._duplicate(query, rec, digest)
                    return
                if not self.slots.acquire(blocking=False):
                    self.counts["busy"] += 1
                    raise PlanError(ErrorCode.BUSY, f"all {self.capacity} planning slots are taken; retry shortly",
                                    {"capacity": self.capacity})
                rec = TaskRecord(task.task_id, digest, task=task)
                self._remember(rec)
            req = {"task_id": task.task_id, "received_ns": messages.now_ns(), "operator": task.operator,
                   "source": str(query.key_expr), "digest": digest, "task": doc}
            self.session.put(f"{self.k['root']}/planner/request/{task.task_id}", messages.dumps(req))
            self._progress(task.task_id, "queued", 0.0)
            self.pool.submit(self._run, query, rec)
        except PlanError as exc:
            self._reply_err(query, exc, task_id)
        except Exception as exc:  # noqa: BLE001 - the service must answer whatever happens
            self._reply_err(query, PlanError(ErrorCode.INTERNAL, f"unexpected error: {exc!r}"), task_id)

    def _duplicate(self, query, rec: TaskRecord, digest: str) -> None:
        if rec.digest != digest:
            raise PlanError(ErrorCode.INVALID_REQUEST, f"task_id '{rec.task_id}' was already used for a different "
                            "task; task ids are unique per cell, send it under a new task_id",
                            {"field": "task_id", "state": rec.state})
        if rec.state in ("queued", "planning"):
            raise PlanError(ErrorCode.INVALID_REQUEST, f"task '{rec.task_id}' is already being planned; wait for its "
                            "result (or watch its progress topic)", {"field": "task_id", "state": rec.state})
        if rec.error is not None:
            query.reply_err(messages.dumps(rec.error))
        else:
            query.reply(self.k["plan"], messages.dumps(rec.result_doc))
        query.drop()

    def _remember(self, rec: TaskRecord) -> None:
        self.tasks[rec.task_id] = rec
        while len(self.tasks) > self.max_tasks:
            oldest = next((k for k, r in self.tasks.items() if r.state not in ("queued", "planning")), None)
            if oldest is None:
                break
            self.tasks.pop(oldest)

    def _progress(self, task_id: str, stage: str, elapsed_ms: float, **info) -> None:
        doc = messages.progress(task_id, stage, elapsed_ms, **info)
        self.session.put(f"{self.k['progress']}/{task_id}", messages.dumps(doc))

    def _run(self, query, rec: TaskRecord) -> None:
        t0 = time.perf_counter()
        task = rec.task
        deadline = None if task.deadline_s is None else t0 + task.deadline_s
        last = [0.0]

        def progress(stage, info):
            if self.cancel.is_set():
                raise PlanError(ErrorCode.BUSY, "the planner shut down while planning; resend the task",
                                {"reason": "shutting down"})
            now = time.perf_counter()
            if deadline is not None and now > deadline:
                raise PlanError(ErrorCode.TIMEOUT, f"planning passed the task's deadline of {task.deadline_s:g} s "
                                f"in stage '{stage}'; allow more time or plan fewer generations",
                                {"deadline_s": task.deadline_s, "stage": stage})
            if stage == "optimise" and "generation" in info and now - last[0] < 0.2 and \
                    info["generation"] != info.get("generations"):
                return
            last[0] = now
            stage_name = stage if stage in ("waypoints", "optimise", "verify", "done") else "optimise"
            self._progress(task.task_id, stage_name, (now - t0) * 1e3, **info)

        rec.state = "planning"
        try:
            result = plan(task, self.cell, progress)
            doc = messages.checked(json.loads(messages.dumps(result.to_dict())), "plan_result")
            with self.lock:
                rec.result, rec.result_doc, rec.state = result, doc, "planned"
                self.counts["planned"] += 1
            mode = task.selection.get("mode", "operator")
            front = messages.checked(messages.pareto_front(doc, mode), "pareto_front")
            self.session.put(f"{self.k['pareto']}/{task.task_id}", messages.dumps(front))
            self.session.put(f"{self.k['root']}/planner/result/{task.task_id}", messages.dumps(doc))
            query.reply(self.k["plan"], messages.dumps(doc))
            query.drop()
            self.log(f"planned {task.task_id}: {len(result.candidates)} candidates in {(time.perf_counter() - t0):.2f} s")
            if mode == "auto":
                self.select_and_publish(rec, None, task.selection.get("policy", "knee"), f"auto:{task.selection.get('policy', 'knee')}")
        except PlanError as exc:
            err = messages.error(exc, task.task_id)
            with self.lock:
                rec.error, rec.state = err, "failed"
                self.counts["errors"] += 1
            self._progress(task.task_id, "failed", (time.perf_counter() - t0) * 1e3, code=err["code"],
                           message=err["message"])
            query.reply_err(messages.dumps(err))
            query.drop()
        except Exception as exc:  # noqa: BLE001
            err = messages.error(PlanError(ErrorCode.INTERNAL, f"unexpected error while planning: {exc!r}"), task.task_id)
            with self.lock:
                rec.error, rec.state = err, "failed"
            query.reply_err(messages.dumps(err))
            query.drop()
        finally:
            self.slots.release()

    # --- select ---------------------------------------------------------------------------
    def _on_select(self, query) -> None:
        task_id = None
        try:
            doc = loads(query.payload.to_bytes() if query.payload is not None else b"")
            if isinstance(doc, dict) and isinstance(doc.get("task_id"), str):
                task_id = doc["task_id"][:64]
            validate_message(doc, "selection")
            with self.lock:
                rec = self.tasks.get(doc["task_id"])
            if rec is None:
                raise PlanError(ErrorCode.UNKNOWN_TASK, f"no task '{doc['task_id']}' is known to this planner; plan it "
                                "first (task ids are per cell)", {"field": "task_id"})
            ack = self.select_and_publish(rec, doc.get("candidate"), doc.get("policy"), doc.get("operator"))
            query.reply(self.k["select"], messages.dumps(ack))
            query.drop()
        except PlanError as exc:
            self._reply_err(query, exc, task_id)
        except Exception as exc:  # noqa: BLE001
            self._reply_err(query, PlanError(ErrorCode.INTERNAL, f"unexpected error: {exc!r}"), task_id)

    def select_and_publish(self, rec: TaskRecord, candidate: int | None, policy: str | None, operator: str | None) -> dict:
        """Verify the chosen candidate and publish its JointTrajectory; returns the SelectionAck."""
        with self.lock:
            if rec.state in ("queued", "planning"):
                raise PlanError(ErrorCode.INVALID_REQUEST, f"task '{rec.task_id}' is still being planned; select "
                                "after its PlanResult arrives", {"field": "task_id", "state": rec.state})
            if rec.state == "failed":
                raise PlanError(ErrorCode.INVALID_REQUEST, f"task '{rec.task_id}' failed to plan "
                                f"({rec.error['code']}); nothing to select", {"field": "task_id", "state": rec.state})
            if rec.state == "executed":
                raise PlanError(ErrorCode.INVALID_REQUEST, f"task '{rec.task_id}' was already selected (candidate "
                                f"{rec.candidate} by {rec.operator}, trajectory {rec.trajectory_id}); plan it again "
                                "under a new task_id to run it again",
                                {"field": "task_id", "state": rec.state, "trajectory_id": rec.trajectory_id})
            result = rec.result
            n = len(result.candidates)
            if candidate is None:
                F = np.array([[c.time_s, c.jerk_deg_s3, c.energy_j] for c in result.candidates])
                candidate = decision.select(F, policy or "knee")
            if not 0 <= candidate < n:
                raise PlanError(ErrorCode.INVALID_REQUEST, f"candidate {candidate} is out of range: task "
                                f"'{rec.task_id}' has candidates 0..{n - 1}", {"field": "candidate", "count": n})
            rec.state = "executed"  # reserve under the lock: one selection per task
        try:
            cell = task_cell(rec.task, self.cell)          # the cell the task was planned in
            traj, windows, specs = chosen_trajectory(result, candidate)
            limits = resolve_limits(rec.task, cell)
            scan = result.extra.get("scan", {})
            report = verify(traj, limits, cell, start_q=result.via_points[0], end_q=result.via_points[-1],
                            certify_collision=True, scan_windows=windows,
                            max_tcp_speed_m_s=scan.get("max_tcp_speed_m_s"), passes=specs)
            if not report.ok:
                raise PlanError(ErrorCode.INTERNAL, f"candidate {candidate} failed independent verification: "
                                f"{report.summary()}", {"violations": [v.to_dict() for v in report.violations[:5]]})
            trajectory_id = f"{rec.task_id}-{candidate}-{uuid.uuid4().hex[:8]}"
            msg = trajectory_message(result, candidate, trajectory_id, cell)
            msg["stamp_ns"] = messages.now_ns()
            msg = messages.checked(msg, "joint_trajectory")
            self._pub_traj.put(messages.dumps(msg))
        except Exception:
            with self.lock:
                rec.state = "planned"
            raise
        with self.lock:
            rec.trajectory_id, rec.candidate, rec.operator = trajectory_id, int(candidate), operator
            rec.selected_ns = messages.now_ns()
            self.counts["selected"] += 1
        self.log(f"selected {rec.task_id} candidate {candidate} ({operator}): trajectory {trajectory_id}")
        ack = {"task_id": rec.task_id, "candidate": int(candidate), "trajectory_id": trajectory_id,
               "operator": operator, "stamp_ns": rec.selected_ns,
               "verification": {"ok": True, "min_clearance_m": report.min_clearance_m, "samples": report.n_samples}}
        ack = messages.checked(ack, "selection_ack")
        self.session.put(f"{self.k['root']}/planner/selection/{rec.task_id}", messages.dumps(ack))
        return ack

    # --- late joiners ---------------------------------------------------------------------
    def _on_pareto_query(self, query) -> None:
        try:
            sel = str(query.key_expr)
            with self.lock:
                recs = [r for r in self.tasks.values() if r.result_doc is not None]
            for r in recs:
                key = f"{self.k['pareto']}/{r.task_id}"
                if zenoh.KeyExpr(key).intersects(zenoh.KeyExpr(sel)):
                    mode = r.task.selection.get("mode", "operator")
                    query.reply(key, messages.dumps(messages.pareto_front(r.result_doc, mode)))
        finally:
            query.drop()

    # --- lifecycle ------------------------------------------------------------------------
    def close(self, drain_s: float = 30.0) -> None:
        """Stop accepting, let running work finish for up to ``drain_s``, cancel the rest, undeclare."""
        self.closing.set()
        t_end = time.monotonic() + drain_s
        while time.monotonic() < t_end:
            with self.lock:
                busy = any(r.state in ("queued", "planning") for r in self.tasks.values())
            if not busy:
                break
            time.sleep(0.05)
        self.cancel.set()
        self.pool.shutdown(wait=True, cancel_futures=False)
        undeclare(self._q_plan, self._q_select, self._q_pareto, self._pub_traj, self._token)


class PlannerClient:
    """A cell controller's or operator's side of the contract."""

    def __init__(self, session: zenoh.Session, cell_id: str = "cell1"):
        self.session, self.k = session, keys(cell_id)

    def _get(self, key: str, payload: bytes, timeout: float) -> tuple[bool, dict]:
        for reply in self.session.get(key, payload=payload, timeout=timeout):
            if reply.ok is not None:
                return True, json.loads(reply.ok.payload.to_bytes())
            return False, json.loads(reply.err.payload.to_bytes())
        return False, {"task_id": None, "code": "TIMEOUT", "message": f"no reply from {key} within {timeout:g} s; "
                       "is `scancell serve` running and reachable?", "details": {"key": key}}

    def plan(self, payload: bytes, timeout: float = 300.0, on_progress=None) -> tuple[bool, dict]:
        sub = None
        if on_progress is not None:
            try:
                task_id = json.loads(payload).get("task_id", "*")
            except (ValueError, AttributeError):
                task_id = "*"
            sub = self.session.declare_subscriber(f"{self.k['progress']}/{task_id}",
                                                  lambda s: on_progress(json.loads(s.payload.to_bytes())))
        try:
            return self._get(self.k["plan"], payload, timeout)
        finally:
            if sub is not None:
                sub.undeclare()

    def select(self, task_id: str, candidate: int | None = None, policy: str | None = None,
               operator: str | None = None, timeout: float = 60.0) -> tuple[bool, dict]:
        doc = {"task_id": task_id}
        if candidate is not None:
            doc["candidate"] = candidate
        if policy is not None:
            doc["policy"] = policy
        if operator:
            doc["operator"] = operator
        return self._get(self.k["select"], messages.dumps(doc), timeout)

    def pareto(self, task_id: str = "*", timeout: float = 5.0) -> list[dict]:
        out = []
        for reply in self.session.get(f"{self.k['pareto']}/{task_id}", timeout=timeout):
            if reply.ok is not None:
                out.append(json.loads(reply.ok.payload.to_bytes()))
        return out
