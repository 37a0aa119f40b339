"""No single stolen key moves the arm, through the shipped secure configuration and a real router:
the controller signs tasks, an operator's selection is bound to the result it chooses from (nonce,
expiry, digest) and runs once, the planner's key alone cannot make an automatic selection, stale
trajectories are refused, and every stop is obeyed and recorded with its sender."""
import json
import time

import numpy as np
import pytest
import zenoh

from scancell.cell.motion.trajectory import Trajectory
from scancell.schemas.keys import CellKeys
from scancell.schemas.messages import Selection, StopRequest
from scancell.schemas.signing import SigningKey, digest
from scancell.schemas.transport.client import PlannerClient
from scancell.schemas.wire import now_ns
from scancell.service import audit
from tests.helpers import eventually, paper_task
from tests.service.test_security import SecureCell

K = CellKeys("cell1")


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    c = SecureCell(tmp_path_factory.mktemp("chain"), operators=("alice", "bob"))
    c.bob = SigningKey.load(c.b.operator_key("cell1", "bob"))
    c.alice = SigningKey.load(c.b.operator_key("cell1", "alice"))
    c.refusals = []
    c.operator.session.declare_subscriber(K.refused(), lambda s: c.refusals.append(json.loads(s.payload.to_bytes())))
    yield c
    c.close()


def _send_selection(cell, wire: bytes, timeout: float = 30.0):
    """A selection document as it is, through the operator's session (the client's own waiting)."""
    return cell.operator._get(K.select, wire, timeout, Selection.NAME)


def _planned(cell, task_id: str, **extra) -> dict:
    ok, result = cell.controller.plan(json.dumps(paper_task(task_id, **extra)).encode(), 180)
    assert ok, result
    return result


def test_a_task_needs_the_controller_s_signature(cell):
    task = paper_task("ctl-1")
    unsigned = PlannerClient(cell.controller.session, "cell1", trust=cell.trust)
    for payload, verdict in ((json.dumps(task), "unsigned"),
                             (json.dumps(cell.alice.sign(task)), "wrong_role"),          # an operator's key
                             (json.dumps(SigningKey.generate("controller").sign(task)), "forged")):
        ok, err = unsigned.plan(payload.encode(), 60)
        assert not ok and err["code"] == "UNAUTHORIZED" and err["details"]["verdict"] == verdict, err
        assert "--signing-key" in err["message"]
    result = _planned(cell, "ctl-1")
    assert result["signature"]["key_id"] == "planner"


def test_a_selection_is_bound_to_its_result_once_and_a_refused_one_cannot_be_replayed(cell):
    result = _planned(cell, "bind-1")
    n = len(result["candidates"])
    # bob's selection is refused (no such candidate): it is recorded without its signature
    wire = Selection.bound("bind-1", result, candidate=n + 5, operator="bob").to_wire(signer=cell.bob)
    ok, err = _send_selection(cell, wire)
    assert not ok and err["code"] == "INVALID_REQUEST", err
    refusal = eventually(lambda: [r for r in cell.refusals if r["task_id"] == "bind-1"], 60, "the refusal")[-1]
    assert "signature" not in refusal["request"] and refusal["signature_seen"]["key_id"] == "operator:bob"
    assert refusal["signature_seen"]["verdict"] == "valid" and len(refusal["signature_seen"]["sha256"]) == 64
    # replayed as it was sent (by anyone who saw it): its nonce was spent
    ok, err = _send_selection(cell, wire)
    assert not ok and err["code"] == "UNAUTHORIZED" and err["details"]["field"] == "nonce", err

    def signed(**kw):
        sel = Selection.bound("bind-1", result, candidate=0, operator="bob")
        return Selection(**{**sel.to_doc(), **kw}).to_wire(signer=cell.bob)

    for wire, field in ((signed(expires_ns=now_ns() - 1), "expires_ns"),                     # stale
                        (signed(expires_ns=now_ns() + 10_000 * 10**9), "expires_ns"),        # too far ahead
                        (signed(result_digest=digest({"task_id": "bind-1"})), "result_digest"),   # another result
                        (signed(nonce=None), "nonce"),                                       # unbound
                        (signed(result_digest=None), "result_digest")):
        ok, err = _send_selection(cell, wire)
        assert not ok and err["code"] == "UNAUTHORIZED" and err["details"]["field"] == field, err
    # a selection sent before its task existed is refused, and replayed once the task is planned, it
    # has no result to be bound to
    early = Selection.bound("bind-2", None, candidate=0, operator="bob").to_wire(signer=cell.bob)
    ok, err = _send_selection(cell, early)
    assert not ok and err["code"] == "UNKNOWN_TASK"
    _planned(cell, "bind-2")
    ok, err = _send_selection(cell, early)
    assert not ok and err["code"] == "UNAUTHORIZED" and err["details"]["field"] == "result_digest", err
    # the control: bob's bound selection of the same result runs
    ok, ack = PlannerClient(cell.operator.session, "cell1", signer=cell.bob, trust=cell.trust).select("bind-1", 0)
    assert ok and ack["operator"] == "bob", ack
    eventually(lambda: [s for s in cell.status if s.get("trajectory_id") == ack["trajectory_id"] and
                        s["state"] == "done"], 60, "bob's trajectory done")


def _recorded(cell, predicate):
    return [(t, d) for t, _, d in audit.read(sorted(cell.recorder.mcap.files)[-1]).messages if predicate(t, d)]


