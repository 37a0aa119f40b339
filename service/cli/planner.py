"""Commands that speak to the planner: serve it, send it a task, select, watch, stop."""
from __future__ import annotations

import json
import os
from pathlib import Path

from scancell.schemas.errors import ErrorCode, PlanError
from scancell.schemas.keys import CellKeys, channel
from scancell.service.cli.common import (
    cell_id_of,
    emit,
    key_args,
    load_cell,
    open_session,
    say,
    signing_key_of,
    trust_of,
    zenoh_args,
)


def cmd_serve(args) -> int:
    import signal
    import threading

    from scancell.service.adapters.zenoh_service import PlannerService

    cell = load_cell(args.cell)
    if args.cell_id and args.cell_id != cell.cell_id:
        raise PlanError(ErrorCode.INVALID_REQUEST, f"--cell-id {args.cell_id} differs from the cell file's "
                        f"cell_id {cell.cell_id}", {"field": "--cell-id"})
    if not args.no_warmup:
        from scancell.service.planning.warmup import warm

        # before the session opens: nobody sees the planner (its liveliness token) until it is warm
        say(f"warm: every kernel run once in {warm(cell):.1f} s")
    session = open_session(args, server=True)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    from scancell.service.adapters.task_store import TaskStore

    state = Path(args.state) if args.state else Path(os.environ.get("XDG_STATE_HOME", Path.home() / ".local" / "state")) \
        / "scancell" / f"{cell.cell_id}.sqlite3"
    store = TaskStore(state)
    try:
        service = PlannerService(cell, session, workers=args.workers, queue=args.queue, log=say, store=store,
                                 signer=signing_key_of(args), start_from=args.start_from)
    except PlanError:
        session.close()
        raise
    say("trust: " + (f"signing as the planner; operators {service.trust.operators}" if service.trust.enabled
                     else "open cell (no trust section): nothing is signed or verified"))
    say(f"task state in {state} ({store.count()} tasks)")
    say(f"scancell planner for cell '{cell.cell_id}' ready on {CellKeys(cell.cell_id).root}/planner/** "
        f"(workers {args.workers}, queue {args.queue})")
    while not stop.wait(0.2):
        pass
    say(f"shutting down: draining for up to {args.drain_s:g} s")
    service.close(args.drain_s)
    session.close()
    store.close()
    say(f"stopped: {service.counts}")
    return 0


def cmd_select(args) -> int:
    from scancell.schemas.transport.client import PlannerClient

    session = open_session(args, server=False)
    try:
        client = PlannerClient(session, cell_id_of(args), signer=signing_key_of(args), trust=trust_of(args))
        ok, doc = client.select(args.task_id, args.candidate, args.policy, args.operator, args.timeout)
    finally:
        session.close()
    if not ok:
        raise PlanError(ErrorCode(doc["code"]), doc["message"], doc.get("details"), doc.get("task_id"))
    emit(doc)
    return 0


def cmd_watch(args) -> int:
    import time

    session = open_session(args, server=False)
    keys = CellKeys(cell_id_of(args))
    print(f"{'time':>12}  {'topic':<34} what", flush=True)

    def row(sample):
        key = keys.relative(sample.key_expr)
        try:
            d = json.loads(sample.payload.to_bytes())
        except ValueError:
            d = {}
        what = ""
        ch = channel(key)
        kind = None if ch is None else ch.schema
        if kind == "plan_progress":
            best = d.get("best")
            what = f"{d.get('task_id')}: {d.get('stage')}"
            if d.get("generation") is not None:
                what += f" {d['generation']}/{d.get('generations')}"
            if best:
                what += f"  T {best[0]:.2f} s  jerk {best[1]:.1f}  E {best[2]:.1f} J"
            if d.get("code"):
                what += f"  {d['code']}: {d.get('message', '')[:60]}"
        elif kind == "pareto_front":
            c = d.get("candidates", [])
            r = d.get("recommended", 0)
            what = f"{d.get('task_id')}: {len(c)} candidates, recommended {r}"
            if c:
                what += f" (T {c[r]['time_s']:.2f} s)"
        elif kind == "joint_trajectory":
            what = f"{d.get('trajectory_id')}: {d['knots'][-1]:.2f} s" if d.get("knots") else "trajectory"
        elif kind == "robot_status":
            what = f"{d.get('state')} {d.get('trajectory_id') or ''} {100 * d.get('progress', 0):.0f}%"
            if d.get("reason"):
                what += f" {d['reason']}"
        elif kind == "joint_state":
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
    from scancell.schemas.task import loads, parse
    from scancell.service.planning import plan as planner

    try:
        payload = Path(args.task).read_bytes()
    except OSError as exc:
        raise PlanError(ErrorCode.INVALID_REQUEST, f"cannot read task file {args.task}: {exc.strerror}",
                        {"field": "(file)"}) from exc
    task = parse(loads(payload))
    if not args.local:
        return _plan_remote(args, payload, task)
    cell = load_cell(args.cell)

    def progress(stage, info):
        if stage == "optimise" and "generation" in info and not info.get("best"):
            return
        if stage == "optimise" and "generation" in info and info.get("best"):
            b = info["best"]
            say(f"  optimise: generation {info['generation']}/{info['generations']}: fastest {b[0]:.2f} s, "
                f"smoothest {b[1]:.2f} deg/s³, least energy {b[2]:.1f} J")
        elif stage != "optimise" or "via_points" in info:
            say(f"{stage.value}: {info}" if info else stage.value)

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
        say("wrote " + ", ".join(str(out / f) for f in ["plan.json", *files]))
    emit(doc)
    return 0


