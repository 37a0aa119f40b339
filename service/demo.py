"""The one-command demo: a router and every component as child processes on loopback, the example
scan task sent as a cell controller would, executed, scanned, assembled, recorded and reported."""
from __future__ import annotations

import contextlib
import json
import shutil
import signal
import subprocess
import sys
import threading
import time
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import zenoh

from scancell.cell.config import CELL_DIR
from scancell.schemas.keys import CellKeys, Component
from scancell.schemas.messages import PointCloud, SelectionAck
from scancell.schemas.results import PlanResult
from scancell.schemas.transport.client import PlannerClient
from scancell.schemas.transport.session import free_port, wait_alive, wait_port, zenoh_config
from scancell.service.reports import tables
from scancell.service.security import Bundle

if TYPE_CHECKING:
    from scancell.cell.model import CellModel


EXAMPLE = "scan_door_panel.json"          # the embedded default task (package data of scancell.examples)
LAYOUT = CELL_DIR / "foxglove" / "layout.json"         # the committed Foxglove layout for cell1
COMPONENTS = (Component.PLANNER, Component.ROBOT, Component.SCANNER, Component.ASSEMBLER, Component.RECORDER)


def _se(scan) -> float | None:
    return None if scan is None else scan.coverage_se


def _pm(share: float, se: float | None) -> str:
    """A coverage share with its sampling error, in points (e.g. ``82.2 % ± 0.6``)."""
    return f"{share:.1%}" + ("" if se is None else f" ± {se * 100:.1f}")


def _exe() -> str:
    here = Path(sys.executable).parent / "scancell"
    return str(here) if here.exists() else "scancell"


def secure_bundle(out: Path, ep: str, cell_files: list[Path], operators=("operator",)):
    """Fresh credentials, access control and keys for this run (never reused, never committed)."""
    from scancell.cell.config import read_yaml
    from scancell.service import security

    shutil.rmtree(out / "secure", ignore_errors=True)
    return security.init(out / "secure", [(read_yaml(f), f.parent) for f in cell_files], [ep], [ep], list(operators))


def cell_dir(out: Path, cell_id: str, multi: bool) -> Path:
    """Where a cell's state, clouds, recording and report go (``out`` itself for a single cell)."""
    return out / cell_id if multi else out


