"""The ``scancell`` command line: JSON on stdout for programs, human text on stderr.

Exit status: 0 success, 2 usage error, 3 a contract error (its JSON on stdout), 1 unexpected failure.
"""
from __future__ import annotations

import argparse
import json
import re
import os
import sys
from pathlib import Path

import numpy as np

from scancell.schemas.errors import ErrorCode, PlanError
from scancell.schemas.keys import CellKeys


def _emit(obj: object) -> None:
    json.dump(obj, sys.stdout, indent=2, allow_nan=False)
    sys.stdout.write("\n")
    sys.stdout.flush()


def _info(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _finite(values, name: str, n: int) -> np.ndarray:
    arr = np.asarray(values, dtype=float)
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise PlanError(ErrorCode.INVALID_REQUEST, f"--{name} needs {n} finite numbers, got {list(values)}",
                        {"field": name})
    return arr


def _load_cell(path: str | None):
    from scancell.cell import model as cell_model
    from scancell.cell.errors import CellConfigError

    try:
        return cell_model.load(path)
    except CellConfigError as exc:
        raise PlanError(ErrorCode.INVALID_REQUEST, str(exc), {"field": exc.field, "file": exc.source}) from exc


def cmd_fk(args) -> int:
    from scancell.cell import transforms as tf
    from scancell.cell.kinematics import fk

    q = _finite(args.joints, "joints", 6)
    cell = _load_cell(args.cell)
    X_WF, X_WT = fk(cell, cell.workspace(), q)
    lo, hi = cell.robot.position_rad[:, 0], cell.robot.position_rad[:, 1]
    _emit({"frame": "world", "flange": tf.to_pose(X_WF), "tcp": tf.to_pose(X_WT),
           "in_range": bool(np.all((q >= lo) & (q <= hi)))})
    return 0


def cmd_ik(args) -> int:
    from scancell.cell import transforms as tf
    from scancell.cell.kinematics import ik

    p = _finite(args.position, "position", 3)
    quat = _finite(args.quaternion, "quaternion", 4)
    if np.linalg.norm(quat) < 1e-9:
        raise PlanError(ErrorCode.INVALID_REQUEST, "--quaternion must be a non-zero [x y z w]", {"field": "quaternion"})
    cell = _load_cell(args.cell)
    near = _finite(args.near, "near", 6) if args.near is not None else None
    X = tf.from_pose({"position": p.tolist(), "quaternion": quat.tolist()})
    res = ik(cell, X, args.frame, q_near=near)
    if not res.ok:
        raise PlanError(ErrorCode.UNREACHABLE, f"pose of the {args.frame} is unreachable: {res.reason}",
                        {"frame": args.frame, "reason": res.reason})
    _emit({"frame": args.frame, "solutions": [
        {"joints": [float(v) for v in s], "branch": {"shoulder": b[0], "elbow": b[1], "wrist": b[2]}}
        for s, b in zip(res.solutions, res.branches)]})
    return 0


def cmd_urdf(args) -> int:
    cell = _load_cell(args.cell)
    sys.stdout.write(cell.urdf)
    return 0


def cmd_cell(args) -> int:
    from scancell.cell import transforms as tf

    cell = _load_cell(args.cell)
    lo, hi = cell.workpiece.bounds
    _emit({"cell_id": cell.cell_id, "source": cell.config.source, "robot": cell.robot.name,
           "X_WB": tf.to_pose(cell.X_WB), "workpiece": {"name": cell.workpiece.name,
           "triangles": int(len(cell.workpiece.triangles)), "bounds_m": [lo.tolist(), hi.tolist()],
           "X_WP": tf.to_pose(cell.X_WP)},
           "collision_bodies": [b.name for b in cell.scene.robot] + [e.name for e in cell.scene.env],
           "checked_pairs": len(cell.scene.pairs_env) + len(cell.scene.pairs_self),
           "default_limits": cell.default_limits.as_dict()})
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="scancell", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def add(name: str, help_: str, func) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=help_, description=help_)
        p.set_defaults(func=func)
        return p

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

    for extra in _extra_commands():
        extra(add)
    return parser


def cmd_paper(args) -> int:
    from scancell.service.reports import paper

    settings = paper.paper_settings(None, args.population, args.generations, args.seed)
    if settings.population < 4 or settings.generations < 1:
        raise PlanError(ErrorCode.INVALID_REQUEST, "--population must be >= 4 and --generations >= 1")
    if args.free_knots is not None and not 0 <= args.free_knots <= 6:
        raise PlanError(ErrorCode.INVALID_REQUEST, "--free-knots must be between 1 and 6 knots per segment")
    cell = _load_cell(args.cell)
    summary = paper.run(cell, Path(args.out), settings, args.energy, _info, free_knots=args.free_knots,
                        weighted_solvers=("gwo", "de") if args.with_de else ("gwo",))
    _emit({"free_knots": summary.get("free_knots"), "out": str(Path(args.out).resolve()), "front_size": summary["front_size"],
           "time_optimal_s": summary["time_optimal_s"], "fastest_on_front_s": summary["fastest_on_front_s"],
           "nsga2_ms": summary["nsga2_ms"], "verified": summary["verified"],
           "hypervolume": summary["hypervolume"]["ours"], "files": ["pareto.json", "report.md", "pareto.png",
                                                                    *summary["figures"].values()]})
    return 0


