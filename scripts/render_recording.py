"""Render what Foxglove's 3D panel shows of a recording, from the recording's own Foxglove channels
(decoded with protobuf from the schemas embedded in the file, as a viewer would): the scene
(workpiece, table, fixtures), the arm as its frame tree at one moment, the planned paths, the cloud
and the coverage map. For a picture without the Foxglove app.

    .venv/bin/python scripts/render_recording.py FILE.mcap OUT.png [--at FRACTION]
"""
from __future__ import annotations

import argparse
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory  # noqa: E402
from mcap.reader import make_reader  # noqa: E402

from scancell.cell import transforms as tf  # noqa: E402


def _messages(path):
    classes: dict = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            if channel.message_encoding != "protobuf":
                continue
            if schema.id not in classes:
                pool = descriptor_pool.DescriptorPool()
                for fd in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
                    pool.Add(fd)
                classes[schema.id] = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
            yield channel.topic.rsplit("/", 1)[-1], message.log_time, classes[schema.id].FromString(message.data)


def _pose(p) -> np.ndarray:
    return tf.from_pose({"position": [p.position.x, p.position.y, p.position.z],
                         "quaternion": [p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w]})


def _cloud(msg) -> tuple[np.ndarray, np.ndarray | None]:
    raw = np.frombuffer(msg.data, np.uint8).reshape(-1, msg.point_stride)
    xyz = raw[:, :12].copy().view("<f4").reshape(-1, 3)
    rgba = raw[:, 12:16] / 255.0 if msg.point_stride >= 16 else None
    return xyz, rgba


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mcap")
    ap.add_argument("out")
    ap.add_argument("--at", type=float, default=0.5, help="when the arm is drawn, as a fraction of the tf stream")
    args = ap.parse_args(argv)
    by: dict = {}
    for name, t, msg in _messages(args.mcap):
        by.setdefault(name, []).append((t, msg))
    fig = plt.figure(figsize=(11, 8))
    ax = fig.add_subplot(projection="3d")
    for _, scene in by.get("scene", [])[:1]:
        for e in scene.entities:
            for tri in e.triangles:
                P = np.array([[p.x, p.y, p.z] for p in tri.points])
                T = np.asarray(tri.indices).reshape(-1, 3)
                step = max(1, len(T) // 4000)
                ax.plot_trisurf(P[:, 0], P[:, 1], P[:, 2], triangles=T[::step], color="lightsteelblue", alpha=0.35,
                                linewidth=0)
            for cube in e.cubes:
                X = _pose(cube.pose)
                s = np.array([cube.size.x, cube.size.y, cube.size.z]) / 2
                corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * s
                W = corners @ X[:3, :3].T + X[:3, 3]
                for i in range(8):
                    for j in range(i + 1, 8):
                        if np.sum(np.abs(corners[i] - corners[j]) > 1e-12) == 1:
                            ax.plot(*W[[i, j]].T, color="sienna" if e.id == "fixtures" else "tan", lw=0.8)
    for _, upd in by.get("path", []):
        for e in upd.entities:
            for k, line in enumerate(e.lines):
                P = np.array([[p.x, p.y, p.z] for p in line.points])
                ax.plot(*P.T, color="grey" if k == 0 else "tab:green", lw=0.8 if k == 0 else 1.6)
    for name, colour in (("cloud", "tab:blue"), ("coverage", None)):
        if by.get(name):
            xyz, rgba = _cloud(by[name][-1][1])
            step = max(1, len(xyz) // 20000)
            ax.scatter(*xyz[::step].T, s=0.3, c=rgba[::step] if rgba is not None else colour, depthshade=False)
    tfs = by.get("tf", [])
    if tfs:
        _, ft = tfs[int(args.at * (len(tfs) - 1))]
        frames = {"world": np.eye(4)}
        chain = []
        for t in ft.transforms:
            X = tf.from_pose({"position": [t.translation.x, t.translation.y, t.translation.z],
                              "quaternion": [t.rotation.x, t.rotation.y, t.rotation.z, t.rotation.w]})
            frames[t.child_frame_id] = frames[t.parent_frame_id] @ X
            chain.append(t.child_frame_id)
        P = np.array([frames[c][:3, 3] for c in chain])
        ax.plot(*P.T, "-o", color="black", lw=3, ms=4, label="arm (its frame tree)")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.set_title(f"{args.mcap.rsplit('/', 1)[-1]}: the recording's Foxglove channels")
    ax.view_init(elev=35, azim=-60)
    ax.set_box_aspect((1.2, 1.0, 0.6))
    ax.legend(loc="upper left")
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    print(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
