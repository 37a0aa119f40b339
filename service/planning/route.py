"""The route of a task: the start, its waypoints as legs (given joints, tool poses through the IK,
or scan passes each an IK chain on one branch) and the certified connections between them, as the
via-points, per-segment clearances, pass membership and shared timing variables the timing problem
is built on."""
from __future__ import annotations

from collections.abc import Hashable
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np

from scancell.cell.geometry import coverage as cov
from scancell.cell.kinematics import fk
from scancell.schemas.errors import ErrorCode, PlanError
from scancell.schemas.results import Transition
from scancell.schemas.task import ScanSpec
from scancell.service.planning.constraints import PassTracking
from scancell.service.planning.energy import EnergyModel
from scancell.service.planning.path_planning import certify_path, connect
from scancell.service.planning.scan_path import ScanPlan, cause_text, generate, main_cause, restate
from scancell.service.planning.termination import NEVER, Termination
from scancell.service.planning.timing import TimingProblem, VariableMap
from scancell.service.planning.waypoints import pose_codes, solve_chain

if TYPE_CHECKING:
    from scancell.cell.model import CellModel


PLANNED_SHARE = 0.85  # the optimiser keeps pass tracking within this share of the task's tolerances


@dataclass(frozen=True)
class Leg:
    """One piece of the route: via-points ``Q`` (k, 6) whose first is the previous piece's last, the
    certified clearance of each segment and checked pair (k-1, pairs), and what the segments are: a
    scan pass's (``pass_id`` >= 0, ``measured`` the (first, end) segments of its measured section) or
    a transition's. Segments of one ``group`` share a decision variable, segment i lasting
    ``coeff[i]`` times it; without a group each segment is its own variable (``coeff`` NaN)."""

    Q: np.ndarray
    clearance: np.ndarray
    label: str
    scan: bool
    pass_id: int
    coeff: np.ndarray
    measured: tuple[int, int] | None
    group: Hashable | None

    def __post_init__(self) -> None:
        Q = np.asarray(self.Q, float)
        n = len(Q) - 1
        coeff = np.asarray(self.coeff, float)
        clearance = np.asarray(self.clearance, float)
        if n < 1 or len(clearance) != n or len(coeff) != n:
            raise ValueError(f"leg {self.label!r}: {len(Q)} via-points need {n} clearances and coefficients, "
                             f"got {len(clearance)} and {len(coeff)}")
        object.__setattr__(self, "Q", Q)
        object.__setattr__(self, "clearance", clearance)
        object.__setattr__(self, "coeff", coeff)

    @property
    def segments(self) -> int:
        return len(self.Q) - 1

    def measured_mask(self) -> np.ndarray:
        i = np.arange(self.segments)
        return np.zeros(self.segments, bool) if self.measured is None else \
            (self.measured[0] <= i) & (i < self.measured[1])

    def halved(self, local: np.ndarray) -> Leg:
        """The leg with the chord midpoint inserted into each given segment; the halves keep the
        segment's certified clearance (they lie on its chord) and half its time coefficient."""
        local = np.unique(np.asarray(local, int))
        mids = (self.Q[local] + self.Q[local + 1]) / 2.0
        Q = np.insert(self.Q, local + 1, mids, axis=0)
        coeff = self.coeff.copy()
        coeff[local] /= 2.0
        return replace(self, Q=Q, clearance=np.insert(self.clearance, local + 1, self.clearance[local], axis=0),
                       coeff=np.insert(coeff, local + 1, coeff[local]))


