"""The live view through a real WebSocket client speaking Foxglove's protocol: the cell's channels
are advertised with their schemas and the arm's frames stream as it moves; the bridge is read-only
(no service: an unauthenticated viewer cannot select), the operator selects through the service."""
import asyncio
import json
import struct

import pytest
import websockets
import zenoh
from mcap.reader import make_reader

from scancell.scanner_sim.assembler import Assembler
from scancell.scanner_sim.robot import RobotSimulator
from scancell.scanner_sim.scanner import ScannerSimulator
from scancell.schemas.transport.client import PlannerClient
from scancell.schemas.transport.session import wait_alive, zenoh_config
from scancell.service.adapters.zenoh_service import PlannerService
from scancell.service.foxglove.live import LiveView
from scancell.service.recorder import Recorder
from tests.helpers import SMALL, eventually, free_port


class Viewer:
    """A Foxglove WebSocket client: channels and services as advertised, messages by channel."""

    def __init__(self, ws):
        self.ws, self.channels, self.services, self.messages, self.calls = ws, {}, {}, {}, {}
        self.sub_ids: dict[int, str] = {}
        self.failures: dict[int, str] = {}

    async def pump(self, until, timeout=60.0, why=lambda: ""):
        loop = asyncio.get_running_loop()
        end = loop.time() + timeout
        while not until():
            try:
                m = await asyncio.wait_for(self.ws.recv(), max(0.1, end - loop.time()))
            except TimeoutError:
                raise AssertionError(f"the viewer waited {timeout:g} s; it has messages on "
                                     f"{ {t: len(v) for t, v in self.messages.items()} }; {why()}") from None
            if isinstance(m, str):
                d = json.loads(m)
                if d["op"] == "advertise":
                    self.channels.update({c["topic"]: c for c in d["channels"]})
                elif d["op"] == "advertiseServices":
                    self.services.update({s["name"]: s["id"] for s in d["services"]})
                elif d["op"] == "serviceCallFailure":
                    self.failures[d["callId"]] = d["message"]
            elif m[0] == 1:
                sub, _ = struct.unpack("<IQ", m[1:13])
                self.messages.setdefault(self.sub_ids[sub], []).append(m[13:])
            elif m[0] == 3:
                _, call, n = struct.unpack("<III", m[1:13])
                self.calls[call] = m[13 + n:]

    async def subscribe(self, topics):
        subs = []
        for t in topics:
            i = len(self.sub_ids) + 1
            self.sub_ids[i] = t
            subs.append({"id": i, "channelId": self.channels[t]["id"]})
        await self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    async def unsubscribe(self, topics):
        ids = [i for i, t in self.sub_ids.items() if t in topics]
        await self.ws.send(json.dumps({"op": "unsubscribe", "subscriptionIds": ids}))


