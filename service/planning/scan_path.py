"""The scan passes of a region: candidate raster lines of every view (the regular raster and the
lines halfway between), each built as a controlled motion (:mod:`scancell.service.planning.scan_pass`),
chosen by a greedy set cover of the region's area samples that the laser is predicted to see
(:mod:`scancell.cell.geometry.coverage`), then ordered by nearest endpoint from the start.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from scancell.cell.geometry import coverage as cov
from scancell.cell.geometry.coverage import COVERAGE_RADIUS_M
from scancell.cell.geometry.views import View
from scancell.cell.raycast import CellScene
from scancell.schemas.errors import ErrorCode, PlanError
from scancell.schemas.task import ScanSpec
from scancell.service.planning.scan_pass import PassBuilder, PassCheck, ScanPass, pass_pieces, pass_poses, run_of
from scancell.service.planning.termination import NEVER, Termination

if TYPE_CHECKING:
    from scancell.cell.model import CellModel


MAX_PASS_LINES = 200        # raster lines of one region: beyond it the task is refused up front
SNAP_DEG = 3.0              # a long axis this close to the view frame's x or y is taken as it

__all__ = ["PassCheck", "ScanPass", "ScanPlan", "cause_text", "generate", "main_cause", "order_passes", "restate"]


@dataclass(frozen=True)
class ScanPlan:
    passes: tuple
    spec: ScanSpec
    standoff_m: float
    line_width_m: float
    region: cov.Region
    state: np.ndarray              # (N,) per region sample: an index into coverage.REASONS
    max_speed_m_s: float           # profile rate x profile spacing
    direction_deg: float           # of the first face group's passes
    views: tuple = ()              # per candidate view: {"group", "elevation_deg", "direction_deg", "view_W"}

    @property
    def region_area_m2(self) -> float:
        return self.region.area_m2

    @property
    def coverage(self) -> float:
        return cov.fractions(self.region, self.state)["covered"]

    @property
    def coverage_se(self) -> float:
        """The sampling error of ``coverage`` (one standard deviation)."""
        return cov.coverage_error(self.region, self.state == cov.COVERED)

    def shortfall(self, cell: CellModel) -> dict:
        """Uncovered area fractions per cause, with where each lies (workpiece frame)."""
        fr = cov.fractions(self.region, self.state)
        out = {}
        for k, r in enumerate(cov.REASONS[1:], start=1):
            if fr[r] > 0:
                out[r] = {"fraction": fr[r], **(cov.where(cell, self.region, self.state == k) or {})}
        return out

    def group_summary(self) -> list[dict]:
        """Per face group: its name, area, covered fraction, uncovered fractions per cause, its passes
        (indices into ``passes``) and the views they were planned in."""
        fr = cov.group_fractions(self.region, self.state)
        out = []
        for g, fg in enumerate(self.region.groups):
            f = fr[fg.name]
            out.append({"name": fg.name, "area_m2": f["area_m2"], "coverage": f["covered"], "coverage_se": f["covered_se"],
                        "uncovered": {r: f[r] for r in cov.REASONS[1:] if f[r] > 0},
                        "normal_W": np.round(fg.normal_W, 6).tolist(),
                        "passes": [i for i, p in enumerate(self.passes) if p.group == g],
                        "views": [{k: v for k, v in w.items() if k != "group"} for w in self.views if w["group"] == g]})
        return out


def _directions(cell: CellModel, spec: ScanSpec, region: cov.Region, group: int, view: View) -> list[float]:
    """Candidate raster directions of a view (degrees in its frame): the task's ``direction_deg``
    for a view from the workpiece +z, else the group's long axis and its normal."""
    R_WV = view.R_WV
    if view.raster_W is not None:                 # a view leant away from a fixture: lines along the fixture
        d_V = R_WV.T @ view.raster_W
        return [round(float(np.degrees(np.arctan2(d_V[1], d_V[0]))), 6)]
    from_top = abs(R_WV[:, 2] @ cell.X_WP[:3, 2]) > 0.9
    if spec.direction_deg is not None and from_top:
        return [float(spec.direction_deg)]
    P = (region.points[region.visible & region.of_group(group)] - cell.X_WP[:3, 3]) @ R_WV
    if len(P) < 3:
        return [0.0]
    w, v = np.linalg.eigh(np.cov(P[:, :2].T))
    main = float(np.degrees(np.arctan2(v[1, -1], v[0, -1])))
    main = (main + 90.0) % 180.0 - 90.0
    if abs(main) <= SNAP_DEG or abs(abs(main) - 90.0) <= SNAP_DEG:   # a frame-aligned face keeps square lines
        main = 0.0 if abs(main) <= SNAP_DEG else -90.0
    return [round(main, 6), round(main + 90.0 if main < 0 else main - 90.0, 6)]


