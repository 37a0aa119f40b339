"""The planning pipeline as one pure facade: ``plan(task, cell) -> PlanResult``.

Stages (timed separately): task validation; waypoints (scan passes or tool poses through the IK,
branch held per pass); connections (straight when certified free, else RRT*); timing optimisation
(NSGA-II or weighted sum) with the kinematic, torque, collision-tube and scan-speed constraints;
independent verification of the recommended candidate; decision.
"""
from __future__ import annotations

import base64
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from scancell.cell.geometry import coverage as cov
from scancell.cell.limits import JointLimits
from scancell.cell.motion.verify import MAX_DURATION_S, simplify_path
from scancell.schemas.errors import ErrorCode, PlanError
from scancell.schemas.messages import Stage
from scancell.schemas.results import PassPlan, PlanResult, ScanSummary, Segments, Verification
from scancell.schemas.task import JointWaypoints, ScanSpec, ScanTask, parse
from scancell.service.planning import decision
from scancell.service.planning.candidate import (
    candidates_from,
    chosen_trajectory,
    pass_specs,
    trajectory_message,
    verify_candidate,
)
from scancell.service.planning.constraints import ClearanceTube, PassSpeedCeiling, PassTracking
from scancell.service.planning.energy import energy_model
from scancell.service.planning.optimize import (
    Algorithm,
    OptimizerSettings,
    optimise,
    rest_to_rest_estimate,
    time_optimal,
)
from scancell.service.planning.path_planning import PlannerSettings
from scancell.service.planning.route import PLANNED_SHARE, Route, check_joints, free_or_connect, given_legs, scan_route
from scancell.service.planning.scan_path import ScanPlan
from scancell.service.planning.termination import NEVER, Termination
from scancell.service.planning.timing import TimingProblem, VariableMap
from scancell.service.planning.waypoints import solve_chain

if TYPE_CHECKING:
    from scancell.cell.model import CellModel


Progress = Callable[[Stage, dict], None]      # the stage (a Stage member) and what it reports

__all__ = ["Progress", "TaskContext", "candidates_from", "chosen_trajectory", "pass_specs", "plan", "resolve_limits", "task_cell",
           "trajectory_message", "verify_candidate"]


class _Timer:
    def __init__(self):
        self.ms: dict = {}
        self._t = time.perf_counter()

    def lap(self, name: str) -> None:
        now = time.perf_counter()
        self.ms[name] = self.ms.get(name, 0.0) + (now - self._t) * 1e3
        self._t = now


def resolve_limits(task: ScanTask, cell: CellModel) -> JointLimits:
    profile = task.limits.profile or cell.config.default_limits
    base = cell.limits_paper if profile == "paper" else cell.limits_vendor
    over = task.limits.overrides
    vendor = cell.limits_vendor
    caps = {"velocity_rad_s": vendor.velocity_rad_s, "acceleration_rad_s2": vendor.acceleration_rad_s2,
            "jerk_rad_s3": vendor.jerk_rad_s3, "torque_nm": vendor.torque_nm}
    for k, values in over.items():
        v = np.asarray(values, float)
        if np.any(v > caps[k] * (1 + 1e-9)):
            j = int(np.argmax(v - caps[k]))
            raise PlanError(ErrorCode.INVALID_REQUEST, f"limits.{k}[{j}] = {v[j]:g} exceeds the arm's limit "
                            f"{caps[k][j]:g}; a task may only tighten limits", {"field": f"limits.{k}[{j}]"})
    return base.with_overrides(over)


