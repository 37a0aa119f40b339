"""One scan pass as a controlled motion over the workpiece surface.

A pass is a raster line in the workpiece xy plane along ``direction_deg``, ray-cast (open3d) onto
the region every millimetre. Its *measured section* follows the surface: the laser centre meets the
surface at the standoff, the laser axis is the footprint-averaged surface normal (smoothed along the
pass, never more than ``max_tilt_deg`` from the local normal), the laser line (tcp x) lies across
the pass and tcp y along the raster direction on every pass. A pass is split where it leaves the
region, where the surface steps (the standoff would jump), and where the scanner body would come too
close to a fixture. Before and after the measured section the tcp runs in and out along the path's
tangent over ``run_in_m``: from near rest to the pass speed with a quintic smoothstep profile, so
the arm accelerates outside the measured section.

Timing is part of the pass: the via-poses of the measured section are spaced by the path's
curvature (at most ``pose_spacing_m``) and each segment lasts ``pace * arc length``; the run-in and
run-out stations are placed so that the same pace gives the smoothstep profile. One pace (1 / pass
speed) per pass is the optimiser's variable (see :mod:`scancell.service.planning.timing`).
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np
from scipy.ndimage import gaussian_filter1d, maximum_filter1d
from scipy.spatial import cKDTree

from scancell.cell.geometry import coverage as cov
from scancell.cell.geometry.views import View
from scancell.cell.raycast import CellScene, LaserOptics
from scancell.schemas.task import ScanSpec

if TYPE_CHECKING:
    from scancell.cell.model import CellModel


TRACE_STEP_M = 0.001        # ray spacing of a pass trace
RUN_SEGMENTS = 5            # segments of a run-in (and of a run-out)
PREDICT_STEP_M = 0.002      # exposure spacing of the coverage prediction
BODY_ROOM_M = 0.02          # room kept between the scanner body and a fixture, beyond the margin
MIN_PASS_M = 0.005          # shorter measured sections are not scanned
GRADING = 0.25              # via spacing grows by at most this per metre of path
TRACKING_TRIM_M = 0.008     # a measured section that cannot be tracked loses this much around the trouble


@dataclass(frozen=True)
class ScanPass:
    """One pass. Via poses ``X_WT`` (K, 4, 4): run-in stations, the measured section's poses
    ``measured[0]..measured[1]``, run-out stations; segment i lasts ``pace * pace_coeff_m[i]`` (K-1,).
    ``path_W`` (M, 3) is the planned tcp path of the measured section in travel order (1 mm),
    ``axis_W`` (M, 3) the laser axis along it and ``surface_W`` (M, 3) where the laser centre meets
    the surface."""

    X_WT: np.ndarray
    measured: tuple[int, int]
    pace_coeff_m: np.ndarray
    path_W: np.ndarray
    axis_W: np.ndarray
    surface_W: np.ndarray
    offset_m: float = 0.0
    group: int = 0                     # index of its face group in the region
    max_incidence_deg: float = 89.0    # largest angle between the laser axis and the surface it measures
    covers: np.ndarray | None = field(default=None, repr=False)   # (N,) region samples it is predicted to cover
    standoff_error_m: np.ndarray | None = field(default=None, repr=False)  # (M,) of the planned path itself

    @property
    def length_m(self) -> float:
        return float(np.linalg.norm(np.diff(self.path_W, axis=0), axis=1).sum())

    @property
    def n_segments(self) -> int:
        return len(self.X_WT) - 1

    def measured_lines(self) -> list[np.ndarray]:
        """Per measured segment the planned tcp path between its two via poses (k_i, 3)."""
        arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(self.path_W, axis=0), axis=1))]
        a, b = self.measured
        at = np.r_[0.0, np.cumsum(self.pace_coeff_m[a:b])]
        at *= arc[-1] / at[-1] if at[-1] > 0 else 1.0
        out = []
        for s0, s1 in zip(at[:-1], at[1:]):
            inner = (arc > s0) & (arc < s1)
            ends = _interp(arc, self.path_W, np.array([s0, s1]))
            out.append(np.vstack([ends[:1], self.path_W[inner], ends[1:]]))
        return out

    def reversed(self) -> ScanPass:
        K = len(self.X_WT)
        a, b = self.measured
        return replace(self, X_WT=self.X_WT[::-1], measured=(K - 1 - b, K - 1 - a), pace_coeff_m=self.pace_coeff_m[::-1],
                       path_W=self.path_W[::-1], axis_W=self.axis_W[::-1], surface_W=self.surface_W[::-1],
                       standoff_error_m=None if self.standoff_error_m is None else self.standoff_error_m[::-1])

    def segment_standoff_errors(self) -> np.ndarray:
        """(measured segments,) the largest standoff error of the planned path within each segment."""
        arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(self.path_W, axis=0), axis=1))]
        a, b = self.measured
        at = np.r_[0.0, np.cumsum(self.pace_coeff_m[a:b])]
        at *= arc[-1] / at[-1] if at[-1] > 0 else 1.0
        err = np.zeros(len(arc)) if self.standoff_error_m is None else self.standoff_error_m
        seg = np.clip(np.searchsorted(at, arc, side="right") - 1, 0, b - a - 1)
        out = np.zeros(b - a)
        np.maximum.at(out, seg, err)
        return out


PassCheck = Callable[["ScanPass"], np.ndarray]
"""Feasibility of a pass's via poses -> (K,) codes: 0 when the arm can take the pose and follow the
pass there, else coverage.REACH, coverage.COLLISION or coverage.TRACKING."""


@dataclass
class _Run:
    """A stretch of one raster line over the part (1 mm samples, trace order) whose samples
    ``i0:i1`` lie on the region and are to be measured; the samples around them (on the part, no
    step) carry the run-in and run-out along the surface."""

    surface: np.ndarray     # (M, 3)
    axis: np.ndarray        # (M, 3)
    tcp: np.ndarray         # (M, 3)
    offset: float
    i0: int
    i1: int

    @property
    def arc(self) -> np.ndarray:
        return np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(self.tcp, axis=0), axis=1))]

    @property
    def m_tcp(self) -> np.ndarray:
        return self.tcp[self.i0:self.i1]

    @property
    def m_axis(self) -> np.ndarray:
        return self.axis[self.i0:self.i1]

    @property
    def n(self) -> int:
        return self.i1 - self.i0

    def cut(self, a: int, b: int) -> _Run:
        """The same stretch measuring only its measured samples a:b (relative to i0)."""
        return _Run(self.surface, self.axis, self.tcp, self.offset, self.i0 + a, self.i0 + b)


def _smoothstep_integral(x: np.ndarray) -> np.ndarray:
    """Distance under the quintic smoothstep speed profile 6x^5 - 15x^4 + 10x^3 (integral 0..x)."""
    return x ** 6 - 3.0 * x ** 5 + 2.5 * x ** 4


def _frames(axis: np.ndarray, along: np.ndarray) -> np.ndarray:
    """Rotations (K, 3, 3): z = -axis (laser towards the part), y = ``along`` (K, 3) made orthogonal."""
    z = -axis / np.linalg.norm(axis, axis=1, keepdims=True)
    y = along - (z * along).sum(axis=1, keepdims=True) * z
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    R = np.empty((len(z), 3, 3))
    R[:, :, 0], R[:, :, 1], R[:, :, 2] = np.cross(y, z), y, z
    return R


def pass_poses(p: np.ndarray, axis: np.ndarray, d_W: np.ndarray) -> np.ndarray:
    """tcp poses (K, 4, 4) at positions p (K, 3) along a path: the laser line (x) square to the path's
    tangent, y along the tangent in the sense of the raster direction d_W (so every pass, whichever
    way it runs, keeps the same tool orientation)."""
    if len(p) > 1:
        t = np.gradient(p, axis=0)
        n = np.linalg.norm(t, axis=1, keepdims=True)
        t = np.where(n > 1e-12, t / np.maximum(n, 1e-300), d_W[None, :])
        t *= np.where(t @ d_W < 0, -1.0, 1.0)[:, None]
    else:
        t = np.broadcast_to(d_W, p.shape)
    X = np.tile(np.eye(4), (len(p), 1, 1))
    X[:, :3, :3] = _frames(axis, t)
    X[:, :3, 3] = p
    return X


def _along(arc: np.ndarray, tcp: np.ndarray, axis: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """tcp positions and axes at arc positions s along the path (arc (M,), tcp, axis (M, 3)); beyond
    its ends the path continues along its end tangent with the end axis."""
    P, A = _interp(arc, tcp, s), _interp(arc, axis, s)
    h = min(len(arc) - 1, 5)
    for side, sel in ((0, s < arc[0]), (-1, s > arc[-1])):
        if sel.any():
            i, j = (0, h) if side == 0 else (-1, -1 - h)
            t = (tcp[j] - tcp[i]) * (1.0 if side == 0 else -1.0)
            t /= max(np.linalg.norm(t), 1e-12)
            P[sel] = tcp[i] + (s[sel] - arc[i])[:, None] * t
            A[sel] = axis[i]
    return P, A / np.linalg.norm(A, axis=1, keepdims=True)


def _interp(arc: np.ndarray, values: np.ndarray, at: np.ndarray) -> np.ndarray:
    return np.stack([np.interp(at, arc, values[:, k]) for k in range(values.shape[1])], axis=1)


@dataclass(frozen=True)
class EndsBlocked:
    """Why a run gave no pass: its run-in (``head``) or run-out (``tail``) meets a fixture."""

    head: bool
    tail: bool


class PassBuilder:
    """Pass construction for one task: the scene, the region and the settings."""

    def __init__(self, cell: CellModel, spec: ScanSpec, scene: CellScene, region: cov.Region, standoff: float, width: float,
                 d_W: np.ndarray, group: int, view: View):
        self.cell, self.spec, self.scene, self.region, self.d_W = cell, spec, scene, region, d_W
        self.standoff, self.width = standoff, width
        sc = cell.config.scanner
        self.optics = LaserOptics(sc, n_rays=int(min(sc.points_per_profile, np.ceil(width / 0.0008) + 1)))
        fg = region.groups[group]
        self.group, self.view = group, view
        self.R_WP = view.R_WV                     # the view frame (the workpiece frame for faces "top")
        self.o_P = cell.X_WP[:3, 3]
        self.z_W = self.R_WP[:, 2]
        mine = region.of_group(group)
        if view.near_xy_W is not None:            # a view leant away from a fixture scans only beside it
            (x0, y0), (x1, y1) = view.near_xy_W
            P = region.points
            mine = mine & (P[:, 0] >= x0) & (P[:, 0] <= x1) & (P[:, 1] >= y0) & (P[:, 1] <= y1)
        self.sel = np.flatnonzero(mine)
        self.R_n = view.R_W
        self.normals = region.normals[self.sel] @ view.R_W.T         # footprint normals, turned into the view
        self.tree = cKDTree(region.points[self.sel]) if len(self.sel) else None
        self.member = fg.triangles
        if fg.own_frame:                          # the top: the region's slope limit, as single-view tasks had it
            self.max_angle_deg = self.max_incidence_deg = float(spec.max_normal_angle_deg)
        else:
            n_m = region.normals[self.sel] if len(self.sel) else np.array([self.z_W])
            self.max_angle_deg = float(min(80.0, np.degrees(np.arccos(np.clip((n_m @ self.z_W).min(), -1.0, 1.0)))))
            self.max_incidence_deg = float(min(89.0, self.max_angle_deg + spec.max_tilt_deg))
        body = np.asarray(sc.body_size, float)
        self.half_body = body[:2] / 2.0 + cell.config.collision_margin_m + BODY_ROOM_M   # tcp x, y
        self.dropped: list = []                                   # (run, cause) cut away while building passes

    # --- traces ----------------------------------------------------------------------------
    def runs(self, offset: float, d_P: np.ndarray, c_P: np.ndarray) -> list[_Run]:
        """The stretches of the raster line at cross offset ``offset`` that lie on the region."""
        P = (self.region.points[self.sel] - self.o_P) @ self.R_WP
        near = np.abs(P @ c_P - offset) <= self.width / 2.0
        if not near.any():
            return []
        s = P[near] @ d_P
        pad = self.spec.run_in_m + 0.02
        s_grid = np.arange(s.min() - pad, s.max() + pad + TRACE_STEP_M, TRACE_STEP_M)
        top = float(((self.scene.V - self.o_P) @ self.R_WP)[:, 2].max()) + 1.0
        origins = (s_grid[:, None] * d_P + offset * c_P + top * np.array([0.0, 0.0, 1.0])) @ self.R_WP.T + self.o_P
        hit = self.scene.cast(origins, -self.z_W)
        t = hit["t_hit"].astype(float)
        part = (hit["geometry_ids"] == self.scene.wp_id) & np.isfinite(t)
        nrm = hit["primitive_normals"].astype(float)
        pts = origins - np.where(np.isfinite(t), t, 0.0)[:, None] * self.z_W
        tri = np.where(part, hit["primitive_ids"].astype(np.int64), 0)
        ok = part & self.member[tri] & cov.in_bounds(self.cell, pts, self.spec.bounds_m)
        # a step: the height jumps between neighbouring samples by more than the region's slope allows
        with np.errstate(invalid="ignore"):             # two misses in a row: inf - inf, not a step
            step = np.abs(np.diff(-t)) > TRACE_STEP_M * np.tan(np.radians(self.max_angle_deg)) * 1.5 + 2e-4
        cut_after = ~part[:-1] | ~part[1:] | step          # no run-in across a step or off the part
        pad_n = int(np.ceil(pad / TRACE_STEP_M))
        out = []
        edges = np.flatnonzero(np.diff(np.r_[0, ok.astype(int), 0]))
        for a, b in zip(edges[::2], edges[1::2]):
            cuts = [a] + [k + 1 for k in range(a, b - 1) if step[k]] + [b]
            for u, v in zip(cuts[:-1], cuts[1:]):
                if (v - u) * TRACE_STEP_M < MIN_PASS_M:
                    continue
                lo = u
                while lo > max(0, u - pad_n) and not cut_after[lo - 1]:
                    lo -= 1
                hi = v
                while hi < min(len(t), v + pad_n) and not cut_after[hi - 1]:
                    hi += 1
                out.append(self._surface_run(pts[lo:hi], nrm[lo:hi], offset, u - lo, v - lo))
        return out

    def _surface_run(self, pts: np.ndarray, local: np.ndarray, offset: float, i0: int, i1: int) -> _Run:
        every = 5
        sub = np.r_[np.arange(0, len(pts), every), len(pts) - 1]
        foot_sub = np.empty((len(sub), 3))
        tree = self.tree
        if tree is None:
            raise ValueError("the region has no sampled points to follow")
        for i, nb in enumerate(tree.query_ball_point(pts[sub], self.width / 4.0)):
            v = self.normals[nb].sum(axis=0) if nb else self.R_n @ local[sub[i]]
            foot_sub[i] = v / np.linalg.norm(v)
        foot = _interp(sub.astype(float), foot_sub, np.arange(len(pts), dtype=float))
        # a smooth axis: the footprint normal averaged along the pass over half the line width, its
        # tilt from the workpiece +z smoothly saturated at max_tilt_deg (tanh: no kink in the path)
        axis = gaussian_filter1d(foot, self.width / 2.0 / TRACE_STEP_M, axis=0, mode="nearest")
        axis /= np.linalg.norm(axis, axis=1, keepdims=True)
        lim = max(np.radians(self.spec.max_tilt_deg), 1e-6)
        ang = np.arccos(np.clip(axis @ self.z_W, -1.0, 1.0))
        perp = axis - np.outer(axis @ self.z_W, self.z_W)
        norm = np.linalg.norm(perp, axis=1)
        tilted = (ang > 1e-9) & (norm > 1e-9)
        if tilted.any():
            perp = perp[tilted] / norm[tilted, None]
            new = lim * np.tanh(ang[tilted] / lim)
            axis[tilted] = np.cos(new)[:, None] * self.z_W + np.sin(new)[:, None] * perp
        # the planned path follows the surface's shape, not its facets (facet kinks are not a motion)
        surf = gaussian_filter1d(pts, 2.0, axis=0, mode="nearest") if len(pts) > 6 else pts
        return _Run(surf, axis, surf + self.standoff * axis, offset, i0, i1)

    def fixture_blocked(self, tcp: np.ndarray, d_W: np.ndarray) -> np.ndarray:
        """(M,) tcp positions where the scanner body would overlap a fixture: the body is the prism
        of the footprint ``half_body`` (with margin and room) across and along the pass, rising from
        ``margin`` below the tcp along the view axis without end (what rises above it is the body and
        the arm); the overlap is exact (separating axes), so a body leant away from a tall fixture is
        not counted against it."""
        z_W = self.z_W
        c_W = np.cross(z_W, d_W)
        out = np.zeros(len(tcp), bool)
        m = self.cell.config.collision_margin_m + BODY_ROOM_M
        hx, hy = self.half_body
        prism = (c_W, d_W, z_W)
        axes = [np.eye(3)[k] for k in range(3)] + list(prism)
        axes += [np.cross(np.eye(3)[k], e) for k in range(3) for e in prism]
        axes = [u / np.linalg.norm(u) for u in axes if np.linalg.norm(u) > 1e-9]
        for f in self.cell.config.fixtures:
            corners = np.asarray(f.center) + (np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).T.reshape(-1, 3)
                                              * np.asarray(f.size) / 2.0)
            apart = np.zeros(len(tcp), bool)
            for u in axes:
                b = corners @ u
                t = tcp @ u
                r = hx * abs(c_W @ u) + hy * abs(d_W @ u)
                zu = float(z_W @ u)
                lo = t - r - m * max(zu, 0.0) if zu > -1e-12 else np.full(len(tcp), -np.inf)
                hi = t + r + m * max(-zu, 0.0) if zu < 1e-12 else np.full(len(tcp), np.inf)
                apart |= (hi < b.min()) | (lo > b.max())
            out |= ~apart
        return out

    # --- passes ----------------------------------------------------------------------------
    def make_pass(self, run: _Run, d_W: np.ndarray) -> ScanPass | EndsBlocked | None:
        """The pass over a run's measured samples: curvature-spaced poses, and run-in and run-out
        along the surface beyond them (continued along the path's end where the part ends or steps);
        ``EndsBlocked`` when the run-in or run-out would take the scanner into a fixture's way,
        None when the measured section is too short to scan."""
        full = run.arc
        A0, A1 = full[run.i0], full[run.i1 - 1]
        L = A1 - A0
        if L < MIN_PASS_M:
            return None
        spec = self.spec
        if len(run.tcp) >= 5:
            dd = np.gradient(np.gradient(run.tcp, full, axis=0), full, axis=0)
            kappa_full = maximum_filter1d(np.linalg.norm(dd, axis=1), int(0.01 / TRACE_STEP_M) + 1)
        else:
            kappa_full = np.zeros(len(full))
        arc = full[run.i0:run.i1] - A0
        kappa = kappa_full[run.i0:run.i1]
        Lr, N = spec.run_in_m, RUN_SEGMENTS
        # spacing from curvature (chord sagitta within the path tolerance; the quintic does far
        # better), graded from the ends and between neighbours so knots never jump in length
        grade = 2.0 * Lr / N + GRADING * np.minimum(arc, L - arc)
        delta = np.clip(np.minimum(np.sqrt(4.0 * spec.path_tolerance_m / np.maximum(kappa, 1e-9)), grade), 0.003,
                        spec.pose_spacing_m)
        ds = np.diff(arc, prepend=0.0)
        for i in range(1, len(delta)):
            delta[i] = min(delta[i], delta[i - 1] + GRADING * ds[i])
        for i in range(len(delta) - 2, -1, -1):
            delta[i] = min(delta[i], delta[i + 1] + GRADING * ds[i + 1])
        density = np.r_[0.0, np.cumsum(np.diff(arc) / ((delta[1:] + delta[:-1]) / 2.0))]
        k = max(1, int(np.ceil(density[-1])))
        at = np.interp(np.linspace(0.0, density[-1], k + 1), density, arc)
        # run stations uniform in time and as long in time as the neighbouring measured segment
        n_in = int(min(4 * N, max(N, np.ceil(2.0 * Lr / max(at[1] - at[0], 1e-6) - 1e-9))))
        n_out = int(min(4 * N, max(N, np.ceil(2.0 * Lr / max(at[-1] - at[-2], 1e-6) - 1e-9))))
        s_in = 2.0 * Lr * _smoothstep_integral(np.arange(n_in + 1) / n_in) - Lr          # -Lr .. 0
        s_out = L + Lr - 2.0 * Lr * _smoothstep_integral(1.0 - np.arange(n_out + 1) / n_out)  # L .. L + Lr
        stations = np.r_[s_in[:-1], at, s_out[1:]] + A0
        P, A = _along(full, run.tcp, run.axis, stations)
        coeff = np.r_[np.full(n_in, 2.0 * Lr / n_in), np.diff(at), np.full(n_out, 2.0 * Lr / n_out)]
        head, tail = self.fixture_blocked(P[:n_in], d_W).any(), self.fixture_blocked(P[n_in + k + 1:], d_W).any()
        if head or tail:
            return EndsBlocked(bool(head), bool(tail))
        sl = slice(run.i0, run.i1)
        path, axis = run.tcp[sl].copy(), run.axis[sl].copy()
        hit = self.scene.cast(path, -axis)
        r = hit["t_hit"].astype(float)
        on = (hit["geometry_ids"] == self.scene.wp_id) & np.isfinite(r)
        err = np.where(on, np.abs(np.where(on, r, 0.0) - self.standoff), 0.0)
        return ScanPass(pass_poses(P, A, d_W), (n_in, n_in + k), coeff, path, axis, run.surface[sl].copy(), run.offset,
                        group=self.group, max_incidence_deg=self.max_incidence_deg, standoff_error_m=err)

    def predict(self, p: ScanPass) -> dict:
        """Noise-free laser returns of the pass's measured section at the prediction spacing."""
        arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(p.path_W, axis=0), axis=1))]
        at = np.linspace(0.0, arc[-1], max(2, int(np.ceil(arc[-1] / PREDICT_STEP_M)) + 1))
        X = pass_poses(_interp(arc, p.path_W, at), _interp(arc, p.axis_W, at), self.d_W)
        return cov.laser_returns(self.optics, self.scene, X)


