"""The simulated controller on real loopback Zenoh sessions."""
import json
import time

import numpy as np
import pytest
import zenoh

from scancell.cell.motion.trajectory import Trajectory
from scancell.schemas.task import validate_message
from scancell.schemas.transport.session import wait_alive, zenoh_config
from scancell.schemas.wire import dumps
from tests.helpers import eventually, free_port
from tests.scanner_sim.conftest import Rig, home


def move(cell, dq, T):
    q0 = home(cell)
    return Trajectory.through(np.stack([q0, q0 + dq]), np.array([T]))


def e(j, v):
    x = np.zeros(6)
    x[j] = v
    return x


REFUSED = [
    ("position", lambda c: move(c, e(2, 1.3), 6.0)),                       # joint3 to 2.87 rad > 2.79
    ("velocity", lambda c: move(c, e(0, 2.0), 1.3)),
    ("acceleration", lambda c: move(c, e(0, 1.0), 0.6)),
    ("jerk", lambda c: move(c, e(0, 0.05), 0.12)),
    ("torque", lambda c: move(c, e(1, 0.4), 0.08)),
    ("start", lambda c: Trajectory.through(np.stack([home(c) + 0.05, home(c) + 0.1]), np.array([3.0]))),
]


@pytest.mark.parametrize("kind,make", REFUSED, ids=[k for k, _ in REFUSED])
def test_violations_are_refused_and_the_arm_stays(cell, rig, kind, make):
    n0 = len(rig.states)
    rig.send(make(cell), f"bad-{kind}")
    st = rig.wait_status(f"bad-{kind}", ("fault", "executing"))
    assert st["state"] == "fault", st
    validate_message(st, "robot_status")
    kinds = {v["kind"] for v in st["reason"]["violations"]}
    assert kind in kinds, st["reason"]
    assert st["reason"]["message"]
    rig.wait_states(len(rig.states))
    for s in rig.states[n0:]:
        assert np.allclose(s["position"], home(cell), atol=1e-12)


def test_collision_is_refused(cell, rig):
    from scancell.cell import transforms as tf
    from scancell.cell.kinematics import ik

    def q_at(x, y):
        X = tf.make(np.diag([1.0, -1.0, -1.0]), [x, y, 0.3])
        return ik(cell, X, "tcp", q_near=np.array([0.5, -1.2, 1.4, -1.8, -1.57, 0.0])).solutions[0]

    qa, qb = q_at(0.4, 0.3), q_at(0.6, 0.3)
    go = Trajectory.through(np.stack([home(cell), qa]), np.array([8.0]))
    rig.send(go, "to-bridge")
    assert rig.wait_status("to-bridge", ("done", "fault"))["state"] == "done"
    n0 = len(rig.states)
    rig.send(Trajectory.through(np.stack([qa, qb]), np.array([6.0])), "through-bridge")
    st = rig.wait_status("through-bridge", ("fault", "executing"))
    assert st["state"] == "fault" and st["reason"]["check"] in ("collision", "clearance")
    rig.wait_states(len(rig.states))
    for s in rig.states[n0:]:
        assert np.allclose(s["position"], qa, atol=1e-9)
    back = Trajectory.through(np.stack([qa, home(cell)]), np.array([8.0]))
    rig.send(back, "back-home")
    assert rig.wait_status("back-home", ("done", "fault"))["state"] == "done"


def test_accepted_trajectory_is_executed_on_the_spline(cell, rig):
    q0 = home(cell)
    Q = np.stack([q0, q0 + [0.3, 0.2, -0.2, 0.3, 0.4, 0.5], q0 + [0.5, 0.1, -0.1, 0.1, 0.2, 0.3]])
    traj = Trajectory.through(Q, np.array([2.0, 2.0]))
    n0 = len(rig.states)
    sent_ns = time.time_ns()
    rig.send(traj, "good")
    assert rig.wait_status("good", ("done", "fault"))["state"] == "done"
    eventually(lambda: any(s.get("trajectory_id") == "good" and s.get("trajectory_time_s") == traj.duration_s
                           for s in rig.states[n0:]), 60, "the last state of the trajectory")
    run = [s for s in rig.states[n0:] if s.get("trajectory_id") == "good" and s.get("trajectory_time_s") is not None]
    assert len(run) >= 0.9 * 4.0 * 250
    for s in run:
        validate_message(s, "joint_state")
        assert np.allclose(s["position"], traj.evaluate([s["trajectory_time_s"]])[0], atol=1e-6)
    stamps = np.array([s["stamp_ns"] for s in run])
    t_traj = np.array([s["trajectory_time_s"] for s in run])
    assert np.all(np.diff(stamps) > 0)
    assert np.allclose(np.diff(t_traj)[:-1], 4e-3, atol=1e-9)     # 250 Hz on the trajectory's clock
    # the stamps are the wall clock (one time base for the cell): inside the window from sending to the
    # last state's arrival, and the run never faster than its duration / speed (a busy machine only slows it)
    assert sent_ns <= stamps[0] and stamps[-1] <= time.time_ns()
    assert (stamps[-1] - stamps[0]) / 1e9 >= 0.95 * (t_traj[-1] - t_traj[0]) / rig.robot.speed
    assert np.allclose(run[-1]["position"], Q[-1], atol=1e-9)
    back = Trajectory.through(np.stack([Q[-1], q0]), np.array([4.0]))
    rig.send(back, "good-back")
    assert rig.wait_status("good-back", ("done", "fault"))["state"] == "done"


