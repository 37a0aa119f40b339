"""From a measured cloud to a verdict on the part: the cloud registered to the nominal part, a
signed deviation for every point, the points beyond the tolerance grouped into defects, and a
pass/fail per face group with what was not inspected said as such (never "passed").

Registration is open3d's point-to-plane ICP with a robust (Tukey) loss narrowed in stages (wide
first, so a part that lies mm off slides into place; then three tolerances, so a defect does not
pull the part towards itself); when that leaves much of the part off the nominal (a step over a
large part of it), the fit that lays the most of the surface on the nominal is taken (patches
fitted alone, scored on the whole: the nominal is the side that holds most of the part); when the
cloud starts too far from the part for ICP (the part lies more than a few millimetres off), a
coarse FPFH + RANSAC alignment comes first. Holes of the part are measured in the cloud (found,
where, how large). Deviations are signed
distances to the nominal surface along its outward normal at the closest point (open3d's
``RaycastingScene.compute_closest_points``; positive: material where there should be none, a bump).
Defects are DBSCAN clusters (open3d) of out-of-tolerance points.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial import ConvexHull, cKDTree

from scancell.cell.geometry import coverage as cov

if TYPE_CHECKING:
    from scancell.cell.model import CellModel


@dataclass(frozen=True)
class InspectionSpec:
    """The task's inspection section: the tolerance (per face group if given) and what makes a defect."""

    tolerance_m: float = 3e-4                      # |deviation| beyond this is out of tolerance
    group_tolerance_m: dict[str, float] = field(default_factory=dict)
    min_defect_points: int = 12                     # fewer out-of-tolerance points are noise, not a defect
    cluster_eps_m: float = 0.002                    # neighbours within this belong to one defect
    max_registration_rmse_m: float = 5e-4           # a registration worse than this is a finding, not a pass
    min_registration_fitness: float = 0.8           # the share of points that found the part
    min_registration_held: float = 0.01             # below: a finding that the fit is weakly held along a direction
    hole_position_tolerance_m: float = 5e-4         # a hole whose centre lies farther off is shifted

    def tolerance_of(self, group: str) -> float:
        return float(self.group_tolerance_m.get(group, self.tolerance_m))

    @staticmethod
    def from_dict(d: dict | None) -> InspectionSpec:
        """From a task's ``inspection`` section (mm); ValueError for a tolerance that is not a finite
        positive number (the task schema refuses those; a trajectory from elsewhere may carry one)."""
        d = dict(d or {})
        mm = {"tolerance_mm": d.get("tolerance_mm", 0.3), **{f"group_tolerance_mm.{k}": v for k, v in
                                                             (d.get("group_tolerance_mm") or {}).items()}}
        mm["hole_position_tolerance_mm"] = d.get("hole_position_tolerance_mm", 0.5)
        for name, v in mm.items():
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 < float(v) <= 10.0:
                raise ValueError(f"inspection.{name} = {v!r} is not a tolerance in (0, 10] mm")
        tol = {k: float(v) * 1e-3 for k, v in (d.get("group_tolerance_mm") or {}).items()}
        return InspectionSpec(float(mm["tolerance_mm"]) * 1e-3, tol,
                              hole_position_tolerance_m=float(mm["hole_position_tolerance_mm"]) * 1e-3)


@dataclass(frozen=True)
class Registration:
    """The cloud's alignment to the nominal part: ``X_NC`` maps the measured cloud onto it."""

    X_NC: np.ndarray
    fitness: float                                   # share of points within the gate of the nominal surface
    rmse_m: float                                    # their distance to it, root mean square
    coarse: bool                                     # a global alignment came first
    ok: bool
    held: float = 1.0                                # smallest over largest eigenvalue of the fit's translation
    weak_axis_W: np.ndarray | None = None            # information (sum of n n^T of its points), and its direction
    majority: float | None = None                    # the share on the nominal, when the fit that lays most of
                                                     # the part on it replaced the robust one (see _majority)


