"""The planning pipeline as one pure facade: ``plan(task, cell) -> PlanResult``.

Stages (timed separately): task validation; waypoints (scan passes or tool poses through the IK,
branch held per pass); connections (straight when certified free, else RRT*); timing optimisation
(NSGA-II or weighted sum) with the kinematic, torque, collision-tube and scan-speed constraints;
independent verification of the recommended candidate; decision.
"""
from __future__ import annotations

import base64
import time
from dataclasses import dataclass, field, replace
from typing import Any, Callable

import numpy as np

from scancell.cell.kinematics import fk
from scancell.cell.limits import JointLimits
from scancell.service.planning import decision
from scancell.service.planning.energy import EnergyModel, energy_model
from scancell.schemas.errors import ErrorCode, PlanError
from scancell.schemas.messages import JointTrajectory, Stage
from scancell.schemas.results import (Candidate, PassPlan, PlanResult, ScanSummary, Segments, Transition,
                                               Verification)
from scancell.service.planning.optimize import (Algorithm, OptimizerSettings, optimise, rest_to_rest_estimate,
                                                time_optimal)
from scancell.service.planning.path_planning import PlannerSettings, certify_path, connect
from scancell.service.planning.termination import NEVER, Termination
from scancell.cell.geometry import coverage as cov
from scancell.service.planning.scan_path import ScanPlan, cause_text, generate, main_cause, restate
from scancell.schemas.task import JointWaypoints, ScanSpec, ScanTask, parse
from scancell.service.planning.constraints import ClearanceTube, PassSpeedCeiling, PassTracking
from scancell.service.planning.timing import Evaluation, TimingProblem, VariableMap
from scancell.cell.motion.trajectory import Trajectory
from scancell.cell.motion.verify import MAX_DURATION_S, PassSpec, VerificationReport, simplify_path, verify
from scancell.service.planning.waypoints import pose_codes, solve_chain

Progress = Callable[[Stage, dict], None]      # the stage (a Stage member) and what it reports
PLANNED_SHARE = 0.85  # the optimiser keeps pass tracking within this share of the task's tolerances


@dataclass
class Route:
    """Joint via-points with, per segment, whether it belongs to a scan pass, its certified chord
    clearance, its pass (-1 for a transition), its pace coefficient (a pass segment lasts pace x
    coefficient) and whether it is in the pass's measured section."""

    Q: list = field(default_factory=list)
    scan: list = field(default_factory=list)
    clearance: list = field(default_factory=list)
    labels: list = field(default_factory=list)
    pass_id: list = field(default_factory=list)
    coeff: list = field(default_factory=list)
    measured: list = field(default_factory=list)
    group: list = field(default_factory=list)

    def add(self, Q: np.ndarray, scan: bool, clearance: np.ndarray, label: str, pass_id: int = -1,
            coeff: np.ndarray | None = None, measured: tuple[int, int] | None = None, group=None) -> None:
        """Append a leg; ``clearance`` (k-1, pairs) per segment and checked pair. Segments of one
        ``group`` share a decision variable (segment i lasts coeff[i] x it); without a group each
        segment is its own."""
        first = 0 if not self.Q else 1
        if self.Q and np.abs(np.asarray(self.Q[-1]) - Q[0]).max() > 1e-9:
            raise AssertionError("route legs must join")
        for k in range(first, len(Q)):
            self.Q.append(np.asarray(Q[k], float))
            self.labels.append(label)
        n = len(Q) - 1
        self.scan += [scan] * n
        self.pass_id += [pass_id] * n
        self.coeff += list(np.full(n, np.nan) if coeff is None else np.asarray(coeff, float))
        self.measured += [measured is not None and measured[0] <= i < measured[1] for i in range(n)]
        self.group += [group] * n
        self.clearance += [np.asarray(c, float) for c in clearance]

    def arrays(self):
        return np.array(self.Q), np.array(self.scan, bool), np.array(self.clearance)

    def split(self, segments) -> None:
        """Insert the chord midpoint into each given transition segment; the halves keep the segment's
        certified clearance (they lie on its chord). Pass segments are never split: their via poses
        are the planned path."""
        for i in sorted(set(int(k) for k in segments if self.pass_id[int(k)] < 0), reverse=True):
            mid = (self.Q[i] + self.Q[i + 1]) / 2.0
            self.Q.insert(i + 1, mid)
            self.labels.insert(i + 1, self.labels[i + 1])
            self.coeff[i] /= 2.0
            for lst in (self.scan, self.pass_id, self.clearance, self.coeff, self.measured, self.group):
                lst.insert(i + 1, lst[i])

    def variables(self) -> VariableMap:
        """One variable per group (a pass's pace, a transition's duration), one per other segment."""
        var, coeff, k, of = [], [], 0, {}
        for g, c in zip(self.group, self.coeff):
            if g is None:
                var.append(k)
                coeff.append(1.0)
                k += 1
            else:
                if g not in of:
                    of[g] = k
                    k += 1
                var.append(of[g])
                coeff.append(c)
        return VariableMap(np.array(var, int), np.array(coeff, float), k)

    def windows(self) -> list[tuple[int, int]]:
        """(first, last) via-point index of the measured section of every scan pass."""
        out = []
        ids, meas = np.array(self.pass_id), np.array(self.measured, bool)
        for p in sorted(set(ids[ids >= 0].tolist())):
            seg = np.flatnonzero((ids == p) & meas)
            out.append((int(seg[0]), int(seg[-1] + 1)))
        return out


