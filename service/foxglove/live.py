"""Live view: Foxglove's WebSocket server (``foxglove-sdk``) bridging one cell's Zenoh traffic.

An engineer connects Foxglove to ``ws://HOST:PORT`` (the URDF layer loads
``package://scancell/robot.urdf`` from it) and sees, on the cell's own key names, every
contract message as JSON with its schema from ``schemas/``, and beside them Foxglove's well-known
messages built from them (``foxglove_scene``): every link frame (the URDF moves), the cell's
scene, each trajectory's tcp path and scan passes, every laser profile in ``world`` (with a decay
time the cloud grows as it is scanned) and the assembled cloud.

The bridge is read-only: Foxglove's WebSocket protocol has no login, and any page a browser on the
machine opens can reach a local WebSocket, so the bridge offers no service and signs nothing; an
operator selects in the console (logged in, signed with the operator's own key) or with
``scancell select``.
"""
from __future__ import annotations

import json
import threading
import time
from typing import TYPE_CHECKING

import foxglove
import numpy as np
from foxglove.channels import FrameTransformsChannel, PointCloudChannel, SceneUpdateChannel

from scancell.cell.config import schema as load_schema
from scancell.schemas.errors import PlanError
from scancell.schemas.keys import CHANNELS, LATEST, CellKeys, latest_of
from scancell.schemas.messages import JointState, JointTrajectory, LaserProfile, PlanRequest, PointCloud, for_key
from scancell.schemas.results import PlanResult
from scancell.schemas.transport.session import the_cell_now
from scancell.service.foxglove import scene as fox
from scancell.service.recorder import log_stamp

if TYPE_CHECKING:
    from scancell.cell.model import CellModel


TF_RATE_HZ = 30.0
# the WebSocket subprotocols a viewer may offer: the SDK's own, and the ws-protocol's original name that
# Lichtblick's live player and @foxglove/ws-protocol's client offer (the same messages)
SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")
SCENE_PERIOD_S = 2.0         # the static scene is sent again this often, for viewers that join late
MAX_LATCHED = 256            # latest messages kept for viewers that join late (oldest dropped)


def _json_schema(name: str, schema_file: str) -> foxglove.Schema:
    return foxglove.Schema(name=name, encoding="jsonschema", data=json.dumps(load_schema(schema_file)).encode())


# the contract's latched channels (schemas.keys.CHANNELS) and the bridge's own scene, path and cloud
LATCHED = tuple(c.key for c in CHANNELS if c.latched) + (fox.SCENE, fox.PATH, fox.CLOUD, fox.DEVIATION,
                                                           fox.COVERAGE, fox.ROBOT_DESCRIPTION, LATEST)


class _Latch(foxglove.ServerListener):
    """Sends a viewer that subscribes the latest message of a latched channel (fronts, results,
    status, the scene, paths, clouds), so one that joins late sees the cell as it is."""

    def __init__(self, view: LiveView):
        self.view = view

    def on_subscribe(self, client, channel) -> None:
        latest = self.view.latest.get(channel.topic)
        if latest is not None:
            ch, msg, log_time = latest
            ch.log(msg, log_time=log_time, sink_id=client.id)