def _zenoh_args(p: argparse.ArgumentParser) -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument("--zenoh", metavar="CONFIG.json5", help="a Zenoh configuration file")
    g.add_argument("--connect", metavar="ENDPOINT", action="append",
                   help="join a router or peer at this endpoint, e.g. tcp/10.0.0.5:7447 (repeatable)")
    g.add_argument("--listen", metavar="ENDPOINT", action="append",
                   help="listen on this endpoint (repeatable)")
    p.add_argument("--cell-id", help="cell id in the key expressions (default: the cell file's cell_id)")


def _session(args, server: bool):
    import zenoh

    from scancell.schemas.transport.session import DEFAULT_ENDPOINT, zenoh_config

    if args.zenoh:
        conf = zenoh_config(config_file=args.zenoh)
    elif args.connect:
        # joining a router (or a listening peer) as a client: everything is routed through it
        conf = zenoh_config(connect=args.connect, mode="client")
    elif args.listen:
        conf = zenoh_config(listen=args.listen)
    else:
        conf = zenoh_config(listen=[DEFAULT_ENDPOINT]) if server else zenoh_config(connect=[DEFAULT_ENDPOINT])
    try:
        return zenoh.open(conf)
    except Exception as exc:  # noqa: BLE001 - zenoh raises its own error type
        raise PlanError(ErrorCode.INTERNAL, f"cannot open the Zenoh session: {exc}", {}) from exc


def _cell_id(args) -> str:
    if getattr(args, "cell_id", None):
        return args.cell_id
    from scancell.cell.config import load_cell
    from scancell.cell.errors import CellConfigError

    try:
        return load_cell(getattr(args, "cell", None)).cell_id
    except CellConfigError as exc:
        raise PlanError(ErrorCode.INVALID_REQUEST, str(exc), {"field": exc.field}) from exc


def _trust(args):
    """The public keys of the cell file given with --cell (an open cell has none)."""
    from scancell.cell.config import load_cell
    from scancell.cell.errors import CellConfigError
    from scancell.schemas.signing import TrustStore

    try:
        return TrustStore.of(load_cell(getattr(args, "cell", None)).trust)
    except CellConfigError as exc:
        raise PlanError(ErrorCode.INVALID_REQUEST, str(exc), {"field": exc.field}) from exc


def _signing_key(args):
    from scancell.schemas.signing import SigningKey

    from scancell.schemas.signing import passphrase_from

    if not getattr(args, "signing_key", None):
        return None
    try:
        fd = getattr(args, "passphrase_fd", None)
        return SigningKey.load(args.signing_key, passphrase_from(fd) if fd is not None else None)
    except (OSError, ValueError) as exc:
        raise PlanError(ErrorCode.INVALID_REQUEST, f"cannot load the signing key {args.signing_key}: {exc}",
                        {"field": "--signing-key"}) from exc


def cmd_serve(args) -> int:
    import signal
    import threading

    from scancell.service.adapters.zenoh_service import PlannerService

    cell = _load_cell(args.cell)
    if args.cell_id and args.cell_id != cell.cell_id:
        raise PlanError(ErrorCode.INVALID_REQUEST, f"--cell-id {args.cell_id} differs from the cell file's "
                        f"cell_id {cell.cell_id}", {"field": "--cell-id"})
    if not args.no_warmup:
        from scancell.service.planning.warmup import warm

        # before the session opens: nobody sees the planner (its liveliness token) until it is warm
        _info(f"warm: every kernel run once in {warm(cell):.1f} s")
    session = _session(args, server=True)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    from scancell.service.adapters.task_store import TaskStore

    state = Path(args.state) if args.state else Path(os.environ.get("XDG_STATE_HOME", Path.home() / ".local" / "state")) \
        / "scancell" / f"{cell.cell_id}.sqlite3"
    store = TaskStore(state)
    try:
        service = PlannerService(cell, session, workers=args.workers, queue=args.queue, log=_info, store=store,
                                 signer=_signing_key(args), start_from=args.start_from)
    except PlanError:
        session.close()
        raise
    _info("trust: " + (f"signing as the planner; operators {service.trust.operators}" if service.trust.enabled
                       else "open cell (no trust section): nothing is signed or verified"))
    _info(f"task state in {state} ({store.count()} tasks)")
    _info(f"scancell planner for cell '{cell.cell_id}' ready on {CellKeys(cell.cell_id).root}/planner/** "
          f"(workers {args.workers}, queue {args.queue})")
    while not stop.wait(0.2):
        pass
    _info(f"shutting down: draining for up to {args.drain_s:g} s")
    service.close(args.drain_s)
    session.close()
    store.close()
    _info(f"stopped: {service.counts}")
    return 0


