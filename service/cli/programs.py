"""The cell's other programs: the simulated hardware, the router, the recorder and its audit, the
demo, the Foxglove bridge, the operator console and the ROS 2 bridge."""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

from scancell.schemas.errors import ErrorCode, PlanError
from scancell.schemas.keys import CellKeys
from scancell.service.cli.common import (
    cell_id_of,
    emit,
    host_port,
    key_args,
    load_cell,
    open_session,
    say,
    trust_of,
    wait_signal,
    zenoh_args,
)
from scancell.service.cli.planner import cmd_select, cmd_serve, cmd_watch


def _replay_db(args, cell) -> Path:
    return Path(args.replay_db) if args.replay_db else \
        Path(os.environ.get("XDG_STATE_HOME", Path.home() / ".local" / "state")) / "scancell" / \
        f"robot-{cell.cell_id}.sqlite3"


def _sim_vendor(args, cell) -> int:
    """The simulated EC66 behind Elite's own protocol (no Zenoh: ``scancell robot ec66`` is its robot role)."""
    from scancell.scanner_sim.ec_controller import EliteControllerSim

    cfg = cell.config.controller
    sim = EliteControllerSim(cell, host=args.host or "127.0.0.1", cmd_port=args.cmd_port or cfg.cmd_port,
                             monitor_port=args.monitor_port or cfg.monitor_port, log=say)
    say(f"simulated EC66 controller (Elite protocol): commands on {sim.host}:{sim.cmd_port}, monitor on "
        f"{sim.host}:{sim.monitor_port}")
    wait_signal()
    sim.close()
    return 0


def cmd_robot(args) -> int:
    """``scancell robot ec66``: the cell's robot role for an Elite EC66 controller."""
    from dataclasses import replace

    from scancell.robot.ec66 import EC66Robot, with_endpoint
    from scancell.robot.elite_client import LinkLost

    cell = load_cell(args.cell)
    cfg = with_endpoint(cell.config.controller, args.host, args.cmd_port, args.monitor_port)
    if args.monitor_timeout_periods:
        cfg = replace(cfg, monitor_timeout_periods=args.monitor_timeout_periods)
    session = open_session(args, server=not args.connect)
    try:
        robot = EC66Robot(cell, session, cfg, speed_scale=args.speed_scale, replay_db=str(_replay_db(args, cell)),
                          log=say)
    except LinkLost as exc:
        session.close()
        emit({"code": "UNREACHABLE", "message": f"{exc}: check the controller's address (--host), that it is on "
              "and in remote mode, and that ports 8055/8056 are open", "details": {"host": cfg.host}})
        return 3
    say(f"robot role for cell '{cell.cell_id}' on the EC66 at {cfg.host} (period {cfg.period_ms} ms, lookahead "
        f"{cfg.lookahead_ms} ms" + (f", dry run at x{args.speed_scale:g} speed" if args.speed_scale != 1 else "") + ")")
    wait_signal()
    robot.close()
    session.close()
    return 0


