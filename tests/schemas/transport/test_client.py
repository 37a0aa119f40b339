"""The planner client over a real Zenoh pair: a plan's progress ends with its ``planned`` step even
when the reply overtakes that step's sample (here the sample never comes at all: the planner's
late-joiner answer, which stores the step before replying, is where the client reads it)."""
import dataclasses

from scancell.schemas.keys import CellKeys
from scancell.schemas.messages import PlanProgress, Stage
from scancell.schemas.task import parse
from scancell.schemas.transport.client import PlannerClient
from scancell.service.adapters.late_joiners import LateJoiners
from scancell.service.tasks import TaskRegistry, TaskState
from tests.helpers import LoopbackPair, eventually, paper_task, small_joint_result


def test_the_planned_step_reaches_on_progress_though_only_the_reply_came(cell):
    import json

    k = CellKeys(cell.cell_id)
    reg = TaskRegistry()
    result = dataclasses.replace(small_joint_result(cell), task_id="quiet-1")
    rec, _ = reg.admit(parse(paper_task("quiet-1")), "d")
    reg.move(rec, TaskState.PLANNING)
    reg.planned(rec, result)
    reg.note_progress("quiet-1", PlanProgress("quiet-1", 5, Stage.PLANNED, 10.0).to_wire())
    net = LoopbackPair()

    def answer(query):                         # the planner's reply, with no progress sample before it
        try:
            query.reply(k.plan, result.to_wire(check=False))
        finally:
            query.drop()

    plan_q = net.server.declare_queryable(k.plan, answer)
    late = LateJoiners(net.server, k, reg, None)
    try:
        # both queryables are known at the client before it asks (routing is asynchronous)
        eventually(lambda: list(net.client.get(k.progress("quiet-1"), timeout=5.0)) and
                   list(net.client.get(k.plan, payload=b"{}", timeout=5.0)), 60, "the planner's queryables")
        steps: list = []
        ok, doc = PlannerClient(net.client, cell.cell_id).plan(json.dumps(paper_task("quiet-1")).encode(), 30,
                                                               steps.append)
        assert ok and doc["task_id"] == "quiet-1"
        assert [s["stage"] for s in steps] == ["planned"]
    finally:
        late.close()
        plan_q.undeclare()
        net.close()
