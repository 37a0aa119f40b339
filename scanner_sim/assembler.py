"""Point-cloud assembly and scan quality.

Every profile is transformed into ``world`` by the pose it was exposed at and accumulated per
trajectory; when the robot reports the trajectory done the cloud is built with open3d (voxel
down-sampling, statistical outlier removal, normals), written as PLY, and published in the
foxglove.PointCloud layout with a scan-quality report computed against the workpiece mesh.
"""
from __future__ import annotations

import base64
import hashlib
import json
import re
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import zenoh
from scipy.spatial import cKDTree

from scancell.cell import transforms as tf
from scancell.cell.geometry import coverage as cov
from scancell.cell.geometry.coverage import COVERAGE_RADIUS_M
from scancell.cell.geometry.inspection import on_fixtures
from scancell.cell.placements import PlannedCells
from scancell.cell.raycast import CellScene, tensor
from scancell.scanner_sim.scanner import decode_profile
from scancell.schemas.errors import PlanError
from scancell.schemas.keys import CellKeys, Component
from scancell.schemas.messages import JointTrajectory, LaserProfile, PointCloud, RobotState, RobotStatus, ScanQuality
from scancell.schemas.signing import Role, TrustStore
from scancell.schemas.task import ScanSpec
from scancell.schemas.transport.session import encoding_for, undeclare

if TYPE_CHECKING:
    from scancell.cell.model import CellModel


ACCURACY_SAMPLES = 200_000   # points drawn (seeded) for the accuracy figures
TABLE_CROP_M = 0.001         # points this close above the table top are the table's, not the part's


MAX_SCANS = 8                 # trajectories accumulated at once (the oldest is dropped beyond)
MAX_POINTS = 20_000_000       # points kept per trajectory (about 0.5 GB); further profiles are counted, not kept


@dataclass
class Accumulator:
    points: list = field(default_factory=list)     # (k, 3) world
    profile_ids: list = field(default_factory=list)
    pass_ids: list = field(default_factory=list)
    origins: list = field(default_factory=list)    # (3,) world: where the scanner was for each profile
    task_id: str | None = None
    n_profiles: int = 0
    n_points: int = 0
    dropped_profiles: int = 0                      # beyond MAX_POINTS
    last_profile: float = 0.0                      # time.monotonic() of its latest profile


def quality(cell: CellModel, points: np.ndarray, pass_ids: np.ndarray, profile_ids: np.ndarray, spec=None,
            coverage_radius_m: float = COVERAGE_RADIUS_M, region: cov.Region | None = None) -> dict:
    """Scan quality over the task's region (``spec``: its ScanSpec; default the top faces).

    Coverage is the planner's measure (:mod:`service.coverage`): the area fraction of the region's
    samples with a measured point on the part within ``coverage_radius_m``. Accuracy is the distance
    of the points over the region to the mesh; spacing along a pass is between consecutive profile
    centres, across between neighbouring points of a profile. Points within ``TABLE_CROP_M`` of the
    table top are cropped first, as a cell's software removes the table plane: next to a wall's foot
    they would pass for the part. ``groups`` gives coverage and accuracy per face group.
    """
    import open3d as o3d

    scene = CellScene(cell)
    region = region or task_region(cell, spec, scene)
    base = {"coverage_radius_m": coverage_radius_m, "region_area_m2": region.area_m2}
    above = points[:, 2] > cell.config.table_top_z + TABLE_CROP_M
    points, pass_ids, profile_ids = points[above], pass_ids[above], profile_ids[above]
    if len(points) == 0 or region.n == 0:
        return {"points": int(len(points)), "coverage": 0.0, **base}
    rc = o3d.t.geometry.RaycastingScene()
    rc.add_triangles(tensor(o3d, scene.V, np.float32), tensor(o3d, scene.T, np.uint32))
    rng = np.random.default_rng(0)
    sub = np.sort(rng.choice(len(points), size=min(len(points), ACCURACY_SAMPLES), replace=False))
    dist = rc.compute_distance(tensor(o3d, points[sub], np.float32)).numpy().astype(float)
    # coverage from the cloud thinned to 0.5 mm voxels (the radius is 2 mm), kept on the part
    thin = np.asarray(o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points)).voxel_down_sample(5e-4).points)
    d_thin = rc.compute_distance(tensor(o3d, thin, np.float32)).numpy()
    on_part = thin[d_thin < 0.01]
    covered = cov.covered_by(region, on_part, coverage_radius_m)
    # a face group whose coverage the region's samples leave uncertain beyond +-0.5 point is measured
    # on a denser sampling of it
    dense = cov.densified(cell, spec or ScanSpec(), scene, region, covered, np.random.default_rng(1))
    if dense is not None:
        region = dense
        covered = cov.covered_by(region, on_part, coverage_radius_m)
        base["region_area_m2"] = region.area_m2
    d_reg, i_reg = cKDTree(region.points).query(points[sub], distance_upper_bound=max(2.0 * region.spacing_m,
                                                                                       coverage_radius_m))
    near = (dist < 0.01) & np.isfinite(d_reg)
    groups = {}
    for g, fg in enumerate(region.groups):
        m = region.of_group(g)
        dg = dist[near][region.group[i_reg[near]] == g]
        groups[fg.name] = {"area_m2": float(region.weights[m].sum()), "coverage": float(covered[m].mean()),
                           "coverage_se": cov.coverage_error(region, covered, m),
                           "accuracy_rms_m": float(np.sqrt(np.mean(dg ** 2))) if len(dg) else None,
                           "accuracy_p95_m": float(np.percentile(dg, 95)) if len(dg) else None,
                           "accuracy_points": int(len(dg))}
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
    pass_arr, centre_arr = np.array(pass_of), np.array(centres)
    for p in np.unique(pass_arr):
        c = centre_arr[pass_arr == p]
        if len(c) > 1:
            along.append(np.median(np.linalg.norm(np.diff(c, axis=0), axis=1)))
    d = dist[near]
    return {"points": int(len(points)), "points_on_part_sampled": float((dist < 0.01).mean()),
            "coverage": cov.share(region, covered), "coverage_se": cov.coverage_error(region, covered), **base,
            "accuracy_rms_m": float(np.sqrt(np.mean(d ** 2))) if len(d) else None,
            "accuracy_p95_m": float(np.percentile(d, 95)) if len(d) else None,
            "accuracy_points": int(len(d)),
            "spacing_along_pass_m": float(np.median(along)) if along else None,
            "spacing_across_pass_m": float(np.median(across)) if across else None,
            "points_cropped_at_table": int((~above).sum()), "groups": groups}


