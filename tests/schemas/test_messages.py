"""Typed wire messages: exact round trips through the wire form, validation of what is emitted and
of what arrives (hypothesis properties over generated messages)."""
import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from scancell.schemas.errors import ErrorCode, PlanError
from scancell.schemas.keys import CellKeys, Component
from scancell.schemas.messages import (
    ErrorReply,
    FrameTransform,
    JointState,
    ParetoFront,
    PlanProgress,
    RobotState,
    RobotStatus,
    Selection,
    SelectionAck,
    Stage,
    for_key,
)
from scancell.schemas.results import PlanResult

DERANDOMIZE = True        # CI is reproducible; set False locally to search new examples
finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)
ident = st.text(alphabet="abcdefghijklmnopqrstuvwxyz0123456789-_", min_size=1, max_size=40)
stamp = st.integers(min_value=0, max_value=2**62)
six = st.lists(finite, min_size=6, max_size=6)


@st.composite
def joint_states(draw):
    return JointState(draw(stamp), [f"joint{i}" for i in range(1, 7)], draw(six), draw(six), draw(six),
                      draw(st.none() | ident), draw(st.none() | st.floats(0, 1e4)))


@st.composite
def progresses(draw):
    stage = draw(st.sampled_from(list(Stage)))
    gen = draw(st.none() | st.integers(0, 10_000))
    return PlanProgress(draw(ident), draw(stamp), stage, draw(st.floats(0, 1e9)), gen,
                        None if gen is None else draw(st.integers(max(gen, 1), 20_000)),
                        draw(st.none() | st.lists(finite, min_size=3, max_size=3)), draw(st.none() | st.integers(2, 10_000)))


@st.composite
def statuses(draw):
    state = draw(st.sampled_from(list(RobotState)))
    reason = {"check": "velocity", "value": draw(finite)} if state is RobotState.FAULT else None
    return RobotStatus(draw(stamp), state, draw(st.none() | ident), draw(st.floats(0, 1)), reason)


@st.composite
def selections(draw):
    by_index = draw(st.booleans())          # a selection names a candidate or a policy, never both
    return Selection(draw(ident), draw(st.integers(0, 500)) if by_index else None,
                     None if by_index else draw(st.sampled_from(["knee", "min_time", "min_jerk", "min_energy"])),
                     draw(st.none() | ident))


@st.composite
def acks(draw):
    return SelectionAck(draw(ident), draw(st.integers(0, 500)), draw(ident), draw(st.none() | ident), draw(stamp),
                        {"ok": True, "min_clearance_m": draw(st.floats(0, 1)), "samples": draw(st.integers(1, 10**6))})


@st.composite
def transforms(draw):
    q = np.array(draw(st.lists(st.floats(-1, 1), min_size=4, max_size=4)))
    q = q / np.linalg.norm(q) if np.linalg.norm(q) > 1e-3 else np.array([0.0, 0.0, 0.0, 1.0])
    return FrameTransform.of(draw(stamp), "world", draw(st.sampled_from(["flange", "tcp"])),
                             draw(st.lists(finite, min_size=3, max_size=3)), q)


@settings(max_examples=150, deadline=None, derandomize=DERANDOMIZE)
@given(st.one_of(joint_states(), progresses(), statuses(), selections(), acks(), transforms()))
def test_a_message_survives_the_wire_exactly(msg):
    back = type(msg).from_wire(msg.to_wire())
    assert back == msg
    assert json.loads(back.to_wire()) == json.loads(msg.to_wire())


@settings(max_examples=60, deadline=None, derandomize=DERANDOMIZE)
@given(joint_states(), st.sampled_from(["stamp_ns", "name", "position", "velocity", "effort"]))
def test_a_message_missing_a_required_field_is_refused_naming_it(msg, missing):
    doc = msg.to_doc()
    del doc[missing]
    with pytest.raises(PlanError) as exc:
        JointState.from_wire(json.dumps(doc))
    assert exc.value.code is ErrorCode.INVALID_REQUEST
    with pytest.raises(PlanError):
        JointState.from_wire(json.dumps(doc), check=False)


@pytest.mark.parametrize("payload, field", [
    (b"\xff\xfe", "(payload)"), (b"[1, 2]", "(root)"), (b'{"task_id": NaN}', "(payload)"),
    (b'{"task_id": "t", "candidate": -1}', "candidate"), (b'{"task_id": "t", "policy": "cheapest"}', "policy"),
    (b"[" * 100_000, "(payload)"), (b" " * (2 << 20), "(payload)"),
])
def test_hostile_payloads_are_invalid_requests_naming_the_field(payload, field):
    with pytest.raises(PlanError) as exc:
        Selection.from_wire(payload)
    assert exc.value.code is ErrorCode.INVALID_REQUEST and exc.value.details["field"] == field


