"""Workpiece meshes: the built-in demo parts (procedural) and user STL/PLY/OBJ files.

A workpiece is a closed triangle mesh in its own frame P (bottom face at z = 0), metres.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from scancell.cell import transforms as tf
from scancell.cell.errors import CellConfigError


@dataclass(frozen=True)
class Hole:
    """A round through-hole of the part (a feature the inspection measures): its centre where its
    axis meets the face it opens into, that face's outward normal, its diameter, and the face group
    it lies in. ``ring`` (top and bottom rim, (2, M) vertex indices) and ``patch`` / ``patch_w`` (the
    vertices of the face around it and how far each follows the rim, 1 at the rim, 0 at the patch's
    edge) let an as-built part move or fill it (scanner_sim/as_built.py)."""

    name: str
    center_P: np.ndarray
    axis_P: np.ndarray
    diameter_m: float
    group: str
    ring: np.ndarray
    patch: np.ndarray
    patch_w: np.ndarray


@dataclass(frozen=True)
class Workpiece:
    name: str
    vertices: np.ndarray   # (V, 3) in the workpiece frame
    triangles: np.ndarray  # (F, 3) int32 vertex indices, outward winding
    groups: dict | None = None   # named face groups: name -> triangle indices (a task's region.faces may name them)
    holes: tuple[Hole, ...] = ()  # round through-holes (features the inspection measures)

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) min and max corner."""
        return np.stack([self.vertices.min(0), self.vertices.max(0)])

    def transformed(self, X: np.ndarray) -> np.ndarray:
        """(V, 3) vertices in the frame that X maps the workpiece frame into."""
        return self.vertices @ X[:3, :3].T + X[:3, 3]


def _door_panel_height(x: np.ndarray, y: np.ndarray, L: float, W: float) -> np.ndarray:
    """Top surface of the demo part: a crowned panel with a character line, a recess and a boss."""
    u = x / L - 0.5
    v = y / W - 0.5
    crown = 0.045 - 0.05 * v ** 2 - 0.03 * u ** 2                       # doubly curved skin
    ridge = 0.008 * np.exp(-((v - 0.12) / 0.035) ** 2)                  # character line along x
    r_recess = np.hypot((u + 0.22) / 0.10, (v + 0.18) / 0.14)
    recess = -0.012 * np.clip(1.0 - r_recess ** 2, 0.0, None) ** 1.5   # handle recess
    r_boss = np.hypot(u - 0.25, v + 0.2) / 0.06
    boss = 0.01 * 0.5 * (1.0 + np.tanh((1.0 - r_boss) * 8.0))           # round mounting boss
    return 0.02 + crown + ridge + recess + boss


def door_panel(length: float = 0.42, width: float = 0.30, n_x: int = 84, n_y: int = 60) -> Workpiece:
    """A closed, automotive-like test part, centred on x, y; about 0.42 x 0.30 x 0.08 m."""
    xs = np.linspace(0.0, length, n_x + 1)
    ys = np.linspace(0.0, width, n_y + 1)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    verts, tris = _heightfield(xs, ys, _door_panel_height(X, Y, length, width))
    return Workpiece("door_panel", tf.frozen(verts - [length / 2, width / 2, 0.0]), _frozen_int(tris))


