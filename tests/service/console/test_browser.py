"""The operator console in a real headless Chromium (Debian's, driven by Playwright; no browser
download at run time).

``scancell demo --operator`` runs the whole cell and opens the console: the operator is refused
with a wrong password, logs in, watches the task plan, clicks a candidate on the front, previews
it, selects it, sees a second selection refused, the robot execute and the scan quality appear;
then the demo writes its report, cloud and recording as it does without an operator. A second test
restarts the console's Zenoh router under an open page. A third drives the console as an HMI against a
real cell in this process (planner, simulated arm and recorder on loopback Zenoh, the console's
server): the state at the top, events acknowledged, a keyboard-reachable sortable candidate table,
"verifying..." within a second of the click and the button locked until the acknowledgement, a second
screen's stale confirmation disabled and saying who selected what, the live arm and a joint cursor
while the arm moves, units on every axis, the audit panel following the task, a 1024x768 touch panel,
and the page's first load with Plotly's partial bundle. The three share one file, so that one worker
runs them one after another (two Chromiums rendering WebGL without a GPU at once starve each other).
Screenshots of each view go to the test's output folder ($SCANCELL_TEST_OUT/console, default the
test's tmp folder)."""
from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from scancell.scanner_sim.robot import RobotSimulator
from scancell.schemas.transport.client import PlannerClient
from scancell.schemas.transport.session import wait_alive, zenoh_config
from scancell.service.adapters.zenoh_service import PlannerService
from scancell.service.console.accounts import set_password
from scancell.service.console.server import ConsoleServer
from scancell.service.recorder import Recorder
from tests.helpers import eventually, free_port, paper_task, wait_port

pytestmark = pytest.mark.slow
# every expectation waits on its event for up to a minute (Playwright's own default is 5 s, which a busy
# machine misses); a passing expectation returns as soon as it holds
EXPECT_TIMEOUT_MS = 60_000
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync"]
EXE = str(Path(sys.executable).parent / "scancell")


@pytest.fixture
def out_dir(tmp_path):
    d = Path(os.environ.get("SCANCELL_TEST_OUT", tmp_path)) / "console"
    d.mkdir(parents=True, exist_ok=True)
    return d


@pytest.fixture
def browser():
    from playwright.sync_api import sync_playwright

    assert Path(CHROMIUM).exists(), "Chromium from the system packages is missing: `bash scripts/setup.sh --browser`"
    from playwright.sync_api import expect

    expect.set_options(timeout=EXPECT_TIMEOUT_MS)
    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
        yield b
        b.close()


class Page:
    """A page of the console with its own login, collecting the page's own errors."""

    def __init__(self, browser, url: str, out_dir: Path):
        self.ctx = browser.new_context(viewport={"width": 1500, "height": 1000})
        self.page = self.ctx.new_page()
        self.url, self.out_dir = url, out_dir
        self.errors: list[str] = []
        self.page.on("pageerror", lambda exc: self.errors.append(str(exc)))
        self.page.on("console", lambda m: self.errors.append(m.text) if m.type == "error" else None)

    def login(self, name: str, password: str) -> None:
        from playwright.sync_api import expect

        self.page.fill("#login-operator", name)
        self.page.fill("#login-password", password)
        self.page.click("#login-submit")
        expect(self.page.get_by_test_id("who")).to_contain_text(f"operator {name}")

    def shot(self, name: str) -> None:
        self.page.screenshot(path=str(self.out_dir / f"{name}.png"), full_page=True)

    def own_errors(self) -> list[str]:
        """The page's errors, less the failed requests a console or router outage causes."""
        return [e for e in self.errors if "Failed to load resource" not in e and "WebSocket" not in e]


