"""The simulated EC66 controller driven by the vendor's own SDK, unmodified (elirobots 0.0.7), through real
TCP sockets on loopback; and hostile input on its command port."""
import json
import socket
import time

import numpy as np
import pytest

from scancell.scanner_sim.ec_controller import EliteControllerSim
from scancell.schemas import elite
from tests.helpers import eventually


@pytest.fixture
def sim(cell):
    s = EliteControllerSim(cell, cmd_port=0, monitor_port=0)
    yield s
    s.close()


@pytest.fixture
def sdk(sim):
    from elite import EC

    ec = EC(ip="127.0.0.1")
    ec.logger.remove()                          # the SDK's own logger to stderr: quiet in the suite
    ec.connect_ETController("127.0.0.1", sim.cmd_port)
    ec._PORT = sim.monitor_port                 # the SDK's monitor port, an attribute of its class
    yield ec
    ec.disconnect_ETController()


def test_the_sdk_reads_the_state_and_the_monitor_stream(cell, sim, sdk):
    assert sdk.mode == sdk.RobotMode.REMOTE and sdk.state == sdk.RobotState.STOP
    assert sdk.servo_status is True and sdk.estop_status == 0 and sdk.is_collision == 0
    assert "v3" in sdk.soft_version
    assert np.allclose(np.radians(sdk.current_joint[:6]), cell.robot.home_q, atol=1e-12)
    sdk.monitor_thread_run()
    eventually(lambda: sdk._monitor_recv_flag and sdk._tt > 3, 30, "monitor packets through the SDK")
    info = sdk.monitor_info
    assert info.MessageSize == elite.PACKET_SIZE and info.robotMode == 2 and info.robotState == 0
    assert np.allclose(np.radians(info.machinePos[:6]), sim.q, atol=1e-12)
    assert abs(info.TimeStamp / 1e3 - time.time()) < 5
    sdk.monitor_thread_stop()


def test_the_sdk_streams_a_motion_by_transparent_transmission(cell, sim, sdk):
    """TT_init, then points at the period from the SDK: the arm follows them one lookahead late and ends at
    rest on the last; e-stop, alarm and servo state read back through the SDK's own calls."""
    assert sdk.TT_init(t=8, lookahead=100, smoothness=0.1) is True and sdk.TT_state == 1
    q0 = np.degrees(np.array(cell.robot.home_q))
    n = 150
    t0 = time.monotonic()
    for k in range(n):
        q = q0.copy()
        q[0] += 8.0 * (1 - np.cos(np.pi * k / (n - 1))) / 2
        assert sdk.TT_add_joint(q.tolist()) is True
        time.sleep(max(0.0, t0 + 0.008 * (k + 1) - time.monotonic()))
    eventually(lambda: sdk.state == sdk.RobotState.STOP and abs(sdk.current_joint[0] - (q0[0] + 8.0)) < 1e-6, 30,
               f"the arm at rest on the last point ({sim.alarms}, {sdk.current_joint[:2]}, {sdk.state})")
    t, q = sim.executed()
    assert len(t) > 0.9 * n * 8 and np.all(np.diff(t) > 0)
    sim.press_estop()
    assert sdk.estop_status == 1 and sdk.state == sdk.RobotState.ESTOP and sdk.servo_status is False
    assert 1001 in sdk.alarm_info
    assert sdk.TT_add_joint(q0.tolist())[0] is False          # refused, with the controller's text
    sim.release_estop()
    assert sdk.clear_alarm() is True and sdk.state == sdk.RobotState.STOP
    assert sdk.set_servo_status(1) is True and sdk.servo_status is True


def test_hostile_lines_get_errors_and_the_controller_serves_on(sim):
    s = socket.create_connection(("127.0.0.1", sim.cmd_port), timeout=10)
    f = s.makefile("rb")
    lines = [b"not json", b"[1,2,3]", b'{"method": 5, "id": 1}', b'{"method": "getRobotState", "params": "x", "id": 2}',
             b'{"method": "nope", "id": 3}', b'{"method": "tt_put_servo_joint_to_buf", "params": {"targetPos": [1]}, '
             b'"id": 4}', b'{"method": "transparent_transmission_init", "params": {"t": 1, "lookahead": 5, '
             b'"smoothness": 2}, "id": 5}', b'{"method": "tt_put_servo_joint_to_buf", "params": {"targetPos": '
             b'[0, 0, 0, 0, 0, 1e400]}, "id": 6}']
    for line in lines:
        s.sendall(line + b"\n")
        rep = json.loads(f.readline())
        assert "error" in rep and rep["error"]["message"], (line, rep)
    s.sendall(elite.request_line("getRobotState", None, 9))
    assert elite.parse_reply(f.readline()).result == 0
    assert sim.counts["points"] == 0 and not np.any(sim.qd)
    s.close()
