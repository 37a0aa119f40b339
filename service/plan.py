"""The planning pipeline as one pure facade: ``plan(task, cell) -> PlanResult``.

Stages (timed separately): task validation; waypoints (scan passes or tool poses through the IK,
branch held per pass); connections (straight when certified free, else RRT*); timing optimisation
(NSGA-II or weighted sum) with the kinematic, torque, collision-tube and scan-speed constraints;
independent verification of the recommended candidate; decision.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

from cell import transforms as tf
from cell.kinematics import fk
from cell.limits import JointLimits
from service import decision
from service.energy import EnergyModel
from service.errors import ErrorCode, PlanError
from service.optimize import OptimizerSettings, nsga2, rest_to_rest_estimate, time_optimal, weighted
from service.path_planning import PlannerSettings, certify_path, connect
from service.results import PlanResult, candidates_from
from service.scan_path import ScanPlan, coverage, generate, order_passes
from service.task import ScanTask, parse
from service.timing import TimingProblem
from service.trajectory import Trajectory
from service.verify import verify
from service.waypoints import collision_free_runs, solve_chain

Progress = Callable[[str, dict], None]


@dataclass
class Route:
    """Joint via-points with, per segment, whether it scans and its certified chord clearance."""

    Q: list = field(default_factory=list)
    scan: list = field(default_factory=list)
    clearance: list = field(default_factory=list)
    labels: list = field(default_factory=list)
    pass_id: list = field(default_factory=list)     # per segment: scan pass index, -1 for a transition

    def add(self, Q: np.ndarray, scan: bool, clearance: np.ndarray, label: str, pass_id: int = -1) -> None:
        """Append a leg; ``clearance`` (k-1, pairs) per segment and checked pair."""
        first = 0 if not self.Q else 1
        if self.Q and np.abs(np.asarray(self.Q[-1]) - Q[0]).max() > 1e-9:
            raise AssertionError("route legs must join")
        for k in range(first, len(Q)):
            self.Q.append(np.asarray(Q[k], float))
            self.labels.append(label)
        self.scan += [scan] * (len(Q) - 1)
        self.pass_id += [pass_id] * (len(Q) - 1)
        self.clearance += [np.asarray(c, float) for c in clearance]

    def arrays(self):
        return np.array(self.Q), np.array(self.scan, bool), np.array(self.clearance)

    def split(self, segments) -> None:
        """Insert the chord midpoint into each given segment; the halves keep the segment's certified
        clearance (they lie on its chord)."""
        for i in sorted(set(int(k) for k in segments), reverse=True):
            mid = (self.Q[i] + self.Q[i + 1]) / 2.0
            self.Q.insert(i + 1, mid)
            self.labels.insert(i + 1, self.labels[i + 1])
            for lst in (self.scan, self.pass_id, self.clearance):
                lst.insert(i + 1, lst[i])

    def windows(self) -> list[tuple[int, int]]:
        """(first, last) via-point index of every scan pass."""
        out = []
        ids = np.array(self.pass_id)
        for p in sorted(set(ids[ids >= 0].tolist())):
            seg = np.flatnonzero(ids == p)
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
    profile = task.limits.get("profile", cell.config.default_limits)
    base = cell.limits_paper if profile == "paper" else cell.limits_vendor
    over = {k: v for k, v in task.limits.items() if k != "profile"}
    vendor = cell.limits_vendor
    caps = {"velocity_rad_s": vendor.velocity_rad_s, "acceleration_rad_s2": vendor.acceleration_rad_s2,
            "jerk_rad_s3": vendor.jerk_rad_s3, "torque_nm": vendor.torque_nm}
    for k, v in over.items():
        v = np.asarray(v, float)
        if np.any(v > caps[k] * (1 + 1e-9)):
            j = int(np.argmax(v - caps[k]))
            raise PlanError(ErrorCode.INVALID_REQUEST, f"limits.{k}[{j}] = {v[j]:g} exceeds the arm's limit "
                            f"{caps[k][j]:g}; a task may only tighten limits", {"field": f"limits.{k}[{j}]"})
    return base.with_overrides(over)


def _cell_for(task: ScanTask, cell):
    """The cell with the task's workpiece (name and pose) when it differs from the cell's."""
    if not task.workpiece:
        return cell
    from cell import model as cell_model
    from cell.errors import CellConfigError

    doc = dict(cell.config.raw)
    wp = dict(doc["workpiece"])
    if "name" in task.workpiece:
        wp["source"] = f"builtin:{task.workpiece['name']}"
    if "pose" in task.workpiece:
        wp["X_WP"] = task.workpiece["pose"]
    doc["workpiece"] = wp
    try:
        return cell_model.from_document(doc, cell.config.source)
    except CellConfigError as exc:
        raise PlanError(ErrorCode.INVALID_REQUEST, f"workpiece: {exc.problem}", {"field": "workpiece"}) from exc


def _check_joints(Q: np.ndarray, ranges: np.ndarray, field_name: str) -> None:
    lo, hi = ranges[:, 0], ranges[:, 1]
    bad = np.argwhere((Q < lo - 1e-9) | (Q > hi + 1e-9))
    if len(bad):
        i, j = bad[0]
        raise PlanError(ErrorCode.INVALID_REQUEST, f"{field_name}[{i}][{j}] = {Q[i, j]:.4f} rad is outside joint{j + 1}'s "
                        f"range [{lo[j]:.4f}, {hi[j]:.4f}]", {"field": f"{field_name}[{i}][{j}]"})


def _free_or_connect(cell, ws, route: Route, qa, qb, settings, ranges, label, counters) -> None:
    c = connect(cell, ws, qa, qb, settings, ranges, label)
    route.add(c.Q, False, c.pair_clearance_m, label)
    counters["transitions"].append({"label": label, "method": c.method, "via_points": int(len(c.Q)),
                                    "planning_ms": c.planning_ms, "states_checked": c.states_checked,
                                    "min_clearance_m": float(c.clearance_m.min())})


def _given_legs(cell, ws, route: Route, Q: np.ndarray, settings, ranges, counters, label: str) -> None:
    """Given via-points, kept; a segment that is not certified free gets an RRT* detour."""
    margin = cell.config.collision_margin_m
    for i in range(len(Q) - 1):
        ok, lb, n = certify_path(ws, Q[i:i + 2], margin)
        if ok:
            route.add(Q[i:i + 2], False, lb, f"{label} {i}")
        else:
            _free_or_connect(cell, ws, route, Q[i], Q[i + 1], settings, ranges, f"{label} {i} -> {i + 1}", counters)


def _scan_route(cell, ws, task: ScanTask, start: np.ndarray, ranges, settings, counters) -> tuple[Route, ScanPlan, list]:
    margin = cell.config.collision_margin_m
    _, X_WT0 = fk(cell, ws, start)
    plan0 = generate(cell, task.scan, X_WT0[:3, 3])
    # drop poses the scanner cannot take (near fixtures), splitting passes
    pieces = []
    for k, p in enumerate(plan0.passes):
        for a, b in collision_free_runs(cell, ws, p.X_WT, start, ranges, 2 * settings.clearance_m - margin):
            sub = type(p)(p.X_WT[a:b], p.surface_points[a:b], p.normals[a:b], _trace_between(p, a, b), p.tilt_deg)
            pieces.append(sub)
    if not pieces:
        raise PlanError(ErrorCode.UNREACHABLE, "no scan pose is reachable without collision", {"field": "waypoints.scan"})
    ordered = order_passes(pieces, X_WT0[:3, 3])
    plan = replace(plan0, passes=tuple(ordered))
    plan = replace(plan, coverage=coverage(cell, plan))
    if plan.coverage < task.scan.coverage:
        raise PlanError(ErrorCode.UNREACHABLE, f"the reachable scan passes cover {plan.coverage:.1%} of the region, "
                        f"below the required {task.scan.coverage:.0%}; lower scan.coverage or move the workpiece",
                        {"field": "waypoints.scan.coverage", "coverage": plan.coverage})
    route = Route()
    route.Q.append(np.asarray(start, float))
    route.labels.append("start")
    windows = []
    q = np.asarray(start, float)
    for k, p in enumerate(plan.passes):
        chain = solve_chain(cell, ws, p.X_WT, q, ranges, settings.clearance_m, label=f"pass {k} pose")
        _free_or_connect(cell, ws, route, q, chain.Q[0], settings, ranges, f"to pass {k}", counters)
        ok, lbs, n = certify_path(ws, chain.Q, margin)
        if not ok:
            raise PlanError(ErrorCode.IN_COLLISION, f"pass {k} comes within {margin} m of an obstacle between poses",
                            {"pass": k, "min_clearance_m": float(lbs.min())})
        route.add(chain.Q, True, lbs, f"pass {k}", pass_id=k)
        q = chain.Q[-1]
    return route, plan, route.windows()


def plan(task: ScanTask | dict, cell, progress: Progress | None = None) -> PlanResult:
    """Plan a scan task in the given cell; raises PlanError with the contract code on failure."""
    timer = _Timer()
    say = progress or (lambda stage, info: None)
    task = task if isinstance(task, ScanTask) else parse(task)
    cell = _cell_for(task, cell)
    limits = resolve_limits(task, cell)
    ranges = np.asarray(limits.position_rad)
    ws = cell.workspace()
    settings = PlannerSettings.from_cell(cell)
    margin = cell.config.collision_margin_m
    counters: dict = {"transitions": []}
    home = np.asarray(cell.robot.home_q, float)
    if task.kind == "joints":
        _check_joints(task.joints, ranges, "waypoints.joints")
    start = task.start_joints if task.start_joints is not None else (
        task.joints[0] if task.kind == "joints" else home)
    _check_joints(start[None], ranges, "start_joints")
    contact = ws.collision.first_contact(start)
    if contact is not None:
        raise PlanError(ErrorCode.IN_COLLISION, f"the start configuration is in collision: {contact.body_a} touches "
                        f"{contact.body_b}; move the arm clear first", {"bodies": [contact.body_a, contact.body_b]})
    timer.lap("validate")
    say("waypoints", {})

    scan_plan, windows = None, []
    if task.kind == "joints":
        route = Route()
        route.Q.append(np.asarray(start, float))
        route.labels.append("start")
        Q = task.joints
        if np.abs(Q[0] - start).max() > 1e-9:
            _free_or_connect(cell, ws, route, start, Q[0], settings, ranges, "start -> via-point 0", counters)
        timer.lap("waypoints")
        _given_legs(cell, ws, route, Q, settings, ranges, counters, "via-point")
    elif task.kind == "tool_poses":
        X = task.tool_poses if task.pose_frame == "world" else cell.X_WP @ task.tool_poses
        chain = solve_chain(cell, ws, X, start, ranges, margin, max_step_rad=np.pi, label="tool pose")
        timer.lap("waypoints")
        route = Route()
        route.Q.append(np.asarray(start, float))
        route.labels.append("start")
        if np.abs(chain.Q[0] - start).max() > 1e-9:
            _free_or_connect(cell, ws, route, start, chain.Q[0], settings, ranges, "start -> tool pose 0", counters)
        _given_legs(cell, ws, route, chain.Q, settings, ranges, counters, "tool pose")
    else:
        route, scan_plan, windows = _scan_route(cell, ws, task, start, ranges, settings, counters)
        timer.lap("waypoints")
    end_q = {"start": start, "home": home}.get(task.end)
    if end_q is not None and np.abs(np.asarray(route.Q[-1]) - end_q).max() > 1e-9:
        _free_or_connect(cell, ws, route, route.Q[-1], end_q, settings, ranges, f"to {task.end}", counters)
    if len(route.Q) < 2:
        raise PlanError(ErrorCode.INVALID_REQUEST, "the task has a single configuration: nothing to move",
                        {"field": "waypoints"})
    timer.lap("path_planning")

    energy = EnergyModel.motor(cell.robot) if task.energy_model == "motor" else EnergyModel.rigid()
    vmax = cell.config.scanner.profile_rate_hz * task.scan.profile_spacing_m if task.kind == "scan" else None
    given = task.kind == "joints"
    weights_cache: dict = {}
    for attempt in range(8):
        Q, scan, clear = route.arrays()
        n = len(Q) - 1
        W = []
        for a, b in zip(Q[:-1], Q[1:]):
            key = a.tobytes() + b.tobytes()
            if key not in weights_cache:
                weights_cache[key] = ws.collision.segment_weights(a, b)
            W.append(weights_cache[key][0])
        U = weights_cache[key][1]
        problem = TimingProblem(Q, limits, np.full(n, 1e-2), np.full(n, np.inf), cell.rnea, energy,
                                pair_clearance_m=clear, pair_weights=np.array(W), pair_quadratic=U,
                                clearance_margin_m=margin, scan_segments=scan if scan.any() else None,
                                max_tcp_speed_m_s=vmax, cell=cell, name=task.task_id)
        # the spline's shape (not its speed) decides how far it strays from the chords: check the
        # rest-to-rest shape and split the segments that stray too far
        ev = problem.evaluate(rest_to_rest_estimate(problem)[None] * 4.0)
        bad = np.flatnonzero(ev.clearance_bound_m[0] < margin)
        if not len(bad):
            break
        route.split(bad)
    windows = route.windows()
    say("optimise", {"via_points": len(Q)})
    fastest = time_optimal(problem)
    h = fastest.durations_s
    problem = replace(problem, lower_s=0.5 * h, upper_s=np.maximum(3.0 * h, h + 0.5))
    defaults = cell.config.raw.get("planning", {}).get("optimizer", {})
    opt = {**defaults, **task.optimizer}
    osettings = OptimizerSettings(population=int(opt.get("population", 40)), generations=int(opt.get("generations", 80)),
                                  seed=int(opt.get("seed", 1)), weights=tuple(opt.get("weights", (0.2, 0.3, 0.5))))
    timer.lap("anchor")

    def gen_progress(stage, gen, total, best):
        say("optimise", {"generation": gen, "generations": total,
                         "best": None if best is None else [float(v) for v in best]})

    if opt.get("algorithm", "nsga2") == "weighted":
        x, ev, _ = weighted(problem, osettings, osettings.weights, "de", fastest)
        if not ev.feasible[0]:
            raise PlanError(ErrorCode.INFEASIBLE, "the weighted method found no feasible timing", {})
        X, ev_all = x[None], ev
    else:
        res = nsga2(problem, osettings, gen_progress, fastest=fastest)
        X, ev_all = res.X, res.evaluation
    timer.lap("optimise")

    policy = task.selection.get("policy", "knee") if task.selection.get("mode") == "auto" else "knee"
    rec = decision.select(ev_all.F, policy) if len(X) > 1 else 0
    knots = [np.concatenate([[0.0], np.cumsum(x)]) for x in X]
    scan_windows_rec = [(knots[rec][a], knots[rec][b]) for a, b in windows]
    report = verify(Trajectory.through(Q, X[rec]), limits, cell, start_q=start, certify_collision=True,
                    scan_windows=scan_windows_rec, max_tcp_speed_m_s=vmax)
    if not report.ok:
        raise PlanError(ErrorCode.INTERNAL, f"the recommended trajectory failed independent verification: "
                        f"{report.summary()}", {"violations": [v.to_dict() for v in report.violations[:5]]})
    timer.lap("verify")
    clearances = np.maximum(ev_all.clearance_bound_m, 0.0).min(axis=1)
    cands = candidates_from(X, ev_all, clearances, decision.pseudo_weights(ev_all.F))
    extra = {"limits": limits.as_dict(), "energy_model": energy.name,
             "segments": {"scan": scan.tolist(), "chord_clearance_m": clear.min(axis=1).tolist()},
             "transitions": counters["transitions"], "verification": report.to_dict() | {"candidate": int(rec)},
             "policy": policy, "time_optimal_s": float(h.sum())}
    if scan_plan is not None:
        extra["scan"] = {"passes": len(scan_plan.passes), "coverage": scan_plan.coverage,
                         "line_width_m": scan_plan.line_width_m, "standoff_m": scan_plan.standoff_m,
                         "max_tcp_speed_m_s": vmax, "pass_windows": [[int(a), int(b)] for a, b in windows],
                         "region_area_m2": scan_plan.region_area_m2}
    result = PlanResult(task.task_id, cands, rec, Q, timer.ms, extra)
    say("done", {"candidates": len(cands)})
    return result


def _trace_between(p, a: int, b: int) -> np.ndarray:
    """The part of a pass's dense trace between its poses a and b - 1."""
    tr = p.trace
    i0 = int(np.argmin(np.linalg.norm(tr - p.surface_points[a], axis=1)))
    i1 = int(np.argmin(np.linalg.norm(tr - p.surface_points[b - 1], axis=1)))
    lo, hi = min(i0, i1), max(i0, i1)
    return tr[lo:hi + 1]