def test_a_fast_simulation_thins_its_joint_states_in_wall_time_not_its_trajectory(cell):
    """At 40x the 250 Hz controller would send 10 kHz of wall-clock states; capped at 200 Hz it sends
    every 50th tick, each on the spline, and always the trajectory's last state."""
    from tests.scanner_sim.conftest import Rig

    rig = Rig(cell, speed=40.0, max_state_hz=200.0)
    try:
        q0 = home(cell)
        traj = Trajectory.through(np.stack([q0, q0 + [0.3, 0.2, -0.2, 0.3, 0.4, 0.5]]), np.array([4.0]))
        rig.send(traj, "thin")
        assert rig.wait_status("thin", ("done", "fault"))["state"] == "done"
        eventually(lambda: any(s.get("trajectory_time_s") == traj.duration_s for s in rig.states), 60, "the last state")
        # the trajectory's stream: the states at rest after it keep its id but carry no trajectory time
        run = [s for s in rig.states if s.get("trajectory_id") == "thin" and s.get("trajectory_time_s") is not None]
        t = np.array([s["trajectory_time_s"] for s in run])
        assert rig.robot.state_every == 50 and 0.9 * 1000 / 50 <= len(run) <= 1000 / 50 + 2
        assert np.allclose(np.diff(t)[:-1], 50 * 4e-3, atol=1e-9) and t[-1] == traj.duration_s
        for s in run:
            assert np.allclose(s["position"], traj.evaluate([s["trajectory_time_s"]])[0], atol=1e-6)
    finally:
        rig.close()


def test_new_trajectory_while_executing_is_refused_and_stop_brings_rest(cell):
    from tests.scanner_sim.conftest import Rig

    rig = Rig(cell, speed=1.0)       # a minute of wall time: still moving when the intruder arrives, however
    try:                             # busy the machine is; the stop ends it
        _refused_while_executing_then_stopped(cell, rig)
    finally:
        rig.close()


def _refused_while_executing_then_stopped(cell, rig):
    q0 = home(cell)
    slow = Trajectory.through(np.stack([q0, q0 + e(0, 1.0)]), np.array([60.0]))
    rig.send(slow, "long")
    rig.wait_status("long", ("executing",))
    rig.send(move(cell, e(0, 0.1), 5.0), "intruder")
    st = rig.wait_status("intruder", ("fault",))
    assert st["reason"]["check"] == "busy"
    rig.b.put("scancell/cell1/robot/stop", b"{}")
    st = rig.wait_status("long:stop", ("done",))
    last = rig.states[-1]
    assert np.allclose(last["velocity"], 0.0, atol=1e-9)
    assert 0.0 < last["position"][0] - q0[0] < 1.0