def cmd_select(args) -> int:
    from scancell.schemas.transport.client import PlannerClient

    session = _session(args, server=False)
    try:
        client = PlannerClient(session, _cell_id(args), signer=_signing_key(args), trust=_trust(args))
        ok, doc = client.select(args.task_id, args.candidate, args.policy, args.operator, args.timeout)
    finally:
        session.close()
    if not ok:
        raise PlanError(ErrorCode(doc["code"]), doc["message"], doc.get("details"), doc.get("task_id"))
    _emit(doc)
    return 0


def cmd_watch(args) -> int:
    import time

    session = _session(args, server=False)
    keys = CellKeys(_cell_id(args))
    print(f"{'time':>12}  {'topic':<34} what", flush=True)

    def row(sample):
        key = keys.relative(sample.key_expr)
        try:
            d = json.loads(sample.payload.to_bytes())
        except ValueError:
            d = {}
        what = ""
        if key.startswith("planner/progress/"):
            best = d.get("best")
            what = f"{d.get('task_id')}: {d.get('stage')}"
            if d.get("generation") is not None:
                what += f" {d['generation']}/{d.get('generations')}"
            if best:
                what += f"  T {best[0]:.2f} s  jerk {best[1]:.1f}  E {best[2]:.1f} J"
            if d.get("code"):
                what += f"  {d['code']}: {d.get('message', '')[:60]}"
        elif key.startswith("pareto/"):
            c = d.get("candidates", [])
            r = d.get("recommended", 0)
            what = f"{d.get('task_id')}: {len(c)} candidates, recommended {r}"
            if c:
                what += f" (T {c[r]['time_s']:.2f} s)"
        elif key == "robot/trajectory":
            what = f"{d.get('trajectory_id')}: {d['knots'][-1]:.2f} s" if d.get("knots") else "trajectory"
        elif key == "robot/status":
            what = f"{d.get('state')} {d.get('trajectory_id') or ''} {100 * d.get('progress', 0):.0f}%"
            if d.get("reason"):
                what += f" {d['reason']}"
        elif key == "robot/joint_states":
            return
        else:
            what = f"{len(sample.payload.to_bytes())} bytes"
        print(f"{time.strftime('%H:%M:%S'):>12}  {key[:34]:<34} {what}", flush=True)

    sub = session.declare_subscriber(keys.all, row)
    t_end = None if args.duration is None else time.monotonic() + args.duration
    try:
        while t_end is None or time.monotonic() < t_end:
            time.sleep(0.1)
    except KeyboardInterrupt:
        pass
    finally:
        sub.undeclare()
        session.close()
    return 0


def cmd_plan(args) -> int:
    from scancell.service.planning import plan as planner
    from scancell.schemas.task import loads, parse

    try:
        payload = Path(args.task).read_bytes()
    except OSError as exc:
        raise PlanError(ErrorCode.INVALID_REQUEST, f"cannot read task file {args.task}: {exc.strerror}",
                        {"field": "(file)"}) from exc
    task = parse(loads(payload))
    if not args.local:
        return _plan_remote(args, payload, task)
    cell = _load_cell(args.cell)

    def progress(stage, info):
        if stage == "optimise" and "generation" in info and not info.get("best"):
            return
        if stage == "optimise" and "generation" in info and info.get("best"):
            b = info["best"]
            _info(f"  optimise: generation {info['generation']}/{info['generations']}: fastest {b[0]:.2f} s, "
                  f"smoothest {b[1]:.2f} deg/s³, least energy {b[2]:.1f} J")
        elif stage != "optimise" or "via_points" in info:
            _info(f"{stage.value}: {info}" if info else stage.value)

    try:
        result = planner.plan(task, cell, progress)
    except PlanError as exc:
        exc.task_id = exc.task_id or task.task_id
        raise
    doc = result.to_doc()
    if args.out:
        from scancell.service.reports.figures import write_figures

        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "plan.json").write_text(json.dumps(doc, indent=1, allow_nan=False))
        files = write_figures(result, cell, out, task)
        _info("wrote " + ", ".join(str(out / f) for f in ["plan.json", *files]))
    _emit(doc)
    return 0


OUTCOME_EXIT = {"scanned": 0, "executed": 0, "failed": 3, "refused": 4, "fault": 5}


