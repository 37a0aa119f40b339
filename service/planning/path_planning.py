"""Collision-free joint-space connections: straight when certified free, else OMPL's RRT*.

Validity of a state is coal clearance >= ``clearance_m`` (the cell margin plus a planning slack);
OMPL validates motions at ``resolution_rad``. RRT* ends on the quality of its path (no shortening
by ``converge_ratio`` over ``converge_iterations``, or within that ratio of the straight joint
distance) or at ``max_iterations``, never on a clock alone, and OMPL's sampling is re-seeded for
every solve: the same transition on the same cell gives the same path on any machine under any
load (the wall-clock budget stays as an upper bound). The path is then shortcut lightly
(PathSimplifier's rope shortcut and vertex reduction).
Every resulting segment is then certified for all s by conservative advancement
(:meth:`cell.collision.CollisionWorkspace.certify_segment`), and the path is densified so that no
via-point step exceeds ``max_step_rad``; each segment carries its certified clearance, which bounds
how far the spline may stray from it.
"""
from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from scancell.schemas.errors import ErrorCode, PlanError
from scancell.service.planning.termination import NEVER, Termination

if TYPE_CHECKING:
    from scancell.cell.model import CellModel



@dataclass(frozen=True)
class PlannerSettings:
    """RRT* settings of one plan, from the cell's :class:`scancell.cell.config.PlanningConfig`."""

    time_budget_s: float          # wall clock per transition: an upper bound only
    range_rad: float
    resolution_rad: float
    clearance_m: float            # the cell's margin plus the planning slack
    max_step_rad: float
    box_pads_rad: tuple
    seed: int
    max_iterations: int           # per sampling box
    converge_iterations: int
    converge_ratio: float

    @staticmethod
    def from_cell(cell: CellModel) -> PlannerSettings:
        d = cell.config.planning
        return PlannerSettings(d.rrt_time_budget_s, d.rrt_range_rad, d.motion_resolution_rad,
                               cell.config.collision_margin_m + d.planning_slack_m, d.max_via_step_rad,
                               d.rrt_box_pads_rad, d.rrt_seed, d.rrt_max_iterations, d.rrt_converge_iterations,
                               d.rrt_converge_ratio)


@dataclass(frozen=True)
class Connection:
    """Via-points (k, 6) from start to goal inclusive; per segment and checked pair the certified
    clearance (k-1, pairs); ``clearance_m`` (k-1,) is its minimum over pairs."""

    Q: np.ndarray
    pair_clearance_m: np.ndarray
    method: str                 # straight | rrtstar | rrtconnect (when RRT* found nothing in its budget)
    planning_ms: float
    states_checked: int

    @property
    def clearance_m(self) -> np.ndarray:
        return self.pair_clearance_m.min(axis=1)


def densify(Q: np.ndarray, max_step: float) -> np.ndarray:
    out = [Q[0]]
    for a, b in zip(Q[:-1], Q[1:]):
        k = max(1, int(np.ceil(np.abs(b - a).max() / max_step)))
        for i in range(1, k + 1):
            out.append(a + (b - a) * i / k)
    return np.array(out)


def certify_path(ws, Q: np.ndarray, required_m: float, tol_m: float = 2e-3) -> tuple[bool, np.ndarray, int]:
    """Per segment and pair the certified clearance (k-1, pairs) of the polyline Q (k, 6); a pair's
    bound is refined until within ``tol_m`` of its sampled distance (or 6 cm clear)."""
    lbs, total, ok = [], 0, True
    d = [ws.collision.pair_distances(q) for q in Q]
    total = len(Q)
    for i, (a, b) in enumerate(zip(Q[:-1], Q[1:])):
        good, lb, n = ws.collision.certify_segment(a, b, required_m, tol_m=tol_m, da=d[i], db=d[i + 1])
        lbs.append(lb)
        total += n
        ok &= good
        if not good:
            break
    return ok, np.array(lbs), total


_OMPL = threading.Lock()      # OMPL's seed sequence is one per process: one solve at a time