def start_cell(out: Path, speed: float, log, secure: bool = True, cell_files: list[Path] | None = None,
               operators=("operator",), as_built: int | None = None,
               robot: str = "sim") -> tuple[str, list, Bundle | None]:
    """One router plus, for each cell file, its planner, simulators and recorder as processes;
    returns (endpoint, processes, the secure bundle or None). Secure: every process has its role's
    account and the router enforces the allow-list of every cell; each planner signs with its key.
    ``robot`` "ec66": the arm is the simulated controller behind Elite's own protocol
    (``scancell sim robot --vendor-protocol``), driven by the real adapter (``scancell robot ec66``)
    in real time; "sim": the simulated arm on Zenoh at ``speed``."""
    if robot not in ("sim", "ec66"):
        raise ValueError(f"robot must be 'sim' or 'ec66', not {robot!r}")
    from scancell.cell.config import DEFAULT_CELL, load_cell

    files = [Path(f) for f in (cell_files or [DEFAULT_CELL])]
    ep = f"tcp/127.0.0.1:{free_port()}"
    exe = _exe()
    logs = out / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    bundle = secure_bundle(out, ep, files, operators) if secure else None
    cmds: list = [("router", [exe, "router", "--zenoh", str(bundle.router)] if bundle else
                   [exe, "router", "--listen", ep])]
    for f in files:
        cid = load_cell(f).cell_id
        d = cell_dir(out, cid, len(files) > 1)
        state = ["--state", str(d / "state.sqlite3")]
        sims = ["--speed", str(speed), "--out", str(d / "clouds")]
        built = [] if as_built is None else ["--as-built", str(as_built)]
        rec = ["--out", str(d / "recording"), "--chunk-s", "0.5"]
        tag = "" if len(files) == 1 else f"{cid}-"
        replay = ["--replay-db", str(d / "robot.sqlite3")]
        def z(role: str, cid=cid, f=f) -> list[str]:
            if bundle is None:
                return ["--cell", str(f), "--connect", ep]
            return ["--zenoh", str(bundle.config(cid, role)), "--cell", str(bundle.cell_file(cid))]
        cmds.append((f"{tag}planner", [exe, "serve", *z("planner"), *state,
                                       *(["--signing-key", str(bundle.planner_key(cid))] if bundle else [])]))
        if robot == "ec66":
            ports = [str(free_port()), str(free_port())]
            vendor = ["--cmd-port", ports[0], "--monitor-port", ports[1]]
            cmds += [(f"{tag}ec66-controller", [exe, "sim", "robot", "--vendor-protocol", "--cell", str(f),
                                                "--host", "127.0.0.1", *vendor]),
                     # the simulated controller shares the machine's cores with the planner: a lost link
                     # is half a second without state here, not a real controller's 3 periods
                     (f"{tag}robot", [exe, "robot", "ec66", "--host", "127.0.0.1", *vendor, *z("robot"), *replay,
                                      "--monitor-timeout-periods", "60"])]
        elif bundle is not None:
            cmds.append((f"{tag}robot", [exe, "sim", "robot", *z("robot"), *sims, *replay]))
        if bundle is not None or robot == "ec66":
            cmds += [(f"{tag}scanner", [exe, "sim", "scanner", *z("scanner"), *sims, *built]),
                     (f"{tag}assembler", [exe, "sim", "assembler", *z("assembler"), *sims])]
        else:
            cmds.append((f"{tag}sim", [exe, "sim", "all", *z("sim"), *sims, *built, *replay]))
        cmds.append((f"{tag}recorder", [exe, "record", *z("recorder"), *rec]))
    procs = []
    for name, cmd in cmds:
        logf = open(logs / f"{name}.log", "w")  # noqa: SIM115 - the process writes it until the demo ends
        procs.append((name, subprocess.Popen(cmd, stdout=logf, stderr=subprocess.STDOUT)))
        if name == "router":
            wait_port(int(ep.rsplit(":", 1)[1]))
        if name.endswith("ec66-controller"):
            wait_port(int(cmd[cmd.index("--monitor-port") + 1]))     # the adapter connects at its start
    log(f"started router on {ep} ({'accounts, access control and signatures from ' + str(bundle.root) if bundle else 'open'}), "
        f"and for {len(files)} cell(s) the planner, simulators and recorder (logs in {logs})")
    return ep, procs, bundle


def wait_recorded(folder: Path, cls, timeout: float = 30.0) -> bool:
    """Until the recording in ``folder`` holds a message of type ``cls`` in a complete chunk (the
    recorder flushes every --chunk-s), so stopping the cell does not cut off what just arrived."""
    from scancell.service import audit

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for f in sorted(folder.glob("*.mcap")):
            if audit.read(f).has(cls):
                return True
        time.sleep(0.2)
    return False


def stop_cell(procs) -> None:
    for name, p in reversed(procs):
        if name != "router" and p.poll() is None:
            p.send_signal(signal.SIGTERM)
    for name, p in reversed(procs):
        if name != "router":
            try:
                p.wait(30)
            except subprocess.TimeoutExpired:
                p.kill()
    for name, p in procs:
        if name == "router" and p.poll() is None:
            p.send_signal(signal.SIGTERM)
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()


CELL_FILES = ("default.yaml", "cell2.yaml")      # the demo's cells, in cell/cells/