def _plan_remote(args, payload: bytes, task) -> int:
    """Plan through the service and, unless --no-follow, follow the task's life to its end: the exit
    code says how it ended (0 done, 3 a contract error or TIMEOUT, 4 refused by the robot, 5 robot fault)."""
    from scancell.schemas.transport.client import PlannerClient

    session = _session(args, server=False)
    life = ("selected", "refused", "executed", "fault", "scanned")
    last_pct = [-1]

    def progress(d):
        stage = d.get("stage")
        if d.get("best"):
            b = d["best"]
            _info(f"  {stage}: generation {d.get('generation')}/{d.get('generations')}: fastest {b[0]:.2f} s, "
                  f"smoothest {b[1]:.2f} deg/s³, least energy {b[2]:.1f} J")
        elif stage == "executing":
            pct = int(100 * (d.get("progress") or 0.0))
            if pct // 10 != last_pct[0] // 10:
                last_pct[0] = pct
                _info(f"  executing {d.get('trajectory_id')}: {pct}%")
        elif stage in life:
            what = {"selected": f"candidate {d.get('candidate')} by {d.get('operator')}"
                                + (" (auto)" if d.get("auto") else "") + f" -> {d.get('trajectory_id')}",
                    "refused": f"by the robot: {d.get('message') or d.get('reason')}",
                    "fault": f"while executing: {d.get('message') or d.get('reason')}",
                    "executed": f"{d.get('trajectory_id')}",
                    "scanned": f"coverage {(d.get('quality') or {}).get('coverage', 0):.1%}"}[stage]
            _info(f"{stage}: {what}")
        elif stage == "failed" and d.get("code"):
            _info(f"failed: {d['code']}: {d.get('message', '')}")
        elif d.get("generation") is None:
            _info(f"{stage} ({d['elapsed_ms'] / 1e3:.1f} s)")

    client = PlannerClient(session, _cell_id(args), signer=_signing_key(args), trust=_trust(args))
    try:
        if args.no_follow:
            ok, doc = client.plan(payload, args.timeout, progress)
            final = None
        else:
            ok, doc, final = client.plan_and_follow(payload, args.timeout, progress)
    finally:
        session.close()
    if not ok:
        raise PlanError(ErrorCode(doc["code"]), doc["message"], doc.get("details"), doc.get("task_id"))
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "plan.json").write_text(json.dumps(doc, indent=1))
        if final is not None:
            (out / "outcome.json").write_text(json.dumps(final, indent=1))
    _emit(doc)
    if args.no_follow:
        return 0
    if final is None:
        _info(f"scancell plan: TIMEOUT: task {task.task_id} did not end within {args.timeout:g} s (planned; its "
              "selection or execution is still outstanding): follow it with `scancell watch`")
        return 3
    stage = final["stage"]
    if stage == "failed":
        _info(f"scancell plan: {final.get('code')}: {final.get('message')}")
    return OUTCOME_EXIT[stage]


def _add_plan(add):
    p = add("plan", "Plan a scan task (ScanTask JSON) and print the PlanResult: through the running service "
            "over Zenoh, or in this process with --local.", cmd_plan)
    p.add_argument("task", help="ScanTask JSON file (see examples/ and schemas/scan_task.schema.json)")
    p.add_argument("--local", action="store_true", help="run the pipeline in this process (no Zenoh)")
    p.add_argument("--out", help="also write plan.json (and with --local the joint, TCP and 3-D path plots) here")
    p.add_argument("--cell", help="cell YAML (default: the built-in default cell)")
    p.add_argument("--timeout", type=float, default=600.0, help="seconds to wait for the task to end (or for the "
                   "PlanResult with --no-follow)")
    p.add_argument("--no-follow", action="store_true", help="stop at the PlanResult instead of following the task's "
                   "selection, execution and scan (exit 0 done, 3 error/TIMEOUT, 4 refused by the robot, 5 fault)")
    _key_args(p, "the cell controller's Ed25519 key (controller.key from `scancell secure init`): signs the task; "
              "required when the cell's trust section has a controller key")
    _zenoh_args(p)


def _key_args(p, help_text: str) -> None:
    p.add_argument("--signing-key", metavar="FILE", help=help_text)
    p.add_argument("--passphrase-fd", type=int, metavar="N", help="read an encrypted key's passphrase from file "
                   "descriptor N (default: the SCANCELL_KEY_PASSPHRASE environment variable)")


def cmd_stop(args) -> int:
    """A protective stop, signed when a key is given (the robot obeys it either way)."""
    import time

    import zenoh

    from scancell.schemas.keys import CellKeys
    from scancell.schemas.messages import StopRequest

    key = _signing_key(args)
    operator = args.operator or (key.key_id.split(":", 1)[1] if key is not None and ":" in key.key_id else None)
    msg = StopRequest(time.time_ns(), operator, args.reason, "cli")
    session = _session(args, server=False)
    try:
        pub = session.declare_publisher(CellKeys(_cell_id(args)).robot_stop, priority=zenoh.Priority.REAL_TIME,
                                        congestion_control=zenoh.CongestionControl.BLOCK)
        deadline = time.monotonic() + args.wait
        while not pub.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.01)                       # a fresh session: until the robot's subscription is known
        if not pub.matching_status.matching:
            _info(f"no robot of cell '{_cell_id(args)}' is listening for stops (after {args.wait:g} s); sent anyway")
        pub.put(msg.to_wire(signer=key))
        pub.undeclare()
    finally:
        session.close()
    _info(f"stop sent to cell '{_cell_id(args)}'" + (f", signed by {key.key_id}" if key else ", unsigned"))
    return 0


