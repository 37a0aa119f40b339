"""A stored scan plan adapted to the same part lying elsewhere (pure: the store is the adapter's).

A fixture or a registration step puts the part within millimetres of where it was planned; planning
it again costs seconds. The passes are bound to the part, so they move with it: every pass
via-point's tool pose is carried by the part's displacement D = X_WP_new X_WP_old^-1 and solved again
by the analytic IK on its stored branch, nearest the stored joints. Transitions keep their shape, their
interior via-points shifted by the blend of their ends' moves. Every segment's chord is certified
again against the cell (the fixtures and the table do not move with the part); a transition that now
collides is planned again (OMPL, as a fresh plan would) and one pass that collides ends the attempt.
The candidates keep their durations as a warm start: each is evaluated on the moved via-points, and
one that breaks a limit is slowed uniformly by the factor its worst binding constraint asks for
(velocity scales as 1/s, acceleration 1/s^2, jerk 1/s^3, torque about 1/s^2), which keeps every pass
at one speed. The recommended candidate is then verified independently, as every plan is. Whatever
stops the adaptation says why (:class:`AdaptStatus`), and the caller plans afresh or refuses.
"""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field, replace
from enum import Enum
from typing import TYPE_CHECKING

import numpy as np

from scancell.cell import transforms as tf
from scancell.cell.kinematics import fk_batch, ik_many
from scancell.schemas.errors import PlanError
from scancell.schemas.results import PlanResult, Segments, Transition, Verification
from scancell.service.planning import decision
from scancell.service.planning.candidate import candidates_from, verify_candidate
from scancell.service.planning.constraints import KINDS, ClearanceTube
from scancell.service.planning.energy import energy_model
from scancell.service.planning.path_planning import PlannerSettings, connect
from scancell.service.planning.route import rest_to_rest_stations
from scancell.service.planning.termination import NEVER, Termination
from scancell.service.planning.timing import TimingProblem

if TYPE_CHECKING:
    from scancell.service.planning.plan import TaskContext

MAX_JOINT_MOVE_RAD = 0.35     # a pass via-point whose IK moved farther than this jumped branch or wrist
MAX_PASS_STEP_RAD = 0.6       # consecutive pass via-points at most this far apart (as waypoints.solve_chain)
CERTIFY_TOL_M = 2e-3          # the chord bounds are refined to this, as a fresh plan certifies them
PASS_TOL_M = 1e-2             # ... a pass chord (short, its spline close to it) to this
SPLIT_ROUNDS = 8              # halvings of the transition chords the spline strays too far from
RETIME_ROUNDS = 4             # evaluations of the slowed candidates before one is dropped
ORDER = {"velocity": 1.0, "acceleration": 2.0, "jerk": 3.0, "torque": 2.0}   # g + 1 ~ s^-order


class AdaptStatus(str, Enum):
    ADAPTED = "adapted"
    NOT_A_SCAN = "not_a_scan"            # only scan plans are bound to the part
    BEYOND_BOUND = "beyond_bound"        # the part moved farther than the cell's bound
    UNREACHABLE = "unreachable"          # a moved pass pose has no IK solution within the ranges
    BRANCH = "branch"                    # ... only on another branch, or by a jump
    PASS_COLLIDES = "pass_collides"      # a moved pass comes nearer an obstacle than the margin
    NO_PATH = "no_path"                  # a colliding transition could not be planned again
    NOT_RETIMED = "not_retimed"          # no candidate holds the limits on the moved via-points
    NOT_VERIFIED = "not_verified"        # the recommended candidate failed independent verification


@dataclass(frozen=True)
class Adaptation:
    """What became of an attempt: the adapted result (ADAPTED) or why there is none."""

    status: AdaptStatus
    detail: str
    translation_m: float
    rotation_deg: float
    result: PlanResult | None = None
    timings_ms: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.status is AdaptStatus.ADAPTED


def displacement(X_WP_old: np.ndarray, X_WP_new: np.ndarray) -> tuple[float, float, np.ndarray]:
    """How far the part's origin moved (m), how far it turned (deg), and D (4, 4) with X_new = D X_old."""
    X_WP_old, X_WP_new = np.asarray(X_WP_old, float), np.asarray(X_WP_new, float)
    D = X_WP_new @ tf.inverse(X_WP_old)
    R = X_WP_new[:3, :3] @ X_WP_old[:3, :3].T
    angle = float(np.degrees(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))))
    return float(np.linalg.norm(X_WP_new[:3, 3] - X_WP_old[:3, 3])), angle, D


def _runs(flags: np.ndarray) -> list[tuple[int, int, bool]]:
    """Maximal runs of equal segment flags as (first via-point, last via-point, flag)."""
    out, start = [], 0
    for i in range(1, len(flags) + 1):
        if i == len(flags) or flags[i] != flags[start]:
            out.append((start, i, bool(flags[start])))
            start = i
    return out