OUTCOME_EXIT = {"scanned": 0, "executed": 0, "failed": 3, "refused": 4, "fault": 5}


def _plan_remote(args, payload: bytes, task) -> int:
    """Plan through the service and, unless --no-follow, follow the task's life to its end: the exit
    code says how it ended (0 done, 3 a contract error or TIMEOUT, 4 refused by the robot, 5 robot fault)."""
    from scancell.schemas.transport.client import PlannerClient

    session = open_session(args, server=False)
    life = ("selected", "refused", "executed", "fault", "scanned")
    last_pct = [-1]

    def progress(d):
        stage = d.get("stage")
        if d.get("best"):
            b = d["best"]
            say(f"  {stage}: generation {d.get('generation')}/{d.get('generations')}: fastest {b[0]:.2f} s, "
                f"smoothest {b[1]:.2f} deg/s³, least energy {b[2]:.1f} J")
        elif stage == "executing":
            pct = int(100 * (d.get("progress") or 0.0))
            if pct // 10 != last_pct[0] // 10:
                last_pct[0] = pct
                say(f"  executing {d.get('trajectory_id')}: {pct}%")
        elif stage in life:
            what = {"selected": f"candidate {d.get('candidate')} by {d.get('operator')}"
                                + (" (auto)" if d.get("auto") else "") + f" -> {d.get('trajectory_id')}",
                    "refused": f"by the robot: {d.get('message') or d.get('reason')}",
                    "fault": f"while executing: {d.get('message') or d.get('reason')}",
                    "executed": f"{d.get('trajectory_id')}",
                    "scanned": f"coverage {(d.get('quality') or {}).get('coverage', 0):.1%}"}[stage]
            say(f"{stage}: {what}")
        elif stage == "failed" and d.get("code"):
            say(f"failed: {d['code']}: {d.get('message', '')}")
        elif d.get("generation") is None:
            say(f"{stage} ({d['elapsed_ms'] / 1e3:.1f} s)")

    client = PlannerClient(session, cell_id_of(args), signer=signing_key_of(args), trust=trust_of(args))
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
    emit(doc)
    if args.no_follow:
        return 0
    if final is None:
        say(f"scancell plan: TIMEOUT: task {task.task_id} did not end within {args.timeout:g} s (planned; its "
            "selection or execution is still outstanding): follow it with `scancell watch`")
        return 3
    stage = final["stage"]
    if stage == "failed":
        say(f"scancell plan: {final.get('code')}: {final.get('message')}")
    return OUTCOME_EXIT[stage]


def add_plan(add):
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
    key_args(p, "the cell controller's Ed25519 key (controller.key from `scancell secure init`): signs the task; "
              "required when the cell's trust section has a controller key")
    zenoh_args(p)


def cmd_stop(args) -> int:
    """A protective stop, signed when a key is given (the robot obeys it either way)."""
    import time

    import zenoh

    from scancell.schemas.keys import CellKeys
    from scancell.schemas.messages import StopRequest

    key = signing_key_of(args)
    operator = args.operator or (key.key_id.split(":", 1)[1] if key is not None and ":" in key.key_id else None)
    msg = StopRequest(time.time_ns(), operator, args.reason, "cli")
    session = open_session(args, server=False)
    try:
        pub = session.declare_publisher(CellKeys(cell_id_of(args)).robot_stop, priority=zenoh.Priority.REAL_TIME,
                                        congestion_control=zenoh.CongestionControl.BLOCK)
        deadline = time.monotonic() + args.wait
        while not pub.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.01)                       # a fresh session: until the robot's subscription is known
        if not pub.matching_status.matching:
            say(f"no robot of cell '{cell_id_of(args)}' is listening for stops (after {args.wait:g} s); sent anyway")
        pub.put(msg.to_wire(signer=key))
        pub.undeclare()
    finally:
        session.close()
    say(f"stop sent to cell '{cell_id_of(args)}'" + (f", signed by {key.key_id}" if key else ", unsigned"))
    return 0


def add_stop(add):
    p = add("stop", "Protective stop: the robot brings the arm to rest within its limits.", cmd_stop)
    p.add_argument("--reason", help="why (recorded)")
    p.add_argument("--wait", type=float, default=5.0, help="seconds to wait for the robot's subscription")
    p.add_argument("--operator", help="who stops (default: the signing key's operator)")
    p.add_argument("--cell", help="cell YAML, for its cell_id")
    key_args(p, "an operator's or the cell controller's Ed25519 key: signs the stop (it is obeyed unsigned "
              "too, and recorded as unsigned)")
    zenoh_args(p)
