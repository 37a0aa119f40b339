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
    assert worst < 0.01, worst
    assert [s for s in vendor.status if s.get("trajectory_id") == "good" and s["state"] == "executing"]