def run(out: Path, operator: bool = False, population: int | None = None, generations: int | None = None,
        speed: float = 20.0, log=print, secure: bool = True, cells: int = 1, hold=None,
        task_path: Path | None = None, as_built: int | None = None, robot: str = "sim") -> dict:
    """The demo on ``cells`` cells (1 or 2) sharing one router; with two, each cell's files go to
    ``out/<cell_id>`` and the summary has one entry per cell. With ``operator`` an operator selects
    on the console; once scanned, the cell and its console keep running until ``hold()`` returns
    (the command line: until Ctrl-C), so the operator can look at the result. ``task_path`` is a
    ScanTask JSON file to run instead of the embedded example (its workpiece, if it names one, is
    used on every cell). ``robot`` "ec66": the arm through Elite's own protocol, in real time."""
    from scancell.cell import model as cell_model
    from scancell.cell.config import CELL_DIR

    if not 1 <= cells <= len(CELL_FILES):
        raise ValueError(f"the demo runs 1 to {len(CELL_FILES)} cells, not {cells}")
    t0 = time.perf_counter()
    out = Path(out)
    files = [CELL_DIR / "cells" / name for name in CELL_FILES[:cells]]
    multi = cells > 1
    models = [cell_model.load(f) for f in files]
    for m in models:
        d = cell_dir(out, m.cell_id, multi)
        for sub in ("recording", "clouds"):
            shutil.rmtree(d / sub, ignore_errors=True)
        d.mkdir(parents=True, exist_ok=True)
    ep, procs, bundle = start_cell(out, speed, log, secure, files, as_built=as_built, robot=robot)
    if bundle is not None:
        models = [cell_model.load(bundle.cell_file(m.cell_id)) for m in models]
    drives: dict = {}
    errors: list = []
    try:
        def one(cell: CellModel):
            try:
                drives[cell.cell_id] = _drive(cell, ep, bundle, operator, population, generations,
                                              cell_dir(out, cell.cell_id, multi), t0, log, task_path)
            except Exception as exc:  # noqa: BLE001 - reported after the cell is stopped
                errors.append(exc)

        threads = [threading.Thread(target=one, args=(m,), daemon=True) for m in models]   # Ctrl-C ends them
        for t in threads:
            t.start()
        for t in threads:
            while t.is_alive():
                t.join(0.5)                     # wakes for Ctrl-C
        if operator and hold is not None and not errors:
            log("scanned: review the result on the console; Ctrl-C stops the cell and writes the report")
            hold()
    finally:
        for d in drives.values():
            if d.get("console") is not None:
                d["console"].close()
        stop_cell(procs)
    if errors:
        raise errors[0]
    summaries = {m.cell_id: _finish(cell_dir(out, m.cell_id, multi), m, drives[m.cell_id], t0, log) for m in models}
    for s_ in summaries.values():
        s_["secure"] = bundle is not None
    if not multi:
        return next(iter(summaries.values()))
    return {"cells": summaries, "total_s": time.perf_counter() - t0, "secure": bundle is not None}


