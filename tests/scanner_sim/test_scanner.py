"""The laser model against known geometry, and the whole chain (planner -> robot -> scanner ->
assembler) on loopback Zenoh."""
import json
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from scancell.cell import model as cell_model
from scancell.cell import transforms as tf
from scancell.cell.config import load_cell
from scancell.scanner_sim.assembler import Assembler
from scancell.scanner_sim.robot import RobotSimulator
from scancell.scanner_sim.scanner import LaserModel, ScannerSimulator, decode_profile, encode_profile
from scancell.schemas.messages import LaserProfile
from scancell.schemas.task import validate_message
from scancell.schemas.transport.client import PlannerClient
from scancell.schemas.transport.session import wait_alive, wait_subscribed, zenoh_config
from scancell.service.adapters.zenoh_service import PlannerService
from tests.helpers import eventually, free_port

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


@pytest.fixture(scope="module")
def plate_cell():
    doc = dict(load_cell().raw)
    doc["workpiece"] = {"source": "builtin:plate", "X_WP": {"position": [0.5, 0.3, 0.0], "quaternion": [0, 0, 0, 1]}}
    doc["fixtures"] = []
    return cell_model.from_document(doc)


def test_flat_plate_points_lie_on_the_plate_within_the_noise(plate_cell):
    laser = LaserModel(plate_cell)
    sc = plate_cell.config.scanner
    rng = np.random.default_rng(1)
    top = 0.02
    for h in (0.12, 0.2, 0.28):
        X_WT = tf.make(np.diag([1.0, -1.0, -1.0]), [0.5, 0.3, top + h])
        pts, valid = laser.profile(X_WT, rng)
        assert valid.mean() > 0.95
        W = pts[valid] @ X_WT[:3, :3].T + X_WT[:3, 3]
        z = W[:, 2] - top
        r = np.linalg.norm(pts[valid], axis=1)
        sigma = laser.sigma(r)
        assert np.all(np.abs(z) < 5 * sigma)                   # every point within 5 sigma
        assert abs(z.mean()) < 3 * sigma.mean() / np.sqrt(len(z))   # no offset beyond the noise
        assert np.std(z) == pytest.approx(np.sqrt(np.mean((sigma * np.abs(pts[valid][:, 2]) / r) ** 2)), rel=0.25)
        # the line is as wide as the fan at that distance
        width = W[:, 0].max() - W[:, 0].min()
        assert width == pytest.approx(2 * h * np.tan(np.radians(sc.fan_angle_deg) / 2), rel=0.02)


def test_out_of_range_and_grazing_returns_are_dropped(plate_cell):
    laser = LaserModel(plate_cell)
    rng = np.random.default_rng(2)
    far = tf.make(np.diag([1.0, -1.0, -1.0]), [0.5, 0.3, 0.02 + 0.5])     # beyond the range
    assert not laser.profile(far, rng)[1].any()
    R = tf.rpy_matrix(np.array([np.pi - np.radians(80), 0.0, 0.0]))      # 80 deg incidence
    grazing = tf.make(R, [0.5, 0.3 - 0.15, 0.05])
    assert laser.profile(grazing, rng)[1].mean() < 0.05


def test_profile_encoding_round_trip():
    pts = np.random.default_rng(0).normal(size=(640, 3))
    valid = np.random.default_rng(1).random(640) > 0.2
    p, v = encode_profile(pts, valid)
    back, bv = decode_profile(LaserProfile(0, None, 640, p, v, {}))
    assert np.allclose(back, pts, atol=1e-6) and np.array_equal(bv, valid)