def test_sim_all_components_run_as_a_process(tmp_path):
    import signal
    import subprocess
    import sys
    from pathlib import Path

    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    proc = subprocess.Popen([str(Path(sys.executable).parent / "scancell"), "sim", "all", "--listen", ep,
                             "--speed", "10", "--out", str(tmp_path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        s = zenoh.open(zenoh_config(connect=[ep]))
        try:
            assert wait_alive(s, "cell1", {"robot", "scanner", "assembler"}, 60) == {"robot", "scanner", "assembler"}
        finally:
            s.close()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(120) == 0
    finally:
        if proc.poll() is None:
            proc.kill()


@pytest.fixture(scope="module")
def scan_rig(cell):
    r = Rig(cell)          # the arm at home, where scan tasks start
    yield r
    r.close()


@pytest.fixture(scope="module")
def scan_message(cell):
    from scancell.service.planning.plan import plan, trajectory_message

    task = {"task_id": "robot-scan", "waypoints": {"scan": {"region": {"bounds_m": [[0.1, -0.1], [0.2, 0.1]]},
                                                            "coverage": 0.5}},
            "end": "start", "optimizer": {"population": 8, "generations": 3}}
    res = plan(task, cell)
    return trajectory_message(res, res.recommended, "robot-scan-0", cell)


@pytest.mark.parametrize("kind, tamper", [
    ("path", lambda p: p.update(path_m=[{**q, "z": q["z"] + 0.002} for q in p["path_m"]])),
    ("pass_speed", lambda p: p.update(speed_m_s=p["speed_m_s"] * 1.1)),
    ("standoff", lambda p: p.update(standoff_m=p["standoff_m"] + 0.003, path_tolerance_m=0.01)),
])
def test_a_scan_pass_that_would_not_be_kept_is_refused(cell, scan_rig, scan_message, kind, tamper):
    """The controller re-checks every measured section: path, speed and standoff, at 1 ms."""
    msg = json.loads(scan_message.to_wire())
    msg["trajectory_id"] = f"tampered-{kind}"
    tamper(msg["scan"]["passes"][0])
    scan_rig.pub.put(dumps(msg))
    s = scan_rig.wait_status(msg["trajectory_id"], ("fault", "executing"))
    assert s["state"] == "fault" and s["reason"]["check"] == kind, s["reason"]


def test_the_planned_scan_trajectory_is_executed(cell, scan_rig, scan_message):
    scan_rig.pub.put(scan_message.to_wire())
    assert scan_rig.wait_status("robot-scan-0", ("done", "fault"), 60)["state"] == "done"


def test_the_replay_memory_is_durable_and_bounded(tmp_path):
    from scancell.robot.replay import ReplayMemory

    m = ReplayMemory(tmp_path / "r.sqlite3", limit=1500)
    assert m.add("a") and not m.add("a") and "a" in m and "b" not in m
    for i in range(2999):
        m.add(f"t{i}")
    assert len(m) <= 1500 + 1000 and "t2998" in m       # pruned to the newest `limit` every 1000 additions
    m.close()
    again = ReplayMemory(tmp_path / "r.sqlite3")
    assert "t2998" in again and not again.add("t2998")
    again.close()


def test_a_restarted_robot_still_refuses_what_it_ran(cell, tmp_path):
    """The accepted ids survive the controller's restart (SQLite beside it): a recorded trajectory
    sent again to a new controller process is refused as a replay, and the arm does not move."""
    from scancell.scanner_sim.robot import RobotSimulator

    db = tmp_path / "robot.sqlite3"
    ep = f"tcp/127.0.0.1:{free_port()}"
    a = zenoh.open(zenoh_config(listen=[ep]))
    b = zenoh.open(zenoh_config(connect=[ep]))
    status: list = []
    b.declare_subscriber("scancell/cell1/robot/status", lambda s: status.append(json.loads(s.payload.to_bytes())))
    pub = b.declare_publisher("scancell/cell1/robot/trajectory", congestion_control=zenoh.CongestionControl.BLOCK)
    wire = move(cell, e(0, 0.05), 1.0).to_message("durable-traj", "t", cell.joint_names, 0.05).to_wire()
    try:
        for life in range(2):
            robot = RobotSimulator(cell, a, speed=40.0, replay_db=str(db))
            try:
                wait_alive(b, "cell1", {"robot"}, 60)
                eventually(lambda: pub.matching_status.matching, 60, "the robot's trajectory subscription")
                n0 = len(status)
                pub.put(wire)
                if life == 0:
                    eventually(lambda n0=n0: [s for s in status[n0:] if s.get("trajectory_id") == "durable-traj"
                                              and s["state"] == "done"], 60, "the first run done")
                else:
                    st = eventually(lambda n0=n0: [s for s in status[n0:] if s["state"] == "fault"], 60,
                                    "the refusal")[-1]
                    assert st["reason"]["check"] == "replay" and st["reason"]["claimed_trajectory_id"] == "durable-traj"
                    assert robot.counts["accepted"] == 0 and np.allclose(robot.q, home(cell))
            finally:
                robot.close()
            # the old controller's subscription gone before the new one is awaited (no stale match)
            eventually(lambda: not pub.matching_status.matching, 60, "the old robot's subscription undeclared")
    finally:
        b.close()
        a.close()
