"""Deployment: the compose topology checked statically, and the same topology run as separate OS
processes connected only through a Zenoh router; MCAP crash tolerance and audit integrity."""
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
import zenoh

from scancell.schemas.transport.client import PlannerClient
from scancell.schemas.transport.session import wait_alive, wait_subscribed, zenoh_config
from scancell.service import audit
from tests.helpers import eventually, free_port, wait_port

ROOT = Path(__file__).resolve().parents[3]
EXE = str(Path(sys.executable).parent / "scancell")



def subcommands():
    from scancell.service.cli.main import build_parser

    p = build_parser()
    return set(next(a for a in p._actions if a.dest == "command").choices)


def test_compose_names_real_subcommands_and_runs_every_component_with_its_role():
    from scancell.service.cli.main import build_parser
    from scancell.service.security import ROLES

    doc = yaml.safe_load((ROOT / "compose.yaml").read_text())
    services = doc["services"]
    assert set(services) == {"secure", "router", "planner", "robot", "robot-ec66", "scanner", "assembler", "recorder",
                             "console"}
    assert services["robot-ec66"]["profiles"] == ["ec66"]          # the real arm's adapter, the alternative
    router = services["router"]
    assert router["image"].startswith("eclipse/zenoh:")
    from importlib.metadata import version

    assert router["image"].split(":")[1] == version("eclipse-zenoh")
    assert router["command"] == ["-c", "/secure/router.json5"] and router["ports"] == ["127.0.0.1:7447:7447"]
    init = services["secure"]["command"]
    assert init[:2] == ["secure", "init"] and "--tls" in init and "--if-missing" in init
    assert init[init.index("--connect") + 1] == "tcp/router:7447"

    def expand(cmd):
        return [c.replace("${CELL_FILE:-default.yaml}", "default.yaml").replace("${CELL_ID:-cell1}", "cell1")
                .replace("${EC66_HOST:-192.168.1.200}", "192.168.1.200") for c in cmd]

    args = build_parser().parse_args(expand(init))
    assert args.func.__name__ == "cmd_secure_init"
    for name, svc in services.items():
        if name in ("router", "secure"):
            continue
        cmd = expand(svc["command"])
        assert cmd[0] in subcommands(), (name, cmd)
        role = {"console": "operator", "robot-ec66": "robot"}.get(name, name)
        assert role in ROLES and cmd[cmd.index("--zenoh") + 1] == f"/secure/cell1/{role}.json5", (name, cmd)
        assert cmd[cmd.index("--cell") + 1] == "/secure/cell1/cell.yaml"
        build_parser().parse_args(cmd)                # the command line parses with the real CLI
    assert "--signing-key" in services["planner"]["command"]
    assert (ROOT / "Dockerfile").read_text().count("scancell") >= 1


def start(args, log):
    return subprocess.Popen([EXE, *args], stdout=log, stderr=subprocess.STDOUT)


def stop(procs):
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    for p in procs:
        try:
            p.wait(120)
        except subprocess.TimeoutExpired:
            p.kill()


