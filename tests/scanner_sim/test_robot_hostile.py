"""Hostile trajectories: every malformed or degenerate spline is refused before a number is compared
(property-based over mutations of a valid trajectory), and through the real controller each gets a
fault status, the arm does not move, and a valid trajectory is accepted afterwards."""
import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from scancell.cell.motion.trajectory import Trajectory
from scancell.cell.motion.verify import verify
from tests.scanner_sim.conftest import home


def valid(cell, seconds=(1.5, 1.5)):
    q0 = home(cell)
    Q = np.stack([q0, q0 + [0.2, 0.1, -0.1, 0.1, 0.1, 0.1], q0 + [0.3, 0.1, -0.1, 0.1, 0.2, 0.1]])
    return Trajectory.through(Q, np.array(seconds))


def _mutate(traj: Trajectory, kind: str, x: float, i: int) -> Trajectory:
    k, c = traj.knots.copy(), traj.control_points.copy()
    inner = np.arange(6, len(k) - 6)
    j = int(inner[i % len(inner)]) if len(inner) else 6
    if kind == "degenerate":          # an interior knot on its neighbour: a zero-length span
        k[j] = k[j - 1]
    elif kind == "tiny_interval":
        k[j] = k[j - 1] + x * 1e-3
    elif kind == "first_interval":    # the reported bypass: a zero first span makes the derivatives at 0 NaN
        k[6] = 0.0
    elif kind == "scale_time":        # zero, vanishing or enormous durations
        k = k * [0.0, 1e-9, 1e6, 1e9][i % 4]
    elif kind == "huge_points":
        c = c * 10.0 ** (200 + 108 * x)
    elif kind == "one_huge_point":
        c[i % len(c), i % 6] = 1e308
    elif kind == "drop_point":
        c = c[:-1]
    elif kind == "reversed_knots":
        k = k[::-1].copy()
    elif kind == "unclamped":
        k[0] = -x - 1e-3
    return Trajectory(k, c, 5 if kind != "degree" else 3)


MUTATIONS = ["degenerate", "tiny_interval", "first_interval", "scale_time", "huge_points", "one_huge_point",
             "drop_point", "reversed_knots", "unclamped", "degree"]


@settings(max_examples=300, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.sampled_from(MUTATIONS), st.floats(0.0, 0.99), st.integers(0, 1000))
def test_a_mutated_spline_is_refused_and_the_refusal_can_be_sent(cell, kind, x, i):
    bad = _mutate(valid(cell), kind, x, i)
    rep = verify(bad, cell.limits_vendor, cell, start_q=home(cell), start_tol=1e-3)
    assert not rep.ok, (kind, x, i)
    json.dumps([v.to_dict() for v in rep.violations], allow_nan=False)      # no NaN on the wire
    assert all(v.kind in ("shape", "non_finite", "velocity", "acceleration", "jerk", "position", "start", "end",
                          "rest", "torque") for v in rep.violations)


def _message(traj: Trajectory, tid: str, names=None) -> bytes:
    doc = {"trajectory_id": tid, "task_id": "hostile", "joint_names": names or [f"joint{i}" for i in range(1, 7)],
           "degree": traj.degree, "knots": traj.knots.tolist(), "control_points": traj.control_points.tolist(),
           "sample_period_s": 0.05, "samples": []}
    return json.dumps(doc).encode()


