"""The cell in Foxglove's own well-known messages (``foxglove-sdk``): what a viewer draws.

From the contract's messages and the cell model it builds ``foxglove.FrameTransforms`` (every link
frame from a joint state, so the URDF moves), ``foxglove.SceneUpdate`` (the workpiece mesh, the
table and the fixtures; the planned tcp path and scan passes of a trajectory as lines) and
``foxglove.PointCloud`` (the assembled cloud, and the same cloud coloured by its deviation from the
nominal part). The recorder writes them into MCAP with the SDK's
schemas, and ``scancell foxglove`` streams them live. No transport here.
"""
from __future__ import annotations

import base64
import json
import threading
from typing import TYPE_CHECKING

import foxglove.messages as fm
import numpy as np

from scancell.cell import transforms as tf
from scancell.cell.kinematics import fk_batch, link_transforms
from scancell.schemas.messages import JointTrajectory, LaserProfile, PointCloud

if TYPE_CHECKING:
    from scancell.cell.model import CellModel


# derived channels (relative to scancell/{cell}/), each with its Foxglove message type
TF, SCENE, PATH, CLOUD = "foxglove/tf", "foxglove/scene", "foxglove/path", "foxglove/cloud"
COVERAGE, PROFILES, DEVIATION = "foxglove/coverage", "foxglove/profiles", "foxglove/deviation"
CHANNELS = {TF: fm.FrameTransforms, SCENE: fm.SceneUpdate, PATH: fm.SceneUpdate, CLOUD: fm.PointCloud,
            COVERAGE: fm.PointCloud, PROFILES: fm.PointCloud, DEVIATION: fm.PointCloud}
# the coverage map's colours (RGBA, 0-255) per state of an area sample, as in the report's coverage.png
STATE_RGBA = {"covered": (44, 160, 44), "occluded": (105, 105, 105), "fixture": (140, 86, 75), "reach": (214, 39, 40),
              "collision": (148, 103, 189), "incidence": (255, 127, 14), "range": (255, 215, 0),
              "tracking": (227, 119, 194), "gap": (31, 119, 180)}
PATH_STEP_S = 0.02           # the planned tcp path is drawn from the spline at this period
# the URDF as a message, for the URDF layer's "topic" source: Foxglove and Lichtblick load a robot
# description from a topic whose schema is named std_msgs/String (its ``data``), in a recording as live
ROBOT_DESCRIPTION = "foxglove/robot_description"
URDF_SCHEMA_NAME = "std_msgs/String"
URDF_SCHEMA = {"type": "object", "title": "std_msgs/String", "required": ["data"],
               "properties": {"data": {"type": "string", "description": "the robot's URDF (XML)"}}}


def robot_description(cell: CellModel) -> bytes:
    """The URDF message (JSON) of the robot-description channel."""
    return json.dumps({"data": cell.urdf}).encode()