def _add_stop(add):
    p = add("stop", "Protective stop: the robot brings the arm to rest within its limits.", cmd_stop)
    p.add_argument("--reason", help="why (recorded)")
    p.add_argument("--wait", type=float, default=5.0, help="seconds to wait for the robot's subscription")
    p.add_argument("--operator", help="who stops (default: the signing key's operator)")
    p.add_argument("--cell", help="cell YAML, for its cell_id")
    _key_args(p, "an operator's or the cell controller's Ed25519 key: signs the stop (it is obeyed unsigned "
              "too, and recorded as unsigned)")
    _zenoh_args(p)


def cmd_sim(args) -> int:
    import signal
    import threading

    cell = _load_cell(args.cell)
    session = _session(args, server=False if args.connect else True)
    parts: list = []
    which = ("robot", "scanner", "assembler") if args.component == "all" else (args.component,)
    if "robot" in which:
        from scancell.scanner_sim.robot import RobotSimulator

        replay_db = Path(args.replay_db) if args.replay_db else \
            Path(os.environ.get("XDG_STATE_HOME", Path.home() / ".local" / "state")) / "scancell" / \
            f"robot-{cell.cell_id}.sqlite3"
        parts.append(RobotSimulator(cell, session, rate_hz=args.rate_hz, speed=args.speed, log=_info,
                                    max_state_hz=args.max_state_hz or None, replay_db=str(replay_db)))
    if "scanner" in which:
        from scancell.scanner_sim.scanner import ScannerSimulator

        parts.append(ScannerSimulator(cell, session, seed=args.seed, log=_info))
    if "assembler" in which:
        from scancell.scanner_sim.assembler import Assembler

        parts.append(Assembler(cell, session, Path(args.out), log=_info))
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    _info(f"simulating {', '.join(which)} for cell '{cell.cell_id}' (speed x{args.speed:g})")
    while not stop.wait(0.2):
        pass
    for p in parts:
        p.close()
    session.close()
    return 0


def _wait_signal() -> None:
    import signal
    import threading

    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    while not stop.wait(0.2):
        pass


def cmd_router(args) -> int:
    import zenoh

    from scancell.schemas.transport.session import DEFAULT_ENDPOINT, zenoh_config

    if args.zenoh:
        conf = zenoh_config(config_file=args.zenoh)
        where = f"the endpoints of {args.zenoh}"
    else:
        conf = zenoh_config(listen=args.listen or [DEFAULT_ENDPOINT], mode="router")
        where = ", ".join(args.listen or [DEFAULT_ENDPOINT]) + " (open: no authentication, no access control)"
    try:
        session = zenoh.open(conf)
    except Exception as exc:  # noqa: BLE001 - zenoh raises its own error type
        raise PlanError(ErrorCode.INVALID_REQUEST, f"cannot start the router: {exc}", {"field": "--zenoh"}) from exc
    _info(f"zenoh router listening on {where}")
    _wait_signal()
    session.close()
    return 0


def cmd_record(args) -> int:
    from scancell.service.recorder import Recorder

    cell = _load_cell(args.cell)
    session = _session(args, server=False if args.connect else True)
    rec = Recorder(cell, session, Path(args.out), log=_info, chunk_s=args.chunk_s, cell_id=args.cell_id)
    _info(f"recording {CellKeys(cell.cell_id).all} to {rec.mcap.path}")
    _wait_signal()
    rec.close()
    session.close()
    _info(f"wrote {', '.join(str(p) for p in rec.mcap.files)} ({rec.mcap.count} messages)")
    return 0


def cmd_audit(args) -> int:
    from scancell.service import audit

    if not Path(args.file).is_file():
        raise PlanError(ErrorCode.INVALID_REQUEST, f"no such recording: {args.file}", {"field": "file"})
    trust = _trust(args) if args.cell else None
    text, chain = audit.report(args.file, args.task, trust)
    if args.json:
        _emit(chain)
    else:
        print(text, flush=True)
    return 0 if chain["integrity"].startswith("OK") and chain["authenticity"]["ok"] else 5


def cmd_demo(args) -> int:
    from scancell.service import demo

    summary = demo.run(Path(args.out), operator=args.operator, population=args.population,
                       generations=args.generations, speed=args.speed, log=_info, secure=not args.insecure,
                       cells=args.cells, hold=_wait_signal, task_path=Path(args.task) if args.task else None)
    _emit(summary)
    return 0


