"""Deadlines and cancellation as one termination object, honoured inside the optimiser."""
import threading
import time

import pytest

from scancell.schemas.errors import ErrorCode, PlanError
from scancell.service.planning.optimize import nsga2, time_optimal
from scancell.service.planning.termination import Termination
from scancell.service.reports.paper import paper_settings
from tests.conftest import PAPER


def test_check_names_the_cause_and_the_stage():
    Termination(10.0).check("waypoints")
    with pytest.raises(PlanError) as exc:
        Termination(0.0).check("waypoints")
    assert exc.value.code is ErrorCode.TIMEOUT and exc.value.details["stage"] == "waypoints"
    ev = threading.Event()
    ev.set()
    with pytest.raises(PlanError) as exc:
        Termination(None, ev).check("optimise")
    assert exc.value.code is ErrorCode.SHUTTING_DOWN


def test_nsga2_stops_at_the_deadline_not_after_its_generations(paper_problem):
    fastest = time_optimal(paper_problem)
    settings = paper_settings(PAPER, population=20, generations=100_000)      # many minutes of work
    t0 = time.perf_counter()
    with pytest.raises(PlanError) as exc:
        nsga2(paper_problem, settings, fastest=fastest, termination=Termination(0.5))
    assert exc.value.code is ErrorCode.TIMEOUT
    assert time.perf_counter() - t0 < 30.0        # the deadline's 0.5 s and a generation, however busy the machine


def test_cancellation_stops_a_running_optimisation(paper_problem):
    fastest = time_optimal(paper_problem)
    cancel = threading.Event()
    threading.Timer(0.3, cancel.set).start()
    with pytest.raises(PlanError) as exc:
        nsga2(paper_problem, paper_settings(PAPER, population=20, generations=5000), fastest=fastest,
              termination=Termination(None, cancel))
    assert exc.value.code is ErrorCode.SHUTTING_DOWN


def _long_rrt(cell, ws, termination):
    """RRT* told never to converge (it would use all of 40 s and 10^9 iterations)."""
    import dataclasses

    import numpy as np

    from scancell.service.planning.path_planning import PlannerSettings, rrt_star

    settings = dataclasses.replace(PlannerSettings.from_cell(cell), time_budget_s=40.0, box_pads_rad=(0.5,),
                                   max_iterations=10**9, converge_iterations=10**9, converge_ratio=1e-9)
    qa = np.array(cell.robot.home_q, float)
    qb = qa + np.array([0.3, -0.2, 0.2, 0.1, 0.2, 0.1])
    ranges = np.asarray(cell.limits_vendor.position_rad, float)
    t0 = time.perf_counter()
    try:
        rrt_star(cell, ws, qa, qb, settings, ranges, "long", planners=("RRTstar",), termination=termination)
        code = None
    except PlanError as exc:
        code = exc.code
    return time.perf_counter() - t0, code


def test_a_single_rrt_star_solve_ends_at_the_deadline(cell, ws):
    seconds, code = _long_rrt(cell, ws, Termination(0.5))
    assert seconds < 2.0 and code in (None, ErrorCode.TIMEOUT)


def test_a_single_rrt_star_solve_ends_when_cancelled(cell, ws):
    cancel = threading.Event()
    threading.Timer(0.3, cancel.set).start()
    seconds, code = _long_rrt(cell, ws, Termination(None, cancel))
    assert seconds < 2.0 and code in (None, ErrorCode.SHUTTING_DOWN)


def test_the_time_optimal_anchor_stops_between_iterations(paper_problem):
    cancel = threading.Event()
    cancel.set()
    with pytest.raises(PlanError) as exc:
        time_optimal(paper_problem, termination=Termination(None, cancel))
    assert exc.value.code is ErrorCode.SHUTTING_DOWN
