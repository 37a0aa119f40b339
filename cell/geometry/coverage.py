"""Coverage that does not depend on the tessellation: area samples of the requested surface and what
the laser actually sees of them.

The region is sampled uniformly by area (a seeded generator, about one sample per
``spacing_m``²), so a CAD face stored as two triangles and the same face as a thousand count alike.
A sample is *covered* when a valid laser return (in the measuring range, incidence within the
grazing limit, on the workpiece) lies within ``radius_m`` of it. The planner predicts the returns
by casting the fan from the planned profile poses; the assembler counts the measured cloud with the
same function, so planned and measured coverage are the same figure.

Uncovered samples carry the cause: ``occluded`` (hidden by the part itself, the table or a fixture
from every view of its face group),
``fixture`` (the scanner body would have to come too close to a fixture), ``reach`` (no IK branch
reaches the pose), ``collision`` (every branch collides), ``incidence`` (seen only beyond the
grazing angle), ``range`` (seen only outside the measuring range), ``tracking`` (its pass cannot keep
the path, speed and standoff tolerances, e.g. right next to a crease) and ``gap`` (no pass goes over it).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial import cKDTree

if TYPE_CHECKING:
    from scancell.cell.model import CellModel


COVERAGE_RADIUS_M = 0.002   # a sample is covered by a return within this distance
MIN_GROUP_SAMPLES = 4_000   # a thinner face group is topped up to this: coverage to +-0.5 point (1 sd) outside 10-90 %, +-0.8 at worst
TARGET_SE = 0.005           # a measured coverage is sampled again, denser, until its error is within this (1 sd)
MAX_GROUP_SAMPLES = 12_000  # ... up to this many samples per group (p(1 - p) / TARGET_SE^2 is 10,000 at worst)
REASONS = ("covered", "occluded", "fixture", "reach", "collision", "incidence", "range", "tracking", "gap")
COVERED, OCCLUDED, FIXTURE, REACH, COLLISION, INCIDENCE, RANGE, TRACKING, GAP = range(len(REASONS))


@dataclass(frozen=True)
class Region:
    """Area samples of the requested surface, in world: ``points`` (N, 3), outward ``normals`` (N, 3),
    ``visible`` (N,) seen along one of its face group's views (not hidden by the part itself, the
    table or a fixture); ``area_m2`` is the region's area. ``group`` (N,) is each sample's index into
    ``groups`` (:class:`cell.geometry.views.FaceGroup`). ``weight`` (N,) is the area each sample
    stands for (m2): its group's area over its group's samples (smaller in a small group sampled
    more densely); None for a region of one group (every sample ``area_m2 / N``)."""

    points: np.ndarray
    normals: np.ndarray
    visible: np.ndarray
    area_m2: float
    spacing_m: float
    group: np.ndarray
    groups: tuple
    weight: np.ndarray | None = None

    @property
    def weights(self) -> np.ndarray:
        """(N,) the area each sample stands for (m2)."""
        if self.weight is not None:
            return self.weight
        return np.full(self.n, self.area_m2 / max(self.n, 1))

    @property
    def n(self) -> int:
        return len(self.points)

    @property
    def group_names(self) -> tuple:
        return tuple(g.name for g in self.groups)

    def of_group(self, g: int) -> np.ndarray:
        """(N,) the samples of face group ``g``."""
        return self.group == g


def triangle_frame(V: np.ndarray, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(areas (F,), unit normals (F, 3)) of triangles T (F, 3) over vertices V (V, 3)."""
    a, b, c = V[T[:, 0]], V[T[:, 1]], V[T[:, 2]]
    cr = np.cross(b - a, c - a)
    area = np.linalg.norm(cr, axis=1) / 2.0
    return area, cr / np.maximum(2.0 * area, 1e-300)[:, None]


def in_bounds(cell: CellModel, points: np.ndarray, bounds_m) -> np.ndarray:
    """(N,) points (N, 3) world inside the workpiece-frame xy rectangle ``((x0, y0), (x1, y1))``."""
    if bounds_m is None:
        return np.ones(len(points), bool)
    P = (points - cell.X_WP[:3, 3]) @ cell.X_WP[:3, :3]
    (x0, y0), (x1, y1) = bounds_m
    return (P[:, 0] >= x0) & (P[:, 0] <= x1) & (P[:, 1] >= y0) & (P[:, 1] <= y1)


