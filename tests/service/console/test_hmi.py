"""The console as an HMI, in a real headless Chromium against a real cell in this process (planner,
simulated arm and recorder on loopback Zenoh, the console's server): the state at the top, events
acknowledged, a keyboard-reachable sortable candidate table, "verifying..." within a second of the
click and the button locked until the acknowledgement, a second screen's stale confirmation
disabled and saying who selected what, the live arm and a joint cursor while the arm moves, the
audit panel following the task, a 1024x768 touch panel, and the page's first load with Plotly's
partial bundle. Screenshots go to $SCANCELL_TEST_OUT/console (default the test's tmp folder)."""
from __future__ import annotations

import json
import time

import pytest
import zenoh

from scancell.scanner_sim.robot import RobotSimulator
from scancell.schemas.transport.client import PlannerClient
from scancell.schemas.transport.session import wait_alive, zenoh_config
from scancell.service.adapters.zenoh_service import PlannerService
from scancell.service.console.accounts import set_password
from scancell.service.console.server import ConsoleServer
from scancell.service.recorder import Recorder
from tests.helpers import eventually, free_port, paper_task
from tests.service.console.test_browser import Page, browser, out_dir  # noqa: F401 - fixtures

pytestmark = pytest.mark.slow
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


def test_the_console_as_an_hmi(cell, tmp_path, out_dir, browser):  # noqa: F811 - pytest fixtures
    from playwright.sync_api import expect

    c = InProcessCell(cell, tmp_path, speed=6.0)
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
        expect(page.get_by_test_id("select-status")).to_contain_text("verifying candidate", timeout=1_000)
        feedback_s = time.perf_counter() - t_click
        expect(page.locator("#select-button")).to_be_disabled(timeout=1_000)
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
        t_arm = page.evaluate("Number(document.querySelector('#arm-plot').dataset.t)")
        page.wait_for_function(f"Number(document.querySelector('#arm-plot').dataset.t) > {t_arm}", timeout=60_000)
        expect(page.locator('button.task[data-task-id="hmi-a"]')).to_have_attribute("data-state", "executed",
                                                                                    timeout=120_000)
        assert page.evaluate("window.consoleStats.arm_frames") > 3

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
        c.close()
    (out_dir / "hmi.json").write_text(json.dumps({"first_load_s": first_load_s, "verifying_shown_s": feedback_s,
                                                  "click_to_ack_s": ack_s}, indent=2))
    assert first_load_s < 2 * FIRST_LOAD_S, first_load_s
