"""The console attacked as an attacker would, on a real uvicorn server over loopback with a real Zenoh
link: no secret leaves through /files whatever the data folders hold, no cross-site request or
WebSocket reaches the cell, every answer carries the security headers, failed logins slow down
their own source and never lock the operator out, and account and bundle files stay private."""
import asyncio
import http.client
import json
import os
import threading
import time

import pytest
import websockets

from scancell.cell.config import CELL_DIR, read_yaml
from scancell.schemas.keys import CellKeys
from scancell.schemas.transport.session import wait_subscribed
from scancell.service import security
from scancell.service.console import accounts as acc
from scancell.service.console.accounts import Accounts, set_password
from scancell.service.console.app import Console, servable
from scancell.service.console.board import Board, CellLink
from scancell.service.console.server import HttpThread
from tests.helpers import LoopbackPair

SECRET_MARKS = (b"PRIVATE KEY", b"usrpwd", b"scrypt:", b"password", b"key_id:")


class Client:
    """http.client from a chosen loopback source address, with the console's cookie once logged in."""

    def __init__(self, port: int, source: str = "127.0.0.1"):
        self.port, self.source, self.cookie = port, source, None

    def request(self, method: str, path: str, body=None, headers=None) -> tuple[int, dict, bytes]:
        conn = http.client.HTTPConnection("127.0.0.1", self.port, timeout=30, source_address=(self.source, 0))
        h = dict(headers or {})
        if self.cookie:
            h["Cookie"] = self.cookie
        data = body if isinstance(body, bytes) or body is None else json.dumps(body).encode()
        if data is not None:
            h.setdefault("Content-Type", "application/json")
        conn.request(method, path, body=data, headers=h)
        r = conn.getresponse()
        out = (r.status, {k.lower(): v for k, v in r.getheaders()}, r.read())
        conn.close()
        return out

    def login(self, name: str, password: str) -> tuple[int, dict]:
        status, headers, raw = self.request("POST", "/api/login", {"operator": name, "password": password})
        if status == 200:
            self.cookie = headers["set-cookie"].split(";", 1)[0]
        return status, json.loads(raw)


@pytest.fixture(scope="module")
def console(cell, tmp_path_factory):
    """A console whose data folder is a demo's output, the secure bundle of `scancell secure init`
    included, plus secrets an integrator left lying about outside the bundle."""
    root = tmp_path_factory.mktemp("hardening")
    data = root / "demo"
    data.mkdir()
    doc = read_yaml(CELL_DIR / "cells" / "default.yaml")
    security.init(data / "secure", [(doc, CELL_DIR / "cells")], ["tcp/127.0.0.1:7447"], ["tcp/127.0.0.1:7447"],
                  ["operator", "alice"], tls=True)
    for name, content in {"cloud.ply": b"ply\nformat ascii 1.0\nend_header\n", "report.md": b"# report\n",
                          "pareto.png": b"\x89PNG\r\n\x1a\n", "pareto.json": b'{"task_id": "t"}',
                          "rec/cell1.mcap": b"\x89MCAP0\r\n" * 2, "stray.key": b"-----BEGIN PRIVATE KEY-----\n",
                          "planner.json5": b'{"usrpwd": {"password": "x"}}', "users.txt": b"u:password\n",
                          "console_accounts.yaml": b"accounts: {a: {password: 'scrypt:...'}}\n",
                          "notes.txt": b"password is hunter2\n", "cell.yaml": b"trust: {}\n"}.items():
        (data / name).parent.mkdir(parents=True, exist_ok=True)
        (data / name).write_bytes(content)
    (data / "secure" / "cell1" / "front.png").write_bytes(b"\x89PNG\r\n\x1a\n")   # servable kind, secret folder
    set_password(root / "accounts.yaml", "alice", "alice-password")
    net = LoopbackPair()
    stops, arrived = [], threading.Event()
    sub = net.server.declare_subscriber(CellKeys(cell.cell_id).robot_stop,
                                        lambda s: (stops.append(json.loads(s.payload.to_bytes())), arrived.set()))
    board = Board(cell.cell_id)
    link = CellLink(board, net.client)
    wait_subscribed(net.client, CellKeys(cell.cell_id).robot_stop)
    c = Console(cell, board, link, Accounts.load(root / "accounts.yaml"), [data])
    http_ = HttpThread(c.app, "127.0.0.1", 0)
    yield {"port": http_.port, "data": data, "stops": stops, "arrived": arrived, "root": root}
    http_.close()
    link.close()
    sub.undeclare()
    net.close()


