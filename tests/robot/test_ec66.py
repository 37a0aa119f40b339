"""The EC66 adapter end to end: the cell's trajectories through the vendor's protocol (real TCP on
loopback) to the simulated controller, and every fault of the controller back on robot/status."""
import numpy as np
import pytest

from scancell.cell.motion.trajectory import Trajectory
from scancell.schemas.elite import RobotMode, RobotState
from scancell.schemas.task import validate_message
from tests.helpers import eventually
from tests.robot.conftest import VendorRig, move

DQ = [0.25, -0.15, 0.2, 0.3, -0.2, 0.4]


def test_a_verified_trajectory_runs_as_planned_at_1_ms(cell, vendor):
    """Executed equals planned: at every 1 ms state of the controller, within 1e-4 rad of the plan at the
    same time, one lookahead after the first point (the plan's own clock, as the adapter stamps it)."""
    q0 = vendor.q()
    traj = Trajectory.through(np.stack([q0, q0 + DQ, q0 + np.array(DQ) / 2]), np.array([0.8, 0.8]))
    vendor.send(traj, "good")
    st = vendor.wait_status("good", ("done", "fault"))
    assert st["state"] == "done", st
    t, q = vendor.sim.executed()
    start = vendor.sim.stream_starts[-1]
    plan = traj.evaluate(t - start)
    err = np.max(np.abs(q - plan))
    assert err < 1e-4, err
    assert len(t) >= 0.95 * traj.duration_s * 1000
    assert np.allclose(vendor.q(), q0 + np.array(DQ) / 2, atol=1e-9)
    run = [s for s in vendor.states if s.get("trajectory_id") == "good" and s.get("trajectory_time_s") is not None]
    assert len(run) > 0.5 * traj.duration_s / 0.008
    for s in run:
        validate_message(s, "joint_state")
    # each state's trajectory time: the plan at that time is where the arm was (to what 8 ms of travel allow)
    worst = max(np.max(np.abs(np.array(s["position"]) - traj.evaluate([s["trajectory_time_s"]])[0])) for s in run)
    assert worst < 1e-4, worst
    assert [s for s in vendor.status if s.get("trajectory_id") == "good" and s["state"] == "executing"]


def _moving(vendor):
    eventually(lambda: vendor.sim.state == RobotState.PLAY and np.max(np.abs(vendor.sim.qd)) > 0.05, 30,
               "the arm moving")


def _stopped_short(vendor, traj, q_end):
    """The arm rests before the end of the trajectory, and the controller holds no stream."""
    vendor.wait_rest()
    assert np.max(np.abs(vendor.q() - q_end)) > 0.01
    assert vendor.sim.tt is None or vendor.sim.tt.t0 is None


FAULTS = [
    ("estop", lambda s: s.press_estop(), 1001),
    ("collision", lambda s: s.bump(), 1002),
    ("protective_stop", lambda s: s.protective_stop(), 1009),
    ("servo_off", lambda s: s.servo_power_off(), 1003),
    ("alarm", lambda s: s.alarm(2042), 2042),
    ("underrun", lambda s: s.slow_down("tt_put_servo_joint_to_buf", 0.05), 1004),
    ("refused", lambda s: s.refuse("tt_put_servo_joint_to_buf", "the buffer is locked by the pendant"), -32000),
]


@pytest.mark.parametrize("fault,inject,code", FAULTS, ids=[f for f, _, _ in FAULTS])
def test_a_fault_during_motion_reaches_robot_status_with_the_arm_stopped(cell, vendor, fault, inject, code):
    q0 = vendor.q()
    traj = move(cell, q0, DQ, 2.5)
    vendor.send(traj, f"f-{fault}")
    vendor.wait_status(f"f-{fault}", ("executing",))
    _moving(vendor)
    inject(vendor.sim)
    st = vendor.wait_fault(fault)
    validate_message(st, "robot_status")
    r = st["reason"]
    assert r["check"] == "controller" and r["code"] == code and st["trajectory_id"] == f"f-{fault}", r
    assert r["message"], r
    if fault in ("estop", "collision", "protective_stop", "servo_off", "underrun"):
        assert vendor.robot.alarms[code] in r["message"]          # the controller's own text with its code
    _stopped_short(vendor, traj, q0 + DQ)
    assert not [s for s in vendor.status if s.get("trajectory_id") == f"f-{fault}" and s["state"] == "done"]


