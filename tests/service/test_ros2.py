"""The ROS 2 mapping by a CDR round trip (rosbags' ROS 2 type store), and the mirror through Zenoh."""
import time

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from scancell.cell.motion.trajectory import Trajectory
from scancell.schemas.messages import JointState
from scancell.schemas.transport.session import wait_subscribed
from scancell.service import ros2
from tests.conftest import PAPER_VIA_POINTS
from tests.helpers import LoopbackPair, eventually

NAMES = [f"joint{i}" for i in range(1, 7)]
finite = st.floats(-1e3, 1e3, allow_nan=False)


@settings(max_examples=100, deadline=None, derandomize=True)
@given(st.integers(0, ros2.MAX_STAMP_NS), st.lists(finite, min_size=18, max_size=18))
def test_a_joint_state_survives_cdr_exactly(stamp_ns, v):
    msg = JointState(stamp_ns, NAMES, v[:6], v[6:12], v[12:])
    back = ros2.from_cdr(ros2.to_cdr(ros2.joint_state(msg)), ros2.JOINT_STATE)
    assert back.header.stamp.sec * 10**9 + back.header.stamp.nanosec == stamp_ns and back.header.frame_id == ""
    assert back.name == NAMES
    assert np.array_equal(back.position, v[:6]) and np.array_equal(back.velocity, v[6:12])
    assert np.array_equal(back.effort, v[12:])


def test_a_stamp_ros_2_cannot_carry_is_refused_not_wrapped():
    import pytest

    with pytest.raises(ValueError, match="int32"):
        ros2.joint_state(JointState(ros2.MAX_STAMP_NS + 10**9, NAMES, [0.0] * 6, [0.0] * 6, [0.0] * 6))


def test_a_trajectory_maps_to_one_point_per_sample(cell):
    traj = Trajectory.through(PAPER_VIA_POINTS[:4], [1.5, 2.0, 1.0])
    msg = traj.to_message("t-1", "task", cell.joint_names, 0.05, stamp_ns=1_800_000_000_123_456_789)
    back = ros2.from_cdr(ros2.to_cdr(ros2.joint_trajectory(msg)), ros2.JOINT_TRAJECTORY)
    assert back.joint_names == list(cell.joint_names) and len(back.points) == len(msg.samples)
    assert (back.header.stamp.sec, back.header.stamp.nanosec) == (1_800_000_000, 123_456_789)
    for p, s in zip(back.points, msg.samples):
        assert abs(p.time_from_start.sec + p.time_from_start.nanosec * 1e-9 - s["t"]) < 1e-9
        assert np.array_equal(p.positions, s["q"]) and np.array_equal(p.accelerations, s["qdd"])


def test_the_mirror_republishes_cdr_where_a_ros2_bridge_maps_topics(cell):
    net = LoopbackPair()
    mirror = ros2.Mirror("cell1", net.server)
    got = []
    sub = net.client.declare_subscriber("cell1/joint_states", lambda s: got.append(s.payload.to_bytes()))
    try:
        wait_subscribed(net.client, "scancell/cell1/robot/joint_states")
        msg = JointState(time.time_ns(), NAMES, [0.1] * 6, [0.0] * 6, [1.0] * 6)
        net.client.put("scancell/cell1/robot/joint_states", msg.to_wire())
        eventually(lambda: got, 60, "the CDR joint state")
        back = ros2.from_cdr(got[0], ros2.JOINT_STATE)
        assert back.name == NAMES and np.allclose(back.position, 0.1)
    finally:
        sub.undeclare()
        mirror.close()
        net.close()