def test_every_file_under_every_served_folder_is_downloaded_and_none_is_a_secret(console):
    alice = Client(console["port"])
    assert alice.login("alice", "alice-password")[0] == 200
    data = console["data"]
    served, refused = [], []
    for f in sorted(p for p in data.rglob("*") if p.is_file()):
        rel = f.relative_to(data.parent)
        status, _, body = alice.request("GET", f"/files/{rel}")
        (served if status == 200 else refused).append(str(f.relative_to(data)))
        if status == 200:
            assert not any(m in body for m in SECRET_MARKS), rel
        else:
            assert status == 404 and json.loads(body)["code"] == "INVALID_REQUEST"
    assert sorted(served) == ["cloud.ply", "pareto.json", "pareto.png", "rec/cell1.mcap", "report.md"]
    # the whole bundle is refused: keys, passwords, Zenoh configurations, accounts, certificates, and even
    # an image someone put in it
    assert {"secure/users.txt", "secure/router.json5", "secure/cell1/planner.key", "secure/cell1/planner.json5",
            "secure/cell1/operator-operator.key", "secure/cell1/console_accounts.yaml",
            "secure/cell1/console-passwords.txt", "secure/cell1/front.png", "stray.key", "users.txt"} <= set(refused)
    assert not servable((data / "secure" / "cell1" / "front.png").resolve())
    # traversal out of the data folder is still refused
    assert alice.request("GET", "/files/demo/../accounts.yaml")[0] == 404


def test_a_cross_site_request_never_stops_the_robot_and_the_page_s_own_does(console):
    alice = Client(console["port"])
    assert alice.login("alice", "alice-password")[0] == 200
    here = f"http://127.0.0.1:{console['port']}"
    hostile = [({"Origin": "http://evil.example"}, b"{}", "application/json", 403),
               ({"Origin": "http://127.0.0.1:1"}, b"{}", "application/json", 403),          # same site, other port
               ({"Origin": "null"}, b"{}", "application/json", 403),
               ({"Sec-Fetch-Site": "cross-site"}, b"{}", "application/json", 403),
               ({"Sec-Fetch-Site": "same-site", "Origin": here}, b"{}", "application/json", 403),
               ({}, b"a=1", "application/x-www-form-urlencoded", 415),                      # a form, no Origin
               ({"Origin": "http://evil.example"}, b"a=1", "text/plain", 403)]
    for path in ("/api/robot/stop", "/api/tasks/t/select", "/api/logout"):
        for headers, body, ctype, want in hostile:
            status, h, raw = alice.request("POST", path, body, {**headers, "Content-Type": ctype})
            assert status == want, (path, headers, raw)
            assert json.loads(raw)["code"] in ("UNAUTHORIZED", "INVALID_REQUEST")
            assert "content-security-policy" in h
    assert alice.request("GET", "/api/me")[0] == 200                     # the hostile logouts did nothing
    assert console["stops"] == []
    status, _, raw = alice.request("POST", "/api/robot/stop", {}, {"Origin": here, "Sec-Fetch-Site": "same-origin"})
    assert status == 200, raw
    assert console["arrived"].wait(60) and console["stops"][0]["operator"] == "alice"


def test_a_websocket_from_another_origin_is_refused_even_with_the_cookie(console):
    alice = Client(console["port"])
    assert alice.login("alice", "alice-password")[0] == 200
    url = f"ws://127.0.0.1:{console['port']}/ws"

    async def connect(origin):
        async with websockets.connect(url, additional_headers={"Cookie": alice.cookie}, origin=origin) as ws:
            try:
                return json.loads(await asyncio.wait_for(ws.recv(), 30))
            except websockets.ConnectionClosed as exc:
                return exc.rcvd.code if exc.rcvd else None

    for origin in ("http://evil.example", "http://localhost:1"):
        try:
            got = asyncio.run(connect(origin))
        except websockets.InvalidStatus as exc:          # refused during the handshake
            got = exc.response.status_code
        assert got in (403, 4403), (origin, got)
    snapshot = asyncio.run(connect(f"http://127.0.0.1:{console['port']}"))
    assert isinstance(snapshot, dict) and "tasks" in snapshot