def task_region(cell: CellModel, spec, scene: CellScene | None = None) -> cov.Region:
    """The task's region as the planner sampled it (its ScanSpec; default the top faces)."""
    return cov.sample_region(cell, spec or ScanSpec(), scene or CellScene(cell), np.random.default_rng(0))


def _hole_doc(h) -> dict:
    """A hole check as JSON; its measured figures only where it was measured."""
    doc = {"name": h.name, "face_group": h.face_group, "status": h.status,
           "center_W": [float(v) for v in h.center_W], "diameter_m": h.diameter_m}
    if h.measured_center_W is not None:
        doc.update(measured_center_W=[float(v) for v in h.measured_center_W],
                   measured_diameter_m=h.measured_diameter_m, position_error_m=h.position_error_m)
    return doc


def inspection_doc(r) -> dict:
    """The inspection (cell.geometry.inspection.Inspection) as plain JSON for the quality report."""
    def num(v):
        return None if v is None or not np.isfinite(v) else float(v)

    reg = r.registration
    c = r.points_W.mean(axis=0) if len(r.points_W) else np.zeros(3)       # the part's middle, registered
    X_CN = np.linalg.inv(reg.X_NC)
    offset = float(np.linalg.norm(X_CN[:3, :3] @ c + X_CN[:3, 3] - c))      # how far the part lay off there
    turn = float(np.degrees(np.arccos(np.clip((np.trace(reg.X_NC[:3, :3]) - 1.0) / 2.0, -1.0, 1.0))))
    return {"verdict": r.verdict, "inspected": float(r.inspected), "findings": list(r.findings),
            "registration": {"fitness": reg.fitness, "rmse_m": num(reg.rmse_m), "coarse": reg.coarse, "ok": reg.ok,
                             "held": reg.held,
                             "X_NC": np.round(reg.X_NC, 9).tolist(), "offset_m": offset, "rotation_deg": turn,
                             **({} if reg.majority is None else {"majority": reg.majority})},
            "groups": [{"name": g.name, "verdict": g.verdict, "tolerance_m": g.tolerance_m, "points": g.points,
                        "mean_m": num(g.mean_m), "std_m": num(g.std_m), "min_m": num(g.min_m),
                        "max_m": num(g.max_m), "p05_m": num(g.p05_m), "p95_m": num(g.p95_m),
                        "out_of_tolerance": g.out_of_tolerance, "inspected": g.inspected,
                        "not_inspected_m2": g.not_inspected_m2, "defects": g.defects} for g in r.groups],
            "defects": [{"kind": d.kind, "center_W": [float(v) for v in d.center_W],
                         "extent_m": [float(v) for v in d.extent_m], "area_m2": d.area_m2,
                         "peak_deviation_m": d.peak_deviation_m, "face_group": d.face_group, "points": d.points}
                        for d in r.defects],
            "holes": [_hole_doc(h) for h in r.holes],
            "not_inspected": list(r.not_inspected[:20])}


