"""The ``scancell`` entry point, run as a user runs it (a subprocess of the installed script)."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

SCRIPT = Path(sys.executable).parent / "scancell"


def run(*args, check_code=0):
    proc = subprocess.run([str(SCRIPT), *args], capture_output=True, text=True, timeout=120)
    assert proc.returncode == check_code, proc.stderr
    return proc


def test_help_on_every_subcommand(capsys):
    """The entry point's help names every subcommand; each subcommand's help (the same parser, in
    this process: a process per subcommand only repeats the import) exits 0 with its usage."""
    from scancell.service.cli.main import build_parser

    parser = build_parser()
    commands = set(next(a for a in parser._actions if a.dest == "command").choices)
    assert {"fk", "ik", "urdf", "cell", "paper", "plan", "serve", "select", "watch", "sim", "router", "record",
            "audit", "demo", "warmup", "secure", "foxglove", "ros2", "console", "console-account", "stop",
            "robot"} == commands
    top = run("--help").stdout
    assert "usage: scancell " + "serve" in run("serve", "--help").stdout
    for c in commands:
        assert c in top
        with pytest.raises(SystemExit) as exit_:
            build_parser().parse_args([c, "--help"])
        assert exit_.value.code == 0
        assert "usage: scancell " + c in capsys.readouterr().out


def test_fk_then_ik_round_trip():
    q = [0.4, -1.1, 1.2, -1.5, 1.4, 0.3]
    fk = json.loads(run("fk", "--joints", *map(str, q)).stdout)
    assert fk["frame"] == "world" and fk["in_range"]
    tcp = fk["tcp"]
    out = run("ik", "--position", *map(str, tcp["position"]), "--quaternion", *map(str, tcp["quaternion"]),
              "--frame", "tcp", "--near", *map(str, q)).stdout
    sols = json.loads(out)["solutions"]
    assert 1 <= len(sols) <= 8
    assert np.allclose(sols[0]["joints"], q, atol=1e-6)


def test_ik_unreachable_exits_nonzero_with_json():
    proc = run("ik", "--position", "3", "0", "0", "--quaternion", "0", "0", "0", "1", check_code=3)
    err = json.loads(proc.stdout)
    assert err["code"] == "UNREACHABLE" and "reach" in err["message"]
    assert "UNREACHABLE" in proc.stderr


def test_bad_input_is_a_structured_error(tmp_path):
    proc = run("fk", "--joints", "nan", "0", "0", "0", "0", "0", check_code=3)
    assert json.loads(proc.stdout)["code"] == "INVALID_REQUEST"
    proc = run("ik", "--position", "0.3", "0", "0.3", "--quaternion", "0", "0", "0", "0", check_code=3)
    assert "quaternion" in json.loads(proc.stdout)["message"]
    bad = tmp_path / "cell.yaml"
    bad.write_text("cell_id: x\n")
    proc = run("cell", str(bad), check_code=3)
    err = json.loads(proc.stdout)
    assert err["code"] == "INVALID_REQUEST" and err["details"]["field"] == "(root)"
    assert run("fk", "--joints", "1", "2", check_code=2).returncode == 2


def test_cell_summary_and_urdf():
    summary = json.loads(run("cell").stdout)
    assert summary["cell_id"] == "cell1" and "workpiece" in summary["collision_bodies"]
    urdf = run("urdf").stdout
    assert urdf.startswith("<?xml") and 'name="tcp"' in urdf


@pytest.mark.slow
def test_paper_reproduction_writes_its_files(tmp_path):
    proc = run("paper", "--out", str(tmp_path), "--population", "16", "--generations", "12")
    summary = json.loads(proc.stdout)
    assert summary["verified"].split("/")[0] == summary["verified"].split("/")[1]
    for name in summary["files"]:
        assert (tmp_path / name).stat().st_size > 0
    result = json.loads((tmp_path / "pareto.json").read_text())
    assert result["task_id"] == "paper-table2" and len(result["via_points"]) == 13
    c = result["candidates"][result["recommended"]]
    assert set(c["peaks"]) == {"velocity_rad_s", "acceleration_rad_s2", "jerk_rad_s3", "torque_nm"}
    assert len(c["durations_s"]) == 12 and c["min_clearance_m"] > 0
    report = (tmp_path / "report.md").read_text()
    assert "Table 5" in report and "Table 3" in report and "14.86" in report
    T = [c["time_s"] for c in result["candidates"]]
    assert f"| time | {min(T):.2f} s | {max(T):.2f} s | {(max(T) - min(T)) / min(T):.1%} |" in report
    assert "certified for all t" in report
    assert "NSGA-II generation" in proc.stderr
    assert run("paper", "--generations", "0", "--out", str(tmp_path), check_code=3).returncode == 3
    assert "--free-knots" in run("paper", "--free-knots", "9", "--out", str(tmp_path), check_code=3).stderr


def test_the_paper_s_free_knot_row_is_verified_plotted_and_written(cell, tmp_path):
    from scancell.service.planning.optimize import time_optimal
    from scancell.service.reports import paper

    ref = paper.reference()
    ref["free_knots"] = ref["free_knots"] | {"max_iterations": 25, "rounds": 1}
    prob = paper.problem(cell)
    anchor = time_optimal(prob).durations_s
    lines: list = []
    fk = paper._free_knots(cell, prob, anchor, ref, 1, tmp_path, lines.append)
    assert fk["status"] == "improved" and fk["verified"] and fk["time_s"] < anchor.sum()
    assert fk["ratio_to_reference"] == pytest.approx(fk["time_s"] / 10.36)
    saved = json.loads((tmp_path / "free_knots.json").read_text())
    assert saved["verification"]["ok"] and len(saved["durations_s"]) == 12 + fk["knots"]
    assert (tmp_path / fk["figure"]).stat().st_size > 0 and "collocation reference" in lines[-1]


def test_plan_local_example_with_figures(tmp_path):
    examples = Path(__file__).resolve().parents[2] / "examples"
    task = json.loads((examples / "tool_poses.json").read_text())
    task["optimizer"] = {"population": 12, "generations": 6}
    f = tmp_path / "task.json"
    f.write_text(json.dumps(task))
    proc = run("plan", str(f), "--local", "--out", str(tmp_path / "out"))
    result = json.loads(proc.stdout)
    assert result["task_id"] == "tool-poses-demo" and result["candidates"]
    assert result["verification"]["ok"]
    for name in ("plan.json", "joints.png", "tcp.png", "path3d.png", "pareto.png"):
        assert (tmp_path / "out" / name).stat().st_size > 0


def test_plan_errors_are_structured(tmp_path):
    f = tmp_path / "bad.json"
    f.write_text('{"task_id": "x", "waypoints": {"joints": [[0, 0, 0, 0, 0, NaN], [0, 0, 0, 0, 0, 0]]}}')
    err = json.loads(run("plan", str(f), "--local", check_code=3).stdout)
    assert err["code"] == "INVALID_REQUEST" and "JSON" in err["message"]
    f.write_text('{"task_id": "far", "waypoints": {"tool_poses": [{"position": [3, 0, 0], "quaternion": [1, 0, 0, 0]}]}}')
    err = json.loads(run("plan", str(f), "--local", check_code=3).stdout)
    assert err["code"] == "UNREACHABLE" and err["task_id"] == "far"
    assert run("plan", str(tmp_path / "missing.json"), "--local", check_code=3)


@pytest.mark.slow
def test_serve_plan_select_watch_through_the_entry_point(tmp_path):
    import signal

    import zenoh

    from scancell.schemas.transport.session import wait_alive, wait_subscribed, zenoh_config
    from tests.helpers import eventually, free_port, wait_port

    ep = f"tcp/127.0.0.1:{free_port()}"
    server = subprocess.Popen([str(SCRIPT), "serve", "--listen", ep, "--state", str(tmp_path / "state.sqlite3"),
                               "--start-from", "task"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True)
    wait_port(int(ep.rsplit(":", 1)[1]), 60)
    me = zenoh.open(zenoh_config(connect=[ep]))
    try:
        wait_alive(me, "cell1", {"planner"}, 60)
        seen = []
        me.declare_subscriber("scancell/cell1/robot/trajectory", lambda x: seen.append(1))
        watch = subprocess.Popen([str(SCRIPT), "watch", "--connect", ep, "--duration", "25"], stdout=subprocess.PIPE,
                                 stderr=subprocess.PIPE, text=True)
        # matched by the watcher (and nothing else)
        wait_subscribed(me, "scancell/cell1/planner/progress/cli-remote", 30)
        examples = Path(__file__).resolve().parents[2] / "examples"
        task = json.loads((examples / "paper_joints.json").read_text())
        task.update(task_id="cli-remote", optimizer={"population": 12, "generations": 6},
                    selection={"mode": "operator"})
        f = tmp_path / "t.json"
        f.write_text(json.dumps(task))
        proc = run("plan", str(f), "--connect", ep, "--no-follow")
        result = json.loads(proc.stdout)
        assert result["task_id"] == "cli-remote" and result["candidates"]
        assert "planned" in proc.stderr
        ack = json.loads(run("select", "cli-remote", "--candidate", "0", "--operator", "carol", "--connect", ep).stdout)
        assert ack["candidate"] == 0 and ack["operator"] == "carol"
        err = json.loads(run("select", "nobody", "--policy", "knee", "--connect", ep, check_code=3).stdout)
        assert err["code"] == "UNKNOWN_TASK"
        eventually(lambda: seen, 60, "the trajectory on the wire")
        watch.send_signal(signal.SIGINT)
        out = watch.communicate(timeout=30)[0]
        assert "planner/progress/cli-remote" in out and "pareto/cli-remote" in out and "robot/trajectory" in out
    finally:
        me.close()
        server.send_signal(signal.SIGTERM)
        assert server.wait(120) == 0
    log = server.stderr.read()
    assert log.index("warm: every kernel run once") < log.index("ready on"), log[-3000:]   # warm before it is seen


@pytest.mark.slow
def test_warmup_fills_numba_s_cache(tmp_path):
    """`scancell warmup` (the Dockerfile runs it) compiles the timing, kinematics and spline kernels
    into numba's on-disk cache, so a later process starts warm."""
    import os

    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    proc = subprocess.run([str(SCRIPT), "warmup"], capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert json.loads(proc.stdout)["warmup_s"] > 0
    cached = {p.name.split(".")[0] for p in tmp_path.rglob("*.nbi")}
    assert {"kernels", "constraints", "kinematics", "spline"} <= cached, cached


def test_secure_init_encrypts_the_keys_and_stop_signs_with_one(tmp_path):
    """``secure init --encrypt-keys`` writes PKCS#8-encrypted keys (the passphrase from the environment
    or a file descriptor, never an argument); ``scancell stop`` with such a key and the passphrase on
    a pipe puts a signed StopRequest that the cell's trust section verifies."""
    import os

    import zenoh

    from scancell.cell.config import load_cell
    from scancell.schemas.messages import StopRequest
    from scancell.schemas.signing import TrustStore
    from scancell.schemas.transport.session import zenoh_config
    from tests.helpers import eventually, free_port

    out = tmp_path / "sec"
    env = {**os.environ, "SCANCELL_KEY_PASSPHRASE": ""}
    short = subprocess.run([str(SCRIPT), "secure", "init", "--out", str(out), "--encrypt-keys"], capture_output=True,
                           text=True, timeout=120, env=env)
    assert short.returncode == 3 and "at least 12 bytes" in short.stderr
    env["SCANCELL_KEY_PASSPHRASE"] = "a passphrase of the cell"
    doc = json.loads(subprocess.run([str(SCRIPT), "secure", "init", "--out", str(out), "--encrypt-keys"],
                                    capture_output=True, text=True, timeout=120, env=env, check=True).stdout)
    c = doc["cells"]["cell1"]
    for f in [c["planner_key"], c["controller_key"], *c["operator_keys"].values()]:
        assert "ENCRYPTED PRIVATE KEY" in Path(f).read_text(), f
    ep = f"tcp/127.0.0.1:{free_port()}"
    me = zenoh.open(zenoh_config(listen=[ep]))
    got: list = []
    me.declare_subscriber("scancell/cell1/robot/stop", lambda s: got.append(s.payload.to_bytes()))
    try:
        r, w = os.pipe()
        os.write(w, b"a passphrase of the cell\n")
        os.close(w)
        bare = {k: v for k, v in os.environ.items() if k != "SCANCELL_KEY_PASSPHRASE"}
        proc = subprocess.Popen([str(SCRIPT), "stop", "--connect", ep, "--reason", "door open", "--signing-key",
                                 c["operator_keys"]["operator"], "--passphrase-fd", str(r)], pass_fds=(r,),
                                stderr=subprocess.PIPE, text=True, env=bare)
        os.close(r)
        assert proc.wait(120) == 0, proc.stderr.read()
        eventually(lambda: got, 60, "the stop")
        trust = TrustStore.of(load_cell(c["cell_file"]).trust)
        note = StopRequest.sender(got[0], trust)
        assert note["verdict"] == "valid" and note["signer"] == "operator" and note["operator"] == "operator"
        assert StopRequest.from_wire(got[0]).reason == "door open"
        # without the passphrase the key does not load: a clear error, exit 3
        err = subprocess.run([str(SCRIPT), "stop", "--connect", ep, "--signing-key", c["controller_key"]],
                             capture_output=True, text=True, timeout=120, env=bare)
        assert err.returncode == 3 and "is encrypted: give its passphrase" in err.stderr
    finally:
        me.close()


def test_the_vendor_protocol_simulator_serves_and_the_adapter_says_when_it_cannot_reach_a_controller():
    """`scancell sim robot --vendor-protocol` answers Elite's protocol on its ports (read with the adapter's
    own client); `scancell robot ec66` against a port where nothing listens is a clear UNREACHABLE, exit 3."""
    import signal

    from scancell.robot.elite_client import EliteClient
    from scancell.schemas.transport.session import free_port, wait_port
    from tests.helpers import eventually

    cmd, mon = free_port(), free_port()
    proc = subprocess.Popen([str(SCRIPT), "sim", "robot", "--vendor-protocol", "--cmd-port", str(cmd),
                             "--monitor-port", str(mon)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_port(cmd, 60)
        client = EliteClient("127.0.0.1", cmd)
        assert client.call("getRobotMode") == 2 and client.call("getServoStatus") is True
        eventually(lambda: len(client.call("get_joint_pos")) == 8, 10, "the joints")
        client.close()
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(30) == 0
    out = run("robot", "ec66", "--host", "127.0.0.1", "--cmd-port", str(free_port()), "--listen",
              f"tcp/127.0.0.1:{free_port()}", check_code=3).stdout
    err = json.loads(out)
    assert err["code"] == "UNREACHABLE" and "--host" in err["message"]
