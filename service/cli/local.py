"""Commands that need no cell network: kinematics, the robot description, the cell file, the paper
reproduction, the kernel warm-up and the security bundle."""
from __future__ import annotations

import re
import sys
from pathlib import Path

import numpy as np

from scancell.schemas.errors import ErrorCode, PlanError
from scancell.service.cli.common import emit, finite, load_cell, say


def cmd_fk(args) -> int:
    from scancell.cell import transforms as tf
    from scancell.cell.kinematics import fk

    q = finite(args.joints, "joints", 6)
    cell = load_cell(args.cell)
    X_WF, X_WT = fk(cell, cell.workspace(), q)
    lo, hi = cell.robot.position_rad[:, 0], cell.robot.position_rad[:, 1]
    emit({"frame": "world", "flange": tf.to_pose(X_WF), "tcp": tf.to_pose(X_WT),
          "in_range": bool(np.all((q >= lo) & (q <= hi)))})
    return 0


def cmd_ik(args) -> int:
    from scancell.cell import transforms as tf
    from scancell.cell.kinematics import ik

    p = finite(args.position, "position", 3)
    quat = finite(args.quaternion, "quaternion", 4)
    if np.linalg.norm(quat) < 1e-9:
        raise PlanError(ErrorCode.INVALID_REQUEST, "--quaternion must be a non-zero [x y z w]", {"field": "quaternion"})
    cell = load_cell(args.cell)
    near = finite(args.near, "near", 6) if args.near is not None else None
    X = tf.from_pose({"position": p.tolist(), "quaternion": quat.tolist()})
    res = ik(cell, X, args.frame, q_near=near)
    if not res.ok:
        raise PlanError(ErrorCode.UNREACHABLE, f"pose of the {args.frame} is unreachable: {res.reason}",
                        {"frame": args.frame, "reason": res.reason})
    emit({"frame": args.frame, "solutions": [
        {"joints": [float(v) for v in s], "branch": {"shoulder": b[0], "elbow": b[1], "wrist": b[2]}}
        for s, b in zip(res.solutions, res.branches)]})
    return 0


def cmd_urdf(args) -> int:
    cell = load_cell(args.cell)
    sys.stdout.write(cell.urdf)
    return 0


def cmd_cell(args) -> int:
    from scancell.cell import transforms as tf

    cell = load_cell(args.cell)
    lo, hi = cell.workpiece.bounds
    emit({"cell_id": cell.cell_id, "source": cell.config.source, "robot": cell.robot.name,
          "X_WB": tf.to_pose(cell.X_WB), "workpiece": {"name": cell.workpiece.name,
          "triangles": int(len(cell.workpiece.triangles)), "bounds_m": [lo.tolist(), hi.tolist()],
          "X_WP": tf.to_pose(cell.X_WP)},
          "collision_bodies": [b.name for b in cell.scene.robot] + [e.name for e in cell.scene.env],
          "checked_pairs": len(cell.scene.pairs_env) + len(cell.scene.pairs_self),
          "default_limits": cell.default_limits.as_dict()})
    return 0


def add_local(add):
    p = add("fk", "Forward kinematics: flange and tcp poses in world for joint angles (rad).", cmd_fk)
    p.add_argument("--joints", nargs=6, type=float, required=True, metavar="Q", help="joint1..joint6 in rad")
    p.add_argument("--cell", help="cell YAML (default: the built-in default cell)")

    p = add("ik", "Inverse kinematics: every joint solution for a flange or tcp pose, nearest first.", cmd_ik)
    p.add_argument("--position", nargs=3, type=float, required=True, metavar=("X", "Y", "Z"), help="m, world")
    p.add_argument("--quaternion", nargs=4, type=float, required=True, metavar=("X", "Y", "Z", "W"))
    p.add_argument("--frame", choices=("flange", "tcp"), default="flange")
    p.add_argument("--near", nargs=6, type=float, metavar="Q", help="reference configuration (default: home)")
    p.add_argument("--cell", help="cell YAML (default: the built-in default cell)")

    p = add("urdf", "Print the URDF of the cell's arm with its scanner.", cmd_urdf)
    p.add_argument("--cell", help="cell YAML (default: the built-in default cell)")

    p = add("cell", "Validate a cell YAML and print a summary of the loaded model.", cmd_cell)
    p.add_argument("cell", nargs="?", help="cell YAML (default: the built-in default cell)")