def test_a_silent_monitor_is_a_lost_link_and_the_arm_is_stopped(cell):
    """No monitor packet within the configured periods is a lost link: the adapter stops the arm through
    the command link, which still works. The cell's default is 3 periods (24 ms), for an adapter on its own
    host; this rig shares a busy machine with the simulated controller, so it runs with its 60."""
    assert cell.config.controller.monitor_timeout_periods == 3
    rig = VendorRig(cell)
    try:
        q0 = rig.q()
        traj = move(cell, q0, DQ, 2.5)
        rig.send(traj, "silent")
        rig.wait_status("silent", ("executing",))
        _moving(rig)
        rig.sim.go_silent()
        st = rig.wait_fault("link_lost")
        assert "no monitor packet" in st["reason"]["message"]
        _stopped_short(rig, traj, q0 + DQ)
    finally:
        rig.close()


def test_dropped_links_stop_the_arm_and_the_adapter_reconnects(cell, vendor):
    q0 = vendor.q()
    traj = move(cell, q0, DQ, 2.5)
    vendor.send(traj, "drop")
    vendor.wait_status("drop", ("executing",))
    _moving(vendor)
    vendor.sim.drop_links()
    st = vendor.wait_fault("link_lost")
    assert st["trajectory_id"] == "drop"
    _stopped_short(vendor, traj, q0 + DQ)
    assert 1008 in vendor.sim.alarms                 # the controller itself stopped the stream it lost
    vendor.sim._rpc_clearAlarm({}, None)
    eventually(lambda: vendor.robot.link_down is None and vendor.robot.latest is not None, 30, "the links back")
    q1 = vendor.q()
    vendor.send(move(cell, q1, [0.05] * 6, 0.6), "after-drop")
    assert vendor.wait_status("after-drop", ("done", "fault"))["state"] == "done"


def test_a_stop_request_stops_the_arm_through_the_controller(cell, vendor):
    q0 = vendor.q()
    traj = move(cell, q0, DQ, 2.5)
    vendor.send(traj, "to-stop")
    vendor.wait_status("to-stop", ("executing",))
    _moving(vendor)
    vendor.stop()
    assert vendor.wait_status("to-stop:stop", ("done",))
    _stopped_short(vendor, traj, q0 + DQ)
    assert not [s for s in vendor.status if s.get("trajectory_id") == "to-stop" and s["state"] == "done"]


def test_closing_the_adapter_while_the_arm_moves_stops_it(cell):
    rig = VendorRig(cell)
    try:
        q0 = rig.q()
        traj = move(cell, q0, DQ, 2.5)
        rig.send(traj, "closing")
        rig.wait_status("closing", ("executing",))
        _moving(rig)
        rig.robot.close()
        _stopped_short(rig, traj, q0 + DQ)
    finally:
        rig.robot.close = lambda: None
        rig.close()


NOT_READY = [
    ("mode", lambda s: setattr(s, "mode", RobotMode.TECH)),
    ("servo_off", lambda s: setattr(s, "servo", False)),
    ("alarm", lambda s: s.alarm(2042)),
    ("estop", lambda s: s.press_estop()),
    ("collision", lambda s: s.bump()),
    ("protective_stop", lambda s: s.protective_stop()),
]


@pytest.mark.parametrize("fault,make", NOT_READY, ids=[f for f, _ in NOT_READY])
def test_a_controller_not_ready_refuses_before_any_motion(cell, vendor, fault, make):
    make(vendor.sim)
    q0 = vendor.q()
    vendor.send(move(cell, q0, DQ, 1.0), f"nr-{fault}")
    st = vendor.wait_status(f"nr-{fault}", ("fault", "executing"))
    assert st["state"] == "fault" and st["reason"]["check"] == "controller", st
    assert st["reason"]["fault"] == fault and st["reason"]["message"], st["reason"]
    assert vendor.sim.counts["points"] == 0 and np.array_equal(vendor.q(), q0)


