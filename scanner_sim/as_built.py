"""As-built parts: the nominal workpiece as it came out of production, for the simulated scanner to
scan (the planner never sees it). Seeded defects on the surface (dents and bumps of a given depth
and diameter, a smooth cosine profile), a step, surface roughness, a warp of the whole part, and the
part's placement error in its fixture (a few mm and degrees), so that what is measured differs from
the nominal as a real part's would and registration matters.

The mesh is refined around each defect (midpoint subdivision of the triangles it touches until
their edges are shorter than a tenth of its diameter) so the shape is resolved at the scanner's
point spacing; elsewhere it is the nominal mesh."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from scancell.cell import transforms as tf
from scancell.cell.workpiece import Workpiece


@dataclass(frozen=True)
class Defect:
    """A defect in the workpiece frame: ``kind`` dent (into the part) or bump, its centre on the
    surface, its diameter and depth (> 0)."""

    kind: str
    center_P: np.ndarray
    diameter_m: float
    depth_m: float

    def to_dict(self) -> dict:
        return {"kind": self.kind, "center_P": [float(v) for v in self.center_P],
                "diameter_m": float(self.diameter_m), "depth_m": float(self.depth_m)}


@dataclass(frozen=True)
class Step:
    """A step in the surface (workpiece frame): the face through ``origin_P`` raised by ``height_m``
    along its normal (negative: sunk) on the side of the line through it that ``direction_P``
    points to. The edge is as sharp as the mesh (one triangle wide)."""

    origin_P: np.ndarray
    direction_P: np.ndarray
    height_m: float


@dataclass(frozen=True)
class HoleChange:
    """A hole of the nominal part (by name) as built: ``missing`` (never drilled: the face is whole)
    or ``shifted`` by ``shift_P`` (workpiece frame, in the face's plane)."""

    hole: str
    kind: str
    shift_P: np.ndarray | None = None

    def to_dict(self) -> dict:
        return {"hole": self.hole, "kind": self.kind,
                "shift_P": None if self.shift_P is None else [float(v) for v in self.shift_P]}


@dataclass(frozen=True)
class AsBuilt:
    """The part as built (in its own frame) and where it lies: ``X_PA`` maps the as-built frame into
    the nominal workpiece frame (the placement error)."""

    workpiece: Workpiece
    defects: tuple[Defect, ...]
    X_PA: np.ndarray
    warp_m: float = 0.0
    step: Step | None = None
    roughness_m: float = 0.0
    holes: tuple[HoleChange, ...] = ()


def _change_holes(nominal: Workpiece, V: np.ndarray, T: np.ndarray, changes: tuple[HoleChange, ...]) -> tuple:
    """The mesh with its holes moved (the rim and the rings round it follow, the patch's edge stays)
    or filled (the bore's triangles replaced by a fan across each rim)."""
    by_name = {h.name: h for h in nominal.holes}
    V = V.copy()
    drop = np.zeros(len(T), bool)
    caps: list[tuple[np.ndarray, np.ndarray]] = []
    for ch in changes:
        h = by_name.get(ch.hole)
        if h is None:
            raise ValueError(f"the part has no hole {ch.hole!r}; it has {sorted(by_name) or 'none'}")
        if ch.kind == "shifted":
            shift = np.asarray(ch.shift_P, float) if ch.shift_P is not None else np.zeros(3)
            shift = shift - (shift @ h.axis_P) * h.axis_P
            inner = np.min(np.linalg.norm(V[h.patch[h.patch_w == h.patch_w.min()]][:, :2] - h.center_P[:2], axis=1))
            if not np.all(np.isfinite(shift)) or not 0 < np.linalg.norm(shift) < inner - h.diameter_m / 2:
                raise ValueError(f"a hole is shifted in its face by a finite distance within its patch, not {ch.shift_P!r}")
            V[h.patch] += h.patch_w[:, None] * shift
        elif ch.kind == "missing":
            rim = set(h.ring.ravel().tolist())
            drop |= np.isin(T, list(rim)).all(axis=1)
            top, bot = h.ring
            k1 = np.roll(np.arange(len(top)), -1)
            c_top = len(V) + 2 * len(caps)
            caps.append((np.array([V[top].mean(axis=0), V[bot].mean(axis=0)]),
                         np.concatenate([np.stack([np.full(len(top), c_top), top, top[k1]], 1),
                                         np.stack([np.full(len(bot), c_top + 1), bot[k1], bot], 1)])))
        else:
            raise ValueError(f"a hole as built is 'missing' or 'shifted', not {ch.kind!r}")
    if caps:
        V = np.concatenate([V, *[c[0] for c in caps]])
        T = np.concatenate([T[~drop], *[c[1] for c in caps]])
    return V, T


def _normals(V: np.ndarray, T: np.ndarray) -> np.ndarray:
    """(V, 3) area-weighted vertex normals."""
    n = np.cross(V[T[:, 1]] - V[T[:, 0]], V[T[:, 2]] - V[T[:, 0]])
    out = np.zeros_like(V)
    for k in range(3):
        np.add.at(out, T[:, k], n)
    return out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-15)


