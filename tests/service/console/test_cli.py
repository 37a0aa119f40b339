"""``scancell console`` and ``scancell console-account`` as a user runs them: a real process on a
real router, reached over HTTP; its errors are the contract's JSON with exit 3."""
import json
import signal
import subprocess
import sys
import urllib.request
from pathlib import Path

from tests.helpers import free_port, wait_port

EXE = str(Path(sys.executable).parent / "scancell")


def run(*args, stdin: str | None = None):
    return subprocess.run([EXE, *args], input=stdin, capture_output=True, text=True, timeout=60)


def test_accounts_from_the_command_line_and_a_console_process(tmp_path):
    accounts = tmp_path / "console_accounts.yaml"
    r = run("console-account", str(accounts), "alice", "--password-stdin", stdin="alice-password\n")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["operator"] == "alice" and "alice-password" not in accounts.read_text()
    r = run("console-account", str(accounts), "bob", "--password-stdin", stdin="short\n")
    assert r.returncode == 3 and json.loads(r.stdout)["details"]["field"] == "password"
    r = run("console", "--connect", "tcp/127.0.0.1:1")
    assert r.returncode == 3 and json.loads(r.stdout)["details"]["field"] == "--accounts"
    r = run("console", "--accounts", str(accounts), "--listen", "nonsense")
    assert r.returncode == 3 and json.loads(r.stdout)["details"]["field"] == "--listen"

    ep = f"tcp/127.0.0.1:{free_port()}"
    router = subprocess.Popen([EXE, "router", "--listen", ep], stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    port = free_port()
    console = None
    try:
        wait_port(int(ep.rsplit(":", 1)[1]))
        console = subprocess.Popen([EXE, "console", "--accounts", str(accounts), "--connect", ep, "--listen",
                                    f"127.0.0.1:{port}"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        wait_port(port, 60)
        url = f"http://127.0.0.1:{port}"
        req = urllib.request.Request(url + "/api/login", data=json.dumps({"operator": "alice", "password":
                                     "alice-password"}).encode(), headers={"Content-Type": "application/json"})
        with urllib.request.urlopen(req, timeout=10) as resp:
            assert json.loads(resp.read()) == {"operator": "alice", "signed": False}
            cookie = resp.headers["Set-Cookie"].split(";")[0]
        req = urllib.request.Request(url + "/api/state", headers={"Cookie": cookie})
        with urllib.request.urlopen(req, timeout=10) as resp:
            state = json.loads(resp.read())
        assert state["cell_id"] == "cell1" and state["tasks"] == []
        console.send_signal(signal.SIGTERM)
        out, err = console.communicate(timeout=30)
        assert console.returncode == 0, err
        assert json.loads(out)["url"] == url and "operator console of cell 'cell1'" in err
    finally:
        if console is not None and console.poll() is None:
            console.kill()
        router.send_signal(signal.SIGTERM)
        router.wait(60)