def test_the_adapter_refuses_what_the_simulated_arm_refuses(cell, vendor):
    """The same admission as the simulated arm: a start away from the measured joints, a limit broken, a
    garbage payload; no point reaches the controller."""
    q0 = vendor.q()
    away = Trajectory.through(np.stack([q0 + 0.05, q0 + 0.1]), np.array([2.0]))
    vendor.send(away, "away")
    st = vendor.wait_status("away", ("fault", "executing"))
    assert st["state"] == "fault" and st["reason"]["check"] == "start", st
    vendor.send(move(cell, q0, [2.0, 0, 0, 0, 0, 0], 1.3), "too-fast")
    st = vendor.wait_status("too-fast", ("fault", "executing"))
    assert st["state"] == "fault" and st["reason"]["check"] == "velocity", st
    n = len(vendor.status)
    vendor.pub.put(b'{"trajectory_id": "junk", "knots": [1, 2')
    eventually(lambda: [s for s in vendor.status[n:] if s["state"] == "fault"], 30, "the refusal of junk")
    assert vendor.sim.counts["points"] == 0


def test_a_dry_run_at_reduced_speed_scales_time(cell):
    """``speed_scale`` 0.5: the trajectory takes twice as long, re-verified, and the states carry the plan's
    own time (the scanner poses from the plan)."""
    rig = VendorRig(cell, speed_scale=0.5)
    try:
        q0 = rig.q()
        traj = move(cell, q0, DQ, 0.8)
        rig.send(traj, "dry")
        assert rig.wait_status("dry", ("done", "fault"))["state"] == "done"
        t, q = rig.sim.executed()
        assert t[-1] - t[0] > 1.9 * traj.duration_s
        assert np.max(np.abs(q - traj.evaluate((t - rig.sim.stream_starts[-1]) * 0.5))) < 1e-4
        ts = [s["trajectory_time_s"] for s in rig.states if s.get("trajectory_id") == "dry"
              and s.get("trajectory_time_s") is not None]
        assert max(ts) <= traj.duration_s + 1e-9 and max(ts) > 0.9 * traj.duration_s
    finally:
        rig.close()


def test_a_lost_zenoh_session_stops_the_arm(cell):
    rig = VendorRig(cell)
    try:
        q0 = rig.q()
        traj = move(cell, q0, DQ, 2.5)
        rig.send(traj, "session")
        rig.wait_status("session", ("executing",))
        _moving(rig)
        rig.a.close()                            # the adapter's own session goes away under it
        _stopped_short(rig, traj, q0 + DQ)
        assert any("Zenoh session closed" in m for m in rig.log)
    finally:
        rig.close()


def test_a_second_trajectory_while_moving_is_refused_and_the_first_runs_on(cell, vendor):
    q0 = vendor.q()
    traj = move(cell, q0, DQ, 1.5)
    vendor.send(traj, "first")
    vendor.wait_status("first", ("executing",))
    _moving(vendor)
    vendor.send(move(cell, vendor.q(), [0.01] * 6, 1.0), "second")
    st = vendor.wait_status("second", ("fault",))
    assert st["reason"]["check"] == "busy" and "first" in st["reason"]["message"]
    assert vendor.wait_status("first", ("done", "fault"))["state"] == "done"
    assert np.allclose(vendor.q(), q0 + DQ, atol=1e-9)


def test_a_controller_reporting_nan_joints_starts_nothing(cell, vendor):
    """A monitor packet whose joints are NaN is no position: the adapter refuses to start from it (the
    verifier's start check fails on a NaN too, it does not pass it)."""
    from scancell.cell.motion.verify import verify

    q0 = vendor.q()
    traj = move(cell, q0, DQ, 1.0)
    rep = verify(traj, cell.limits_vendor, cell, start_q=np.r_[q0[:5], np.nan], start_tol=1e-3)
    assert not rep.ok and rep.violations[0].kind == "start"
    with vendor.sim.lock:
        vendor.sim.q = np.r_[q0[:5], np.nan]
    eventually(lambda: vendor.robot.latest is not None and np.isnan(vendor.robot.latest["machinePos"][5]), 30,
               "a NaN in the monitor stream")
    vendor.send(traj, "nan")
    st = eventually(lambda: [s for s in vendor.status if s["state"] == "fault" and "no current state" in
                             (s.get("reason") or {}).get("message", "")], 30, "the refusal")[-1]
    assert st["reason"]["check"] == "controller" and vendor.sim.counts["points"] == 0
