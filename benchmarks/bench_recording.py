"""The recorder's choice measured: Foxglove's well-known messages written through the project's
``mcap`` writer with the SDK's schemas (what the recorder does) against the SDK's own MCAP sink,
for the two hot channels (every link frame at the tf rate, and JSON joint states at 250 Hz).

    .venv/bin/python benchmarks/bench_recording.py [--n N]

Prints a Markdown table: messages per second and bytes per message for each path.
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import foxglove
import numpy as np
from foxglove.channels import FrameTransformsChannel

from scancell.cell import model
from scancell.schemas.messages import JointState
from scancell.service.foxglove import scene as fox
from scancell.service.recorder import McapLog


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=5000)
    args = ap.parse_args()
    cell = model.load()
    rng = np.random.default_rng(0)
    Q = rng.uniform(-1, 1, (args.n, 6))
    t0 = time.time_ns()
    tfs = [fox.frame_transforms(cell, q, t0 + i * 4_000_000) for i, q in enumerate(Q)]
    states = [JointState(t0 + i * 4_000_000, list(cell.joint_names), q.tolist(), [0.0] * 6, [0.0] * 6).to_wire(False)
              for i, q in enumerate(Q)]
    rows = []
    with tempfile.TemporaryDirectory() as d:
        log = McapLog(Path(d) / "ours", cell)
        t = time.perf_counter()
        for i, m in enumerate(tfs):
            log.write_foxglove("scancell/cell1/foxglove/tf", m, t0 + i)
        for i, s in enumerate(states):
            log.write("scancell/cell1/robot/joint_states", "robot/joint_states", s, t0 + i)
        log.close()
        ours = time.perf_counter() - t
        size_ours = log.files[0].stat().st_size
        ctx = foxglove.Context()
        path = Path(d) / "sdk.mcap"
        t = time.perf_counter()
        writer = foxglove.open_mcap(path, context=ctx)
        tf_ch = FrameTransformsChannel("scancell/cell1/foxglove/tf", context=ctx)
        js_ch = foxglove.Channel("scancell/cell1/robot/joint_states", message_encoding="json", context=ctx,
                                 schema=foxglove.Schema(name="scancell.JointState", encoding="jsonschema",
                                                        data=b'{"type": "object"}'))
        for i, m in enumerate(tfs):
            tf_ch.log(m, log_time=t0 + i)
        for i, s in enumerate(states):
            js_ch.log(s, log_time=t0 + i)
        writer.close()
        sdk = time.perf_counter() - t
        size_sdk = path.stat().st_size
    n = 2 * args.n
    rows.append(("project mcap writer + SDK schemas (the recorder)", n / ours, size_ours / n))
    rows.append(("SDK MCAP sink", n / sdk, size_sdk / n))
    print("| path | messages/s | bytes/message |")
    print("|---|---:|---:|")
    for name, rate, size in rows:
        print(f"| {name} | {rate:,.0f} | {size:.0f} |")
    print(f"\nratio (ours / SDK): {rows[0][1] / rows[1][1]:.2f}x the rate, {rows[0][2] / rows[1][2]:.2f}x the size; "
          "ours includes the attachments and the scene a recorder file starts with")


if __name__ == "__main__":
    main()