@pytest.mark.slow
def test_two_cells_in_the_shipped_secure_configuration_through_one_router(tmp_path):
    """The shipped secure configuration (accounts, allow-list, TLS with client certificates, signing
    keys from `scancell secure init`) for two cell files (cell1: the door panel with its clamp;
    cell2: the plate on its own pose), every component its own process, one router: both plan,
    execute, scan and record at once, each followed to its end, and nothing crosses between cells."""
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    sec = tmp_path / "secure"
    files = {"cell1": ROOT / "cell" / "cells" / "default.yaml", "cell2": ROOT / "cell" / "cells" / "cell2.yaml"}
    out = subprocess.run([EXE, "secure", "init", "--out", str(sec), "--listen", ep, "--tls",
                          *[a for f in files.values() for a in ("--cell", str(f))]],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout)
    assert doc["tls"] and set(doc["cells"]) == set(files)
    log = open(tmp_path / "log.txt", "w")  # noqa: SIM115 - the processes write it until the test ends
    router = start(["router", "--zenoh", str(sec / "router.json5")], log)
    wait_port(port)
    procs = []
    for cid, b in doc["cells"].items():
        def role(r, b=b):
            return ["--zenoh", b["roles"][r], "--cell", b["cell_file"]]

        d = tmp_path / cid
        procs += [start(a, log) for a in (["serve", *role("planner"), "--state", str(d / "state.sqlite3"),
                                           "--signing-key", b["planner_key"]],
                                          ["sim", "robot", *role("robot"), "--speed", "5", "--replay-db",
                                           str(d / "robot.sqlite3")],
                                          ["sim", "scanner", *role("scanner")],
                                          ["sim", "assembler", *role("assembler"), "--out", str(d / "clouds")],
                                          ["record", *role("recorder"), "--out", str(d / "rec"), "--chunk-s", "0.5"])]
    from scancell.cell.config import load_cell
    from scancell.schemas.messages import PointCloud
    from scancell.schemas.signing import SigningKey, TrustStore
    from scancell.service.demo import wait_recorded

    sessions = {cid: zenoh.open(zenoh.Config.from_file(b["roles"]["controller"])) for cid, b in doc["cells"].items()}
    outcomes: dict = {}
    try:
        for cid, s in sessions.items():
            wait_alive(s, cid, {"planner", "robot", "scanner", "assembler", "recorder"}, 120)

        def run(cid):
            # a strip of each cell's part (the whole door example runs in tests/scanner_sim/test_scanner.py
            # and in the console's browser test): what is tested here is two cells at once, kept apart
            task = {"task_id": f"{cid}-scan", "end": "start", "optimizer": {"population": 10, "generations": 5},
                    "selection": {"mode": "auto", "policy": "knee"},
                    "waypoints": {"scan": {"region": {"bounds_m": [[0.1, -0.1], [0.2, 0.1]]}, "coverage": 0.5}}}
            trust = TrustStore.of(load_cell(doc["cells"][cid]["cell_file"]).trust)
            signer = SigningKey.load(doc["cells"][cid]["controller_key"])     # the controller signs its tasks
            outcomes[cid] = PlannerClient(sessions[cid], cid, signer=signer, trust=trust).plan_and_follow(
                json.dumps(task).encode(), 600)

        import threading

        threads = [threading.Thread(target=run, args=(cid,)) for cid in files]
        for t in threads:
            t.start()
        for t in threads:
            t.join(700)
        for cid, (ok, result, final) in outcomes.items():
            assert ok, result
            assert final is not None and final["stage"] == "scanned", (cid, json.dumps(final)[:2000],
                                                                       (tmp_path / "log.txt").read_text()[-4000:])
            assert abs(final["quality"]["coverage"] - result["scan"]["coverage"]) <= 0.02
            assert wait_recorded(tmp_path / cid / "rec", PointCloud), f"{cid}: the recorder never wrote the cloud"
    finally:
        for s in sessions.values():
            s.close()
        stop(procs)
        stop([router])
    for cid in files:
        (mcap,) = sorted((tmp_path / cid / "rec").glob("*.mcap"))
        ok, result, _ = outcomes[cid]
        text, chain = audit.report(mcap, f"{cid}-scan")
        assert chain["integrity"].startswith("OK"), text
        assert chain["request"]["kind"] == "scan"
        assert chain["front"]["candidates"] == len(result["candidates"])
        assert chain["selection"]["operator"] == "auto:knee"
        assert chain["authenticity"]["ok"] and chain["authenticity"]["verdicts"].get("valid", 0) >= 4
        assert chain["trajectory"]["equals_selected_candidate"]
        assert chain["execution"]["executed_equals_selected"]
        assert chain["robot"]["final_state"] == "done" and not chain["robot"]["faults"]
        assert all(t.startswith(f"scancell/{cid}/") for t in chain["topics"]), chain["topics"]
        rel = {t.split(f"scancell/{cid}/", 1)[1] for t in chain["topics"]}
        topics = {"/".join(t.split("/")[:2]) for t in rel}
        assert {"planner/request", "planner/result", "planner/selection", "planner/progress", "robot/trajectory",
                "robot/joint_states", "robot/status", "scanner/profile", "scanner/cloud", "foxglove/tf",
                "foxglove/scene", "foxglove/path", "foxglove/cloud"} <= topics, topics
        other = "cell2" if cid == "cell1" else "cell1"
        assert not list((tmp_path / cid / "clouds").glob(f"{other}-*"))


def test_recorder_survives_kill_9(tmp_path):
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    log = open(tmp_path / "log.txt", "w")  # noqa: SIM115 - the processes write it until the test ends
    router = start(["router", "--listen", ep], log)
    wait_port(port)
    rec = start(["record", "--connect", ep, "--out", str(tmp_path), "--chunk-s", "0.3"], log)
    s = zenoh.open(zenoh_config(connect=[ep], mode="client"))
    try:
        wait_alive(s, "cell1", {"recorder"}, 60)
        wait_subscribed(s, "scancell/cell1/robot/status")
        pub = s.declare_publisher("scancell/cell1/robot/status", congestion_control=zenoh.CongestionControl.BLOCK)
        for i in range(300):
            doc = {"stamp_ns": time.time_ns(), "state": "executing", "trajectory_id": f"seq-{i}", "progress": i / 300,
                   "reason": None}
            pub.put(json.dumps(doc).encode())

        def on_disk() -> int:
            files = sorted(tmp_path.glob("*.mcap"))
            return len([1 for t, _, _ in audit.read(files[0]).messages if t.endswith("robot/status")]) if files else 0

        # the recorder's chunks reach the disk while it runs (every 0.3 s): wait until most are there
        durable = eventually(lambda: (n := on_disk()) >= 200 and n, 60, "200 statuses in the recorder's file")
        rec.send_signal(signal.SIGKILL)
        rec.wait(60)
    finally:
        s.close()
        stop([router])
    files = sorted(tmp_path.glob("*.mcap"))
    assert len(files) == 1
    r = audit.read(files[0])
    assert not r.complete
    assert "TRUNCATED" in audit.integrity(r)
    got = [json.loads(d)["trajectory_id"] for t, _, d in r.messages if t.endswith("robot/status")]
    seq = [int(x.split("-")[1]) for x in got]
    assert seq == list(range(len(seq)))                       # a prefix, in order, nothing corrupt
    assert len(seq) >= durable                                # what was on disk before the kill stays
    assert {a[0] for a in r.attachments} >= {"cell.yaml", "robot.urdf"}


