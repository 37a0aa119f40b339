"""What signing costs: Ed25519 sign and verify (canonical JSON included) per message kind, beside
encoding the same message, on messages of the sizes the cell sends.

    .venv/bin/python benchmarks/bench_signing.py [--repeat N]

Prints a Markdown table: payload size, median encode (to_wire, schema-checked), sign and verify
times, and signing plus verifying as a share of encoding.
"""
from __future__ import annotations

import argparse
import functools
import statistics
import time

import numpy as np

from scancell.cell import model
from scancell.cell.config import CELL_DIR, read_yaml
from scancell.cell.motion.trajectory import Trajectory
from scancell.schemas.messages import FrontCandidate, ParetoFront, Selection
from scancell.schemas.signing import Role, SigningKey, TrustStore
from scancell.schemas.wire import loads, plain


def _median_ms(fn, repeat: int) -> float:
    out = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t) * 1e3)
    return statistics.median(out)


def messages(cell) -> dict:
    via = np.array(read_yaml(CELL_DIR / "reference" / "paper.yaml")["via_points_rad"], float)
    traj = Trajectory.through(via, np.full(len(via) - 1, 1.0))
    front = ParetoFront("bench", time.time_ns(), ("time_s", "jerk_deg_s3", "energy_j"), 0,
                        tuple(FrontCandidate(i, 12.0 + i, 80.0 - i, 40.0, 0.02) for i in range(50)))
    return {
        "Selection": Selection("bench", 3, operator="alice"),
        "ParetoFront (50 candidates)": front,
        "JointTrajectory (12 s, samples every 10 ms)": traj.to_message("bench-t", "bench", cell.joint_names, 0.01),
        "JointTrajectory (12 s, samples every 1 ms)": traj.to_message("bench-t", "bench", cell.joint_names, 0.001),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=20)
    args = ap.parse_args()
    cell = model.load()
    planner, alice = SigningKey.generate("planner"), SigningKey.generate("operator:alice")
    trust = TrustStore.of({"planner": planner.public_b64, "operators": {"alice": alice.public_b64}})
    print("| message | payload | encode | sign | verify | (sign + verify) / encode |")
    print("|---|---:|---:|---:|---:|---:|")
    for name, msg in messages(cell).items():
        key, role = (alice, Role.OPERATOR) if isinstance(msg, Selection) else (planner, Role.PLANNER)
        wire = msg.to_wire(signer=key)
        doc = loads(wire, 1 << 30)
        assert trust.verify(doc, role).ok
        body = plain(msg.to_doc())
        enc = _median_ms(msg.to_wire, args.repeat)
        sign = _median_ms(functools.partial(key.sign, body), args.repeat)
        ver = _median_ms(functools.partial(trust.verify, doc, role), args.repeat)
        print(f"| {name} | {len(wire) / 1024:.1f} KiB | {enc:.2f} ms | {sign:.2f} ms | {ver:.2f} ms | "
              f"{(sign + ver) / enc:.2f} |")


if __name__ == "__main__":
    main()