@dataclass(frozen=True)
class FoundDefect:
    """A defect found: ``kind`` dent or bump, where (world, after registration), how large and how deep."""

    kind: str
    center_W: np.ndarray
    extent_m: np.ndarray                             # (2,) its extents along its two principal directions
    area_m2: float
    peak_deviation_m: float                          # signed: negative for a dent
    face_group: str
    points: int


@dataclass(frozen=True)
class HoleCheck:
    """A hole of the nominal part measured in the cloud: ``ok``, ``missing`` (material where it should
    be), ``shifted`` (its centre farther from the nominal than the tolerance) or ``not_inspected``
    (its rim not measured all round); the measured centre and diameter from a circle through the
    rim (the innermost point of the face round it in each direction)."""

    name: str
    face_group: str
    status: str
    center_W: np.ndarray
    diameter_m: float
    measured_center_W: np.ndarray | None = None
    measured_diameter_m: float | None = None
    position_error_m: float | None = None


@dataclass(frozen=True)
class GroupVerdict:
    """One face group: its deviation statistics over the inspected area, its defects, the share of
    its area that was not inspected, and its verdict (``pass`` holds for the inspected area only)."""

    name: str
    verdict: str                                     # pass | fail
    tolerance_m: float
    points: int
    mean_m: float
    std_m: float
    min_m: float
    max_m: float
    p05_m: float
    p95_m: float
    out_of_tolerance: float                          # share of its points
    inspected: float                                 # share of its area with measured points
    not_inspected_m2: float
    defects: int


@dataclass(frozen=True)
class Inspection:
    """The verdict on the part: ``fail`` (a defect or a face group out of tolerance), ``pass`` (none
    in the inspected area; ``inspected`` says how much that is) or ``undetermined`` (the cloud could
    not be registered to the part: nothing is concluded), with the figures behind it."""

    verdict: str
    registration: Registration
    groups: tuple[GroupVerdict, ...]
    defects: tuple[FoundDefect, ...]
    inspected: float                                 # share of the region's area with measured points
    not_inspected: tuple[dict, ...]                  # uncovered areas: group, centre, extent, area
    deviation_m: np.ndarray                          # (N,) per registered point (NaN off the region)
    points_W: np.ndarray                             # (N, 3) the registered cloud
    findings: tuple[str, ...] = ()
    source_index: np.ndarray | None = None           # (N,) each registered point's index in the measured cloud
    holes: tuple[HoleCheck, ...] = ()

    def summary(self) -> str:
        d = ", ".join(f"{x.kind} {abs(x.peak_deviation_m) * 1e3:.2f} mm on {x.face_group}" for x in self.defects)
        bad = [h for h in self.holes if h.status in HOLE_FAILS]
        hs = f"; {len(bad)} of {len(self.holes)} holes {', '.join(f'{h.name} {h.status}' for h in bad)}" if bad else ""
        return (f"{self.verdict}: {len(self.defects)} defect(s){': ' + d if d else ''}{hs}; "
                f"{self.inspected:.1%} of the region inspected; registration fitness "
                f"{self.registration.fitness:.3f}, rmse {self.registration.rmse_m * 1e6:.0f} µm")


FIXTURE_CROP_M = 0.002       # points this close to a fixture's box (or in it) are the fixture's


def on_fixtures(cell: CellModel, points_W: np.ndarray, margin_m: float = FIXTURE_CROP_M) -> np.ndarray:
    """(N,) points within ``margin_m`` of one of the cell's fixtures (boxes in world): what a scanner
    leaning past a clamp sees of it is not the part (cropped, as the table plane is)."""
    out = np.zeros(len(points_W), bool)
    for f in cell.config.fixtures:
        h = np.asarray(f.size, float) / 2.0 + margin_m
        out |= np.all(np.abs(points_W - np.asarray(f.center, float)) <= h, axis=1)
    return out


DEVIATION_SATURATION = 3.0   # the deviation colour map saturates at this many tolerances


