"""Workpieces and poses for the scan-quality tests and benchmark: generated meshes (coarse and
fine), written to STL where a case needs a mesh file, and the cells that hold them."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from scancell.cell import model as cell_model
from scancell.cell.config import load_cell


def _write(path: Path, V: np.ndarray, T: np.ndarray, scale: float = 1.0) -> Path:
    import open3d as o3d

    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(V * scale), o3d.utility.Vector3iVector(T))
    m.compute_triangle_normals()
    o3d.io.write_triangle_mesh(str(path), m)
    return path


def _o3d(mesh) -> tuple[np.ndarray, np.ndarray]:
    return np.asarray(mesh.vertices, float), np.asarray(mesh.triangles, np.int64)


def box(L: float, W: float, H: float, subdivisions: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A box centred on x, y with its bottom at z = 0; each face two triangles (coarse) or subdivided."""
    import open3d as o3d

    m = o3d.geometry.TriangleMesh.create_box(L, W, H)
    m.translate((-L / 2, -W / 2, 0.0))
    if subdivisions:
        m = m.subdivide_midpoint(subdivisions)
    return _o3d(m)


def heightfield(fn, L: float, W: float, nx: int, ny: int) -> tuple[np.ndarray, np.ndarray]:
    """A closed part whose top is z = fn(x, y) over [-L/2, L/2] x [-W/2, W/2], bottom at z = 0."""
    xs, ys = np.linspace(-L / 2, L / 2, nx + 1), np.linspace(-W / 2, W / 2, ny + 1)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    top = np.stack([X, Y, fn(X, Y)], -1).reshape(-1, 3)
    bot = np.stack([X, Y, np.zeros_like(X)], -1).reshape(-1, 3)
    n = len(top)
    idx = np.arange(n).reshape(nx + 1, ny + 1)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    tt = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    ring = np.concatenate([idx[:, 0], idx[-1, 1:], idx[-2::-1, -1], idx[0, -2:0:-1]])
    r0, r1 = ring, np.roll(ring, -1)
    side = np.concatenate([np.stack([r1, r0, r0 + n], -1), np.stack([r1, r0 + n, r1 + n], -1)])
    return np.concatenate([top, bot]), np.concatenate([tt, tt[:, ::-1] + n, side])


def washer(r_in: float, r_out: float, h: float, z0: float = 0.0, n: int = 96) -> tuple[np.ndarray, np.ndarray]:
    """An annulus of height h from z0: a flange ring with a bore."""
    th = np.linspace(0, 2 * np.pi, n, endpoint=False)
    c, s = np.cos(th), np.sin(th)
    rings = [np.stack([r * c, r * s, np.full(n, z)], 1) for r, z in
             ((r_out, z0 + h), (r_in, z0 + h), (r_in, z0), (r_out, z0))]
    V = np.concatenate(rings)
    i = np.arange(n)
    j = (i + 1) % n
    T = []
    for k in range(4):
        a, b = k * n, ((k + 1) % 4) * n
        T += [np.stack([a + i, a + j, b + j], 1), np.stack([a + i, b + j, b + i], 1)]
    return V, np.concatenate(T)


def merge(*parts) -> tuple[np.ndarray, np.ndarray]:
    V, T, off = [], [], 0
    for v, t in parts:
        V.append(v)
        T.append(t + off)
        off += len(v)
    return np.concatenate(V), np.concatenate(T)


def cylinder_x(r: float, L: float, n: int = 96) -> tuple[np.ndarray, np.ndarray]:
    """A pipe lying along x, resting on z = 0."""
    import open3d as o3d

    m = o3d.geometry.TriangleMesh.create_cylinder(radius=r, height=L, resolution=n, split=4)
    m.rotate(o3d.geometry.get_rotation_matrix_from_xyz((0.0, np.pi / 2, 0.0)), center=(0, 0, 0))
    m.translate((0.0, 0.0, r))
    return _o3d(m)


def torus(R: float, r: float) -> tuple[np.ndarray, np.ndarray]:
    import open3d as o3d

    m = o3d.geometry.TriangleMesh.create_torus(torus_radius=R, tube_radius=r, radial_resolution=96,
                                               tubular_resolution=32)
    m.translate((0.0, 0.0, r))
    return _o3d(m)


def plate_mesh(folder: Path, L: float, W: float, H: float, subdivisions: int = 0) -> Path:
    return _write(Path(folder) / f"plate_{subdivisions}.stl", *box(L, W, H, subdivisions))


def pose(xyz, yaw_deg: float = 0.0, roll_deg: float = 0.0) -> dict:
    from scipy.spatial.transform import Rotation

    q = Rotation.from_euler("zx", [yaw_deg, roll_deg], degrees=True).as_quat()
    return {"position": [float(v) for v in xyz], "quaternion": [float(v) for v in q]}


