"""The console's board (pure: fed the contract's messages) and its Zenoh link against a real planner
on loopback: a console that starts late catches up from the planner's queryables; in a cell with
keys, messages without the planner's signature are left out."""
import json

import numpy as np
import zenoh

from scancell.scanner_sim.assembler import foxglove_cloud
from scancell.schemas.messages import PlanProgress, RobotState, RobotStatus, Stage
from scancell.schemas.signing import SigningKey, TrustStore
from scancell.schemas.transport.client import PlannerClient
from scancell.schemas.transport.session import wait_alive, zenoh_config
from scancell.schemas.wire import now_ns
from scancell.service.adapters.zenoh_service import PlannerService
from scancell.service.console.board import Board, CellLink, cloud_points
from tests.helpers import eventually, free_port, paper_task


def _p(task_id, stage, stamp, **kw):
    return PlanProgress(task_id, stamp, stage, 10.0, **kw)


def test_states_follow_the_life_and_ignore_older_steps():
    b = Board("cell1")
    events = []
    b.subscribe(events.append)
    t0 = now_ns()
    b.on_progress(_p("a", Stage.QUEUED, t0))
    b.on_progress(_p("a", Stage.OPTIMISE, t0 + 2, generation=4, generations=10, best=[12.0, 3.0, 40.0]))
    b.on_progress(_p("a", Stage.WAYPOINTS, t0 + 1))                 # a late-joiner reply, older: ignored
    assert b.get("a").state == "planning" and b.get("a").generation == 4
    b.on_progress(_p("a", Stage.SELECTED, t0 + 4, candidate=2, operator="auto:knee", auto=True, trajectory_id="tr"))
    b.on_progress(_p("a", Stage.PLANNED, t0 + 5))                   # the planner's 'planned' after an auto-selection
    assert b.get("a").state == "selected" and b.get("a").candidate == 2
    b.on_status(RobotStatus(t0 + 6, RobotState.EXECUTING, "tr", 0.25, None))
    assert b.get("a").state == "executing" and b.get("a").progress == 0.25
    b.on_progress(_p("a", Stage.EXECUTED, t0 + 7, trajectory_id="tr"))
    b.on_progress(_p("a", Stage.SCANNED, t0 + 8, trajectory_id="tr", quality={"coverage": 0.9}))
    a = b.get("a").summary()
    assert a["state"] == "done" and a["quality"] == {"coverage": 0.9} and a["progress"] == 1.0
    assert [e["task"]["state"] for e in events if e["type"] == "task"][:2] == ["queued", "planning"]
    assert all("stamp_ns" in e for e in events if e["type"] == "task")
    b.on_progress(_p("f", Stage.FAILED, t0 + 9, code="UNREACHABLE", message="no IK for pass 2"))
    assert b.get("f").summary()["state"] == "failed" and b.get("f").code == "UNREACHABLE"
    snap = b.snapshot()
    assert [t["task_id"] for t in snap["tasks"]] == ["f", "a"]
    json.dumps(snap)


def test_the_board_is_bounded_and_drops_finished_tasks_first():
    b = Board("cell1", max_tasks=3)
    t0 = now_ns()
    b.on_progress(_p("done-1", Stage.SCANNED, t0, quality={"coverage": 1.0}))
    for i in range(3):
        b.on_progress(_p(f"live-{i}", Stage.OPTIMISE, t0 + i + 1))
    assert set(b.tasks) == {"live-0", "live-1", "live-2"}


def test_the_cloud_is_decoded_and_thinned(rng):
    pts = rng.uniform(-1, 1, (50_000, 3))
    b = Board("cell1")
    b.on_progress(_p("c", Stage.SELECTED, now_ns(), candidate=0, trajectory_id="tr"))
    msg = foxglove_cloud(pts, now_ns(), "c", "tr", {"coverage": 0.5, "ply": "/x.ply"})
    assert np.allclose(cloud_points(msg), pts, atol=1e-6)
    b.on_cloud(msg, np.random.default_rng(1))
    t = b.get("c")
    assert len(t.cloud) == 20_000 and t.cloud_points == 50_000 and t.quality["coverage"] == 0.5
    assert t.deviation is None and t.inspection is None and t.summary()["verdict"] is None


def test_an_inspected_cloud_brings_its_deviations_and_the_verdict(rng):
    pts = rng.uniform(-1, 1, (30_000, 3))
    dev = np.where(pts[:, 0] > 0.5, np.nan, pts[:, 2] * 1e-3)      # the deviation follows z; x > 0.5 not inspected
    insp = {"verdict": "fail", "inspected": 0.75, "tolerance_m": 3e-4, "findings": [],
            "groups": [{"name": "top", "verdict": "fail", "inspected": 0.75, "defects": 1, "out_of_tolerance": 0.1,
                        "tolerance_m": 3e-4, "mean_m": None}],
            "defects": [{"kind": "dent", "center_W": [0.1, 0.2, 0.3], "extent_m": [0.01, 0.01],
                         "peak_deviation_m": -5e-4, "face_group": "top", "area_m2": 1e-4, "points": 40}],
            "holes": [{"name": "hole_1", "face_group": "top", "status": "shifted", "center_W": [0.1, 0.1, 0.0],
                       "diameter_m": 0.011, "measured_center_W": [0.1, 0.102, 0.0], "measured_diameter_m": 0.0114,
                       "position_error_m": 0.002}, "not a hole"],
            "registration": {"fitness": 1.0, "rmse_m": 2e-5, "ok": True}}
    b = Board("cell1")
    b.on_progress(_p("c", Stage.SELECTED, now_ns(), candidate=0, trajectory_id="tr"))
    b.on_cloud(foxglove_cloud(pts, now_ns(), "c", "tr", {"coverage": 0.5, "inspection": insp}, dev),
               np.random.default_rng(1))
    t = b.get("c")
    assert len(t.deviation) == len(t.cloud) == 20_000
    inspected = np.isfinite(t.deviation)
    assert np.allclose(t.deviation[inspected], t.cloud[inspected, 2] * 1e-3, atol=1e-6)
    assert np.all(t.cloud[~inspected, 0] > 0.5) and (~inspected).any()
    assert t.summary()["verdict"] == "fail" and t.inspection["defects"][0]["kind"] == "dent"
    assert t.inspection["groups"] == [{"name": "top", "verdict": "fail", "inspected": 0.75, "defects": 1,
                                       "out_of_tolerance": 0.1, "tolerance_m": 3e-4}]
    assert t.inspection["holes"] == [{"name": "hole_1", "face_group": "top", "status": "shifted",
                                      "position_error_m": 0.002, "diameter_m": 0.011, "measured_diameter_m": 0.0114}]


