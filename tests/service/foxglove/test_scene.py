"""The recording's Foxglove channels read back by an independent decoder (protobuf, from the schema
embedded in the file): one frame tree that moves the URDF, the cell's scene, a trajectory's path
and the cloud, each in Foxglove's own message type."""
import base64
import time

import numpy as np
from mcap.reader import make_reader

from scancell.cell import transforms as tf
from scancell.cell.kinematics import fk
from scancell.cell.motion.trajectory import Trajectory
from scancell.scanner_sim.assembler import foxglove_cloud
from scancell.service.foxglove import scene as fox
from scancell.service.recorder import McapLog
from tests.conftest import PAPER_VIA_POINTS
from tests.helpers import protobuf_class


def _decoders(path):
    """topic -> [decoded protobuf messages] for every protobuf channel of the file."""
    out: dict = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            if channel.message_encoding != "protobuf":
                continue
            cls = protobuf_class(schema.name, schema.data)
            out.setdefault(channel.topic, []).append((schema.name, cls.FromString(message.data)))
    return out


def _decode(msg):
    """An SDK message through its own schema, with protobuf (the SDK's objects are write-only)."""
    schema = msg.get_schema()
    return protobuf_class(schema.name, schema.data).FromString(msg.encode())


def test_the_recording_s_foxglove_channels_decode_as_foxglove_types(cell, ws, tmp_path):
    log = McapLog(tmp_path, cell)
    now = time.time_ns()
    q = PAPER_VIA_POINTS[3]
    log.write_foxglove("scancell/cell1/" + fox.TF, fox.frame_transforms(cell, q, now), now)
    traj = Trajectory.through(PAPER_VIA_POINTS[:3], [2.0, 2.0])
    msg = traj.to_message("t-1", "task", cell.joint_names, 0.05, scan_windows_s=[[1.0, 3.0]])
    log.write_foxglove("scancell/cell1/" + fox.PATH, fox.path_scene(cell, msg, now), now)
    pts = np.random.default_rng(0).random((100, 3)).astype(np.float32)
    log.write_foxglove("scancell/cell1/" + fox.CLOUD, fox.point_cloud(foxglove_cloud(pts, now, "task", "t-1", {})), now)
    log.close()
    got = _decoders(log.files[0])

    (name, tfs), = got["scancell/cell1/" + fox.TF]
    assert name == "foxglove.FrameTransforms"
    frames = {"world": np.eye(4)}
    children = []
    for t in tfs.transforms:
        X = tf.from_pose({"position": [t.translation.x, t.translation.y, t.translation.z],
                          "quaternion": [t.rotation.x, t.rotation.y, t.rotation.z, t.rotation.w]})
        frames[t.child_frame_id] = frames[t.parent_frame_id] @ X
        children.append(t.child_frame_id)
        assert t.timestamp.seconds * 10**9 + t.timestamp.nanos == now
    assert len(set(children)) == len(children) and {"base_link", "link6", "flange", "tcp"} <= set(children)
    _, X_WT = fk(cell, ws, q)
    assert np.allclose(frames["tcp"], X_WT, atol=1e-9)

    (name, scene), = got["scancell/cell1/" + fox.SCENE]          # written once at the start of the file
    assert name == "foxglove.SceneUpdate"
    ents = {e.id: e for e in scene.entities}
    assert len(ents["workpiece"].triangles[0].indices) == 3 * len(cell.workpiece.triangles)
    assert len(ents["fixtures"].cubes) == len(cell.config.fixtures) and len(ents["table"].cubes) == 1

    (name, path), = got["scancell/cell1/" + fox.PATH]
    lines = path.entities[0].lines
    assert path.entities[0].id == "path/t-1" and len(lines) == 2          # the whole path, one scan window
    first = lines[0].points[0]
    _, X0 = fk(cell, ws, PAPER_VIA_POINTS[0])
    assert np.allclose([first.x, first.y, first.z], X0[:3, 3], atol=1e-9)

    (name, cloud), = got["scancell/cell1/" + fox.CLOUD]
    assert name == "foxglove.PointCloud" and cloud.point_stride == 12 and len(cloud.data) == 100 * 12
    assert np.array_equal(np.frombuffer(cloud.data, "<f4").reshape(-1, 3), pts)
    assert base64.b64encode(cloud.data).decode() == foxglove_cloud(pts, now, "t", "t", {}).data