@dataclass
class Route:
    """The start and the legs after it, each joining the last; per segment (in route order) whether it
    belongs to a scan pass, its certified chord clearance, its pass (-1 for a transition), its pace
    coefficient and whether it is in the pass's measured section."""

    start: np.ndarray
    legs: list[Leg] = field(default_factory=list)

    def add(self, Q: np.ndarray, scan: bool, clearance: np.ndarray, label: str, pass_id: int = -1,
            coeff: np.ndarray | None = None, measured: tuple[int, int] | None = None,
            group: Hashable | None = None) -> None:
        """Append a leg that starts where the route ends."""
        n = len(Q) - 1
        leg = Leg(Q, clearance, label, scan, pass_id, np.full(n, np.nan) if coeff is None else coeff, measured, group)
        if np.abs(self.end - leg.Q[0]).max() > 1e-9:
            raise AssertionError(f"route legs must join: {label!r} starts away from the route's end")
        self.legs.append(leg)

    @property
    def end(self) -> np.ndarray:
        return self.legs[-1].Q[-1] if self.legs else np.asarray(self.start, float)

    @property
    def Q(self) -> np.ndarray:
        """(n, 6) via-points: the start, then each leg's after its first."""
        return np.vstack([np.asarray(self.start, float)[None]] + [leg.Q[1:] for leg in self.legs])

    @property
    def pass_id(self) -> np.ndarray:
        return np.concatenate([np.full(leg.segments, leg.pass_id, int) for leg in self.legs] or [np.zeros(0, int)])

    @property
    def measured(self) -> np.ndarray:
        return np.concatenate([leg.measured_mask() for leg in self.legs] or [np.zeros(0, bool)])

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Via-points (n, 6), per segment whether it scans (n-1,) and its clearance (n-1, pairs)."""
        return (self.Q, np.concatenate([np.full(leg.segments, leg.scan, bool) for leg in self.legs]),
                np.concatenate([leg.clearance for leg in self.legs]))

    def split(self, segments) -> None:
        """Insert the chord midpoint into each given transition segment (route indices). Pass
        segments are never split: their via poses are the planned path."""
        segments = {int(k) for k in segments}
        a = 0
        for j, leg in enumerate(self.legs):
            local = np.array([k - a for k in segments if a <= k < a + leg.segments], int)
            if len(local) and leg.pass_id < 0:
                self.legs[j] = leg.halved(local)
            a += leg.segments

    def variables(self) -> VariableMap:
        """One variable per group (a pass's pace, a transition's duration), one per other segment."""
        var: list[int] = []
        coeff: list[float] = []
        of: dict[Hashable, int] = {}
        k = 0
        for leg in self.legs:
            if leg.group is None:
                var += range(k, k + leg.segments)
                coeff += [1.0] * leg.segments
                k += leg.segments
            else:
                if leg.group not in of:
                    of[leg.group] = k
                    k += 1
                var += [of[leg.group]] * leg.segments
                coeff += leg.coeff.tolist()
        return VariableMap(np.array(var, int), np.array(coeff, float), k)

    def windows(self) -> list[tuple[int, int]]:
        """(first, last) via-point index of the measured section of every scan pass."""
        out = []
        ids, meas = self.pass_id, self.measured
        for p in sorted(set(ids[ids >= 0].tolist())):
            seg = np.flatnonzero((ids == p) & meas)
            out.append((int(seg[0]), int(seg[-1] + 1)))
        return out


def check_joints(Q: np.ndarray, ranges: np.ndarray, field_name: str) -> None:
    lo, hi = ranges[:, 0], ranges[:, 1]
    bad = np.argwhere((lo - 1e-9 > Q) | (hi + 1e-9 < Q))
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


def free_or_connect(cell: CellModel, ws, route: Route, qa, qb, settings, ranges, label, counters, leg=None,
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


def given_legs(cell: CellModel, ws, route: Route, Q: np.ndarray, settings, ranges, counters, label: str,
                termination: Termination = NEVER) -> None:
    """Given via-points, kept; a segment that is not certified free gets an RRT* detour."""
    margin = cell.config.collision_margin_m
    for i in range(len(Q) - 1):
        ok, lb, n = certify_path(ws, Q[i:i + 2], margin)
        if ok:
            route.add(Q[i:i + 2], False, lb, f"{label} {i}")
        else:
            free_or_connect(cell, ws, route, Q[i], Q[i + 1], settings, ranges, f"{label} {i} -> {i + 1}", counters,
                             termination=termination)


def scan_route(cell: CellModel, ws, spec: ScanSpec, start: np.ndarray, ranges, settings, counters,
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
        for j in np.flatnonzero(tracking_failures(cell, chain.Q, p, spec)):
            codes[a + j] = codes[a + j + 1] = cov.TRACKING
        return codes

    plan0 = generate(cell, spec, X_WT0, check, termination=termination)
    route = Route(np.asarray(start, float))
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
        if tracking_failures(cell, chain.Q, p, spec).any():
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
        free_or_connect(cell, ws, route, q, Q[0], settings, ranges, f"to pass {k}", counters, leg=("leg", k),
                         termination=termination)
        route.add(Q, True, lbs, f"pass {k}", pass_id=k, coeff=p.pace_coeff_m, measured=p.measured, group=("pass", k))
        q = Q[-1]
    return route, plan


def tracking_failures(cell: CellModel, Q: np.ndarray, p, spec) -> np.ndarray:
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
