"""A cell controller's or operator's side of the contract: plan, select, read fronts."""
from __future__ import annotations

import json
import queue
import threading
import time

import zenoh

from scancell.schemas.errors import PlanError
from scancell.schemas.keys import CellKeys
from scancell.schemas.messages import ErrorReply, ParetoFront, PlanProgress, Selection, Stage
from scancell.schemas.signing import CONTROLLER_KEY_ID, Role, SigningKey, TrustStore
from scancell.schemas.wire import plain


class PlannerClient:
    """Requests to one cell's planner. Replies come back as plain documents (``(ok, doc)``) so a
    caller can print them; the typed messages parse them (``PlanResult.from_doc``).

    With ``trust`` (the cell's public keys) every answer must carry the planner's signature, error
    replies too: one that does not is skipped while the signed one is waited for, and refused as
    UNAUTHORIZED if no other comes (results, acks, errors) or left out and counted (fronts);
    ``signer`` signs what its role sends: the controller's key its tasks, an operator's key its
    selections (each bound to the signed result it chooses from, with a nonce and an expiry)."""

    def __init__(self, session: zenoh.Session, cell_id: str = "cell1", signer: SigningKey | None = None,
                 trust: TrustStore | None = None):
        self.session, self.k = session, CellKeys(cell_id)
        self.signer, self.trust = signer, trust or TrustStore()
        self.refused: list[dict] = []          # answers dropped for their signature: {key, verdict, detail}

    def signed_task(self, payload: bytes) -> bytes:
        """The task as sent: signed when the client holds the controller's key (a payload that is no
        JSON object goes as it is, for the planner to refuse with its reason)."""
        if self.signer is None or self.signer.key_id != CONTROLLER_KEY_ID:
            return payload
        try:
            doc = json.loads(payload)
        except ValueError:
            return payload
        if not isinstance(doc, dict):
            return payload
        return json.dumps(self.signer.sign(doc), allow_nan=False).encode()

    def _authentic(self, key: str, doc: dict) -> dict | None:
        """None if the answer is the planner's (or the cell is open), else the UNAUTHORIZED error."""
        if not self.trust.enabled:
            return None
        check = self.trust.verify(doc, Role.PLANNER)
        if check.ok:
            return None
        self.refused.append({"key": key, **check.to_dict()})
        return ErrorReply(doc.get("task_id") if isinstance(doc.get("task_id"), str) else None, "UNAUTHORIZED",
                          f"the answer on {key} is not the planner's: {check.detail}",
                          {"field": "signature", "verdict": check.verdict.value}).to_doc()

    def _get(self, key: str, payload: bytes, timeout: float, encoding: str = "scancell.ScanTask") -> tuple[bool, dict]:
        """(True, reply) or (False, ErrorReply document); Zenoh's own error replies (a query timeout) and
        silence become TIMEOUT with how to proceed."""
        refused = None
        # every reply, not Zenoh's consolidated one: a forged reply must not shadow the planner's
        for reply in self.session.get(key, payload=payload, timeout=timeout,
                                      consolidation=zenoh.ConsolidationMode.NONE,
                                      encoding=zenoh.Encoding.APPLICATION_JSON.with_schema(encoding)):
            if reply.ok is not None:
                doc = json.loads(reply.ok.payload.to_bytes())
                err = self._authentic(key, doc) if isinstance(doc, dict) else None
                if err is None:
                    return True, doc
                refused = err
                continue
            if reply.err is None:
                continue
            text = reply.err.payload.to_bytes()
            try:
                doc = json.loads(text)
            except ValueError:
                doc = None
            if isinstance(doc, dict) and "code" in doc:
                # in a cell with keys an error counts only when the planner signed it: an unsigned BUSY
                # from whoever holds a planner account must not win over the real answer
                err = self._authentic(key, doc)
                if err is None:
                    return False, {k: v for k, v in doc.items() if k != "signature"}
                refused = err
                continue
            if refused is not None:
                continue
            return False, ErrorReply(None, "TIMEOUT", f"no answer from {key} within {timeout:g} s "
                                     f"({text[:200].decode(errors='replace')!r}); the planner may still be working: "
                                     "watch its progress or allow a longer --timeout", {"key": key}).to_doc()
        if refused is not None:
            return False, refused
        return False, ErrorReply(None, "TIMEOUT", f"no reply from {key} within {timeout:g} s; is `scancell serve` "
                                 "running and reachable?", {"key": key}).to_doc()

    def plan_and_follow(self, payload: bytes, timeout: float = 600.0, on_step=None) -> tuple[bool, dict, dict | None]:
        """Send a ScanTask and follow its life on its progress key to the end: (ok, PlanResult or error,
        the final step). The end is a failure (``failed``), the robot's refusal (``refused``) or fault
        (``fault``), or success: ``scanned`` for a scan task, ``executed`` for the others. The final
        step is None when ``timeout`` (for the whole life) passed first."""
        try:
            doc = json.loads(payload)
            task_id = doc.get("task_id", "*")
            scan = "scan" in (doc.get("waypoints") or {})
        except (ValueError, AttributeError):
            task_id, scan = "*", False
        final = {Stage.FAILED, Stage.REFUSED, Stage.FAULT, Stage.SCANNED} | (set() if scan else {Stage.EXECUTED})
        steps: queue.Queue = queue.Queue()
        sub = self.session.declare_subscriber(self.k.progress(task_id), lambda smp: steps.put(smp.payload.to_bytes()))
        t_end = time.monotonic() + timeout
        try:
            ok, result = self._get(self.k.plan, self.signed_task(payload), timeout)
            if not ok:
                return ok, result, None
            for reply in self.session.get(self.k.progress(task_id), timeout=5.0):   # a task answered from storage
                if reply.ok is not None:
                    steps.put(reply.ok.payload.to_bytes())
            while True:
                left = t_end - time.monotonic()
                if left <= 0:
                    return ok, result, None
                try:
                    raw = steps.get(timeout=min(left, 0.5))
                except queue.Empty:
                    continue
                try:
                    step = PlanProgress.from_wire(raw)
                except PlanError:
                    continue
                if on_step is not None:
                    on_step(plain(step.to_doc()))
                if step.stage in final:
                    return ok, result, plain(step.to_doc())
        finally:
            sub.undeclare()

    def plan(self, payload: bytes, timeout: float = 300.0, on_progress=None) -> tuple[bool, dict]:
        """Send a ScanTask; ``on_progress`` gets each PlanProgress of that task as a plain document, up
        to its ``planned`` step (which the reply may overtake: it is then read from the planner)."""
        sub = None
        seen: list[dict] = []
        lock = threading.Lock()
        task_id = "*"

        def deliver(doc: dict) -> None:
            with lock:
                if doc in seen:
                    return
                seen.append(doc)
            on_progress(doc)

        if on_progress is not None:
            try:
                task_id = json.loads(payload).get("task_id", "*")
            except (ValueError, AttributeError):
                task_id = "*"
            sub = self.session.declare_subscriber(self.k.progress(task_id),
                                                  lambda s: deliver(json.loads(s.payload.to_bytes())))
        try:
            ok, result = self._get(self.k.plan, self.signed_task(payload), timeout)
            if ok and on_progress is not None and task_id != "*" and \
                    not any(d.get("stage") == Stage.PLANNED.value for d in seen):
                # the planner stores the planned step before it replies: its late-joiner answer has it
                for reply in self.session.get(self.k.progress(task_id), timeout=min(timeout, 10.0)):
                    if reply.ok is not None:
                        deliver(json.loads(reply.ok.payload.to_bytes()))
            return ok, result
        finally:
            if sub is not None:
                sub.undeclare()

    def select(self, task_id: str, candidate: int | None = None, policy: str | None = None,
               operator: str | None = None, timeout: float = 60.0) -> tuple[bool, dict]:
        """Select a candidate (or a policy's choice) of a planned task. With an operator's key the
        selection is bound to the task's signed PlanResult, read from the planner first, so it cannot
        be replayed later or choose from another result."""
        if self.signer is not None and operator is None and self.signer.key_id.startswith("operator:"):
            operator = self.signer.key_id.split(":", 1)[1]
        if self.signer is None:
            msg = Selection(task_id, candidate, policy, operator or None)
        else:
            # no result to bind to (not planned, failed, still planning): sent unbound to it, for the
            # planner to answer with the task's state
            ok, result = self.result(task_id, min(timeout, 30.0))
            msg = Selection.bound(task_id, result if ok else None, candidate, policy, operator or None)
        return self._get(self.k.select, msg.to_wire(signer=self.signer), timeout, Selection.NAME)

    def result(self, task_id: str, timeout: float = 10.0) -> tuple[bool, dict]:
        """The task's PlanResult as the planner published it (with ``trust``: signed by it), or the error."""
        refused = None
        for reply in self.session.get(self.k.result(task_id), timeout=timeout,
                                      consolidation=zenoh.ConsolidationMode.NONE):
            if reply.ok is None:
                continue
            try:
                doc = json.loads(reply.ok.payload.to_bytes())
            except ValueError:
                continue
            if not isinstance(doc, dict) or doc.get("task_id") != task_id:
                continue
            err = self._authentic(str(reply.ok.key_expr), doc)
            if err is None:
                return True, doc
            refused = err
        return False, refused or ErrorReply(task_id, "UNKNOWN_TASK", f"the planner holds no result of task "
                                            f"'{task_id}' to select from (is it planned, in this cell?)",
                                            {"field": "task_id", "key": self.k.result(task_id)}).to_doc()

    def pareto(self, task_id: str = "*", timeout: float = 5.0) -> list[dict]:
        """The fronts the planner holds (its late-joiner queryable); with ``trust`` only the signed ones."""
        out = []
        for reply in self.session.get(self.k.pareto(task_id), timeout=timeout,
                                      consolidation=zenoh.ConsolidationMode.NONE):
            if reply.ok is not None:
                front, check = ParetoFront.from_wire_signed(reply.ok.payload.to_bytes(), self.trust, Role.PLANNER)
                if self.trust.enabled and not check.ok:
                    self.refused.append({"key": str(reply.ok.key_expr), **check.to_dict()})
                    continue
                out.append(plain(front.to_doc()))
        return out