def _add_service(add):
    p = add("serve", "Run the planning service on Zenoh (embedded default: a loopback peer on "
            "tcp/127.0.0.1:7447, multicast scouting off).", cmd_serve)
    p.add_argument("--cell", help="cell YAML (default: the built-in default cell)")
    p.add_argument("--workers", type=int, default=2, help="planning threads")
    p.add_argument("--queue", type=int, default=2, help="tasks waiting beyond the workers before BUSY")
    p.add_argument("--drain-s", type=float, default=30.0, help="on SIGTERM, how long running tasks may finish")
    p.add_argument("--no-warmup", action="store_true", help="declare the planner at once; by default it first "
                   "plans a tiny task, so that the first real task runs as fast as the later ones")
    p.add_argument("--state", metavar="FILE.sqlite3", help="durable task state (default: "
                   "$XDG_STATE_HOME/scancell/<cell_id>.sqlite3); a task is answered and executed once across restarts")
    _key_args(p, "the planner's Ed25519 key (required when the cell file has a trust section; from "
              "`scancell secure init`)")
    p.add_argument("--start-from", choices=("arm", "task"), default="arm",
                   help="arm (default): a task without start_joints is planned from the robot's latest joint state "
                   "and a selection is refused unless the arm is where its plan starts; task: plan from the task "
                   "alone (its first via-point, or home), for a planning station without an arm")
    _zenoh_args(p)
    p = add("select", "Choose a candidate of a planned task; the verified trajectory goes to the robot.", cmd_select)
    p.add_argument("task_id")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--candidate", type=int)
    g.add_argument("--policy", choices=("knee", "min_time", "min_jerk", "min_energy"))
    p.add_argument("--operator", default=None, help="who chooses (recorded in the audit trail)")
    p.add_argument("--timeout", type=float, default=60.0)
    p.add_argument("--cell", help="cell YAML, for its cell_id and its trust section")
    _key_args(p, "the operator's Ed25519 key: signs the selection (required when the cell has a trust section; "
              "the operator is the key's owner)")
    _zenoh_args(p)
    p = add("sim", "Run the simulated hardware: the EC66 controller, the laser scanner, the point-cloud "
            "assembler, or all three.", cmd_sim)
    p.add_argument("component", choices=("robot", "scanner", "assembler", "all"))
    p.add_argument("--speed", type=float, default=1.0, help="simulated time per wall-clock second")
    p.add_argument("--rate-hz", type=float, default=250.0, help="controller rate of the robot")
    p.add_argument("--max-state-hz", type=float, default=500.0,
                   help="cap on the joint-state stream in wall-clock time when --speed makes the controller "
                        "faster (0: every tick); the scanner poses exposures from the trajectory, not the stream")
    p.add_argument("--seed", type=int, default=0, help="scanner noise seed")
    p.add_argument("--out", default="out/clouds", help="where the assembler writes PLY and quality files")
    p.add_argument("--replay-db", metavar="FILE", help="the robot's memory of accepted trajectories, kept across "
                   "restarts (default: $XDG_STATE_HOME/scancell/robot-<cell_id>.sqlite3)")
    p.add_argument("--cell", help="cell YAML (default: the built-in default cell)")
    _zenoh_args(p)
    p = add("router", "Run a Zenoh router (the Python binding in router mode) for a multi-process cell.", cmd_router)
    g = p.add_mutually_exclusive_group()
    g.add_argument("--listen", metavar="ENDPOINT", action="append", help="default tcp/127.0.0.1:7447")
    g.add_argument("--zenoh", metavar="CONFIG.json5", help="the router configuration (`scancell secure init` writes "
                   "one with accounts, TLS and the access-control allow-list)")
    p = add("record", "Record every message of a cell to MCAP (JSON schemas, Foxglove point clouds and frames).",
            cmd_record)
    p.add_argument("--out", default="out/recordings", help="directory of the MCAP files")
    p.add_argument("--chunk-s", type=float, default=1.0, help="close and flush a chunk at least this often")
    p.add_argument("--cell", help="cell YAML (default: the built-in default cell)")
    _zenoh_args(p)
    p = add("audit", "Audit an MCAP recording: a task's request, front, selection, trajectory, execution, scan "
            "quality, and the file's integrity.", cmd_audit)
    p.add_argument("file")
    p.add_argument("--task", help="task id (default: the last task recorded)")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.add_argument("--cell", help="cell YAML whose trust section verifies the signatures (default: the "
                   "cell description in the recording)")
    p = add("demo", "The whole cell in one command: planner, simulators, assembler and recorder on a loopback "
            "Zenoh network; plans, executes and scans the example task and writes a report.", cmd_demo)
    p.add_argument("--out", default="out/demo")
    p.add_argument("--operator", action="store_true", help="an operator chooses: opens the operator console (its URL "
                   "and the password generated for the run are printed) instead of auto-selecting; after the scan the "
                   "cell keeps running for the operator until Ctrl-C, then the report is written")
    p.add_argument("--population", type=int, help="NSGA-II population (default: the cell's)")
    p.add_argument("--generations", type=int, help="NSGA-II generations (default: the cell's)")
    p.add_argument("--speed", type=float, default=20.0, help="simulation speed factor")
    p.add_argument("--task", help="a ScanTask JSON file to run instead of the embedded example (door panel), e.g. "
                   "examples/scan_housing.json: the housing scanned on its top, walls and flange")
    p.add_argument("--cells", type=int, choices=(1, 2), default=1, help="2: a second cell (cell/cells/cell2.yaml, "
                   "the plate on its own pose) on the same router, planned, executed and scanned at the same time; "
                   "each cell's files in OUT/<cell_id>")
    p.add_argument("--insecure", action="store_true", help="run the cell open (no accounts, access control or "
                   "signatures) instead of with generated credentials")
    p = add("watch", "Live view of planning progress, Pareto fronts, trajectories and robot status.", cmd_watch)
    p.add_argument("--duration", type=float, help="stop after this many seconds (default: until Ctrl-C)")
    p.add_argument("--cell", help="cell YAML, for its cell_id")
    _zenoh_args(p)