def _seed_ompl(seed: int) -> None:
    """Rewind OMPL's process-wide seed sequence, so that the samplers a solve allocates draw the same
    numbers as in every other solve. OMPL keeps the first seed it was given and restarts its sequence
    from it on every later ``setSeed`` (complaining at error level, hence the silence around it)."""
    from ompl import util as ou

    ou.setLogLevel(ou.LOG_NONE)
    ou.RNG.setSeed(int(seed) & 0x7FFFFFFF or 1)
    ou.setLogLevel(ou.LOG_WARN)


class _Converged:
    """RRT*'s stopping rule: the best path within ``ratio`` of the straight joint distance, or no
    shortening by ``ratio`` over ``window`` iterations, or ``cap`` iterations; and the plan's own
    termination. Evaluated by OMPL once per iteration."""

    def __init__(self, planner, lower: float, settings: PlannerSettings, termination: Termination) -> None:
        self.planner, self.lower, self.termination = planner, lower, termination
        self.ratio, self.window, self.cap = settings.converge_ratio, settings.converge_iterations, settings.max_iterations
        self.best, self.at = np.inf, 0

    def __call__(self) -> bool:
        it = self.planner.numIterations()
        if it >= self.cap or self.termination.expired:
            return True
        cost = self.planner.bestCost().value()
        if not np.isfinite(cost):
            return False
        if cost < self.best * (1.0 - self.ratio):
            self.best, self.at = cost, it
        return cost <= self.lower * (1.0 + self.ratio) or it - self.at >= self.window


def rrt_star(cell: CellModel, ws, qa: np.ndarray, qb: np.ndarray, settings: PlannerSettings, ranges: np.ndarray,
             label: str, planners: tuple[str, ...] = ("RRTstar", "RRTConnect"),
             termination: Termination = NEVER) -> tuple[np.ndarray, int, str]:
    """OMPL RRT* in joint space; returns the shortcut path (k, 6), the number of validity checks and
    the planner that found it.

    The sampling box grows over attempts (``settings.box_pads_rad`` around the two configurations):
    a tight box finds the usual detour quickly, a wide one the rare long way round. In each box RRT*
    runs until :class:`_Converged`; when it has no path by then (one tree may miss a narrow approach
    to the goal) OMPL's bidirectional RRT-Connect runs to its first path or the same work, counted
    in validity checks, before the box is widened. Every attempt also ends within its share of the
    wall-clock budget and as soon as the plan's termination expires (deadline or cancellation).
    """
    with _OMPL:
        return _solve(cell, ws, np.asarray(qa, float), np.asarray(qb, float), settings, ranges, label,
                      planners, termination)


