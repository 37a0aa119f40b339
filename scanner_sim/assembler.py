"""Point-cloud assembly and scan quality.

Every profile is transformed into ``world`` by the pose it was exposed at and accumulated per
trajectory; when the robot reports the trajectory done the cloud is built with open3d (voxel
down-sampling, statistical outlier removal, normals), written as PLY, and published in the
foxglove.PointCloud layout with a scan-quality report computed against the workpiece mesh.
"""
from __future__ import annotations

import base64
import json
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from cell import transforms as tf
from scanner_sim.scanner import decode_profile
from service import messages
from service.zenoh_service import undeclare


@dataclass
class Accumulator:
    points: list = field(default_factory=list)     # (k, 3) world
    profile_ids: list = field(default_factory=list)
    pass_ids: list = field(default_factory=list)
    task_id: str | None = None
    n_profiles: int = 0


def quality(cell, points: np.ndarray, pass_ids: np.ndarray, profile_ids: np.ndarray, coverage_radius_m: float = 0.002,
            region_mask=None) -> dict:
    """Coverage of the targeted surface, accuracy against the mesh and point densities.

    Targeted surface: the scan region of ``service.scan_path`` (default spec). Coverage is the area
    fraction of its triangles with a measured point within ``coverage_radius_m`` of the centroid...
    measured on the triangle (the distance from its centroid, plus its circumradius).
    """
    import open3d as o3d

    from service.scan_path import ScanSpec, _region, _Scene

    scene = _Scene(cell)
    cen, area, _, _ = _region(cell, ScanSpec(), scene)
    V = cell.workpiece.transformed(cell.X_WP)
    rc = o3d.t.geometry.RaycastingScene()
    rc.add_triangles(V.astype(np.float32), np.asarray(cell.workpiece.triangles, np.uint32))
    if len(points) == 0:
        return {"points": 0, "coverage": 0.0, "coverage_radius_m": coverage_radius_m}
    dist = rc.compute_distance(o3d.core.Tensor(points.astype(np.float32))).numpy().astype(float)
    on_part = dist < 0.01
    tree = cKDTree(points[on_part]) if on_part.any() else None
    d_cov = tree.query(cen)[0] if tree is not None else np.full(len(cen), np.inf)
    covered = d_cov <= coverage_radius_m
    # densities: along a pass (between consecutive profiles) and across (within a profile)
    along, across = [], []
    for p in np.unique(pass_ids):
        sel = pass_ids == p
        prof = profile_ids[sel]
        P = points[sel]
        centres = np.array([P[prof == k].mean(axis=0) for k in np.unique(prof)])
        if len(centres) > 1:
            along.append(np.median(np.linalg.norm(np.diff(centres, axis=0), axis=1)))
        for k in np.unique(prof)[:: max(1, len(np.unique(prof)) // 20)]:
            Q = P[prof == k]
            if len(Q) > 1:
                across.append(np.median(np.linalg.norm(np.diff(Q, axis=0), axis=1)))
    d = dist[on_part]
    return {"points": int(len(points)), "points_on_part": int(on_part.sum()),
            "coverage": float(area[covered].sum() / area.sum()), "coverage_radius_m": coverage_radius_m,
            "region_area_m2": float(area.sum()),
            "accuracy_rms_m": float(np.sqrt(np.mean(d ** 2))) if len(d) else None,
            "accuracy_p95_m": float(np.percentile(d, 95)) if len(d) else None,
            "spacing_along_pass_m": float(np.median(along)) if along else None,
            "spacing_across_pass_m": float(np.median(across)) if across else None}


def build_cloud(points: np.ndarray, voxel_m: float = 0.0005):
    """open3d cloud: voxel down-sampled, statistical outliers removed, normals estimated."""
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    if voxel_m > 0:
        pc = pc.voxel_down_sample(voxel_m)
    if len(pc.points) > 30:
        pc, _ = pc.remove_statistical_outlier(nb_neighbors=20, std_ratio=3.0)
        pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=0.005, max_nn=30))
    return pc