def task_cell(task: ScanTask, cell: CellModel):
    """The cell with the task's workpiece (source or name, units, scale, pose) when it differs."""
    if not task.workpiece:
        return cell
    from scancell.cell.errors import CellConfigError
    from scancell.cell.model import with_workpiece

    wp = task.workpiece
    source = wp.get("source") or (f"builtin:{wp['name']}" if "name" in wp else None)
    if source is not None and not source.startswith("builtin:"):
        parts = source.replace("\\", "/").split("/")
        if source.startswith("/") or ".." in parts or ":" in source:
            raise PlanError(ErrorCode.INVALID_REQUEST, "workpiece.source must be builtin:<name> or a mesh path "
                            "relative to the cell file's folder (no absolute paths, no '..')",
                            {"field": "workpiece.source"})
    scale = wp.get("scale", 1.0) * {"m": 1.0, "mm": 1e-3}[wp.get("units", "m")] \
        if ("scale" in wp or "units" in wp) else None
    try:
        return with_workpiece(cell, source, wp.get("pose"), scale)
    except CellConfigError as exc:
        raise PlanError(ErrorCode.INVALID_REQUEST, f"workpiece: {exc.problem}", {"field": "workpiece"}) from exc


def _pass_constraints(cell: CellModel, route: Route, plan: ScanPlan, variables: VariableMap, vmax: float) -> tuple:
    """The tracking and speed-ceiling constraints of every pass's measured section."""
    spec = plan.spec
    seg, lines = [], []
    pass_id, meas = route.pass_id, route.measured
    for k, p in enumerate(plan.passes):
        idx = np.flatnonzero((pass_id == k) & meas)
        seg += idx.tolist()
        lines += p.measured_lines()
    if not seg:
        return ()
    segs = np.array(seg, int)
    L = max(len(x) for x in lines)
    arr = np.zeros((len(lines), L, 3))
    for i, x in enumerate(lines):
        arr[i, :len(x)] = x
        arr[i, len(x):] = x[-1]
    pace = variables.var[segs]
    tol_speed = np.full(len(segs), PLANNED_SHARE * spec.speed_tolerance)
    return (PassTracking(segs, pace, arr, np.array([len(x) for x in lines]), np.full(len(segs), PLANNED_SHARE *
                         spec.path_tolerance_m), tol_speed, cell),
            PassSpeedCeiling(segs, pace, vmax, tol_speed))


@dataclass
class _Request:
    """The per-request workspace of one plan: the task, its cell and limits, the collision workspace,
    the timer and where progress and termination go."""

    task: ScanTask
    cell: Any
    limits: JointLimits
    ws: Any
    settings: PlannerSettings
    timer: _Timer
    say: Progress
    termination: Termination
    counters: dict = field(default_factory=lambda: {"transitions": []})

    @property
    def ranges(self) -> np.ndarray:
        return np.asarray(self.limits.position_rad)

    @property
    def margin(self) -> float:
        return self.cell.config.collision_margin_m

    def lap(self, stage: str) -> None:
        self.timer.lap(stage)
        self.termination.check(stage)


@dataclass(frozen=True)
class TaskContext:
    """What a task is planned in, made once per task: its own cell (the task's workpiece) and its
    limits. The service keeps it on the task's record and selects in it too."""

    task: ScanTask
    cell: Any
    limits: JointLimits

    @staticmethod
    def of(task: ScanTask | dict, cell: CellModel) -> TaskContext:
        task = task if isinstance(task, ScanTask) else parse(task)
        tc = task_cell(task, cell)
        return TaskContext(task, tc, resolve_limits(task, tc))


def plan(task: ScanTask | dict | TaskContext, cell: CellModel, progress: Progress | None = None,
         termination: Termination = NEVER) -> PlanResult:
    """Plan a scan task in the given cell (a :class:`TaskContext`: in its own cell and limits, made
    once); raises PlanError with the contract code on failure (TIMEOUT or BUSY when ``termination``
    expires: it is checked between stages and inside the optimiser)."""
    timer = _Timer()
    ctx = task if isinstance(task, TaskContext) else TaskContext.of(task, cell)
    task, cell = ctx.task, ctx.cell
    req = _Request(task, cell, ctx.limits, cell.workspace(), PlannerSettings.from_cell(cell), timer,
                   progress or (lambda stage, info: None), termination)
    start = _start(req)
    req.lap("validate")
    req.say(Stage.WAYPOINTS, {})
    route, scan_plan = _route(req, start)
    # a bad inspection section is refused before the optimiser runs
    inspection = None if scan_plan is None else _inspection_section(task, scan_plan)
    req.lap("path_planning")
    _check_duration_floor(req, route)
    problem = _timing_problem(req, route, scan_plan)
    req.say(Stage.OPTIMISE, {"via_points": len(route.Q)})
    X, ev, fastest, algorithm = _optimise(req, problem)
    return _result(req, route, scan_plan, problem, X, ev, fastest, algorithm, start, inspection)