def test_every_answer_carries_the_security_headers(console):
    c = Client(console["port"])
    for path in ("/", "/api/me", "/static/console.js", "/files/x"):
        _, h, _ = c.request("GET", path)
        csp = h["content-security-policy"]
        assert "frame-ancestors 'none'" in csp and "'unsafe-inline'" not in csp.split("script-src", 1)[1].split(";")[0]
        assert h["x-content-type-options"] == "nosniff" and h["x-frame-options"] == "DENY"
    _, _, page = c.request("GET", "/")
    assert b"<script>" not in page and b"onclick" not in page.lower()       # no inline script to allow


def test_an_attacker_s_failed_logins_never_lock_the_operator_out(console):
    import math

    attacker, operator = Client(console["port"], "127.0.0.2"), Client(console["port"], "127.0.0.1")
    heard, ok = 0, 0
    t0 = time.monotonic()
    for i in range(40):
        status, doc = attacker.login("alice", f"guess-{i}")
        assert status == 401
        heard += "retry_after_s" not in doc["details"]                # a password the console checked
        status, _ = operator.login("alice", "alice-password")
        ok += status == 200
    elapsed = time.monotonic() - t0
    assert ok == 40                                    # the operator got in every time
    # the attacker's source was slowed: after the free tries each one waits twice as long as the last,
    # so in `elapsed` seconds at most log2(elapsed / base + 1) more of its guesses were even checked
    assert heard <= acc.THROTTLE_FREE + math.floor(math.log2(elapsed / acc.THROTTLE_BASE_S + 1)) + 1, (heard, elapsed)
    assert heard < 40


def test_back_off_doubles_per_failure_and_a_success_clears_the_source(tmp_path, monkeypatch):
    set_password(tmp_path / "a.yaml", "alice", "alice-password")
    a = Accounts.load(tmp_path / "a.yaml")
    clock = [1000.0]
    monkeypatch.setattr(acc.time, "monotonic", lambda: clock[0])
    waits = []
    for _ in range(acc.THROTTLE_FREE + 8):
        with pytest.raises(acc.PlanError) as e:
            a.login("alice", "wrong", "10.1.1.1")
        assert "wrong operator name or password" in e.value.message
        waits.append(a._failures["10.1.1.1"][1] - clock[0])
        if waits[-1] > 0:
            with pytest.raises(acc.PlanError) as e:         # during the wait: refused unheard, even when right
                a.login("alice", "alice-password", "10.1.1.1")
            assert "try again" in e.value.message and e.value.details["retry_after_s"] == waits[-1]
        assert a.login("alice", "alice-password", "10.2.2.2").name == "alice"        # another source: fine
        clock[0] += waits[-1]
    free = acc.THROTTLE_FREE - 1
    assert waits[:free] == [0.0] * free
    grown = waits[free:]
    assert grown[0] == acc.THROTTLE_BASE_S and all(b == min(2 * x, acc.THROTTLE_MAX_S) for x, b in zip(grown,
                                                                                                       grown[1:]))
    assert a.login("alice", "alice-password", "10.1.1.1").name == "alice"
    assert "10.1.1.1" not in a._failures


def test_account_and_bundle_files_stay_private(tmp_path):
    f = tmp_path / "accounts.yaml"
    f.write_text("accounts: {}\n")
    os.chmod(f, 0o644)
    set_password(f, "alice", "alice-password")
    assert f.stat().st_mode & 0o777 == 0o600
    set_password(f, "bob", "bob-password")                     # a rewrite keeps it so
    assert f.stat().st_mode & 0o777 == 0o600 and not list(tmp_path.glob(".*.tmp"))
    b = security.init(tmp_path / "secure", [(read_yaml(CELL_DIR / "cells" / "default.yaml"), CELL_DIR / "cells")],
                      ["tcp/127.0.0.1:7447"], ["tcp/127.0.0.1:7447"], ["operator"], tls=True)
    for d in [b.root, *[p for p in b.root.rglob("*") if p.is_dir()]]:
        assert d.stat().st_mode & 0o777 == 0o700, d
    for p in b.root.rglob("*"):
        if p.is_file() and p.suffix in (".key", ".json5", ".txt", ".yaml") and p.name != "cell.yaml":
            assert p.stat().st_mode & 0o077 == 0, p
    assert (b.root / security.SECRETS_MARKER).is_file()


