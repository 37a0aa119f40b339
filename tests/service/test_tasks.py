"""The task registry's state machine: every allowed transition, every refused one, and the answers a
client gets for a task id in each state."""
import numpy as np
import pytest

from scancell.schemas.errors import ErrorCode, PlanError
from scancell.schemas.messages import ErrorReply, SelectionAck
from scancell.schemas.task import parse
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
    reg = TaskRegistry(select_wait_s=0.05)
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
    reg.release(rec)                                      # acknowledged: a release no longer undoes it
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


def test_a_selection_racing_one_in_flight_gets_the_real_one():
    """An operator's selection arriving while the auto-selection is being verified waits for it and is
    told who selected what, never "selected by None"."""
    import threading

    reg = TaskRegistry(select_wait_s=10.0)
    rec, _ = reg.admit(task(), "d")
    reg.move(rec, TaskState.PLANNING)
    reg.planned(rec, FakeResult())
    reg.reserve(rec)                                      # the auto-selection, in flight
    got = {}

    def racer():
        try:
            reg.reserve(rec)
        except PlanError as exc:
            got["exc"] = exc

    th = threading.Thread(target=racer)
    th.start()
    th.join(0.2)
    assert th.is_alive()                                  # it waits for the selection in flight
    reg.selected(rec, SelectionAck("t1", 3, "t1-3-z", "auto:knee"))
    th.join(5)
    assert "candidate 3 by auto:knee" in got["exc"].message and got["exc"].details["trajectory_id"] == "t1-3-z"


def test_state_survives_a_restart_through_the_store(tmp_path):
    from scancell.cell import model
    from scancell.service.adapters.task_store import TaskStore
    from tests.helpers import small_joint_result

    cell = model.load()
    result = small_joint_result(cell)
    store = TaskStore(tmp_path / "state.sqlite3")
    reg = TaskRegistry(store=store)
    a, _ = reg.admit(task("done-1"), "da")
    reg.move(a, TaskState.PLANNING)
    reg.planned(a, result)
    reg.reserve(a)
    reg.selected(a, SelectionAck("done-1", 2, "done-1-2-q", "ann"))
    b, _ = reg.admit(task("busy-1"), "db")
    reg.move(b, TaskState.PLANNING)                       # the planner dies while planning this one
    c, _ = reg.admit(task("failed-1"), "dc")
    reg.move(c, TaskState.PLANNING)
    reg.failed(c, ErrorReply("failed-1", "NO_PATH", "no path", {"transition": "x"}))
    store.close()

    reg2 = TaskRegistry(store=TaskStore(tmp_path / "state.sqlite3"))
    back, new = reg2.admit(task("done-1"), "da")
    assert not new and back.state is TaskState.SELECTED and back.selection.trajectory_id == "done-1-2-q"
    assert back.result.to_wire() == result.to_wire()
    with pytest.raises(PlanError, match="candidate 2 by ann"):
        reg2.reserve(back)
    again, new = reg2.admit(task("busy-1"), "db")         # interrupted while planning: it may be sent again
    assert new and again.state is TaskState.RECEIVED
    failed, new = reg2.admit(task("failed-1"), "dc")
    assert not new and failed.error.code == "NO_PATH"
    with pytest.raises(PlanError, match="different task"):
        reg2.admit(task("done-1"), "other digest")


@pytest.fixture(scope="module")
def small_result(cell):
    from tests.helpers import small_joint_result

    return small_joint_result(cell)


def test_random_event_sequences_never_reach_an_illegal_state_and_every_end_is_stored(tmp_path, small_result):
    """Seeded random sequences of everything that happens to a task (planning ends or fails, a
    selection reserves, is released, acknowledged or withdrawn, the robot executes, finishes or
    faults, the planner restarts on its store): every state reached is one the machine allows from
    the one before, a refused event changes nothing, and the store always holds the record's state,
    so a terminal state survives a restart."""
    from scancell.service.adapters.task_store import TaskStore

    rng = np.random.default_rng(20261222)
    events = ("plan", "fail", "planned", "reserve", "release", "ack", "withdraw", "executing", "done", "fault",
              "restart")
    for run in range(60):
        store = TaskStore(tmp_path / f"s{run}.sqlite3")
        reg = TaskRegistry(store=store, select_wait_s=0.0)
        rec, _ = reg.admit(task(f"r{run}"), "d")
        tid = f"r{run}-0-x"
        for event in rng.choice(events, size=int(rng.integers(3, 25))):
            before = rec.state
            try:
                if event == "plan":
                    reg.move(rec, TaskState.PLANNING)
                elif event == "fail":
                    reg.failed(rec, ErrorReply(rec.task_id, "INFEASIBLE", "x", {}))
                elif event == "planned":
                    reg.planned(rec, small_result)
                elif event == "reserve":
                    reg.reserve(rec)
                elif event == "release":
                    reg.release(rec)
                elif event == "ack":
                    if rec.state is not TaskState.SELECTED:
                        raise PlanError(ErrorCode.INVALID_REQUEST, "no reservation")
                    reg.selected(rec, SelectionAck(rec.task_id, 0, tid, "ann"))
                elif event == "withdraw":
                    reg.withdraw(rec)
                elif event in ("executing", "done", "fault"):
                    reg.robot(tid, event, {"check": "x"} if event == "fault" else None)
                elif event == "restart":
                    if rec.state in (TaskState.RECEIVED, TaskState.PLANNING):
                        continue                     # a task being planned is forgotten on restart (by design)
                    reg = TaskRegistry(store=store, select_wait_s=0.0)
                    rec = reg.find(rec.task_id)
            except PlanError:
                assert rec.state is before, (run, event)        # a refused event changes nothing
            after = rec.state
            assert after is before or after in NEXT[before], (run, event, before, after)
            assert store.get(rec.task_id).state == after.value, (run, event)
        if rec.state in (TaskState.DONE, TaskState.FAILED):
            again = TaskRegistry(store=store).find(rec.task_id)
            assert again is not None and again.state is rec.state
        store.close()