def sample_region(cell: CellModel, spec, scene, rng: np.random.Generator, spacing_m: float = 0.0025,
                  max_samples: int = 60000, min_group_samples: int = MIN_GROUP_SAMPLES) -> Region:
    """Uniform area samples of the face groups of ``spec.faces`` (:func:`views.face_groups`), inside
    ``spec.bounds_m`` (tested per sample, not per triangle); a sample is visible when a ray from it
    along one of its group's views leaves the cell unobstructed. About one sample per
    ``spacing_m``²; a group that gets fewer than ``min_group_samples`` is topped up to that many
    (within ``max_samples`` in all), so a small group's coverage is measured as closely as a large
    one's (see :func:`coverage_error`)."""
    from scancell.cell.geometry.views import face_groups

    V, T = scene.V, scene.T
    area, nrm = triangle_frame(V, T)
    groups = tuple(face_groups(cell, spec, V, T, nrm, area))
    tri_group = np.full(len(T), -1, np.int16)
    for g, fg in enumerate(groups):
        tri_group[fg.triangles] = g
    tri = np.flatnonzero(tri_group >= 0)
    total = float(area[tri].sum())
    if total <= 0:
        return Region(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, bool), 0.0, spacing_m,
                      np.zeros(0, np.int16), groups)
    n = int(np.clip(total / spacing_m ** 2, 1, max_samples))
    pick = rng.choice(tri, size=n, p=area[tri] / total)
    r1, r2 = rng.random(n), rng.random(n)
    base = np.bincount(tri_group[pick], minlength=len(groups))
    budget = max_samples - n
    for g in range(len(groups)):                  # top up the groups the even density leaves thin
        k = min(max(0, min_group_samples - int(base[g])), budget)
        if k <= 0:
            continue
        budget -= k
        tri_g = np.flatnonzero(tri_group == g)
        extra = rng.choice(tri_g, size=k, p=area[tri_g] / area[tri_g].sum())
        pick, r1, r2 = np.r_[pick, extra], np.r_[r1, rng.random(k)], np.r_[r2, rng.random(k)]
    # the area each sample stands for: its group's area over its group's samples (stratified: each
    # group's area is exact, not a count of where the even draw happened to fall)
    label_all = tri_group[pick]
    per = np.bincount(label_all, minlength=len(groups)).astype(float)
    group_area = np.bincount(tri_group[tri], weights=area[tri], minlength=len(groups))
    w = (group_area / np.maximum(per, 1.0))[label_all]
    s = np.sqrt(r1)
    a, b, c = V[T[pick, 0]], V[T[pick, 1]], V[T[pick, 2]]
    pts = (1 - s)[:, None] * a + (s * (1 - r2))[:, None] * b + (s * r2)[:, None] * c
    keep = in_bounds(cell, pts, spec.bounds_m)
    weighted = len(groups) > 1                    # one group: every sample stands for area / N, as always
    pts, nn, label, w = pts[keep], nrm[pick][keep], label_all[keep], w[keep]
    area_in = float(w.sum()) if weighted else (total * keep.mean() if n else 0.0)
    visible = np.zeros(len(pts), bool)
    for g, fg in enumerate(groups):
        sel = np.flatnonzero(label == g)
        for view in fg.views:
            todo = sel[~visible[sel]]
            if len(todo):
                hit = scene.cast(pts[todo] + 1e-4 * nn[todo], np.broadcast_to(view.z_W, (len(todo), 3)))
                visible[todo] = ~np.isfinite(hit["t_hit"])
    return Region(pts, nn, visible, float(area_in), float(np.sqrt(total / n)), label, groups, w if weighted else None)


def covered_by(region: Region, points: np.ndarray, radius_m: float) -> np.ndarray:
    """(N,) region samples with one of ``points`` (M, 3) within ``radius_m``."""
    out = np.zeros(region.n, bool)
    if len(points) == 0 or region.n == 0:
        return out
    lo, hi = points.min(axis=0) - radius_m, points.max(axis=0) + radius_m
    near = np.flatnonzero(np.all((region.points >= lo) & (region.points <= hi), axis=1))
    if len(near):
        # an unbalanced, uncompacted tree builds faster and answers the same nearest distances
        d, _ = cKDTree(points, balanced_tree=False, compact_nodes=False).query(region.points[near],
                                                                          distance_upper_bound=radius_m)
        out[near] = np.isfinite(d)
    return out