def _solve(cell: CellModel, ws, qa, qb, settings, ranges, label, planners, termination):
    from ompl import base as ob
    from ompl import geometric as og

    n = len(qa)
    counter = [0]
    q = np.empty(n)
    # the ends may sit closer than the planning clearance (scan poses near a fixture): relax to them
    ends = min(ws.collision.min_distance(qa), ws.collision.min_distance(qb))
    required = max(min(settings.clearance_m, ends - 1e-4), cell.config.collision_margin_m)

    def valid(state) -> bool:
        counter[0] += 1
        for j in range(n):
            q[j] = state[j]
        return ws.collision.has_clearance(q, required)

    share = settings.time_budget_s / (len(settings.box_pads_rad) * len(planners))
    lower = float(np.linalg.norm(qb - qa))
    work = [0]
    for pad in settings.box_pads_rad:
        lo = np.maximum(np.minimum(qa, qb) - pad, ranges[:, 0])
        hi = np.minimum(np.maximum(qa, qb) + pad, ranges[:, 1])
        for name in planners:
            termination.check("path_planning")
            _seed_ompl(settings.seed)
            space = ob.RealVectorStateSpace(n)
            bounds = ob.RealVectorBounds(n)
            for j in range(n):
                bounds.setLow(j, float(lo[j]))
                bounds.setHigh(j, float(hi[j]))
            space.setBounds(bounds)
            si = ob.SpaceInformation(space)
            si.setStateValidityChecker(valid)
            si.setStateValidityCheckingResolution(settings.resolution_rad / space.getMaximumExtent())
            si.setup()
            start, goal = space.allocState(), space.allocState()
            for j in range(n):
                start[j], goal[j] = float(qa[j]), float(qb[j])
            pdef = ob.ProblemDefinition(si)
            pdef.setStartAndGoalStates(start, goal)
            pdef.setOptimizationObjective(ob.PathLengthOptimizationObjective(si))
            planner = getattr(og, name)(si)
            planner.setRange(min(settings.range_rad, pad / 2.0))
            if hasattr(planner, "setGoalBias"):
                planner.setGoalBias(0.3)
            planner.setProblemDefinition(pdef)
            planner.setup()
            checks0 = counter[0]
            rule: Callable[[], bool]
            if name == "RRTstar":
                rule = _Converged(planner, lower, settings, termination)
            else:
                cap = checks0 + max(work[0], 1000)

                def checks_spent(cap=cap) -> bool:
                    return counter[0] >= cap or termination.expired

                rule = checks_spent
            until = ob.plannerOrTerminationCondition(ob.timedPlannerTerminationCondition(share),
                                                     ob.PlannerTerminationCondition(rule))
            if name != "RRTstar":        # a feasibility planner: its first path
                until = ob.plannerOrTerminationCondition(until, ob.exactSolnPlannerTerminationCondition(pdef))
            planner.solve(until)
            work[0] = counter[0] - checks0
            if pdef.hasExactSolution():
                path = pdef.getSolutionPath()
                simplifier = og.PathSimplifier(si)
                simplifier.ropeShortcutPath(path)
                simplifier.reduceVertices(path)
                out = np.array([[path.getState(i)[j] for j in range(n)] for i in range(path.getStateCount())])
                return out, counter[0], name.lower()
    termination.check("path_planning")
    raise PlanError(ErrorCode.NO_PATH, f"no collision-free path for {label}: {' and '.join(planners)} found none in "
                    f"{len(settings.box_pads_rad)} sampling boxes up to {max(settings.box_pads_rad):g} rad around "
                    f"the ends (clearance {required:.3f} m, at most {settings.max_iterations} RRT* iterations and "
                    f"{settings.time_budget_s:g} s)",
                    {"transition": label, "budget_s": settings.time_budget_s, "states_checked": counter[0],
                     "max_iterations": settings.max_iterations})


def connect(cell: CellModel, ws, qa: np.ndarray, qb: np.ndarray, settings: PlannerSettings, ranges: np.ndarray,
            label: str, termination: Termination = NEVER) -> Connection:
    """Connect two configurations collision-free; straight joint motion when it is certified free."""
    t0 = time.perf_counter()
    qa, qb = np.asarray(qa, float), np.asarray(qb, float)
    margin = cell.config.collision_margin_m
    for q, where in ((qa, "start"), (qb, "goal")):
        contact = ws.collision.first_contact(q)
        if contact is not None:
            raise PlanError(ErrorCode.IN_COLLISION, f"the {where} of {label} is in collision: {contact.body_a} "
                            f"touches {contact.body_b}", {"transition": label, "bodies": [contact.body_a, contact.body_b]})
    ok, _, checks = certify_path(ws, np.stack([qa, qb]), settings.clearance_m)
    if ok:
        Q = densify(np.stack([qa, qb]), settings.max_step_rad)
        ok2, lbs, n2 = certify_path(ws, Q, margin)
        return Connection(Q, lbs, "straight", (time.perf_counter() - t0) * 1e3, checks + n2)
    path, n_rrt, method = rrt_star(cell, ws, qa, qb, settings, ranges, label, termination=termination)
    Q = densify(path, settings.max_step_rad)
    ok, lbs, n2 = certify_path(ws, Q, margin)
    if not ok:
        raise PlanError(ErrorCode.NO_PATH, f"the {method} path for {label} could not be certified collision-free "
                        f"with {margin} m clearance", {"transition": label, "min_clearance_m": float(lbs.min())})
    return Connection(Q, lbs, method, (time.perf_counter() - t0) * 1e3, checks + n_rrt + n2)