def _check_duration_floor(req: _Request, route: Route) -> None:
    """INFEASIBLE before any optimisation when the limits make every trajectory through the route
    longer than a trajectory may last (limits.min_duration_s: a bound no interpolation can beat)."""
    Q, _, _ = route.arrays()
    t_min, joint, limit = req.limits.min_duration_s(Q)
    if t_min > MAX_DURATION_S:
        value = float(getattr(req.limits, limit)[joint])
        raise PlanError(ErrorCode.INFEASIBLE, f"limits.{limit}[{joint}] = {value:g} makes any trajectory through "
                        f"the {len(Q)} via-points last at least {t_min:.4g} s, longer than the {MAX_DURATION_S:g} s "
                        "a trajectory may last; raise that limit", {"field": f"limits.{limit}[{joint}]",
                                                                      "limit": limit, "joint": joint, "value": value,
                                                                      "min_duration_s": t_min,
                                                                      "max_duration_s": MAX_DURATION_S})


def _start(req: _Request) -> np.ndarray:
    """The start configuration (the task's, the first via-point of a joints task, or home), checked."""
    task, ranges, wp = req.task, req.ranges, req.task.waypoints
    if isinstance(wp, JointWaypoints):
        check_joints(wp.joints, ranges, "waypoints.joints")
    start = task.start_joints if task.start_joints is not None else \
        wp.joints[0] if isinstance(wp, JointWaypoints) else np.asarray(req.cell.robot.home_q, float)
    check_joints(start[None], ranges, "start_joints")
    contact = req.ws.collision.first_contact(start)
    if contact is not None:
        raise PlanError(ErrorCode.IN_COLLISION, f"the start configuration is in collision: {contact.body_a} touches "
                        f"{contact.body_b}; move the arm clear first", {"bodies": [contact.body_a, contact.body_b]})
    return np.asarray(start, float)


def _route(req: _Request, start: np.ndarray) -> tuple[Route, ScanPlan | None]:
    """Waypoints (given joints, tool poses through the IK, or scan passes) joined by certified
    connections, from the start to the task's end."""
    task, cell, ws, settings, ranges, counters = req.task, req.cell, req.ws, req.settings, req.ranges, req.counters
    scan_plan, wp = None, task.waypoints
    if isinstance(wp, ScanSpec):
        route, scan_plan = scan_route(cell, ws, wp, start, ranges, settings, counters, req.termination)
        req.timer.lap("waypoints")
    else:
        if isinstance(wp, JointWaypoints):
            Q, label = wp.joints, "via-point"
        else:
            Q = solve_chain(cell, ws, wp.X_WT(cell.X_WP), start, ranges, req.margin, max_step_rad=np.pi,
                            label="tool pose").Q
            label = "tool pose"
        req.timer.lap("waypoints")
        route = Route(start)
        if np.abs(Q[0] - start).max() > 1e-9:
            free_or_connect(cell, ws, route, start, Q[0], settings, ranges, f"start -> {label} 0", counters,
                             termination=req.termination)
        given_legs(cell, ws, route, Q, settings, ranges, counters, label, req.termination)
    end_q = {"start": start, "home": np.asarray(cell.robot.home_q, float)}.get(task.end)
    if end_q is not None and np.abs(route.end - end_q).max() > 1e-9:
        free_or_connect(cell, ws, route, route.end, end_q, settings, ranges, f"to {task.end}", counters,
                         leg=("leg", "end") if task.kind == "scan" else None, termination=req.termination)
    if not route.legs:
        raise PlanError(ErrorCode.INVALID_REQUEST, "the task has a single configuration: nothing to move",
                        {"field": "waypoints"})
    return route, scan_plan