def cmd_paper(args) -> int:
    from scancell.service.reports import paper

    settings = paper.paper_settings(None, args.population, args.generations, args.seed)
    if settings.population < 4 or settings.generations < 1:
        raise PlanError(ErrorCode.INVALID_REQUEST, "--population must be >= 4 and --generations >= 1")
    if args.free_knots is not None and not 0 <= args.free_knots <= 6:
        raise PlanError(ErrorCode.INVALID_REQUEST, "--free-knots must be between 1 and 6 knots per segment")
    cell = load_cell(args.cell)
    summary = paper.run(cell, Path(args.out), settings, args.energy, say, free_knots=args.free_knots,
                        weighted_solvers=("gwo", "de") if args.with_de else ("gwo",))
    emit({"free_knots": summary.get("free_knots"), "out": str(Path(args.out).resolve()), "front_size": summary["front_size"],
          "time_optimal_s": summary["time_optimal_s"], "fastest_on_front_s": summary["fastest_on_front_s"],
          "nsga2_ms": summary["nsga2_ms"], "verified": summary["verified"],
          "hypervolume": summary["hypervolume"]["ours"], "files": ["pareto.json", "report.md", "pareto.png",
                                                                   *summary["figures"].values()]})
    return 0


def add_paper(add):
    p = add("paper", "Reproduce the seed paper's experiment (Table 2 via-points, Table 1 limits).", cmd_paper)
    p.add_argument("--out", default="out/paper", help="output directory (default: out/paper)")
    p.add_argument("--population", type=int, help="NSGA-II population (default: the paper's 50)")
    p.add_argument("--generations", type=int, help="NSGA-II generations (default: the paper's 200)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--with-de", action="store_true", help="also run the weighted-sum method with pymoo's DE "
                   "(the paper's method is GWO)")
    p.add_argument("--energy", choices=("rigid", "motor"), default="rigid",
                   help="energy model: eq. 13 on rigid-body torques, or with motor copper/friction losses")
    p.add_argument("--free-knots", type=int, nargs="?", const=0, default=None, metavar="K",
                   help="also search past one quintic per segment: K free knots in every binding segment "
                        "(no K: the reference's 3; about a minute)")
    p.add_argument("--cell", help="cell YAML (default: the built-in default cell)")


def cmd_warmup(args) -> int:
    from scancell.service.planning.warmup import warm

    cell = load_cell(args.cell)
    seconds = warm(cell)
    say(f"warm: a tiny scan task planned in {seconds:.1f} s; numba's kernels are in its cache")
    emit({"warmup_s": seconds})
    return 0


def add_warmup(add):
    p = add("warmup", "Plan a tiny scan task once so numba's kernels are compiled and cached (run at image "
            "build: the first real task then starts warm).", cmd_warmup)
    p.add_argument("--cell", help="cell YAML (default: the built-in default cell)")