def _heightfield(xs: np.ndarray, ys: np.ndarray, Z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A closed mesh whose top is the grid ``Z`` (nx, ny) over ``xs`` x ``ys``, bottom at z = 0, and
    whose sides close the outline: (vertices (V, 3), triangles (F, 3), outward winding)."""
    n_x, n_y = len(xs) - 1, len(ys) - 1
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    top = np.stack([X, Y, Z], -1).reshape(-1, 3)
    bottom = np.stack([X, Y, np.zeros_like(Z)], -1).reshape(-1, 3)
    nv = top.shape[0]
    idx = np.arange(nv).reshape(n_x + 1, n_y + 1)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    top_tris = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    bot_tris = top_tris[:, ::-1] + nv
    ring = np.concatenate([idx[:, 0], idx[-1, 1:], idx[-2::-1, -1], idx[0, -2:0:-1]])
    r0, r1 = ring, np.roll(ring, -1)
    side = np.concatenate([np.stack([r1, r0, r0 + nv], -1), np.stack([r1, r0 + nv, r1 + nv], -1)])
    return np.concatenate([top, bottom]), np.concatenate([top_tris, bot_tris, side]).astype(np.int32)


def _grid(half: float, step: float, edges=()) -> np.ndarray:
    """Grid lines over [-half, half] about ``step`` apart, with lines 0.5 mm either side of each edge
    (so a wall between them stands within a degree of vertical)."""
    lines = np.linspace(-half, half, int(np.ceil(2 * half / step)) + 1)
    for e in edges:
        lines = lines[np.abs(lines - e) > 0.002]
        lines = np.r_[lines, e - 5e-4, e + 5e-4]
    return np.unique(np.round(lines, 9))


def box(length: float = 0.22, width: float = 0.16, height: float = 0.12) -> Workpiece:
    """A closed box centred on x, y (a top and four walls to inspect), faces meshed 5 mm fine."""
    xs, ys = _grid(length / 2, 0.005), _grid(width / 2, 0.005)
    V, T = _heightfield(xs, ys, np.full((len(xs), len(ys)), height))
    return Workpiece("box", tf.frozen(V), _frozen_int(T))


HOLE_PATCH_M = 0.010     # half the side of the square of flange meshed round a hole
HOLE_SIDE_SEGMENTS = 16  # segments per side of that square (the rim is a 64-gon: 11 um from the circle)
HOLE_LAYERS = 3          # rings of quads between the rim and the square


def _drill(V: np.ndarray, T: np.ndarray, xs: np.ndarray, ys: np.ndarray, centers_xy, diameter: float,
           height: float) -> tuple[np.ndarray, np.ndarray, list[dict]]:
    """Round through-holes at ``centers_xy`` of a :func:`_heightfield` mesh over ``xs`` x ``ys`` whose
    top is flat at ``height`` in each hole's square (``HOLE_PATCH_M`` either side, on grid lines):
    the square's top and bottom cells are replaced by rings of quads from its edge to the rim, and a
    bore joins the rims. Returns the mesh and, per hole, its rim, patch and bore (see :class:`Hole`)."""
    nv = len(xs) * len(ys)
    idx = np.arange(nv).reshape(len(xs), len(ys))
    n_y, n_cells = len(ys) - 1, (len(xs) - 1) * (len(ys) - 1)
    keep = np.ones(len(T), bool)
    verts, added, squares = [V], [], []
    n = len(V)
    for cx, cy in centers_xy:
        i0, i1 = (int(np.argmin(np.abs(xs - v))) for v in (cx - HOLE_PATCH_M, cx + HOLE_PATCH_M))
        j0, j1 = (int(np.argmin(np.abs(ys - v))) for v in (cy - HOLE_PATCH_M, cy + HOLE_PATCH_M))
        if i1 - i0 != HOLE_SIDE_SEGMENTS or j1 - j0 != HOLE_SIDE_SEGMENTS:
            raise ValueError(f"the grid does not hold the hole at {(cx, cy)}'s square ({i1 - i0} x {j1 - j0} cells)")
        cells = np.array([i * n_y + j for i in range(i0, i1) for j in range(j0, j1)])
        for block in range(4):                       # top (two halves), bottom (two halves)
            keep[cells + block * n_cells] = False
        squares.append((np.array([cx, cy]), i0, i1, j0, j1))
    for c, i0, i1, j0, j1 in squares:
        # the square's edge, counter-clockwise seen from above
        edge = np.concatenate([idx[i0:i1, j0], idx[i1, j0:j1], idx[i1:i0:-1, j1], idx[i0, j1:j0:-1]])
        d = V[edge, :2] - c
        R = np.linalg.norm(d, axis=1)
        u = d / R[:, None]
        M, r = len(edge), diameter / 2.0
        tops, bots, weights = [], [], []
        for layer in range(HOLE_LAYERS):                 # layer 0: the rim
            xy = c + (r + (R - r) * layer / HOLE_LAYERS)[:, None] * u
            verts += [np.column_stack([xy, np.full(M, height)]), np.column_stack([xy, np.zeros(M)])]
            tops.append(np.arange(n, n + M))
            bots.append(np.arange(n + M, n + 2 * M))
            weights.append(np.full(M, 1.0 - layer / HOLE_LAYERS))
            n += 2 * M
        k, k1 = np.arange(M), (np.arange(M) + 1) % M
        new = []
        for a_t, b_t, a_b, b_b in zip(tops, [*tops[1:], edge], bots, [*bots[1:], edge + nv]):
            new += [np.stack([a_t[k], b_t[k], b_t[k1]], 1), np.stack([a_t[k], b_t[k1], a_t[k1]], 1),
                    np.stack([a_b[k], b_b[k1], b_b[k]], 1), np.stack([a_b[k], a_b[k1], b_b[k1]], 1)]
        rim_t, rim_b = tops[0], bots[0]
        bore = np.concatenate([np.stack([rim_t[k], rim_t[k1], rim_b[k]], 1),
                               np.stack([rim_t[k1], rim_b[k1], rim_b[k]], 1)])
        added.append((new, bore, {"center": np.r_[c, height], "ring": np.stack([rim_t, rim_b]),
                                  "patch": np.concatenate([*tops, *bots]),
                                  "patch_w": np.concatenate([*weights, *weights])}))
    T_out = [T[keep]]
    start = int(keep.sum())
    features = []
    for new, bore, feat in added:
        face = np.concatenate(new)
        T_out += [face, bore]
        start += len(face)
        features.append({**feat, "bore": np.arange(start, start + len(bore))})
        start += len(bore)
    return np.concatenate(verts), np.concatenate(T_out).astype(np.int64), features


def housing(length: float = 0.34, width: float = 0.26, flange_t: float = 0.015, body=(0.20, 0.14),
            height: float = 0.10, bolt_holes: tuple = (), bolt_hole_d: float = 0.011,
            name: str = "housing") -> Workpiece:
    """A gearbox-like housing: a flange plate ``length`` x ``width`` x ``flange_t`` with a body of
    ``body`` (x, y) rising to ``height`` in its middle. Its walls hide the flange next to them from
    oblique views. Named face groups: ``top`` (the body's top), ``walls`` (the body's sides),
    ``flange`` (the plate's top), ``flange_edge`` (the plate's rim) and, with ``bolt_holes`` (centres
    (x, y) on the flange), ``bores`` (the holes' walls)."""
    bx, by = body[0] / 2, body[1] / 2
    xs, ys = _grid(length / 2, 0.005, (-bx, bx)), _grid(width / 2, 0.005, (-by, by))
    for hx, hy in bolt_holes:                   # the holes' squares meshed finer, for a round rim
        xs = np.unique(np.round(np.r_[xs[np.abs(xs - hx) > HOLE_PATCH_M + 1e-9],
                                      np.linspace(hx - HOLE_PATCH_M, hx + HOLE_PATCH_M, HOLE_SIDE_SEGMENTS + 1)], 9))
        ys = np.unique(np.round(np.r_[ys[np.abs(ys - hy) > HOLE_PATCH_M + 1e-9],
                                      np.linspace(hy - HOLE_PATCH_M, hy + HOLE_PATCH_M, HOLE_SIDE_SEGMENTS + 1)], 9))
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    Z = np.where((np.abs(X) < bx) & (np.abs(Y) < by), height, flange_t)
    V, T = _heightfield(xs, ys, Z)
    V, T, drilled = _drill(V, T, xs, ys, bolt_holes, bolt_hole_d, flange_t)
    a, b, c = V[T[:, 0]], V[T[:, 1]], V[T[:, 2]]
    n = np.cross(b - a, c - a)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    zc = (a[:, 2] + b[:, 2] + c[:, 2]) / 3.0
    rim = np.maximum(np.abs(a[:, 0]), np.abs(b[:, 0])) > length / 2 - 1e-9
    rim |= np.maximum(np.abs(a[:, 1]), np.abs(b[:, 1])) > width / 2 - 1e-9
    up = n[:, 2] > 0.9
    bore = np.zeros(len(T), bool)
    for f in drilled:
        bore[f["bore"]] = True
    groups = {"top": np.flatnonzero(up & (zc > (height + flange_t) / 2)),
              "walls": np.flatnonzero(~up & (n[:, 2] > -0.9) & ~rim & ~bore),
              "flange": np.flatnonzero(up & (zc < (height + flange_t) / 2)),
              "flange_edge": np.flatnonzero(~up & (n[:, 2] > -0.9) & rim)}
    if drilled:
        groups["bores"] = np.flatnonzero(bore)
    holes = tuple(Hole(f"hole_{k + 1}", tf.frozen(f["center"]), tf.frozen(np.array([0.0, 0.0, 1.0])),
                       float(bolt_hole_d), "flange", _frozen_int(f["ring"]), _frozen_int(f["patch"]),
                       tf.frozen(f["patch_w"])) for k, f in enumerate(drilled))
    return Workpiece(name, tf.frozen(V), _frozen_int(T), {k: _frozen_int(v) for k, v in groups.items()}, holes)


def bolted_housing() -> Workpiece:
    """The housing with four bolt holes of 11 mm through its flange, 35 mm in from its corners."""
    return housing(bolt_holes=((-0.135, -0.095), (0.135, -0.095), (-0.135, 0.095), (0.135, 0.095)),
                   name="bolted_housing")


def pipe(radius: float = 0.06, length: float = 0.36, segments: int = 96) -> Workpiece:
    """A closed pipe (capped cylinder) lying along x on the table, centred on x, y."""
    th = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    xs = np.linspace(-length / 2, length / 2, int(np.ceil(length / 0.01)) + 1)
    ring = np.stack([np.zeros_like(th), radius * np.cos(th), radius * (1.0 + np.sin(th))], 1)
    V = np.concatenate([ring + [x, 0.0, 0.0] for x in xs] + [[[xs[0], 0.0, radius], [xs[-1], 0.0, radius]]])
    i, j = np.arange(segments), (np.arange(segments) + 1) % segments
    T = []
    for k in range(len(xs) - 1):
        a, b = k * segments, (k + 1) * segments
        T += [np.stack([a + i, b + j, b + i], 1), np.stack([a + i, a + j, b + j], 1)]
    c0, c1 = len(V) - 2, len(V) - 1
    last = (len(xs) - 1) * segments
    T += [np.stack([np.full(segments, c0), j, i], 1), np.stack([np.full(segments, c1), last + i, last + j], 1)]
    return Workpiece("pipe", tf.frozen(V), _frozen_int(np.concatenate(T)))


def _frozen_int(a: np.ndarray) -> np.ndarray:
    b = np.array(a, dtype=np.int32)
    b.setflags(write=False)
    return b


def plate(length: float = 0.36, width: float = 0.28, thickness: float = 0.02) -> Workpiece:
    """A flat plate (a closed box), for checking the scanner chain against a known height."""
    x, y, z = length / 2, width / 2, thickness
    V = np.array([[-x, -y, 0], [x, -y, 0], [x, y, 0], [-x, y, 0], [-x, -y, z], [x, -y, z], [x, y, z], [-x, y, z]])
    T = np.array([[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4], [1, 2, 6], [1, 6, 5],
                  [2, 3, 7], [2, 7, 6], [3, 0, 4], [3, 4, 7]])
    return Workpiece("plate", tf.frozen(V), _frozen_int(T))


BUILTIN: dict[str, Callable[[], Workpiece]] = {"door_panel": door_panel, "plate": plate, "box": box,
                                               "housing": housing, "pipe": pipe, "bolted_housing": bolted_housing}


def load_mesh(path: str | Path, scale: float = 1.0) -> Workpiece:
    """A user mesh (STL, PLY or OBJ) in metres, times ``scale``."""
    import open3d as o3d

    path = Path(path)
    mesh = o3d.io.read_triangle_mesh(path)
    if len(mesh.triangles) == 0:
        raise CellConfigError("workpiece.source", f"'{path}' holds no triangles (is it a mesh file?)")
    mesh.remove_duplicated_vertices()
    mesh.remove_degenerate_triangles()
    verts = np.asarray(mesh.vertices, dtype=float) * scale
    if not np.all(np.isfinite(verts)):
        raise CellConfigError("workpiece.source", f"'{path}' has non-finite vertex coordinates")
    extent = np.ptp(verts, axis=0).max()
    if extent > 5.0:
        raise CellConfigError("workpiece.source",
                              f"'{path}' is {extent:.1f} m across; meshes are read in metres (set workpiece.units: mm, or workpiece.scale)")
    return Workpiece(path.stem, tf.frozen(verts), _frozen_int(np.asarray(mesh.triangles)))


def load(source: str, scale: float = 1.0) -> Workpiece:
    """``builtin:<name>`` or a mesh path."""
    if source.startswith("builtin:"):
        name = source.split(":", 1)[1]
        if name not in BUILTIN:
            raise CellConfigError("workpiece.source", f"unknown built-in workpiece '{name}'; known: {sorted(BUILTIN)}")
        wp = BUILTIN[name]()
        if scale != 1.0:
            holes = tuple(dataclasses.replace(h, center_P=tf.frozen(h.center_P * scale), diameter_m=h.diameter_m * scale)
                          for h in wp.holes)
            wp = Workpiece(wp.name, tf.frozen(wp.vertices * scale), wp.triangles, wp.groups, holes)
        return wp
    return load_mesh(source, scale)
