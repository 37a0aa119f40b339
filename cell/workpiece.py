"""Workpiece meshes: the built-in demo parts (procedural) and user STL/PLY/OBJ files.

A workpiece is a closed triangle mesh in its own frame P (bottom face at z = 0), metres.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from scancell.cell import transforms as tf
from scancell.cell.errors import CellConfigError


@dataclass(frozen=True)
class Workpiece:
    name: str
    vertices: np.ndarray   # (V, 3) in the workpiece frame
    triangles: np.ndarray  # (F, 3) int32 vertex indices, outward winding
    groups: dict | None = None   # named face groups: name -> triangle indices (a task's region.faces may name them)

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


def housing(length: float = 0.34, width: float = 0.26, flange_t: float = 0.015, body=(0.20, 0.14),
            height: float = 0.10) -> Workpiece:
    """A gearbox-like housing: a flange plate ``length`` x ``width`` x ``flange_t`` with a body of
    ``body`` (x, y) rising to ``height`` in its middle. Its walls hide the flange next to them from
    oblique views. Named face groups: ``top`` (the body's top), ``walls`` (the body's sides),
    ``flange`` (the plate's top) and ``flange_edge`` (the plate's rim)."""
    bx, by = body[0] / 2, body[1] / 2
    xs, ys = _grid(length / 2, 0.005, (-bx, bx)), _grid(width / 2, 0.005, (-by, by))
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    Z = np.where((np.abs(X) < bx) & (np.abs(Y) < by), height, flange_t)
    V, T = _heightfield(xs, ys, Z)
    a, b, c = V[T[:, 0]], V[T[:, 1]], V[T[:, 2]]
    n = np.cross(b - a, c - a)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    zc = (a[:, 2] + b[:, 2] + c[:, 2]) / 3.0
    rim = np.maximum(np.abs(a[:, 0]), np.abs(b[:, 0])) > length / 2 - 1e-9
    rim |= np.maximum(np.abs(a[:, 1]), np.abs(b[:, 1])) > width / 2 - 1e-9
    up = n[:, 2] > 0.9
    groups = {"top": np.flatnonzero(up & (zc > (height + flange_t) / 2)),
              "walls": np.flatnonzero(~up & (n[:, 2] > -0.9) & ~rim),
              "flange": np.flatnonzero(up & (zc < (height + flange_t) / 2)),
              "flange_edge": np.flatnonzero(~up & (n[:, 2] > -0.9) & rim)}
    return Workpiece("housing", tf.frozen(V), _frozen_int(T), {k: _frozen_int(v) for k, v in groups.items()})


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
                                               "housing": housing, "pipe": pipe}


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
            wp = Workpiece(wp.name, tf.frozen(wp.vertices * scale), wp.triangles, wp.groups)
        return wp
    return load_mesh(source, scale)