def cell_with(source, X_WP: dict | None = None, fixtures=None, units: str | None = None, folder: Path | None = None):
    """The default cell with another workpiece (a builtin name or a mesh path, relative to ``folder``
    where the cell file would lie), pose, units and fixtures."""
    doc = dict(load_cell().raw)
    doc["workpiece"] = {"source": str(source), "X_WP": X_WP or pose((0.5, 0.3, 0.0))}
    if units:
        doc["workpiece"]["units"] = units
    doc["fixtures"] = list(fixtures or [])
    src = str(Path(folder) / "cell.yaml") if folder is not None else "<memory>"
    return cell_model.from_document(doc, src, Path(folder) if folder is not None else None)


def case_cells(folder: Path) -> dict:
    """The scan-quality set: name -> (cell, task overrides of waypoints.scan and the task)."""
    folder = Path(folder)
    cases = {}
    V, T = box(0.32, 0.24, 0.02)
    _write(folder / "plate.stl", V, T)
    cases["sloped_plate"] = (cell_with("plate.stl", pose((0.5, 0.25, 0.045), roll_deg=18.0), folder=folder), {}, {})
    cases["rotated_plate"] = (cell_with("plate.stl", pose((0.48, 0.28, 0.0), yaw_deg=35.0), folder=folder), {}, {})
    _write(folder / "bracket.stl", *heightfield(lambda x, y: np.where(x > 0.03, 0.07, 0.03), 0.3, 0.22, 60, 4))
    cases["stepped_bracket"] = (cell_with("bracket.stl", pose((0.5, 0.25, 0.0)), folder=folder), {}, {})
    _write(folder / "pipe.stl", *cylinder_x(0.06, 0.36))
    cases["pipe_along"] = (cell_with("pipe.stl", pose((0.5, 0.25, 0.0)), folder=folder), {"max_normal_angle_deg": 45},
                           {})
    cases["pipe_across"] = (cell_with("pipe.stl", pose((0.5, 0.25, 0.0), yaw_deg=90.0), folder=folder),
                            {"max_normal_angle_deg": 45}, {})
    _write(folder / "trough.stl", *heightfield(lambda x, y: 0.03 + 0.05 * (2 * y / 0.24) ** 2, 0.3, 0.24, 60, 48))
    cases["concave_trough"] = (cell_with("trough.stl", pose((0.5, 0.25, 0.0)), folder=folder), {}, {})
    _write(folder / "shell.stl", *heightfield(lambda x, y: 0.03 + 0.05 * (1 - (2 * y / 0.26) ** 2), 0.3, 0.26, 12, 52))
    cases["convex_shell"] = (cell_with("shell.stl", pose((0.5, 0.25, 0.0)), folder=folder), {}, {})
    cap = lambda x, y: 0.01 + np.maximum(0.0, np.sqrt(np.maximum(0.2 ** 2 - x ** 2 - y ** 2, 0.0)) - 0.14)  # noqa: E731
    _write(folder / "dome.stl", *heightfield(cap, 0.3, 0.3, 60, 60))
    cases["dome"] = (cell_with("dome.stl", pose((0.5, 0.25, 0.0)), folder=folder), {"max_normal_angle_deg": 35}, {})
    _write(folder / "torus.stl", *torus(0.11, 0.035))
    cases["torus"] = (cell_with("torus.stl", pose((0.5, 0.25, 0.0)), folder=folder), {}, {})
    _write(folder / "tall_box.stl", *box(0.16, 0.16, 0.30))
    cases["tall_box_far"] = (cell_with("tall_box.stl", pose((0.78, 0.2, 0.0)), folder=folder), {}, {})
    _write(folder / "block.stl", *box(0.07, 0.05, 0.04, subdivisions=1))
    cases["small_block"] = (cell_with("block.stl", pose((0.45, 0.2, 0.0)), folder=folder), {}, {})
    cases["block_pose_override"] = (cell_with("block.stl", pose((0.45, 0.2, 0.0)), folder=folder), {},
                                    {"workpiece": {"pose": pose((0.55, 0.05, 0.0), yaw_deg=20.0)}})
    _write(folder / "flange_mm.stl", *merge(washer(0.065, 0.13, 0.02), washer(0.04, 0.065, 0.05)), scale=1000.0)
    clamps = [{"name": "clamp_a", "center": [0.5 + 0.115, 0.25, 0.03], "size": [0.04, 0.03, 0.02]},
              {"name": "clamp_b", "center": [0.5 - 0.115, 0.25, 0.03], "size": [0.04, 0.03, 0.02]}]
    cases["flange_mm_clamps"] = (cell_with("flange_mm.stl", pose((0.5, 0.25, 0.0)), fixtures=clamps, units="mm",
                                           folder=folder), {}, {})
    cases["door_sub_region"] = (cell_with("builtin:door_panel", pose((0.5, 0.3, 0.0)),
                                          fixtures=load_cell().raw["fixtures"]),
                                {"bounds_m": [[0.06, -0.14], [0.2, 0.14]]}, {})
    return cases


def _shift(part, d):
    V, T = part
    return V + np.asarray(d, float), T
