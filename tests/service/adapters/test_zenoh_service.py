"""The planning service on real Zenoh sessions over loopback (multicast scouting off, explicit
tcp/127.0.0.1 endpoints, a fresh port per service)."""
import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from scancell.cell.motion.trajectory import Trajectory
from scancell.cell.motion.verify import verify
from scancell.schemas.task import validate_message
from scancell.schemas.transport.client import PlannerClient
from scancell.schemas.transport.session import wait_alive, wait_subscribed, zenoh_config
from scancell.service.adapters.zenoh_service import PlannerService
from tests.helpers import eventually, free_port

EXAMPLES = Path(__file__).resolve().parents[3] / "examples"
SMALL = {"population": 14, "generations": 8, "seed": 5}




def paper_task(task_id: str, **extra) -> dict:
    t = json.loads((EXAMPLES / "paper_joints.json").read_text())
    t.update(task_id=task_id, optimizer=SMALL, selection={"mode": "operator"})
    t.update(extra)
    return t


class Net:
    def __init__(self, cell, workers=2, queue=1):
        port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{port}"
        self.server = zenoh.open(zenoh_config(listen=[self.endpoint]))
        self.service = PlannerService(cell, self.server, workers=workers, queue=queue, start_from="task")  # no arm here
        self.client_session = zenoh.open(zenoh_config(connect=[self.endpoint]))
        self.client = PlannerClient(self.client_session)
        wait_alive(self.client_session, cell.cell_id, {"planner"}, 60)

    def close(self):
        self.service.close(5.0)
        self.client_session.close()
        self.server.close()


@pytest.fixture(scope="module")
def net(cell):
    n = Net(cell)
    yield n
    n.close()


