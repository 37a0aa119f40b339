"""Plans reused by content address: the key holds everything a plan depends on and nothing else, a
stored plan answers a new task only after it verifies again, and through the planner service the
same part again is answered from the store, across a restart, while a changed cell never is."""
import dataclasses
import json

import numpy as np
import pytest

from scancell.cell import model as cell_model
from scancell.cell.config import DEFAULT_CELL
from scancell.schemas.task import parse
from scancell.service.planning.plan import plan, resolve_limits, task_cell
from scancell.service.planning.reuse import plan_key, reuse
from tests.helpers import paper_task


def _moved_table(folder):
    """The default cell with its table 1 mm off (a changed cell that a stored plan would still pass)."""
    text = DEFAULT_CELL.read_text()
    assert "center_xy: [0.35, 0.2]" in text
    f = folder / "moved.yaml"
    f.write_text(text.replace("center_xy: [0.35, 0.2]", "center_xy: [0.351, 0.2]"))
    return f


def _key(cell, doc):
    task = parse(doc)
    c = task_cell(task, cell)
    return plan_key(task, c, resolve_limits(task, c))


def test_the_key_changes_with_what_changes_the_plan_and_only_with_that(cell, tmp_path):
    base = paper_task("k-1", start_joints=[0.0, -1.0, 1.2, -1.7, -1.5708, 0.0])
    k = _key(cell, base)
    same = {**base, "task_id": "k-2", "operator": "bob", "deadline_s": 30.0}
    assert _key(cell, same) == k                                   # who, when and under which id: not the plan
    assert _key(cell, {**base, "selection": {"mode": "auto", "policy": "knee"}}) == k   # the knee either way
    changed = [{**base, "selection": {"mode": "auto", "policy": "min_time"}},           # another recommendation
               {**base, "start_joints": [0.0, -1.0, 1.2, -1.7, -1.5708, 0.001]},     # another start
               {**base, "optimizer": {"population": 16, "generations": 8, "seed": 6}},
               {**base, "limits": {"velocity_rad_s": [1.0] * 6}},
               {**base, "workpiece": {"name": "plate", "scale": 1.001}}]               # another mesh
    keys = {_key(cell, d) for d in changed}
    assert k not in keys and len(keys) == len(changed)
    moved = cell_model.load(_moved_table(tmp_path))
    assert _key(moved, base) != k                                  # the table moved by 1 mm


def test_a_stored_plan_answers_only_after_it_verifies_again(cell):
    first = plan(paper_task("r-1"), cell)
    task = parse(paper_task("r-2"))
    again = reuse(first, task, cell, resolve_limits(task, cell))
    assert again is not None and again.task_id == "r-2" and again.reused_from == "r-1"
    assert again.verification.ok and again.verification.candidate == again.recommended
    assert np.array_equal(again.F, first.F) and "reuse_verify" in again.timings_ms
    # a plan that does not verify under these limits is never answered
    slow = dataclasses.replace(resolve_limits(task, cell), velocity_rad_s=np.full(6, 0.05))
    assert reuse(first, task, cell, slow) is None
    # nor one from another start
    moved = parse(paper_task("r-3", start_joints=(np.asarray(first.via_points[0]) + 0.01).tolist()))
    assert reuse(first, moved, cell, resolve_limits(moved, cell)) is None


@pytest.mark.slow
def test_the_service_answers_the_same_part_again_from_its_store_across_a_restart(cell, tmp_path):
    import zenoh

    from scancell.schemas.transport.client import PlannerClient
    from scancell.schemas.transport.session import wait_alive, zenoh_config
    from scancell.service.adapters.task_store import TaskStore
    from scancell.service.adapters.zenoh_service import PlannerService
    from tests.helpers import free_port

    ep = f"tcp/127.0.0.1:{free_port()}"
    a = zenoh.open(zenoh_config(listen=[ep]))
    client = PlannerClient(zenoh.open(zenoh_config(connect=[ep])), "cell1")
    state = tmp_path / "state.sqlite3"
    try:
        answers = {}
        for life, task_id in enumerate(("part-1", "part-2", "part-3")):
            service = PlannerService(cell, a, store=TaskStore(state), start_from="task")
            try:
                wait_alive(client.session, "cell1", {"planner"}, 60)
                ok, answers[task_id] = client.plan(json.dumps(paper_task(task_id)).encode(), 180)
                assert ok, answers[task_id]
                assert service.counts["reused"] == (0 if life == 0 else 1)
            finally:
                service.close(1.0)
                service.store.close()
        assert "reused_from" not in answers["part-1"]
        assert answers["part-2"]["reused_from"] == "part-1" == answers["part-3"]["reused_from"]
        assert answers["part-2"]["candidates"] == answers["part-1"]["candidates"]
        # the same store under a changed cell (the table 1 mm off): planned afresh, never the stale plan
        service = PlannerService(cell_model.load(_moved_table(tmp_path)), a, store=TaskStore(state), start_from="task")
        try:
            wait_alive(client.session, "cell1", {"planner"}, 60)
            ok, moved = client.plan(json.dumps(paper_task("part-4")).encode(), 180)
            assert ok and "reused_from" not in moved and service.counts["reused"] == 0
            assert service.store.plan_count() == 2
        finally:
            service.close(1.0)
            service.store.close()
    finally:
        client.session.close()
        a.close()