def _add_paper(add):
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

    cell = _load_cell(args.cell)
    seconds = warm(cell)
    _info(f"warm: a tiny scan task planned in {seconds:.1f} s; numba's kernels are in its cache")
    _emit({"warmup_s": seconds})
    return 0


def _add_warmup(add):
    p = add("warmup", "Plan a tiny scan task once so numba's kernels are compiled and cached (run at image "
            "build: the first real task then starts warm).", cmd_warmup)
    p.add_argument("--cell", help="cell YAML (default: the built-in default cell)")


def cmd_secure_init(args) -> int:
    from scancell.cell.config import DEFAULT_CELL, read_yaml
    from scancell.service import security

    files = [Path(c) for c in (args.cell or [str(DEFAULT_CELL)])]
    cells: list[tuple[dict, Path | None]] = []
    for f in files:
        _load_cell(str(f))                     # a cell file that does not load is refused before anything is written
        cells.append((read_yaml(f), f.parent))
    ids = [d["cell_id"] for d, _ in cells]
    if len(set(ids)) != len(ids):
        raise PlanError(ErrorCode.INVALID_REQUEST, f"two cell files share a cell_id: {ids}", {"field": "--cell"})
    if args.if_missing and (Path(args.out) / "router.json5").is_file():
        _info(f"{args.out} already holds a secure configuration; left as it is")
        _emit({"root": str(Path(args.out).resolve()), "router": str(Path(args.out).resolve() / "router.json5"),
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
    _info(f"wrote the secure configuration of {', '.join(ids)} to {b.root} (keep it private)")
    _emit({"root": str(b.root), "router": str(b.router), "tls": b.tls, "listen": list(b.listen),
           "connect": list(b.connect),
           "cells": {c: {"cell_file": str(b.cell_file(c)), "planner_key": str(b.planner_key(c)),
                         "controller_key": str(b.controller_key(c)),
                         "roles": {r: str(b.config(c, r)) for r in security.ROLES},
                         "operator_keys": {n: str(b.operator_key(c, n)) for n in (args.operator or ["operator"])}}
                     for c in ids}})
    return 0


def _add_secure(add):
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


def cmd_foxglove(args) -> int:
    from scancell.service.foxglove.live import LiveView

    cell = _load_cell(args.cell)
    host, _, port = args.ws.rpartition(":")
    if not host or not port.isdigit():
        raise PlanError(ErrorCode.INVALID_REQUEST, f"--ws {args.ws!r} is not HOST:PORT", {"field": "--ws"})
    session = _session(args, server=False)
    view = LiveView(cell, session, host, int(port), log=_info)
    _info(f"Foxglove live view of cell '{cell.cell_id}' on ws://{host}:{view.port} (open it in Foxglove: "
          "Open connection, Foxglove WebSocket); read-only: select in the console or with `scancell select`")
    _wait_signal()
    view.close()
    session.close()
    return 0


def _add_foxglove(add):
    p = add("foxglove", "Live view: Foxglove's WebSocket server bridging the cell (contract messages, the moving "
            "URDF frames, the scene, paths, clouds), read-only: it offers no service and signs nothing.", cmd_foxglove)
    p.add_argument("--ws", default="127.0.0.1:8765", metavar="HOST:PORT", help="where Foxglove connects "
                   "(port 0: any free port)")
    p.add_argument("--cell", help="cell YAML, for its cell_id, its scene and its trust section")
    _zenoh_args(p)


def cmd_console(args) -> int:
    from scancell.service.console.server import ConsoleServer

    cell = _load_cell(args.cell)
    host, _, port = args.listen.rpartition(":")
    if not host or not port.isdigit():
        raise PlanError(ErrorCode.INVALID_REQUEST, f"--listen {args.listen!r} is not HOST:PORT", {"field": "--listen"})
    accounts = Path(args.accounts) if args.accounts else (Path(args.cell).parent / "console_accounts.yaml"
                                                          if args.cell else None)
    if accounts is None or not accounts.exists():
        raise PlanError(ErrorCode.INVALID_REQUEST, f"no console accounts file ({accounts or '--accounts'}): create one "
                        "with `scancell console-account FILE NAME` and pass it as --accounts FILE",
                        {"field": "--accounts"})
    args.listen = None                 # the console's --listen is its web address, not a Zenoh endpoint
    session = _session(args, server=False)
    try:
        if bool(args.tls_cert) != bool(args.tls_key):
            raise PlanError(ErrorCode.INVALID_REQUEST, "give both --tls-cert and --tls-key", {"field": "--tls-key"})
        server = ConsoleServer(cell, session, accounts, host, int(port), args.data or (), args.recordings, log=_info,
                               tls=(args.tls_cert, args.tls_key) if args.tls_cert else None)
    except OSError as exc:
        session.close()
        raise PlanError(ErrorCode.INVALID_REQUEST, str(exc), {"field": "--listen"}) from exc
    except PlanError:
        session.close()
        raise
    _info(f"operator console of cell '{cell.cell_id}' on {server.url} (accounts {accounts}; "
          + ("selections are signed by the logged-in operator's key)" if server.link.trust.enabled
             else "an open cell: selections name the logged-in operator)"))
    _emit({"url": server.url, "cell_id": cell.cell_id})
    _wait_signal()
    server.close()
    session.close()
    return 0


def cmd_console_account(args) -> int:
    import getpass

    from scancell.service.console.accounts import set_password

    if args.password_stdin:
        password = sys.stdin.readline().rstrip("\n")
    else:
        password = getpass.getpass(f"password for {args.name}: ")
        if getpass.getpass("again: ") != password:
            raise PlanError(ErrorCode.INVALID_REQUEST, "the two passwords differ", {"field": "password"})
    set_password(args.file, args.name, password, args.signing_key)
    _emit({"accounts": str(Path(args.file).resolve()), "operator": args.name})
    return 0


def _add_console(add):
    p = add("console", "The operator console: a web page with the cell's tasks, their Pareto fronts, candidate "
            "previews, selection, execution and scan quality.", cmd_console)
    p.add_argument("--listen", default="127.0.0.1:8080", metavar="HOST:PORT", help="the page's address (port 0: any)")
    p.add_argument("--cell", help="cell YAML, for its cell_id, its part and its trust section")
    p.add_argument("--accounts", metavar="FILE", help="operator accounts (default: console_accounts.yaml beside the "
                   "cell file; `scancell console-account` writes it)")
    p.add_argument("--data", metavar="DIR", action="append", help="a folder whose files (clouds, recordings) the "
                   "page may link to (repeatable)")
    p.add_argument("--recordings", metavar="DIR", help="the recorder's folder, for the recording link and the audit")
    p.add_argument("--tls-cert", metavar="PEM", help="serve the page over HTTPS with this certificate (and --tls-key)")
    p.add_argument("--tls-key", metavar="PEM", help="the certificate's private key")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--zenoh", metavar="CONFIG.json5", help="a Zenoh configuration file (the operator role's)")
    g.add_argument("--connect", metavar="ENDPOINT", action="append", help="the cell's router, e.g. tcp/10.0.0.5:7447")
    p.add_argument("--cell-id", help=argparse.SUPPRESS)
    p = add("console-account", "Add an operator account to a console accounts file, or change its password "
            "(scrypt-hashed; read from the terminal, or one line of stdin with --password-stdin).", cmd_console_account)
    p.add_argument("file", help="the accounts YAML (created owner-only if missing)")
    p.add_argument("name", help="the operator's name (in a cell with keys: the name of its operator key)")
    p.add_argument("--signing-key", metavar="FILE", help="the operator's Ed25519 key from `scancell secure init` "
                   "(relative to the accounts file's folder, or absolute)")
    p.add_argument("--password-stdin", action="store_true", help="read the password from stdin")


def cmd_ros2(args) -> int:
    from scancell.service.ros2 import KEYS, Mirror

    cell_id = _cell_id(args)
    session = _session(args, server=False)
    mirror = Mirror(cell_id, session, log=_info)
    _info(f"mirroring cell '{cell_id}' for ROS 2: " + ", ".join(f"{t} on {k.format(cell=cell_id)}"
                                                              for t, k in KEYS.items())
          + " (run zenoh-bridge-ros2dds on the same Zenoh network to see them as ROS 2 topics)")
    _wait_signal()
    mirror.close()
    session.close()
    _info(f"mirrored {mirror.counts}")
    return 0


def _add_ros2(add):
    p = add("ros2", "Republish the cell's joint states and trajectories as ROS 2 sensor_msgs/JointState and "
            "trajectory_msgs/JointTrajectory (CDR) for a zenoh-bridge-ros2dds next to it.", cmd_ros2)
    p.add_argument("--cell", help="cell YAML, for its cell_id")
    _zenoh_args(p)


def _extra_commands():
    """Subcommands of later pipeline stages register here."""
    return [_add_paper, _add_plan, _add_stop, _add_service, _add_warmup, _add_secure, _add_foxglove, _add_ros2, _add_console]


def main(argv: list[str] | None = None) -> int:
    rc = _main(argv)
    if "ompl" in sys.modules:
        # OMPL's nanobind bindings report their module-level objects as leaks at interpreter exit;
        # the work is done and flushed, so leave without the teardown noise.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(rc)
    return rc


def _main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except PlanError as exc:
        _emit(exc.to_dict())
        _info(f"scancell {args.command}: {exc.code.value}: {exc.message}")
        return 3
    except KeyboardInterrupt:
        _info("interrupted")
        return 130
    except BrokenPipeError:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141


if __name__ == "__main__":
    sys.exit(main())
