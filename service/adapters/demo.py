"""The one-command demo: a router and every component as child processes on loopback, the example
scan task sent as a cell controller would, executed, scanned, assembled, recorded and reported."""
from __future__ import annotations

import json
import shutil
from importlib import resources
import threading
import signal
import subprocess
import sys
import time
from pathlib import Path

import zenoh

from scancell.service.adapters.client import PlannerClient
from scancell.service.adapters.security import Bundle
from scancell.service.adapters.zenoh_session import free_port, wait_alive, wait_port, zenoh_config
from scancell.service.contract.keys import CellKeys, Component
from scancell.service.contract.messages import PointCloud, SelectionAck
from scancell.service.contract.results import PlanResult

EXAMPLE = "scan_door_panel.json"          # the embedded default task (package data of scancell.examples)
COMPONENTS = (Component.PLANNER, Component.ROBOT, Component.SCANNER, Component.ASSEMBLER, Component.RECORDER)


def _exe() -> str:
    here = Path(sys.executable).parent / "scancell"
    return str(here) if here.exists() else "scancell"


def secure_bundle(out: Path, ep: str, cell_file: Path | None = None):
    """Fresh credentials, access control and keys for this run (never reused, never committed)."""
    from scancell.cell.config import DEFAULT_CELL, read_yaml
    from scancell.service.adapters import security

    cell_file = Path(cell_file or DEFAULT_CELL)
    shutil.rmtree(out / "secure", ignore_errors=True)
    return security.init(out / "secure", [(read_yaml(cell_file), cell_file.parent)], [ep], [ep], ["operator"])