@pytest.mark.slow
def test_a_viewer_watches_a_selection_it_cannot_make(cell, tmp_path):
    """A scan task planned before the viewer connects: the viewer still gets its front (latched);
    the bridge advertises no service and a call to one moves nothing; the operator selects through
    the planner, and the viewer watches the arm move and the cloud arrive."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    a = zenoh.open(zenoh_config(listen=[ep]))
    b, c, d, e, f = (zenoh.open(zenoh_config(connect=[ep])) for _ in range(5))
    planner = PlannerService(cell, a)
    robot = RobotSimulator(cell, b, speed=40.0)
    scanner = ScannerSimulator(cell, d, seed=1, log=print)
    assembler = Assembler(cell, e, tmp_path, log=print)
    recorder = Recorder(cell, f, tmp_path / "recording", chunk_s=0.2)     # what the viewer must see too
    view = LiveView(cell, c, port=0)
    client = PlannerClient(c, "cell1")
    try:
        wait_alive(c, "cell1", {"planner", "robot", "scanner", "assembler"}, 60)
        eventually(lambda: planner.arm.latest is not None, 60, "the arm's state at the planner")
        # a strip of the door panel: enough passes for a front, a run and a cloud (the whole example is
        # scanned in tests/scanner_sim/test_scanner.py)
        task = {"task_id": "fox-1", "end": "start", "optimizer": SMALL, "selection": {"mode": "operator"},
                "waypoints": {"scan": {"region": {"bounds_m": [[0.1, -0.1], [0.2, 0.1]]}, "coverage": 0.5}}}
        ok, result = client.plan(json.dumps(task).encode(), 120)
        assert ok, result
        eventually(lambda: view.counts["messages"] > 0, 60, "the bridge's first message")

        async def session():
            async with websockets.connect(f"ws://127.0.0.1:{view.port}", subprotocols=["foxglove.sdk.v1"],
                                          max_size=None) as ws:
                v = Viewer(ws)
                k = "scancell/cell1/"
                await v.pump(lambda: {k + "robot/joint_states", k + "foxglove/tf", k + "foxglove/scene",
                                      k + "pareto/fox-1", k + "latest/pareto"} <= set(v.channels))
                assert v.channels[k + "latest/pareto"]["schemaName"] == "scancell.ParetoFront"
                assert v.services == {}                                   # read-only: nothing to call
                js = v.channels[k + "robot/joint_states"]
                assert js["encoding"] == "json" and js["schemaName"] == "scancell.JointState"
                assert json.loads(js["schema"])["title"] == "JointState"
                assert v.channels[k + "foxglove/tf"]["schemaName"] == "foxglove.FrameTransforms"
                await v.subscribe([k + "robot/joint_states", k + "foxglove/tf", k + "foxglove/scene", k + "pareto/fox-1",
                                   k + "foxglove/profiles", k + "latest/pareto"])
                await v.pump(lambda: v.messages.get(k + "foxglove/scene") and v.messages.get(k + "foxglove/tf")
                             and v.messages.get(k + "pareto/fox-1") and v.messages.get(k + "latest/pareto"))
                assert json.loads(v.messages[k + "latest/pareto"][-1])["task_id"] == "fox-1"   # latched too
                front = json.loads(v.messages[k + "pareto/fox-1"][-1])       # latched: planned before we came
                assert front["task_id"] == "fox-1" and len(front["candidates"]) == len(result["candidates"])
                # an unauthenticated viewer calling a service the bridge never advertised: nothing runs
                await v.ws.send(b"\x02" + struct.pack("<III", 1, 7, 4) + b"json"
                                + json.dumps({"task_id": "fox-1", "candidate": 1}).encode())
                await v.pump(lambda: len(v.messages[k + "robot/joint_states"]) > 5)
                assert 7 not in v.calls and robot.counts["accepted"] == 0
                ok, ack = await asyncio.to_thread(client.select, "fox-1", 1, None, "ann", 60.0)
                assert ok, ack
                assert ack["task_id"] == "fox-1" and ack["candidate"] == 1
                n0 = len(v.messages[k + "robot/joint_states"])
                await v.pump(lambda: any(json.loads(m).get("trajectory_id") == ack["trajectory_id"]
                                         for m in v.messages[k + "robot/joint_states"][n0:]))
                # the cloud grows profile by profile; then the viewer stops the floods (joint states at
                # the robot's rate, a message per profile) so that the bridge's per-client backlog
                # (1024 messages, oldest dropped first) cannot drop the cloud for a slow viewer
                await v.pump(lambda: len(v.messages.get(k + "foxglove/profiles", [])) > 10, 300)
                await v.unsubscribe([k + "robot/joint_states", k + "foxglove/profiles"])
                assert v.channels[k + "foxglove/cloud"]["schemaName"] == "foxglove.PointCloud"
                assert v.channels[k + "foxglove/profiles"]["schemaName"] == "foxglove.PointCloud"
                await v.subscribe([k + "foxglove/cloud", k + "foxglove/path", k + "foxglove/coverage",
                                   k + "foxglove/deviation"])
                # the cloud comes when the robot is done and every profile is in (latched if it came first)
                def cell_state():
                    with assembler.lock:
                        acc = {t: a.n_profiles for t, a in assembler.acc.items()}
                    return (f"robot {robot.state} {robot.counts}, scanner {scanner.count} sent {scanner.lost} lost "
                            f"{scanner.backlog} queued, assembler has {acc} expecting {assembler.expected} "
                            f"done {list(assembler.results)}")

                # with the recording's channels: the planned coverage map (latched: planned before the
                # viewer came) and the cloud coloured by its deviation from the nominal part
                await v.pump(lambda: all(v.messages.get(k + f"foxglove/{t}")
                                         for t in ("cloud", "path", "coverage", "deviation")), 300, cell_state)
                assert len(v.messages[k + "foxglove/cloud"][-1]) > 12 * 1000      # protobuf with the points
                assert len(v.messages[k + "foxglove/coverage"][-1]) > 16 * 1000
                assert len(v.messages[k + "foxglove/deviation"][-1]) > 16 * 1000
                await v.pump(lambda: k + "latest/scanner/quality" in v.channels, 120, cell_state)   # the last message
                return ack, v

        ack, v = asyncio.run(session())
        eventually(lambda: robot.counts["accepted"] == 1, 60, "the trajectory at the robot")
        assert planner.tasks.get("fox-1").selection.trajectory_id == ack["trajectory_id"]
        # every channel the recording has, the viewer was offered (with the same schema); live only: the
        # laser profiles in world as they come (the recording has each raw profile on scanner/profile)
        recorder.close()
        with open(recorder.mcap.files[0], "rb") as fh:
            recorded = {ch.topic: (sc.name if sc else None) for sc, ch, _ in make_reader(fh).iter_messages()}
        assert set(recorded) - set(v.channels) == set(), sorted(set(recorded) - set(v.channels))
        assert all(v.channels[t]["schemaName"] == name for t, name in recorded.items()), recorded
        assert set(v.channels) - set(recorded) <= {"scancell/cell1/foxglove/profiles"}, sorted(set(v.channels) - set(recorded))
    finally:
        view.close()
        planner.close(1.0)
        for x in (assembler, scanner, robot, recorder):
            x.close()
        for s in (f, e, d, c, b, a):
            s.close()


def test_the_live_view_serves_the_urdf_to_foxglove_s_urdf_layer(cell):
    from tests.helpers import LoopbackPair

    net = LoopbackPair()
    view = LiveView(cell, net.client, port=0)
    try:
        async def fetch(uri, request_id):
            async with websockets.connect(f"ws://127.0.0.1:{view.port}", subprotocols=["foxglove.sdk.v1"]) as ws:
                info = json.loads(await asyncio.wait_for(ws.recv(), 10))
                assert info["op"] == "serverInfo" and "assets" in info["capabilities"]
                await ws.send(json.dumps({"op": "fetchAsset", "uri": uri, "requestId": request_id}))
                while True:
                    m = await asyncio.wait_for(ws.recv(), 10)
                    if isinstance(m, bytes) and m[0] == 4:
                        rid, status = struct.unpack("<IB", m[1:6])
                        (n,) = struct.unpack("<I", m[6:10])
                        return rid, status, m[10:10 + n], m[10 + n:]

        rid, status, error, data = asyncio.run(fetch("package://scancell/robot.urdf", 5))
        assert (rid, status) == (5, 0) and data.decode() == cell.urdf
        rid, status, error, data = asyncio.run(fetch("package://scancell/secrets.txt", 6))
        assert (rid, status) == (6, 1) and not data

        async def description():             # the layout's URDF layer reads it from its topic, as in playback
            async with websockets.connect(f"ws://127.0.0.1:{view.port}", subprotocols=["foxglove.websocket.v1"]) as ws:
                while True:
                    m = json.loads(await asyncio.wait_for(ws.recv(), 10))
                    if m["op"] == "advertise":
                        ch, = [c for c in m["channels"] if c["topic"].endswith("/foxglove/robot_description")]
                        break
                assert ch["schemaName"] == "std_msgs/String" and ch["encoding"] == "json"
                await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": ch["id"]}]}))
                while True:
                    m = await asyncio.wait_for(ws.recv(), 10)
                    if isinstance(m, bytes) and m[0] == 1 and struct.unpack("<I", m[1:5])[0] == 7:
                        return json.loads(m[13:])["data"]

        assert asyncio.run(description()) == cell.urdf
    finally:
        view.close()
        net.close()


def test_foxglove_s_own_client_sees_the_secure_cell_with_the_viewer_account(cell, tmp_path):
    """@foxglove/ws-protocol's client (node, npm's package, offering foxglove.websocket.v1 as Lichtblick's
    live player does) connects to the live view of a secure cell whose bridge uses the viewer account
    (`scancell secure init`): the arm's states, its frames and the scene arrive; the viewer account can
    read the cell and do nothing else (a trajectory it puts reaches no robot)."""
    import shutil
    import subprocess
    from pathlib import Path

    from scancell.cell import model as cell_model
    from scancell.cell.config import DEFAULT_CELL, read_yaml
    from scancell.service import security

    js = Path(__file__).resolve().parents[2] / "js"
    if shutil.which("node") is None or not (js / "node_modules" / "@foxglove" / "ws-protocol").is_dir():
        pytest.fail("node and tests/js/node_modules are needed: run scripts/setup.sh --browser")
    ep = f"tcp/127.0.0.1:{free_port()}"
    b = security.init(tmp_path / "bundle", [(read_yaml(DEFAULT_CELL), DEFAULT_CELL.parent)], [ep], [ep], ["alice"])
    router = zenoh.open(zenoh.Config.from_file(str(b.router)))
    secure_cell = cell_model.load(b.cell_file("cell1"))
    sessions = {r: zenoh.open(zenoh.Config.from_file(str(b.config("cell1", r)))) for r in ("robot", "viewer")}
    view = LiveView(secure_cell, sessions["viewer"], port=0)
    robot = RobotSimulator(secure_cell, sessions["robot"], speed=40.0)
    try:
        eventually(lambda: view.counts["messages"] > 3, 60, "the arm's states at the bridge")
        k = "scancell/cell1/"
        want = [k + "robot/joint_states", k + "foxglove/tf", k + "foxglove/scene", k + "robot/status"]
        proc = subprocess.run(["node", str(js / "ws_view.mjs"), f"ws://127.0.0.1:{view.port}", "60", ",".join(want)],
                              capture_output=True, text=True, timeout=120, cwd=js)
        assert proc.returncode == 0, (proc.stdout[-2000:], proc.stderr[-2000:])
        seen = json.loads(proc.stdout.strip().splitlines()[-1])
        assert seen["protocol"] == "foxglove.websocket.v1" and seen["server"] == "scancell cell1"
        topics = {c["topic"]: c for c in seen["channels"]}
        assert topics[k + "robot/joint_states"]["schemaName"] == "scancell.JointState"
        assert topics[k + "foxglove/tf"]["schemaName"] == "foxglove.FrameTransforms"
        assert all(seen["counts"].get(t, 0) > 0 for t in want), seen["counts"]
        # read-only: the viewer account's put on the robot's trajectory key is dropped by the router
        sessions["viewer"].put(k + "robot/trajectory", b"{}")
        sessions["viewer"].put(k + "robot/stop", b"{}")
        eventually(lambda: view.counts["messages"] > 20, 60, "more states")
        assert robot.counts["refused"] == 0 and robot.counts["stops"] == 0
        # a second bridge that starts now gets the robot's status (sent once, at its start) by asking the
        # robot: the allow-list lets the viewer query it and the robot answer
        sessions["late"] = zenoh.open(zenoh.Config.from_file(str(b.config("cell1", "viewer"))))
        late = LiveView(secure_cell, sessions["late"], port=0)
        try:
            eventually(lambda: k + "robot/status" in late.latest, 60, "the robot's status at a late bridge")
        finally:
            late.close()
    finally:
        view.close()
        robot.close()
        for s in sessions.values():
            s.close()
        router.close()


def test_a_bridge_that_starts_after_the_run_shows_the_robot_as_it_is_now(cell):
    """A late joiner sees the finished robot, not a stale step: the robot answers a query for its
    status with the last one it sent, and a bridge that starts after the run asks for it (and the
    planner's latched families) and latches it for its viewers."""
    from scancell.robot.link import RobotLink
    from scancell.schemas.messages import RobotStatus
    from tests.helpers import LoopbackPair

    net = LoopbackPair()
    link = RobotLink(net.server, cell.cell_id, lambda s: None, lambda s: None)
    view = None
    try:
        link.status("executing", "t-late", 0.39, None)
        link.status("done", "t-late", 1.0, None)
        view = LiveView(cell, net.client, port=0)
        topic = f"scancell/{cell.cell_id}/robot/status"

        async def watch():
            async with websockets.connect(f"ws://127.0.0.1:{view.port}", subprotocols=["foxglove.websocket.v1"]) as ws:
                v = Viewer(ws)
                await v.pump(lambda: topic in v.channels, 60, lambda: "no robot/status channel advertised")
                await v.subscribe([topic])
                await v.pump(lambda: v.messages.get(topic), 60)
                return [RobotStatus.from_wire(m) for m in v.messages[topic]]

        got = asyncio.run(watch())
        assert got[-1].state.value == "done" and got[-1].trajectory_id == "t-late" and got[-1].progress == 1.0
        assert all(s.state.value == "done" for s in got)
    finally:
        if view is not None:
            view.close()
        link.close()
        net.close()
