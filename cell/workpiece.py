"""Workpiece meshes: the built-in demo parts (procedural) and user STL/PLY/OBJ files.

A workpiece is a closed triangle mesh in its own frame P (bottom face at z = 0), metres.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from scancell.cell import transforms as tf
from scancell.cell.errors import CellConfigError


@dataclass(frozen=True)
class Workpiece:
    name: str
    vertices: np.ndarray   # (V, 3) in the workpiece frame
    triangles: np.ndarray  # (F, 3) int32 vertex indices, outward winding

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
    Z = _door_panel_height(X, Y, length, width)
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
    verts = np.concatenate([top, bottom]) - [length / 2, width / 2, 0.0]
    tris = np.concatenate([top_tris, bot_tris, side]).astype(np.int32)
    return Workpiece("door_panel", tf.frozen(verts), _frozen_int(tris))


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


BUILTIN: dict[str, Callable[[], Workpiece]] = {"door_panel": door_panel, "plate": plate}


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
            wp = Workpiece(wp.name, tf.frozen(wp.vertices * scale), wp.triangles)
        return wp
    return load_mesh(source, scale)
