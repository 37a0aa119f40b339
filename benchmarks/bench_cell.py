"""Cell-model timings: FK, IK, inverse dynamics (batched and the verifier's vs a pinocchio.rnea loop), collision.

Run: ``.venv/bin/python benchmarks/bench_cell.py``. Prints a Markdown table; ratios compare each
batched path with its per-call baseline measured in the same run.
"""
from __future__ import annotations

import time

import numpy as np
import pinocchio as pin

from scancell.cell import model as cell_model
from scancell.cell.dynamics import inverse_dynamics
from scancell.cell.kinematics import fk, fk_batch, ik
from scancell.cell.motion.verify import joint_torques


def best_of(fn, repeat: int = 5) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def main() -> None:
    cell = cell_model.load()
    ws = cell.workspace()
    rng = np.random.default_rng(0)
    n = 2000
    lo, hi = cell.robot.position_rad[:, 0], cell.robot.position_rad[:, 1]
    Q = rng.uniform(lo, hi, (n, 6))
    Qd = rng.uniform(-2, 2, (n, 6))
    Qdd = rng.uniform(-10, 10, (n, 6))
    poses = [fk(cell, ws, q)[1] for q in Q[:300]]

    rows = []
    t_fk = best_of(lambda: [fk(cell, ws, q) for q in Q]) / n
    t_fkb = best_of(lambda: fk_batch(cell, Q)) / n
    rows.append(("FK flange+tcp (Pinocchio, per call)", t_fk, "1.0"))
    rows.append((f"FK batched (DH, {n} configs), per config", t_fkb, f"{t_fk / t_fkb:.1f}x"))
    t_ik = best_of(lambda: [ik(cell, X, "tcp") for X in poses], 3) / len(poses)
    rows.append(("IK all branches, tcp pose (per call)", t_ik, ""))
    data = cell.pin_model.createData()
    t_rnea = best_of(lambda: [pin.rnea(cell.pin_model, data, a, b, c) for a, b, c in zip(Q, Qd, Qdd)]) / n
    t_batch = best_of(lambda: inverse_dynamics(cell, Q, Qd, Qdd)) / n
    rows.append(("inverse dynamics, pinocchio.rnea loop, per sample", t_rnea, "1.0"))
    t_verify = best_of(lambda: joint_torques(cell.pin_model, Q, Qd, Qdd)) / n
    rows.append((f"inverse dynamics, batched ({n}), per sample", t_batch, f"{t_rnea / t_batch:.2f}x"))
    rows.append((f"inverse dynamics, the verifier's (pinocchio.rneaInParallel, 1 thread, {n}), per sample", t_verify,
                 f"{t_rnea / t_verify:.2f}x"))
    Qc = Q[:300]
    t_col = best_of(lambda: ws.collision.in_collision_batch(Qc), 3) / len(Qc)
    t_dist = best_of(lambda: ws.collision.clearance_batch(Qc), 3) / len(Qc)
    rows.append(("collision query (per config)", t_col, ""))
    rows.append(("minimum clearance query (per config)", t_dist, ""))

    print("| operation | time per unit | speed-up vs baseline |")
    print("|---|---:|---:|")
    for name, t, ratio in rows:
        print(f"| {name} | {t * 1e6:.1f} µs | {ratio} |")


if __name__ == "__main__":
    main()