def _moved_pass(cell, Q: np.ndarray, D: np.ndarray, ranges: np.ndarray) -> tuple[AdaptStatus, np.ndarray, str]:
    """A pass's via-points Q (k, 6) for its tool poses carried by D: each solved again, nearest the
    stored joints, all on one branch, none jumping."""
    _, X_WT = fk_batch(cell, Q)
    results = ik_many(cell, D @ X_WT, "tcp", q_near=Q[0], position_rad=ranges)
    out, branch = np.empty_like(Q), None
    for k, (r, q_old) in enumerate(zip(results, Q)):
        if r.ok and np.abs(r.solutions[0] - q_old).max() > MAX_JOINT_MOVE_RAD:
            # near the wrist singularity the free wrist angle comes from the reference: its own stored joints
            r = ik_many(cell, (D @ X_WT[k])[None], "tcp", q_near=q_old, position_rad=ranges)[0]
        if not r.ok:
            return AdaptStatus.UNREACHABLE, Q, f"a moved pass pose is unreachable: {r.reason}"
        sols = r.solutions + np.round((q_old - r.solutions) / (2 * np.pi)) * (2 * np.pi)
        inside = np.all((sols >= ranges[:, 0]) & (sols <= ranges[:, 1]), axis=1)
        d = np.where(inside, np.abs(sols - q_old).max(axis=1), np.inf)
        i = int(np.argmin(d))
        if not np.isfinite(d[i]) or d[i] > MAX_JOINT_MOVE_RAD:
            return AdaptStatus.UNREACHABLE, Q, f"a moved pass pose is out of reach on the pass's branch: its nearest " \
                                               f"solution is {d[i]:.3g} rad from the stored joints (at most " \
                                               f"{MAX_JOINT_MOVE_RAD} rad), on another branch"
        if branch is not None and r.branches[i] != branch:
            return AdaptStatus.BRANCH, Q, "the moved pass would change IK branch within the pass"
        branch = r.branches[i]
        out[k] = sols[i]
        if k and np.abs(out[k] - out[k - 1]).max() > MAX_PASS_STEP_RAD:
            return AdaptStatus.BRANCH, Q, "the moved pass would flip between two of its via-points"
    return AdaptStatus.ADAPTED, out, ""


def _required_scale(G: np.ndarray, J: int) -> np.ndarray:
    """(P,) the uniform slow-down s >= 1 each row's joint constraints ask for (inf: one no slow-down
    fixes, a position or a clearance bound)."""
    s = np.ones(len(G))
    for k, kind in enumerate(KINDS):
        g = G[:, k * J:(k + 1) * J].max(axis=1)
        if kind in ORDER:
            s = np.maximum(s, np.maximum(g + 1.0, 1.0) ** (1.0 / ORDER[kind]))
        else:
            s = np.where(g > 0, np.inf, s)
    return np.where(np.any(G[:, len(KINDS) * J:] > 0, axis=1), np.inf, s)


def _merged(ev, again, rows: np.ndarray):
    """``ev`` with the evaluation ``again`` in place of its rows ``rows`` (bool), field by field."""
    def put(a, b):
        if a is None:
            return None
        if isinstance(a, dict):
            return {k: put(a[k], b[k]) for k in a}
        out = np.array(a, copy=True)
        out[rows] = b
        return out

    return type(ev)(*(put(getattr(ev, f.name), getattr(again, f.name)) for f in dataclasses.fields(ev)))