def test_an_inspected_cloud_carries_each_point_s_deviation_and_is_recorded_coloured_by_it(cell, tmp_path):
    from scancell.schemas.messages import PointCloud

    now = time.time_ns()
    pts = np.random.default_rng(1).random((5, 3))
    dev = np.array([0.0, 9e-4, -9e-4, np.nan, 1e-4])              # on, 3 tol above, 3 tol below, not inspected, in
    q = {"inspection": {"verdict": "fail", "tolerance_m": 3e-4}}
    msg = PointCloud.from_wire(foxglove_cloud(pts, now, "task", "t-1", q, dev).to_wire())   # schema-checked
    assert msg.point_stride == 16 and [f["name"] for f in msg.fields] == ["x", "y", "z", "deviation"]
    log = McapLog(tmp_path, cell)
    log.write_foxglove("scancell/cell1/" + fox.CLOUD, fox.point_cloud(msg), now)
    log.write_foxglove("scancell/cell1/" + fox.DEVIATION, fox.deviation_cloud(msg), now)
    log.close()
    got = _decoders(log.files[0])
    (_, cloud), = got["scancell/cell1/" + fox.CLOUD]              # the field passes through to Foxglove
    assert [f.name for f in cloud.fields] == ["x", "y", "z", "deviation"]
    rows = np.frombuffer(cloud.data, "<f4").reshape(-1, 4)
    assert np.allclose(rows[:, :3], pts, atol=1e-6) and np.allclose(rows[:, 3], dev, equal_nan=True)
    (name, coloured), = got["scancell/cell1/" + fox.DEVIATION]
    assert name == "foxglove.PointCloud" and coloured.point_stride == 16
    rgba = np.frombuffer(coloured.data, np.uint8).reshape(-1, 16)[:, 12:16]
    assert rgba[0, :3].tolist() == [255, 255, 255]                # on the nominal: white
    assert rgba[1, 0] > 200 and rgba[1, 2] < 40                   # above, saturated: red
    assert rgba[2, 2] > 200 and rgba[2, 0] < 40                   # below, saturated: blue
    assert rgba[3, 0] == rgba[3, 1] == rgba[3, 2] == 140          # not inspected: grey
    assert 240 < rgba[4, 0] < 255 and 200 < rgba[4, 1] < rgba[4, 0]   # a little above: near white, reddish
    # a cloud that was not inspected (no deviation field, or no tolerance) has no deviation view
    assert fox.deviation_cloud(foxglove_cloud(pts, now, "task", "t-1", q)) is None
    assert fox.deviation_cloud(foxglove_cloud(pts, now, "task", "t-1", {}, dev)) is None


def test_the_committed_layout_shows_channels_the_recorder_writes():
    import json
    import re

    from scancell.cell.config import CELL_DIR
    from scancell.schemas.messages import for_key

    layout = json.loads((CELL_DIR / "foxglove" / "layout.json").read_text())
    panels = layout["configById"]
    assert {p.split("!")[0] for p in panels} >= {"3D", "Plot", "RawMessages"}
    topics = set(panels["3D!cell"]["topics"])
    for cfg in panels.values():
        for path in [p["value"] for p in cfg.get("paths", [])] + [cfg.get("topicPath", "")]:
            topics |= set(re.findall(r'"([^"]+)"', path))
    assert topics
    from scancell.schemas.keys import CHANNELS, latest_of

    latest = {latest_of(c.key + "x") for c in CHANNELS} - {None}
    for t in topics:
        rel = t.split("scancell/cell1/", 1)[1]
        assert "*" not in rel, t                 # a Foxglove message path names one literal topic
        assert rel in fox.CHANNELS or rel in latest or for_key(rel) is not None, t
    robot = panels["3D!cell"]["layers"]["robot"]       # the URDF from the recording's own channel, live too
    assert robot["sourceType"] == "topic" and robot["topic"] == "scancell/cell1/" + fox.ROBOT_DESCRIPTION


def test_the_coverage_map_colours_each_area_sample_by_its_state(cell):
    from scancell.service.planning.plan import plan
    from tests.helpers import SMALL, example

    task = example("scan_door_panel.json", task_id="cov-map", optimizer=SMALL)
    result = plan(task, cell)
    cloud = _decode(fox.coverage_cloud(cell, task, result, 1))
    state = result.scan.state
    assert cloud.point_stride == 16 and len(cloud.data) == 16 * len(state)
    rgba = np.frombuffer(cloud.data, np.uint8).reshape(-1, 16)[:, 12:16]
    covered = result.scan.state_reasons.index("covered")
    assert (np.all(rgba[state == covered, :3] == fox.STATE_RGBA["covered"], axis=1)).all()
    assert abs(np.mean(state == covered) - result.scan.coverage) < 1e-9
    assert fox.coverage_cloud(cell, example("paper_joints.json"), result, 1) is None
