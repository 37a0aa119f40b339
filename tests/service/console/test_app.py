"""The console's HTTP API and WebSocket on a real uvicorn server over loopback, with a board fed the
contract's messages: logins, what a logged-out client gets, previews, and hostile requests, each
answered with the contract's error document (never a stack trace)."""
import asyncio
import http.cookiejar
import json
import urllib.error
import urllib.request

import numpy as np
import pytest
import websockets

from scancell.schemas.messages import ParetoFront, PlanProgress, SelectionMode, SelectionRefusal, Stage
from scancell.schemas.wire import now_ns
from scancell.service.console.accounts import Accounts, set_password
from scancell.service.console.app import Console
from scancell.service.console.board import Board
from scancell.service.console.server import HttpThread
from tests.helpers import small_joint_result


class Browser:
    """urllib with a cookie jar: (status, JSON document) of each request."""

    def __init__(self, base: str):
        self.base = base
        self.jar = http.cookiejar.CookieJar()
        self.opener = urllib.request.build_opener(urllib.request.HTTPCookieProcessor(self.jar))

    def call(self, path: str, body=None, content_type: str = "application/json", raw: bytes | None = None):
        data = raw if raw is not None else (None if body is None else json.dumps(body).encode())
        req = urllib.request.Request(self.base + path, data=data, method="POST" if data is not None else "GET",
                                     headers={"Content-Type": content_type} if data is not None else {})
        try:
            with self.opener.open(req, timeout=30) as r:
                return r.status, r.read()
        except urllib.error.HTTPError as e:
            return e.code, e.read()

    def json(self, path: str, body=None, **kw):
        status, raw = self.call(path, body, **kw)
        return status, json.loads(raw)

    def cookie(self) -> str:
        return "; ".join(f"{c.name}={c.value}" for c in self.jar)


@pytest.fixture(scope="module")
def served(cell, tmp_path_factory):
    root = tmp_path_factory.mktemp("console")
    (root / "data").mkdir()
    (root / "data" / "cloud.ply").write_bytes(b"ply\nformat ascii 1.0\nend_header\n")
    (root / "secret.txt").write_text("not for the page")
    set_password(root / "accounts.yaml", "alice", "alice-password")
    board = Board(cell.cell_id)
    console = Console(cell, board, None, Accounts.load(root / "accounts.yaml"), [root / "data"])
    http_ = HttpThread(console.app, "127.0.0.1", 0)
    yield http_.url, board, root
    http_.close()


def test_logged_out_clients_get_the_login_and_nothing_else(served):
    url, board, _ = served
    b = Browser(url)
    status, page = b.call("/")
    assert status == 200 and b"Operator login" in page and b"/static/vendor/plotly.min.js" in page
    status, js = b.call("/static/vendor/plotly.min.js")
    assert status == 200 and len(js) > 1_000_000          # served locally, no CDN
    for path in ("/api/state", "/api/me", "/api/part", "/api/tasks/x", "/files/data/cloud.ply"):
        status, doc = b.json(path)
        assert status == 401 and doc["code"] == "UNAUTHORIZED" and doc["details"]["field"] == "login", path
    status, doc = b.json("/api/tasks/x/select", {"candidate": 0})
    assert status == 401 and doc["code"] == "UNAUTHORIZED"


