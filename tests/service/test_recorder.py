"""The recorder through a real Zenoh pair: genuine messages on their schema'd channels with their
content type, invalid ones kept apart and reported, and a file a viewer can open beside each
recording (the URDF)."""
import json
import time

import zenoh
from mcap.reader import make_reader

from scancell.schemas.messages import JointState
from scancell.schemas.transport.session import encoding_for, wait_subscribed
from scancell.service import audit
from scancell.service.recorder import Recorder
from tests.helpers import LoopbackPair, eventually


def test_invalid_messages_are_kept_apart_and_reported(cell, tmp_path):
    net = LoopbackPair()
    rec = Recorder(cell, net.server, tmp_path, chunk_s=0.1)
    try:
        key = "scancell/cell1/robot/joint_states"
        wait_subscribed(net.client, key)
        good = JointState(time.time_ns(), list(cell.joint_names), [0.0] * 6, [0.0] * 6, [0.0] * 6).to_wire()
        net.client.put(key, good, encoding=encoding_for(key))
        net.client.put(key, json.dumps({"stamp_ns": "yesterday", "name": []}).encode())
        net.client.put(key, b"\xff not json")
        eventually(lambda: rec.invalid == 2 and rec.mcap.count >= 3, 60, "the three messages recorded")
    finally:
        rec.close()
        net.close()
    path = rec.mcap.files[0]
    with open(path, "rb") as f:
        got = [(ch.topic, sc.name if sc else None) for sc, ch, _ in make_reader(f).iter_messages()]
    assert (key, "scancell.JointState") in got
    assert got.count(("scancell/cell1/_invalid/robot/joint_states", None)) == 2
    text, chain = audit.report(path)
    assert chain["invalid"] == {"scancell/cell1/_invalid/robot/joint_states": 2} and "kept apart" in text
    assert (path.parent / "robot.urdf").read_text() == cell.urdf
    with open(path, "rb") as f:              # the URDF the layout's URDF layer loads in playback
        urdf = [(sc.name, ch.message_encoding, json.loads(m.data)["data"]) for sc, ch, m in make_reader(f).iter_messages()
                if ch.topic == "scancell/cell1/foxglove/robot_description"]
    assert urdf == [("std_msgs/String", "json", cell.urdf)]


def test_a_stop_is_logged_when_it_came_and_bounded_in_size(cell, tmp_path):
    """A stop claiming a stamp five minutes back is logged at its arrival; a 1 MB stop is recorded as
    its size and digest (the robot obeys any stop; the recording must not grow by what it carries)."""
    import hashlib

    net = LoopbackPair()
    rec = Recorder(cell, net.server, tmp_path, chunk_s=0.1)
    key = "scancell/cell1/robot/stop"
    try:
        seen = []
        sub = net.server.declare_subscriber(key, lambda s: seen.append(len(s.payload.to_bytes())))
        wait_subscribed(net.client, key)
        n0 = rec.mcap.count
        claimed = time.time_ns() - 300 * 10**9
        sent = time.time_ns()
        # blocking, as every sender of stops puts them (the default, DROP, may drop a megabyte on a busy machine)
        block = zenoh.CongestionControl.BLOCK
        net.client.put(key, json.dumps({"operator": "alice", "stamp_ns": claimed}).encode(), congestion_control=block)
        big = b'{"operator": "x", "pad": "' + b"a" * 1_000_000 + b'"}'
        net.client.put(key, big, congestion_control=block)
        eventually(lambda: len(seen) == 2, 60, "both stops on the network")
        eventually(lambda: rec.mcap.count >= n0 + 4, 60, "the two stops and their notes recorded")
        sub.undeclare()
    finally:
        rec.close()
        net.close()
    with open(rec.mcap.files[0], "rb") as f:
        msgs = [(ch.topic, m.log_time, m.data) for _, ch, m in make_reader(f).iter_messages()]
    stops = [(t, d) for topic, t, d in msgs if topic == key]
    apart = [(t, d) for topic, t, d in msgs if topic == "scancell/cell1/_invalid/robot/stop"]
    notes = [json.loads(d) for topic, _, d in msgs if topic == "scancell/cell1/recorder/stops"]
    assert len(stops) == 1 and len(apart) == 1 and len(notes) == 2
    (t1, d1), (t2, d2) = stops[0], apart[0]
    assert json.loads(d1)["stamp_ns"] == claimed and t1 >= sent                # at arrival, not the claim
    # the oversized one is no StopRequest: kept apart, as its size and digest
    assert json.loads(d2) == {"oversized_stop": {"bytes": len(big), "sha256": hashlib.sha256(big).hexdigest()}}
    assert len(d2) < 200 and t2 >= sent                                       # not the megabyte it carried
    # the recorder's note on each: arrival, size, digest, sender (an open cell: unsigned / unreadable)
    assert [n["verdict"] for n in notes] == ["unsigned", "unreadable"] and notes[0]["operator"] == "alice"
    assert notes[1]["bytes"] == len(big) and notes[1]["sha256"] == hashlib.sha256(big).hexdigest()
    assert all(n["received_ns"] >= sent for n in notes)


def test_a_per_task_family_is_also_on_its_stable_topic_and_audited_once(cell, tmp_path):
    """Progress of two tasks on planner/progress/<task>: each also on latest/planner/progress (the topic a
    Foxglove layout names), with the same schema and bytes; the audit counts each message once."""
    from scancell.schemas.messages import PlanProgress, Stage

    net = LoopbackPair()
    rec = Recorder(cell, net.server, tmp_path, chunk_s=0.1)
    n0 = rec.mcap.count                            # what a file holds from its start (the scene, the URDF)
    try:
        sent = []
        for task in ("a", "b"):
            key = f"scancell/cell1/planner/progress/{task}"
            wait_subscribed(net.client, key)
            msg = PlanProgress(task, time.time_ns(), Stage.OPTIMISE, 12.5).to_wire()
            net.client.put(key, msg, encoding=encoding_for(key))
            sent.append(msg)
        eventually(lambda: rec.mcap.count >= n0 + 4, 60, "both progress messages and their stable copies")
    finally:
        rec.close()
        net.close()
    with open(rec.mcap.files[0], "rb") as f:
        got = [(ch.topic, sc.name, bytes(m.data)) for sc, ch, m in make_reader(f).iter_messages()]
    stable = [(s, d) for t, s, d in got if t == "scancell/cell1/latest/planner/progress"]
    assert stable == [("scancell.PlanProgress", m) for m in sent]
    assert len(audit.read(rec.mcap.files[0]).of(PlanProgress)) == 2