class Demo:
    """``scancell demo --operator`` as a process; its stderr is read as it comes."""

    def __init__(self, out: Path):
        self.proc = subprocess.Popen([EXE, "demo", "--operator", "--out", str(out), "--population", "14",
                                      "--generations", "8"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.lines: list[str] = []
        self.stdout = ""
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        try:
            for line in self.proc.stderr:
                self.lines.append(line)
        except ValueError:                     # the stream closed under the reader at the end of the run
            pass

    def wait_for(self, pattern: str, timeout: float) -> re.Match:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for line in list(self.lines):
                m = re.search(pattern, line)
                if m:
                    return m
            if self.proc.poll() is not None:
                break
            time.sleep(0.1)
        raise AssertionError(f"the demo did not print {pattern!r}:\n" + "".join(self.lines[-30:]))


def test_demo_with_an_operator_in_the_console_then_its_outputs(tmp_path, out_dir, browser, cell):
    from playwright.sync_api import TimeoutError as PlaywrightTimeout
    from playwright.sync_api import expect

    out = tmp_path / "demo"
    demo = Demo(out)
    timings: dict = {}
    try:
        m = demo.wait_for(r"operator console on (http://\S+): log in as 'operator' with password (\S+)", 120)
        url, password = m.group(1), m.group(2)
        m = demo.wait_for(r"sending (demo-cell1-\S+) ", 60)
        task_id = m.group(1)
        a = Page(browser, url, out_dir)
        page = a.page
        t0 = time.perf_counter()
        page.goto(url)
        expect(page.locator("#login-view")).to_be_visible()
        timings["page_load_s"] = time.perf_counter() - t0
        page.fill("#login-operator", "operator")
        page.fill("#login-password", "not-the-password")
        page.click("#login-submit")
        expect(page.get_by_test_id("login-error")).to_contain_text("UNAUTHORIZED: wrong operator name or password")
        a.shot("01-login-refused")
        a.login("operator", password)
        expect(page.get_by_test_id("link")).to_have_text("cell link up")
        expect(page.get_by_test_id("who")).to_contain_text("signs selections")

        card = page.locator(f'[data-task-id="{task_id}"]')
        expect(card).to_be_visible(timeout=60_000)
        with contextlib.suppress(PlaywrightTimeout):   # the picture is best taken while it optimises
            page.wait_for_function("document.querySelector('#plan-text').textContent.includes('generation')",
                                   timeout=60_000)
        a.shot("02-tasks-planning")
        expect(card).to_have_attribute("data-state", "front_ready", timeout=240_000)
        expect(page.get_by_test_id("front-view")).to_be_visible()
        points = page.locator("#front-plot .scatterlayer .trace:first-child path.point")
        expect(points.first).to_be_visible()
        n = points.count()
        assert n >= 2
        rec = int(page.get_by_test_id("candidate").get_attribute("data-index"))   # shown first: the recommended
        target = 0 if rec != 0 else n - 1
        points.nth(target).click(force=True)
        expect(page.get_by_test_id("candidate")).to_have_attribute("data-index", str(target))
        expect(page.locator("#candidate-title")).to_contain_text(f"Candidate {target}")
        expect(page.locator("#joint-plot .main-svg").first).to_be_visible(timeout=60_000)   # a loaded 2-core box
        expect(page.locator("#tcp-plot .gl-container").first).to_be_attached(timeout=60_000)
        page.wait_for_timeout(500)
        a.shot("03-front-and-candidate")
        page.click('[data-policy="min_time"]')             # a shortcut picks its candidate
        expect(page.locator("#candidate-title")).to_contain_text("fastest")
        page.click("#front-3d")
        expect(page.locator("#front-plot .gl-container").first).to_be_attached()
        page.click("#front-3d")
        points.nth(target).click(force=True)
        expect(page.get_by_test_id("candidate")).to_have_attribute("data-index", str(target))

        b = Page(browser, url, out_dir)                      # the same operator on a second screen
        b.page.goto(url)
        b.login("operator", password)
        expect(b.page.locator(f'[data-task-id="{task_id}"]')).to_have_attribute("data-state", "front_ready")

        page.click("#select-button")
        expect(page.get_by_test_id("confirm")).to_be_visible()
        expect(page.locator("#confirm-text")).to_contain_text(f"candidate {target} of task {task_id}")
        a.shot("04-confirm")
        page.click("#confirm-send")
        t_sel = time.perf_counter()
        expect(page.get_by_test_id("ack")).to_contain_text(f"Candidate {target} selected by operator",
                                                           timeout=60_000)
        # the run lasts its trajectory over the demo's speed (a few seconds at 20x): seen while it lasts,
        # before the second screen's checks, which can take as long
        expect(card).to_have_attribute("data-state", "executing", timeout=60_000)
        expect(page.get_by_test_id("run")).to_be_visible()
        # the live arm in the secure cell: the operator account reads the arm's joint states
        page.wait_for_function("window.consoleStats.arm_frames > 0", timeout=60_000)
        a.shot("06-executing")
        expect(b.page.get_by_test_id("ack")).to_contain_text(f"Candidate {target} selected by operator")
        other = 1 if target != 1 else 0
        refused = b.page.request.post(f"{url}/api/tasks/{task_id}/select", data={"candidate": other})
        assert refused.status == 409, refused.text()
        assert refused.json()["code"] == "ALREADY_SELECTED" and "already selected" in refused.json()["message"]
        for p in (page, b.page):
            expect(p.get_by_test_id("refusals")).to_contain_text(f"Refused: operator asked for candidate {other}")
            expect(p.get_by_test_id("refusals")).to_contain_text(f"candidate {target} by operator")
        b.shot("05-second-selection-refused")

        expect(card).to_have_attribute("data-state", "done", timeout=300_000)
        timings["selected_to_scanned_s"] = time.perf_counter() - t_sel
        expect(page.get_by_test_id("after")).to_be_visible()
        expect(page.get_by_test_id("quality")).to_contain_text("coverage (scanned)")
        # the part's pass or fail: the scan's coverage against the task's requirement, and the inspection
        expect(page.get_by_test_id("part-verdict")).to_contain_text("required", timeout=60_000)
        expect(page.get_by_test_id("part-verdict")).to_have_text(re.compile(r"^Part: (PASS|FAIL|UNDETERMINED) · "))
        expect(page.locator("#cloud-plot .main-svg").first).to_be_attached(timeout=60_000)
        expect(page.locator("#coverage-plot .main-svg").first).to_be_attached()
        expect(page.get_by_test_id("links")).to_contain_text("point cloud (PLY)")
        page.wait_for_timeout(800)
        a.shot("07-after-the-run")
        r = page.request.get(url + page.locator("#links a", has_text="point cloud (PLY)").get_attribute("href"))
        assert r.status == 200 and r.body()[:3] == b"ply"
        page.click('[data-testid="audit-link"]')
        expect(page.get_by_test_id("audit")).to_contain_text(f"task {task_id}", timeout=60_000)
        expect(page.get_by_test_id("audit")).to_contain_text("still being written")
        page.click('[data-testid="stop-robot"]')            # the arm is at rest: the robot ignores it, but it is sent
        expect(page.get_by_test_id("banner")).to_contain_text("protective stop sent by operator")
        seen = page.evaluate("window.consoleStats.update_latency_ms")
        lat = sorted(ms for ms, _ in seen)
        timings["update_latency_ms"] = {"n": len(lat), "median": lat[len(lat) // 2], "p95": lat[int(0.95 * len(lat))],
                                        "by_state": {}}
        for ms, state in seen:
            timings["update_latency_ms"]["by_state"].setdefault(state, []).append(round(ms, 1))
        # at the console, before the page
        timings["board_lag_ms"] = page.request.get(f"{url}/api/state").json()["lag_ms"]
        assert a.own_errors() == [] and b.own_errors() == []
        demo.wait_for("Ctrl-C stops the cell", 60)
    finally:
        if demo.proc.poll() is None:
            demo.proc.send_signal(signal.SIGINT)
        try:
            stdout, _ = demo.proc.communicate(timeout=180)
        except subprocess.TimeoutExpired:
            demo.proc.kill()
            stdout, _ = demo.proc.communicate(timeout=30)
        (out_dir / "demo-summary.json").write_text(stdout)
        (out_dir / "timings.json").write_text(json.dumps(timings, indent=2))
    assert demo.proc.returncode == 0, "".join(demo.lines[-40:])
    _demo_outputs(out, json.loads(stdout), cell, target)


def _demo_outputs(out: Path, summary: dict, cell, candidate: int) -> None:
    """What `scancell demo` writes, with the operator's candidate as the executed one."""
    from scancell.service import audit
    from tests.service.adapters.test_deployment import every_channel_opens_in_foxglove

    for f in summary["files"]:
        assert Path(f).stat().st_size > (300 if f.endswith((".txt", ".md")) else 5000), f
    assert summary["audit_integrity"].startswith("OK"), summary
    assert summary["candidate"] == candidate, summary
    import open3d as o3d

    P = np.asarray(o3d.io.read_point_cloud(str(out / "cloud.ply")).points)
    assert len(P) > 10000
    V = cell.workpiece.transformed(cell.X_WP)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(V.astype(np.float32), np.asarray(cell.workpiece.triangles, np.uint32))
    d = scene.compute_distance(o3d.core.Tensor(P.astype(np.float32))).numpy()
    assert np.mean(d < 0.002) > 0.95                          # the points are on the workpiece
    report = (out / "report.md").read_text()
    assert "coverage" in report and "executed equals selected: yes" in report
    assert f"| executed candidate | {candidate} (operator) |" in report
    mcap = next(Path(f) for f in summary["files"] if f.endswith(".mcap"))
    text, chain = audit.report(mcap)
    names = " ".join(chain["topics"])
    for key in ("planner/request", "planner/result", "planner/selection", "planner/refused", "planner/progress",
                "pareto/", "robot/trajectory", "robot/joint_states", "robot/status", "scanner/profile",
                "scanner/cloud", "foxglove/tf", "foxglove/scene", "foxglove/path", "foxglove/cloud",
                "foxglove/coverage"):
        assert key in names, key
    assert "layout.json" in report
    every_channel_opens_in_foxglove(mcap)
    # every panel of the shipped layout has data in this recording: each topic it names has messages
    from mcap.reader import make_reader

    from scancell.cell.config import CELL_DIR

    panels = json.loads((CELL_DIR / "foxglove" / "layout.json").read_text())["configById"]
    named = set(panels["3D!cell"]["topics"]) | {panels["3D!cell"]["layers"]["robot"]["topic"]}
    for cfg in panels.values():
        for path in [q["value"] for q in cfg.get("paths", [])] + [cfg.get("topicPath", "")]:
            named |= set(re.findall(r'"([^"]+)"', path))
    counts: dict = {}
    with open(mcap, "rb") as f:
        for _, ch, _ in make_reader(f).iter_messages():
            counts[ch.topic] = counts.get(ch.topic, 0) + 1
    assert {t: counts.get(t, 0) for t in named if not counts.get(t)} == {}, sorted(named)


def test_the_page_reconnects_after_the_consoles_router_restarts(tmp_path, out_dir, browser, cell):
    from playwright.sync_api import expect

    from scancell.schemas.keys import CellKeys
    from scancell.schemas.messages import PlanProgress, Stage
    from scancell.schemas.transport.session import zenoh_config
    from scancell.schemas.wire import now_ns
    from scancell.service.console.accounts import set_password
    from scancell.service.console.server import ConsoleServer

    ep = f"tcp/127.0.0.1:{free_port()}"
    port = int(ep.rsplit(":", 1)[1])

    def router():
        p = subprocess.Popen([EXE, "router", "--listen", ep], stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
        wait_port(port)
        return p

    r = router()
    set_password(tmp_path / "accounts.yaml", "alice", "alice-password")
    console_session = zenoh.open(zenoh_config(connect=[ep], mode="client"))
    planner = zenoh.open(zenoh_config(connect=[ep], mode="client"))      # stands in for the planner's puts
    console = ConsoleServer(cell, console_session, tmp_path / "accounts.yaml", "127.0.0.1", 0, owns_session=True)
    k = CellKeys(cell.cell_id)

    def step(task_id: str) -> None:
        planner.put(k.progress(task_id), PlanProgress(task_id, now_ns(), Stage.QUEUED, 0.0).to_wire())

    try:
        a = Page(browser, console.url, out_dir)
        t0 = time.perf_counter()
        a.page.goto(console.url)
        expect(a.page.locator("#login-view")).to_be_visible()
        page_load_s = time.perf_counter() - t0
        a.login("alice", "alice-password")
        expect(a.page.get_by_test_id("link")).to_have_text("cell link up")
        step("before-restart")
        expect(a.page.locator('[data-task-id="before-restart"]')).to_be_visible()
        r.send_signal(signal.SIGTERM)
        r.wait(60)
        expect(a.page.get_by_test_id("link")).to_have_text("cell link down: reconnecting", timeout=60_000)
        expect(a.page.get_by_test_id("banner")).to_contain_text("lost its link to the cell's Zenoh router")
        a.shot("08-router-down")
        t_back = time.perf_counter()
        r = router()
        expect(a.page.get_by_test_id("link")).to_have_text("cell link up", timeout=60_000)
        reconnect_s = time.perf_counter() - t_back
        expect(a.page.get_by_test_id("banner")).to_be_hidden()
        step("after-restart")                  # the console's subscriptions came back with the link
        expect(a.page.locator('[data-task-id="after-restart"]')).to_be_visible(timeout=60_000)
        a.shot("09-reconnected")
        # update latency with nothing else running: 50 steps at 20 Hz, from the put to the page's handler
        a.page.evaluate("window.consoleStats.update_latency_ms.length = 0")
        for i in range(50):
            planner.put(k.progress("latency"), PlanProgress("latency", now_ns(), Stage.OPTIMISE, 1.0, generation=i + 1,
                                                           generations=50).to_wire())
            time.sleep(0.05)
        expect(a.page.locator('[data-task-id="latency"]')).to_contain_text("generation 50/50")
        lat = sorted(ms for ms, _ in a.page.evaluate("window.consoleStats.update_latency_ms"))
        assert len(lat) == 50
        idle = {"n": len(lat), "median": lat[25], "p95": lat[47], "max": lat[-1]}
        # the console itself restarts on the same port: the page reconnects by itself; logins do not
        # outlive the console's process, so it asks for the login again
        console.close()
        expect(a.page.get_by_test_id("banner")).to_contain_text("connection to the console lost", timeout=60_000)
        console = ConsoleServer(cell, zenoh.open(zenoh_config(connect=[ep], mode="client")), tmp_path / "accounts.yaml",
                                "127.0.0.1", console.port, owns_session=True)
        expect(a.page.get_by_test_id("login-error")).to_have_text("your session has ended: log in again",
                                                                  timeout=60_000)
        a.login("alice", "alice-password")
        expect(a.page.get_by_test_id("banner")).to_be_hidden()
        assert a.own_errors() == []
    finally:
        console.close()
        planner.close()
        r.send_signal(signal.SIGTERM)
        r.wait(60)
    (out_dir / "reconnect.json").write_text(json.dumps({"page_load_s": page_load_s, "router_back_to_link_up_s": reconnect_s,
                                                        "idle_update_latency_ms": idle}, indent=2))


FIRST_LOAD_S = 2.0          # the bound for a quiet machine; a busy one gets twice that


class InProcessCell:
    """Planner (from the arm), simulated arm (at ``speed``), recorder and console on one loopback network."""

    def __init__(self, cell, tmp_path, speed: float):
        self.ep = f"tcp/127.0.0.1:{free_port()}"
        self.router = zenoh.open(zenoh_config(listen=[self.ep], mode="router"))
        self.sessions = [zenoh.open(zenoh_config(connect=[self.ep])) for _ in range(4)]
        self.planner = PlannerService(cell, self.router, start_from="arm")
        self.robot = RobotSimulator(cell, self.sessions[0], speed=speed)
        self.recorder = Recorder(cell, self.sessions[1], tmp_path / "recording", chunk_s=0.2)
        accounts = tmp_path / "accounts.yaml"
        set_password(accounts, "alice", "alice-password")
        set_password(accounts, "bob", "bob-password")
        self.console = ConsoleServer(cell, self.sessions[2], accounts, "127.0.0.1", 0,
                                     recordings=tmp_path / "recording")
        self.client = PlannerClient(self.sessions[3], cell.cell_id)
        wait_alive(self.client.session, cell.cell_id, {"planner", "robot"}, 60)
        eventually(lambda: self.planner.arm.latest is not None, 60, "the arm's joint state at the planner")

    def close(self) -> None:
        self.console.close()
        self.planner.close(1.0)
        self.robot.close()
        self.recorder.close()
        for s in self.sessions:
            s.close()
        self.router.close()


def test_the_console_as_an_hmi(cell, tmp_path, out_dir, browser):
    from playwright.sync_api import expect

    c = InProcessCell(cell, tmp_path, speed=3.0)
    try:
        url = c.console.url
        for task_id in ("hmi-b", "hmi-a"):                   # two planned tasks, waiting for an operator
            ok, result = c.client.plan(json.dumps(paper_task(task_id, optimizer={"population": 10,
                                                                                   "generations": 4})).encode(), 180)
            assert ok, result

        # the page's first load, with Plotly's partial bundle gzip-compressed
        a = Page(browser, url, out_dir)
        page = a.page
        t0 = time.perf_counter()
        page.goto(url)
        expect(page.locator("#login-view")).to_be_visible()
        first_load_s = time.perf_counter() - t0
        r = page.request.get(url + "/static/vendor/plotly.min.js", headers={"Accept-Encoding": "gzip"})
        assert r.status == 200 and r.headers["x-plotly-bundle"] == "plotly-gl3d.min.js", r.headers
        assert len(r.body()) < 2_000_000 and "max-age" in r.headers["cache-control"]
        a.login("alice", "alice-password")

        # the state at a glance, and no "undefined" anywhere after login
        expect(page.get_by_test_id("state")).to_be_visible()
        expect(page.get_by_test_id("link")).to_have_text("cell link up")
        expect(page.get_by_test_id("state-robot")).to_contain_text("robot idle")
        expect(page.get_by_test_id("state-task")).to_contain_text("front ready")
        expect(page.locator("button.task")).to_have_count(2)
        assert "undefined" not in page.locator("main").inner_text()

        # keyboard: the task list and the candidate table (sortable), no mouse
        ids = [page.locator("button.task").nth(i).get_attribute("data-task-id") for i in range(2)]
        page.locator("button.task").first.focus()
        page.keyboard.press("ArrowDown")                          # to the next task in the list, then open it
        assert page.evaluate("document.activeElement.dataset.taskId") == ids[1]
        page.keyboard.press("Enter")
        expect(page.get_by_test_id("task-title")).to_have_text(ids[1])
        page.keyboard.press("ArrowUp")
        page.keyboard.press(" ")
        expect(page.get_by_test_id("task-title")).to_have_text(ids[0])
        page.locator('button.task[data-task-id="hmi-a"]').focus()
        page.keyboard.press("Enter")
        expect(page.get_by_test_id("task-title")).to_have_text("hmi-a")
        rows = page.locator("#candidate-table tbody tr")
        expect(rows.first).to_be_visible()
        n = rows.count()
        assert n >= 2
        page.click('#candidate-table th button[data-sort="time_s"]')
        times = [float(x) for x in page.locator("#candidate-table tbody tr td:nth-child(2)").all_inner_texts()]
        assert times == sorted(times)
        page.click('#candidate-table th button[data-sort="time_s"]')          # again: the other way round
        times = [float(x) for x in page.locator("#candidate-table tbody tr td:nth-child(2)").all_inner_texts()]
        assert times == sorted(times, reverse=True)
        page.click('#candidate-table th button[data-sort="time_s"]')          # and back: the fastest first
        times = [float(x) for x in page.locator("#candidate-table tbody tr td:nth-child(2)").all_inner_texts()]
        assert times == sorted(times)
        rows.first.focus()
        page.keyboard.press("ArrowDown")
        second = rows.nth(1).get_attribute("data-index")
        expect(page.get_by_test_id("candidate")).to_have_attribute("data-index", second)
        page.keyboard.press("Enter")
        expect(rows.nth(1)).to_have_attribute("aria-selected", "true")
        target = int(second)
        expect(page.locator("#joint-plot .main-svg").first).to_be_visible(timeout=60_000)
        a.shot("10-hmi-table-and-state")

        # a second screen: a 1024x768 touch panel, bob, who opens a confirmation for another candidate
        b_ctx = browser.new_context(viewport={"width": 1024, "height": 768}, has_touch=True, is_mobile=False)
        b = Page.__new__(Page)
        b.ctx, b.page, b.url, b.out_dir, b.errors = b_ctx, b_ctx.new_page(), url, out_dir, []
        b.page.on("pageerror", lambda exc: b.errors.append(str(exc)))
        b.page.goto(url)
        b.login("bob", "bob-password")
        bp = b.page
        bp.locator('button.task[data-task-id="hmi-a"]').tap()
        expect(bp.get_by_test_id("task-title")).to_have_text("hmi-a")
        other = 0 if target != 0 else 1
        bp.locator(f'#candidate-table tbody tr[data-index="{other}"]').tap()
        expect(bp.get_by_test_id("candidate")).to_have_attribute("data-index", str(other))
        layout = bp.evaluate("({w: document.documentElement.scrollWidth, vw: innerWidth, "
                             "h: document.querySelector('header').getBoundingClientRect().height})")
        assert layout["w"] <= layout["vw"] and layout["h"] < 60, layout        # no sideways scroll, header on one line
        box = bp.locator("#select-button").bounding_box()
        assert box["height"] >= 40, box                                         # a finger's target
        b.shot("11-hmi-1024x768-touch")
        bp.locator("#select-button").tap()
        expect(bp.get_by_test_id("confirm")).to_be_visible()

        # alice selects: "verifying..." within a second, the button locked until the acknowledgement
        page.click("#select-button")
        expect(page.get_by_test_id("confirm")).to_be_visible()
        page.click("#confirm-send")
        t_click = time.perf_counter()
        # within a second on a quiet machine (0.03 s measured here); twice that on a busy one
        expect(page.get_by_test_id("select-status")).to_contain_text("verifying candidate", timeout=2_000)
        feedback_s = time.perf_counter() - t_click
        expect(page.locator("#select-button")).to_be_disabled(timeout=2_000)
        expect(page.get_by_test_id("select-status")).to_contain_text("acknowledged in", timeout=60_000)
        expect(page.locator("#select-button")).to_be_disabled()
        ack_s = time.perf_counter() - t_click

        # bob's stale confirmation: disabled, and it says who selected what
        expect(bp.get_by_test_id("confirm-stale")).to_contain_text(f"Candidate {target} of this task was selected by alice")
        expect(bp.locator("#confirm-send")).to_be_disabled()
        b.shot("12-hmi-stale-confirmation")
        bp.locator("#confirm-cancel").tap()

        # the live arm and the joint cursor while the arm moves; progress with time remaining at the top
        expect(page.get_by_test_id("run")).to_be_visible(timeout=60_000)
        expect(page.locator("#arm-plot .gl-container").first).to_be_attached(timeout=60_000)
        expect(page.get_by_test_id("state-progress")).to_contain_text("remaining", timeout=60_000)
        page.wait_for_function("document.querySelector('#joint-plot').dataset.cursor > 0", timeout=60_000)
        expect(page.locator("#joint-plot .joint-cursor")).to_be_visible()
        a.shot("13-hmi-live-arm")
        # units on every axis: the 3-D views in metres, the front in seconds and deg/s³, the profiles in %
        axes = page.evaluate("""['tcp-plot', 'arm-plot'].map((id) => { const s = document.getElementById(id).layout.scene;
                                  return [s.xaxis.title.text, s.yaxis.title.text, s.zaxis.title.text]; })""")
        assert axes == [["x [m]", "y [m]", "z [m]"]] * 2, axes
        front = page.evaluate("(() => { const l = document.getElementById('front-plot').layout;"
                              " return [l.xaxis.title.text, l.yaxis.title.text]; })()")
        assert front == ["execution time [s]", "jerk (eq. 12) [deg/s³]"], front
        joints = page.evaluate("(() => { const l = document.getElementById('joint-plot').layout;"
                               " return ['yaxis', 'yaxis2', 'yaxis3', 'yaxis4', 'xaxis4'].map((k) => l[k].title.text); })()")
        assert all("[" in t for t in joints), joints
        expect(page.locator('button.task[data-task-id="hmi-a"]')).to_have_attribute("data-state", "executed",
                                                                                    timeout=120_000)
        assert page.evaluate("window.consoleStats.arm_frames") > 3
        drawn = [t for t in page.evaluate("window.consoleStats.arm_drawn_t") if t is not None]
        assert len(drawn) >= 2 and drawn == sorted(drawn) and drawn[-1] > drawn[0], drawn   # the arm moved on screen

        # an event to acknowledge (bob's refused selection, made after alice's), acknowledged on one screen,
        # seen on both
        refused = bp.request.post(f"{url}/api/tasks/hmi-a/select", data={"candidate": other})
        assert refused.status == 409
        item = page.locator("#event-list li", has_text=f"candidate {other} by bob was refused")
        expect(item).to_be_visible()
        expect(page.get_by_test_id("faults")).to_contain_text("1 to acknowledge")
        item.get_by_role("button", name="Acknowledge").click()
        expect(item).to_contain_text("acknowledged by alice")
        expect(bp.locator("#event-list li", has_text="refused")).to_contain_text("acknowledged by alice")
        expect(page.get_by_test_id("faults")).to_be_hidden()

        # the audit panel follows the selected task
        page.click("#audit-button")
        expect(page.get_by_test_id("audit")).to_contain_text("task hmi-a", timeout=60_000)
        page.click('button.task[data-task-id="hmi-b"]')
        expect(page.get_by_test_id("audit")).to_have_attribute("data-task-id", "hmi-b")
        expect(page.get_by_test_id("audit")).to_contain_text("task hmi-b", timeout=60_000)
        assert "hmi-a" not in page.get_by_test_id("audit").inner_text()
        a.shot("14-hmi-audit-follows")
        assert a.own_errors() == [] and b.errors == []
    finally:
        for ctx in browser.contexts:          # the pages leave first, so the console closes at once
            ctx.close()
        c.close()
    (out_dir / "hmi.json").write_text(json.dumps({"first_load_s": first_load_s, "verifying_shown_s": feedback_s,
                                                  "click_to_ack_s": ack_s}, indent=2))
    assert first_load_s < 2 * FIRST_LOAD_S, first_load_s