def cmd_sim(args) -> int:
    import signal
    import threading

    cell = load_cell(args.cell)
    if args.vendor_protocol:
        if args.component != "robot":
            raise SystemExit("--vendor-protocol simulates the robot's controller: use `scancell sim robot "
                             "--vendor-protocol`")
        return _sim_vendor(args, cell)
    session = open_session(args, server=not args.connect)
    parts: list = []
    which = ("robot", "scanner", "assembler") if args.component == "all" else (args.component,)
    if "robot" in which:
        from scancell.scanner_sim.robot import RobotSimulator

        parts.append(RobotSimulator(cell, session, rate_hz=args.rate_hz, speed=args.speed, log=say,
                                    max_state_hz=args.max_state_hz or None, replay_db=str(_replay_db(args, cell))))
    if "scanner" in which:
        from scancell.scanner_sim.scanner import ScannerSimulator

        built = None
        if args.as_built is not None:
            from scancell.scanner_sim import as_built

            built = as_built.seeded(cell, args.as_built)
            say(f"scanner: the part as built (seed {args.as_built}): "
                + ", ".join(f"{d.kind} {d.depth_m * 1e3:.2f} mm deep, {d.diameter_m * 1e3:.0f} mm across at "
                            f"{np.round(d.center_P * 1e3, 1).tolist()} mm" for d in built.defects)
                + f"; placed {np.round(built.X_PA[:2, 3] * 1e3, 2).tolist()} mm off")
        parts.append(ScannerSimulator(cell, session, seed=args.seed, log=say, as_built=built))
    if "assembler" in which:
        from scancell.scanner_sim.assembler import Assembler

        parts.append(Assembler(cell, session, Path(args.out), log=say))
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    say(f"simulating {', '.join(which)} for cell '{cell.cell_id}' (speed x{args.speed:g})")
    while not stop.wait(0.2):
        pass
    for p in parts:
        p.close()
    session.close()
    return 0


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
    say(f"zenoh router listening on {where}")
    wait_signal()
    session.close()
    return 0


def cmd_record(args) -> int:
    from scancell.service.recorder import Recorder

    cell = load_cell(args.cell)
    session = open_session(args, server=not args.connect)
    rec = Recorder(cell, session, Path(args.out), log=say, chunk_s=args.chunk_s, cell_id=args.cell_id)
    say(f"recording {CellKeys(cell.cell_id).all} to {rec.mcap.path}")
    wait_signal()
    rec.close()
    session.close()
    say(f"wrote {', '.join(str(p) for p in rec.mcap.files)} ({rec.mcap.count} messages)")
    return 0


def cmd_audit(args) -> int:
    from scancell.service import audit

    if not Path(args.file).is_file():
        raise PlanError(ErrorCode.INVALID_REQUEST, f"no such recording: {args.file}", {"field": "file"})
    trust = trust_of(args) if args.cell else None
    text, chain = audit.report(args.file, args.task, trust)
    if args.json:
        emit(chain)
    else:
        print(text, flush=True)
    return 0 if chain["integrity"].startswith("OK") and chain["authenticity"]["ok"] else 5


def cmd_demo(args) -> int:
    from scancell.service import demo

    summary = demo.run(Path(args.out), operator=args.operator, population=args.population,
                       generations=args.generations, speed=args.speed, log=say, secure=not args.insecure,
                       cells=args.cells, hold=wait_signal, task_path=Path(args.task) if args.task else None,
                       as_built=args.as_built, robot=args.robot)
    emit(summary)
    return 0


