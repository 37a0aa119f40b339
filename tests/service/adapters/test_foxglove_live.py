"""The live view through a real WebSocket client speaking Foxglove's protocol: the cell's channels
are advertised with their schemas, the arm's frames stream as it moves, and an operator selects
through the service (a refusal comes back as the service's failure with the contract's code)."""
import asyncio
import json
import struct

import websockets
import zenoh

from scancell.scanner_sim.robot import RobotSimulator
from scancell.service.adapters.client import PlannerClient
from scancell.service.adapters.foxglove_live import LiveView
from scancell.service.adapters.zenoh_service import PlannerService
from scancell.service.adapters.zenoh_session import wait_alive, zenoh_config
from tests.conftest import PAPER_VIA_POINTS
from tests.helpers import eventually, free_port, paper_task


class Viewer:
    """A Foxglove WebSocket client: channels and services as advertised, messages by channel."""

    def __init__(self, ws):
        self.ws, self.channels, self.services, self.messages, self.calls = ws, {}, {}, {}, {}
        self.sub_ids: dict[int, str] = {}
        self.failures: dict[int, str] = {}

    async def pump(self, until, timeout=60.0):
        loop = asyncio.get_running_loop()
        end = loop.time() + timeout
        while not until():
            m = await asyncio.wait_for(self.ws.recv(), max(0.1, end - loop.time()))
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

    async def call(self, service, call_id, doc):
        enc = b"json"
        await self.ws.send(b"\x02" + struct.pack("<III", self.services[service], call_id, len(enc)) + enc
                           + json.dumps(doc).encode())


def test_an_operator_watches_and_selects_from_foxglove(cell):
    ep = f"tcp/127.0.0.1:{free_port()}"
    a = zenoh.open(zenoh_config(listen=[ep]))
    b, c = (zenoh.open(zenoh_config(connect=[ep])) for _ in range(2))
    planner = PlannerService(cell, a, start_from="task")
    robot = RobotSimulator(cell, b, speed=40.0, q0=PAPER_VIA_POINTS[0])
    view = LiveView(cell, c, port=0)
    client = PlannerClient(c, "cell1")
    try:
        wait_alive(c, "cell1", {"planner", "robot"}, 30)
        ok, result = client.plan(json.dumps(paper_task("fox-1")).encode(), 120)
        assert ok, result
        eventually(lambda: view.counts["messages"] > 0, 10, "the bridge's first message")

        async def session():
            async with websockets.connect(f"ws://127.0.0.1:{view.port}", subprotocols=["foxglove.sdk.v1"],
                                          max_size=None) as ws:
                v = Viewer(ws)
                k = "scancell/cell1/"
                await v.pump(lambda: {k + "robot/joint_states", k + "foxglove/tf", k + "foxglove/scene"}
                             <= set(v.channels) and "select" in v.services)
                js = v.channels[k + "robot/joint_states"]
                assert js["encoding"] == "json" and js["schemaName"] == "scancell.JointState"
                assert json.loads(js["schema"])["title"] == "JointState"
                assert v.channels[k + "foxglove/tf"]["schemaName"] == "foxglove.FrameTransforms"
                await v.subscribe([k + "robot/joint_states", k + "foxglove/tf", k + "foxglove/scene"])
                await v.pump(lambda: v.messages.get(k + "foxglove/scene") and v.messages.get(k + "foxglove/tf"))
                await v.call("select", 1, {"task_id": "nobody", "candidate": 0})
                await v.call("select", 2, {"task_id": "fox-1", "candidate": 1})
                await v.pump(lambda: 1 in v.failures and 2 in v.calls)
                assert v.failures[1].startswith("Refused: UNKNOWN_TASK: no task 'nobody'")
                ack = json.loads(v.calls[2])
                assert ack["task_id"] == "fox-1" and ack["candidate"] == 1
                await v.pump(lambda: k + "foxglove/path" in v.channels)
                n0 = len(v.messages[k + "robot/joint_states"])
                await v.pump(lambda: any(json.loads(m).get("trajectory_id") == ack["trajectory_id"]
                                         for m in v.messages[k + "robot/joint_states"][n0:]))
                return ack

        ack = asyncio.run(session())
        assert view.counts["selections"] == 1
        eventually(lambda: robot.counts["accepted"] == 1, 10, "the trajectory at the robot")
        assert planner.tasks.get("fox-1").selection.trajectory_id == ack["trajectory_id"]
    finally:
        view.close()
        planner.close(1.0)
        robot.close()
        for s in (c, b, a):
            s.close()
