"""MCAP audit recorder: every publication on ``scancell/{cell}/**`` into MCAP with its JSON Schema.

One channel per key expression, JSON encoding, the schema from ``schemas/``. Beside them, derived
channels in Foxglove's own well-known messages (``foxglove-sdk``: protobuf with the SDK's schemas)
under ``scancell/{cell}/foxglove/``: ``tf`` (every link frame from the joint states, at most
``tf_rate_hz``), ``scene`` (workpiece, table, fixtures), ``path`` (each trajectory's tcp path and
scan passes) and ``cloud``, so a recording opens in Foxglove with the arm moving. The cell YAML,
the URDF and the workpiece mesh are attachments at the start, each task as it arrives; software
version and cell id are metadata.

Files: one per recorder run, ``{cell}_{start time}.mcap``, rolled to a new file past ``max_bytes``.
Crash tolerance: chunks are closed and flushed at most every ``chunk_s`` seconds (or
``chunk_bytes``), so a ``kill -9`` loses at most the open chunk and the file reads back with
``mcap``'s stream reader.
"""
from __future__ import annotations

import json
import queue
import re
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from mcap.writer import CompressionType, Writer

from scancell.cell.config import schema as load_schema
from scancell.schemas.errors import PlanError
from scancell.schemas.keys import CellKeys, Component, latest_of
from scancell.schemas.messages import JointState, JointTrajectory, PlanRequest, PointCloud, StopRequest, for_key
from scancell.schemas.results import PlanResult
from scancell.schemas.signing import TrustStore
from scancell.service.foxglove import scene as fox

if TYPE_CHECKING:
    from scancell.cell.model import CellModel



def software_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("scancell")
    except PackageNotFoundError:
        return "unknown"


