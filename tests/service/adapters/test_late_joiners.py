"""The planner's answers to late joiners, alone over a real Zenoh pair: each kind of query is
answered from the registry for the tasks that have that answer, newest first, bounded, and nothing
once closed."""
import dataclasses
import json

import zenoh

from scancell.schemas.keys import CellKeys
from scancell.schemas.messages import PlanProgress, SelectionAck, Stage
from scancell.schemas.task import parse
from scancell.service.adapters import late_joiners
from scancell.service.adapters.late_joiners import LateJoiners
from scancell.service.tasks import TaskRegistry, TaskState
from tests.helpers import LoopbackPair, eventually, paper_task, small_joint_result


def _registry(cell):
    """t1 planned with progress, t2 planned and selected, t3 only received."""
    reg = TaskRegistry()
    result = small_joint_result(cell)
    for tid in ("t1", "t2", "t3"):
        rec, _ = reg.admit(parse(paper_task(tid)), tid)
        if tid == "t3":
            continue
        reg.move(rec, TaskState.PLANNING)
        reg.planned(rec, dataclasses.replace(result, task_id=tid))
    reg.note_progress("t1", PlanProgress("t1", 1, Stage.PLANNED, 12.0).to_wire())
    t2 = reg.find("t2")
    reg.reserve(t2)
    reg.selected(t2, SelectionAck("t2", 1, "t2-1-x", "ann"))
    return reg


def _ask(session, key: str) -> list[tuple[str, dict]]:
    return [(str(r.ok.key_expr), json.loads(r.ok.payload.to_bytes()))
            for r in session.get(key, timeout=10.0, consolidation=zenoh.ConsolidationMode.NONE) if r.ok is not None]


def test_each_query_is_answered_for_the_tasks_that_have_its_answer(cell, monkeypatch):
    k = CellKeys(cell.cell_id)
    net = LoopbackPair()
    lj = LateJoiners(net.server, k, _registry(cell), None)
    try:
        # the queryables' declarations reach the client first (routing is asynchronous)
        results = eventually(lambda: len(r := _ask(net.client, k.result("*"))) == 2 and r, 60,
                             "both results from the late-joiner queryable")
        assert [key for key, _ in results] == [k.result("t2"), k.result("t1")]         # newest first, not t3
        assert {d["task_id"] for _, d in results} == {"t1", "t2"}
        fronts = _ask(net.client, k.pareto("t1"))
        assert len(fronts) == 1 and fronts[0][1]["task_id"] == "t1" and fronts[0][1]["candidates"]
        assert [d["task_id"] for _, d in _ask(net.client, k.selection("*"))] == ["t2"]
        progress = _ask(net.client, k.progress("*"))
        assert [(d["task_id"], d["stage"]) for _, d in progress] == [("t1", "planned")]
        monkeypatch.setattr(late_joiners, "MAX_REPLIES", 1)
        assert [key for key, _ in _ask(net.client, k.result("*"))] == [k.result("t2")]
    finally:
        lj.close()
    try:
        assert _ask(net.client, k.result("*")) == []
    finally:
        net.close()