FOREIGN_PAGE = """<!doctype html><html><body>
<iframe name="sink" id="sink"></iframe>
<form id="f1" method="POST" action="{console}/api/robot/stop" target="sink" enctype="text/plain">
  <input name='{{"operator":"x","a":"' value='"}}'></form>
<form id="f2" method="POST" action="{console}/api/robot/stop" target="sink"><input name="a" value="1"></form>
<script>
window.results = {{}};
const done = (k, v) => {{ window.results[k] = v; }};
let loads = 0;
window.addEventListener("load", () => {{       // the frame's own blank page loaded: then one form after the other
  document.getElementById("sink").addEventListener("load", () => {{
    loads += 1;
    if (loads === 1) document.getElementById("f2").submit(); else done("forms", "sent");
  }});
  document.getElementById("f1").submit();
}});
fetch("{console}/api/robot/stop", {{method: "POST", mode: "no-cors", credentials: "include",
  headers: {{"Content-Type": "text/plain"}}, body: "{{}}"}}).then(() => done("no_cors", "sent"), e => done("no_cors", "error"));
fetch("{console}/api/robot/stop", {{method: "POST", credentials: "include",
  headers: {{"Content-Type": "application/json"}}, body: "{{}}"}}).then(r => done("json", r.status), e => done("json", "blocked"));
const ws = new WebSocket("{ws}/ws");
ws.onmessage = (m) => done("ws", "message: " + String(m.data).slice(0, 40));
ws.onclose = (e) => {{ if (!("ws" in window.results)) done("ws", "closed " + e.code); }};
</script></body></html>"""


def test_a_foreign_page_in_chromium_cannot_stop_the_robot_or_read_the_cell(console):
    """A real browser with the operator logged in (its session cookie in the browser) opens a page of
    another origin (a local web page on another port, the same site, and one on another site): its
    form posts, no-cors and JSON fetches and WebSocket reach nothing; the console's own page, the
    control, stops the robot."""
    import functools
    import http.server
    import shutil
    from pathlib import Path

    from playwright.sync_api import sync_playwright

    from tests.helpers import eventually

    chromium = shutil.which("chromium") or "/usr/bin/chromium"
    assert Path(chromium).exists(), "Chromium from the system packages is missing: `bash scripts/setup.sh --browser`"
    folder = console["root"] / "foreign"
    folder.mkdir(exist_ok=True)
    for host in ("127.0.0.1", "localhost"):
        base = f"http://{host}:{console['port']}"
        (folder / f"{host}.html").write_text(FOREIGN_PAGE.format(console=base, ws=base.replace("http", "ws")))
    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(folder))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    n0 = len(console["stops"])
    try:
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=chromium, args=["--headless", "--no-sandbox", "--disable-gpu"])
            ctx = browser.new_context()
            console_url = f"http://127.0.0.1:{console['port']}"
            r = ctx.request.post(console_url + "/api/login", data={"operator": "alice", "password": "alice-password"})
            assert r.status == 200 and any(c["name"] for c in ctx.cookies(console_url))
            page = ctx.new_page()
            for origin in (f"http://127.0.0.1:{server.server_address[1]}/127.0.0.1.html",    # same site, other port
                           f"http://localhost:{server.server_address[1]}/127.0.0.1.html",    # another site
                           f"http://localhost:{server.server_address[1]}/localhost.html"):
                page.goto(origin)
                try:
                    results = eventually(lambda: (lambda r: r if len(r) == 4 else None)(page.evaluate("window.results")),
                                         20, f"the foreign page's four attempts from {origin}")
                except AssertionError as exc:
                    raise AssertionError(page.evaluate("window.results")) from exc
                assert not str(results["ws"]).startswith("message"), (origin, results)
                assert results["json"] in ("blocked", 403), (origin, results)
            assert len(console["stops"]) == n0, console["stops"][n0:]
            # the control: the console's own page, logged in, stops the robot
            page.goto(console_url + "/")
            status = page.evaluate("""() => fetch("/api/robot/stop", {method: "POST", credentials: "same-origin",
                                      headers: {"Content-Type": "application/json"}, body: "{}"}).then(r => r.status)""")
            assert status == 200
            eventually(lambda: len(console["stops"]) > n0, 60, "the console page's own stop")
            assert console["stops"][n0]["operator"] == "alice"
            browser.close()
    finally:
        server.shutdown()
