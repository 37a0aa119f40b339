"""The vendor's protocol as scancell writes it equals the vendor's SDK (elirobots 0.0.7)."""
import struct

import numpy as np
import pytest

from scancell.schemas import elite


def test_the_monitor_layout_is_the_sdks_field_for_field():
    from elite._monitor import ECMonitorInfo

    assert list(elite.MONITOR_FIELDS) == list(ECMonitorInfo._ec_struct.items())
    assert sum(struct.calcsize(v) for v in ECMonitorInfo._ec_struct.values()) == elite.KNOWN_SIZE
    from elite._baseec import BaseEC

    assert {m.name: m.value for m in elite.RobotState} == {m.name: m.value for m in BaseEC.RobotState}
    assert {m.name: m.value for m in elite.RobotMode} == {m.name: m.value for m in BaseEC.RobotMode}


def test_a_packet_round_trips_and_begins_with_its_length(rng):
    values = {"TimeStamp": 1_797_000_000_123, "machinePos": rng.normal(size=8).tolist(), "robotState": 3,
              "robotMode": 2, "servoReady": 1, "collision": 0, "emergencyStopState": 1,
              "joint_speed": rng.normal(size=8).tolist(), "torque": rng.normal(size=8).tolist()}
    packet = elite.pack_monitor(values)
    assert len(packet) == elite.PACKET_SIZE and struct.unpack("!I", packet[:4])[0] == elite.PACKET_SIZE
    back = elite.unpack_monitor(packet)
    for k, v in values.items():
        assert np.allclose(back[k], v), k
    assert back["machinePose"] == [0.0] * 6                 # a field not given is zero
    with pytest.raises(ValueError):
        elite.unpack_monitor(packet[:100])
    with pytest.raises(ValueError):
        elite.pack_monitor(values, size=100)


def test_replies_as_the_sdk_reads_them():
    import json

    line = elite.reply_line(7, [1.5, 2.0])
    doc = json.loads(line)
    assert json.loads(doc["result"]) == [1.5, 2.0] and doc["id"] == 7 and line.endswith(b"\n")
    rep = elite.parse_reply(line)
    assert rep.ok and rep.result == [1.5, 2.0] and rep.request_id == 7
    err = elite.parse_reply(elite.error_line(3, elite.REFUSED, "servo power is off"))
    assert not err.ok and err.error_code == elite.REFUSED and err.error_message == "servo power is off"
    for bad in (b"[1, 2]", b'{"id": 1}', b"{"):
        with pytest.raises(ValueError):
            elite.parse_reply(bad)
    req = json.loads(elite.request_line("getRobotState", None, 4))
    assert req == {"method": "getRobotState", "params": {}, "jsonrpc": "2.0", "id": 4}