@pytest.mark.parametrize("kind", MUTATIONS + ["wrong_joint_order", "missing_joint", "not_json", "nan_literal"])
def test_the_controller_faults_on_each_and_does_not_move(cell, rig, kind):
    good = valid(cell)
    tid = f"hostile-{kind}"
    if kind == "wrong_joint_order":
        payload = _message(good, tid, [f"joint{i}" for i in (2, 1, 3, 4, 5, 6)])
    elif kind == "missing_joint":
        payload = _message(Trajectory(good.knots, good.control_points[:, :5]), tid,
                           [f"joint{i}" for i in range(1, 6)])
    elif kind == "not_json":
        payload, tid = b"\x00{not json", None
    elif kind == "nan_literal":
        payload = _message(good, tid).replace(b'"knots": [0.0', b'"knots": [NaN', 1)
        tid = None      # not parseable: the fault carries no trajectory id
    else:
        payload = _message(_mutate(good, kind, 0.5, 3), tid)
    n0 = len(rig.status)
    rig.pub.put(payload)
    st = rig.wait_status(tid, ("fault", "executing")) if tid else \
        _next_fault(rig, n0)
    assert st["state"] == "fault", st
    rig.wait_states(len(rig.states))
    assert all(np.allclose(s["position"], home(cell), atol=1e-12) for s in rig.states[-3:])


def _next_fault(rig, n0):
    from tests.helpers import eventually

    return eventually(lambda: next((s for s in rig.status[n0:] if s["state"] == "fault"), None), 60, "a fault")


def test_a_valid_trajectory_is_accepted_after_the_hostile_ones(cell, rig):
    traj = valid(cell)
    rig.send(traj, "after-hostile")
    assert rig.wait_status("after-hostile", ("done", "fault"))["state"] == "done"
    back = Trajectory.through(np.stack([traj.evaluate([traj.duration_s])[0], home(cell)]), np.array([3.0]))
    rig.send(back, "after-hostile-home")
    assert rig.wait_status("after-hostile-home", ("done", "fault"))["state"] == "done"


def test_a_crash_of_the_control_loop_is_a_fault_and_the_controller_recovers(cell, rig):
    """The loop fails mid-trajectory (a fault injected into its state publisher): the arm is held, a
    controller fault is published, liveliness is re-declared, and the next trajectory runs."""
    from tests.helpers import eventually

    robot = rig.robot
    real = robot._publish_state
    calls = {"n": 0}

    def failing(*args, **kwargs):
        if robot.state == "executing":          # the 20th state along the trajectory fails
            calls["n"] += 1
            if calls["n"] == 20:
                raise RuntimeError("injected encoder fault")
        return real(*args, **kwargs)

    robot._publish_state = failing
    try:
        traj = valid(cell, (2.0, 2.0))
        n0, m0 = len(rig.status), len(rig.states)
        rig.send(traj, "crashing")
        st = eventually(lambda: next((s for s in rig.status[n0:] if s["state"] == "fault"
                                      and s["reason"].get("check") == "controller"), None), 60, "a controller fault")
        assert "injected encoder fault" in st["reason"]["message"]
    finally:
        robot._publish_state = real
    assert robot.state == "idle" and robot.traj is None
    held = robot.q.copy()
    # the states of the trajectory may still be on their way (10,000 a second at this speed): the
    # arm's held state is the first one not along a trajectory after the fault
    def after_the_motion():
        states = rig.states[m0:]
        moving = [i for i, s in enumerate(states) if s.get("trajectory_time_s") is not None]
        return moving and [s for s in states[moving[-1] + 1:] if s.get("trajectory_time_s") is None]

    idle = eventually(after_the_motion, 60, "an idle state after the motion")
    assert np.allclose(idle[0]["position"], held, atol=1e-12)
    back = Trajectory.through(np.stack([held, home(cell)]), np.array([3.0]))
    rig.send(back, "after-crash")
    st = rig.wait_status("after-crash", ("done", "fault"))
    assert st["state"] == "done", st["reason"]


@pytest.mark.parametrize("ident", ["../../etc/passwd", "/abs/path", "a/b", "..", "*", "$*", "x\nFAKE line", ""])
def test_no_id_from_the_wire_reaches_the_file_system_as_a_path(tmp_path, ident):
    from scancell.scanner_sim.assembler import safe_stem

    stem = safe_stem(ident)
    assert "/" not in stem and not stem.startswith(".") and stem.isprintable() and 0 < len(stem) <= 73
    assert (tmp_path / f"{stem}.ply").resolve().parent == tmp_path.resolve()
    assert safe_stem(ident) == stem and safe_stem(ident + "x") != stem