def deviation_colours(deviation_m: np.ndarray, tolerance_m: float) -> np.ndarray:
    """(N, 3) RGB in [0, 1] of deviations (N,) m: white on the nominal, red above it, blue below,
    saturated at ``DEVIATION_SATURATION`` tolerances; grey where a point was not inspected (NaN).
    One colour map for the PLY, the report's map, Foxglove and the console."""
    d = np.asarray(deviation_m, float)
    u = np.clip(np.nan_to_num(d, nan=0.0) / (DEVIATION_SATURATION * tolerance_m), -1.0, 1.0)[:, None]
    white, red, blue = np.ones(3), np.array([0.85, 0.1, 0.1]), np.array([0.1, 0.2, 0.85])
    rgb = np.where(u > 0, white + u * (red - white), white - u * (blue - white))
    rgb[~np.isfinite(d)] = 0.55
    return rgb


def _o3d():
    import open3d as o3d

    return o3d


def _nominal_cloud(V: np.ndarray, T: np.ndarray, n: int, seed: int):
    o3d = _o3d()
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.array(V, float)),
                                     o3d.utility.Vector3iVector(np.array(T, np.int32)))
    mesh.compute_triangle_normals()
    mesh.compute_vertex_normals()
    o3d.utility.random.seed(seed)
    return mesh.sample_points_uniformly(number_of_points=n, use_triangle_normal=True)


def register(points_W: np.ndarray, V_W: np.ndarray, T: np.ndarray, spec: InspectionSpec,
             gate_m: float = 0.005) -> tuple[Registration, np.ndarray, np.ndarray, np.ndarray]:
    """The rigid motion that lays the measured cloud onto the nominal surface (see the module), with
    the registered points, their signed deviations (which its fitness and residual are of) and the
    normals of the nominal surface they are measured along."""
    o3d = _o3d()
    reg = o3d.pipelines.registration
    target = _nominal_cloud(V_W, T, 200_000, 0)
    source = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points_W)).voxel_down_sample(0.001)
    init = np.eye(4)
    first = reg.evaluate_registration(source, target, gate_m, init)
    coarse = first.fitness < 0.5
    if coarse:                                        # too far for ICP: a global alignment first
        voxel = 0.004
        s, t = source.voxel_down_sample(voxel), target.voxel_down_sample(voxel)
        for pc in (s, t):
            pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * voxel, max_nn=30))
        feat = [reg.compute_fpfh_feature(pc, o3d.geometry.KDTreeSearchParamHybrid(radius=5 * voxel, max_nn=100))
                for pc in (s, t)]
        ransac = reg.registration_ransac_based_on_feature_matching(
            s, t, feat[0], feat[1], True, 1.5 * voxel, reg.TransformationEstimationPointToPoint(False), 3,
            [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(1.5 * voxel)],
            reg.RANSACConvergenceCriteria(100_000, 0.999))
        init = np.asarray(ransac.transformation)
    # robust point-to-plane ICP, its kernel narrowed in stages: a wide kernel first lets a part that
    # lies mm off slide into place (a narrow one would count a wall seen 2 mm off as an outlier and
    # hold the part where it was), then the tolerance's kernel keeps defects from pulling on the fit
    X = init
    sparse = source.voxel_down_sample(0.003)          # the wide stages only bring it close: on a 3 mm grid
    for src, k_m, gate in ((sparse, gate_m, gate_m), (sparse, max(0.5 * gate_m, 1e-3), gate_m),
                           (source, max(3.0 * spec.tolerance_m, 5e-4), gate_m),
                           (source, max(3.0 * spec.tolerance_m, 5e-4), min(gate_m, 0.002))):
        fine = reg.registration_icp(src, target, gate, X,
                                    reg.TransformationEstimationPointToPlane(reg.TukeyLoss(k=k_m)),
                                    reg.ICPConvergenceCriteria(relative_fitness=1e-8, relative_rmse=1e-8,
                                                               max_iteration=40))
        X = np.asarray(fine.transformation)
    X, majority = _majority(sparse, target, V_W, T, X, spec, gate_m)
    # the residual to the surface itself (open3d's is to the nearest of the sampled nominal points)
    X = X.copy()
    P = points_W @ X[:3, :3].T + X[:3, 3]
    dev, normals = signed_deviation(P, V_W, T)
    inlier = np.abs(dev) < gate_m
    fitness = float(inlier.mean()) if len(dev) else 0.0
    rmse = float(np.sqrt(np.mean(dev[inlier] ** 2))) if inlier.any() else float("inf")
    ok = fitness >= spec.min_registration_fitness and rmse <= spec.max_registration_rmse_m
    # how well the measured surface holds the part in place: point-to-plane ICP fixes a translation
    # only along the normals it sees (a flat top seen from above fixes z, not x or y)
    n_in = normals[inlier]
    w, v = np.linalg.eigh(n_in.T @ n_in / max(len(n_in), 1)) if len(n_in) else (np.ones(3), np.eye(3))
    held = float(np.clip(w[0] / max(w[-1], 1e-12), 0.0, 1.0))     # eigh may give -1e-20 for a flat top
    return Registration(X, fitness, rmse, coarse, bool(ok), held, v[:, 0].copy(), majority), P, dev, normals


