"""ROS 2 mapping: the contract's JointState and JointTrajectory as ``sensor_msgs/msg/JointState`` and
``trajectory_msgs/msg/JointTrajectory`` (CDR, from ``rosbags``' type store), and a mirror that
republishes them on the Zenoh keys ``zenoh-bridge-ros2dds`` maps to ROS 2 topics.

One to one:

- ``JointState``: ``header.stamp`` = ``stamp_ns`` as (sec, nanosec), ``header.frame_id`` = ``""``
  (joint space), ``name``, ``position`` (rad), ``velocity`` (rad/s), ``effort`` (N m).
- ``JointTrajectory``: ``header.stamp`` = ``stamp_ns``, ``header.frame_id`` = ``""``, ``joint_names``,
  and one ``JointTrajectoryPoint`` per streaming sample: ``positions`` = q, ``velocities`` = qd,
  ``accelerations`` = qdd, ``effort`` empty, ``time_from_start`` = t. The spline itself (knots and
  control points) has no ROS 2 message; the samples are its evaluation at ``sample_period_s``.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

from scancell.schemas.messages import JointState, JointTrajectory

JOINT_STATE = "sensor_msgs/msg/JointState"
JOINT_TRAJECTORY = "trajectory_msgs/msg/JointTrajectory"
# Zenoh keys zenoh-bridge-ros2dds maps to the ROS 2 topics /{cell}/joint_states and /{cell}/joint_trajectory
KEYS = {JOINT_STATE: "{cell}/joint_states", JOINT_TRAJECTORY: "{cell}/joint_trajectory"}


@lru_cache(maxsize=1)
def typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


MAX_STAMP_NS = (2**31 - 1) * 10**9       # builtin_interfaces/Time.sec is int32: 2038-01-19


def _header(stamp_ns: int | None):
    t = typestore().types
    ns = int(stamp_ns or 0)
    if not 0 <= ns <= MAX_STAMP_NS:
        raise ValueError(f"stamp {ns} ns is outside ROS 2's Time (int32 seconds since 1970)")
    return t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000,
                                                                          nanosec=ns % 1_000_000_000), frame_id="")


def joint_state(msg: JointState):
    """The ROS 2 ``sensor_msgs/msg/JointState`` of a contract JointState."""
    return typestore().types[JOINT_STATE](header=_header(msg.stamp_ns), name=list(msg.name),
                                          position=np.asarray(msg.position, float),
                                          velocity=np.asarray(msg.velocity, float),
                                          effort=np.asarray(msg.effort, float))


def joint_trajectory(msg: JointTrajectory):
    """The ROS 2 ``trajectory_msgs/msg/JointTrajectory`` of a contract JointTrajectory (its samples)."""
    t = typestore().types
    Point, Duration = t["trajectory_msgs/msg/JointTrajectoryPoint"], t["builtin_interfaces/msg/Duration"]
    points = []
    for s in msg.samples:
        ns = int(round(float(s["t"]) * 1e9))
        points.append(Point(positions=np.asarray(s["q"], float), velocities=np.asarray(s["qd"], float),
                            accelerations=np.asarray(s["qdd"], float), effort=np.zeros(0),
                            time_from_start=Duration(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)))
    return t[JOINT_TRAJECTORY](header=_header(msg.stamp_ns), joint_names=list(msg.joint_names), points=points)


def to_cdr(ros_msg) -> bytes:
    return bytes(typestore().serialize_cdr(ros_msg, ros_msg.__msgtype__))


def from_cdr(data: bytes, typename: str):
    return typestore().deserialize_cdr(data, typename)


class Mirror:
    """Republishes the cell's joint states and trajectories as ROS 2 CDR on the keys a
    ``zenoh-bridge-ros2dds`` next to it maps to ROS 2 topics (``/{cell}/joint_states``, ...)."""

    def __init__(self, cell_id: str, session, log=lambda m: None):
        from scancell.schemas.keys import CellKeys

        self.session, self.log = session, log
        k = CellKeys(cell_id)
        self.keys = {name: key.format(cell=cell_id) for name, key in KEYS.items()}
        self.counts = {JOINT_STATE: 0, JOINT_TRAJECTORY: 0}
        self.keys_in = [k.joint_states, k.trajectory]
        self.subs = [session.declare_subscriber(k.joint_states, self._on_state),
                     session.declare_subscriber(k.trajectory, self._on_trajectory)]

    def _on_state(self, sample) -> None:
        try:
            msg = JointState.from_wire(sample.payload.to_bytes(), check=False)
        except Exception:  # noqa: BLE001 - what the contract refuses is not mirrored
            return
        self.session.put(self.keys[JOINT_STATE], to_cdr(joint_state(msg)))
        self.counts[JOINT_STATE] += 1

    def _on_trajectory(self, sample) -> None:
        try:
            msg = JointTrajectory.from_wire(sample.payload.to_bytes())
        except Exception:  # noqa: BLE001
            return
        self.session.put(self.keys[JOINT_TRAJECTORY], to_cdr(joint_trajectory(msg)))
        self.counts[JOINT_TRAJECTORY] += 1

    def watch(self, done, quiet_s: float, say) -> None:
        """Say when the first message arrives, and whenever nothing has for ``quiet_s`` (a wrong cell id, an
        account without the ros2 role, a router elsewhere): a mirror that receives nothing says why it may be."""
        import time

        seen, last, quiet_since = 0, -1, time.monotonic()
        while not done.wait(min(1.0, quiet_s)):
            n = sum(self.counts.values())
            if n != last:
                if seen == 0 and n > 0:
                    say(f"receiving: {self.counts}")
                seen, last, quiet_since = seen + (n > 0), n, time.monotonic()
            elif time.monotonic() - quiet_since >= quiet_s:
                say(f"nothing received for {quiet_s:g} s on {self.keys_in}: is the robot running, is this the "
                    "cell's id (--cell-id), and in a secure cell is this session the ros2 account "
                    "(--zenoh OUT/<cell>/ros2.json5)?")
                quiet_since = time.monotonic()

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()