def _drive(cell: CellModel, ep: str, bundle, operator: bool, population, generations, out: Path, t0: float, log,
           task_path: Path | None = None) -> dict:
    """One cell's task while the cell runs: sent as its controller would, followed to the cloud."""
    from scancell.schemas.signing import SigningKey, TrustStore

    trust = TrustStore.of(cell.config.trust)
    stages: dict = {}
    console = None
    session = zenoh.open(zenoh_config(connect=[ep], mode="client") if bundle is None else
                         zenoh_config(config_file=str(bundle.config(cell.cell_id, "controller"))))
    try:
        keys = CellKeys(cell.cell_id)
        clouds: list[PointCloud] = []
        selections: list[SelectionAck] = []
        cloud_arrived = threading.Event()

        def on_cloud(sample) -> None:
            clouds.append(PointCloud.from_wire(sample.payload.to_bytes()))
            cloud_arrived.set()

        session.declare_subscriber(keys.cloud_all, on_cloud)
        session.declare_subscriber(keys.selection(),            # what the controller role may read
                                   lambda s: selections.append(SelectionAck.from_wire(s.payload.to_bytes())))
        wait_alive(session, cell.cell_id, COMPONENTS)
        stages["start_s"] = time.perf_counter() - t0
        if operator:
            console = open_console(cell, ep, bundle, out, log)
        task = json.loads(Path(task_path).read_text() if task_path else
                          resources.files("scancell.examples").joinpath(EXAMPLE).read_text())
        task["task_id"] = f"demo-{cell.cell_id}-{time.strftime('%Y%m%d-%H%M%S')}"
        task["operator"] = "cell-controller"
        if population or generations:
            task["optimizer"] = {k: v for k, v in (("population", population), ("generations", generations)) if v}
        task["selection"] = {"mode": "operator"} if operator else {"mode": "auto", "policy": "knee"}
        wp_name = (task.get("workpiece") or {}).get("source", cell.workpiece.name)
        log(f"[{cell.cell_id}] sending {task['task_id']} (scan of {wp_name}) to the planner")

        def progress(d):
            if d.get("best"):
                b = d["best"]
                log(f"[{cell.cell_id}]   planning: generation {d.get('generation')}/{d.get('generations')}: "
                    f"fastest {b[0]:.2f} s")
            elif d["stage"] == "selected":
                log(f"[{cell.cell_id}]   selected: candidate {d.get('candidate')} by {d.get('operator')}")
            elif d["stage"] in ("refused", "fault", "executed", "scanned"):
                log(f"[{cell.cell_id}]   {d['stage']}" + (f": {d.get('message')}" if d.get("message") else ""))
            elif d.get("generation") is None and d["stage"] != "executing":
                log(f"[{cell.cell_id}]   planning: {d['stage']} ({d['elapsed_ms'] / 1e3:.1f} s)")

        t1 = time.perf_counter()
        # the demo is the cell controller: in the secure cell it signs the task with the controller's key
        signer = None if bundle is None else SigningKey.load(bundle.controller_key(cell.cell_id))
        ok, result = PlannerClient(session, cell.cell_id, signer=signer, trust=trust).plan(json.dumps(task).encode(),
                                                                                           300, progress)
        if not ok:
            raise RuntimeError(f"[{cell.cell_id}] planning failed: {result['code']}: {result['message']}")
        stages["plan_s"] = time.perf_counter() - t1
        sub = session.declare_subscriber(keys.progress(task["task_id"]),
                                         lambda s: progress(json.loads(s.payload.to_bytes())))
        if operator:
            how = f"--connect {ep}" if bundle is None else (
                f"--zenoh {bundle.config(cell.cell_id, 'operator')} --cell {bundle.cell_file(cell.cell_id)} "
                f"--signing-key {bundle.operator_key(cell.cell_id, 'operator')}")
            url = "the console" if console is None else console.url
            log(f"[{cell.cell_id}] waiting for the operator to select on {url} (or: scancell select "
                f"{task['task_id']} --candidate N {how})")
        t2 = time.perf_counter()
        if not cloud_arrived.wait(3600 if operator else 240):
            raise RuntimeError(f"[{cell.cell_id}] no point cloud arrived (see the logs)")
        sub.undeclare()
        stages["execute_scan_assemble_s"] = time.perf_counter() - t2
        wait_recorded(out / "recording", PointCloud)
    except BaseException:
        if console is not None:
            console.close()
        raise
    finally:
        session.close()
    return {"task": task, "source": str(task_path) if task_path else f"examples/{EXAMPLE}",
            "result": result, "clouds": clouds, "selections": selections, "stages": stages,
            "console": console}