def test_audit_flags_tampering_and_truncation(tmp_path):
    from scancell.cell import model as cell_model
    from scancell.service.recorder import McapLog

    cell = cell_model.load()
    log = McapLog(tmp_path, cell, chunk_bytes=4096, chunk_s=0.0)
    for i in range(500):
        log.write("scancell/cell1/robot/status", "robot/status",
                  json.dumps({"stamp_ns": i, "state": "idle", "trajectory_id": None, "progress": 0.0,
                              "reason": None}).encode(), i + 1)
    log.close()
    good = log.files[0]
    assert audit.integrity(audit.read(good)).startswith("OK")
    raw = bytearray(good.read_bytes())
    bad = tmp_path / "tampered.mcap"
    mid = len(raw) // 2
    raw[mid:mid + 8] = bytes(b ^ 0xFF for b in raw[mid:mid + 8])
    bad.write_bytes(bytes(raw))
    assert not audit.integrity(audit.read(bad)).startswith("OK")
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(good.read_bytes()[: len(raw) * 2 // 3])
    msg = audit.integrity(audit.read(cut))
    assert msg.startswith("TRUNCATED") and "recovered" in msg


@pytest.mark.slow
def every_channel_opens_in_foxglove(mcap_path):
    """Every JSON channel's schema keeps to Foxglove's JSON-Schema loader rules, every protobuf
    channel is a foxglove.* message that decodes with its embedded (SDK) schema, and the stamps of
    joint states and transforms are within 50 ms of their log time."""
    from mcap.reader import make_reader

    from tests.helpers import protobuf_class
    from tests.schemas.test_foxglove_loader import problems

    checked, decoders = set(), {}
    with open(mcap_path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            if channel.message_encoding == "json" and schema is not None:
                if schema.id not in checked:
                    assert problems(json.loads(schema.data)) == [], (channel.topic, schema.name)
                    checked.add(schema.id)
                if channel.topic.endswith("foxglove/robot_description"):
                    assert schema.name == "std_msgs/String" and "<robot" in json.loads(message.data)["data"]
                    checked.add("urdf")
                if channel.topic.endswith("robot/joint_states"):
                    assert abs(message.log_time - json.loads(message.data)["stamp_ns"]) <= 50_000_000
            elif channel.message_encoding == "protobuf":
                assert schema.name.startswith("foxglove.")
                if schema.id not in decoders:
                    decoders[schema.id] = protobuf_class(schema.name, schema.data)
                decoded = decoders[schema.id].FromString(message.data)
                if schema.name == "foxglove.FrameTransforms":
                    stamp = decoded.transforms[0].timestamp
                    assert abs(message.log_time - (stamp.seconds * 10**9 + stamp.nanos)) <= 50_000_000
    assert "urdf" in checked and {"foxglove.FrameTransforms", "foxglove.SceneUpdate", "foxglove.PointCloud"} <= {
        cls.DESCRIPTOR.full_name for cls in decoders.values()}


def test_idle_connections_do_not_keep_the_cell_s_sessions_out(tmp_path):
    """Slow-loris against the generated router: 250 idle TCP connections that never finish a handshake;
    the cell's own accounts still open their sessions (the router's accept limits: a handshake must
    finish within 2 s, and thousands may be pending). With Zenoh's defaults (100 pending) none open."""
    import socket

    from scancell.cell.config import CELL_DIR, read_yaml
    from scancell.service import security

    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    b = security.init(tmp_path / "secure", [(read_yaml(CELL_DIR / "cells" / "default.yaml"), CELL_DIR / "cells")],
                      [ep], [ep], ["operator"])
    unicast = json.loads(b.router.read_text().split("\n", 1)[1])["transport"]["unicast"]
    assert unicast == security.ROUTER_ACCEPT
    log = open(tmp_path / "log.txt", "w")  # noqa: SIM115 - the processes write it until the test ends
    router = start(["router", "--zenoh", str(b.router)], log)
    idle = []
    try:
        wait_port(port)
        for _ in range(250):
            idle.append(socket.create_connection(("127.0.0.1", port), timeout=10))
        opened = []
        for role in ("controller", "operator", "planner", "robot"):
            s = zenoh.open(zenoh.Config.from_file(str(b.config("cell1", role))))
            opened.append(s)
            assert str(s.zid())
        for s in opened:
            s.close()
    finally:
        for c in idle:
            c.close()
        stop([router])
