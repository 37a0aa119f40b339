"""Scan-pass generation: raster passes over a workpiece surface as tcp poses.

The region is the part of the workpiece surface whose normal is within ``max_normal_angle_deg`` of
the workpiece +z axis (optionally inside an xy rectangle of the workpiece frame), seen from above
(not under a fixture) and not within :func:`keep_out_m` of a fixture. Raster lines run along ``direction_deg`` in the workpiece xy
plane, ``line_width * (1 - overlap)`` apart; each is ray-cast (open3d) onto the part and split where
it leaves the region. Poses put the tcp at ``standoff_m`` along the smoothed surface normal with the
laser (+z of tcp) pointing at the surface, the laser line (x of tcp) across the pass and y of tcp
along the raster direction for every pass, so passes differ by position only. Passes are ordered by
nearest endpoint from the start, each traversed in whichever direction is nearer.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from service.errors import ErrorCode, PlanError


@dataclass(frozen=True)
class ScanSpec:
    faces: str = "top"
    max_normal_angle_deg: float = 40.0
    bounds_m: tuple | None = None          # ((xmin, ymin), (xmax, ymax)) in the workpiece frame
    standoff_m: float | None = None        # default: the scanner's nominal standoff
    line_width_m: float | None = None      # default: the laser line's width at the standoff
    overlap: float = 0.2
    direction_deg: float = 0.0
    max_tilt_deg: float = 20.0
    profile_spacing_m: float = 0.001       # required spacing of profiles along a pass
    pose_spacing_m: float = 0.04           # spacing of tcp via-poses along a pass
    coverage: float = 0.85                 # required covered fraction of the region

    @staticmethod
    def from_dict(d: dict) -> "ScanSpec":
        region = d.get("region", {})
        b = region.get("bounds_m")
        return ScanSpec(faces=region.get("faces", "top"),
                        max_normal_angle_deg=float(region.get("max_normal_angle_deg", 40.0)),
                        bounds_m=None if b is None else (tuple(b[0]), tuple(b[1])),
                        **{k: d[k] for k in ("standoff_m", "line_width_m", "overlap", "direction_deg", "max_tilt_deg",
                                             "profile_spacing_m", "pose_spacing_m", "coverage") if k in d})


@dataclass(frozen=True)
class ScanPass:
    """One pass: K tcp poses X_WT (K, 4, 4) over surface points (K, 3) with smoothed normals (K, 3)."""

    X_WT: np.ndarray
    surface_points: np.ndarray
    normals: np.ndarray
    trace: np.ndarray              # (M, 3) densely ray-cast surface points along the pass
    tilt_deg: float                # largest angle between the laser axis and the surface normal

    @property
    def length_m(self) -> float:
        return float(np.linalg.norm(np.diff(self.surface_points, axis=0), axis=1).sum())

    def reversed(self) -> "ScanPass":
        return ScanPass(self.X_WT[::-1], self.surface_points[::-1], self.normals[::-1], self.trace[::-1], self.tilt_deg)


@dataclass(frozen=True)
class ScanPlan:
    passes: tuple
    spec: ScanSpec
    standoff_m: float
    line_width_m: float
    region_area_m2: float
    coverage: float
    max_speed_m_s: float          # profile rate x profile spacing


class _Scene:
    """open3d ray casting over the workpiece (geometry id 0) and the fixtures, in world."""

    def __init__(self, cell):
        import open3d as o3d

        self.o3d = o3d
        self.scene = o3d.t.geometry.RaycastingScene()
        wp = cell.workpiece
        V = wp.transformed(cell.X_WP).astype(np.float32)
        self.wp_id = self.scene.add_triangles(V, np.asarray(wp.triangles, dtype=np.uint32))
        for f in cell.config.fixtures:
            box = o3d.geometry.TriangleMesh.create_box(*f.size)
            box.translate(np.asarray(f.center) - np.asarray(f.size) / 2.0)
            self.scene.add_triangles(np.asarray(box.vertices, np.float32), np.asarray(box.triangles, np.uint32))
        self.V = wp.transformed(cell.X_WP)
        self.T = np.asarray(wp.triangles)

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> dict:
        rays = np.hstack([origins, directions]).astype(np.float32)
        return {k: v.numpy() for k, v in self.scene.cast_rays(self.o3d.core.Tensor(rays)).items()}


def _region(cell, spec: ScanSpec, scene: _Scene):
    """Region triangles: (centroids (F, 3) world, areas (F,), normals (F, 3), mask over all triangles)."""
    if spec.faces != "top":
        raise PlanError(ErrorCode.INVALID_REQUEST, f"scan.region.faces '{spec.faces}' is not supported; use 'top'",
                        {"field": "waypoints.scan.region.faces"})
    V, T = scene.V, scene.T
    a, b, c = V[T[:, 0]], V[T[:, 1]], V[T[:, 2]]
    cr = np.cross(b - a, c - a)
    area = np.linalg.norm(cr, axis=1) / 2.0
    n = cr / np.maximum(2.0 * area, 1e-15)[:, None]
    z_P = cell.X_WP[:3, 2]
    mask = n @ z_P >= np.cos(np.radians(spec.max_normal_angle_deg))
    cen = (a + b + c) / 3.0
    if spec.bounds_m is not None:
        P = (cen - cell.X_WP[:3, 3]) @ cell.X_WP[:3, :3]
        (x0, y0), (x1, y1) = spec.bounds_m
        mask &= (P[:, 0] >= x0) & (P[:, 0] <= x1) & (P[:, 1] >= y0) & (P[:, 1] <= y1)
    keep_out = keep_out_m(cell)
    for f in cell.config.fixtures:
        lo, hi = np.asarray(f.center) - np.asarray(f.size) / 2.0, np.asarray(f.center) + np.asarray(f.size) / 2.0
        gap = np.maximum(np.maximum(lo[:2] - cen[:, :2], cen[:, :2] - hi[:2]), 0.0)
        mask &= ~((np.linalg.norm(gap, axis=1) < keep_out) & (cen[:, 2] < hi[2]))
    idx = np.flatnonzero(mask)
    if len(idx):
        hit = scene.cast(cen[idx] + 2.0 * z_P, np.broadcast_to(-z_P, (len(idx), 3)))
        seen = (hit["geometry_ids"] == scene.wp_id) & (hit["primitive_ids"] == idx)
        mask[idx[~seen]] = False
    return cen[mask], area[mask], n[mask], mask


def keep_out_m(cell) -> float:
    """Surface closer than this (horizontally) to a fixture is not scannable: the scanner body would
    come too close to the fixture. Half the body's largest horizontal extent, the collision margin
    and 3 cm of room for the path to the next pass."""
    size = np.asarray(cell.config.scanner.body_size)
    return float(max(size[0], size[1]) / 2.0 + cell.config.collision_margin_m + 0.03)


def _footprint_normals(points: np.ndarray, tree: cKDTree, normals: np.ndarray, areas: np.ndarray,
                       radius: float) -> np.ndarray:
    """Area-weighted mean normal of the region within ``radius`` of each point (the laser footprint)."""
    out = np.empty_like(points)
    for i, nb in enumerate(tree.query_ball_point(points, radius)):
        v = (normals[nb] * areas[nb, None]).sum(axis=0) if nb else normals[tree.query(points[i])[1]]
        out[i] = v / np.linalg.norm(v)
    return out


def _along(normals: np.ndarray, s: np.ndarray, window: float) -> np.ndarray:
    """Normals averaged along the pass over ``window`` (removes facet noise, keeps the surface shape)."""
    out = np.empty_like(normals)
    for i in range(len(s)):
        v = normals[np.abs(s - s[i]) <= window / 2.0].sum(axis=0)
        out[i] = v / np.linalg.norm(v)
    return out


def _clamp_towards(a: np.ndarray, b: np.ndarray, max_angle: float) -> np.ndarray:
    """Rotate unit vectors a (K, 3) towards b (K, 3) until their angle is at most max_angle (rad)."""
    ang = np.arccos(np.clip((a * b).sum(axis=1), -1.0, 1.0))
    out = a.copy()
    over = ang > max_angle
    if over.any():
        t = 1.0 - max_angle / ang[over]
        v = (1 - t)[:, None] * a[over] + t[:, None] * b[over]
        # re-tighten: normalised linear blend, then one correction step
        v /= np.linalg.norm(v, axis=1, keepdims=True)
        out[over] = v
    return out


def _tcp_poses(points, normals, standoff, d_W) -> np.ndarray:
    z = -normals
    y = d_W[None, :] - (z @ d_W)[:, None] * z
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    x = np.cross(y, z)
    X = np.tile(np.eye(4), (len(points), 1, 1))
    X[:, :3, 0], X[:, :3, 1], X[:, :3, 2] = x, y, z
    X[:, :3, 3] = points + standoff * normals
    return X


def generate(cell, spec: ScanSpec, start_tcp: np.ndarray | None = None) -> ScanPlan:
    """Raster passes over the region, ordered from ``start_tcp`` (3,) (default: above the part)."""
    sc = cell.config.scanner
    standoff = sc.standoff_m if spec.standoff_m is None else spec.standoff_m
    near, far = sc.measuring_range_m
    if not near <= standoff <= far:
        raise PlanError(ErrorCode.INVALID_REQUEST,
                        f"scan.standoff_m {standoff} lies outside the scanner's measuring range [{near}, {far}] m",
                        {"field": "waypoints.scan.standoff_m"})
    width = spec.line_width_m or 2.0 * standoff * np.tan(np.radians(sc.fan_angle_deg) / 2.0)
    scene = _Scene(cell)
    cen, area, tri_n, _ = _region(cell, spec, scene)
    if len(cen) == 0:
        raise PlanError(ErrorCode.UNREACHABLE, "the scan region holds no visible surface; check region.bounds_m "
                        "and max_normal_angle_deg", {"field": "waypoints.scan.region"})
    R_WP, o_P = cell.X_WP[:3, :3], cell.X_WP[:3, 3]
    th = np.radians(spec.direction_deg)
    d_P, c_P = np.array([np.cos(th), np.sin(th), 0.0]), np.array([-np.sin(th), np.cos(th), 0.0])
    d_W, c_W, z_W = R_WP @ d_P, R_WP @ c_P, R_WP[:, 2]
    P = (cen - o_P) @ R_WP
    cs, ss = P @ c_P, P @ d_P
    span = cs.max() - cs.min()
    step = width * (1.0 - spec.overlap)
    n_lines = 1 if span <= width else int(np.ceil((span - width) / step)) + 1
    offsets = [0.5 * (cs.min() + cs.max())] if n_lines == 1 else np.linspace(cs.min() + width / 2, cs.max() - width / 2, n_lines)
    ds = min(spec.pose_spacing_m / 4.0, 0.004)
    s_grid = np.arange(ss.min() - ds, ss.max() + ds, ds)
    top = P[:, 2].max() + 1.0
    region_ids = set(np.flatnonzero(_region(cell, spec, scene)[3]).tolist())
    raw = []
    for off in offsets:
        origins_P = s_grid[:, None] * d_P + off * c_P + top * np.array([0, 0, 1.0])
        origins = origins_P @ R_WP.T + o_P
        hit = scene.cast(origins, np.broadcast_to(-z_W, origins.shape))
        ok = (hit["geometry_ids"] == scene.wp_id) & np.isfinite(hit["t_hit"])
        ok &= np.array([int(p) in region_ids for p in hit["primitive_ids"]])
        pts = origins - np.where(np.isfinite(hit["t_hit"]), hit["t_hit"], 0.0)[:, None] * z_W
        nrm = hit["primitive_normals"].astype(float)
        # contiguous runs
        edges = np.flatnonzero(np.diff(np.r_[0, ok.astype(int), 0]))
        for a, b in zip(edges[::2], edges[1::2]):
            if (b - a) * ds < 2.0 * spec.pose_spacing_m:
                continue
            raw.append((pts[a:b], nrm[a:b], s_grid[a:b]))
    passes = []
    tree = cKDTree(cen)
    for pts, nrm, s in raw:
        nrm = nrm / np.linalg.norm(nrm, axis=1, keepdims=True)
        local = _along(nrm, s, spec.pose_spacing_m)
        foot = _footprint_normals(pts, tree, tri_n, area, width / 2.0)
        smooth = _clamp_towards(foot, local, np.radians(0.9 * spec.max_tilt_deg))
        for _ in range(3):
            smooth = _clamp_towards(smooth, local, np.radians(0.9 * spec.max_tilt_deg))
        tilt = float(np.degrees(np.arccos(np.clip((smooth * local).sum(axis=1), -1, 1))).max())
        arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))]
        k = max(2, int(np.ceil(arc[-1] / spec.pose_spacing_m)) + 1)
        at = np.linspace(0.0, arc[-1], k)
        idx = np.clip(np.searchsorted(arc, at), 0, len(arc) - 1)
        p_k, n_k = pts[idx], smooth[idx]
        passes.append(ScanPass(_tcp_poses(p_k, n_k, standoff, d_W), p_k, n_k, pts, tilt))
    if not passes:
        raise PlanError(ErrorCode.UNREACHABLE, "no scan pass fits the region (too small for the pose spacing)",
                        {"field": "waypoints.scan"})
    start = (passes[0].X_WT[0, :3, 3] + 0.0) if start_tcp is None else np.asarray(start_tcp, float)
    ordered = order_passes(passes, start)
    plan = ScanPlan(tuple(ordered), spec, standoff, width, float(area.sum()), 0.0,
                    sc.profile_rate_hz * spec.profile_spacing_m)
    return _with_coverage(cell, plan, scene)


def order_passes(passes: list, start: np.ndarray) -> list:
    """Greedy nearest endpoint from ``start``; each pass runs from its nearer end."""
    left = list(passes)
    out = []
    here = np.asarray(start, float)
    while left:
        best = min(((np.linalg.norm(p.X_WT[e, :3, 3] - here), i, e) for i, p in enumerate(left) for e in (0, -1)))
        _, i, e = best
        p = left.pop(i)
        p = p if e == 0 else p.reversed()
        out.append(p)
        here = p.X_WT[-1, :3, 3]
    return out


def coverage(cell, plan: ScanPlan, passes=None, scene: _Scene | None = None) -> float:
    """Area fraction of the region within half a line width of a pass trace (the laser footprint)."""
    scene = scene or _Scene(cell)
    cen, area, _, _ = _region(cell, plan.spec, scene)
    passes = plan.passes if passes is None else passes
    if not len(passes):
        return 0.0
    trace = np.vstack([p.trace for p in passes])
    d, _ = cKDTree(trace).query(cen)
    return float(area[d <= plan.line_width_m / 2.0].sum() / area.sum())


def _with_coverage(cell, plan: ScanPlan, scene: _Scene) -> ScanPlan:
    from dataclasses import replace

    return replace(plan, coverage=coverage(cell, plan, scene=scene))