def open_console(cell: CellModel, ep: str, bundle, out: Path, log):
    """The operator console of the cell (``--operator``): on 127.0.0.1:8080 if free, else any port,
    with an account per operator and the passwords generated for the run; opened in the browser
    when the machine has one."""
    import secrets
    import socket
    import webbrowser

    from scancell.service.console.accounts import set_password
    from scancell.service.console.server import ConsoleServer

    if bundle is not None:
        accounts, passwords = bundle.console_accounts(cell.cell_id), bundle.console_passwords(cell.cell_id)
        conf = zenoh_config(config_file=str(bundle.config(cell.cell_id, "operator")))
    else:
        accounts, passwords = out / "console_accounts.yaml", {"operator": secrets.token_urlsafe(12)}
        set_password(accounts, "operator", passwords["operator"])
        conf = zenoh_config(connect=[ep], mode="client")
    with socket.socket() as s:
        port = 8080 if s.connect_ex(("127.0.0.1", 8080)) != 0 else 0
    session = zenoh.open(conf)
    try:
        console = ConsoleServer(cell, session, accounts, "127.0.0.1", port, data_dirs=[out],
                                recordings=out / "recording", owns_session=True)
    except Exception:
        session.close()
        raise
    who = ", ".join(f"'{name}' with password {pw}" for name, pw in passwords.items())
    log(f"[{cell.cell_id}] operator console on {console.url}: log in as {who}")
    with contextlib.suppress(Exception):     # a machine without a browser: the URL is printed
        webbrowser.open(console.url)
    return console


def _finish(out: Path, cell: CellModel, drive: dict, t0: float, log) -> dict:
    """The cell's report after it stopped: figures, cloud, audit, report.md."""
    from scancell.schemas.task import parse
    from scancell.service import audit
    from scancell.service.reports.figures import write_figures

    task, stages = drive["task"], drive["stages"]
    q = drive["clouds"][-1].quality or {}
    mcaps = sorted((out / "recording").glob("*.mcap"))
    ply = out / "cloud.ply"
    shutil.copy(q["ply"], ply)
    res = _executed(PlanResult.from_doc(drive["result"]), drive["selections"], task["task_id"])
    figures = write_figures(res, cell, out, parse(task))
    insp = q.get("inspection")
    if insp and insp.get("groups"):
        from scancell.service.reports import plots

        dev = np.load(Path(q["ply"]).with_suffix(".deviation.npy"))
        tol = insp["groups"][0]["tolerance_m"]
        plots.deviation_map(out / "deviation.png", dev[:, :3].astype(float), dev[:, 3].astype(float), tol,
                            insp["defects"], insp["not_inspected"],
                            f"{task['task_id']}: {insp['verdict']}, {len(insp['defects'])} defect(s), "
                            f"{insp['inspected']:.1%} of the region inspected")
        figures.append("deviation.png")
    text, chain = audit.report(mcaps[-1], task["task_id"])
    (out / "audit.txt").write_text(text + "\n")
    stages["total_s"] = time.perf_counter() - t0
    _report(out, task, res, q, stages, chain, mcaps[-1], figures, cell.config.scanner.profile_rate_hz,
            drive.get("source", f"examples/{EXAMPLE}"))
    files = [str(out / f) for f in ("report.md", *figures, "cloud.ply", "audit.txt")] + [str(mcaps[-1])]
    log(f"[{cell.cell_id}] wrote:\n  " + "\n  ".join(files))
    return {"task_id": task["task_id"], "candidate": res.recommended, "coverage": q["coverage"],
            "verdict": (insp or {}).get("verdict"), "defects": len((insp or {}).get("defects", [])),
            "accuracy_rms_m": q["accuracy_rms_m"], "total_s": stages["total_s"], "files": files,
            "audit_integrity": chain["integrity"], "audit_authentic": chain["authenticity"]["ok"]}


def _executed(res: PlanResult, selections: list[SelectionAck], task_id: str) -> PlanResult:
    """The result with the candidate that was actually executed as the recommended one (the
    operator's choice in --operator mode)."""
    from dataclasses import replace

    rec = res.recommended
    for ack in selections:
        if ack.task_id == task_id:
            rec = ack.candidate
    return replace(res, recommended=rec)


_ENERGY_NAMES = {"rigid": "eq. 13, rigid-body work", "motor": "drive model: copper and friction losses"}