class _Timer:
    def __init__(self):
        self.ms: dict = {}
        self._t = time.perf_counter()

    def lap(self, name: str) -> None:
        now = time.perf_counter()
        self.ms[name] = self.ms.get(name, 0.0) + (now - self._t) * 1e3
        self._t = now


def resolve_limits(task: ScanTask, cell) -> JointLimits:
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


def task_cell(task: ScanTask, cell):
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


def _check_joints(Q: np.ndarray, ranges: np.ndarray, field_name: str) -> None:
    lo, hi = ranges[:, 0], ranges[:, 1]
    bad = np.argwhere((Q < lo - 1e-9) | (Q > hi + 1e-9))
    if len(bad):
        i, j = bad[0]
        raise PlanError(ErrorCode.INVALID_REQUEST, f"{field_name}[{i}][{j}] = {Q[i, j]:.4f} rad is outside joint{j + 1}'s "
                        f"range [{lo[j]:.4f}, {hi[j]:.4f}]", {"field": f"{field_name}[{i}][{j}]"})


def rest_to_rest_stations(Q: np.ndarray, clearance: np.ndarray, stations: int = 8) -> tuple:
    """A connection (k, 6) as one rest-to-rest motion: extra via-points on its chords where a quintic
    smoothstep in time puts the arm, so the leg leaves and reaches its ends at near rest (the scan
    passes it joins then run at their own speed). Returns (via-points, per-segment clearance, time
    coefficients summing to 1): segment i lasts T x coeff[i] for the leg's duration T."""
    arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(Q, axis=0), axis=1))]
    L = arc[-1]
    if L <= 0:
        return Q, clearance, np.full(len(Q) - 1, 1.0 / max(len(Q) - 1, 1))
    x = np.linspace(0.0, 1.0, 2001)
    psi = x ** 3 * (10.0 - 15.0 * x + 6.0 * x * x)                    # rest-to-rest position profile
    s_st = L * np.interp(np.arange(1, stations) / stations, x, psi)
    gap = np.abs(s_st[:, None] - arc[None, :]).min(axis=1)
    s_all = np.unique(np.r_[arc, s_st[gap > 0.05 * L / stations]])
    seg = np.clip(np.searchsorted(arc, s_all, side="right") - 1, 0, len(Q) - 2)
    f = (s_all - arc[seg]) / np.maximum(arc[seg + 1] - arc[seg], 1e-300)
    Q2 = Q[seg] + f[:, None] * (Q[seg + 1] - Q[seg])
    Q2[-1] = Q[-1]
    tau = np.interp(s_all / L, psi, x)
    mid = (s_all[:-1] + s_all[1:]) / 2.0
    seg_of = np.clip(np.searchsorted(arc, mid, side="right") - 1, 0, len(Q) - 2)
    return Q2, clearance[seg_of], np.diff(tau)


def _free_or_connect(cell, ws, route: Route, qa, qb, settings, ranges, label, counters, leg=None,
                     termination: Termination = NEVER) -> None:
    """Connect to qb; with ``leg`` (a group key) the connection is one rest-to-rest motion."""
    termination.check("path_planning")
    c = connect(cell, ws, qa, qb, settings, ranges, label, termination)
    if leg is None:
        route.add(c.Q, False, c.pair_clearance_m, label)
    else:
        Q, lbs, coeff = rest_to_rest_stations(c.Q, c.pair_clearance_m)
        route.add(Q, False, lbs, label, coeff=coeff, group=leg)
    counters["transitions"].append(Transition(label, c.method, int(len(c.Q)), float(c.planning_ms),
                                              int(c.states_checked), float(c.clearance_m.min())))