def timestamp(ns: int) -> fm.Timestamp:
    return fm.Timestamp(sec=int(ns) // 1_000_000_000, nsec=int(ns) % 1_000_000_000)


def _pose(X: np.ndarray) -> fm.Pose:
    p = tf.to_pose(X)
    x, y, z = p["position"]
    qx, qy, qz, qw = p["quaternion"]
    return fm.Pose(position=fm.Vector3(x=x, y=y, z=z), orientation=fm.Quaternion(x=qx, y=qy, z=qz, w=qw))


def _color(r: float, g: float, b: float, a: float = 1.0) -> fm.Color:
    return fm.Color(r=r, g=g, b=b, a=a)


def frame_transforms(cell: CellModel, q: np.ndarray, stamp_ns: int) -> fm.FrameTransforms:
    """Every link frame at joint configuration ``q`` (rad, (6,)), world to tcp."""
    out = []
    for parent, child, X in link_transforms(cell, q):
        p = tf.to_pose(X)
        x, y, z = p["position"]
        qx, qy, qz, qw = p["quaternion"]
        out.append(fm.FrameTransform(timestamp=timestamp(stamp_ns), parent_frame_id=parent, child_frame_id=child,
                                     translation=fm.Vector3(x=x, y=y, z=z),
                                     rotation=fm.Quaternion(x=qx, y=qy, z=qz, w=qw)))
    return fm.FrameTransforms(transforms=out)


def cell_scene(cell: CellModel, stamp_ns: int) -> fm.SceneUpdate:
    """The static cell in ``world``: the workpiece mesh, the table and the fixtures."""
    c = cell.config
    wp = cell.workpiece
    V = wp.transformed(np.asarray(c.X_WP, float))
    mesh = fm.TriangleListPrimitive(pose=_pose(np.eye(4)), points=[fm.Point3(x=x, y=y, z=z) for x, y, z in V],
                                    indices=[int(i) for i in np.asarray(wp.triangles).ravel()],
                                    color=_color(0.75, 0.78, 0.82))
    table_center = np.r_[c.table_center_xy, c.table_top_z - c.table_size[2] / 2]
    table = fm.CubePrimitive(pose=_pose(tf.make(np.eye(3), table_center)),
                             size=fm.Vector3(x=c.table_size[0], y=c.table_size[1], z=c.table_size[2]),
                             color=_color(0.45, 0.40, 0.35, 0.6))
    fixtures = [fm.CubePrimitive(pose=_pose(tf.make(np.eye(3), f.center)),
                                 size=fm.Vector3(x=f.size[0], y=f.size[1], z=f.size[2]),
                                 color=_color(0.9, 0.5, 0.1, 0.8)) for f in c.fixtures]
    ts = timestamp(stamp_ns)
    return fm.SceneUpdate(entities=[
        fm.SceneEntity(timestamp=ts, frame_id="world", id="workpiece", triangles=[mesh]),
        fm.SceneEntity(timestamp=ts, frame_id="world", id="table", cubes=[table]),
        fm.SceneEntity(timestamp=ts, frame_id="world", id="fixtures", cubes=fixtures)])


def path_scene(cell: CellModel, msg: JointTrajectory, stamp_ns: int) -> fm.SceneUpdate:
    """The planned tcp path of a trajectory (grey) and its measured scan sections (green), in ``world``."""
    from scancell.cell.motion.trajectory import Trajectory

    traj = Trajectory.from_message(msg)
    t = np.linspace(0.0, traj.duration_s, max(2, int(np.ceil(traj.duration_s / PATH_STEP_S)) + 1))
    _, X_WT = fk_batch(cell, traj.evaluate(t))
    P = X_WT[:, :3, 3]

    def line(points: np.ndarray, color: fm.Color, thickness: float) -> fm.LinePrimitive:
        return fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineStrip, pose=_pose(np.eye(4)), thickness=thickness,
                                scale_invariant=True, points=[fm.Point3(x=x, y=y, z=z) for x, y, z in points],
                                color=color)

    lines = [line(P, _color(0.6, 0.6, 0.6), 2.0)]
    for a, b in msg.scan_windows_s or []:
        inside = (t >= a) & (t <= b)
        if inside.sum() >= 2:
            lines.append(line(P[inside], _color(0.1, 0.8, 0.3), 4.0))
    return fm.SceneUpdate(entities=[fm.SceneEntity(timestamp=timestamp(stamp_ns), frame_id="world",
                                                   id=f"path/{msg.trajectory_id}", lines=lines)])


def point_cloud(msg: PointCloud) -> fm.PointCloud:
    """The assembled cloud (the contract's JSON form of foxglove.PointCloud) as the SDK's message."""
    types = {7: fm.PackedElementFieldNumericType.Float32, 8: fm.PackedElementFieldNumericType.Float64}
    fields = [fm.PackedElementField(name=f["name"], offset=int(f["offset"]), type=types[int(f["type"])])
              for f in msg.fields]
    pose = msg.pose
    p, o = pose["position"], pose["orientation"]
    return fm.PointCloud(timestamp=fm.Timestamp(sec=int(msg.timestamp["sec"]), nsec=int(msg.timestamp["nsec"])),
                         frame_id=msg.frame_id,
                         pose=fm.Pose(position=fm.Vector3(x=p["x"], y=p["y"], z=p["z"]),
                                      orientation=fm.Quaternion(x=o["x"], y=o["y"], z=o["z"], w=o["w"])),
                         point_stride=int(msg.point_stride), fields=fields, data=base64.b64decode(msg.data))


