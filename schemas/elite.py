"""Elite EC controllers' own protocol, as the vendor's SDK (``elirobots`` 0.0.7) defines it: JSON-RPC
2.0 commands on TCP 8055, one request per line, the ``result`` a JSON text inside the reply; and the
monitor stream on TCP 8056, a big-endian packet every 8 ms that begins with its own length.

The real EC66 adapter (``service/ec66/``) and the simulated controller (``scanner_sim/ec_controller.py``)
meet here. Joint angles on this wire are degrees (the controller's convention); the cell's are radians.
Pure encoders and decoders: no sockets.
"""
from __future__ import annotations

import json
import struct
from dataclasses import dataclass
from enum import IntEnum
from typing import Any

CMD_PORT = 8055
MONITOR_PORT = 8056
MONITOR_PERIOD_S = 0.008

# JSON-RPC error codes the controller answers with (2.0's own, and the one for a refused command)
METHOD_NOT_FOUND = -32601
INVALID_PARAMS = -32602
REFUSED = -32000


class RobotMode(IntEnum):
    """``getRobotMode`` and the monitor's ``robotMode``: teach, play, remote."""
    TECH = 0
    PLAY = 1
    REMOTE = 2


class RobotState(IntEnum):
    """``getRobotState`` and the monitor's ``robotState``."""
    STOP = 0
    PAUSE = 1
    ESTOP = 2
    PLAY = 3
    ERROR = 4
    COLLISION = 5


# The monitor packet, field by field in order (name, struct format), exactly the SDK's ECMonitorInfo.
# Joint values are 8 wide (6 joints and 2 external axes); positions in degrees, poses in mm and rad.
MONITOR_FIELDS: tuple[tuple[str, str], ...] = (
    ("MessageSize", "I"), ("TimeStamp", "Q"), ("autorun_cycleMode", "B"),
    ("machinePos", "d" * 8), ("machinePose", "d" * 6), ("machineUserPose", "d" * 6), ("torque", "d" * 8),
    ("robotState", "i"), ("servoReady", "i"), ("can_motor_run", "i"), ("motor_speed", "i" * 8),
    ("robotMode", "i"), ("analog_ioInput", "d" * 3), ("analog_ioOutput", "d" * 5),
    ("digital_ioInput", "Q"), ("digital_ioOutput", "Q"), ("collision", "B"),
    ("machineFlangePose", "d" * 6), ("machineUserFlangePose", "d" * 6), ("emergencyStopState", "B"),
    ("tcp_speed", "d"), ("joint_speed", "d" * 8), ("tcpacc", "d"), ("jointacc", "d" * 8),
)
MONITOR_FORMAT = "!" + "".join(f for _, f in MONITOR_FIELDS)
KNOWN_SIZE = struct.calcsize(MONITOR_FORMAT)          # 607 bytes
# what the simulated controller sends: the known fields, then reserved bytes, as later firmware appends
# fields; a client reads the fields it knows and skips the rest by the packet's own length
PACKET_SIZE = 1024


def pack_monitor(values: dict[str, Any], size: int = PACKET_SIZE) -> bytes:
    """One monitor packet of ``size`` bytes from field values (missing fields are zero)."""
    flat: list[Any] = []
    for name, fmt in MONITOR_FIELDS:
        if name == "MessageSize":
            flat.append(size)
            continue
        v = values.get(name)
        if len(fmt) > 1:
            seq = list(v) if v is not None else []
            seq = (seq + [0] * len(fmt))[: len(fmt)]
            flat.extend(int(x) if fmt[0] in "iIQB" else float(x) for x in seq)
        else:
            flat.append(int(v or 0) if fmt in "iIQB" else float(v or 0.0))
    body = struct.pack(MONITOR_FORMAT, *flat)
    if size < len(body):
        raise ValueError(f"a monitor packet holds at least {len(body)} bytes, not {size}")
    return body + bytes(size - len(body))


def unpack_monitor(packet: bytes) -> dict[str, Any]:
    """The known fields of one whole packet (its length first); a shorter packet is an error."""
    if len(packet) < KNOWN_SIZE:
        raise ValueError(f"a monitor packet of {len(packet)} bytes; the known fields take {KNOWN_SIZE}")
    flat = struct.unpack(MONITOR_FORMAT, packet[:KNOWN_SIZE])
    out: dict[str, Any] = {}
    i = 0
    for name, fmt in MONITOR_FIELDS:
        n = len(fmt)
        out[name] = list(flat[i:i + n]) if n > 1 else flat[i]
        i += n
    return out


def request_line(method: str, params: dict | None, request_id: int) -> bytes:
    """A command as the SDK sends it: one JSON-RPC 2.0 object and a newline."""
    return (json.dumps({"method": method, "params": params or {}, "jsonrpc": "2.0", "id": request_id}) + "\n").encode()


def reply_line(request_id: Any, result: Any) -> bytes:
    """A reply as the controller sends it: ``result`` is a JSON text (the SDK decodes it a second time)."""
    return (json.dumps({"jsonrpc": "2.0", "result": json.dumps(result), "id": request_id}) + "\n").encode()


def error_line(request_id: Any, code: int, message: str) -> bytes:
    return (json.dumps({"jsonrpc": "2.0", "error": {"code": code, "message": message}, "id": request_id})
            + "\n").encode()


@dataclass(frozen=True)
class Reply:
    """One decoded reply: the result, or the controller's error code and message."""
    request_id: Any
    result: Any = None
    error_code: int | None = None
    error_message: str | None = None

    @property
    def ok(self) -> bool:
        return self.error_code is None


def parse_reply(line: bytes) -> Reply:
    """A reply line; a malformed one raises ValueError."""
    doc = json.loads(line.decode())
    if not isinstance(doc, dict) or "id" not in doc:
        raise ValueError(f"not a JSON-RPC reply: {line[:200]!r}")
    if "error" in doc:
        err = doc["error"] if isinstance(doc["error"], dict) else {}
        return Reply(doc["id"], None, int(err.get("code", REFUSED)), str(err.get("message", "")))
    if "result" not in doc:
        raise ValueError(f"a reply with neither result nor error: {line[:200]!r}")
    result = doc["result"]
    return Reply(doc["id"], json.loads(result) if isinstance(result, str) else result)
