"""What a screen that starts late asks the planner for: the latest front, progress, result and
selection of each task whose key its query matches, answered from the task registry (and the store
behind it), newest first, at most ``MAX_REPLIES`` tasks per query."""
from __future__ import annotations

from collections.abc import Callable

import zenoh

from scancell.schemas.keys import CellKeys
from scancell.schemas.messages import ParetoFront
from scancell.schemas.signing import SigningKey
from scancell.schemas.transport.session import encoding_for, undeclare
from scancell.service.tasks import TaskRecord, TaskRegistry

MAX_REPLIES = 64       # a late joiner's query is answered with at most this many tasks (the newest)


class LateJoiners:
    """The planner's queryables for late joiners on ``session``: fronts, progress, results and
    selections of the tasks in ``tasks``, signed by ``signer`` where the message carries a signature."""

    def __init__(self, session: zenoh.Session, keys: CellKeys, tasks: TaskRegistry, signer: SigningKey | None):
        self.k, self.tasks, self.signer = keys, tasks, signer
        self._queryables = (
            session.declare_queryable(keys.pareto_all, self._on_pareto),
            session.declare_queryable(keys.progress(), self._on_progress),
            session.declare_queryable(keys.result(), self._on_result),
            session.declare_queryable(keys.selection(), self._on_selection),
        )

    def _answer(self, query, key_of: Callable[[str], str], wire_of: Callable[[TaskRecord], bytes | None]) -> None:
        """Reply ``wire_of(record)`` for each task whose ``key_of(task_id)`` the query matches (the
        newest MAX_REPLIES that have one)."""
        try:
            sel = zenoh.KeyExpr(str(query.key_expr))
            sent = 0
            for r in reversed([r for r in self.tasks.records() if zenoh.KeyExpr(key_of(r.task_id)).intersects(sel)]):
                wire = wire_of(r)
                if wire is None:
                    continue
                query.reply(key_of(r.task_id), wire, encoding=encoding_for(key_of(r.task_id)))
                sent += 1
                if sent >= MAX_REPLIES:
                    break
        finally:
            query.drop()

    def _on_pareto(self, query) -> None:
        self._answer(query, self.k.pareto, lambda r: None if r.result is None else
                     ParetoFront.of(r.result, r.task.selection.mode).to_wire(signer=self.signer))

    def _on_progress(self, query) -> None:
        """The latest step of each task's life."""
        self._answer(query, self.k.progress, lambda r: r.progress)

    def _on_result(self, query) -> None:
        """The PlanResult of each planned task (operator screens preview candidates; a selecting client
        binds its selection to it). One task asked by name is found in the store too."""
        tail = str(query.key_expr)[len(self.k.result("")):]
        if tail and "*" not in tail and "$" not in tail:
            self.tasks.find(tail)                    # restored into memory if the store has it
        self._answer(query, self.k.result,
                     lambda r: None if r.result is None else r.result.to_wire(check=False, signer=self.signer))

    def _on_selection(self, query) -> None:
        """The SelectionAck of each selected task (who selected what)."""
        self._answer(query, self.k.selection,
                     lambda r: None if r.selection is None else r.selection.to_wire(signer=self.signer))

    def close(self) -> None:
        undeclare(*self._queryables)