def cmd_secure_init(args) -> int:
    from scancell.cell.config import DEFAULT_CELL, read_yaml
    from scancell.service import security

    files = [Path(c) for c in (args.cell or [str(DEFAULT_CELL)])]
    cells: list[tuple[dict, Path | None]] = []
    for f in files:
        load_cell(str(f))                     # a cell file that does not load is refused before anything is written
        cells.append((read_yaml(f), f.parent))
    ids = [d["cell_id"] for d, _ in cells]
    if len(set(ids)) != len(ids):
        raise PlanError(ErrorCode.INVALID_REQUEST, f"two cell files share a cell_id: {ids}", {"field": "--cell"})
    if args.if_missing and (Path(args.out) / "router.json5").is_file():
        say(f"{args.out} already holds a secure configuration; left as it is")
        emit({"root": str(Path(args.out).resolve()), "router": str(Path(args.out).resolve() / "router.json5"),
              "kept": True})
        return 0
    bad = [n for n in (args.operator or []) if not re.fullmatch(r"[A-Za-z0-9_.@-]{1,64}", n)]
    if bad:
        raise PlanError(ErrorCode.INVALID_REQUEST, f"operator names must be 1-64 of A-Z a-z 0-9 _ . @ -: {bad}",
                        {"field": "--operator"})
    listen = args.listen or ["tcp/127.0.0.1:7447"]
    passphrase = None
    if args.encrypt_keys:
        from scancell.schemas.signing import PASSPHRASE_ENV, passphrase_from

        passphrase = passphrase_from(args.passphrase_fd)
        if not passphrase or len(passphrase) < 12:
            raise PlanError(ErrorCode.INVALID_REQUEST, f"--encrypt-keys needs a passphrase of at least 12 bytes in "
                            f"{PASSPHRASE_ENV} or on --passphrase-fd", {"field": "--encrypt-keys"})
    b = security.init(Path(args.out), cells, listen, args.connect or listen, args.operator or ["operator"],
                      tls=args.tls, hosts=args.host or [], days=args.days, passphrase=passphrase)
    say(f"wrote the secure configuration of {', '.join(ids)} to {b.root} (keep it private)")
    emit({"root": str(b.root), "router": str(b.router), "tls": b.tls, "listen": list(b.listen),
          "connect": list(b.connect),
          "cells": {c: {"cell_file": str(b.cell_file(c)), "planner_key": str(b.planner_key(c)),
                        "controller_key": str(b.controller_key(c)),
                        "roles": {r: str(b.config(c, r)) for r in security.ROLES},
                        "operator_keys": {n: str(b.operator_key(c, n)) for n in (args.operator or ["operator"])}}
                    for c in ids}})
    return 0


def add_secure(add):
    p = add("secure", "Generate the cell's secure Zenoh set-up: accounts per role, the router's default-deny "
            "allow-list, optional TLS with client certificates, and the Ed25519 signing keys.", cmd_secure_init)
    p.add_argument("action", choices=("init",))
    p.add_argument("--out", required=True, help="directory to write (private: passwords and keys)")
    p.add_argument("--cell", action="append", help="cell YAML (repeatable for cells sharing the router; "
                   "default: the built-in default cell)")
    p.add_argument("--listen", action="append", metavar="ENDPOINT", help="the router's endpoints "
                   "(default tcp/127.0.0.1:7447)")
    p.add_argument("--connect", action="append", metavar="ENDPOINT", help="where components reach the router "
                   "(default: the listen endpoints)")
    p.add_argument("--operator", action="append", metavar="NAME", help="an operator's signing key to make "
                   "and console account (repeatable; default one named 'operator')")
    p.add_argument("--tls", action="store_true", help="TLS links with client certificates (for links between hosts)")
    p.add_argument("--host", action="append", help="extra host names or addresses in the router's certificate")
    p.add_argument("--days", type=int, default=365, help="certificate validity")
    p.add_argument("--if-missing", action="store_true", help="leave an existing configuration in --out as it is "
                   "(for a deployment's init step that runs on every start)")
    p.add_argument("--encrypt-keys", action="store_true", help="encrypt the signing keys (PKCS#8) with the passphrase "
                   "in SCANCELL_KEY_PASSPHRASE or read from --passphrase-fd; every program then needs it")
    p.add_argument("--passphrase-fd", type=int, metavar="N", help="read the passphrase from file descriptor N")