class McapLog:
    """The MCAP side (no transport): channels by topic, bounded chunks, attachments, rolling."""

    def __init__(self, out_dir: Path, cell: CellModel, chunk_bytes: int = 256 << 10, chunk_s: float = 1.0,
                 max_bytes: int = 1 << 30):
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.cell, self.chunk_bytes, self.chunk_s, self.max_bytes = cell, chunk_bytes, chunk_s, max_bytes
        self.keys = CellKeys(cell.cell_id)
        self.lock = threading.Lock()
        self.files: list[Path] = []
        self.count = 0
        self._open()

    def _open(self) -> None:
        name = f"{self.cell.cell_id}_{time.strftime('%Y%m%dT%H%M%S')}_{len(self.files):03d}.mcap"
        self.path = self.out_dir / name
        self.stream = open(self.path, "wb")  # noqa: SIM115 - open until the chunk is rotated or closed
        self.writer = Writer(self.stream, chunk_size=self.chunk_bytes, compression=CompressionType.ZSTD,
                             enable_crcs=True, enable_data_crcs=True)
        self.writer.start(profile="", library=f"scancell {software_version()}")
        self.schemas: dict[str, int] = {}
        self.channels: dict[str, int] = {}
        self.files.append(self.path)
        self.last_flush = time.monotonic()
        now = time.time_ns()
        self.writer.add_metadata("scancell", {"version": software_version(), "cell_id": self.cell.cell_id,
                                              "started_ns": str(now), "file_index": str(len(self.files) - 1)})
        cfg = self.cell.config
        src = Path(cfg.source)
        if src.is_file():
            self.writer.add_attachment(now, now, "cell.yaml", "application/yaml", src.read_bytes())
        self.writer.add_attachment(now, now, "robot.urdf", "application/xml", self.cell.urdf.encode())
        urdf = self.out_dir / "robot.urdf"           # beside the recording, where Foxglove's URDF layer can load it
        if not urdf.is_file() or urdf.read_text() != self.cell.urdf:
            urdf.write_text(self.cell.urdf)
        self.writer.add_attachment(now, now, f"workpiece_{self.cell.workpiece.name}.ply", "application/ply",
                                   _ply_bytes(self.cell.workpiece))
        self._write_foxglove(self.keys.root + "/" + fox.SCENE, fox.cell_scene(self.cell, now), now)
        sid = self.writer.register_schema(fox.URDF_SCHEMA_NAME, "jsonschema", json.dumps(fox.URDF_SCHEMA).encode())
        topic = self.keys.root + "/" + fox.ROBOT_DESCRIPTION     # what the layout's URDF layer loads in playback
        self.channels[topic] = self.writer.register_channel(topic, "json", sid, {"derived_from": "the cell's URDF"})
        self.writer.add_message(self.channels[topic], now, fox.robot_description(self.cell), now, self.count)
        self.count += 1
        self.writer.flush()

    def _write_foxglove(self, topic: str, msg, log_ns: int) -> None:
        """A Foxglove well-known message, protobuf-encoded with the SDK's own schema (the lock is held)."""
        if topic not in self.channels:
            schema = msg.get_schema()
            if schema.name not in self.schemas:
                self.schemas[schema.name] = self.writer.register_schema(schema.name, schema.encoding,
                                                                        bytes(schema.data))
            self.channels[topic] = self.writer.register_channel(topic, "protobuf", self.schemas[schema.name],
                                                                {"derived_from": "scancell contract messages"})
        self.writer.add_message(self.channels[topic], log_ns, msg.encode(), log_ns, self.count)
        self.count += 1

    def write_invalid(self, topic: str, data: bytes, log_ns: int, schema_name: str) -> None:
        """A message that fails its schema: kept (it is evidence) but on ``<cell>/_invalid/...`` with no
        schema, never on the channel of the genuine messages."""
        invalid = self.keys.root + "/_invalid/" + self.keys.relative(topic)
        with self.lock:
            if invalid not in self.channels:
                self.channels[invalid] = self.writer.register_channel(invalid, "", 0, {"invalid_for": topic,
                                                                                      "schema": schema_name})
            self.writer.add_message(self.channels[invalid], log_ns, data, log_ns, self.count)
            self.count += 1

    def write_foxglove(self, topic: str, msg, log_ns: int) -> None:
        with self.lock:
            self._write_foxglove(topic, msg, log_ns)

    def _channel(self, topic: str, suffix: str) -> int:
        if topic in self.channels:
            return self.channels[topic]
        sid = 0
        cls = for_key(suffix)
        if cls is not None:
            if cls.NAME not in self.schemas:
                self.schemas[cls.NAME] = self.writer.register_schema(cls.NAME, "jsonschema",
                                                                     json.dumps(load_schema(cls.SCHEMA)).encode())
            sid = self.schemas[cls.NAME]
        self.channels[topic] = self.writer.register_channel(topic, "json", sid, {"key_expr": topic})
        return self.channels[topic]

    def write(self, topic: str, suffix: str, data: bytes, log_ns: int, publish_ns: int | None = None) -> None:
        with self.lock:
            ch = self._channel(topic, suffix)
            self.writer.add_message(ch, log_ns, data, publish_ns or log_ns, self.count)
            self.count += 1
            if time.monotonic() - self.last_flush >= self.chunk_s:
                self.writer.flush()
                self.last_flush = time.monotonic()
            if self.stream.tell() > self.max_bytes:
                self._close_file()
                self._open()

    def attach(self, name: str, media_type: str, data: bytes) -> None:
        with self.lock:
            now = time.time_ns()
            self.writer.add_attachment(now, now, name, media_type, data)

    def tick(self) -> None:
        with self.lock:
            if time.monotonic() - self.last_flush >= self.chunk_s:
                self.writer.flush()
                self.last_flush = time.monotonic()

    def _close_file(self) -> None:
        self.writer.finish()
        self.stream.close()

    def close(self) -> None:
        with self.lock:
            self._close_file()


def _ply_bytes(wp) -> bytes:
    head = (f"ply\nformat ascii 1.0\nelement vertex {len(wp.vertices)}\nproperty float x\nproperty float y\n"
            f"property float z\nelement face {len(wp.triangles)}\nproperty list uchar int vertex_indices\nend_header\n")
    v = "\n".join(f"{x:.6f} {y:.6f} {z:.6f}" for x, y, z in wp.vertices)
    f = "\n".join(f"3 {a} {b} {c}" for a, b, c in wp.triangles)
    return (head + v + "\n" + f + "\n").encode()


