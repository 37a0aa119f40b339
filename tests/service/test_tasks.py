"""The task registry's state machine: every allowed transition, every refused one, and the answers a
client gets for a task id in each state."""
import numpy as np
import pytest

from scancell.service.contract.errors import ErrorCode, PlanError
from scancell.service.contract.messages import ErrorReply, SelectionAck
from scancell.service.contract.task import parse
from scancell.service.tasks import NEXT, TaskRegistry, TaskState
from tests.helpers import paper_task


def task(task_id="t1"):
    return parse(paper_task(task_id))


class FakeResult:
    """Stands in for a PlanResult: the registry only stores it."""


def test_the_happy_path_and_its_history():
    reg = TaskRegistry()
    rec, new = reg.admit(task(), "d1")
    assert new and rec.state is TaskState.RECEIVED
    reg.move(rec, TaskState.PLANNING)
    reg.planned(rec, FakeResult())
    assert reg.reserve(rec) is rec.result and rec.state is TaskState.SELECTED
    reg.selected(rec, SelectionAck("t1", 2, "t1-2-x", "ann"))
    assert reg.robot("t1-2-x", "executing", None) is rec and rec.state is TaskState.EXECUTING
    reg.robot("t1-2-x", "executing", None)
    assert reg.robot("t1-2-x", "done", None).state is TaskState.DONE
    assert [s for s, _ in rec.history] == [TaskState.RECEIVED, TaskState.PLANNING, TaskState.FRONT_READY,
                                           TaskState.SELECTED, TaskState.EXECUTING, TaskState.DONE]
    stamps = [t for _, t in rec.history]
    assert stamps == sorted(stamps)


@pytest.mark.parametrize("state", list(TaskState))
def test_only_the_machine_s_transitions_are_allowed(state):
    for target in TaskState:
        reg = TaskRegistry()
        rec, _ = reg.admit(task(), "d")
        rec.state = state
        if target in NEXT[state]:
            reg.move(rec, target)
            assert rec.state is target
        else:
            with pytest.raises(PlanError) as exc:
                reg.move(rec, target)
            assert exc.value.code is ErrorCode.INTERNAL and rec.state is state


def test_a_task_is_selected_once_and_a_failed_send_frees_it():
    reg = TaskRegistry()
    rec, _ = reg.admit(task(), "d")
    reg.move(rec, TaskState.PLANNING)
    with pytest.raises(PlanError, match="still being planned"):
        reg.reserve(rec)
    reg.planned(rec, FakeResult())
    reg.reserve(rec)
    with pytest.raises(PlanError, match="being selected"):
        reg.reserve(rec)
    reg.release(rec)                                      # the trajectory could not be sent
    assert rec.state is TaskState.FRONT_READY
    reg.reserve(rec)
    reg.selected(rec, SelectionAck("t1", 1, "t1-1-y", "bob"))
    reg.release(rec)                                      # sent: a release no longer undoes it
    with pytest.raises(PlanError) as exc:
        reg.reserve(rec)
    assert "candidate 1 by bob" in exc.value.message and exc.value.details["trajectory_id"] == "t1-1-y"


def test_duplicates_and_reused_ids():
    reg = TaskRegistry()
    rec, _ = reg.admit(task(), "d")
    with pytest.raises(PlanError, match="already being planned"):
        reg.admit(task(), "d")
    with pytest.raises(PlanError, match="different task"):
        reg.admit(task(), "other")
    reg.move(rec, TaskState.PLANNING)
    reg.failed(rec, ErrorReply("t1", "NO_PATH", "no path", {}))
    again, new = reg.admit(task(), "d")
    assert again is rec and not new
    with pytest.raises(PlanError, match="failed to plan"):
        reg.reserve(rec)
    with pytest.raises(PlanError) as exc:
        reg.get("nope")
    assert exc.value.code is ErrorCode.UNKNOWN_TASK


def test_a_robot_fault_fails_the_task_with_its_reason_and_unknown_trajectories_are_ignored():
    reg = TaskRegistry()
    rec, _ = reg.admit(task(), "d")
    reg.move(rec, TaskState.PLANNING)
    reg.planned(rec, FakeResult())
    reg.reserve(rec)
    reg.selected(rec, SelectionAck("t1", 0, "tr", None))
    assert reg.robot("someone-else", "fault", {"check": "x"}) is None
    reg.robot("tr", "fault", {"check": "velocity"})
    assert rec.state is TaskState.FAILED and rec.robot_reason == {"check": "velocity"}
    reg.robot("tr", "done", None)                         # nothing after a terminal state
    assert rec.state is TaskState.FAILED


def test_finished_tasks_are_evicted_oldest_first_and_active_ones_never():
    reg = TaskRegistry(max_tasks=3)
    recs = [reg.admit(task(f"t{i}"), "d")[0] for i in range(3)]
    for r in recs[:2]:
        reg.move(r, TaskState.PLANNING)
    reg.move(recs[0], TaskState.FAILED)
    reg.admit(task("t3"), "d")
    assert reg.find("t0") is None and reg.find("t1") is not None
    assert len(reg) == 3 and np.all([reg.find(f"t{i}") is not None for i in (1, 2, 3)])
