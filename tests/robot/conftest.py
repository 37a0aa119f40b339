"""The EC66 adapter's rig: the simulated controller behind the vendor's protocol on loopback TCP, the
adapter on a real loopback Zenoh pair, and a client session that sends trajectories and stops."""
import json
from dataclasses import replace

import numpy as np
import pytest
import zenoh

from scancell.cell.motion.trajectory import Trajectory
from scancell.robot.ec66 import EC66Robot
from scancell.scanner_sim.ec_controller import EliteControllerSim
from scancell.schemas.transport.session import wait_alive, wait_subscribed, zenoh_config
from tests.helpers import eventually, free_port


class VendorRig:
    def __init__(self, cell, timeout_periods=60, speed_scale=1.0, **sim):
        self.cell = cell
        self.sim = EliteControllerSim(cell, cmd_port=0, monitor_port=0, **sim)
        # a generous link timeout: a busy machine may not run the simulated controller every 8 ms
        self.cfg = replace(cell.config.controller, kind="elite", host="127.0.0.1", cmd_port=self.sim.cmd_port,
                           monitor_port=self.sim.monitor_port, monitor_timeout_periods=timeout_periods)
        ep = f"tcp/127.0.0.1:{free_port()}"
        self.a = zenoh.open(zenoh_config(listen=[ep]))
        self.b = zenoh.open(zenoh_config(connect=[ep]))
        self.log: list[str] = []
        self.robot = EC66Robot(cell, self.a, self.cfg, speed_scale=speed_scale, log=self.log.append)
        self.states, self.status = [], []
        self.s1 = self.b.declare_subscriber("scancell/cell1/robot/joint_states",
                                            lambda s: self.states.append(json.loads(s.payload.to_bytes())))
        self.s2 = self.b.declare_subscriber("scancell/cell1/robot/status",
                                            lambda s: self.status.append(json.loads(s.payload.to_bytes())))
        self.pub = self.b.declare_publisher("scancell/cell1/robot/trajectory",
                                            congestion_control=zenoh.CongestionControl.BLOCK)
        self.stop_pub = self.b.declare_publisher("scancell/cell1/robot/stop",
                                                 congestion_control=zenoh.CongestionControl.BLOCK)
        wait_alive(self.b, "cell1", {"robot"}, 60)
        eventually(lambda: self.pub.matching_status.matching, 60, "the robot's trajectory subscription")
        eventually(lambda: self.stop_pub.matching_status.matching, 60, "the robot's stop subscription")
        wait_subscribed(self.a, "scancell/cell1/robot/joint_states")
        wait_subscribed(self.a, "scancell/cell1/robot/status")
        eventually(lambda: self.robot.latest is not None, 60, "the controller's first monitor packet")

    def q(self) -> np.ndarray:
        with self.sim.lock:
            return self.sim.q.copy()

    def send(self, traj: Trajectory, tid: str):
        msg = traj.to_message(tid, "t", [f"joint{i}" for i in range(1, 7)], 0.05)
        self.pub.put(msg.to_wire())

    def stop(self):
        self.stop_pub.put(b"{}")

    def wait_status(self, tid, states, timeout=60):
        hit = eventually(lambda: [s for s in self.status if s.get("trajectory_id") == tid and s["state"] in states],
                         timeout, f"{states} for {tid} (last: {self.status[-3:]}, log: {self.log[-3:]})")
        return hit[-1]

    def wait_fault(self, fault, timeout=60):
        return eventually(lambda: [s for s in self.status if s["state"] == "fault"
                                   and (s.get("reason") or {}).get("fault") == fault], timeout,
                          f"a {fault} fault (last: {self.status[-3:]}, log: {self.log[-3:]})")[-1]

    def wait_rest(self, timeout=30):
        from scancell.schemas.elite import RobotState
        eventually(lambda: self.sim.state != RobotState.PLAY and not np.any(self.sim.qd), timeout, "the arm at rest")

    def close(self):
        self.robot.close()
        self.b.close()
        self.a.close()
        self.sim.close()


def move(cell, q_from, dq, T):
    return Trajectory.through(np.stack([q_from, q_from + np.asarray(dq)]), np.array([T]))


@pytest.fixture
def vendor(cell):
    r = VendorRig(cell)
    yield r
    r.close()