def _report(out, task, res: PlanResult, q, stages, chain, mcap_path, figures, rate_hz: float,
            source: str = f"examples/{EXAMPLE}") -> None:
    c = res.candidates[res.recommended]
    L = [f"# scancell demo: {task['task_id']}", "",
         f"The scan task `{source}` sent over Zenoh to the planner, the chosen "
         "candidate executed by the simulated EC66, scanned by the simulated profiler, assembled and recorded.", "",
         "| figure | value |", "|---|---:|",
         f"| candidates on the Pareto front | {len(res.candidates)} |",
         f"| executed candidate | {res.recommended} ({'auto: knee' if task['selection']['mode'] == 'auto' else 'operator'}) |",
         f"| execution time | {c.time_s:.2f} s |", f"| jerk (eq. 12) | {c.jerk_deg_s3:.2f} deg/s³ |",
         f"| energy ({_ENERGY_NAMES.get(res.energy_model or 'rigid', res.energy_model)}) | {c.energy_j:.1f} J |",
         f"| certified minimum clearance | {c.min_clearance_m * 1e3:.1f} mm |",
         f"| scan passes | {None if res.scan is None else res.scan.pass_count} |",
         f"| coverage of the region: planned / scanned (within {q['coverage_radius_m'] * 1e3:g} mm; ± one "
         f"standard deviation of the area sampling) | {_pm(res.scan.coverage if res.scan else 0.0, _se(res.scan))}"
         f" / {_pm(q['coverage'], q.get('coverage_se'))} |",
         f"| accuracy RMS / 95th percentile | {q['accuracy_rms_m'] * 1e6:.0f} µm / {q['accuracy_p95_m'] * 1e6:.0f} µm |",
         f"| cloud points | {q['cloud_points']:,} |", ""]
    L += ["## The front: how much each objective varies across its candidates", "",
          *tables.front_spread(res.candidates), ""]
    scan = res.scan
    if scan is not None:
        L += ["## What is not covered, and why", "", "| cause | share of the region | where (workpiece frame, m) |",
              "|---|---:|---|"]
        for cause, v in scan.uncovered.items():
            L.append(f"| {cause} | {v['fraction']:.1%} | {v.get('bounds_m')} |")
        if len(scan.groups) > 1:
            scanned = q.get("groups", {})
            L += ["", "## Face groups", "", "| face group | area | passes | planned | scanned | accuracy RMS | "
                  "uncovered (cause: share of the group) |", "|---|---:|---:|---:|---:|---:|---|"]
            for g in scan.groups:
                sg = scanned.get(g["name"], {})
                rms = sg.get("accuracy_rms_m")
                why = ", ".join(f"{k}: {v:.1%}" for k, v in sorted(g["uncovered"].items(), key=lambda kv: -kv[1]))
                L.append(f"| {g['name']} | {g['area_m2'] * 1e4:.0f} cm² | {len(g['passes'])} | "
                         f"{_pm(g['coverage'], g.get('coverage_se'))} | {_pm(sg.get('coverage', 0.0), sg.get('coverage_se'))}"
                         f" | {'-' if rms is None else f'{rms * 1e6:.0f} µm'} | {why or '-'} |")
        L += ["", "## Scan passes (the executed candidate, checked at 1 ms)", "",
              "| pass | length | speed | speed variation | path deviation | standoff error | profile spacing |",
              "|---:|---:|---:|---:|---:|---:|---:|"]
        speeds = c.pass_speeds_m_s if c.pass_speeds_m_s is not None else []
        for f, v in zip(scan.report, speeds):
            L.append(f"| {f.index} | {(f.length_m or 0.0) * 1e3:.0f} mm | {v * 1e3:.1f} mm/s | ±{f.speed_variation:.2%} "
                     f"| {f.path_deviation_m * 1e3:.3f} mm | {f.standoff_error_m * 1e3:.3f} mm "
                     f"| {v / rate_hz * 1e3:.2f} mm |")
        L += ["", "The pass figures in the plan's report are for its recommended candidate; speeds above are "
              "the executed candidate's.", ""]
    L += _inspection_section(q.get("inspection") or {})
    L += ["## Timings", "", "| stage | time |", "|---|---:|"]
    for k, v in res.timings_ms.items():
        L.append(f"| planner: {k} | {v / 1e3:.2f} s |")
    for k, v in stages.items():
        L.append(f"| demo: {k.removesuffix('_s').replace('_', ', ')} | {v:.2f} s |")
    L += ["", "## Audit of the recording", "", "```", (out / "audit.txt").read_text().rstrip(), "```", "",
          "## Files", ""]
    L += [f"- `{f}`" for f in figures] + ["- `cloud.ply`: the assembled point cloud",
                                          f"- `{mcap_path}`: the MCAP recording: open it in Foxglove with the layout "
                                          f"`{LAYOUT}` (3D: arm, part, path, cloud; joint plots; the front; robot "
                                          "status; the URDF is `robot.urdf` beside the recording)",
                                          "- `audit.txt`"]
    (out / "report.md").write_text("\n".join(L) + "\n")