@dataclass
class _Setup:
    """One candidate raster: a face group seen from one view, along one direction."""

    builder: PassBuilder
    d_P: np.ndarray            # raster direction and cross direction in the view frame
    c_P: np.ndarray
    direction_deg: float


def _setup(cell: CellModel, spec, scene, region, standoff, width, group: int, view: View, direction: float,
           start_tcp) -> _Setup:
    th = np.radians(direction)
    d_P, c_P = np.array([np.cos(th), np.sin(th), 0.0]), np.array([-np.sin(th), np.cos(th), 0.0])
    d_W = view.R_WV @ d_P
    if start_tcp is not None and np.shape(start_tcp) == (4, 4) and start_tcp[:3, 1] @ d_W < 0:
        # the laser line is symmetric: keep the tool's y on the start's side (no half-turn of the wrist)
        d_W = -d_W
    return _Setup(PassBuilder(cell, spec, scene, region, standoff, width, d_W, group, view), d_P, c_P, float(direction))


def generate(cell: CellModel, spec: ScanSpec, start_tcp: np.ndarray | None = None, check: PassCheck | None = None,
             rng: np.random.Generator | None = None, termination: Termination = NEVER) -> ScanPlan:
    """Passes over the region's face groups that the laser is predicted to cover, ordered from
    ``start_tcp`` (a position (3,) or the start's tcp pose (4, 4), whose y axis then decides which
    way the symmetric laser line is turned).

    Each face group is rastered in each of its views (:mod:`cell.geometry.views`) along the
    direction that covers it best on geometry alone; one set cover over the candidate passes of all
    groups and views then picks the passes, checking the arm as it goes. ``check`` tells which via
    poses the arm can take (see :data:`PassCheck`); without it every pose counts as reachable.
    Raises UNREACHABLE when the region holds no visible surface or no pass fits, INVALID_REQUEST
    when a view would need more than ``MAX_PASS_LINES`` raster lines or a face group is unknown, and
    TIMEOUT or BUSY as soon as ``termination`` expires.
    """
    sc = cell.config.scanner
    standoff = sc.standoff_m if spec.standoff_m is None else spec.standoff_m
    near, far = sc.measuring_range_m
    if not near <= standoff <= far:
        raise PlanError(ErrorCode.INVALID_REQUEST,
                        f"scan.standoff_m {standoff} lies outside the scanner's measuring range [{near}, {far}] m",
                        {"field": "waypoints.scan.standoff_m"})
    width = spec.line_width_m or 2.0 * standoff * np.tan(np.radians(sc.fan_angle_deg) / 2.0)
    scene = CellScene(cell)
    rng = np.random.default_rng(0) if rng is None else rng
    region = cov.sample_region(cell, spec, scene, rng)
    if region.n == 0 or not region.visible.any():
        raise PlanError(ErrorCode.UNREACHABLE, "the scan region holds no visible surface; check region.faces, "
                        "region.bounds_m and max_normal_angle_deg", {"field": "waypoints.scan.region"})
    setups = []
    for g, fg in enumerate(region.groups):
        if not (region.visible & region.of_group(g)).any():
            continue
        for view in fg.views:     # choose each view's direction on geometry alone, then check the arm
            directions = _directions(cell, spec, region, g, view)
            if len(directions) == 1:
                su = _setup(cell, spec, scene, region, standoff, width, g, view, directions[0], start_tcp)
                if region.visible[su.builder.sel].any():     # a view leant away may have nothing beside its fixture
                    setups.append(su)
                continue
            best: tuple | None = None          # (coverage of the group, passes, direction)
            for direction in directions:
                su = _setup(cell, spec, scene, region, standoff, width, g, view, direction, start_tcp)
                trial = _cover(cell, spec, region, [su], None, start_tcp, causes=False, termination=termination)
                c = float((trial.state[region.of_group(g)] == cov.COVERED).mean())
                if best is None or c > best[0] + 0.01 or (abs(c - best[0]) <= 0.01 and len(trial.passes) < best[1]):
                    best = (c, len(trial.passes), direction)
            assert best is not None
            setups.append(_setup(cell, spec, scene, region, standoff, width, g, view, best[2], start_tcp))
    plan = _cover(cell, spec, region, setups, check, start_tcp, causes=True, termination=termination)
    if not plan.passes:
        fr = plan.shortfall(cell)
        cause = main_cause(fr)
        raise PlanError(ErrorCode.UNREACHABLE, f"no scan pass fits the region, which leaves it 0.0% covered "
                        f"({spec.coverage:.0%} required): {cause_text(cause)}",
                        {"field": "waypoints.scan", "coverage": 0.0, "uncovered": fr,
                         "groups": plan.group_summary()})
    return plan