def _timing_problem(req: _Request, route: Route, scan_plan: ScanPlan | None) -> TimingProblem:
    """The timing problem of the route with its collision tube and, for scan tasks, the pass
    constraints; transition segments whose rest-to-rest shape strays too far from their certified
    chords are split first (the spline's shape, not its speed, decides how far it strays)."""
    task, cell, ws, margin = req.task, req.cell, req.ws, req.margin
    energy = energy_model(task.energy_model, cell.robot)
    weights_cache: dict = {}
    for _ in range(8):
        Q, _scan, clear = route.arrays()
        W = []
        for a, b in zip(Q[:-1], Q[1:]):
            key = a.tobytes() + b.tobytes()
            if key not in weights_cache:
                weights_cache[key] = ws.collision.segment_weights(a, b)
            W.append(weights_cache[key][0])
        U = weights_cache[key][1]
        variables = None
        constraints: list = [ClearanceTube(clear, np.array(W), U, margin)]
        if scan_plan is not None:
            variables = route.variables()
            constraints += _pass_constraints(cell, route, scan_plan, variables, _max_tcp_speed(cell, scan_plan))
        m = len(Q) - 1 if variables is None else variables.n
        problem = TimingProblem(Q, req.limits, np.full(m, 1e-3), np.full(m, np.inf), cell.rnea, energy,
                                name=task.task_id, constraints=tuple(constraints), variables=variables,
                                samples_per_segment=8 if variables is None else 4)
        ev = problem.evaluate(problem.variables_from(rest_to_rest_estimate(problem))[None] * 4.0)
        bad = [i for i in np.flatnonzero(ev.clearance_m()[0] < margin) if route.pass_id[i] < 0]
        if not bad:
            break
        route.split(bad)
    return problem


def _max_tcp_speed(cell: CellModel, scan_plan: ScanPlan) -> float:
    """The fastest a pass may go: one profile per ``profile_spacing_m`` at the scanner's rate."""
    return cell.config.scanner.profile_rate_hz * scan_plan.spec.profile_spacing_m


def _optimise(req: _Request, problem: TimingProblem):
    """The time-optimal anchor, then the task's algorithm (NSGA-II or the weighted sum) between half and
    three times its durations: decision vectors X (K, m), their evaluation, the anchor, the algorithm."""
    fastest = time_optimal(problem, termination=req.termination)
    h = fastest.x
    problem = replace(problem, lower_s=0.5 * h, upper_s=np.maximum(3.0 * h, h + 0.5))
    osettings = OptimizerSettings.of(req.cell.config.planning.optimizer.merged(req.task.optimizer))
    req.lap("anchor")

    def gen_progress(stage, gen, total, best):
        req.say(Stage.OPTIMISE, {"generation": gen, "generations": total,
                             "best": None if best is None else [float(v) for v in best]})

    X, ev_all = optimise(problem, osettings, fastest, gen_progress, req.termination)
    req.timer.lap("optimise")
    return X, ev_all, fastest, osettings.algorithm