def test_an_emitter_bug_is_internal_not_a_malformed_message():
    bad = RobotStatus(1, RobotState.DONE, None, 1.5, None)        # progress beyond 1
    with pytest.raises(PlanError) as exc:
        bad.to_wire()
    assert exc.value.code is ErrorCode.INTERNAL


def test_error_reply_carries_the_plan_error():
    exc = PlanError(ErrorCode.UNREACHABLE, "far", {"field": "waypoints", "coverage": np.float64(0.5)}, "t1")
    back = ErrorReply.from_wire(ErrorReply.of(exc).to_wire()).error()
    assert (back.code, back.message, back.details, back.task_id) == (exc.code, "far", {"field": "waypoints",
                                                                                       "coverage": 0.5}, "t1")


def test_every_contract_key_names_its_message():
    k = CellKeys("c7")
    cases = {k.request("t"): "plan_request", k.result("t"): "plan_result", k.selection("t"): "selection_ack",
             k.progress("t"): "plan_progress", k.pareto("t"): "pareto_front", k.trajectory: "joint_trajectory",
             k.joint_states: "joint_state", k.robot_status: "robot_status", k.profile: "laser_profile",
             k.cloud("t"): "point_cloud", k.tf: "frame_transform"}
    for key, schema in cases.items():
        assert key.startswith("scancell/c7/")
        assert schema == for_key(k.relative(key)).SCHEMA, key
    assert for_key("planner/plan") is None and for_key("robot/trajectory/extra") is None
    assert k.alive(Component.ROBOT) == "scancell/c7/alive/robot"
    with pytest.raises(ValueError):
        k.alive("intruder")


def test_plan_result_round_trips_with_its_front(cell):
    from tests.helpers import small_joint_result

    res = small_joint_result(cell)
    back = PlanResult.from_wire(res.to_wire())
    assert json.loads(back.to_wire()) == json.loads(res.to_wire())
    assert back.limits.name == res.limits.name and np.array_equal(back.via_points, res.via_points)
    assert back.transitions == res.transitions and back.verification == res.verification
    front = ParetoFront.from_wire(ParetoFront.of(back, "operator").to_wire())
    assert [c.time_s for c in front.candidates] == [c.time_s for c in res.candidates]


def test_every_schema_has_exactly_its_class_s_fields():
    """One message, one shape: the fields of each typed message are the properties of its schema
    (a field added to one and not the other fails here, not on the wire)."""
    import dataclasses

    from scancell.cell.config import schema
    from scancell.schemas import messages as m
    from scancell.schemas.results import PlanResult

    classes = [c for c in vars(m).values() if isinstance(c, type) and issubclass(c, m.Message) and c is not m.Message]
    assert len(classes) >= 15
    for cls in [*classes, PlanResult]:
        assert set(schema(cls.SCHEMA)["properties"]) == {f.name for f in dataclasses.fields(cls)}, cls.__name__


def test_every_schema_that_names_error_codes_names_them_all():
    """A code added to ErrorCode is a code every message that carries one may carry (a refusal with a
    code its schema does not list would not be recorded)."""
    from scancell.cell.config import schema
    from scancell.schemas.errors import ErrorCode

    codes = {c.value for c in ErrorCode}
    for name in ("error", "selection_refusal", "plan_progress"):
        prop = schema(name)["properties"]["code"]
        if "enum" in prop:
            assert set(prop["enum"]) == codes, name


def test_a_cloud_s_deviation_is_read_only_from_a_field_that_fits_its_points():
    """A cloud from elsewhere may name a ``deviation`` field that lies outside its points, overlaps
    x, y, z or is not FLOAT32: its points are still read and it has no deviation."""
    import numpy as np

    from scancell.scanner_sim.assembler import foxglove_cloud
    from scancell.schemas.messages import PointCloud

    pts = np.arange(12, dtype=float).reshape(4, 3)
    dev = np.array([1e-4, np.nan, -2e-4, 0.0])
    good = foxglove_cloud(pts, 1, "t", "tr", {}, dev)
    assert np.allclose(good.points_W(), pts) and np.allclose(good.deviation_m(), dev, atol=1e-9, equal_nan=True)
    assert foxglove_cloud(pts, 1, "t", "tr", {}).deviation_m() is None
    for bad in ({"name": "deviation", "offset": 14, "type": 7}, {"name": "deviation", "offset": 8, "type": 7},
                {"name": "deviation", "offset": 16, "type": 7}, {"name": "deviation", "offset": 12, "type": 8},
                {"name": "deviation", "offset": "12", "type": 7}):
        fields = [f for f in good.fields if f["name"] != "deviation"] + [bad]
        msg = PointCloud(good.timestamp, good.frame_id, good.pose, 16, fields, good.data)
        assert msg.deviation_m() is None, bad
        assert np.allclose(msg.points_W(), pts)


