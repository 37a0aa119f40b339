"""The cell as one system: plans start where the arm is, the requester hears how its task ended, and
a selection racing an auto-selection is told the real one (two cells sharing one router:
tests/service/adapters/test_deployment.py)."""
import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from scancell.cell.motion.trajectory import Trajectory
from scancell.scanner_sim.robot import RobotSimulator
from scancell.schemas.messages import RobotStatus
from scancell.schemas.transport.client import PlannerClient
from scancell.schemas.transport.session import wait_alive, zenoh_config
from scancell.service.adapters.zenoh_service import PlannerService
from tests.conftest import PAPER_VIA_POINTS
from tests.helpers import SMALL, eventually, example, free_port

EXE = str(Path(sys.executable).parent / "scancell")


class Cell:
    """A planner (starting from the arm) and a robot on a real loopback pair, and a client."""

    def __init__(self, cell, robot: bool = True, start_from: str = "arm", q0=None, speed: float = 40.0):
        self.ep = f"tcp/127.0.0.1:{free_port()}"
        self.a = zenoh.open(zenoh_config(listen=[self.ep]))
        self.b = zenoh.open(zenoh_config(connect=[self.ep]))
        self.planner = PlannerService(cell, self.a, start_from=start_from)
        self.robot = RobotSimulator(cell, self.b, speed=speed, q0=q0) if robot else None
        self.client = PlannerClient(zenoh.open(zenoh_config(connect=[self.ep])), "cell1")
        wait_alive(self.client.session, "cell1", {"planner", "robot"} if robot else {"planner"}, 60)
        if robot:
            eventually(lambda: self.planner.arm.latest is not None, 60, "the arm's joint state at the planner")

    def close(self):
        self.planner.close(1.0)
        if self.robot is not None:
            self.robot.close()
        for s in (self.client.session, self.b, self.a):
            s.close()


def _task(task_id, **kw):
    return json.dumps(example("paper_joints.json", task_id=task_id, optimizer=SMALL, **kw)).encode()


def test_the_paper_task_is_planned_from_where_the_arm_is_and_ends_with_the_robot_done(cell):
    c = Cell(cell)
    try:
        steps = []
        ok, result, final = c.client.plan_and_follow(_task("from-arm", selection={"mode": "auto", "policy": "knee"}),
                                                     120, steps.append)
        assert ok, result
        assert np.allclose(result["via_points"][0]["q"], cell.robot.home_q)   # the arm's home, not the task's via-point 0
        assert final is not None and final["stage"] == "executed", steps[-3:]
        stages = [s["stage"] for s in steps]
        assert stages.index("verify") < stages.index("planned") < stages.index("selected") < stages.index("executed")
        selected = next(s for s in steps if s["stage"] == "selected")
        assert selected["auto"] is True and selected["operator"] == "auto:knee"
        assert c.robot.counts["accepted"] == 1
        # a late joiner hears the end of the task from the planner's progress queryable
        late = [json.loads(r.ok.payload.to_bytes()) for r in c.client.session.get("scancell/cell1/planner/progress/from-arm",
                                                                                  timeout=5) if r.ok is not None]
        assert [x["stage"] for x in late] == ["executed"]
    finally:
        c.close()


@pytest.mark.slow
def test_a_selection_racing_the_auto_selection_is_told_the_real_one(cell):
    c = Cell(cell)
    try:
        answers = {}

        def on_step(step):
            if step["stage"] == "planned" and "race" not in answers:      # the moment the result is out
                answers["race"] = threading.Thread(target=lambda: answers.setdefault(
                    "sel", c.client.select("raced", 0, None, "eve", 30)))
                answers["race"].start()

        ok, result, final = c.client.plan_and_follow(_task("raced", selection={"mode": "auto", "policy": "knee"}),
                                                     120, on_step)
        answers["race"].join(30)
        ok_sel, err = answers["sel"]
        assert not ok_sel and err["code"] == "ALREADY_SELECTED"
        real = c.planner.tasks.get("raced").selection
        assert real is not None and real.operator == "auto:knee"
        assert f"by auto:knee, trajectory {real.trajectory_id}" in err["message"], err
        assert c.robot.counts["accepted"] == 1
    finally:
        c.close()


def test_a_plan_that_does_not_start_where_the_arm_is_is_refused_at_selection(cell):
    c = Cell(cell)
    try:
        ok, result = c.client.plan(_task("elsewhere", start_joints=PAPER_VIA_POINTS[0].tolist(),
                                         selection={"mode": "operator"}), 120)
        assert ok, result
        ok, err = c.client.select("elsewhere", 0, None, "ann", 30)
        assert not ok and err["code"] == "START_MISMATCH"
        assert np.allclose(err["details"]["arm_q"], cell.robot.home_q)
        assert np.allclose(err["details"]["plan_start_q"], PAPER_VIA_POINTS[0])
        assert c.robot.counts["accepted"] == 0 and c.robot.counts["refused"] == 0     # nothing was sent
    finally:
        c.close()