def _rgba_cloud(points_W: np.ndarray, rgba: np.ndarray, stamp_ns: int) -> fm.PointCloud:
    """Points (N, 3) in ``world`` with one colour each (N, 4) uint8."""
    pts = np.ascontiguousarray(points_W, "<f4")
    data = np.empty(len(pts), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgba", "u1", 4)])
    data["x"], data["y"], data["z"], data["rgba"] = pts[:, 0], pts[:, 1], pts[:, 2], rgba
    u8 = fm.PackedElementFieldNumericType.Uint8
    fields = [fm.PackedElementField(name=n, offset=4 * i, type=fm.PackedElementFieldNumericType.Float32)
              for i, n in enumerate("xyz")]
    fields += [fm.PackedElementField(name=n, offset=12 + i, type=u8) for i, n in enumerate(("red", "green", "blue",
                                                                                          "alpha"))]
    return fm.PointCloud(timestamp=timestamp(stamp_ns), frame_id="world", pose=_pose(np.eye(4)), point_stride=16,
                         fields=fields, data=data.tobytes())


def deviation_cloud(msg: PointCloud) -> fm.PointCloud | None:
    """The assembled cloud coloured by each point's deviation from the nominal part (the cloud's
    ``deviation`` field, the inspection's tolerance for the scale); None for a cloud not inspected."""
    from scancell.cell.geometry.inspection import deviation_colours

    dev = msg.deviation_m()
    insp = (msg.quality or {}).get("inspection") or {}
    tol = insp.get("tolerance_m")
    if dev is None or isinstance(tol, bool) or not isinstance(tol, (int, float)) or not tol > 0:
        return None
    rgb = np.round(deviation_colours(dev, float(tol)) * 255).astype(np.uint8)
    rgba = np.column_stack([rgb, np.full(len(rgb), 255, np.uint8)])
    return _rgba_cloud(msg.points_W(), rgba, int(msg.timestamp["sec"]) * 1_000_000_000 + int(msg.timestamp["nsec"]))


def coverage_cloud(cell: CellModel, task_doc: dict, result, stamp_ns: int) -> fm.PointCloud | None:
    """The planned coverage map of a scan task: the region's area samples (as the planner sampled
    them) in ``world``, each coloured by its state (covered, or why not); None for other tasks."""
    from scancell.cell.geometry import coverage as cov
    from scancell.cell.raycast import CellScene
    from scancell.schemas.task import ScanSpec, parse
    from scancell.service.planning.plan import task_cell

    scan = result.scan
    task = parse(task_doc)
    if scan is None or not isinstance(task.waypoints, ScanSpec):
        return None
    tc = task_cell(task, cell)
    region = cov.sample_region(tc, task.waypoints, CellScene(tc), np.random.default_rng(0))   # as planned
    state = scan.state
    if len(state) != region.n:
        return None
    names = list(scan.state_reasons)
    rgba = np.array([STATE_RGBA.get(names[k] if 0 <= k < len(names) else "", (0, 0, 0)) + (255,) for k in state],
                    np.uint8)
    return _rgba_cloud(region.points, rgba, stamp_ns)


class CoverageMaps:
    """The planned coverage map of each scan task as its result arrives, for the recording and the
    live view alike: the tasks as requested are remembered (the newest 64), and a result's map is
    drawn off the caller's thread (it samples the region again) and handed to ``emit``."""

    KEEP = 64

    def __init__(self, cell: CellModel, emit, stopped, log, name: str):
        self.cell, self.emit, self.stopped, self.log, self.name = cell, emit, stopped, log, name
        self.tasks: dict[str, dict] = {}
        self.lock = threading.Lock()

    def on_request(self, task_id: str, task: dict) -> None:
        with self.lock:
            self.tasks[task_id] = task
            while len(self.tasks) > self.KEEP:
                self.tasks.pop(next(iter(self.tasks)))

    def on_result(self, result, stamp_ns: int) -> None:
        with self.lock:
            task = self.tasks.get(result.task_id)
        if task is not None:
            threading.Thread(target=self._draw, args=(task, result, stamp_ns), daemon=True,
                             name=f"{self.name}-coverage").start()

    def _draw(self, task: dict, result, stamp_ns: int) -> None:
        try:
            cloud = coverage_cloud(self.cell, task, result, stamp_ns)
            if cloud is not None and not self.stopped():
                self.emit(cloud, stamp_ns)
        except Exception as exc:  # noqa: BLE001 - a map that cannot be drawn must not stop the caller
            self.log(f"{self.name}: coverage map of {result.task_id}: {exc!r}")


def profile_points(msg: LaserProfile) -> fm.PointCloud:
    """One laser profile's valid points in ``world`` (a viewer with a decay time sees the cloud grow)."""
    pts, valid = msg.decoded()
    X = tf.from_pose(msg.X_WT)
    W = np.ascontiguousarray(pts[valid] @ X[:3, :3].T + X[:3, 3], "<f4")
    fields = [fm.PackedElementField(name=n, offset=4 * i, type=fm.PackedElementFieldNumericType.Float32)
              for i, n in enumerate("xyz")]
    return fm.PointCloud(timestamp=timestamp(msg.stamp_ns), frame_id="world", pose=_pose(np.eye(4)), point_stride=12,
                         fields=fields, data=W.tobytes())