def _arrays_of_arrays(doc, path=""):
    if isinstance(doc, dict):
        return [p for k, v in doc.items() for p in _arrays_of_arrays(v, f"{path}.{k}")]
    if isinstance(doc, list):
        if any(isinstance(v, list) for v in doc):
            return [path]
        return [p for v in doc for p in _arrays_of_arrays(v, path + "[]")]
    return []


def test_tables_go_on_the_wire_as_arrays_of_objects_and_older_arrays_still_read(cell):
    """via_points, control points, scan windows, pass paths and bounds are arrays of objects on the
    wire (Foxglove-family loaders take no array of arrays); a recording or peer from before 0.5 that
    sent arrays of arrays still reads, and its signature is checked on what it sent."""
    import dataclasses

    from scancell.schemas.messages import JointTrajectory
    from scancell.schemas.signing import PLANNER_KEY_ID, Role, SigningKey, TrustStore, Verdict
    from scancell.service.planning.plan import trajectory_message
    from tests.helpers import small_joint_result

    res = small_joint_result(cell)
    res = dataclasses.replace(res, bounds_s=[[0.1] * (len(res.via_points) - 1), [9.0] * (len(res.via_points) - 1)])
    doc = json.loads(res.to_wire())
    typed = {k for k in doc if k not in ("scan", "limits", "verification", "settings", "segments")}
    assert _arrays_of_arrays({k: doc[k] for k in typed}) == []
    assert set(doc["via_points"][0]) == {"q"} and set(doc["bounds_s"]) == {"lower", "upper"}
    older = {**doc, "via_points": [r["q"] for r in doc["via_points"]],
             "bounds_s": [doc["bounds_s"]["lower"], doc["bounds_s"]["upper"]]}
    back = PlanResult.from_doc(older)
    assert np.array_equal(back.via_points, res.via_points) and back.bounds_s == res.bounds_s

    msg = trajectory_message(res, res.recommended, "wire-rows-0", cell)
    tdoc = json.loads(msg.to_wire())
    assert _arrays_of_arrays(tdoc) == []
    assert tdoc["control_points"][0] == {"q": list(msg.control_points[0])}
    older = {**tdoc, "control_points": [r["q"] for r in tdoc["control_points"]]}
    if tdoc.get("scan_windows_s"):
        older["scan_windows_s"] = [[w["start_s"], w["end_s"]] for w in tdoc["scan_windows_s"]]
    key = SigningKey.generate(PLANNER_KEY_ID)
    signed = json.dumps(key.sign(older)).encode()
    old_msg, check = JointTrajectory.from_wire_signed(signed, TrustStore(planner=key.public_b64), Role.PLANNER)
    assert check.verdict is Verdict.VALID, check
    assert np.array_equal(np.asarray(old_msg.control_points), np.asarray(msg.control_points))
    assert old_msg.scan_windows_s == msg.scan_windows_s


def test_the_fast_validator_never_passes_what_the_reference_refuses(cell):
    """jsonschema-rs passes a document only when the reference (jsonschema) does too: 3000 seeded hostile
    mutations of real messages (a plan result with its front, a scan task, a via-point task, a
    selection), each against its own schema and every other, agree whenever the fast one says valid."""
    import copy
    from pathlib import Path

    from scancell.schemas import wire
    from tests.service.adapters.test_fuzz import _mutate

    examples = Path(__file__).resolve().parents[2] / "examples"
    from tests.helpers import small_joint_result

    docs = {"scan_task": json.loads((examples / "scan_door_panel.json").read_text()),
            "selection": {"task_id": "t-1", "candidate": 3, "operator": "ada"}}
    docs["scan_task/joints"] = json.loads((examples / "paper_joints.json").read_text())
    res = small_joint_result(cell)
    docs["plan_result"] = json.loads(res.to_wire())
    docs["pareto_front"] = json.loads(ParetoFront.of(res, "operator").to_wire())
    rng = np.random.default_rng(31)
    schema_dir = Path(__file__).resolve().parents[2] / "schemas"
    names = sorted(p.name.removesuffix(".schema.json") for p in schema_dir.glob("*.schema.json"))
    agreed_invalid = passed = 0
    for i in range(3000):
        kind = list(docs)[i % len(docs)]
        doc = _mutate(rng, copy.deepcopy(docs[kind]))
        if not isinstance(doc, dict):
            continue
        name = kind.split("/")[0] if rng.random() < 0.8 else names[int(rng.integers(len(names)))]
        reference = wire._validator(name).is_valid(doc)
        fast = wire._fast_valid(doc, name)
        assert not (fast and not reference), (name, doc)
        passed += fast
        agreed_invalid += (not fast) and (not reference)
    assert passed > 300 and agreed_invalid > 300, (passed, agreed_invalid)