def _given_legs(cell, ws, route: Route, Q: np.ndarray, settings, ranges, counters, label: str,
                termination: Termination = NEVER) -> None:
    """Given via-points, kept; a segment that is not certified free gets an RRT* detour."""
    margin = cell.config.collision_margin_m
    for i in range(len(Q) - 1):
        ok, lb, n = certify_path(ws, Q[i:i + 2], margin)
        if ok:
            route.add(Q[i:i + 2], False, lb, f"{label} {i}")
        else:
            _free_or_connect(cell, ws, route, Q[i], Q[i + 1], settings, ranges, f"{label} {i} -> {i + 1}", counters,
                             termination=termination)


def _scan_route(cell, ws, spec: ScanSpec, start: np.ndarray, ranges, settings, counters,
                termination: Termination = NEVER) -> tuple[Route, ScanPlan]:
    """Scan passes chosen for the region, each an IK chain on one branch, joined by certified
    connections; a pass whose chain or certificate fails is dropped and its area reported."""
    margin = cell.config.collision_margin_m
    _, X_WT0 = fk(cell, ws, start)
    pose_clearance = 2 * settings.clearance_m - margin
    chains: dict = {}               # the chains the check solved (branch and turns chosen from the start)

    def check(p):
        termination.check("waypoints")
        """Codes of the pass's poses: IK and clearance at poses 8 mm apart (the poses between take
        their nearest checked neighbour's), then the joint chain and whether it tracks the path."""
        X_WT = p.X_WT
        pos = X_WT[:, :3, 3]
        pick, last = [0], pos[0]
        for i in range(1, len(pos)):
            if np.linalg.norm(pos[i] - last) >= 0.008 or i == len(pos) - 1:
                pick.append(i)
                last = pos[i]
        codes = pose_codes(cell, ws, X_WT[pick], start, ranges, pose_clearance)
        codes = codes[np.abs(np.arange(len(pos))[:, None] - np.array(pick)[None, :]).argmin(axis=1)]
        if codes.any():
            return codes
        try:
            chain = solve_chain(cell, ws, X_WT, start, ranges, settings.clearance_m, label="pose")
        except PlanError as exc:
            codes[int(exc.details.get("pose_index", 0))] = cov.REACH
            return codes
        chains[X_WT.tobytes()] = chain
        chains[np.ascontiguousarray(X_WT[::-1]).tobytes()] = replace(chain, Q=chain.Q[::-1].copy(),
                                                                     clearance_m=chain.clearance_m[::-1].copy())
        a = p.measured[0]
        for j in np.flatnonzero(_tracking_failures(cell, chain.Q, p, spec)):
            codes[a + j] = codes[a + j + 1] = cov.TRACKING
        return codes

    plan0 = generate(cell, spec, X_WT0, check, termination=termination)
    route = Route()
    route.Q.append(np.asarray(start, float))
    route.labels.append("start")
    q = np.asarray(start, float)
    keep, reasons, legs = [], {}, []
    for k, p in enumerate(plan0.passes):
        try:
            chain = chains.get(np.ascontiguousarray(p.X_WT).tobytes()) or \
                solve_chain(cell, ws, p.X_WT, q, ranges, settings.clearance_m, label=f"pass {k} pose")
        except PlanError as exc:
            reasons[k] = cov.COLLISION if exc.code is ErrorCode.IN_COLLISION else cov.REACH
            continue
        ok, lbs, _ = certify_path(ws, chain.Q, margin, tol_m=0.01)
        if not ok:
            reasons[k] = cov.COLLISION
            continue
        if _tracking_failures(cell, chain.Q, p, spec).any():
            reasons[k] = cov.TRACKING
            continue
        keep.append(k)
        legs.append((chain.Q, lbs, p))
        q = chain.Q[-1]
    plan = restate(cell, plan0, keep, reasons)
    if plan.coverage < spec.coverage or not plan.passes:
        short = plan.shortfall(cell)
        cause = main_cause(short)
        raise PlanError(ErrorCode.UNREACHABLE, f"the scan passes cover {plan.coverage:.1%} of the region, below the "
                        f"required {spec.coverage:.0%}; the largest uncovered part "
                        f"({short.get(cause, {}).get('fraction', 0.0):.1%}) is {cause}: {cause_text(cause)}",
                        {"field": "waypoints.scan.coverage", "coverage": plan.coverage, "uncovered": short})
    q = np.asarray(start, float)
    for k, (Q, lbs, p) in enumerate(legs):
        _free_or_connect(cell, ws, route, q, Q[0], settings, ranges, f"to pass {k}", counters, leg=("leg", k),
                         termination=termination)
        route.add(Q, True, lbs, f"pass {k}", pass_id=k, coeff=p.pace_coeff_m, measured=p.measured, group=("pass", k))
        q = Q[-1]
    return route, plan