MAJORITY_PATCHES = 8         # patches of the cloud each fitted alone when much of it lies off the nominal
MAJORITY_BAND = 0.5          # a point lies on the nominal within this many tolerances
MAJORITY_TRIGGER = 0.9       # fewer points on it than this share after the robust fit start the search
MAJORITY_GAIN = 0.02         # a candidate must lay this share more of the points on it to be taken


def _within(points: np.ndarray, X: np.ndarray, V_W: np.ndarray, T: np.ndarray, tol: float) -> float:
    """The share of ``points`` within ``tol`` of the nominal surface once moved by ``X``."""
    dev, _ = signed_deviation(points @ X[:3, :3].T + X[:3, 3], V_W, T)
    return float(np.mean(np.abs(dev) < tol)) if len(dev) else 0.0


def _majority(sparse, target, V_W: np.ndarray, T: np.ndarray, X: np.ndarray, spec: InspectionSpec,
              gate_m: float) -> tuple[np.ndarray, float | None]:
    """The fit that lays the most of the surface on the nominal (within ``MAJORITY_BAND`` tolerances),
    when the robust fit leaves much of it off: a step over a large part of the part pulls a robust
    fit into a tilt that splits it (each side half the step off, most points still within the
    tolerance), since no loss can tell which side is nominal; the nominal is the side that holds most
    of the part. Each of ``MAJORITY_PATCHES`` patches of the cloud is fitted alone from ``X``, then
    on the whole cloud with a kernel 1.5 tolerances wide (a step beyond it has no weight),
    and scored by the share of the whole cloud on the nominal. Returns the fit and, when it is not
    ``X``, the share of the cloud it lays on the nominal."""
    from scipy.cluster.vq import kmeans2

    o3d = _o3d()
    reg = o3d.pipelines.registration
    P = np.asarray(sparse.points)
    tol = spec.tolerance_m
    base = _within(P, X, V_W, T, MAJORITY_BAND * tol)
    if len(P) < 20 * MAJORITY_PATCHES or base >= MAJORITY_TRIGGER:
        return X, None
    _, label = kmeans2(P, MAJORITY_PATCHES, seed=np.random.default_rng(0), minit="++")
    narrow = reg.TransformationEstimationPointToPlane(reg.TukeyLoss(k=max(1.5 * tol, 3e-4)))
    crit = reg.ICPConvergenceCriteria(relative_fitness=1e-8, relative_rmse=1e-8, max_iteration=40)
    best, best_share = X, base
    for k in range(MAJORITY_PATCHES):
        mine = np.flatnonzero(label == k)
        if len(mine) < 20:
            continue
        patch = sparse.select_by_index(mine.tolist())
        X_k = np.asarray(reg.registration_icp(patch, target, min(gate_m, 0.002), X, narrow, crit).transformation)
        X_k = np.asarray(reg.registration_icp(sparse, target, min(gate_m, 0.002), X_k, narrow, crit).transformation)
        share = _within(P, X_k, V_W, T, MAJORITY_BAND * tol)
        if share > best_share:
            best, best_share = X_k, share
    return (best, best_share) if best_share >= base + MAJORITY_GAIN else (X, None)