def test_the_planner_s_key_alone_does_not_move_the_arm(cell):
    """A thief with the planner's account and its key, and what it can read of the cell's traffic."""
    ok, _, final = cell.controller.plan_and_follow(
        json.dumps(paper_task("auto-1", selection={"mode": "auto", "policy": "knee"})).encode(), 300)
    assert ok and final is not None and final["stage"] == "executed", json.dumps(final)
    done = {"trajectory_id": final["trajectory_id"]}
    genuine = json.loads(eventually(lambda: _recorded(cell, lambda t, d: t == K.trajectory and
                                                      done["trajectory_id"].encode() in d), 60,
                                    "the auto trajectory in the recording")[-1][1])
    assert genuine["selection"]["task"]["signature"]["key_id"] == "controller"
    op_task = json.loads(eventually(lambda: _recorded(cell, lambda t, d: t == K.request("bind-1")), 60,
                                    "an operator-mode task in the recording")[-1][1])["task"]
    planner_key = SigningKey.load(cell.b.planner_key("cell1"))
    thief = cell.session("planner")
    q_arm = eventually(lambda: [cell.robot.q.copy()] if cell.robot.state != "executing" else None, 60,
                       "the arm at rest")[0]
    counts0 = dict(cell.robot.counts)

    def attempt(n: int, selection: dict, task_id: str = "auto-1", **extra) -> dict:
        tid = f"stolen-{n}"
        msg = Trajectory.through(np.stack([q_arm, q_arm + 0.01]), np.array([2.0])) \
            .to_message(tid, task_id, cell.cell.joint_names, 0.05, stamp_ns=now_ns())
        doc = {**msg.to_doc(), "selection": selection, "expires_ns": now_ns() + 60 * 10**9, **extra}
        thief.put(K.trajectory, json.dumps(planner_key.sign({k: v for k, v in doc.items() if v is not None})).encode(),
                  congestion_control=zenoh.CongestionControl.BLOCK)
        return eventually(lambda: [s for s in cell.status if s["state"] == "fault" and
                                   (s.get("reason") or {}).get("claimed_trajectory_id") == tid], 60,
                          f"attempt {n} refused")[-1]["reason"]

    auto = {"task_id": "auto-1", "policy": "knee", "operator": "auto:knee"}
    forged_task = SigningKey.generate("controller").sign(genuine["selection"]["task"])
    cases = [
        (auto, {}, "selection", "must carry the controller-signed task"),
        ({**auto, "task": forged_task}, {}, "selection", "not the controller's"),
        ({**auto, "task_id": "bind-1", "task": op_task}, {"task_id": "bind-1"}, "selection",
         "asked for an operator's selection"),
        ({**auto, "task": genuine["selection"]["task"]}, {}, "replay", "one selection, one run"),
        ({**auto, "task": genuine["selection"]["task"]}, {"expires_ns": now_ns() - 1}, "expiry", "expired"),
        ({**auto, "task": genuine["selection"]["task"]}, {"expires_ns": None}, "expiry", "no expiry"),
        (genuine["selection"] | {"task_id": "auto-1"}, {"stamp_ns": now_ns() + 3600 * 10**9}, "expiry", "future"),
    ]
    for n, (selection, extra, check, text) in enumerate(cases):
        task_id = extra.pop("task_id", "auto-1")
        reason = attempt(n, selection, task_id, **extra)
        assert reason["check"] == check and text in reason["message"], (n, reason)
    assert cell.robot.counts["accepted"] == counts0["accepted"]
    assert cell.robot.counts["refused"] == counts0["refused"] + len(cases)
    text, chain = audit.report(sorted(cell.recorder.mcap.files)[-1], "auto-1")
    assert chain["selection"]["selected_by"]["proof"] == "auto-selection asked for by the controller-signed task"


def test_every_stop_is_obeyed_and_recorded_with_its_sender(cell):
    stops0 = cell.robot.counts["stops"]
    session = cell.operator.session
    payloads = [(b"{}", "unreadable"),
                (StopRequest(time.time_ns(), "alice", "unsigned").to_wire(), "unsigned"),
                (StopRequest(time.time_ns(), "alice", "signed", "test").to_wire(signer=cell.alice), "valid"),
                (StopRequest(time.time_ns(), "mallory").to_wire(signer=SigningKey.generate("operator:mallory")),
                 "unknown_key")]
    for payload, _ in payloads:
        session.put(K.robot_stop, payload, congestion_control=zenoh.CongestionControl.BLOCK)
    eventually(lambda: cell.robot.counts["stops"] >= stops0 + len(payloads), 60, "every stop obeyed")
    assert [s["verdict"] for s in cell.robot.stops[-4:]] == [v for _, v in payloads]
    def recorded_notes():
        got = [json.loads(d) for _, d in _recorded(cell, lambda t, d: t.endswith("recorder/stops"))]
        return got[-4:] if len(got) >= 4 else None

    # a whole file read per poll
    notes = eventually(recorded_notes, 60, "the recorder's notes on the stops", poll_s=0.3)
    assert [n["verdict"] for n in notes] == [v for _, v in payloads]
    assert notes[2]["key_id"] == "operator:alice" and notes[2]["signer"] == "alice"
    assert all(abs(n["received_ns"] - time.time_ns()) < 120e9 for n in notes)
    text, chain = audit.report(sorted(cell.recorder.mcap.files)[-1])
    assert [s["verdict"] for s in chain["stops"]][-4:] == [v for _, v in payloads]
    assert "signed by operator:alice; obeyed" in text and "UNSIGNED (claims 'alice'); obeyed" in text