def test_paper_task_result_front_late_joiner_and_selection(cell, net):
    fronts, trajs, progress = [], [], []
    s = net.client_session
    sub_f = s.declare_subscriber("scancell/cell1/pareto/**", lambda x: fronts.append(json.loads(x.payload.to_bytes())))
    sub_t = s.declare_subscriber("scancell/cell1/robot/trajectory",
                                 lambda x: trajs.append(json.loads(x.payload.to_bytes())))
    wait_subscribed(net.server, "scancell/cell1/pareto/paper-1")
    wait_subscribed(net.server, "scancell/cell1/robot/trajectory")
    ok, result = net.client.plan(json.dumps(paper_task("paper-1")).encode(), 120, progress.append)
    assert ok, result
    validate_message(result, "plan_result")
    assert len(result["via_points"]) == 13 and result["candidates"]
    for p in progress:
        validate_message(p, "plan_progress")
    assert progress and progress[-1]["stage"] == "planned"
    eventually(lambda: fronts, 60, "the front")
    assert [f["task_id"] for f in fronts] == ["paper-1"]
    validate_message(fronts[0], "pareto_front")
    # an operator screen that starts now still gets the front
    late = zenoh.open(zenoh_config(connect=[net.endpoint]))
    try:
        wait_alive(late, "cell1", {"planner"}, 60)
        got = PlannerClient(late).pareto("paper-1")
        assert len(got) == 1 and got[0]["candidates"] == fronts[0]["candidates"]
    finally:
        late.close()
    ok, ack = net.client.select("paper-1", candidate=0, operator="alice")
    assert ok, ack
    validate_message(ack, "selection_ack")
    eventually(lambda: trajs, 60, "the trajectory")
    assert len(trajs) == 1 and trajs[0]["trajectory_id"] == ack["trajectory_id"]
    validate_message(trajs[0], "joint_trajectory")
    traj = Trajectory.from_message(trajs[0])
    assert verify(traj, cell.limits_paper, cell, certify_collision=True).ok
    assert np.allclose(traj.evaluate([0.0])[0], result["via_points"][0]["q"], atol=1e-9)
    # the streaming samples agree with the spline
    smp = trajs[0]["samples"][len(trajs[0]["samples"]) // 2]
    assert np.allclose(traj.evaluate([smp["t"]])[0], smp["q"], atol=1e-12)
    sub_f.undeclare()
    sub_t.undeclare()


def test_scan_task_over_zenoh(net):
    t = json.loads((EXAMPLES / "scan_door_panel.json").read_text())
    t.update(task_id="scan-z", optimizer=SMALL, selection={"mode": "operator"})
    ok, result = net.client.plan(json.dumps(t).encode(), 180)
    assert ok, result
    validate_message(result, "plan_result")
    assert result["scan"]["coverage"] >= 0.75 and result["scan"]["pass_count"] >= 4


HOSTILE = [
    ("not json", b"this is not json", "INVALID_REQUEST"),
    ("empty", b"", "INVALID_REQUEST"),
    ("array", b"[1, 2, 3]", "INVALID_REQUEST"),
    ("binary", bytes(range(256)), "INVALID_REQUEST"),
    ("deep", b"[" * 200000 + b"]" * 200000, "INVALID_REQUEST"),
    ("missing task_id", json.dumps({"waypoints": {"joints": [[0] * 6, [0] * 6]}}).encode(), "INVALID_REQUEST"),
    ("missing waypoints", json.dumps({"task_id": "h1"}).encode(), "INVALID_REQUEST"),
    ("unknown field", json.dumps({"task_id": "h2", "waypoints": {"joints": [[0] * 6] * 2}, "rush": True}).encode(),
     "INVALID_REQUEST"),
    ("two waypoint forms", json.dumps({"task_id": "h3", "waypoints": {"joints": [[0] * 6] * 2, "scan": {}}}).encode(),
     "INVALID_REQUEST"),
    ("NaN", b'{"task_id": "h4", "waypoints": {"joints": [[NaN, 0, 0, 0, 0, 0], [0, 0, 0, 0, 0, 0]]}}',
     "INVALID_REQUEST"),
    ("Infinity", b'{"task_id": "h5", "waypoints": {"joints": [[0, 0, 0, 0, 0, 0], [0, Infinity, 0, 0, 0, 0]]}}',
     "INVALID_REQUEST"),
    ("huge number", b'{"task_id": "h6", "waypoints": {"joints": [[0, 0, 0, 0, 0, 0], [0, 1e400, 0, 0, 0, 0]]}}',
     "INVALID_REQUEST"),
    ("wrong vector length", json.dumps({"task_id": "h7", "waypoints": {"joints": [[0] * 5, [0] * 6]}}).encode(),
     "INVALID_REQUEST"),
    ("string numbers", json.dumps({"task_id": "h8", "waypoints": {"joints": [["0"] * 6, [0] * 6]}}).encode(),
     "INVALID_REQUEST"),
    ("too many via-points", json.dumps({"task_id": "h9", "waypoints": {"joints": [[0] * 6] * 1000}}).encode(),
     "INVALID_REQUEST"),
    ("a million via-points",
     b'{"task_id": "h10", "waypoints": {"joints": [' + b",".join([b"[0,0,0,0,0,0]"] * 1000000) + b"]}}", "INVALID_REQUEST"),
    ("10 MB payload", b'{"task_id": "h11", "pad": "' + b"x" * (10 << 20) + b'"}', "INVALID_REQUEST"),
    ("bad task_id", json.dumps({"task_id": "a/b c", "waypoints": {"joints": [[0] * 6] * 2}}).encode(),
     "INVALID_REQUEST"),
    ("long task_id", json.dumps({"task_id": "x" * 65, "waypoints": {"joints": [[0] * 6] * 2}}).encode(),
     "INVALID_REQUEST"),
    ("unicode task_id", json.dumps({"task_id": "tâche", "waypoints": {"joints": [[0] * 6] * 2}}).encode(),
     "INVALID_REQUEST"),
    ("joint out of range",
     json.dumps({"task_id": "h12", "waypoints": {"joints": [[0] * 6, [0, 0, 3.5, 0, 0, 0]]}}).encode(), "INVALID_REQUEST"),
    ("limits above the arm", json.dumps({"task_id": "h13", "waypoints": {"joints": [[0] * 6] * 2},
                                         "limits": {"velocity_rad_s": [50] * 6}}).encode(), "INVALID_REQUEST"),
    ("negative limits", json.dumps({"task_id": "h14", "waypoints": {"joints": [[0] * 6] * 2},
                                    "limits": {"jerk_rad_s3": [-1] * 6}}).encode(), "INVALID_REQUEST"),
    ("limits that cannot be met",
     json.dumps(paper_task("h15", limits={"profile": "paper", "torque_nm": [0.5] * 6})).encode(), "INFEASIBLE"),
    ("start in collision",
     json.dumps({"task_id": "h16", "waypoints": {"joints": [[1.0, 0.3, 0.5, 0, 0, 0], [0, -1.57, 1.57, 0, 0, 0]]}}).encode(), "IN_COLLISION"),
    ("unreachable pose",
     json.dumps({"task_id": "h17", "waypoints": {"tool_poses": [{"position": [3, 0, 0], "quaternion": [0, 0, 0, 1]}]}}).encode(), "UNREACHABLE"),
    ("zero quaternion",
     json.dumps({"task_id": "h18", "waypoints": {"tool_poses": [{"position": [0.4, 0, 0.3], "quaternion": [0, 0, 0, 0]}]}}).encode(), "INVALID_REQUEST"),
    ("bad optimizer",
     json.dumps({"task_id": "h19", "waypoints": {"joints": [[0] * 6] * 2}, "optimizer": {"population": 10 ** 9}}).encode(), "INVALID_REQUEST"),
]

HOSTILE_SELECT = [
    ("unknown task", {"task_id": "never-planned", "candidate": 0}, "UNKNOWN_TASK"),
    ("candidate and policy", {"task_id": "paper-h", "candidate": 0, "policy": "knee"}, "INVALID_REQUEST"),
    ("neither", {"task_id": "paper-h"}, "INVALID_REQUEST"),
    ("out of range", {"task_id": "paper-h", "candidate": 9999}, "INVALID_REQUEST"),
    ("negative", {"task_id": "paper-h", "candidate": -1}, "INVALID_REQUEST"),
    ("bad policy", {"task_id": "paper-h", "policy": "fastest"}, "INVALID_REQUEST"),
    ("failed task", {"task_id": "h15", "candidate": 0}, "NOTHING_TO_SELECT"),
]


def test_hostile_inputs_get_structured_errors_and_the_service_keeps_serving(net):
    for name, payload, code in HOSTILE:
        ok, doc = net.client._get("scancell/cell1/planner/plan", payload, 60)
        assert not ok, name
        validate_message(doc, "error")
        assert doc["code"] == code, (name, doc)
        assert doc["message"], name
    ok, _ = net.client.plan(json.dumps(paper_task("paper-h")).encode(), 120)
    assert ok
    for name, sel, code in HOSTILE_SELECT:
        ok, doc = net.client._get("scancell/cell1/planner/select", json.dumps(sel).encode(), 30)
        assert not ok and doc["code"] == code, (name, doc)
        validate_message(doc, "error")
    ok, doc = net.client._get("scancell/cell1/planner/select", b"{not json", 30)
    assert not ok and doc["code"] == "INVALID_REQUEST"
    # after all of them a valid task still plans, and a valid selection still publishes
    ok, result = net.client.plan(json.dumps(paper_task("paper-after")).encode(), 120)
    assert ok and result["candidates"]
    ok, ack = net.client.select("paper-after", policy="min_time", operator="bob")
    assert ok and ack["candidate"] == int(np.argmin([c["time_s"] for c in result["candidates"]]))
    ok, doc = net.client.select("paper-after", candidate=0)
    assert not ok and "already selected" in doc["message"]


def test_duplicate_task_ids(net):
    payload = json.dumps(paper_task("dup-1")).encode()
    ok1, r1 = net.client.plan(payload, 120)
    ok2, r2 = net.client.plan(payload, 120)
    assert ok1 and ok2 and r1 == r2                       # a retry of the same task gets the same answer
    other = json.dumps(paper_task("dup-1", optimizer={"population": 16, "generations": 4})).encode()
    ok3, r3 = net.client.plan(other, 60)
    assert not ok3 and r3["code"] == "TASK_ID_REUSED" and "already used" in r3["message"]


def test_deadline_gives_timeout(net):
    t = paper_task("slow", deadline_s=0.3, optimizer={"population": 60, "generations": 2000})
    ok, doc = net.client.plan(json.dumps(t).encode(), 60)
    assert not ok and doc["code"] == "TIMEOUT" and doc["details"]["deadline_s"] == 0.3


def test_hostile_scan_tasks_time_out_on_schedule_and_the_service_plans_right_after(cell):
    """Four scan tasks that would take minutes (a 2 mm line width over the whole panel), deadline 5 s,
    two workers and two queued: every one is answered TIMEOUT, naming the deadline, well before the
    queued ones could have started after the first two had run into it (the deadline counts from
    receipt; 'well before' is 2x the deadline, not a machine-speed window), the workers are free
    again, a valid task plans."""
    n = Net(cell, workers=2, queue=2)
    try:
        answers, threads = {}, []
        for i in range(4):
            doc = {"task_id": f"hostile-{i}", "deadline_s": 5, "waypoints": {"scan": {"line_width_m": 0.002,
                                                                                      "coverage": 0.5}}}

            def send(doc=doc):
                t0 = time.monotonic()
                answers[doc["task_id"]] = (*n.client.plan(json.dumps(doc).encode(), 60), time.monotonic() - t0)

            threads.append(threading.Thread(target=send))
        for th in threads:
            th.start()
        for th in threads:
            th.join(30)
        assert len(answers) == 4
        for tid, (ok, doc, dt) in answers.items():
            assert not ok and doc["code"] == "TIMEOUT" and doc["details"]["deadline_s"] == 5, (tid, doc)
            assert dt < 2 * 5.0, (tid, dt)
        ok, doc = n.client.plan(json.dumps(paper_task("after-hostile")).encode(), 120)
        assert ok, doc
    finally:
        n.close()


def test_a_client_that_stops_waiting_gets_timeout_not_a_crash(cell):
    """Zenoh's own query timeout (a plain-text error reply) becomes the contract's TIMEOUT, which the
    CLI turns into exit status 3; the planner keeps planning and is cancelled on close."""
    n = Net(cell, workers=1, queue=1)
    try:
        slow = paper_task("slow-client", optimizer={"population": 60, "generations": 2000})
        t0 = time.monotonic()
        ok, doc = n.client.plan(json.dumps(slow).encode(), 1.0)
        assert not ok and doc["code"] == "TIMEOUT" and "longer --timeout" in doc["message"]
        assert time.monotonic() - t0 < 30.0           # the client's 1 s, not the task's minutes of planning
    finally:
        t1 = time.monotonic()
        n.close()
        assert time.monotonic() - t1 < 60.0          # cancellation stops the optimiser at its next generation


def test_liveliness_token(net):
    keys = [str(r.ok.key_expr) for r in net.client_session.liveliness().get("scancell/cell1/alive/**", timeout=3)
            if r.ok is not None]
    assert "scancell/cell1/alive/planner" in keys


def test_more_clients_than_workers_are_all_answered_once(cell):
    n = Net(cell, workers=1, queue=1)
    try:
        answers, lock = {}, threading.Lock()

        def one(i):
            ok, doc = n.client.plan(json.dumps(paper_task(f"conc-{i}")).encode(), 180)
            with lock:
                answers.setdefault(f"conc-{i}", []).append(doc.get("code", "OK") if not ok else "OK")

        threads = [threading.Thread(target=one, args=(i,)) for i in range(6)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(240)
        assert sorted(answers) == [f"conc-{i}" for i in range(6)]
        assert all(len(v) == 1 for v in answers.values())
        codes = [v[0] for v in answers.values()]
        assert set(codes) <= {"OK", "BUSY"} and codes.count("OK") >= 2 and "BUSY" in codes
    finally:
        n.close()


def test_schemas_are_valid_2020_12():
    import jsonschema

    from scancell.cell.config import schema

    names = [p.stem.replace(".schema", "") for p in (Path(__file__).resolve().parents[3] / "schemas").glob("*.schema.json")]
    assert {"scan_task", "plan_result", "plan_progress", "pareto_front", "selection", "selection_ack",
            "joint_trajectory", "error", "joint_state", "robot_status"} <= set(names)
    for name in names:
        jsonschema.Draft202012Validator.check_schema(schema(name))
    for ex in EXAMPLES.glob("*.json"):
        validate_message(json.loads(ex.read_text()), "scan_task")


def test_serve_exits_cleanly_on_sigterm(tmp_path):
    port = free_port()
    proc = subprocess.Popen([str(Path(sys.executable).parent / "scancell"), "serve", "--listen", f"tcp/127.0.0.1:{port}",
                             "--state", str(tmp_path / "state.sqlite3"), "--start-from", "task"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        s = zenoh.open(zenoh_config(connect=[f"tcp/127.0.0.1:{port}"]))
        try:
            wait_alive(s, "cell1", {"planner"}, 60)
            result = {}
            planning = threading.Event()
            th = threading.Thread(target=lambda: result.update(zip(("ok", "doc"), PlannerClient(s).plan(
                json.dumps(paper_task("sigterm")).encode(), 120, on_progress=lambda d: planning.set()))))
            th.start()
            assert planning.wait(60), "the task never started planning"
            proc.send_signal(signal.SIGTERM)
            th.join(120)
        finally:
            s.close()
        assert proc.wait(120) == 0
        assert result["ok"] or result["doc"]["code"] == "SHUTTING_DOWN"      # drained or refused, never lost
        assert "stopped" in proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()


def test_a_moved_workpiece_is_verified_at_selection_where_the_task_put_it(cell, net):
    """Selection verifies in the task's own cell (its workpiece pose), not the service's default cell;
    the trajectory names that workpiece, and the controller-side checks hold there."""
    from scancell.cell.motion.trajectory import Trajectory
    from scancell.cell.motion.verify import verify
    from scancell.schemas.task import parse
    from scancell.schemas.trajectory_scan import PassSpec
    from scancell.service.planning.plan import task_cell

    pose = {"position": [0.45, -0.15, 0.0], "quaternion": [0.0, 0.0, 0.0, 1.0]}
    task = {"task_id": "moved-part", "workpiece": {"name": "plate", "pose": pose},
            "waypoints": {"scan": {"region": {"bounds_m": [[-0.1, -0.08], [0.1, 0.08]]}, "coverage": 0.7}},
            "optimizer": SMALL}
    trajs = []
    sub = net.client_session.declare_subscriber("scancell/cell1/robot/trajectory",
                                                lambda x: trajs.append(json.loads(x.payload.to_bytes())))
    wait_subscribed(net.server, "scancell/cell1/robot/trajectory")
    ok, result = net.client.plan(json.dumps(task).encode(), 120)
    assert ok, result
    ok, ack = net.client.select("moved-part", policy="knee", operator="tester")
    assert ok, ack
    eventually(lambda: any(t["task_id"] == "moved-part" for t in trajs), 60, "the moved part's trajectory")
    sub.undeclare()
    msg = next(t for t in trajs if t["task_id"] == "moved-part")
    assert msg["scan"]["workpiece"]["X_WP"] == pose and "plate" in msg["scan"]["workpiece"]["source"]
    moved = task_cell(parse(task), cell)
    traj = Trajectory.from_message(msg)
    rep = verify(traj, moved.limits_vendor, moved, certify_collision=True,
                 passes=[PassSpec.from_dict(p) for p in msg["scan"]["passes"]])
    assert rep.ok, rep.summary()


def test_a_refused_selection_without_an_operator_is_still_recorded(cell, net):
    """The audit never loses a refusal, whatever fields the selection lacked (here: no operator, sent as
    null, to a task that does not exist)."""
    got = []
    sub = net.client_session.declare_subscriber("scancell/cell1/planner/refused/**",
                                                lambda s: got.append(json.loads(s.payload.to_bytes())))
    wait_subscribed(net.server, "scancell/cell1/planner/refused/nobody-task")
    raw = json.dumps({"task_id": "nobody-task", "candidate": 0, "operator": None}).encode()
    replies = list(net.client_session.get("scancell/cell1/planner/select", payload=raw, timeout=60))
    assert replies and replies[0].err is not None
    assert json.loads(replies[0].err.payload.to_bytes())["code"] == "UNKNOWN_TASK"
    refusal = eventually(lambda: [r for r in got if r["task_id"] == "nobody-task"], 60, "the recorded refusal")[-1]
    validate_message(refusal, "selection_refusal")
    assert refusal["code"] == "UNKNOWN_TASK" and refusal["request"] == {"task_id": "nobody-task", "candidate": 0}
    sub.undeclare()