def chosen_trajectory(result: PlanResult, index: int | None = None) -> tuple[Trajectory, list]:
    """The trajectory of a candidate (default: the recommended one) and its scan windows in seconds."""
    i = result.recommended if index is None else index
    x = result.candidates[i].durations_s
    knots = np.concatenate([[0.0], np.cumsum(x)])
    windows = [(knots[a], knots[b]) for a, b in result.extra.get("scan", {}).get("pass_windows", [])]
    return Trajectory.through(result.via_points, x), windows


def write_figures(result: PlanResult, cell, out) -> list[str]:
    """Joint, TCP and 3-D path plots of the recommended candidate, and the Pareto front."""
    from pathlib import Path

    from service import plots

    out = Path(out)
    traj, windows = chosen_trajectory(result)
    c = result.candidates[result.recommended]
    title = f"{result.task_id}: candidate {c.index}, T = {c.time_s:.2f} s, jerk {c.jerk_deg_s3:.2f} deg/s³, " \
            f"energy {c.energy_j:.1f} J"
    limits = JointLimits(**{k: np.asarray(v) for k, v in result.extra["limits"].items() if k != "name"},
                         name=result.extra["limits"]["name"])
    plots.joint_profiles(out / "joints.png", traj, limits, title, traj.knots[5:-5])
    vmax = result.extra.get("scan", {}).get("max_tcp_speed_m_s")
    plots.tcp_profile(out / "tcp.png", traj, cell, windows, vmax, title)
    plots.path_3d(out / "path3d.png", traj, cell, windows, title)
    F = np.array([[k.time_s, k.jerk_deg_s3, k.energy_j] for k in result.candidates])
    plots.pareto(out / "pareto.png", F, {"recommended": result.recommended}, None, f"{result.task_id}: Pareto front")
    return ["joints.png", "tcp.png", "path3d.png", "pareto.png"]