def test_login_refuses_wrong_passwords_and_malformed_bodies(served):
    url, _, _ = served
    b = Browser(url)
    cases = [({"operator": "alice", "password": "wrong"}, "application/json", 401, "UNAUTHORIZED"),
             ({"operator": "nobody", "password": "alice-password"}, "application/json", 401, "UNAUTHORIZED"),
             ({"operator": "alice"}, "application/json", 400, "INVALID_REQUEST"),
             ({"operator": ["alice"], "password": "x"}, "application/json", 400, "INVALID_REQUEST"),
             ({"operator": "alice", "password": "alice-password"}, "text/plain", 415, "INVALID_REQUEST")]
    for body, ctype, want_status, want_code in cases:
        status, doc = b.json("/api/login", body, content_type=ctype)
        assert (status, doc["code"]) == (want_status, want_code), (body, doc)
        assert "Traceback" not in json.dumps(doc)
    for raw in (b"{", b"[1, 2]", b"\xff\xfe", b"null", b'{"operator": "alice", "password": NaN}',
                b'{"operator": "' + b"a" * 70_000 + b'", "password": "x"}'):
        status, doc = b.json("/api/login", raw=raw)
        assert status == 400 and doc["code"] == "INVALID_REQUEST" and doc["details"]["field"] == "body", raw
    assert b.json("/api/me")[0] == 401
    status, doc = b.json("/api/login", {"operator": "alice", "password": "alice-password"})
    assert status == 200 and doc == {"operator": "alice", "signed": False}
    assert b.json("/api/me")[1]["operator"] == "alice"
    assert b.json("/api/logout", {})[0] == 200
    assert b.json("/api/me")[0] == 401


def _logged_in(url) -> Browser:
    b = Browser(url)
    assert b.json("/api/login", {"operator": "alice", "password": "alice-password"})[0] == 200
    return b


def test_a_task_its_front_and_a_candidates_preview(served, cell):
    url, board, _ = served
    res = small_joint_result(cell)
    board.on_progress(PlanProgress("t-preview", now_ns(), Stage.OPTIMISE, 120.0, generation=3, generations=10))
    b = _logged_in(url)
    status, state = b.json("/api/state")
    t = next(t for t in state["tasks"] if t["task_id"] == "t-preview")
    assert t["state"] == "planning" and t["generation"] == 3 and not t["has_front"]
    import dataclasses

    board.on_result(dataclasses.replace(res, task_id="t-preview"))
    board.on_front(json.loads(ParetoFront.of(dataclasses.replace(res, task_id="t-preview"),
                                             SelectionMode.OPERATOR).to_wire()))
    status, d = b.json("/api/tasks/t-preview")
    assert status == 200 and d["state"] == "front_ready" and len(d["candidates_detail"]) == len(res.candidates)
    assert set(d["policies"]) == {"knee", "min_time", "min_jerk", "min_energy"}
    times = [c["time_s"] for c in d["candidates_detail"]]
    assert d["policies"]["min_time"] == int(np.argmin(times))
    assert all(0 < c["peak_ratio"]["velocity_rad_s"] <= 1.0 + 1e-9 for c in d["candidates_detail"])
    status, p = b.json(f"/api/tasks/t-preview/candidates/{res.recommended}")
    assert status == 200 and len(p["t"]) == 400 and len(p["position"]) == 6 and len(p["position"][0]) == 400
    assert abs(p["t"][-1] - res.candidates[res.recommended].time_s) < 1e-3
    assert np.allclose(np.array(p["position"])[:, 0], res.via_points[0], atol=1e-6)
    vmax = np.asarray(p["limits"]["velocity_rad_s"])
    assert (np.abs(np.array(p["velocity"])).max(axis=1) <= vmax + 1e-6).all()
    assert len(p["tcp"]) == 3
    for path, code, status_ in (("/api/tasks/t-preview/candidates/999", "INVALID_REQUEST", 400),
                                ("/api/tasks/nope", "UNKNOWN_TASK", 404),
                                ("/api/tasks/nope/candidates/0", "UNKNOWN_TASK", 404),
                                ("/api/tasks/t-preview/coverage", "INVALID_REQUEST", 400),   # a joints task
                                ("/api/tasks/t-preview/cloud", "INVALID_REQUEST", 400),
                                ("/api/tasks/t-preview/audit", "INVALID_REQUEST", 400),
                                ("/api/nothing-here", "UNKNOWN_TASK", 404)):
        s, doc = b.json(path)
        assert (s, doc["code"]) == (status_, code), (path, doc)
    status, part = b.json("/api/part")
    assert status == 200 and len(part["triangles"][0]) <= 6000 and len(part["vertices"]) == 3


