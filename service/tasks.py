"""The planner's tasks: one record per task id with an explicit state machine (pure: no transport).

    received -> planning -> front_ready -> selected -> executing -> done
         \\            \\                      \\            \\
          +-> failed   +-> failed             +-> front_ready (the trajectory could not be sent)
                                                             +-> failed (the robot refused or faulted)

A record keeps the task, the cell and the limits it was planned with, its result or error, and
who selected which candidate, so selection verifies against the task's own cell. Task ids are
unique per cell: the same task sent again gets its stored answer, a different one under a used id
is refused, and a task is selected once. With a store (:class:`TaskStorage`) every transition is
written before its effect, so this holds across eviction from memory and restarts; a task that was
being planned when the planner stopped is forgotten and may be sent again.
"""
from __future__ import annotations

import json
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from enum import Enum
from typing import Any, Protocol

from scancell.cell.limits import JointLimits
from scancell.schemas.errors import ErrorCode, PlanError
from scancell.schemas.messages import ErrorReply, SelectionAck
from scancell.schemas.results import PlanResult
from scancell.schemas.task import ScanTask, parse
from scancell.schemas.wire import dumps, loads


class TaskState(str, Enum):
    RECEIVED = "received"
    PLANNING = "planning"
    FRONT_READY = "front_ready"
    SELECTED = "selected"
    EXECUTING = "executing"
    DONE = "done"
    FAILED = "failed"


NEXT: dict[TaskState, frozenset[TaskState]] = {
    TaskState.RECEIVED: frozenset({TaskState.PLANNING, TaskState.FAILED}),
    TaskState.PLANNING: frozenset({TaskState.FRONT_READY, TaskState.FAILED}),
    TaskState.FRONT_READY: frozenset({TaskState.SELECTED}),
    TaskState.SELECTED: frozenset({TaskState.EXECUTING, TaskState.FRONT_READY, TaskState.DONE, TaskState.FAILED}),
    TaskState.EXECUTING: frozenset({TaskState.DONE, TaskState.FAILED}),
    TaskState.DONE: frozenset(),
    TaskState.FAILED: frozenset(),
}
ACTIVE = frozenset({TaskState.RECEIVED, TaskState.PLANNING})
SELECTED_OR_LATER = frozenset({TaskState.SELECTED, TaskState.EXECUTING, TaskState.DONE})


class TaskStorage(Protocol):
    """Where records persist (:class:`scancell.service.adapters.task_store.TaskStore`)."""

    def get(self, task_id: str): ...
    def put(self, task_id: str, digest: str, task: bytes, state: str) -> None: ...
    def update(self, task_id: str, state: str, **payloads) -> None: ...
    def delete(self, task_id: str) -> None: ...
    def interrupted(self, states: tuple[str, ...]) -> list[str]: ...
    def spend_nonce(self, task_id: str, nonce: str) -> bool: ...


SELECT_WAIT_S = 60.0      # a selection racing one in flight waits this long for it to finish


@dataclass
class TaskRecord:
    """A task's life in the planner. Mutated only through :class:`TaskRegistry` (under its lock)."""

    task: ScanTask
    digest: str
    cell: Any = None                          # the cell the task is planned in (its workpiece)
    limits: JointLimits | None = None
    state: TaskState = TaskState.RECEIVED
    result: PlanResult | None = None
    error: ErrorReply | None = None
    selection: SelectionAck | None = None
    robot_reason: dict | None = None          # why the robot refused or faulted
    history: list = field(default_factory=list)   # (state, stamp_ns)
    created_ns: int = field(default_factory=time.time_ns)
    received_s: float = field(default_factory=time.perf_counter)   # the task's deadline counts from here
    progress: bytes | None = None            # the latest PlanProgress of its life (for late joiners)
    nonces: set = field(default_factory=set)  # selection nonces seen (without a store)
    result_digest: str | None = None          # signing.digest of the result's wire form (selections bind to it)

    @property
    def task_id(self) -> str:
        return self.task.task_id

    @property
    def trajectory_id(self) -> str | None:
        return None if self.selection is None else self.selection.trajectory_id