def test_without_the_arm_s_state_the_task_is_refused_not_guessed(cell):
    c = Cell(cell, robot=False)
    try:
        ok, err = c.client.plan(_task("no-arm"), 30)
        assert not ok and err["code"] == "NO_ARM_STATE" and err["details"]["field"] == "start_joints"
        ok, result = c.client.plan(_task("no-arm-given", start_joints=PAPER_VIA_POINTS[0].tolist()), 120)
        assert ok, result
    finally:
        c.close()


def test_a_task_sent_while_the_arm_still_moves_is_planned_from_where_it_comes_to_rest(cell):
    """The end of a motion may still be on its way to the planner when the next task arrives: the
    planner waits for a joint state at rest (``planning.arm_rest_wait_s``) and plans from there,
    not from the last moving one."""
    from scancell.schemas.messages import JointState

    c = Cell(cell, robot=False)
    arm = c.b.declare_publisher("scancell/cell1/robot/joint_states", congestion_control=zenoh.CongestionControl.BLOCK)
    q_moving, q_rest = np.asarray(cell.robot.home_q), np.asarray(PAPER_VIA_POINTS[0])
    names = list(cell.joint_names)
    try:
        arm.put(JointState(time.time_ns(), names, q_moving.tolist(), [0.1] * 6, [0.0] * 6).to_wire())
        eventually(lambda: c.planner.arm.latest is not None and c.planner.arm.moving, 60,
                   "the moving arm at the planner")
        n0 = c.planner.counts["plan_requests"]
        out: dict = {}
        t = threading.Thread(target=lambda: out.update(zip(("ok", "doc"), c.client.plan(_task("after-motion"), 120))))
        t.start()
        eventually(lambda: c.planner.counts["plan_requests"] > n0, 60, "the task at the planner")
        arm.put(JointState(time.time_ns(), names, q_rest.tolist(), [0.0] * 6, [0.0] * 6).to_wire())
        t.join(180)
        assert out["ok"], out
        assert np.allclose(out["doc"]["via_points"][0]["q"], q_rest)       # where the arm came to rest
    finally:
        arm.undeclare()
        c.close()


def test_a_retry_after_a_restart_gets_its_stored_answer_before_any_arm_check(cell, tmp_path):
    """A task planned from where the arm was, the planner restarted on its state file with no arm in
    sight (the robot gone, or its router restarted): the retry is answered with the stored result, not
    NO_ARM_STATE; a new task still needs the arm."""
    from scancell.service.adapters.task_store import TaskStore

    c = Cell(cell)
    try:
        c.planner.close(1.0)
        c.planner = PlannerService(cell, c.a, store=TaskStore(tmp_path / "state.sqlite3"))
        eventually(lambda: c.planner.arm.latest is not None, 60, "the arm's joint state at the planner")
        ok, first = c.client.plan(_task("retried"), 120)
        assert ok, first
    finally:
        c.close()
    ep = f"tcp/127.0.0.1:{free_port()}"
    a = zenoh.open(zenoh_config(listen=[ep]))
    planner = PlannerService(cell, a, store=TaskStore(tmp_path / "state.sqlite3"))        # restarted, no arm
    client = PlannerClient(zenoh.open(zenoh_config(connect=[ep])), "cell1")
    try:
        wait_alive(client.session, "cell1", {"planner"}, 60)
        ok, again = client.plan(_task("retried"), 60)
        assert ok, again
        assert again["task_id"] == "retried" and again["candidates"] == first["candidates"]
        ok, err = client.plan(_task("new-without-arm"), 30)
        assert not ok and err["code"] == "NO_ARM_STATE"
    finally:
        planner.close(1.0)
        client.session.close()
        a.close()


@pytest.mark.slow
def test_the_sender_hears_the_robot_s_refusal(cell):
    """The robot is busy with another motion when the task's trajectory arrives: it refuses, and
    the requester's follow ends with that refusal and its reason."""
    c = Cell(cell, start_from="task", speed=2.0)
    try:
        home = np.array(cell.robot.home_q)
        # 60 s of wall time at x2: still moving when the task's trajectory arrives, however long planning takes
        busy = Trajectory.through(np.stack([home, home + 0.3, home]), [60.0, 60.0])
        pub = c.client.session.declare_publisher("scancell/cell1/robot/trajectory",
                                                 congestion_control=zenoh.CongestionControl.BLOCK)
        eventually(lambda: pub.matching_status.matching, 60, "the robot's subscription")
        pub.put(busy.to_message("busy-motion", "other", cell.joint_names, 0.05).to_wire())
        eventually(lambda: c.robot.counts["accepted"] == 1, 60, "the other motion")
        ok, result, final = c.client.plan_and_follow(
            _task("refused", start_joints=home.tolist(), selection={"mode": "auto", "policy": "min_time"}), 120)
        assert ok, result
        assert final is not None and final["stage"] == "refused", final
        assert final["reason"]["check"] == "busy"
    finally:
        c.close()