def test_hostile_selections_and_paths(served):
    url, board, _ = served
    b = _logged_in(url)
    for body in ({"candidate": 0, "policy": "knee"}, {}, {"candidate": "0"}, {"candidate": True},
                 {"candidate": 1.5}):
        s, doc = b.json("/api/tasks/t-preview/select", body)
        assert s == 400 and doc["code"] == "INVALID_REQUEST" and doc["details"]["field"] == "candidate", body
    s, doc = b.json("/api/tasks/t-preview/select", {"candidate": 0})   # no link to a cell in this console
    assert s == 500 and doc["code"] == "INTERNAL" and "no link" in doc["message"]
    assert b.call("/files/data/cloud.ply")[1].startswith(b"ply")
    for path in ("/files/secret.txt", "/files/data/../secret.txt", "/files/%2e%2e/secret.txt",
                 "/files/data/missing.ply", "/files//etc/passwd"):
        s, doc = b.json(path)
        assert s == 404 and doc["code"] == "INVALID_REQUEST", path


def test_the_websocket_sends_a_snapshot_then_each_change_and_refuses_strangers(served):
    url, board, _ = served
    b = _logged_in(url)
    ws_url = url.replace("http", "ws") + "/ws"

    async def talk():
        async with websockets.connect(ws_url, additional_headers={"Cookie": b.cookie()}) as ws:
            snap = json.loads(await asyncio.wait_for(ws.recv(), 10))
            assert snap["type"] == "snapshot" and snap["cell_id"] == board.cell_id
            stamp = now_ns()
            board.on_refusal(json.loads(SelectionRefusal("t-ws", stamp, "INVALID_REQUEST", "already selected",
                                                         {"task_id": "t-ws", "candidate": 2, "operator": "bob"})
                                        .to_wire()))
            ev = json.loads(await asyncio.wait_for(ws.recv(), 10))     # the refusal is an event to acknowledge
            assert ev["type"] == "event" and ev["event"]["severity"] == "warning" and not ev["event"]["acked_by"]
            assert "candidate 2 by bob was refused" in ev["event"]["text"] and ev["event"]["task_id"] == "t-ws"
            event_id = ev["event"]["id"]
            ev = json.loads(await asyncio.wait_for(ws.recv(), 10))
            assert ev["type"] == "task" and ev["task"]["refusals"][0]["operator"] == "bob"
            assert ev["task"]["refusals"][0]["candidate"] == 2
            status, acked = await asyncio.to_thread(b.json, f"/api/events/{event_id}/ack", {})
            assert status == 200 and acked["acked_by"] == "alice"
            ev = json.loads(await asyncio.wait_for(ws.recv(), 10))     # every page hears who acknowledged it
            assert ev["type"] == "event" and ev["event"]["id"] == event_id and ev["event"]["acked_by"] == "alice"
            assert (await asyncio.to_thread(b.json, "/api/events/999999/ack", {}))[0] == 404
            assert (await asyncio.to_thread(b.json, "/api/events/x/ack", {}))[0] == 400
            assert (await asyncio.to_thread(Browser(url).json, f"/api/events/{event_id}/ack", {}))[0] == 401
        with pytest.raises(websockets.exceptions.ConnectionClosed) as e:
            async with websockets.connect(ws_url) as ws:
                await asyncio.wait_for(ws.recv(), 10)
        assert e.value.rcvd is not None and e.value.rcvd.code == 4401

    asyncio.run(talk())


def test_a_page_that_leaves_is_forgotten_and_an_open_page_does_not_hold_the_console_up(cell, tmp_path):
    """A closed page's live updates end at once, not at the next board event; closing the console while
    a page is connected ends its server thread (the page is told, and its updates end)."""
    from tests.helpers import eventually

    set_password(tmp_path / "accounts.yaml", "alice", "alice-password")
    board = Board(cell.cell_id)
    http_ = HttpThread(Console(cell, board, None, Accounts.load(tmp_path / "accounts.yaml")).app, "127.0.0.1", 0)
    ws_url = http_.url.replace("http", "ws") + "/ws"
    cookie = _logged_in(http_.url).cookie()

    async def leave_then_stay():
        async with websockets.connect(ws_url, additional_headers={"Cookie": cookie}) as ws:
            assert json.loads(await asyncio.wait_for(ws.recv(), 10))["type"] == "snapshot"
            assert len(board.listeners) == 1
        eventually(lambda: not board.listeners, 60, "the closed page's updates to end")
        ws = await websockets.connect(ws_url, additional_headers={"Cookie": cookie})
        assert json.loads(await asyncio.wait_for(ws.recv(), 10))["type"] == "snapshot"
        return ws

    try:
        loop = asyncio.new_event_loop()
        ws = loop.run_until_complete(leave_then_stay())
        http_.close()
        assert not http_.thread.is_alive()
        assert not board.listeners
        loop.run_until_complete(ws.close())
        loop.close()
    finally:
        http_.close()


