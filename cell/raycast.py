"""The cell's surfaces for ray casting (open3d ``RaycastingScene``): workpiece, table and fixtures in world.

One scene serves the scan planner (traces, visibility, predicted laser hits) and the simulated
laser, so what the plan predicts and what the simulated scanner sees come from the same geometry.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from scancell.cell.model import CellModel



def tensor(o3d, a, dtype):
    """An open3d tensor of a numpy array (copied into the dtype, contiguous)."""
    return o3d.core.Tensor.from_numpy(np.ascontiguousarray(a, dtype))


def _box(o3d, size, center) -> tuple:
    b = o3d.geometry.TriangleMesh.create_box(*size)
    b.translate(np.asarray(center, float) - np.asarray(size, float) / 2.0)
    return tensor(o3d, b.vertices, np.float32), tensor(o3d, b.triangles, np.uint32)


class CellScene:
    """Ray casting against the cell; ``wp_id`` is the workpiece's geometry id."""

    def __init__(self, cell: CellModel, table: bool = True) -> None:
        import open3d as o3d

        self.o3d = o3d
        self.scene = o3d.t.geometry.RaycastingScene()
        wp = cell.workpiece
        self.V = wp.transformed(cell.X_WP)
        self.T = np.asarray(wp.triangles)
        self.wp_id = int(self.scene.add_triangles(tensor(o3d, self.V, np.float32), tensor(o3d, self.T, np.uint32)))
        if table:
            c = cell.config
            center = np.r_[c.table_center_xy, c.table_top_z - c.table_size[2] / 2.0]
            self.scene.add_triangles(*_box(o3d, c.table_size, center))
        for f in cell.config.fixtures:
            self.scene.add_triangles(*_box(o3d, f.size, f.center))

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> dict:
        """First hits of rays (N, 3) + (N, 3): ``t_hit`` (inf on a miss), ``geometry_ids``,
        ``primitive_ids``, ``primitive_normals`` as numpy arrays."""
        rays = np.hstack([np.asarray(origins, float).reshape(-1, 3),
                          np.broadcast_to(directions, np.shape(origins)).reshape(-1, 3)]).astype(np.float32)
        out = self.scene.cast_rays(tensor(self.o3d, rays, np.float32))
        return {k: v.numpy() for k, v in out.items()}


class LaserOptics:
    """The line profiler's geometry: a fan of ``n`` rays in the tcp x-z plane, the measuring range
    along each ray and the grazing limit of the incidence angle (noise-free)."""

    def __init__(self, scanner, n_rays: int | None = None) -> None:
        self.n = int(n_rays or scanner.points_per_profile)
        half = np.radians(scanner.fan_angle_deg) / 2.0
        th = np.linspace(-half, half, self.n)
        self.dirs_T = np.stack([np.sin(th), np.zeros(self.n), np.cos(th)], axis=1)   # (n, 3) in tcp
        self.near, self.far = (float(v) for v in scanner.measuring_range_m)
        self.cos_grazing = float(np.cos(np.radians(scanner.grazing_limit_deg)))

    def cast(self, scene: CellScene, X_WT: np.ndarray) -> dict:
        """Exposures at tcp poses X_WT (E, 4, 4): ``t`` range (E, n) (inf on a miss), ``dirs_W``
        (E, n, 3), ``on_part`` (hit the workpiece), ``in_range``, ``grazing_ok`` and ``valid`` (E, n)."""
        E = len(X_WT)
        d_W = np.einsum("kd,erd->ekr", self.dirs_T, X_WT[:, :3, :3])
        o_W = np.broadcast_to(X_WT[:, None, :3, 3], d_W.shape)
        hit = scene.cast(o_W.reshape(-1, 3), d_W.reshape(-1, 3))
        t = hit["t_hit"].astype(float).reshape(E, self.n)
        nrm = hit["primitive_normals"].astype(float).reshape(E, self.n, 3)
        finite = np.isfinite(t)
        in_range = finite & (t >= self.near) & (t <= self.far)
        grazing_ok = np.abs((nrm * d_W).sum(axis=2)) >= self.cos_grazing
        on_part = finite & (hit["geometry_ids"].reshape(E, self.n) == scene.wp_id)
        return {"t": t, "dirs_W": d_W, "origins_W": X_WT[:, :3, 3], "on_part": on_part, "in_range": in_range,
                "grazing_ok": grazing_ok, "valid": in_range & grazing_ok}