def main_cause(shortfall: dict) -> str:
    """The cause of the largest uncovered part in a :meth:`ScanPlan.shortfall`."""
    return max(shortfall, key=lambda r: shortfall[r]["fraction"]) if shortfall else "gap"


def cause_text(cause: str) -> str:
    """What an uncovered cause means, and how to fix it where that can be said."""
    return {"occluded": "it is hidden from every view of its face group by the part itself, the table or a fixture",
            "fixture": "the scanner would come too close to a fixture",
            "reach": "the scan poses are out of the arm's reach; move the workpiece closer to the robot",
            "collision": "every IK branch of the scan poses collides",
            "incidence": "the laser meets it beyond the grazing angle",
            "range": "it lies outside the measuring range",
            "tracking": "its passes cannot keep the path, speed and standoff tolerances (a crease or step next to them)",
            "gap": "no pass goes over it (region narrower than the line spacing or too short)"}.get(cause, cause)


def _offsets(su: _Setup) -> list[float]:
    """The raster line offsets of a setup: the regular raster over its group's visible samples and
    the lines between (candidates for the set cover)."""
    b, c_P = su.builder, su.c_P
    region = b.region
    P = (region.points[b.sel[region.visible[b.sel]]] - b.o_P) @ b.R_WP
    cs = P @ c_P
    lo, hi = cs.min(), cs.max()
    width, spec = b.width, b.spec
    step = width * (1.0 - spec.overlap)
    n_lines = 1 if hi - lo <= width else int(np.ceil((hi - lo - width) / step)) + 1
    if n_lines > MAX_PASS_LINES:
        raise PlanError(ErrorCode.INVALID_REQUEST, f"the region is {hi - lo:.3f} m across: at a line width of "
                        f"{width * 1e3:.2f} mm and overlap {spec.overlap:g} it needs {n_lines} raster lines, more than "
                        f"{MAX_PASS_LINES}; widen scan.line_width_m, lower scan.overlap or narrow the region",
                        {"field": "waypoints.scan.line_width_m", "lines": n_lines, "limit": MAX_PASS_LINES})
    base = [0.5 * (lo + hi)] if n_lines == 1 else list(np.linspace(lo + width / 2, hi - width / 2, n_lines))
    gap = step if n_lines == 1 else (base[1] - base[0])
    extra = [o + gap * f for o in base[:-1] for f in (0.25, 0.5, 0.75)] + [lo + width / 4, hi - width / 4]
    return sorted(set(np.round(base + extra, 6)))