def _tracking_failures(cell, Q: np.ndarray, p, spec) -> np.ndarray:
    """(measured segments,) which of the pass's measured segments cannot be kept: the spline through
    its joint chain leaves the path or speed tolerance at any pace (the error is geometric; evaluated
    on the pass alone, from rest to rest), or the planned path itself misses the standoff tolerance
    (a surface sharper than the path smoothing)."""
    a, b = p.measured
    idx = np.arange(a, b)
    lines = p.measured_lines()
    L = max(len(x) for x in lines)
    arr = np.stack([np.vstack([x, np.repeat(x[-1:], L - len(x), 0)]) for x in lines])
    var = VariableMap(np.zeros(len(Q) - 1, int), np.asarray(p.pace_coeff_m, float), 1)
    tracking = PassTracking(idx, np.zeros(len(idx), int), arr, np.array([len(x) for x in lines]),
                            np.full(len(idx), PLANNED_SHARE * spec.path_tolerance_m),
                            np.full(len(idx), PLANNED_SHARE * spec.speed_tolerance), cell)
    problem = TimingProblem(Q, cell.limits_vendor, np.ones(1), np.ones(1), cell.rnea, EnergyModel.rigid(),
                            constraints=(tracking,), variables=var, samples_per_segment=2)
    ev = problem.evaluate(np.array([[10.0]]))
    standoff = p.segment_standoff_errors() > PLANNED_SHARE * spec.standoff_tolerance_m
    return (ev.G_extra_segments[0, idx, 0] > 0.0) | standoff


def _pass_constraints(cell, route: Route, plan: ScanPlan, variables: VariableMap, vmax: float) -> tuple:
    """The tracking and speed-ceiling constraints of every pass's measured section."""
    spec = plan.spec
    seg, lines = [], []
    pass_id = np.array(route.pass_id)
    meas = np.array(route.measured, bool)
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


def candidates_from(H: np.ndarray, ev: Evaluation, clearances=None, weights=None, speeds=None) -> list[Candidate]:
    """Candidates from segment durations H (K, n) and their evaluation."""
    out = []
    for i in range(len(H)):
        peaks = {k: np.asarray(v[i]) for k, v in ev.peaks.items()}
        out.append(Candidate(i, np.asarray(H[i]), float(ev.F[i, 0]), float(ev.F[i, 1]), float(ev.F[i, 2]), peaks,
                             None if clearances is None else float(clearances[i]),
                             None if weights is None else np.asarray(weights[i]),
                             None if speeds is None else np.asarray(speeds[i])))
    return out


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


def plan(task: ScanTask | dict, cell, progress: Progress | None = None, termination: Termination = NEVER) -> PlanResult:
    """Plan a scan task in the given cell; raises PlanError with the contract code on failure (TIMEOUT
    or BUSY when ``termination`` expires: it is checked between stages and inside the optimiser)."""
    timer = _Timer()
    task = task if isinstance(task, ScanTask) else parse(task)
    cell = task_cell(task, cell)
    req = _Request(task, cell, resolve_limits(task, cell), cell.workspace(), PlannerSettings.from_cell(cell), timer,
                   progress or (lambda stage, info: None), termination)
    start = _start(req)
    req.lap("validate")
    req.say(Stage.WAYPOINTS, {})
    route, scan_plan = _route(req, start)
    req.lap("path_planning")
    _check_duration_floor(req, route)
    problem = _timing_problem(req, route, scan_plan)
    req.say(Stage.OPTIMISE, {"via_points": len(route.Q)})
    X, ev, fastest, algorithm = _optimise(req, problem)
    return _result(req, route, scan_plan, problem, X, ev, fastest, algorithm, start)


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
        _check_joints(wp.joints, ranges, "waypoints.joints")
    start = task.start_joints if task.start_joints is not None else \
        wp.joints[0] if isinstance(wp, JointWaypoints) else np.asarray(req.cell.robot.home_q, float)
    _check_joints(start[None], ranges, "start_joints")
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
        route, scan_plan = _scan_route(cell, ws, wp, start, ranges, settings, counters, req.termination)
        req.timer.lap("waypoints")
    else:
        if isinstance(wp, JointWaypoints):
            Q, label = wp.joints, "via-point"
        else:
            Q = solve_chain(cell, ws, wp.X_WT(cell.X_WP), start, ranges, req.margin, max_step_rad=np.pi,
                            label="tool pose").Q
            label = "tool pose"
        req.timer.lap("waypoints")
        route = Route()
        route.Q.append(start)
        route.labels.append("start")
        if np.abs(Q[0] - start).max() > 1e-9:
            _free_or_connect(cell, ws, route, start, Q[0], settings, ranges, f"start -> {label} 0", counters,
                             termination=req.termination)
        _given_legs(cell, ws, route, Q, settings, ranges, counters, label, req.termination)
    end_q = {"start": start, "home": np.asarray(cell.robot.home_q, float)}.get(task.end)
    if end_q is not None and np.abs(np.asarray(route.Q[-1]) - end_q).max() > 1e-9:
        _free_or_connect(cell, ws, route, route.Q[-1], end_q, settings, ranges, f"to {task.end}", counters,
                         leg=("leg", "end") if task.kind == "scan" else None, termination=req.termination)
    if len(route.Q) < 2:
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


