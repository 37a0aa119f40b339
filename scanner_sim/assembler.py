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

from scancell.cell import transforms as tf
from scancell.cell.raycast import CellScene
from scancell.scanner_sim.cell_state import SimCells
from scancell.scanner_sim.scanner import decode_profile
from scancell.service.planning import coverage as cov
from scancell.service.planning.scan_path import COVERAGE_RADIUS_M, ScanSpec
from scancell.service.contract import messages
from scancell.service.adapters.zenoh_service import undeclare


ACCURACY_SAMPLES = 200_000   # points drawn (seeded) for the accuracy figures


@dataclass
class Accumulator:
    points: list = field(default_factory=list)     # (k, 3) world
    profile_ids: list = field(default_factory=list)
    pass_ids: list = field(default_factory=list)
    task_id: str | None = None
    n_profiles: int = 0


def quality(cell, points: np.ndarray, pass_ids: np.ndarray, profile_ids: np.ndarray, spec=None,
            coverage_radius_m: float = COVERAGE_RADIUS_M) -> dict:
    """Scan quality over the task's region (``spec``: its ScanSpec; default the top faces).

    Coverage is the planner's measure (:mod:`service.coverage`): the area fraction of the region's
    samples with a measured point on the part within ``coverage_radius_m``. Accuracy is the distance
    of the points over the region to the mesh; spacing along a pass is between consecutive profile
    centres, across between neighbouring points of a profile.
    """
    import open3d as o3d

    scene = CellScene(cell)
    region = cov.sample_region(cell, spec or ScanSpec(), scene, np.random.default_rng(0))
    base = {"coverage_radius_m": coverage_radius_m, "region_area_m2": region.area_m2}
    if len(points) == 0 or region.n == 0:
        return {"points": int(len(points)), "coverage": 0.0, **base}
    rc = o3d.t.geometry.RaycastingScene()
    rc.add_triangles(scene.V.astype(np.float32), scene.T.astype(np.uint32))
    rng = np.random.default_rng(0)
    sub = np.sort(rng.choice(len(points), size=min(len(points), ACCURACY_SAMPLES), replace=False))
    dist = rc.compute_distance(o3d.core.Tensor(points[sub].astype(np.float32))).numpy().astype(float)
    # coverage from the cloud thinned to 0.5 mm voxels (the radius is 2 mm), kept on the part
    thin = np.asarray(o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points)).voxel_down_sample(5e-4).points)
    d_thin = rc.compute_distance(o3d.core.Tensor(thin.astype(np.float32))).numpy()
    covered = cov.covered_by(region, thin[d_thin < 0.01], coverage_radius_m)
    d_reg, _ = cKDTree(region.points).query(points[sub], distance_upper_bound=max(2.0 * region.spacing_m,
                                                                                   coverage_radius_m))
    near = (dist < 0.01) & np.isfinite(d_reg)
    along, across = [], []
    order = np.argsort(profile_ids, kind="stable")
    bounds = np.flatnonzero(np.diff(np.r_[-1, profile_ids[order], -2]))
    pass_of, centres = [], []
    for a, b in zip(bounds[:-1], bounds[1:]):
        idx = order[a:b]
        pass_of.append(pass_ids[idx[0]])
        centres.append(points[idx].mean(axis=0))
        if len(idx) > 1 and len(centres) % 20 == 1:
            across.append(np.median(np.linalg.norm(np.diff(points[idx], axis=0), axis=1)))
    pass_of, centres = np.array(pass_of), np.array(centres)
    for p in np.unique(pass_of):
        c = centres[pass_of == p]
        if len(c) > 1:
            along.append(np.median(np.linalg.norm(np.diff(c, axis=0), axis=1)))
    d = dist[near]
    return {"points": int(len(points)), "points_on_part_sampled": float((dist < 0.01).mean()),
            "coverage": float(covered.mean()), **base,
            "accuracy_rms_m": float(np.sqrt(np.mean(d ** 2))) if len(d) else None,
            "accuracy_p95_m": float(np.percentile(d, 95)) if len(d) else None,
            "accuracy_points": int(len(d)),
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
        self.cells = SimCells(cell)
        self.scan_of: dict[str, tuple] = {}          # trajectory id -> (cell, ScanSpec) of its task
        self.sub_t = session.declare_subscriber(f"{self.root}/robot/trajectory", self._on_trajectory)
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

    def _on_trajectory(self, sample) -> None:
        try:
            d = json.loads(sample.payload.to_bytes())
            scan = d.get("scan") or {}
            spec = ScanSpec.from_dict({"region": scan["region"]}) if isinstance(scan.get("region"), dict) else None
            entry = (self.cells.for_message(d), spec)
        except Exception:  # noqa: BLE001 - the robot refuses malformed trajectories; quality falls back
            return
        with self.lock:
            self.scan_of[str(d.get("trajectory_id"))] = entry
            while len(self.scan_of) > 64:
                self.scan_of.pop(next(iter(self.scan_of)))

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
        with self.lock:
            cell, spec = self.scan_of.get(trajectory_id, (self.cell, None))
        q = quality(cell, P, np.concatenate(a.pass_ids), np.concatenate(a.profile_ids), spec)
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
        undeclare(self.sub_p, self.sub_s, self.sub_t, self.token)