def foxglove_cloud(points: np.ndarray, stamp_ns: int, task_id, trajectory_id, quality_doc: dict) -> dict:
    return {"timestamp": {"sec": stamp_ns // 1_000_000_000, "nsec": stamp_ns % 1_000_000_000}, "frame_id": "world",
            "pose": {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}},
            "point_stride": 12,
            "fields": [{"name": n, "offset": 4 * i, "type": 7} for i, n in enumerate("xyz")],
            "data": base64.b64encode(np.ascontiguousarray(points, dtype="<f4").tobytes()).decode(),
            "task_id": task_id, "trajectory_id": trajectory_id, "quality": quality_doc}


class Assembler:
    def __init__(self, cell, session, out_dir: Path, log=lambda m: None):
        self.cell, self.session, self.log = cell, session, log
        self.out = Path(out_dir)
        self.out.mkdir(parents=True, exist_ok=True)
        self.root = f"scancell/{cell.cell_id}"
        self.acc: dict[str, Accumulator] = {}
        self.lock = threading.Lock()
        self.last_profile = time.monotonic()
        self.results: dict[str, dict] = {}
        self.done = threading.Condition(self.lock)
        self.sub_p = session.declare_subscriber(f"{self.root}/scanner/profile", self._on_profile)
        self.sub_s = session.declare_subscriber(f"{self.root}/robot/status", self._on_status)
        self.token = session.liveliness().declare_token(f"{self.root}/alive/assembler")

    def _on_profile(self, sample) -> None:
        try:
            d = json.loads(sample.payload.to_bytes())
            pts, valid = decode_profile(d)
            X = tf.from_pose(d["X_WT"])
        except (ValueError, KeyError, TypeError):
            return
        W = pts[valid] @ X[:3, :3].T + X[:3, 3]
        with self.lock:
            self.last_profile = time.monotonic()
            a = self.acc.setdefault(d["trajectory_id"], Accumulator(task_id=d.get("task_id")))
            a.points.append(W)
            a.profile_ids.append(np.full(len(W), a.n_profiles))
            a.pass_ids.append(np.full(len(W), d.get("pass_index", 0)))
            a.n_profiles += 1

    def _on_status(self, sample) -> None:
        try:
            d = json.loads(sample.payload.to_bytes())
        except ValueError:
            return
        if d.get("state") == "done" and d.get("trajectory_id"):
            threading.Thread(target=self.finish, args=(d["trajectory_id"],), daemon=True).start()

    def finish(self, trajectory_id: str, quiet_s: float = 0.5, max_wait_s: float = 60.0) -> dict | None:
        t_end = time.monotonic() + max_wait_s
        while time.monotonic() < t_end:          # profiles still in flight: wait until they stop coming
            with self.lock:
                idle = time.monotonic() - self.last_profile
            if idle >= quiet_s:
                break
            time.sleep(0.05)
        with self.lock:
            a = self.acc.pop(trajectory_id, None)
        if a is None or not a.points:
            return None
        t0 = time.perf_counter()
        P = np.vstack(a.points)
        q = quality(self.cell, P, np.concatenate(a.pass_ids), np.concatenate(a.profile_ids))
        q["profiles"] = a.n_profiles
        pc = build_cloud(P)
        import open3d as o3d

        name = a.task_id or trajectory_id
        ply = self.out / f"{name}.ply"
        o3d.io.write_point_cloud(str(ply), pc)
        q["cloud_points"] = int(len(pc.points))
        q["ply"] = str(ply)
        q["assembly_s"] = time.perf_counter() - t0
        (self.out / f"{name}.quality.json").write_text(json.dumps(q, indent=1))
        msg = foxglove_cloud(np.asarray(pc.points), time.time_ns(), a.task_id, trajectory_id, q)
        self.session.put(f"{self.root}/scanner/cloud/{name}", messages.dumps(messages.checked(msg, "point_cloud")))
        self.log(f"cloud {name}: {q['cloud_points']} points, coverage {q['coverage']:.1%}, "
                 f"rms {q.get('accuracy_rms_m') or 0:.2e} m")
        with self.done:
            self.results[trajectory_id] = q
            self.done.notify_all()
        return q

    def wait(self, trajectory_id: str, timeout: float) -> dict | None:
        with self.done:
            self.done.wait_for(lambda: trajectory_id in self.results, timeout)
            return self.results.get(trajectory_id)

    def close(self) -> None:
        undeclare(self.sub_p, self.sub_s, self.token)