def start_cell(out: Path, speed: float, log, secure: bool = True) -> tuple[str, list, "Bundle | None"]:
    """Router plus planner, simulators and recorder as processes; returns (endpoint, processes, the
    secure bundle or None). Secure: every process has its role's account and the router enforces
    the allow-list; the planner signs with its key."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    exe = _exe()
    logs = out / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    state = ["--state", str(out / "state.sqlite3")]
    sims = ["--speed", str(speed), "--out", str(out / "clouds")]
    rec = ["--out", str(out / "recording"), "--chunk-s", "0.5"]
    bundle = secure_bundle(out, ep) if secure else None
    if bundle is not None:
        cid = bundle.cell_ids[0]
        cell = ["--cell", str(bundle.cell_file(cid))]

        def z(role: str) -> list[str]:
            return ["--zenoh", str(bundle.config(cid, role)), *cell]

        cmds = [("router", [exe, "router", "--zenoh", str(bundle.router)]),
                ("planner", [exe, "serve", *z("planner"), *state, "--signing-key", str(bundle.planner_key(cid))]),
                ("robot", [exe, "sim", "robot", *z("robot"), *sims]),
                ("scanner", [exe, "sim", "scanner", *z("scanner"), *sims]),
                ("assembler", [exe, "sim", "assembler", *z("assembler"), *sims]),
                ("recorder", [exe, "record", *z("recorder"), *rec])]
    else:
        cmds = [("router", [exe, "router", "--listen", ep]),
                ("planner", [exe, "serve", "--connect", ep, *state]),
                ("sim", [exe, "sim", "all", "--connect", ep, *sims]),
                ("recorder", [exe, "record", "--connect", ep, *rec])]
    procs = []
    for name, cmd in cmds:
        f = open(logs / f"{name}.log", "w")
        procs.append((name, subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT)))
        if name == "router":
            wait_port(int(ep.rsplit(":", 1)[1]))
    log(f"started router on {ep} ({'accounts, access control and signatures from ' + str(bundle.root) if bundle else 'open'}), "
        f"planner, simulators and recorder (logs in {logs})")
    return ep, procs, bundle


def wait_recorded(folder: Path, cls, timeout: float = 30.0) -> bool:
    """Until the recording in ``folder`` holds a message of type ``cls`` in a complete chunk (the
    recorder flushes every --chunk-s), so stopping the cell does not cut off what just arrived."""
    from scancell.service.adapters import audit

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


def run(out: Path, operator: bool = False, population: int | None = None, generations: int | None = None,
        speed: float = 20.0, log=print, secure: bool = True) -> dict:
    from scancell.cell import model as cell_model
    from scancell.service.adapters import audit
    from scancell.service.reports.figures import write_figures
    from scancell.service.contract.task import parse

    t0 = time.perf_counter()
    out = Path(out)
    if out.exists():
        for sub in ("recording", "clouds"):
            shutil.rmtree(out / sub, ignore_errors=True)
    out.mkdir(parents=True, exist_ok=True)
    from scancell.service.contract.signing import TrustStore

    ep, procs, bundle = start_cell(out, speed, log, secure)
    cell = cell_model.load(None if bundle is None else bundle.cell_file(bundle.cell_ids[0]))
    trust = TrustStore.of(cell.config.trust)
    stages = {}
    try:
        session = zenoh.open(zenoh_config(connect=[ep], mode="client") if bundle is None else
                             zenoh_config(config_file=str(bundle.config(cell.cell_id, "controller"))))
        keys = CellKeys(cell.cell_id)
        clouds: list[PointCloud] = []
        selections: list[SelectionAck] = []
        cloud_arrived = threading.Event()

        def on_cloud(sample) -> None:
            clouds.append(PointCloud.from_wire(sample.payload.to_bytes()))
            cloud_arrived.set()

        session.declare_subscriber(keys.cloud_all, on_cloud)
        session.declare_subscriber(keys.selection_all,
                                   lambda s: selections.append(SelectionAck.from_wire(s.payload.to_bytes())))
        wait_alive(session, cell.cell_id, COMPONENTS)
        stages["start_s"] = time.perf_counter() - t0
        task = json.loads(resources.files("scancell.examples").joinpath(EXAMPLE).read_text())
        task["task_id"] = f"demo-{time.strftime('%Y%m%d-%H%M%S')}"
        task["operator"] = "cell-controller"
        if population or generations:
            task["optimizer"] = {k: v for k, v in (("population", population), ("generations", generations)) if v}
        task["selection"] = {"mode": "operator"} if operator else {"mode": "auto", "policy": "knee"}
        log(f"sending {task['task_id']} (scan of the demo panel) to the planner")

        def progress(d):
            if d.get("best"):
                b = d["best"]
                log(f"  planning: generation {d.get('generation')}/{d.get('generations')}: fastest {b[0]:.2f} s")
            elif d.get("generation") is None:
                log(f"  planning: {d['stage']} ({d['elapsed_ms'] / 1e3:.1f} s)")

        t1 = time.perf_counter()
        ok, result = PlannerClient(session, cell.cell_id, trust=trust).plan(json.dumps(task).encode(), 300, progress)
        if not ok:
            raise RuntimeError(f"planning failed: {result['code']}: {result['message']}")
        stages["plan_s"] = time.perf_counter() - t1
        if operator:
            how = f"--connect {ep}" if bundle is None else (
                f"--zenoh {bundle.config(cell.cell_id, 'operator')} --cell {bundle.cell_file(cell.cell_id)} "
                f"--signing-key {bundle.operator_key(cell.cell_id, 'operator')}")
            log(f"waiting for an operator: scancell select {task['task_id']} --candidate N {how}")
        t2 = time.perf_counter()
        if not cloud_arrived.wait(3600 if operator else 240):
            raise RuntimeError("no point cloud arrived (see the logs)")
        stages["execute_scan_assemble_s"] = time.perf_counter() - t2
        wait_recorded(out / "recording", PointCloud)
        session.close()
    finally:
        stop_cell(procs)
    q = clouds[-1].quality or {}
    mcaps = sorted((out / "recording").glob("*.mcap"))
    ply = out / "cloud.ply"
    shutil.copy(q["ply"], ply)
    res = _executed(PlanResult.from_doc(result), selections, task["task_id"])
    figures = write_figures(res, cell, out, parse(task))
    text, chain = audit.report(mcaps[-1], task["task_id"])
    (out / "audit.txt").write_text(text + "\n")
    stages["total_s"] = time.perf_counter() - t0
    _report(out, task, res, q, stages, chain, mcaps[-1], figures, cell.config.scanner.profile_rate_hz)
    files = [str(out / f) for f in ("report.md", *figures, "cloud.ply", "audit.txt")] + [str(mcaps[-1])]
    log("wrote:\n  " + "\n  ".join(files))
    return {"task_id": task["task_id"], "candidate": res.recommended, "coverage": q["coverage"],
            "accuracy_rms_m": q["accuracy_rms_m"], "total_s": stages["total_s"], "files": files,
            "audit_integrity": chain["integrity"], "audit_authentic": chain["authenticity"]["ok"],
            "secure": bundle is not None}


def _executed(res: PlanResult, selections: list[SelectionAck], task_id: str) -> PlanResult:
    """The result with the candidate that was actually executed as the recommended one (the
    operator's choice in --operator mode)."""
    from dataclasses import replace

    rec = res.recommended
    for ack in selections:
        if ack.task_id == task_id:
            rec = ack.candidate
    return replace(res, recommended=rec)


def _report(out, task, res: PlanResult, q, stages, chain, mcap_path, figures, rate_hz: float) -> None:
    c = res.candidates[res.recommended]
    L = [f"# scancell demo: {task['task_id']}", "",
         "The example scan task (`examples/scan_door_panel.json`) sent over Zenoh to the planner, the chosen "
         "candidate executed by the simulated EC66, scanned by the simulated profiler, assembled and recorded.", "",
         "| figure | value |", "|---|---:|",
         f"| candidates on the Pareto front | {len(res.candidates)} |",
         f"| executed candidate | {res.recommended} ({'auto: knee' if task['selection']['mode'] == 'auto' else 'operator'}) |",
         f"| execution time | {c.time_s:.2f} s |", f"| jerk (eq. 12) | {c.jerk_deg_s3:.2f} deg/s³ |",
         f"| energy (eq. 13) | {c.energy_j:.1f} J |",
         f"| certified minimum clearance | {c.min_clearance_m * 1e3:.1f} mm |",
         f"| scan passes | {None if res.scan is None else res.scan.pass_count} |",
         f"| coverage of the region: planned / scanned (within {q['coverage_radius_m'] * 1e3:g} mm) | "
         f"{0.0 if res.scan is None else res.scan.coverage:.1%} / {q['coverage']:.1%} |",
         f"| accuracy RMS / 95th percentile | {q['accuracy_rms_m'] * 1e6:.0f} µm / {q['accuracy_p95_m'] * 1e6:.0f} µm |",
         f"| cloud points | {q['cloud_points']:,} |", ""]
    scan = res.scan
    if scan is not None:
        L += ["## What is not covered, and why", "", "| cause | share of the region | where (workpiece frame, m) |",
              "|---|---:|---|"]
        for cause, v in scan.uncovered.items():
            L.append(f"| {cause} | {v['fraction']:.1%} | {v.get('bounds_m')} |")
        L += ["", "## Scan passes (the executed candidate, checked at 1 ms)", "",
              "| pass | length | speed | speed variation | path deviation | standoff error | profile spacing |",
              "|---:|---:|---:|---:|---:|---:|---:|"]
        speeds = c.pass_speeds_m_s if c.pass_speeds_m_s is not None else []
        for f, v in zip(scan.report, speeds):
            L.append(f"| {f['index']} | {f['length_m'] * 1e3:.0f} mm | {v * 1e3:.1f} mm/s | ±{f['speed_variation']:.2%} "
                     f"| {f['path_deviation_m'] * 1e3:.3f} mm | {f['standoff_error_m'] * 1e3:.3f} mm "
                     f"| {v / rate_hz * 1e3:.2f} mm |")
        L += ["", "The pass figures in the plan's report are for its recommended candidate; speeds above are "
              "the executed candidate's.", ""]
    L += ["## Timings", "", "| stage | time |", "|---|---:|"]
    for k, v in res.timings_ms.items():
        L.append(f"| planner: {k} | {v / 1e3:.2f} s |")
    for k, v in stages.items():
        L.append(f"| demo: {k.removesuffix('_s').replace('_', ', ')} | {v:.2f} s |")
    L += ["", "## Audit of the recording", "", "```", (out / "audit.txt").read_text().rstrip(), "```", "",
          "## Files", ""]
    L += [f"- `{f}`" for f in figures] + ["- `cloud.ply`: the assembled point cloud", f"- `{mcap_path}`: the MCAP recording (opens in Foxglove)", "- `audit.txt`"]
    (out / "report.md").write_text("\n".join(L) + "\n")