def add_service(add):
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
    key_args(p, "the planner's Ed25519 key (required when the cell file has a trust section; from "
              "`scancell secure init`)")
    p.add_argument("--start-from", choices=("arm", "task"), default="arm",
                   help="arm (default): a task without start_joints is planned from the robot's latest joint state "
                   "and a selection is refused unless the arm is where its plan starts; task: plan from the task "
                   "alone (its first via-point, or home), for a planning station without an arm")
    zenoh_args(p)
    p = add("select", "Choose a candidate of a planned task; the verified trajectory goes to the robot.", cmd_select)
    p.add_argument("task_id")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--candidate", type=int)
    g.add_argument("--policy", choices=("knee", "min_time", "min_jerk", "min_energy"))
    p.add_argument("--operator", default=None, help="who chooses (recorded in the audit trail)")
    p.add_argument("--timeout", type=float, default=60.0)
    p.add_argument("--cell", help="cell YAML, for its cell_id and its trust section")
    key_args(p, "the operator's Ed25519 key: signs the selection (required when the cell has a trust section; "
              "the operator is the key's owner)")
    zenoh_args(p)
    p = add("sim", "Run the simulated hardware: the EC66 controller, the laser scanner, the point-cloud "
            "assembler, or all three.", cmd_sim)
    p.add_argument("component", choices=("robot", "scanner", "assembler", "all"))
    p.add_argument("--speed", type=float, default=1.0, help="simulated time per wall-clock second")
    p.add_argument("--rate-hz", type=float, default=250.0, help="controller rate of the robot")
    p.add_argument("--max-state-hz", type=float, default=500.0,
                   help="cap on the joint-state stream in wall-clock time when --speed makes the controller "
                        "faster (0: every tick); the scanner poses exposures from the trajectory, not the stream")
    p.add_argument("--seed", type=int, default=0, help="scanner noise seed")
    p.add_argument("--as-built", type=int, metavar="SEED", help="scan the part as built: seeded dents and bumps and "
                   "a placement error (scanner_sim/as_built.py); the planner never sees it")
    p.add_argument("--out", default="out/clouds", help="where the assembler writes PLY and quality files")
    p.add_argument("--replay-db", metavar="FILE", help="the robot's memory of accepted trajectories, kept across "
                   "restarts (default: $XDG_STATE_HOME/scancell/robot-<cell_id>.sqlite3)")
    p.add_argument("--vendor-protocol", action="store_true", help="robot only: the simulated EC66 behind Elite's own "
                   "protocol (JSON-RPC commands, the 8 ms monitor stream) instead of on Zenoh; drive it with "
                   "`scancell robot ec66 --host 127.0.0.1`")
    p.add_argument("--host", help="--vendor-protocol: the address to serve on (default 127.0.0.1)")
    p.add_argument("--cmd-port", type=int, help="--vendor-protocol: the command port (default: the cell's, 8055)")
    p.add_argument("--monitor-port", type=int, help="--vendor-protocol: the monitor port (default: the cell's, 8056)")
    p.add_argument("--cell", help="cell YAML (default: the built-in default cell)")
    zenoh_args(p)
    p = add("robot", "The cell's robot role on a real arm controller: `robot ec66` drives an Elite EC66 through its "
            "own protocol (transparent transmission), after every check the simulated arm applies.", cmd_robot)
    p.add_argument("controller", choices=("ec66",))
    p.add_argument("--host", help="the controller's address (default: the cell's robot.controller.host)")
    p.add_argument("--cmd-port", type=int, help="its JSON-RPC port (default: the cell's, 8055)")
    p.add_argument("--monitor-port", type=int, help="its monitor port (default: the cell's, 8056)")
    p.add_argument("--monitor-timeout-periods", type=int, help="monitor periods (8 ms) without a packet that make a "
                   "lost link (default: the cell's, 3; more when the controller is simulated on a busy machine)")
    p.add_argument("--speed-scale", type=float, default=1.0, help="a dry run: every trajectory slowed to this "
                   "fraction of its speed (time scaled by 1/S, verified again), e.g. 0.1 for commissioning")
    p.add_argument("--replay-db", metavar="FILE", help="the robot's memory of accepted trajectories, kept across "
                   "restarts (default: $XDG_STATE_HOME/scancell/robot-<cell_id>.sqlite3)")
    p.add_argument("--cell", help="cell YAML (default: the built-in default cell)")
    zenoh_args(p)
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
    zenoh_args(p)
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
    p.add_argument("--as-built", type=int, metavar="SEED", help="the scanner scans the part as built (seeded dents "
                   "and bumps, a placement error): the report gives the deviation map, the defects and the verdict")
    p.add_argument("--robot", choices=("sim", "ec66"), default="sim", help="ec66: the arm is the simulated EC66 "
                   "behind Elite's own protocol, driven by the real adapter (`scancell robot ec66`) in real time "
                   "(--speed then applies to nothing: a controller runs at its own clock)")
    p = add("watch", "Live view of planning progress, Pareto fronts, trajectories and robot status.", cmd_watch)
    p.add_argument("--duration", type=float, help="stop after this many seconds (default: until Ctrl-C)")
    p.add_argument("--cell", help="cell YAML, for its cell_id")
    p.add_argument("--quiet-s", type=float, default=10.0, help="say so when nothing arrives for this long")
    zenoh_args(p)