def _refine(V: np.ndarray, T: np.ndarray, center: np.ndarray, radius: float, edge_m: float) -> tuple:
    """Midpoint-subdivide the triangles within ``radius`` of ``center`` until their edges are below
    ``edge_m`` (the midpoint of a shared edge is one vertex)."""
    verts = [np.asarray(v, float) for v in V]
    mid: dict[tuple[int, int], int] = {}

    def midpoint(a: int, b: int) -> int:
        key = (min(a, b), max(a, b))
        if key not in mid:
            mid[key] = len(verts)
            verts.append((verts[a] + verts[b]) / 2.0)
        return mid[key]

    for _ in range(12):
        tri = np.asarray(verts)[T]
        edges = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2)
        near = np.linalg.norm(tri.mean(axis=1) - center, axis=1) <= radius + edges.max(axis=1)
        split = near & (edges.max(axis=1) > edge_m)
        if not split.any():
            break
        out = [T[~split]]
        for a, b, c in T[split]:
            ab, bc, ca = midpoint(a, b), midpoint(b, c), midpoint(c, a)
            out.append(np.array([[a, ab, ca], [ab, b, bc], [ca, bc, c], [ab, bc, ca]]))
        T = np.vstack(out).astype(np.int64)
    return np.asarray(verts), T


def build(nominal: Workpiece, defects: tuple[Defect, ...] = (), X_PA: np.ndarray | None = None,
          warp_m: float = 0.0, step: Step | None = None, roughness_m: float = 0.0,
          rng: np.random.Generator | None = None, holes: tuple[HoleChange, ...] = ()) -> AsBuilt:
    """The as-built part: ``defects`` pressed into (or raised from) the surface along its normal with
    a cosine profile, a ``step``, the part bent by ``warp_m`` at its corners (a twist about its long
    axis), a surface roughness of ``roughness_m`` (one standard deviation along the normal at every
    vertex, drawn from ``rng``), its ``holes`` moved or missing, and placed at ``X_PA`` (identity:
    exactly where the nominal lies)."""
    if roughness_m and (rng is None or not roughness_m > 0):
        raise ValueError(f"a roughness is a positive deviation drawn from a seeded generator, not {roughness_m!r} "
                         f"with rng {rng!r}")
    V = np.asarray(nominal.vertices, float).copy()
    T = np.asarray(nominal.triangles, np.int64).copy()
    if holes:
        V, T = _change_holes(nominal, V, T, tuple(holes))
    for d in defects:
        if d.kind not in ("dent", "bump") or not d.depth_m > 0 or not d.diameter_m > 0:
            raise ValueError(f"a defect is a dent or a bump of positive depth and diameter, not {d}")
        V, T = _refine(V, T, np.asarray(d.center_P, float), d.diameter_m / 2.0, d.diameter_m / 10.0)
    N = _normals(V, T)
    for d in defects:
        R = d.diameter_m / 2.0
        c = np.asarray(d.center_P, float)
        r = np.linalg.norm(V - c, axis=1)
        inside = r < R
        facing = N[inside] @ N[np.argmin(r)] > 0.7            # the face the defect is on, not the one behind it
        idx = np.flatnonzero(inside)[facing]
        shape = 0.5 * (1.0 + np.cos(np.pi * r[idx] / R))
        sign = -1.0 if d.kind == "dent" else 1.0
        V[idx] += sign * d.depth_m * shape[:, None] * N[np.argmin(r)][None]
    if step is not None:
        o = np.asarray(step.origin_P, float)
        n0 = N[np.argmin(np.linalg.norm(V - o, axis=1))]
        d_given = np.asarray(step.direction_P, float)
        d = d_given - (d_given @ n0) * n0
        if not np.isfinite(step.height_m) or step.height_m == 0 or not np.linalg.norm(d) >= 0.5 * np.linalg.norm(d_given):
            raise ValueError(f"a step has a non-zero height and a direction along its face, not {step}")
        side = (N @ n0 > 0.9) & ((V - o) @ d > 0)          # the face the step is on, beyond its line
        V[side] += step.height_m * n0
    if roughness_m:
        assert rng is not None
        V += rng.normal(0.0, roughness_m, len(V))[:, None] * _normals(V, T)
    if warp_m:
        lo, hi = V.min(axis=0), V.max(axis=0)
        u = (V[:, 0] - (lo[0] + hi[0]) / 2) / max((hi[0] - lo[0]) / 2, 1e-9)
        v = (V[:, 1] - (lo[1] + hi[1]) / 2) / max((hi[1] - lo[1]) / 2, 1e-9)
        V[:, 2] += warp_m * u * v                            # a twist: opposite corners up and down
    wp = Workpiece(f"{nominal.name} as built", tf.frozen(V), tf.frozen(T.astype(np.int32)), nominal.groups)
    return AsBuilt(wp, tuple(defects), tf.frozen(np.eye(4) if X_PA is None else np.asarray(X_PA, float)), warp_m,
                   step, float(roughness_m), tuple(holes))


