"""The simulated controller's rig: a robot on a real loopback Zenoh pair and a client session."""
import json

import numpy as np
import pytest
import zenoh

from scancell.cell.motion.trajectory import Trajectory
from scancell.scanner_sim.robot import RobotSimulator
from scancell.schemas.transport.session import wait_alive, wait_subscribed, zenoh_config
from tests.helpers import eventually, free_port


class Rig:
    def __init__(self, cell, speed=40.0, max_state_hz=None):
        ep = f"tcp/127.0.0.1:{free_port()}"
        self.a = zenoh.open(zenoh_config(listen=[ep]))
        self.b = zenoh.open(zenoh_config(connect=[ep]))
        self.robot = RobotSimulator(cell, self.a, speed=speed, max_state_hz=max_state_hz)
        self.states, self.status = [], []
        self.s1 = self.b.declare_subscriber("scancell/cell1/robot/joint_states",
                                            lambda s: self.states.append(json.loads(s.payload.to_bytes())))
        self.s2 = self.b.declare_subscriber("scancell/cell1/robot/status",
                                            lambda s: self.status.append(json.loads(s.payload.to_bytes())))
        # blocking, as the planner publishes trajectories (the default, DROP, loses one on a busy machine)
        self.pub = self.b.declare_publisher("scancell/cell1/robot/trajectory",
                                            congestion_control=zenoh.CongestionControl.BLOCK)
        wait_alive(self.b, "cell1", {"robot"}, 60)
        eventually(lambda: self.pub.matching_status.matching, 60, "the robot's trajectory subscription")
        wait_subscribed(self.a, "scancell/cell1/robot/joint_states")
        wait_subscribed(self.a, "scancell/cell1/robot/status")

    def send(self, traj: Trajectory, tid: str):
        msg = traj.to_message(tid, "t", [f"joint{i}" for i in range(1, 7)], 0.05)
        self.pub.put(msg.to_wire())

    def wait_status(self, tid, states, timeout=60):
        hit = eventually(lambda: [s for s in self.status if s.get("trajectory_id") == tid and s["state"] in states],
                         timeout, f"{states} for {tid} (last: {self.status[-3:]})")
        return hit[-1]

    def wait_states(self, n0: int, more: int = 3) -> None:
        """Until ``more`` joint states after index n0 have arrived (the arm's state, observed, not slept on)."""
        eventually(lambda: len(self.states) >= n0 + more, 60, f"{more} more joint states")

    def close(self):
        self.robot.close()
        self.b.close()
        self.a.close()


@pytest.fixture(scope="module")
def rig(cell):
    r = Rig(cell)
    yield r
    r.close()


def home(cell):
    return np.array(cell.robot.home_q)