@pytest.mark.slow
def test_scancell_plan_follows_the_task_to_its_end_with_an_exit_code_per_outcome(cell, tmp_path):
    c = Cell(cell)
    try:
        f = tmp_path / "t.json"
        f.write_text(_task("cli-follow", selection={"mode": "auto", "policy": "knee"}).decode())
        proc = subprocess.run([EXE, "plan", str(f), "--connect", c.ep, "--timeout", "120"], capture_output=True,
                              text=True, timeout=180)
        assert proc.returncode == 0, proc.stderr[-2000:]
        assert json.loads(proc.stdout)["task_id"] == "cli-follow"
        assert "selected: candidate" in proc.stderr and "executed:" in proc.stderr
        f.write_text(_task("cli-mismatch", start_joints=PAPER_VIA_POINTS[0].tolist(),
                           selection={"mode": "auto", "policy": "knee"}).decode())
        proc = subprocess.run([EXE, "plan", str(f), "--connect", c.ep, "--timeout", "120"], capture_output=True,
                              text=True, timeout=180)
        assert proc.returncode == 3 and "START_MISMATCH" in proc.stderr, proc.stderr[-2000:]
    finally:
        c.close()


@pytest.mark.slow
def test_paper_joints_through_the_demo_cell_ends_with_the_robot_done(tmp_path):
    """The example as a cell controller sends it (auto-selected, no start_joints), through the demo's
    secure cell of processes with the arm behind the vendor's protocol (the simulated EC66 controller
    and the real adapter, `scancell robot ec66`): planned from where the arm is, executed in real time,
    and the sender hears it; the recording's audit finds what ran equal to what was chosen. From the
    selection on, while the arm runs and the recorder writes, the machine is busy (two more processes
    burn both cores, as scripts/burn.sh does): the audit still finds the run complete, its final
    status and its joint states to the end of the trajectory."""
    from scancell.service import audit, demo

    ep, procs, bundle = demo.start_cell(tmp_path, 40.0, lambda m: None, robot="ec66")
    burners: list = []
    selected = threading.Event()

    def burn_once_selected():
        if selected.wait(240):
            burners.extend(subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2))

    burner = threading.Thread(target=burn_once_selected, daemon=True)
    s = None
    try:
        task = example("paper_joints.json", task_id="paper-through-demo", optimizer=SMALL)
        assert "start_joints" not in task and task["selection"]["mode"] == "auto"
        f = tmp_path / "paper.json"
        f.write_text(json.dumps(task))
        s = zenoh.open(zenoh.Config.from_file(str(bundle.config("cell1", "controller"))))
        wait_alive(s, "cell1", demo.COMPONENTS, 120)
        s.declare_subscriber("scancell/cell1/planner/progress/paper-through-demo", lambda sample: selected.set()
                             if json.loads(sample.payload.to_bytes()).get("stage") == "selected" else None)
        burner.start()
        plan = [EXE, "plan", str(f), "--zenoh", str(bundle.config("cell1", "controller")),
                "--cell", str(bundle.cell_file("cell1")), "--timeout", "180", "--out", str(tmp_path)]
        # the controller's account alone is not enough: the task must carry the controller's signature
        proc = subprocess.run(plan, capture_output=True, text=True, timeout=240)
        assert proc.returncode == 3 and "UNAUTHORIZED: task refused: not signed by the controller" in proc.stderr
        proc = subprocess.run([*plan, "--signing-key", str(bundle.controller_key("cell1"))], capture_output=True,
                              text=True, timeout=240)
        assert proc.returncode == 0, proc.stderr[-3000:]
        outcome = json.loads((tmp_path / "outcome.json").read_text())
        assert outcome["stage"] == "executed" and "executed:" in proc.stderr
        assert demo.wait_recorded(tmp_path / "recording", RobotStatus)
        assert selected.is_set() and len(burners) == 2          # it ran on a busy machine
    finally:
        selected.set()
        burner.join(30) if burner.is_alive() else None
        for b in burners:
            b.kill()
            b.wait(30)
        if s is not None:
            s.close()
        demo.stop_cell(procs)
    rec = audit.read(sorted((tmp_path / "recording").glob("*.mcap"))[-1])
    chain = audit.task_chain(rec, "paper-through-demo")
    assert chain["robot"]["final_state"] == "done" and chain["robot"]["complete"], chain["robot"]
    assert chain["execution"]["executed_equals_selected"], chain["execution"]
    first, last = chain["execution"]["span_s"]
    assert first < 0.5 and last > chain["trajectory"]["duration_s"] - 0.5, chain["execution"]
    text, _ = audit.report(sorted((tmp_path / "recording").glob("*.mcap"))[-1])
    assert "INCOMPLETE" not in text and "final state done" in text, text