def laser_returns(optics, scene, X_WT: np.ndarray) -> dict:
    """Noise-free returns of exposures X_WT (E, 4, 4): ``valid`` points on the part (M, 3), and the
    points seen on the part but refused for ``incidence`` or ``range``."""
    if len(X_WT) == 0:
        z = np.zeros((0, 3))
        return {"valid": z, "incidence": z, "range": z}
    c = optics.cast(scene, X_WT)
    t = np.where(np.isfinite(c["t"]), c["t"], 0.0)
    P = c["origins_W"][:, None, :] + t[:, :, None] * c["dirs_W"]
    part = c["on_part"]
    return {"valid": P[part & c["valid"]], "incidence": P[part & c["in_range"] & ~c["grazing_ok"]],
            "range": P[part & ~c["in_range"]]}


def fractions(region: Region, state: np.ndarray, mask: np.ndarray | None = None) -> dict:
    """Area fraction of the region (or of its samples in ``mask`` (N,)) per state in REASONS (they sum to 1)."""
    st = state if mask is None else state[mask]
    if len(st) == 0:
        return {r: 0.0 for r in REASONS}
    if region.weight is None:
        counts = np.bincount(st, minlength=len(REASONS))
        return {r: float(counts[k] / len(st)) for k, r in enumerate(REASONS)}
    w = region.weight if mask is None else region.weight[mask]
    area = np.bincount(st, weights=w, minlength=len(REASONS))
    return {r: float(area[k] / w.sum()) for k, r in enumerate(REASONS)}


def share(region: Region, hit: np.ndarray) -> float:
    """The area fraction of the region whose samples are in ``hit`` (N,) bool."""
    if region.n == 0:
        return 0.0
    return float(hit.mean()) if region.weight is None else float(region.weight[hit].sum() / region.weight.sum())


def coverage_error(region: Region, hit: np.ndarray, mask: np.ndarray | None = None) -> float:
    """The sampling error (one standard deviation) of the area fraction ``hit`` (N,) bool over the
    region (or its samples in ``mask``): each group's share is a binomial count of its samples
    (Agresti-Coull, so a group seen whole still has an error), combined by area."""
    var, total = 0.0, 0.0
    for g in range(len(region.groups)):
        m = region.of_group(g) if mask is None else region.of_group(g) & mask
        k = int(m.sum())
        if k == 0:
            continue
        a = float(region.weights[m].sum())
        p = (float(hit[m].sum()) + 2.0) / (k + 4.0)
        var += a * a * p * (1.0 - p) / (k + 4.0)
        total += a
    return float(np.sqrt(var) / total) if total > 0 else 0.0


def densified(cell: CellModel, spec, scene, region: Region, hit: np.ndarray, rng: np.random.Generator,
              target_se: float = TARGET_SE) -> Region | None:
    """The region sampled again with enough samples in every face group for its share ``hit`` (N,)
    bool to be measured within ``target_se`` (one standard deviation; a group half covered needs
    10,000), or None when every group already is. The planner's set cover works on the thinner
    region (its cost grows with the samples); a measured coverage is reported on this one."""
    need = 0
    for g in range(len(region.groups)):
        m = region.of_group(g)
        k = int(m.sum())
        p = (float(hit[m].sum()) + 2.0) / (k + 4.0)
        n = int(np.ceil(p * (1.0 - p) / target_se ** 2)) - 4
        if n > k:
            need = max(need, min(n, MAX_GROUP_SAMPLES))
    if not need:
        return None
    return sample_region(cell, spec, scene, rng, max_samples=max(60000, need * len(region.groups)),
                         min_group_samples=need)


def group_fractions(region: Region, state: np.ndarray) -> dict:
    """Per face group name: its area (m2), area fraction per state in REASONS, and the sampling error
    of its covered fraction (``covered_se``, one standard deviation)."""
    out = {}
    for g, fg in enumerate(region.groups):
        m = region.of_group(g)
        out[fg.name] = {"area_m2": float(region.weights[m].sum()) if region.n else 0.0,
                        **fractions(region, state, m), "covered_se": coverage_error(region, state == COVERED, m)}
    return out


def where(cell: CellModel, region: Region, mask: np.ndarray) -> dict | None:
    """Workpiece-frame bounding box and centroid of the samples in ``mask``, for a message."""
    if not mask.any():
        return None
    P = (region.points[mask] - cell.X_WP[:3, 3]) @ cell.X_WP[:3, :3]
    return {"bounds_m": [P.min(axis=0).round(4).tolist(), P.max(axis=0).round(4).tolist()],
            "centroid_m": P.mean(axis=0).round(4).tolist()}