def adapt(stored: PlanResult, X_WP_old: np.ndarray, ctx: TaskContext, termination: Termination = NEVER) -> Adaptation:
    """``stored`` (planned with the part at ``X_WP_old``) adapted to the part where ``ctx``'s cell has it."""
    t0 = time.perf_counter()
    ms: dict = {}

    def lap(name: str) -> None:
        nonlocal t0
        now = time.perf_counter()
        ms[name] = (now - t0) * 1e3
        t0 = now

    task, cell, limits = ctx.task, ctx.cell, ctx.limits
    cfg = cell.config.planning
    moved, turned, D = displacement(X_WP_old, cell.X_WP)

    def stop(status: AdaptStatus, detail: str) -> Adaptation:
        return Adaptation(status, detail, moved, turned, None, ms)

    if stored.scan is None or stored.segments is None:
        return stop(AdaptStatus.NOT_A_SCAN, "only a scan plan moves with its part")
    if not (np.isfinite(moved) and np.isfinite(turned)):
        return stop(AdaptStatus.BEYOND_BOUND, "the part's pose or the stored one is not a finite transform")
    if moved > cfg.adapt_max_translation_m or turned > cfg.adapt_max_rotation_deg:
        return stop(AdaptStatus.BEYOND_BOUND, f"the part moved {moved * 1e3:.2f} mm and turned {turned:.2f} deg from "
                    f"the stored plan's pose; a plan is adapted within {cfg.adapt_max_translation_m * 1e3:g} mm and "
                    f"{cfg.adapt_max_rotation_deg:g} deg (planning.adapt_max_translation_m, adapt_max_rotation_deg)")
    ranges = np.asarray(limits.position_rad, float)
    ws, margin = cell.workspace(), cell.config.collision_margin_m
    Q_old = np.asarray(stored.via_points, float)
    scan = np.asarray(stored.segments.scan, bool)
    H_old = np.array([c.durations_s for c in stored.candidates], float)

    # the passes move with the part; the transitions keep their shape between their moved ends
    Q = Q_old.copy()
    runs = _runs(scan)
    for a, b, is_pass in runs:
        if is_pass:
            status, Q[a:b + 1], detail = _moved_pass(cell, Q_old[a:b + 1], D, ranges)
            if status is not AdaptStatus.ADAPTED:
                return stop(status, detail)
    for a, b, is_pass in runs:
        if not is_pass:
            arc = np.r_[0.0, np.cumsum(np.abs(np.diff(Q_old[a:b + 1], axis=0)).max(axis=1))]
            lam = arc / arc[-1] if arc[-1] > 0 else np.linspace(0.0, 1.0, b - a + 1)
            Q[a:b + 1] = Q_old[a:b + 1] + np.outer(1.0 - lam, Q[a] - Q_old[a]) + np.outer(lam, Q[b] - Q_old[b])
    lap("adapt_ik")

    # every chord certified again; a transition with one that is not is planned again
    d = [ws.collision.pair_distances(q) for q in Q]
    weights: dict = {}                               # a chord's motion bounds, for its certificate and its tube

    def chord_weights(qa: np.ndarray, qb: np.ndarray) -> tuple:
        key = (qa.tobytes(), qb.tobytes())
        if key not in weights:
            weights[key] = ws.collision.segment_weights(qa, qb)
        return weights[key]

    pieces: list[tuple[np.ndarray, np.ndarray, np.ndarray, bool, np.ndarray]] = []  # Q, clearance, H, scan, offsets
    replanned: list[Transition] = []
    settings = PlannerSettings.from_cell(cell)
    for a, b, is_pass in runs:
        lbs, ok, tol = [], True, PASS_TOL_M if is_pass else CERTIFY_TOL_M
        for i in range(a, b):
            good, lb, _ = ws.collision.certify_segment(Q[i], Q[i + 1], margin, tol_m=tol, da=d[i], db=d[i + 1],
                                                       weights=chord_weights(Q[i], Q[i + 1]))
            lbs.append(lb)
            ok &= good
        if ok:
            pieces.append((Q[a:b + 1], np.array(lbs), H_old[:, a:b], is_pass, np.arange(a, b + 1)))
            continue
        if is_pass:
            return stop(AdaptStatus.PASS_COLLIDES, f"the moved pass over via-points {a}..{b} comes nearer than "
                        f"{margin} m to an obstacle")
        termination.check("adapt")
        label = f"transition {a} -> {b} (adapted)"
        try:
            c = connect(cell, ws, Q[a], Q[b], settings, ranges, label, termination)
        except PlanError as exc:
            return stop(AdaptStatus.NO_PATH, f"{label}: {exc.message}")
        Q2, lb2, coeff = rest_to_rest_stations(c.Q, c.pair_clearance_m)
        H2 = H_old[:, a:b].sum(axis=1, keepdims=True) * coeff[None]
        pieces.append((Q2, lb2, H2, False, np.r_[a, np.full(len(Q2) - 2, -1), b]))
        replanned.append(Transition(label, c.method, int(len(c.Q)), float(c.planning_ms), int(c.states_checked),
                                    float(c.clearance_m.min())))
    Q = np.vstack([pieces[0][0][:1]] + [p[0][1:] for p in pieces])
    clear = np.vstack([p[1] for p in pieces])
    H = np.hstack([p[2] for p in pieces])
    scan_new = np.concatenate([np.full(len(p[0]) - 1, p[3]) for p in pieces])
    new_index = {}                                   # stored via-point -> its index after re-planning
    base = 0
    for p in pieces:
        for k, old in enumerate(p[4]):
            if old >= 0:
                new_index[int(old)] = base + k
        base += len(p[0]) - 1
    lap("adapt_certify")

    # the stored durations as a warm start, each candidate slowed as far as its limits ask; a transition
    # chord the spline strays too far from is halved first (as a fresh plan's timing problem does)
    energy = energy_model(stored.energy_model or task.energy_model, cell.robot)
    for rounds in range(SPLIT_ROUNDS + 1):
        W = np.array([chord_weights(qa, qb)[0] for qa, qb in zip(Q[:-1], Q[1:])])
        U = chord_weights(Q[0], Q[1])[1]                     # the pairs' own, the same for every chord
        n = len(Q) - 1
        problem = TimingProblem(Q, limits, np.full(n, 1e-3), np.full(n, np.inf), cell.rnea, energy,
                                name=task.task_id, constraints=(ClearanceTube(clear, W, U, margin),),
                                samples_per_segment=4)
        ev = problem.evaluate(H)
        split = np.flatnonzero((ev.G_extra_segments[:, :, 0] > 0).any(axis=0) & ~scan_new)
        if not len(split) or rounds == SPLIT_ROUNDS:
            break
        Q = np.insert(Q, split + 1, (Q[split] + Q[split + 1]) / 2.0, axis=0)   # on the certified chord
        clear = np.insert(clear, split + 1, clear[split], axis=0)
        H = H.copy()
        H[:, split] /= 2.0
        H = np.insert(H, split + 1, H[:, split], axis=1)
        scan_new = np.insert(scan_new, split + 1, scan_new[split])
        new_index = {k: v + int((split < v).sum()) for k, v in new_index.items()}
    J = Q.shape[1]
    idx, scale = np.arange(len(H)), np.ones(len(H))        # the surviving stored candidates, their slow-down
    for _ in range(RETIME_ROUNDS):
        bad = ~ev.feasible
        if not bad.any():
            break
        need = _required_scale(ev.G, J)
        fixable = ~bad | np.isfinite(need)
        if not fixable.any():
            worst = np.argmax(ev.G.max(axis=0))
            kinds = list(KINDS) + list(problem.extra_kinds)
            why = kinds[worst // J] if worst < len(KINDS) * J else kinds[len(KINDS) + worst - len(KINDS) * J]
            return stop(AdaptStatus.NOT_RETIMED, f"no stored candidate holds the limits on the moved via-points: "
                        f"the {why} constraint, which no slow-down relaxes, binds every one")
        scale = np.where(bad, scale * need * 1.002, scale)
        idx, scale = idx[fixable], scale[fixable]
        if not len(idx):
            break
        again = problem.evaluate(H[idx][bad[fixable]] * scale[bad[fixable], None])
        ev = _merged(ev.take(np.flatnonzero(fixable)), again, bad[fixable])
    held = ev.feasible if len(idx) else np.zeros(0, bool)
    if not held.any():
        return stop(AdaptStatus.NOT_RETIMED, "no stored candidate holds the limits on the moved via-points, "
                    "however slowed")
    idx, scale, ev = idx[held], scale[held], ev.take(np.flatnonzero(held))
    H = H[idx] * scale[:, None]
    lap("adapt_retime")

    speeds = np.array([stored.candidates[i].pass_speeds_m_s for i in idx], float) / scale[:, None]
    clearances = np.maximum(ev.clearance_m(), 0.0).min(axis=1)
    cands = candidates_from(H, ev, clearances, decision.pseudo_weights(ev.F), speeds)
    rec = decision.select(ev.F, stored.policy or task.selection.policy) if len(cands) > 1 else 0
    passes = tuple(replace(p, via_window=(new_index[int(p.via_window[0])], new_index[int(p.via_window[1])]),
                           path_m=np.round(np.asarray(p.path_m, float) @ D[:3, :3].T + D[:3, 3], 7))
                   for p in stored.scan.passes)
    summary = replace(stored.scan, passes=passes, report=())
    info = {"from_task": stored.task_id, "translation_mm": moved * 1e3, "rotation_deg": turned,
            "replanned_transitions": len(replanned), "retimed": int((scale > 1.0).sum()),
            "dropped": len(stored.candidates) - len(idx)}
    result = dataclasses.replace(
        stored, task_id=task.task_id, candidates=cands, recommended=int(rec), via_points=Q,
        segments=Segments(scan_new.tolist(), clear.min(axis=1).tolist()),
        transitions=tuple(stored.transitions or ()) + tuple(replanned), time_optimal_s=float(ev.F[:, 0].min()),
        scan=summary, reused_from=None, adapted=info, signature=None, verification=None, timings_ms={})
    report = verify_candidate(result, int(rec), cell, limits)
    lap("adapt_verify")
    if not report.ok:
        return stop(AdaptStatus.NOT_VERIFIED, f"the adapted recommended candidate failed verification: "
                    f"{report.summary()}")
    rate = cell.config.scanner.profile_rate_hz
    figs = tuple(replace(f, length_m=p.length_m, profile_spacing_m=f.speed_m_s / rate)
                 for f, p in zip(report.passes, passes))
    result = dataclasses.replace(result, scan=replace(summary, report=figs), timings_ms=dict(ms),
                                 verification=Verification.of(report, int(rec)))
    return Adaptation(AdaptStatus.ADAPTED, "", moved, turned, result, ms)

