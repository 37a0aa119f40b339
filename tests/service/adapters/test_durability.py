"""Durable task state through real processes: kill -9 of the planner after a selection, restart on the
same state file, resend the task and the selection: the stored answer comes back, no second execution."""
import json
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import zenoh

from scancell.schemas.transport.client import PlannerClient
from scancell.schemas.transport.session import wait_alive, wait_subscribed, zenoh_config
from tests.helpers import eventually, free_port, paper_task, wait_port

EXE = str(Path(sys.executable).parent / "scancell")


def _serve(ep: str, state: Path) -> subprocess.Popen:
    return subprocess.Popen([EXE, "serve", "--listen", ep, "--state", str(state), "--start-from", "task"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)


def _session(ep: str, trajs: list):
    s = zenoh.open(zenoh_config(connect=[ep]))
    wait_alive(s, "cell1", {"planner"}, 60)
    s.declare_subscriber("scancell/cell1/robot/trajectory", lambda x: trajs.append(json.loads(x.payload.to_bytes())))
    return s


@pytest.mark.slow
def test_kill_9_after_a_selection_then_restart_executes_nothing_twice(tmp_path):
    port = free_port()
    ep, state = f"tcp/127.0.0.1:{port}", tmp_path / "state.sqlite3"
    task = json.dumps(paper_task("durable-1")).encode()
    trajs: list = []
    proc = _serve(ep, state)
    try:
        wait_port(port, 60)
        s = _session(ep, trajs)
        wait_subscribed(s, "scancell/cell1/robot/trajectory")
        ok, first = PlannerClient(s).plan(task, 120)
        assert ok, first
        ok, ack = PlannerClient(s).select("durable-1", candidate=0, operator="ann")
        assert ok, ack
        eventually(lambda: trajs, 60, "the trajectory")
        proc.send_signal(signal.SIGKILL)
        proc.wait(60)
        s.close()

        proc = _serve(ep, state)
        wait_port(port, 60)
        s = _session(ep, trajs)
        ok, again = PlannerClient(s).plan(task, 120)
        assert ok and again == first                                  # the stored answer, not a new plan
        ok, err = PlannerClient(s).select("durable-1", policy="knee", operator="bob")
        assert not ok and err["code"] == "ALREADY_SELECTED", err
        assert "candidate 0 by ann" in err["message"] and err["details"]["trajectory_id"] == ack["trajectory_id"]
        other = json.dumps(paper_task("durable-1", optimizer={"population": 16, "generations": 3})).encode()
        ok, err = PlannerClient(s).plan(other, 60)
        assert not ok and "already used" in err["message"]
        s.close()
        assert len(trajs) == 1 and trajs[0]["trajectory_id"] == ack["trajectory_id"]
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            proc.wait(120)