def signed_deviation(points_W: np.ndarray, V_W: np.ndarray, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N,) signed distance of each point to the nominal surface along the outward normal of its
    closest triangle (positive outside the part), and (N, 3) that normal."""
    o3d = _o3d()
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(V_W, np.float32)), o3d.core.Tensor(np.asarray(T, np.uint32)))
    ans = scene.compute_closest_points(o3d.core.Tensor(np.asarray(points_W, np.float32)))
    closest = ans["points"].numpy().astype(float)
    tri = ans["primitive_ids"].numpy().astype(np.int64)
    a, b, c = (V_W[T[tri, k]] for k in range(3))
    n = np.cross(b - a, c - a)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-15)
    return np.einsum("ij,ij->i", points_W - closest, n), n


def _defects(P: np.ndarray, dev: np.ndarray, group_names: list[str], gid: np.ndarray, tol: np.ndarray,
             spec: InspectionSpec) -> list[FoundDefect]:
    o3d = _o3d()
    out_idx = np.flatnonzero(np.abs(dev) > tol)
    if len(out_idx) < spec.min_defect_points:
        return []
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P[out_idx]))
    labels = np.asarray(pc.cluster_dbscan(eps=spec.cluster_eps_m, min_points=4))
    found = []
    for lab in range(labels.max(initial=-1) + 1):
        idx = out_idx[labels == lab]
        if len(idx) < spec.min_defect_points:
            continue
        d = dev[idx]
        kind = "dent" if np.median(d) < 0 else "bump"
        # the depth: the deviation averaged over 1 mm around each point, at its deepest (a single
        # point's is biased by the noise, a wider average by the defect's own curvature)
        tree = cKDTree(P[idx])
        local = np.array([dev[idx][nb].mean() for nb in tree.query_ball_point(P[idx], 0.001)])
        deepest = int(np.argmax(np.abs(local)))
        peak = float(local[deepest])
        top = idx[[deepest]]
        Q = P[idx] - P[idx].mean(axis=0)
        _, _, Vt = np.linalg.svd(Q, full_matrices=False)
        uv = Q @ Vt[:2].T
        extent = uv.max(axis=0) - uv.min(axis=0)
        try:
            area = float(ConvexHull(uv).volume)
        except Exception:  # noqa: BLE001 - a degenerate (collinear) cluster has no area
            area = 0.0
        g = np.bincount(gid[idx][gid[idx] >= 0], minlength=len(group_names))
        found.append(FoundDefect(kind, P[top].mean(axis=0), extent, area, peak,
                                 group_names[int(np.argmax(g))] if g.sum() else "", int(len(idx))))
    return sorted(found, key=lambda x: -abs(x.peak_deviation_m))


HOLE_FAILS = ("missing", "shifted")
HOLE_PLANE_M = 0.0015        # points this close to a hole's face (along its axis) are the face round it
HOLE_RING_M = (0.001, 0.006)  # the band beyond the rim that must be measured all round to inspect a hole
HOLE_BINS = 24               # directions round a hole; 80 % of them measured in that band to inspect it


def _holes(P: np.ndarray, tree: cKDTree, X_WP: np.ndarray, holes, spec: InspectionSpec) -> list[HoleCheck]:
    """Each of the part's holes measured in the registered cloud ``P`` (its KD-tree ``tree``): the
    largest empty circle of the face's points near the nominal centre is the hole (none: missing),
    and a least-squares circle through its rim gives where it is and how large."""
    out = []
    for h in holes:
        c = X_WP[:3, :3] @ h.center_P + X_WP[:3, 3]
        n = X_WP[:3, :3] @ h.axis_P
        r = h.diameter_m / 2.0
        e1 = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
        e1 /= np.linalg.norm(e1)
        E = np.stack([e1, np.cross(n, e1)])
        Q = P[tree.query_ball_point(c, r + HOLE_RING_M[1] + 0.003)] - c
        uv = (Q[np.abs(Q @ n) < HOLE_PLANE_M]) @ E.T
        rho = np.linalg.norm(uv, axis=1)
        band = (rho > r + HOLE_RING_M[0]) & (rho < r + HOLE_RING_M[1])
        seen = np.unique((np.arctan2(uv[band, 1], uv[band, 0]) / (2 * np.pi) * HOLE_BINS).astype(int) % HOLE_BINS)
        check = HoleCheck(h.name, h.group, "not_inspected", c, h.diameter_m)
        if len(seen) < 0.8 * HOLE_BINS:
            out.append(check)
            continue
        # the largest empty circle of the face's points about the nominal centre
        g = np.arange(-(r + 0.003), r + 0.003 + 1e-9, 2.5e-4)
        G = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
        G = G[np.linalg.norm(G, axis=1) <= r + 0.003]
        empty = cKDTree(uv).query(G)[0]
        best = int(np.argmax(empty))
        if empty[best] < 0.5 * r:
            out.append(HoleCheck(h.name, h.group, "missing", c, h.diameter_m))
            continue
        # the rim: the innermost point in each of 72 directions about that circle's centre, a circle
        # fitted through them (Kasa: linear least squares)
        d = uv - G[best]
        dist = np.linalg.norm(d, axis=1)
        near = dist < empty[best] + 0.0015
        ang = (np.arctan2(d[near, 1], d[near, 0]) / (2 * np.pi) * 72).astype(int) % 72
        rim = [np.flatnonzero(near)[ang == a][np.argmin(dist[near][ang == a])] for a in np.unique(ang)]
        if len(rim) < 24:
            out.append(check)
            continue
        x, y = uv[rim, 0], uv[rim, 1]
        a, b, k = np.linalg.lstsq(np.column_stack([2 * x, 2 * y, np.ones(len(x))]), x ** 2 + y ** 2, rcond=None)[0]
        centre = c + a * E[0] + b * E[1]
        err = float(np.hypot(a, b))
        out.append(HoleCheck(h.name, h.group, "shifted" if err > spec.hole_position_tolerance_m else "ok", c,
                             h.diameter_m, centre, float(2.0 * np.sqrt(max(k + a * a + b * b, 0.0))), err))
    return out


def _uncovered_areas(region: cov.Region, covered: np.ndarray, eps_m: float) -> list[dict]:
    o3d = _o3d()
    miss = np.flatnonzero(~covered)
    if not len(miss):
        return []
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(region.points[miss]))
    labels = np.asarray(pc.cluster_dbscan(eps=eps_m, min_points=1))
    w = region.weights
    areas = []
    for lab in range(labels.max(initial=-1) + 1):
        idx = miss[labels == lab]
        g = np.bincount(region.group[idx], minlength=len(region.groups))
        P = region.points[idx]
        areas.append({"group": region.groups[int(np.argmax(g))].name, "center_W": P.mean(axis=0).tolist(),
                      "extent_m": (P.max(axis=0) - P.min(axis=0)).tolist(), "area_m2": float(w[idx].sum())})
    return sorted(areas, key=lambda a: -a["area_m2"])


def inspect(cell: CellModel, points_W: np.ndarray, region: cov.Region, spec: InspectionSpec,
            coverage_radius_m: float = cov.COVERAGE_RADIUS_M) -> Inspection:
    """The inspection of the measured cloud ``points_W`` (N, 3, world) of ``cell``'s nominal part over
    the task's ``region`` (its area samples, as the planner sampled them)."""
    wp = cell.workpiece
    V_W, T = wp.transformed(cell.X_WP), np.asarray(wp.triangles)
    P = np.asarray(points_W, float)
    # the table plane and the cell's fixtures are not the part
    source = np.flatnonzero((P[:, 2] > cell.config.table_top_z + 0.002) & ~on_fixtures(cell, P))
    P = P[source]
    registration, P, dev, normals = register(P, V_W, T, spec)
    findings: list[str] = []
    if not registration.ok:
        findings.append(f"the cloud does not register to the nominal part (fitness {registration.fitness:.3f}, "
                        f"rmse {registration.rmse_m * 1e6:.0f} µm; needs >= {spec.min_registration_fitness:g} and "
                        f"<= {spec.max_registration_rmse_m * 1e6:.0f} µm): no verdict on this part")
    elif registration.majority is not None:
        findings.append(f"much of the part lies off the nominal (a step or a large defect): it is registered by the "
                        f"{registration.majority:.0%} of its surface that lies on it, and the rest is measured against "
                        "that; the residual includes what lies off")
    if registration.ok and registration.held < spec.min_registration_held and registration.weak_axis_W is not None:
        a = registration.weak_axis_W * np.sign(registration.weak_axis_W[np.argmax(np.abs(registration.weak_axis_W))])
        findings.append(f"the measured surface holds the part only weakly along ({a[0]:.2f}, {a[1]:.2f}, {a[2]:.2f}) "
                        f"in world (held {registration.held:.4f} < {spec.min_registration_held:g}: it sees little that "
                        "faces that way): where a defect lies along it is uncertain by up to the part's placement "
                        "error; depths and the verdict are not affected")
    # each point's face group: its nearest area sample of the region (points off the region have none),
    # if its deviation is measured along that surface: a point that registration leaves just beyond an
    # edge of the region is nearest to the face round the edge, and its distance there is no deviation
    d, i = cKDTree(region.points).query(P, distance_upper_bound=max(2.0 * region.spacing_m, coverage_radius_m))
    i = np.minimum(i, region.n - 1)
    along = np.einsum("ij,ij->i", normals, region.normals[i]) > 0.7
    on = np.isfinite(d) & (np.abs(dev) < 0.01) & along
    gid = np.where(on, region.group[i], -1)
    dev = np.where(on, dev, np.nan)
    names = [g.name for g in region.groups]
    tol = np.array([spec.tolerance_of(names[g]) if g >= 0 else np.inf for g in gid])
    covered = cov.covered_by(region, P[on], coverage_radius_m)
    defects = _defects(P, np.nan_to_num(dev, nan=0.0), names, gid, tol, spec) if registration.ok else []
    mine = [h for h in wp.holes if h.group in names]            # the holes in the face groups inspected
    holes = _holes(P, cKDTree(P), cell.X_WP, mine, spec) if registration.ok and mine else []
    w = region.weights
    groups = []
    for g, name in enumerate(names):
        m = gid == g
        x = dev[m]
        samples = region.of_group(g)
        insp = float(covered[samples].mean()) if samples.any() else 0.0
        n_def = sum(1 for f in defects if f.face_group == name) + \
            sum(1 for h in holes if h.face_group == name and h.status in HOLE_FAILS)
        out = float(np.mean(np.abs(x) > spec.tolerance_of(name))) if len(x) else 0.0
        stats = [float(v) for v in (x.mean(), x.std(), x.min(), x.max(), *np.percentile(x, [5, 95]))] if len(x) \
            else [float("nan")] * 6
        mean, std, lo, hi, p05, p95 = stats
        groups.append(GroupVerdict(name, "fail" if n_def else "pass", spec.tolerance_of(name), int(m.sum()),
                                   mean, std, lo, hi, p05, p95, out, insp, float(w[samples & ~covered].sum()),
                                   n_def))
    verdict = "undetermined" if not registration.ok else \
        "fail" if any(g.verdict == "fail" for g in groups) else "pass"
    return Inspection(verdict, registration, tuple(groups), tuple(defects), cov.share(region, covered),
                      tuple(_uncovered_areas(region, covered, 2.0 * region.spacing_m)), dev, P, tuple(findings),
                      source, tuple(holes))