def build_cloud(points: np.ndarray, voxel_m: float = 0.0005, viewpoints: np.ndarray | None = None):
    """open3d cloud: voxel down-sampled, statistical outliers removed, normals estimated. With
    ``viewpoints`` (M, 3), where the scanner stood for each point, every normal is turned towards
    the scanner that saw it, so on a part scanned from all sides the normals point out of it."""
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    if viewpoints is not None:
        look = viewpoints - points
        pc.normals = o3d.utility.Vector3dVector(look / np.maximum(np.linalg.norm(look, axis=1, keepdims=True), 1e-12))
    if voxel_m > 0:
        pc = pc.voxel_down_sample(voxel_m)             # averages the view directions per voxel
    if len(pc.points) > 30:
        pc, _ = pc.remove_statistical_outlier(nb_neighbors=20, std_ratio=3.0)
        pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=0.005, max_nn=30))   # kept on the view side
    return pc


def foxglove_cloud(points: np.ndarray, stamp_ns: int, task_id, trajectory_id, quality_doc: dict,
                   deviation_m: np.ndarray | None = None) -> PointCloud:
    """The cloud in the foxglove.PointCloud layout: FLOAT32 x, y, z and, with ``deviation_m`` (N,),
    each point's signed deviation from the nominal part in m (NaN where it was not inspected), so a
    viewer can colour the cloud by it."""
    names = "xyz" if deviation_m is None else ("x", "y", "z", "deviation")
    cols = [np.asarray(points, float)] + ([] if deviation_m is None else [np.asarray(deviation_m, float)[:, None]])
    rows = np.ascontiguousarray(np.hstack(cols), dtype="<f4")
    return PointCloud({"sec": stamp_ns // 1_000_000_000, "nsec": stamp_ns % 1_000_000_000}, "world",
                      {"position": {"x": 0.0, "y": 0.0, "z": 0.0},
                       "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}, 4 * len(names),
                      [{"name": n, "offset": 4 * i, "type": 7} for i, n in enumerate(names)],
                      base64.b64encode(rows.tobytes()).decode(), task_id, trajectory_id, quality_doc)


def safe_stem(identifier: str) -> str:
    """A file name and key chunk for an id from the wire: letters, digits, '-' and '_' kept, anything
    else '_', at most 64 characters, and 8 hex digits of its hash appended when anything was changed
    (so no id reaches the file system as a path, and two ids never share a file)."""
    ident = str(identifier)
    stem = re.sub(r"[^A-Za-z0-9_-]", "_", ident)[:64] or "_"
    if stem != ident:
        stem += "-" + hashlib.sha256(ident.encode()).hexdigest()[:8]
    return stem


class Assembler:
    def __init__(self, cell: CellModel, session, out_dir: Path, log=lambda m: None):
        self.cell, self.session, self.log = cell, session, log
        self.out = Path(out_dir)
        self.out.mkdir(parents=True, exist_ok=True)
        self.k = k = CellKeys(cell.cell_id)
        self.acc: dict[str, Accumulator] = {}
        self.lock = threading.Lock()
        self.results: dict[str, dict] = {}
        self.done = threading.Condition(self.lock)
        self.sub_p = session.declare_subscriber(k.profile, self._on_profile)
        self.sub_s = session.declare_subscriber(k.robot_status, self._on_status)
        self.cells = PlannedCells(cell)
        self.trust = TrustStore.of(cell.config.trust)
        self.scan_of: dict[str, tuple] = {}          # trajectory id -> (cell, ScanSpec) of its task
        self.expected: dict[str, int] = {}           # trajectory id -> profiles its scan windows give
        self.sub_t = session.declare_subscriber(k.trajectory, self._on_trajectory)
        self.token = session.liveliness().declare_token(k.alive(Component.ASSEMBLER))

    def _on_profile(self, sample) -> None:
        try:
            msg = LaserProfile.from_wire(sample.payload.to_bytes(), check=False)
            pts, valid = decode_profile(msg)
            X = tf.from_pose(msg.X_WT)
        except (PlanError, ValueError, KeyError, TypeError):
            return
        W = pts[valid] @ X[:3, :3].T + X[:3, 3]
        with self.lock:
            key = str(msg.trajectory_id)
            a = self.acc.get(key)
            if a is None:
                while len(self.acc) >= MAX_SCANS:
                    old = next(iter(self.acc))
                    self.log(f"assembler: dropping the unfinished scan {old!r} (more than {MAX_SCANS} at once)")
                    self.acc.pop(old)
                a = self.acc[key] = Accumulator(task_id=msg.task_id)
            if a.n_points + len(W) > MAX_POINTS:
                a.dropped_profiles += 1
                return
            a.points.append(W)
            a.profile_ids.append(np.full(len(W), a.n_profiles))
            a.origins.append(X[:3, 3].copy())
            a.pass_ids.append(np.full(len(W), msg.pass_index or 0))
            a.n_profiles += 1
            a.n_points += len(W)
            a.last_profile = time.monotonic()

    def _on_trajectory(self, sample) -> None:
        try:
            msg, check = JointTrajectory.from_wire_signed(sample.payload.to_bytes(), self.trust, Role.PLANNER)
            if self.trust.enabled and not check.ok:
                return                        # not the planner's: the robot refuses it too
            region = msg.scan.region if msg.scan is not None else None
            spec = ScanSpec.from_dict({"region": region}) if isinstance(region, dict) else None
            inspection = msg.scan.inspection if msg.scan is not None and isinstance(msg.scan.inspection, dict) \
                else None
            entry = (self.cells.for_message(msg), spec, inspection)
            period = 1.0 / self.cell.config.scanner.profile_rate_hz
            expected = sum(int(np.floor((b - a) / period + 1e-9)) + 1 for a, b in msg.scan_windows_s or [])
        except Exception:  # noqa: BLE001 - the robot refuses malformed trajectories; quality falls back
            return
        with self.lock:
            self.scan_of[msg.trajectory_id] = entry
            self.expected[msg.trajectory_id] = expected
            while len(self.expected) > 64:
                self.expected.pop(next(iter(self.expected)))
            while len(self.scan_of) > 64:
                self.scan_of.pop(next(iter(self.scan_of)))

    def _on_status(self, sample) -> None:
        try:
            st = RobotStatus.from_wire(sample.payload.to_bytes())
        except PlanError:
            return
        if st.state is RobotState.DONE and st.trajectory_id:
            threading.Thread(target=self._finish_logged, args=(st.trajectory_id,), daemon=True).start()

    def _finish_logged(self, trajectory_id: str) -> None:
        try:
            self.finish(trajectory_id)
        except Exception as exc:  # noqa: BLE001 - a failed assembly is said, and the next scan still runs
            self.log(f"assembler: the cloud of {trajectory_id} failed: {exc!r}")

    def finish(self, trajectory_id: str, quiet_s: float = 0.5, max_wait_s: float = 180.0,
               stall_s: float = 20.0) -> dict | None:
        """Assemble once the trajectory's profiles are in: as many as its scan windows give, or none
        of them for ``stall_s`` (``quiet_s`` when the count is unknown), at most ``max_wait_s``.
        Profiles are sent without loss (congestion control BLOCK), so a scanner that lags (a loaded
        host casts slower than the simulated clock, its first cast builds the scene) is waited for;
        the stall counts from this trajectory's latest profile; none yet of a trajectory that has
        scan windows is waited for up to ``max_wait_s``. The report says how many were expected."""
        t_start = time.monotonic()
        t_end = t_start + max_wait_s
        while time.monotonic() < t_end:          # profiles still in flight: wait until they are all in
            with self.lock:
                expected = self.expected.get(trajectory_id)
                a = self.acc.get(trajectory_id)
                got = 0 if a is None else a.n_profiles
                idle = time.monotonic() - (t_start if a is None else max(a.last_profile, t_start))
            if expected is not None and got >= expected:
                break
            if a is None and expected:
                pass                             # the scanner has not begun (it builds its scene): wait on
            elif idle >= (quiet_s if expected is None else stall_s):
                break
            time.sleep(0.05)
        with self.lock:
            a = self.acc.pop(trajectory_id, None)
        if a is None or not a.points:
            self.log(f"assembler: no profiles of {trajectory_id} (expected {expected}): no cloud")
            return None
        if expected is not None and a.n_profiles < expected:
            self.log(f"assembler: {trajectory_id}: {a.n_profiles} of {expected} profiles in after "
                     f"{max_wait_s - max(0.0, t_end - time.monotonic()):.0f} s; assembling what came")
        t0 = time.perf_counter()
        P = np.vstack(a.points)
        with self.lock:
            cell, spec, inspection = self.scan_of.get(trajectory_id, (self.cell, None, None))
        table = P[:, 2] <= cell.config.table_top_z + TABLE_CROP_M    # the table plane and the cell's own
        fixture = on_fixtures(cell, P) & ~table                     # fixtures are not the part: cropped
        keep = ~table & ~fixture
        P, pass_ids, prof = P[keep], np.concatenate(a.pass_ids)[keep], np.concatenate(a.profile_ids)[keep]
        stage_ms: dict = {}
        since = [t0]

        def lap(name: str) -> None:
            now = time.perf_counter()
            stage_ms[name] = (now - since[0]) * 1e3
            since[0] = now

        region = task_region(cell, spec)                    # once, for the quality and the inspection
        lap("region")
        q = quality(cell, P, pass_ids, prof, spec, region=region)
        lap("quality")
        q["points_cropped_at_table"], q["points_cropped_at_fixtures"] = int(table.sum()), int(fixture.sum())
        q["profiles"] = a.n_profiles
        q["profiles_dropped"] = a.dropped_profiles
        with self.lock:
            expected = self.expected.get(trajectory_id)
        if expected is not None:
            q["profiles_expected"] = expected
        pc = build_cloud(P, viewpoints=np.asarray(a.origins)[prof])
        lap("cloud")
        import open3d as o3d

        name = safe_stem(a.task_id or trajectory_id)
        ply = self.out / f"{name}.ply"
        o3d.io.write_point_cloud(ply, pc)
        q["cloud_points"] = int(len(pc.points))
        q["ply"] = str(ply)
        cloud_W = np.asarray(pc.points)
        lap("ply")
        deviation = None
        try:
            q["inspection"], deviation = self._inspect(cell, region, inspection, cloud_W, name)
        except Exception as exc:  # noqa: BLE001 - the cloud and its quality still go out; the finding says why
            q["inspection"] = {"verdict": "undetermined", "findings": [f"the inspection failed: {exc!r}"]}
        lap("inspection")
        q["assembly_s"] = time.perf_counter() - t0
        q["assembly_ms"] = stage_ms
        (self.out / f"{name}.quality.json").write_text(json.dumps(q, indent=1))
        msg = foxglove_cloud(cloud_W, time.time_ns(), a.task_id, trajectory_id, q, deviation)
        self.session.put(self.k.cloud(name), msg.to_wire(), congestion_control=zenoh.CongestionControl.BLOCK,
                         encoding=encoding_for(self.k.cloud(name)))
        report = ScanQuality(time.time_ns(), trajectory_id, q, a.task_id, self.k.cloud(name))
        self.session.put(self.k.quality(name), report.to_wire(), congestion_control=zenoh.CongestionControl.BLOCK,
                         encoding=encoding_for(self.k.quality(name)))
        self.log(f"cloud {name}: {q['cloud_points']} points, coverage {q['coverage']:.1%}, "
                 f"rms {q.get('accuracy_rms_m') or 0:.2e} m")
        with self.done:
            self.results[trajectory_id] = q
            self.done.notify_all()
        return q

    def _inspect(self, cell: CellModel, region: cov.Region, inspection: dict | None, points_W: np.ndarray,
                 name: str) -> tuple[dict, np.ndarray]:
        """The verdict on the part (cell.geometry.inspection) over the task's region, and each point's
        deviation (N,) m (NaN where not inspected); writes the cloud coloured by deviation
        (``<name>.deviation.ply``, ``inspection.deviation_colours``) and the deviations
        (``.deviation.npy``: x, y, z, deviation per registered point, m)."""
        import open3d as o3d

        from scancell.cell.geometry import inspection as ins

        ispec = ins.InspectionSpec.from_dict(inspection)        # the task's tolerances, or 0.3 mm
        r = ins.inspect(cell, points_W, region, ispec)
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(r.points_W))
        pc.colors = o3d.utility.Vector3dVector(ins.deviation_colours(r.deviation_m, ispec.tolerance_m))
        o3d.io.write_point_cloud(self.out / f"{name}.deviation.ply", pc)
        np.save(self.out / f"{name}.deviation.npy", np.column_stack([r.points_W, r.deviation_m]).astype(np.float32))
        per_point = np.full(len(points_W), np.nan)
        if r.source_index is not None:
            per_point[r.source_index] = r.deviation_m
        return {**inspection_doc(r), "tolerance_m": ispec.tolerance_m}, per_point

    def wait(self, trajectory_id: str, timeout: float) -> dict | None:
        with self.done:
            self.done.wait_for(lambda: trajectory_id in self.results, timeout)
            return self.results.get(trajectory_id)

    def close(self) -> None:
        undeclare(self.sub_p, self.sub_s, self.sub_t, self.token)