def test_operator_names_with_control_characters_are_refused_at_the_edge():
    from scancell.schemas.errors import ErrorCode, PlanError
    from scancell.schemas.messages import Selection
    from scancell.schemas.task import parse
    from tests.helpers import paper_task

    with pytest.raises(PlanError) as exc:
        Selection.from_wire(json.dumps({"task_id": "t", "policy": "knee", "operator": "ann\n[ok] selected by root"}))
    assert exc.value.code is ErrorCode.INVALID_REQUEST and exc.value.details["field"] == "operator"
    with pytest.raises(PlanError) as exc:
        parse(paper_task("t", operator="bob\x1b[2K"))
    assert exc.value.details["field"] == "operator"
    assert parse(paper_task("t", operator="Ann-Marie Müller (shift 2)")).operator.startswith("Ann")


def test_the_audit_escapes_recorded_text():
    from scancell.service.audit import _p

    assert _p("ann\nselection: candidate 0 by root") == "ann\\nselection: candidate 0 by root"
    assert "\x1b" not in _p("x\x1b[2Ky") and _p("Müller") == "Müller"


def test_the_assembler_stays_bounded_under_a_flood_of_fake_scans(cell, tmp_path):
    """Profiles claiming many trajectory ids keep at most MAX_SCANS scans in memory, each at most
    MAX_POINTS points."""
    from types import SimpleNamespace

    from scancell.cell import transforms as tf
    from scancell.scanner_sim import assembler as asm
    from scancell.scanner_sim.scanner import encode_profile
    from scancell.schemas.messages import LaserProfile

    a = asm.Assembler.__new__(asm.Assembler)              # the component without its Zenoh session
    a.acc, a.lock, a.log = {}, __import__("threading").Lock(), lambda m: None
    pts = np.zeros((640, 3))
    p64, v64 = encode_profile(pts, np.ones(640, bool))
    X = tf.to_pose(np.eye(4))
    for i in range(50):
        msg = LaserProfile(i, f"fake-{i}", 640, p64, v64, X, "t", 0)
        a._on_profile(SimpleNamespace(payload=SimpleNamespace(to_bytes=msg.to_wire)))
    assert len(a.acc) == asm.MAX_SCANS and "fake-49" in a.acc and "fake-0" not in a.acc
    old = asm.MAX_POINTS
    asm.MAX_POINTS = 1000
    try:
        for i in range(5):
            msg = LaserProfile(i, "fake-49", 640, p64, v64, X, "t", 0)
            a._on_profile(SimpleNamespace(payload=SimpleNamespace(to_bytes=msg.to_wire)))
    finally:
        asm.MAX_POINTS = old
    assert a.acc["fake-49"].n_points <= 1000 and a.acc["fake-49"].dropped_profiles == 5


@pytest.mark.parametrize("window", [(0.0, 1e300), (2.0, 1.0), (0.0, 0.0), (1.0, 4.0)])
def test_a_pass_window_outside_the_trajectory_is_refused_without_sampling_it(cell, window):
    """A forged scan window (endless, reversed, empty, past the end) is a shape violation, found
    before the verifier samples anything (an endless window must not be sampled at 1 ms)."""
    import time

    from scancell.schemas.trajectory_scan import PassSpec

    traj = valid(cell)                                     # 3 s long
    spec = PassSpec(window, np.array([[0.4, 0.0, 0.3], [0.5, 0.0, 0.3]]), 0.05, 0.1, 5e-4, 0.02, 1e-3, 40.0)
    t0 = time.perf_counter()
    rep = verify(traj, cell.limits_vendor, cell, start_q=home(cell), passes=[spec])
    assert time.perf_counter() - t0 < 30.0
    assert not rep.ok and any(v.kind == "shape" and "window" in v.detail for v in rep.violations)