def _result(req: _Request, route: Route, scan_plan: ScanPlan | None, problem: TimingProblem, X, ev_all, fastest,
            algorithm: Algorithm, start: np.ndarray, inspection: dict | None = None) -> PlanResult:
    """The candidates, the recommended one (the task's auto policy, else the knee) verified
    independently, and the result with its route, coverage and timings."""
    task, cell, limits = req.task, req.cell, req.limits
    Q, scan, clear = route.arrays()
    windows = route.windows()
    H = ev_all.H
    policy = task.selection.policy
    rec = decision.select(ev_all.F, policy) if len(X) > 1 else 0
    speeds = None
    summary = None
    if scan_plan is not None and problem.variables is not None:
        pace_vars = [int(problem.variables.var[a]) for a, _ in windows]
        speeds = 1.0 / X[:, pace_vars]
        summary = replace(_scan_summary(cell, scan_plan, windows, _max_tcp_speed(cell, scan_plan)),
                          inspection=inspection)
    clearances = np.maximum(ev_all.clearance_m(), 0.0).min(axis=1)
    cands = candidates_from(H, ev_all, clearances, decision.pseudo_weights(ev_all.F), speeds)
    result = PlanResult(task.task_id, cands, rec, Q, {}, algorithm=algorithm.value,
                        energy_model=problem.energy.name, limits=limits,
                        segments=Segments(scan.tolist(), clear.min(axis=1).tolist()),
                        transitions=tuple(req.counters["transitions"]), policy=str(policy),
                        time_optimal_s=float(fastest.durations_s.sum()), scan=summary)
    req.say(Stage.VERIFY, {})
    report = verify_candidate(result, rec, cell, limits)
    if not report.ok:
        raise PlanError(ErrorCode.INTERNAL, f"the recommended trajectory failed independent verification: "
                        f"{report.summary()}", {"violations": [v.to_dict() for v in report.violations[:5]]})
    req.timer.lap("verify")
    if summary is not None:
        rate = cell.config.scanner.profile_rate_hz
        figs = list(report.passes)
        for i, p in enumerate(summary.passes[:len(figs)]):
            figs[i] = replace(figs[i], length_m=p.length_m, profile_spacing_m=figs[i].speed_m_s / rate)
        report.passes = figs
        summary = replace(summary, report=tuple(report.passes))
    result = replace(result, timings_ms=req.timer.ms, scan=summary, verification=Verification.of(report, int(rec)))
    return result           # PLANNED is the adapter's to say, once the result is stored


def _inspection_section(task: ScanTask, plan: ScanPlan) -> dict | None:
    """The task's inspection section, its face groups checked against the region's (INVALID_REQUEST
    naming the field for one the region does not have)."""
    if task.inspection is None:
        return None
    names = [g.name for g in plan.region.groups]
    for name in (task.inspection.get("group_tolerance_mm") or {}):
        if name not in names:
            raise PlanError(ErrorCode.INVALID_REQUEST, f"inspection.group_tolerance_mm names the face group "
                            f"{name!r}, which the scan region does not have; its groups are {names}",
                            {"field": f"inspection.group_tolerance_mm.{name}", "groups": names})
    return dict(task.inspection)


def _scan_summary(cell: CellModel, plan: ScanPlan, windows, vmax: float) -> ScanSummary:
    """The scan part of a PlanResult: the passes (planned path, tolerances, via-point window), the
    region's coverage and, for what is not covered, how much, where and why."""
    spec = plan.spec
    passes = tuple(PassPlan(k, (int(a), int(b)), float(p.length_m), np.round(simplify_path(p.path_W), 7),
                            float(plan.standoff_m), spec.path_tolerance_m, spec.speed_tolerance,
                            spec.standoff_tolerance_m, float(p.max_incidence_deg),
                            plan.region.groups[p.group].name if plan.region.groups else "")
                   for k, (p, (a, b)) in enumerate(zip(plan.passes, windows)))
    return ScanSummary(passes, float(plan.coverage), spec.coverage, plan.shortfall(cell), spec.to_dict()["region"],
                       float(plan.region_area_m2), float(plan.line_width_m), float(plan.standoff_m),
                       float(plan.direction_deg), float(vmax),
                       base64.b64encode(plan.state.astype(np.int8).tobytes()).decode(), tuple(cov.REASONS),
                       groups=tuple(plan.group_summary()), coverage_se=float(plan.coverage_se))
