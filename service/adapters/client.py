"""A cell controller's or operator's side of the contract: plan, select, read fronts."""
from __future__ import annotations

import json

import zenoh

from scancell.service.contract.keys import CellKeys
from scancell.service.contract.messages import ErrorReply, ParetoFront, Selection
from scancell.service.contract.wire import plain


class PlannerClient:
    """Requests to one cell's planner. Replies come back as plain documents (``(ok, doc)``) so a
    caller can print them; the typed messages parse them (``PlanResult.from_doc``)."""

    def __init__(self, session: zenoh.Session, cell_id: str = "cell1"):
        self.session, self.k = session, CellKeys(cell_id)

    def _get(self, key: str, payload: bytes, timeout: float) -> tuple[bool, dict]:
        """(True, reply) or (False, ErrorReply document); Zenoh's own error replies (a query timeout) and
        silence become TIMEOUT with how to proceed."""
        for reply in self.session.get(key, payload=payload, timeout=timeout):
            if reply.ok is not None:
                return True, json.loads(reply.ok.payload.to_bytes())
            text = reply.err.payload.to_bytes()
            try:
                doc = json.loads(text)
            except ValueError:
                doc = None
            if isinstance(doc, dict) and "code" in doc:
                return False, doc
            return False, ErrorReply(None, "TIMEOUT", f"no answer from {key} within {timeout:g} s "
                                     f"({text[:200].decode(errors='replace')!r}); the planner may still be working: "
                                     "watch its progress or allow a longer --timeout", {"key": key}).to_doc()
        return False, ErrorReply(None, "TIMEOUT", f"no reply from {key} within {timeout:g} s; is `scancell serve` "
                                 "running and reachable?", {"key": key}).to_doc()

    def plan(self, payload: bytes, timeout: float = 300.0, on_progress=None) -> tuple[bool, dict]:
        """Send a ScanTask; ``on_progress`` gets each PlanProgress of that task as a plain document."""
        sub = None
        if on_progress is not None:
            try:
                task_id = json.loads(payload).get("task_id", "*")
            except (ValueError, AttributeError):
                task_id = "*"
            sub = self.session.declare_subscriber(self.k.progress(task_id),
                                                  lambda s: on_progress(json.loads(s.payload.to_bytes())))
        try:
            return self._get(self.k.plan, payload, timeout)
        finally:
            if sub is not None:
                sub.undeclare()

    def select(self, task_id: str, candidate: int | None = None, policy: str | None = None,
               operator: str | None = None, timeout: float = 60.0) -> tuple[bool, dict]:
        msg = Selection(task_id, candidate, policy, operator or None)
        return self._get(self.k.select, msg.to_wire(), timeout)

    def pareto(self, task_id: str = "*", timeout: float = 5.0) -> list[dict]:
        """The fronts the planner holds (its late-joiner queryable)."""
        out = []
        for reply in self.session.get(self.k.pareto(task_id), timeout=timeout):
            if reply.ok is not None:
                out.append(plain(ParetoFront.from_wire(reply.ok.payload.to_bytes()).to_doc()))
        return out