class SubprotocolRelay:
    """The public WebSocket of the live view: it accepts a viewer offering either subprotocol and relays
    every frame, both ways and unchanged, to the SDK's server on a loopback port under the one the SDK
    speaks (``foxglove.sdk.v1``; the SDK refuses ``foxglove.websocket.v1`` with HTTP 400)."""

    def __init__(self, host: str, port: int, upstream_port: int, log=lambda m: None):
        import asyncio

        self.upstream, self.log = f"ws://127.0.0.1:{upstream_port}", log
        self.loop = asyncio.new_event_loop()
        self.ready = threading.Event()
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._run, args=(host, port), name="foxglove-relay", daemon=True)
        self.thread.start()
        self.ready.wait(30)
        if self.error is not None:
            raise self.error

    def _run(self, host: str, port: int) -> None:
        import asyncio

        import websockets
        from websockets.typing import Subprotocol

        async def start():
            self.server = await websockets.serve(self._relay, host, port,
                                                 subprotocols=[Subprotocol(p) for p in SUBPROTOCOLS],
                                                 max_size=None, compression=None, ping_interval=None)
            self.port = self.server.sockets[0].getsockname()[1]

        asyncio.set_event_loop(self.loop)
        try:
            self.loop.run_until_complete(start())
        except BaseException as exc:  # noqa: BLE001 - reported to the constructor
            self.error = exc
            self.ready.set()
            return
        self.ready.set()
        self.loop.run_forever()

    async def _relay(self, viewer) -> None:
        import asyncio

        import websockets
        from websockets.typing import Subprotocol

        try:
            async with websockets.connect(self.upstream, subprotocols=[Subprotocol(SUBPROTOCOLS[0])], max_size=None,
                                          compression=None, ping_interval=None) as sdk:
                async def pump(src, dst):
                    async for frame in src:
                        await dst.send(frame)

                tasks = [asyncio.ensure_future(pump(viewer, sdk)), asyncio.ensure_future(pump(sdk, viewer))]
                _, pending = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
                for t in pending:
                    t.cancel()
        except (OSError, websockets.WebSocketException) as exc:
            self.log(f"foxglove: a viewer's connection ended: {exc!r}")

    def close(self) -> None:
        import asyncio

        async def stop():
            self.server.close()
            await self.server.wait_closed()

        if self.loop.is_running():
            asyncio.run_coroutine_threadsafe(stop(), self.loop).result(10)
            self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join(10)