def test_a_late_console_catches_up_and_a_cell_with_keys_drops_unsigned_messages(cell):
    ep = f"tcp/127.0.0.1:{free_port()}"
    server = zenoh.open(zenoh_config(listen=[ep]))
    service = PlannerService(cell, server, start_from="task")
    sessions = [zenoh.open(zenoh_config(connect=[ep])) for _ in range(3)]
    try:
        wait_alive(sessions[0], cell.cell_id, {"planner"}, 60)
        strict = Board(cell.cell_id)             # believes in a planner key this (open) planner does not have
        strict_link = CellLink(strict, sessions[1], TrustStore(SigningKey.generate("planner").public_b64))
        client = PlannerClient(sessions[0], cell.cell_id)
        ok, result = client.plan(json.dumps(paper_task("late-1")).encode(), 120)
        assert ok, result
        ok, ack = client.select("late-1", candidate=1, operator="alice")
        assert ok, ack
        from scancell.robot.link import RobotLink

        arm = RobotLink(server, cell.cell_id, lambda s: None, lambda s: None)   # the robot's role on the wire
        arm.status("executing", "late-1-0", 0.39, None)
        arm.status("done", "late-1-0", 1.0, None)
        board = Board(cell.cell_id)
        link = CellLink(board, sessions[2])      # starts after all of it
        eventually(lambda: (board.snapshot().get("robot") or {}).get("state") == "done", 60,
                   "the robot's status now, not a stale step")
        arm.close()
        t = eventually(lambda: board.get("late-1"), 60, "the caught-up task")
        eventually(lambda: t.result is not None and t.ack is not None, 60, "the result and the ack")
        assert t.state == "selected" and t.candidate == 1 and t.operator == "alice"
        assert t.result.task_id == "late-1" and len(t.result.candidates) == len(result["candidates"])
        assert t.front is not None and t.front["recommended"] == result["recommended"]
        assert "planner" in board.snapshot()["alive"]
        assert eventually(lambda: strict.dropped["unsigned"] >= 3, 60, "unsigned messages counted")
        s = strict.get("late-1")
        assert s is None or (s.front is None and s.result is None and s.ack is None)
        link.close()
        strict_link.close()
    finally:
        service.close(5.0)
        for s_ in sessions:
            s_.close()
        server.close()


def test_faults_refusals_and_failures_are_events_to_acknowledge_and_the_arm_is_thinned():
    from scancell.schemas.messages import JointState

    board = Board("cell1", arm_points=lambda q: np.vstack([np.zeros(3), q[:3]]))
    got = []
    board.subscribe(got.append)
    board.on_status(RobotStatus(now_ns(), RobotState.EXECUTING, "tr-1", 0.2, None))
    fault = RobotStatus(now_ns(), RobotState.FAULT, "tr-1", 0.2, {"check": "controller", "message": "e-stop"})
    board.on_status(fault)
    board.on_status(fault)                                         # the same fault again: one event
    board.on_progress(PlanProgress("t-f", now_ns(), Stage.FAILED, 10.0, code="NO_PATH", message="no way round"))
    board.on_link(True, 1)
    board.on_link(False, 0)
    events = [e["event"] for e in got if e["type"] == "event"]
    assert [e["severity"] for e in events] == ["fault", "warning", "fault"]
    assert "robot fault on trajectory tr-1: controller e-stop" in events[0]["text"]
    assert events[1]["text"] == "t-f: planning failed: NO_PATH no way round" and events[1]["task_id"] == "t-f"
    assert "lost its link" in events[2]["text"]
    assert board.ack_event(events[0]["id"], "alice").acked_by == "alice"
    assert board.ack_event(events[0]["id"], "bob").acked_by == "alice"      # the first acknowledgement stands
    assert board.ack_event(12345, "alice") is None
    assert [e["acked_by"] for e in board.snapshot()["events"]] == ["alice", None, None]
    q = [0.1, 0.2, 0.3, 0.0, 0.0, 0.0]
    for i in range(5):                                             # within 1 / ARM_RATE_HZ: shown once
        board.on_joint_state(JointState(now_ns(), ["j"] * 6, q, [0.0] * 6, [0.0] * 6, "tr-1", 0.01 * i))
    arms = [e["arm"] for e in got if e["type"] == "arm"]
    assert len(arms) == 1 and arms[0]["points_W"] == [[0.0, 0.0, 0.0], [0.1, 0.2, 0.3]] and arms[0]["t"] == 0.0
    assert board.snapshot()["arm"]["trajectory_id"] == "tr-1"
    assert Board("cell1").on_joint_state(JointState(now_ns(), ["j"] * 6, q, q, q)) is None   # no arm_points: nothing