def _max_tcp_speed(cell, scan_plan: ScanPlan) -> float:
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
            algorithm: Algorithm, start: np.ndarray) -> PlanResult:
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
        summary = _scan_summary(cell, scan_plan, windows, _max_tcp_speed(cell, scan_plan))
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
        for fig, p in zip(report.passes, summary.passes):
            fig.update(length_m=p.length_m, profile_spacing_m=fig["speed_m_s"] / rate)
        summary = replace(summary, report=tuple(report.passes))
    result = replace(result, timings_ms=req.timer.ms, scan=summary,
                     verification=Verification(**report.to_dict(), candidate=int(rec)))
    return result           # PLANNED is the adapter's to say, once the result is stored


def _scan_summary(cell, plan: ScanPlan, windows, vmax: float) -> ScanSummary:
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
                       groups=tuple(plan.group_summary()))


def pass_specs(scan: ScanSummary | None, knots_s: np.ndarray, speeds_m_s) -> list[PassSpec]:
    """The passes of a scan result as verifier specs for one candidate (its knot times and pass speeds)."""
    if scan is None:
        return []
    out = []
    for p, v in zip(scan.passes, speeds_m_s):
        a, b = p.via_window
        out.append(PassSpec((float(knots_s[a]), float(knots_s[b])), np.asarray(p.path_m, float), float(v),
                            p.standoff_m, p.path_tolerance_m, p.speed_tolerance, p.standoff_tolerance_m,
                            p.max_normal_angle_deg))
    return out


def chosen_trajectory(result: PlanResult, index: int | None = None) -> tuple[Trajectory, list, list]:
    """The trajectory of a candidate (default: the recommended one), its scan windows in seconds and
    its passes as verifier specs."""
    i = result.recommended if index is None else index
    c = result.candidates[i]
    traj = Trajectory.through(result.via_points, c.durations_s)
    specs = pass_specs(result.scan, traj.knots[5:-5], c.pass_speeds_m_s)
    return traj, [s.window_s for s in specs], specs


def verify_candidate(result: PlanResult, k: int, cell, limits: JointLimits) -> VerificationReport:
    """The independent verification of candidate k of ``result``: limits at 1 ms, start and end,
    clearance certified for all t, the scan speed and every pass's tracking (what plan() reports on
    its recommended candidate and what a selection checks)."""
    traj, windows, specs = chosen_trajectory(result, k)
    vmax = None if result.scan is None else result.scan.max_tcp_speed_m_s
    return verify(traj, limits, cell, start_q=result.via_points[0], end_q=result.via_points[-1],
                  certify_collision=True, scan_windows=windows, max_tcp_speed_m_s=vmax, passes=specs)


def trajectory_message(result: PlanResult, candidate: int, trajectory_id: str, cell,
                       stamp_ns: int | None = None) -> JointTrajectory:
    """The wire JointTrajectory of a candidate: the spline, streaming samples, the scan windows and,
    for scan tasks, what each measured section must do and the workpiece it was planned for."""
    traj, windows, specs = chosen_trajectory(result, candidate)
    scan = None
    if result.scan is not None:
        wp = cell.config.raw["workpiece"]
        scan = {"passes": [s.to_dict() for s in specs], "region": result.scan.region,
                "coverage": result.scan.coverage,
                "workpiece": {"source": cell.config.workpiece_source, "scale": cell.config.workpiece_scale,
                              "X_WP": wp["X_WP"]}}
    return traj.to_message(trajectory_id, result.task_id, cell.joint_names, stamp_ns=stamp_ns,
                           scan_windows_s=[[float(a), float(b)] for a, b in windows], scan=scan)