def run_chain(cell, task, out_dir):
    ep = f"tcp/127.0.0.1:{free_port()}"
    sessions = [zenoh.open(zenoh_config(listen=[ep]))] + [zenoh.open(zenoh_config(connect=[ep])) for _ in range(4)]
    svc = PlannerService(cell, sessions[0])
    robot = RobotSimulator(cell, sessions[1], speed=25.0, max_state_hz=200.0)   # one state in 32 ticks
    scanner = ScannerSimulator(cell, sessions[2], seed=3)
    asm = Assembler(cell, sessions[3], out_dir)
    profiles, clouds = [], []
    sessions[4].declare_subscriber("scancell/cell1/scanner/profile",
                                   lambda s: profiles.append(len(s.payload.to_bytes())))
    sessions[4].declare_subscriber("scancell/cell1/scanner/cloud/**",
                                   lambda s: clouds.append(json.loads(s.payload.to_bytes())))
    wait_alive(sessions[4], "cell1", {"planner", "robot", "scanner", "assembler"}, 60)
    eventually(lambda: svc.arm.latest is not None, 60, "the arm's joint state at the planner")
    wait_subscribed(sessions[3], "scancell/cell1/scanner/cloud/any")
    try:
        t0 = time.time()
        ok, result = PlannerClient(sessions[4]).plan(json.dumps(task).encode(), 600)
        assert ok, result
        eventually(lambda: clouds, 600, "the point cloud")
        return result, clouds[0], scanner, time.time() - t0
    finally:
        for x in (asm, scanner, robot):
            x.close()
        svc.close(2)
        for s in sessions:
            s.close()


@pytest.fixture(scope="module")
def example_scan(cell, tmp_path_factory):
    task = json.loads((EXAMPLES / "scan_door_panel.json").read_text())
    task["optimizer"] = {"population": 16, "generations": 10, "seed": 4}
    return run_chain(cell, task, tmp_path_factory.mktemp("clouds"))


@pytest.mark.slow
def test_example_scan_cloud_and_quality(cell, example_scan):
    result, cloud, scanner, _ = example_scan
    validate_message(cloud, "point_cloud")
    # the front trades the drives' energy (the scan default), tens of per cent, not eq. 13's 1 %
    E = [c["energy_j"] for c in result["candidates"]]
    assert result["energy_model"] == "motor" and (max(E) - min(E)) / min(E) > 0.1, E
    q = cloud["quality"]
    # what the planner promised is what the simulated scan of the executed trajectory measures
    assert q["coverage"] >= 0.75 and abs(q["coverage"] - result["scan"]["coverage"]) <= 0.02
    sc = cell.config.scanner
    assert q["accuracy_p95_m"] < 3 * sc.sigma_at_far_m
    assert q["spacing_along_pass_m"] <= 0.001 * 1.05          # the scan-speed constraint at work
    assert Path(q["ply"]).stat().st_size > 10000
    import open3d as o3d

    pc = o3d.io.read_point_cloud(q["ply"])
    P = np.asarray(pc.points)
    assert len(P) > 10000 and pc.has_normals()
    # no systematic offset: the signed distance to the part averages to zero within the noise
    V = cell.workpiece.transformed(cell.X_WP)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh(o3d.core.Tensor(V.astype(np.float32)),
                                                     o3d.core.Tensor(np.asarray(cell.workpiece.triangles, np.int32))))
    d = scene.compute_signed_distance(o3d.core.Tensor(P.astype(np.float32))).numpy()
    near = np.abs(d) < 0.005
    assert near.mean() > 0.95
    assert abs(np.median(d[near])) < sc.sigma_at_far_m


@pytest.mark.slow
def test_sparse_scan_reports_lower_coverage(cell, example_scan, tmp_path):
    task = json.loads((EXAMPLES / "scan_door_panel.json").read_text())
    task["task_id"] = "sparse"
    task["waypoints"]["scan"].update(line_width_m=0.5, overlap=0.0, coverage=0.0)
    task["optimizer"] = {"population": 12, "generations": 6, "seed": 4}
    _, cloud, _, _ = run_chain(cell, task, tmp_path)
    assert cloud["quality"]["coverage"] < example_scan[1]["quality"]["coverage"] - 0.2