def cmd_foxglove(args) -> int:
    from scancell.service.foxglove.live import LiveView

    cell = load_cell(args.cell)
    host, port = host_port(args.ws, "--ws")
    session = open_session(args, server=False)
    view = LiveView(cell, session, host, port, log=say)
    say(f"Foxglove live view of cell '{cell.cell_id}' on ws://{host}:{view.port} (open it in Foxglove: "
        "Open connection, Foxglove WebSocket); read-only: select in the console or with `scancell select`")
    wait_signal()
    view.close()
    session.close()
    return 0


def add_foxglove(add):
    p = add("foxglove", "Live view: Foxglove's WebSocket server bridging the cell (contract messages, the moving "
            "URDF frames, the scene, paths, clouds), read-only: it offers no service and signs nothing.", cmd_foxglove)
    p.add_argument("--ws", default="127.0.0.1:8765", metavar="HOST:PORT", help="where Foxglove connects "
                   "(port 0: any free port)")
    p.add_argument("--cell", help="cell YAML, for its cell_id, its scene and its trust section")
    zenoh_args(p)


def cmd_console(args) -> int:
    from scancell.service.console.server import ConsoleServer

    cell = load_cell(args.cell)
    host, port = host_port(args.listen, "--listen")
    accounts = Path(args.accounts) if args.accounts else (Path(args.cell).parent / "console_accounts.yaml"
                                                          if args.cell else None)
    if accounts is None or not accounts.exists():
        raise PlanError(ErrorCode.INVALID_REQUEST, f"no console accounts file ({accounts or '--accounts'}): create one "
                        "with `scancell console-account FILE NAME` and pass it as --accounts FILE",
                        {"field": "--accounts"})
    args.listen = None                 # the console's --listen is its web address, not a Zenoh endpoint
    session = open_session(args, server=False)
    try:
        if bool(args.tls_cert) != bool(args.tls_key):
            raise PlanError(ErrorCode.INVALID_REQUEST, "give both --tls-cert and --tls-key", {"field": "--tls-key"})
        server = ConsoleServer(cell, session, accounts, host, port, args.data or (), args.recordings, log=say,
                               tls=(args.tls_cert, args.tls_key) if args.tls_cert else None)
    except OSError as exc:
        session.close()
        raise PlanError(ErrorCode.INVALID_REQUEST, str(exc), {"field": "--listen"}) from exc
    except PlanError:
        session.close()
        raise
    say(f"operator console of cell '{cell.cell_id}' on {server.url} (accounts {accounts}; "
        + ("selections are signed by the logged-in operator's key)" if server.link.trust.enabled
           else "an open cell: selections name the logged-in operator)"))
    emit({"url": server.url, "cell_id": cell.cell_id})
    wait_signal()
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
    emit({"accounts": str(Path(args.file).resolve()), "operator": args.name})
    return 0


def add_console(add):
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
    import threading

    from scancell.service.ros2 import KEYS, Mirror

    cell_id = cell_id_of(args)
    session = open_session(args, server=False)
    mirror = Mirror(cell_id, session, log=say)
    say(f"mirroring cell '{cell_id}' for ROS 2: " + ", ".join(f"{t} on {k.format(cell=cell_id)}"
                                                              for t, k in KEYS.items())
          + " (run zenoh-bridge-ros2dds on the same Zenoh network to see them as ROS 2 topics)")
    done = threading.Event()
    threading.Thread(target=mirror.watch, args=(done, args.quiet_s, say), daemon=True).start()
    wait_signal()
    done.set()
    mirror.close()
    session.close()
    say(f"mirrored {mirror.counts}")
    return 0


def add_ros2(add):
    p = add("ros2", "Republish the cell's joint states and trajectories as ROS 2 sensor_msgs/JointState and "
            "trajectory_msgs/JointTrajectory (CDR) for a zenoh-bridge-ros2dds next to it.", cmd_ros2)
    p.add_argument("--cell", help="cell YAML, for its cell_id")
    zenoh_args(p)
