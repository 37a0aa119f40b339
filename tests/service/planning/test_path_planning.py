"""RRT* ends on the quality of its path, not on a clock, and the same transition plans the same path."""
import dataclasses
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from scancell.schemas.errors import ErrorCode, PlanError
from scancell.service.planning.path_planning import PlannerSettings, connect, rrt_star
from tests.service.planning.test_plan import q_above


@pytest.fixture(scope="module")
def bridge(cell):
    return q_above(cell, 0.4, 0.3), q_above(cell, 0.6, 0.3)


def ranges(cell):
    return np.asarray(cell.limits_vendor.position_rad, float)


def test_rrt_star_stops_when_its_path_stops_shortening_not_at_the_budget(cell, ws, bridge):
    settings = dataclasses.replace(PlannerSettings.from_cell(cell), time_budget_s=120.0)
    t0 = time.perf_counter()
    path, checks, method = rrt_star(cell, ws, *bridge, settings, ranges(cell), "bridge")
    seconds = time.perf_counter() - t0
    assert method == "rrtstar" and seconds < 20.0, (method, seconds)
    assert np.allclose(path[0], bridge[0]) and np.allclose(path[-1], bridge[1]) and checks > 0
    assert all(ws.collision.has_clearance(q, cell.config.collision_margin_m) for q in path)


def test_the_same_transition_plans_the_same_path_under_load(cell, ws, bridge):
    """Run twice, the second time with a thread burning CPU beside it: a clock-bound planner would
    sample less and return another path."""
    settings = PlannerSettings.from_cell(cell)
    first = connect(cell, ws, *bridge, settings, ranges(cell), "bridge")
    stop = threading.Event()

    def burn():
        x = np.random.default_rng(0).random((300, 300))
        while not stop.is_set():
            x = x @ x / 300.0

    burners = [threading.Thread(target=burn) for _ in range(2)]
    for b in burners:
        b.start()
    try:
        again = connect(cell, ws, *bridge, settings, ranges(cell), "bridge")
    finally:
        stop.set()
        for b in burners:
            b.join()
    assert first.method == again.method != "straight"
    assert np.array_equal(first.Q, again.Q) and first.states_checked == again.states_checked


def test_the_same_transition_plans_the_same_path_in_another_process(cell, ws, bridge):
    """OMPL's seed sequence is per process: a fresh process (another worker, a restarted service)
    gives the same path bit for bit."""
    settings = PlannerSettings.from_cell(cell)
    here = connect(cell, ws, *bridge, settings, ranges(cell), "bridge").Q
    code = ("import numpy as np, sys\n"
            "from scancell.cell import model\n"
            "from scancell.service.planning.path_planning import PlannerSettings, connect\n"
            "from tests.service.planning.test_plan import q_above\n"
            "cell = model.load()\n"
            "qa, qb = q_above(cell, 0.4, 0.3), q_above(cell, 0.6, 0.3)\n"
            "Q = connect(cell, cell.workspace(), qa, qb, PlannerSettings.from_cell(cell),"
            " np.asarray(cell.limits_vendor.position_rad, float), 'bridge').Q\n"
            "sys.stdout.write(Q.tobytes().hex())\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert bytes.fromhex(out.stdout) == here.tobytes()


def test_no_path_within_the_work_bound_is_a_structured_error(cell, ws, bridge):
    settings = dataclasses.replace(PlannerSettings.from_cell(cell), max_iterations=1, box_pads_rad=(0.05,))
    with pytest.raises(PlanError) as exc:
        rrt_star(cell, ws, *bridge, settings, ranges(cell), "bridge", planners=("RRTstar",))
    assert exc.value.code is ErrorCode.NO_PATH
    assert exc.value.details["transition"] == "bridge" and exc.value.details["max_iterations"] == 1
    assert "RRTstar" in exc.value.message and "0.05 rad" in exc.value.message


def test_the_same_task_plans_the_same_via_points_and_candidates(cell, bridge):
    from scancell.service.planning.plan import plan

    task = {"task_id": "twice", "waypoints": {"joints": [bridge[0].tolist(), bridge[1].tolist(), bridge[0].tolist()]},
            "optimizer": {"population": 12, "generations": 4, "seed": 2}}
    a, b = plan(dict(task), cell), plan(dict(task), cell)
    assert np.array_equal(a.via_points, b.via_points)
    assert [c.durations_s.tolist() for c in a.candidates] == [c.durations_s.tolist() for c in b.candidates]