def placement(rng: np.random.Generator, shift_m: float = 0.003, tilt_deg: float = 1.0) -> np.ndarray:
    """A seeded placement error: a shift of up to ``shift_m`` in the table plane and a rotation of up
    to ``tilt_deg`` about the vertical."""
    a = np.radians(rng.uniform(-tilt_deg, tilt_deg))
    R = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
    return tf.make(R, np.array([*rng.uniform(-shift_m, shift_m, 2), 0.0]))


def as_built_cell(cell, built: AsBuilt):
    """``cell`` with its workpiece as built and where it lies (for the simulated scanner only: the
    planner and the inspection keep the nominal)."""
    import dataclasses

    V = built.workpiece.transformed(built.X_PA)               # into the nominal workpiece frame
    wp = Workpiece(built.workpiece.name, tf.frozen(V), built.workpiece.triangles, built.workpiece.groups)
    return dataclasses.replace(cell, workpiece=wp)


def seeded(cell, seed: int, defects: int = 2) -> AsBuilt:
    """A seeded as-built part of ``cell``'s workpiece: ``defects`` dents and bumps (0.3-0.8 mm deep,
    8-16 mm across) on its upward faces away from the edges, a placement error of up to 3 mm and 1
    degree and, on a part with holes, one of them missing or shifted by 1.5-2.5 mm."""
    import open3d as o3d

    from scancell.cell.raycast import tensor

    rng = np.random.default_rng(seed)
    wp = cell.workpiece
    V, T = np.asarray(wp.vertices, float), np.asarray(wp.triangles)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(tensor(o3d, V, np.float32), tensor(o3d, T, np.uint32))
    lo, hi = V.min(axis=0), V.max(axis=0)
    out: list[Defect] = []
    for _ in range(200):
        if len(out) == defects:
            break
        x, y = rng.uniform(lo[:2] + 0.03, hi[:2] - 0.03)
        hit = scene.cast_rays(tensor(o3d, np.array([[x, y, hi[2] + 1.0, 0, 0, -1]]), np.float32))
        t, n = float(hit["t_hit"].numpy()[0]), hit["primitive_normals"].numpy()[0]
        if not np.isfinite(t) or n[2] < 0.9:
            continue
        c = np.array([x, y, hi[2] + 1.0 - t])
        if any(np.linalg.norm(c - d.center_P) < 0.04 for d in out):
            continue
        out.append(Defect(str(rng.choice(["dent", "bump"])), c, float(rng.uniform(0.008, 0.016)),
                          float(rng.uniform(3e-4, 8e-4))))
    X_PA = placement(rng)
    holes: tuple[HoleChange, ...] = ()
    if wp.holes:
        h = wp.holes[int(rng.integers(len(wp.holes)))]
        a = rng.uniform(0.0, 2 * np.pi)
        holes = (HoleChange(h.name, "missing"),) if rng.random() < 0.5 else \
            (HoleChange(h.name, "shifted", rng.uniform(0.0015, 0.0025) * np.array([np.cos(a), np.sin(a), 0.0])),)
    return build(wp, tuple(out), X_PA, holes=holes)