def pass_pieces(b: PassBuilder, run: _Run, d_W: np.ndarray, check: PassCheck | None, dropped: list,
                depth: int = 0) -> list:
    """Feasible passes over a run: fixture-blocked stretches are cut out, then the pass is checked
    (IK and clearance of its poses, its joint chain, its tracking); failing measured poses split the
    run around them, a failing run-in or run-out trims the run at that end. What is cut away is
    recorded in ``dropped`` with its cause."""
    blocked = b.fixture_blocked(run.m_tcp, d_W)
    if blocked.any():
        if blocked.all() or depth > 6:
            dropped.append((run, cov.FIXTURE))
            return []
        out = []
        edges = np.flatnonzero(np.diff(np.r_[0, (~blocked).astype(int), 0]))
        for lo, hi in zip(edges[::2], edges[1::2]):
            out += pass_pieces(b, run.cut(lo, hi), d_W, check, dropped, depth + 1)
        for lo, hi in zip(np.r_[0, edges[1::2]], np.r_[edges[::2], len(blocked)]):
            if hi > lo:
                dropped.append((run.cut(lo, hi), cov.FIXTURE))
        return out
    trim = max(1, int(0.01 / TRACE_STEP_M))
    code = cov.GAP
    while run.n * TRACE_STEP_M >= MIN_PASS_M:
        p = b.make_pass(run, d_W)
        if p is None:
            break
        if isinstance(p, EndsBlocked):                       # only the end whose run-in or run-out meets a fixture
            code = cov.FIXTURE
            if run.n <= trim * (p.head + p.tail):
                break
            n = run.n
            if p.head:
                dropped.append((run.cut(0, trim), code))
            if p.tail:
                dropped.append((run.cut(n - trim, n), code))
            run = run.cut(trim if p.head else 0, n - trim if p.tail else n)
            continue
        if check is None:
            return [p]
        codes = check(p)
        if not codes.any():
            return [p]
        a, c = p.measured
        bad_meas = np.flatnonzero(codes[a:c + 1])
        if len(bad_meas) and depth <= 6:
            arc = run.arc[run.i0:run.i1] - run.arc[run.i0]
            at = np.r_[0.0, np.cumsum(p.pace_coeff_m[a:c])]
            out, lo = [], 0
            for k in bad_meas:
                s_bad = at[k]
                i_bad = int(np.searchsorted(arc, s_bad))
                w = int(np.ceil((TRACKING_TRIM_M if codes[a + k] == cov.TRACKING else
                                 max(b.spec.pose_spacing_m, 0.01)) / TRACE_STEP_M))
                i0, i1 = max(lo, i_bad - w), min(len(arc), i_bad + w)
                if i0 > lo:
                    out += pass_pieces(b, run.cut(lo, i0), d_W, check, dropped, depth + 1)
                dropped.append((run.cut(i0, i1), int(codes[a + k])))
                lo = max(lo, i1)
            if lo < len(arc):
                out += pass_pieces(b, run.cut(lo, len(arc)), d_W, check, dropped, depth + 1)
            return out
        # only the run-in or run-out fails: shorten the measured section at that end
        head = codes[:a].any()
        tail = codes[c + 1:].any()
        code = int(codes[codes > 0][0])
        if not (head or tail):                  # failing inside, too deep to split further: give it up
            break
        n = run.n
        if head:
            dropped.append((run.cut(0, trim), code))
        if tail:
            dropped.append((run.cut(n - trim, n), code))
        run = run.cut(trim if head else 0, n - trim if tail else n)
    if run.n:
        dropped.append((run, code))
    return []


def run_of(run: _Run, p: ScanPass) -> _Run:
    """The stretch of ``run`` that pass ``p`` measures (passes keep their run's trace order until ordered)."""
    i0 = int(np.argmin(np.linalg.norm(run.m_tcp - p.path_W[0], axis=1)))
    i1 = int(np.argmin(np.linalg.norm(run.m_tcp - p.path_W[-1], axis=1)))
    return run.cut(min(i0, i1), max(i0, i1) + 1)