class LiveView:
    """The bridge: a Zenoh subscriber on ``scancell/{cell}/**`` feeding a Foxglove WebSocket server."""

    def __init__(self, cell: CellModel, session, host: str = "127.0.0.1", port: int = 8765, log=lambda m: None):
        self.cell, self.session, self.log = cell, session, log
        self.k = CellKeys(cell.cell_id)
        self.ctx = foxglove.Context()
        self.lock = threading.Lock()
        self.channels: dict[str, foxglove.Channel] = {}
        self.latest: dict[str, tuple] = {}              # topic -> (channel, message, log time) of latched channels
        self.tf = FrameTransformsChannel(self.k.root + "/" + fox.TF, context=self.ctx)
        self.scene = SceneUpdateChannel(self.k.root + "/" + fox.SCENE, context=self.ctx)
        self.path = SceneUpdateChannel(self.k.root + "/" + fox.PATH, context=self.ctx)
        self.cloud = PointCloudChannel(self.k.root + "/" + fox.CLOUD, context=self.ctx)
        self.deviation = PointCloudChannel(self.k.root + "/" + fox.DEVIATION, context=self.ctx)
        self.coverage = PointCloudChannel(self.k.root + "/" + fox.COVERAGE, context=self.ctx)
        self.profiles = PointCloudChannel(self.k.root + "/" + fox.PROFILES, context=self.ctx)
        self.urdf = foxglove.Channel(self.k.root + "/" + fox.ROBOT_DESCRIPTION, message_encoding="json",
                                     schema=foxglove.Schema(name=fox.URDF_SCHEMA_NAME, encoding="jsonschema",
                                                            data=json.dumps(fox.URDF_SCHEMA).encode()),
                                     context=self.ctx)
        self.stop = threading.Event()
        self.maps = fox.CoverageMaps(cell, lambda cloud, t: self._log(self.coverage, cloud, t), self.stop.is_set,
                                     log, "foxglove")
        # the SDK's server on loopback, behind the relay that viewers connect to (either subprotocol)
        self.server = foxglove.start_server(name=f"scancell {cell.cell_id}", host="127.0.0.1", port=0,
                                            context=self.ctx, supported_encodings=["json"],
                                            server_listener=_Latch(self), asset_handler=self._asset)
        self.relay = SubprotocolRelay(host, port, self.server.port, log)
        self.port = self.relay.port
        self.last_tf = 0
        self.counts = {"messages": 0}
        self.sub = session.declare_subscriber(self.k.all, self._on_sample)
        self._log(self.urdf, fox.robot_description(cell), time.time_ns())   # latched: every viewer gets it
        self.timer = threading.Thread(target=self._scene_loop, name="foxglove-scene", daemon=True)
        self.timer.start()
        self.catching_up = threading.Thread(target=self._catch_up, name="foxglove-catch-up", daemon=True)
        self.catching_up.start()

    def _asset(self, uri: str) -> bytes | None:
        """The URDF for Foxglove's URDF layer (URL ``package://scancell/robot.urdf``); nothing else."""
        return self.cell.urdf.encode() if uri.rstrip("/").endswith("/robot.urdf") else None

    def _log(self, ch, msg, log_time: int) -> None:
        """Log on a channel, and keep it as the channel's latest if the channel is latched."""
        topic = ch.topic()
        if self.k.relative(topic).startswith(LATCHED):
            with self.lock:                          # the coverage map is logged from its own thread
                self.latest.pop(topic, None)
                self.latest[topic] = (ch, msg, log_time)
                while len(self.latest) > MAX_LATCHED:
                    self.latest.pop(next(iter(self.latest)))
        ch.log(msg, log_time=log_time)

    def _scene_loop(self) -> None:
        while True:
            self._log(self.scene, fox.cell_scene(self.cell, time.time_ns()), time.time_ns())
            if self.stop.wait(SCENE_PERIOD_S):
                return

    def _channel(self, topic: str, key: str | None = None) -> foxglove.Channel | None:
        """The channel of ``topic``, with the schema of the contract key ``key`` (default: the topic's own)."""
        with self.lock:
            ch = self.channels.get(topic)
            if ch is None:
                cls = for_key(self.k.relative(key or topic))
                if cls is None:
                    return None
                ch = self.channels[topic] = foxglove.Channel(topic, schema=_json_schema(cls.NAME, cls.SCHEMA),
                                                             message_encoding="json", context=self.ctx)
            return ch

    def _catch_up(self) -> None:
        """The cell as it is now, for a bridge that starts after it (``the_cell_now``), logged (and
        latched) as if it had just been put."""
        for key, payload in the_cell_now(self.session, self.k, log=lambda m: self.log(f"foxglove: {m}")):
            if self.stop.is_set():
                return
            self._handle(key, payload, catch_up=True)

    def _on_sample(self, sample) -> None:
        self._handle(str(sample.key_expr), sample.payload.to_bytes())

    def _handle(self, topic: str, data: bytes, catch_up: bool = False) -> None:
        stamp = log_stamp(data, time.time_ns())
        if catch_up:
            with self.lock:                      # a live sample that came first is newer: keep it
                held = self.latest.get(topic)
            if held is not None and held[2] >= stamp:
                return
        try:
            ch = self._channel(topic)
            if ch is None:
                return
            self._log(ch, data, stamp)
            self.counts["messages"] += 1
            latest = latest_of(self.k.relative(topic))
            if latest is not None:                    # the family's stable topic, as the recording has it
                alias = self._channel(f"{self.k.root}/{latest}", topic)
                if alias is not None:
                    self._log(alias, data, stamp)
            cls = for_key(self.k.relative(topic))
            if cls is JointState:
                js = JointState.from_wire(data, check=False)
                if js.stamp_ns - self.last_tf >= 1e9 / TF_RATE_HZ:
                    self.last_tf = js.stamp_ns
                    self.tf.log(fox.frame_transforms(self.cell, np.asarray(js.position, float), js.stamp_ns),
                                log_time=stamp)
            elif cls is JointTrajectory:
                self._log(self.path, fox.path_scene(self.cell, JointTrajectory.from_wire(data), stamp), stamp)
            elif cls is PlanRequest:                  # the planned coverage map, as the recording has it
                req = PlanRequest.from_wire(data, check=False)
                self.maps.on_request(req.task_id, req.task)
            elif cls is PlanResult:
                self.maps.on_result(PlanResult.from_wire(data, check=False), stamp)
            elif cls is PointCloud:
                cloud = PointCloud.from_wire(data)
                self._log(self.cloud, fox.point_cloud(cloud), stamp)
                deviation = fox.deviation_cloud(cloud)
                if deviation is not None:
                    self._log(self.deviation, deviation, stamp)
            elif cls is LaserProfile and self.profiles.has_sinks():
                self.profiles.log(fox.profile_points(LaserProfile.from_wire(data, check=False)), log_time=stamp)
        except (PlanError, ValueError, KeyError, TypeError) as exc:
            self.log(f"foxglove: {topic}: not shown ({exc})")

    def close(self) -> None:
        self.stop.set()
        try:
            self.sub.undeclare()
        finally:
            self.relay.close()
            self.server.stop()