_STAMP = re.compile(rb'"stamp_ns":\s*(\d{1,20})')
_TIMESTAMP = re.compile(rb'"timestamp":\s*\{\s*"sec":\s*(\d{1,12}),\s*"nsec":\s*(\d{1,10})\s*\}')
MAX_STAMP_SKEW_NS = 600 * 10**9


def log_stamp(data: bytes, received_ns: int) -> int:
    """The log time of a message: its own stamp (every stamp is on the wall clock, DESIGN §7), or
    when it arrived if it has none or one more than ten minutes away from that (a clock gone wrong
    must not scatter the recording)."""
    m = _STAMP.search(data)
    if m is not None:
        stamp = int(m.group(1))
    else:
        m = _TIMESTAMP.search(data)
        if m is None:
            return received_ns
        stamp = int(m.group(1)) * 10**9 + int(m.group(2))
    return stamp if abs(stamp - received_ns) <= MAX_STAMP_SKEW_NS else received_ns


MAX_STOP_BYTES = 4096          # a stop request is a few dozen bytes; beyond this it is recorded by its digest


def bounded_stop(data: bytes) -> bytes:
    """A stop request as recorded: as it came up to MAX_STOP_BYTES, else its size and SHA-256 (a stop is
    always obeyed, whatever it carries; the recording must not be flooded through it)."""
    if len(data) <= MAX_STOP_BYTES:
        return data
    import hashlib

    return json.dumps({"oversized_stop": {"bytes": len(data), "sha256": hashlib.sha256(data).hexdigest()}}).encode()


QUEUE_SAMPLES = 1 << 18        # received, not yet written: beyond it Zenoh's receive path waits (nothing is dropped)
STOP_CHECKS = "recorder/stops"   # the recorder's note on each stop: when it came, its size and digest, its sender


def stop_check(data: bytes, received_ns: int, trust) -> dict:
    """What the recording says of a stop beside the stop itself: its arrival (the only time it is
    logged at), its size and SHA-256, and the verdict on its sender (a signed operator or controller,
    or unsigned: obeyed all the same)."""
    import hashlib

    return {"received_ns": received_ns, "bytes": len(data), "sha256": hashlib.sha256(data).hexdigest(),
            **StopRequest.sender(data[:MAX_STOP_BYTES + 1], trust)}