def test_stop_goes_to_the_robot_key_and_https_sends_a_secure_cookie(cell, tmp_path):
    import ssl
    import threading

    from scancell.schemas.keys import CellKeys
    from scancell.service.console.board import CellLink
    from scancell.service.security import _CA
    from tests.helpers import LoopbackPair

    ca = _CA(tmp_path / "tls", 1)
    cert, key = ca.issue("console", ["127.0.0.1"])
    set_password(tmp_path / "accounts.yaml", "alice", "alice-password")
    net = LoopbackPair()
    got, arrived = [], threading.Event()
    sub = net.server.declare_subscriber(CellKeys(cell.cell_id).robot_stop,
                                        lambda s: (got.append(json.loads(s.payload.to_bytes())), arrived.set()))
    board = Board(cell.cell_id)
    link = CellLink(board, net.client)
    console = Console(cell, board, link, Accounts.load(tmp_path / "accounts.yaml"), secure_cookie=True)
    http_ = HttpThread(console.app, "127.0.0.1", 0, (str(cert), str(key)))
    try:
        assert http_.url.startswith("https://")
        from scancell.schemas.transport.session import wait_subscribed

        wait_subscribed(net.client, CellKeys(cell.cell_id).robot_stop)
        ctx = ssl.create_default_context(cafile=str(ca.path))
        b = Browser(http_.url)
        b.opener = urllib.request.build_opener(urllib.request.HTTPCookieProcessor(b.jar),
                                               urllib.request.HTTPSHandler(context=ctx))
        req = urllib.request.Request(http_.url + "/api/login", data=json.dumps(
            {"operator": "alice", "password": "alice-password"}).encode(), headers={"Content-Type": "application/json"})
        with b.opener.open(req, timeout=10) as r:
            assert "Secure" in r.headers["Set-Cookie"] and "HttpOnly" in r.headers["Set-Cookie"]
        status, doc = b.json("/api/robot/stop", {})
        assert status == 200 and doc["stop"] == "sent" and doc["operator"] == "alice"
        assert arrived.wait(10) and got[0]["operator"] == "alice" and got[0]["source"] == "console"
        with pytest.raises((urllib.error.URLError, ConnectionError)):          # plain HTTP is not served
            urllib.request.urlopen(http_.url.replace("https", "http") + "/", timeout=5)
    finally:
        http_.close()
        link.close()
        sub.undeclare()
        net.close()


def test_a_recording_is_served_as_bytes_and_only_once_it_is_closed(served):
    """An MCAP the recorder still writes (no footer yet) is a 409 that says when it will be served; a
    closed one comes as application/octet-stream, byte for byte."""
    import io

    from mcap.writer import Writer

    url, _, root = served
    buf = io.BytesIO()
    w = Writer(buf)
    w.start()
    ch = w.register_channel("t", "json", 0)
    w.add_message(ch, 1, b"{}", 1)
    w.finish()
    (root / "data" / "closed.mcap").write_bytes(buf.getvalue())
    (root / "data" / "open.mcap").write_bytes(buf.getvalue()[:-40])      # as a recorder mid-file leaves it
    b = _logged_in(url)
    req = urllib.request.Request(url + "/files/data/closed.mcap")
    with b.opener.open(req, timeout=30) as r:
        assert r.headers["Content-Type"] == "application/octet-stream" and r.read() == buf.getvalue()
    s, doc = b.json("/files/data/open.mcap")
    assert s == 409 and doc["code"] == "BUSY" and "still being written" in doc["message"]