def _inspection_section(insp: dict) -> list[str]:
    """The report's inspection: the verdict, the registration, each face group, each defect and each hole."""
    if not insp:
        return []
    def mm(v):
        return "-" if v is None else f"{v * 1e3:+.3f}"

    reg = insp.get("registration") or {}
    L = ["## Inspection: the part against its nominal", "",
         f"**Verdict: {insp['verdict']}** ({insp.get('inspected', 0.0):.1%} of the region inspected; what was not "
         "measured is listed as not inspected, never as passed).", ""]
    L += [f"- {x}" for x in insp.get("findings", [])]
    if reg:
        L += [f"Registration (point-to-plane ICP{', after a coarse alignment' if reg.get('coarse') else ''}): "
              f"fitness {reg['fitness']:.3f}, residual {1e6 * (reg.get('rmse_m') or 0.0):.0f} µm; the part lay "
              f"{1e3 * reg.get('offset_m', 0.0):.2f} mm and {reg.get('rotation_deg', 0.0):.2f}° off its nominal "
              "place (at its middle).", ""]
    L += ["| face group | verdict | tolerance | points | mean | σ | min / max | out of tolerance | inspected |",
          "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for g in insp.get("groups", []):
        L.append(f"| {g['name']} | {g['verdict']} | ±{g['tolerance_m'] * 1e3:.2f} mm | {g['points']:,} | "
                 f"{mm(g['mean_m'])} | {0.0 if g['std_m'] is None else g['std_m'] * 1e3:.3f} | "
                 f"{mm(g['min_m'])} / {mm(g['max_m'])} mm | {g['out_of_tolerance']:.2%} | {g['inspected']:.1%} |")
    if insp.get("defects"):
        L += ["", "| defect | kind | face group | depth / height | extent beyond tolerance | area | centre (world, m) |",
              "|---:|---|---|---:|---:|---:|---|"]
        for k, f in enumerate(insp["defects"]):
            L.append(f"| {k + 1} | {f['kind']} | {f['face_group']} | {abs(f['peak_deviation_m']) * 1e3:.2f} mm | "
                     f"{max(f['extent_m']) * 1e3:.1f} mm | {f['area_m2'] * 1e6:.0f} mm² | "
                     f"{[round(v, 4) for v in f['center_W']]} |")
    if insp.get("holes"):
        L += ["", "| hole | face group | status | position error | diameter (nominal / measured) |", "|---|---|---|---:|---:|"]
        for h in insp["holes"]:
            err = h.get("position_error_m")
            meas = h.get("measured_diameter_m")
            L.append(f"| {h['name']} | {h['face_group']} | {h['status']} | "
                     f"{'—' if err is None else f'{err * 1e3:.2f} mm'} | {h['diameter_m'] * 1e3:.1f} / "
                     f"{'—' if meas is None else f'{meas * 1e3:.1f}'} mm |")
    L += ["", "`deviation.png`: the cloud coloured by deviation, defects circled, areas not inspected dashed; "
          "`clouds/*.deviation.ply`: the same cloud coloured for a 3-D viewer.", ""]
    return L
