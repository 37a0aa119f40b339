"""A small client of an Elite EC controller's own protocol (``schemas/elite.py``): JSON-RPC commands and the
8 ms monitor stream.

Written here rather than taken from the vendor's SDK (``elirobots`` 0.0.7), which the tests use as the
reference client of the simulated controller: the SDK calls ``quit()`` when a command or a connection
fails (a driver must report the fault and stop the arm, not end its process), reads a reply with one
``recv(1024)`` (a longer or split reply is lost), and pins ``loguru==0.6.0``.
"""
from __future__ import annotations

import contextlib
import socket
import struct
import threading
import time
from collections.abc import Callable
from typing import Any

from scancell.schemas import elite


class ControllerError(Exception):
    """The controller answered a command with an error: its code and text."""

    def __init__(self, method: str, code: int, message: str):
        super().__init__(f"{method}: {message} (code {code})")
        self.method, self.code, self.message = method, code, message


class LinkLost(Exception):
    """The connection to the controller failed or timed out."""


class EliteClient:
    """Commands on the controller's JSON-RPC port, one at a time (thread-safe)."""

    def __init__(self, host: str, port: int = elite.CMD_PORT, timeout_s: float = 2.0):
        self.host, self.port, self.timeout_s = host, port, timeout_s
        self._lock = threading.Lock()
        self._id = 0
        self._buf = b""
        try:
            self.sock = socket.create_connection((host, port), timeout=timeout_s)
        except OSError as exc:
            raise LinkLost(f"cannot reach the controller's command port {host}:{port}: {exc}") from exc
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def call(self, method: str, params: dict | None = None, reply: bool = True) -> Any:
        """The result of one command; ControllerError when the controller refuses it, LinkLost when the
        link fails. ``reply`` False: a command sent without waiting (points with responses disabled)."""
        with self._lock:
            self._id += 1
            rid = self._id
            try:
                self.sock.sendall(elite.request_line(method, params, rid))
                if not reply:
                    return None
                while b"\n" not in self._buf:
                    chunk = self.sock.recv(65536)
                    if not chunk:
                        raise LinkLost(f"the controller closed the command link during {method}")
                    self._buf += chunk
            except OSError as exc:
                raise LinkLost(f"the command link failed during {method}: {exc}") from exc
            line, self._buf = self._buf.split(b"\n", 1)
        try:
            rep = elite.parse_reply(line)
        except ValueError as exc:
            raise LinkLost(f"an unreadable reply to {method}: {exc}") from exc
        if rep.request_id != rid:
            raise LinkLost(f"the reply to {method} has id {rep.request_id}, not {rid}")
        if not rep.ok:
            raise ControllerError(method, int(rep.error_code or elite.REFUSED), rep.error_message or "")
        return rep.result

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self.sock.shutdown(socket.SHUT_RDWR)
        self.sock.close()


class MonitorStream:
    """The controller's monitor packets, read in a thread: ``on_packet(fields, received_ns)`` for each,
    ``on_closed(reason)`` once when the stream ends (the caller reconnects if it wants)."""

    def __init__(self, host: str, port: int, on_packet: Callable[[dict, int], None],
                 on_closed: Callable[[str], None], timeout_s: float = 2.0):
        self.on_packet, self.on_closed = on_packet, on_closed
        try:
            self.sock = socket.create_connection((host, port), timeout=timeout_s)
        except OSError as exc:
            raise LinkLost(f"cannot reach the controller's monitor port {host}:{port}: {exc}") from exc
        self.sock.settimeout(None)
        self._closing = False
        self.packets = 0
        self.errors: list[str] = []
        self.thread = threading.Thread(target=self._run, name="ec66-monitor", daemon=True)
        self.thread.start()

    def _read(self, n: int) -> bytes:
        out = bytearray()
        while len(out) < n:
            chunk = self.sock.recv(n - len(out))
            if not chunk:
                raise LinkLost("the controller closed the monitor link")
            out += chunk
        return bytes(out)

    def _run(self) -> None:
        reason = "closed"
        try:
            while not self._closing:
                head = self._read(4)
                size = struct.unpack("!I", head)[0]
                if not elite.KNOWN_SIZE <= size <= 1 << 20:
                    raise LinkLost(f"a monitor packet claims {size} bytes")
                packet = head + self._read(size - 4)
                received = time.time_ns()
                self.packets += 1
                try:
                    self.on_packet(elite.unpack_monitor(packet), received)
                except Exception as exc:  # noqa: BLE001 - a packet the caller cannot take ends nothing
                    self.errors.append(repr(exc))
                    del self.errors[:-10]
        except (OSError, LinkLost, ValueError, struct.error) as exc:
            reason = str(exc) or type(exc).__name__
        if not self._closing:
            self.on_closed(reason)

    def close(self) -> None:
        self._closing = True
        with contextlib.suppress(OSError):
            self.sock.shutdown(socket.SHUT_RDWR)
        self.sock.close()
        self.thread.join(2)