class Recorder:
    """Zenoh component: subscribes to the cell's keys and writes them through an McapLog."""

    def __init__(self, cell: CellModel, session, out_dir: Path, tf_rate_hz: float = 50.0, log=lambda m: None,
                 cell_id: str | None = None, **mcap_opts):
        self.cell, self.session, self.log = cell, session, log
        self.k = CellKeys(cell_id or cell.cell_id)
        self.trust = TrustStore.of(cell.config.trust)
        self.mcap = McapLog(out_dir, cell, **mcap_opts)
        self.tf_period_ns = int(1e9 / tf_rate_hz)
        self.invalid = 0
        self.last_tf = 0
        self.stop = threading.Event()
        self.coverage = fox.CoverageMaps(cell, lambda cloud, t: self.mcap.write_foxglove(
            self.k.root + "/" + fox.COVERAGE, cloud, t), self.stop.is_set, log, "recorder")
        # Zenoh's callback only queues (with the time it came): validation, MCAP compression and the
        # derived Foxglove messages run on the writer thread, so a busy machine delays the recording
        # but never holds up Zenoh's receive path (where a blocking publisher, such as the robot's,
        # would wait for it) or loses a sample; a queue this long holds minutes of the cell's traffic
        self.queue: queue.Queue = queue.Queue(maxsize=QUEUE_SAMPLES)
        self.writer = threading.Thread(target=self._drain, name="recorder-writer", daemon=True)
        self.writer.start()
        self.sub = session.declare_subscriber(
            self.k.all, lambda sample: self.queue.put((str(sample.key_expr), sample.payload.to_bytes(), time.time_ns())))
        self.token = session.liveliness().declare_token(self.k.alive(Component.RECORDER))
        self.timer = threading.Thread(target=self._flusher, daemon=True)
        self.timer.start()

    def _flusher(self) -> None:
        while not self.stop.wait(0.25):
            self.mcap.tick()

    def _drain(self) -> None:
        while (item := self.queue.get()) is not None:
            self._record(*item)

    @property
    def backlog(self) -> int:
        """Samples received and not yet written."""
        return self.queue.qsize()

    def _record(self, topic: str, data: bytes, now: int) -> None:
        """Write one sample received at ``now`` (ns)."""
        suffix = self.k.relative(topic)
        if topic == self.k.robot_stop:
            note = stop_check(data, now, self.trust)
            stamp, data = now, bounded_stop(data)      # a stop is logged when it came, never at a stamp it claims
            self.mcap.write(f"{self.k.root}/{STOP_CHECKS}", STOP_CHECKS, json.dumps(note).encode(), now, now)
        else:
            stamp = log_stamp(data, now)
        cls = for_key(suffix)
        msg = None
        if cls is not None:
            try:
                msg = cls.from_wire(data)                   # validated against its schema before it is recorded
            except (PlanError, TypeError, ValueError, KeyError) as exc:
                self.invalid += 1
                self.mcap.write_invalid(topic, data, stamp, cls.SCHEMA)
                self.log(f"recorder: {topic}: invalid, kept apart: {getattr(exc, 'message', exc)!r}"[:300])
                return
        try:
            self.mcap.write(topic, suffix, data, stamp, stamp)
            latest = latest_of(suffix)
            if latest is not None:                       # the family's stable topic (schemas.keys.latest_of)
                self.mcap.write(f"{self.k.root}/{latest}", suffix, data, stamp, stamp)
            if isinstance(msg, PlanRequest):
                self.mcap.attach(f"task_{msg.task_id}.json", "application/json", json.dumps(msg.task).encode())
                self.coverage.on_request(msg.task_id, msg.task)
            elif isinstance(msg, PlanResult):
                self.coverage.on_result(msg, stamp)
            elif isinstance(msg, JointState):
                js = msg
                if js.stamp_ns - self.last_tf >= self.tf_period_ns:
                    self.last_tf = js.stamp_ns
                    self.mcap.write_foxglove(self.k.root + "/" + fox.TF,
                                             fox.frame_transforms(self.cell, np.asarray(js.position, float),
                                                                  js.stamp_ns), stamp)
            elif isinstance(msg, JointTrajectory):
                self.mcap.write_foxglove(self.k.root + "/" + fox.PATH, fox.path_scene(self.cell, msg, stamp), stamp)
            elif isinstance(msg, PointCloud):
                self.mcap.write_foxglove(self.k.root + "/" + fox.CLOUD, fox.point_cloud(msg), stamp)
                deviation = fox.deviation_cloud(msg)
                if deviation is not None:
                    self.mcap.write_foxglove(self.k.root + "/" + fox.DEVIATION, deviation, stamp)
        except PlanError as exc:
            self.log(f"recorder: {topic}: recorded, but it does not parse: {exc.message!r}")
        except Exception as exc:  # noqa: BLE001 - a bad sample must not stop the recording
            self.log(f"recorder: {topic}: {exc!r}")

    def close(self, timeout: float = 60.0) -> None:
        """Stop receiving, write what is queued (within ``timeout``), close the file (once)."""
        if self.stop.is_set():
            return
        try:
            self.sub.undeclare()
            self.token.undeclare()
        except Exception:  # noqa: BLE001
            pass
        self.queue.put(None)
        self.writer.join(timeout)
        if self.writer.is_alive():
            self.log(f"recorder: closed with {self.queue.qsize()} samples not written")
        self.stop.set()
        self.mcap.close()