def _cover(cell: CellModel, spec, region: cov.Region, setups: list, check, start_tcp, causes: bool = True,
           termination: Termination = NEVER) -> ScanPlan:
    """A greedy set cover of the region's samples over the candidate passes of ``setups``; with
    ``check``, every chosen pass is checked and replaced by its feasible pieces until the cover
    holds only feasible passes."""
    pool: list = []                      # [pass, run, checked, covers, returns, setup]
    for su in setups:
        b = su.builder
        for off in _offsets(su):
            termination.check("waypoints")
            for run in b.runs(off, su.d_P, su.c_P):
                pool += [[p, None if check is None else run, check is None, None, None, su]
                         for p in pass_pieces(b, run, b.d_W, None, b.dropped)]
    N = region.n
    w = region.weights                   # gains in area: a densely sampled small group counts as its area
    w0 = float(w[0]) if N else 0.0

    def gain(m: np.ndarray) -> float:
        return np.count_nonzero(m) * w0 if region.weight is None else float(w[m].sum())

    need = {g: max(float(w[region.of_group(g)].max(initial=0.0)), 0.005 * float(w[region.of_group(g)].sum()))
            for g in range(len(region.groups))}
    while True:
        for e in pool:
            if e[3] is None:
                termination.check("waypoints")
                e[4] = e[5].builder.predict(e[0])
                e[3] = cov.covered_by(region, e[4]["valid"], COVERAGE_RADIUS_M) & region.visible
        chosen: list[int] = []
        got = np.zeros(N, bool)
        while True:
            gains = [gain(e[3] & ~got) if i not in chosen else -1.0 for i, e in enumerate(pool)]
            ok = [i for i, gn in enumerate(gains) if gn >= need[pool[i][0].group]]
            if not ok:
                break
            i = max(ok, key=lambda i: (gains[i], -i))
            chosen.append(i)
            got |= pool[i][3]
        unchecked = [i for i in chosen if not pool[i][2]]
        if not unchecked:
            break
        for i in sorted(unchecked, reverse=True):   # replace each by its feasible pieces
            p, run, su = pool[i][0], pool[i][1], pool[i][5]
            codes = check(p)
            if not codes.any():
                pool[i][2] = True
                continue
            sub_run = run_of(run, p)
            pool.pop(i)
            b = su.builder
            pool += [[q, None, True, None, None, su] for q in pass_pieces(b, sub_run, b.d_W, check, b.dropped)]
    passes = [replace(pool[i][0], covers=pool[i][3])
              for i in sorted(chosen, key=lambda i: (pool[i][0].group, pool[i][0].offset_m, i))]
    refused = [pool[i][4] for i in chosen]
    if causes:
        state = _states([su.builder for su in setups], region, got, refused)
    else:                              # choosing a direction: coverage is all that counts
        state = np.where(got, cov.COVERED, cov.GAP).astype(np.int8)
    start = passes[0].X_WT[0, :3, 3] if (start_tcp is None and passes) else np.asarray(start_tcp)[..., :3, 3] \
        if np.shape(start_tcp) == (4, 4) else start_tcp
    ordered = order_passes(passes, start) if passes else []
    views = tuple({"group": su.builder.group, "elevation_deg": su.builder.view.elevation_deg,
                   **({"away_from": su.builder.view.away_from} if su.builder.view.away_from else {}),
                   "direction_deg": su.direction_deg, "view_W": np.round(su.builder.z_W, 6).tolist()} for su in setups)
    return ScanPlan(tuple(ordered), spec, setups[0].builder.standoff if setups else 0.0,
                    setups[0].builder.width if setups else 0.0, region, state,
                    cell.config.scanner.profile_rate_hz * spec.profile_spacing_m,
                    float(setups[0].direction_deg) if setups else 0.0, views)


def _states(builders: list, region: cov.Region, covered: np.ndarray, returns: list) -> np.ndarray:
    state = np.full(region.n, cov.GAP, np.int8)
    for reason in ("range", "incidence"):
        pts = np.vstack([r[reason] for r in returns]) if returns else np.zeros((0, 3))
        state[cov.covered_by(region, pts, COVERAGE_RADIUS_M)] = getattr(cov, reason.upper())
    for b in builders:
        for run, code in b.dropped:                     # what a dropped stretch would have covered
            if run.n < 2:
                continue
            X = pass_poses(run.m_tcp[::2], run.m_axis[::2], b.d_W)
            hits = cov.laser_returns(b.optics, b.scene, X)["valid"]
            m = cov.covered_by(region, hits, COVERAGE_RADIUS_M) & (state == cov.GAP)
            state[m] = code
    state[~region.visible] = cov.OCCLUDED
    state[covered] = cov.COVERED
    return state


def restate(cell: CellModel, plan: ScanPlan, keep: list[int], reasons: dict[int, int]) -> ScanPlan:
    """The plan with only passes ``keep`` (indices into plan.passes); samples only the others covered
    take the reason given for their pass."""
    passes = [plan.passes[i] for i in keep]
    got = np.zeros(plan.region.n, bool)
    for p in passes:
        got |= p.covers
    state = plan.state.copy()
    for i, p in enumerate(plan.passes):
        if i not in keep:
            state[p.covers & ~got] = reasons.get(i, cov.COLLISION)
    state[got] = cov.COVERED
    return replace(plan, passes=tuple(passes), state=state)


def order_passes(passes: list, start: np.ndarray) -> list:
    """Face group by face group, each entered at the pass end nearest to where the last one left
    off; inside a group greedy nearest endpoint, each pass running from its nearer end."""
    left = list(passes)
    out = []
    here = np.asarray(start, float)
    group = None
    while left:
        cand = [(i, p) for i, p in enumerate(left) if p.group == group] or list(enumerate(left))
        _, i, e = min(((np.linalg.norm(p.X_WT[e, :3, 3] - here), i, e) for i, p in cand for e in (0, -1)))
        p = left.pop(i)
        p = p if e == 0 else p.reversed()
        out.append(p)
        group = p.group
        here = p.X_WT[-1, :3, 3]
    return out