class TaskRegistry:
    """The records of one cell's tasks, bounded (finished tasks are evicted oldest first)."""

    def __init__(self, max_tasks: int = 256, store: TaskStorage | None = None, select_wait_s: float = SELECT_WAIT_S):
        self.max_tasks = max_tasks
        self.select_wait_s = select_wait_s
        self.store = store
        self.lock = threading.RLock()
        self.changed = threading.Condition(self.lock)
        self._records: OrderedDict[str, TaskRecord] = OrderedDict()
        if store is not None:
            for task_id in store.interrupted(tuple(s.value for s in ACTIVE)):
                store.delete(task_id)

    def __len__(self) -> int:
        return len(self._records)

    def records(self) -> list[TaskRecord]:
        with self.lock:
            return list(self._records.values())

    def find(self, task_id: str) -> TaskRecord | None:
        """The record in memory, or restored from the store."""
        with self.lock:
            rec = self._records.get(task_id)
            if rec is None and self.store is not None:
                rec = self._restore(task_id)
            return rec

    def _restore(self, task_id: str) -> TaskRecord | None:
        from scancell.schemas.results import PlanResult

        if self.store is None:
            return None
        row = self.store.get(task_id)
        if row is None:
            return None
        rec = TaskRecord(parse(loads(row.task)), row.digest, state=TaskState(row.state))
        rec.result = None if row.result is None else PlanResult.from_wire(row.result)
        rec.error = None if row.error is None else ErrorReply.from_wire(row.error)
        rec.selection = None if row.selection is None else SelectionAck.from_wire(row.selection)
        rec.robot_reason = None if row.robot is None else json.loads(row.robot)
        if rec.state is TaskState.SELECTED and rec.selection is None:
            rec.state = TaskState.FRONT_READY        # reserved but never sent: the crash came before the trajectory
            self.store.update(task_id, rec.state.value)   # the store says so too
        rec.history.append((rec.state, time.time_ns()))
        self._records[task_id] = rec
        self._evict()
        return rec

    def _save(self, rec: TaskRecord, **payloads) -> None:
        if self.store is not None:
            self.store.update(rec.task_id, rec.state.value, **payloads)

    def get(self, task_id: str) -> TaskRecord:
        rec = self.find(task_id)
        if rec is None:
            raise PlanError(ErrorCode.UNKNOWN_TASK, f"no task '{task_id}' is known to this planner; plan it first "
                            "(task ids are per cell)", {"field": "task_id"})
        return rec

    def note_progress(self, task_id: str, wire: bytes) -> None:
        """Keep the latest step of a task's life (a task no longer held is not kept)."""
        with self.lock:
            rec = self._records.get(task_id)
            if rec is not None:
                rec.progress = wire

    def spend_nonce(self, rec: TaskRecord, nonce: str) -> bool:
        """Note a selection nonce for the task; False when it was seen before (durable with a store)."""
        with self.lock:
            if self.store is not None:
                return self.store.spend_nonce(rec.task_id, nonce)
            if nonce in rec.nonces:
                return False
            rec.nonces.add(nonce)
            return True

    def by_trajectory(self, trajectory_id: str) -> TaskRecord | None:
        with self.lock:
            return next((r for r in self._records.values() if r.trajectory_id == trajectory_id), None)

    def busy(self) -> bool:
        with self.lock:
            return any(r.state in ACTIVE for r in self._records.values())

    def admit(self, task: ScanTask, digest: str) -> tuple[TaskRecord, bool]:
        """The task's record and whether it is new. A known id with the same task returns its record
        (a finished one answers with its stored result); a different task under a used id is
        TASK_ID_REUSED, one still being planned STILL_PLANNING."""
        with self.lock:
            rec = self.find(task.task_id)
            if rec is None:
                rec = TaskRecord(task, digest)
                rec.history.append((rec.state, rec.created_ns))
                if self.store is not None:
                    self.store.put(task.task_id, digest, dumps(task.raw), rec.state.value)
                self._records[task.task_id] = rec
                self._evict()
                return rec, True
        if rec.digest != digest:
            raise PlanError(ErrorCode.TASK_ID_REUSED, f"task_id '{rec.task_id}' was already used for a different "
                            "task; task ids are unique per cell, send it under a new task_id",
                            {"field": "task_id", "state": rec.state.value})
        if rec.state in ACTIVE:
            raise PlanError(ErrorCode.STILL_PLANNING, f"task '{rec.task_id}' is already being planned; wait for "
                            "its result (or watch its progress topic)", {"field": "task_id", "state": rec.state.value})
        return rec, False

    def forget(self, rec: TaskRecord) -> None:
        """Drop a record that was admitted but never started (e.g. the pool was full)."""
        with self.lock:
            if self._records.get(rec.task_id) is rec and rec.state is TaskState.RECEIVED:
                del self._records[rec.task_id]
                if self.store is not None:
                    self.store.delete(rec.task_id)

    def move(self, rec: TaskRecord, state: TaskState) -> None:
        """Advance the record; a transition the machine does not allow is INTERNAL."""
        with self.lock:
            if state not in NEXT[rec.state]:
                raise PlanError(ErrorCode.INTERNAL, f"task '{rec.task_id}' cannot go from {rec.state.value} to "
                                f"{state.value}", {"state": rec.state.value})
            rec.state = state
            rec.history.append((state, time.time_ns()))
            self._save(rec)
            self.changed.notify_all()

    def planned(self, rec: TaskRecord, result: PlanResult) -> None:
        with self.lock:
            rec.result = result
            self.move(rec, TaskState.FRONT_READY)
            if self.store is not None:
                self._save(rec, result=result.to_wire(check=False))

    def failed(self, rec: TaskRecord, error: ErrorReply) -> None:
        with self.lock:
            rec.error = error
            self.move(rec, TaskState.FAILED)
            self._save(rec, error=error.to_wire())

    def reserve(self, rec: TaskRecord) -> PlanResult:
        """Reserve the task for one selection (front_ready -> selected); the reason it cannot be selected
        otherwise has its own code (STILL_PLANNING, NOTHING_TO_SELECT, ALREADY_SELECTED) naming the state."""
        with self.lock:
            # a selection in flight (reserved, not yet acknowledged): wait for it, then answer with it
            self.changed.wait_for(lambda: not (rec.state is TaskState.SELECTED and rec.selection is None),
                                  self.select_wait_s)
            s = rec.state
            if s in ACTIVE:
                raise PlanError(ErrorCode.STILL_PLANNING, f"task '{rec.task_id}' is still being planned; select "
                                "after its PlanResult arrives", {"field": "task_id", "state": s.value})
            if s is TaskState.FAILED and rec.result is None:
                code = rec.error.code if rec.error is not None else "?"
                raise PlanError(ErrorCode.NOTHING_TO_SELECT, f"task '{rec.task_id}' failed to plan ({code}); nothing "
                                "to select", {"field": "task_id", "state": s.value})
            if s is not TaskState.FRONT_READY:
                sel = rec.selection
                who = "being selected" if sel is None else \
                    f"selected (candidate {sel.candidate} by {sel.operator}, trajectory {sel.trajectory_id})"
                raise PlanError(ErrorCode.ALREADY_SELECTED, f"task '{rec.task_id}' was already {who}; plan it again "
                                "under a new task_id to run it again",
                                {"field": "task_id", "state": s.value, "trajectory_id": rec.trajectory_id})
            self.move(rec, TaskState.SELECTED)
            assert rec.result is not None
            return rec.result

    def release(self, rec: TaskRecord) -> None:
        """Undo a reservation whose trajectory was never sent."""
        with self.lock:
            if rec.state is TaskState.SELECTED and rec.selection is None:
                self.move(rec, TaskState.FRONT_READY)

    def withdraw(self, rec: TaskRecord) -> None:
        """Undo a recorded selection whose trajectory could not be sent (the publish failed locally)."""
        with self.lock:
            if rec.state is TaskState.SELECTED:
                rec.selection = None
                self.move(rec, TaskState.FRONT_READY)
                self._save(rec, selection=None)

    def selected(self, rec: TaskRecord, ack: SelectionAck) -> None:
        """Record the acknowledged selection (called before its trajectory is published)."""
        with self.lock:
            rec.selection = ack
            self._save(rec, selection=ack.to_wire())
            self.changed.notify_all()

    def robot(self, trajectory_id: str, state: str, reason: dict | None) -> TaskRecord | None:
        """Follow the robot's status for a trajectory this planner sent: executing, done or fault."""
        with self.lock:
            rec = self.by_trajectory(trajectory_id)
            if rec is None:
                return None
            target = {"executing": TaskState.EXECUTING, "done": TaskState.DONE, "fault": TaskState.FAILED}.get(state)
            if target is None or target is rec.state or target not in NEXT[rec.state]:
                return rec
            if target is TaskState.FAILED:
                rec.robot_reason = reason
            self.move(rec, target)
            if reason is not None:
                self._save(rec, robot=dumps(reason))
            return rec

    def _evict(self) -> None:
        while len(self._records) > self.max_tasks:
            oldest = next((k for k, r in self._records.items() if r.state not in ACTIVE), None)
            if oldest is None:
                break
            self._records.pop(oldest)
