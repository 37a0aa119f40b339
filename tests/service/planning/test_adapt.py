"""A stored scan plan adapted to the same part lying elsewhere: the passes follow the part to their
tolerances, the result is verified independently, a move beyond the bound or a pose the arm cannot
follow is said, and through the service a displaced part is answered from its family while a changed
mesh or cell never is."""
import copy
import json

import numpy as np
import pytest

from scancell.cell import transforms as tf
from scancell.schemas.task import parse
from scancell.service.planning.adapt import AdaptStatus, adapt, displacement
from scancell.service.planning.plan import TaskContext, plan
from scancell.service.planning.reuse import family_key, plan_key

STRIP = {"task_id": "strip-0", "waypoints": {"scan": {"region": {"bounds_m": [[0.1, -0.1], [0.2, 0.1]]},
                                                      "coverage": 0.5}},
         "end": "start", "optimizer": {"population": 12, "generations": 6, "seed": 2}}


def _moved(cell, doc: dict, task_id: str, dxyz_m, yaw_deg: float) -> dict:
    """The task with its part moved by dxyz_m in world and turned by yaw_deg about world z."""
    X = np.asarray(cell.X_WP, float)
    R = tf.rpy_matrix(np.radians([0.0, 0.0, yaw_deg]))
    X1 = tf.make(R @ X[:3, :3], X[:3, 3] + np.asarray(dxyz_m, float))
    out = copy.deepcopy(doc)
    out["task_id"] = task_id
    out["workpiece"] = {**(doc.get("workpiece") or {}), "pose": tf.to_pose(X1)}
    return out


@pytest.fixture(scope="module")
def strip_plan(cell):
    return plan(copy.deepcopy(STRIP), cell)


def test_displacement_is_the_part_s_own_move():
    X0 = tf.make(tf.rpy_matrix(np.radians([0, 0, 30])), [0.5, 0.3, 0.0])
    X1 = tf.make(tf.rpy_matrix(np.radians([0, 0, 32])), [0.503, 0.296, 0.0])
    moved, turned, D = displacement(X0, X1)
    assert moved == pytest.approx(0.005) and turned == pytest.approx(2.0)
    np.testing.assert_allclose(D @ X0, X1, atol=1e-12)


def test_a_moved_part_gets_the_stored_plan_moved_with_it_and_verified(cell, strip_plan):
    """4 mm and 1.5 deg: every pass follows the part (its path carried by the displacement, the
    independent verifier at 1 ms holding path, speed, standoff and clearance), the front keeps its
    candidates, and the stored plan itself is left as it was."""
    doc = _moved(cell, STRIP, "strip-moved", [-0.003, 0.0025, 0.0], 1.5)
    ctx = TaskContext.of(parse(doc), cell)
    before = copy.deepcopy(strip_plan.via_points)
    out = adapt(strip_plan, cell.X_WP, ctx)
    assert out.ok, out.detail
    r = out.result
    assert r.task_id == "strip-moved" and r.adapted["from_task"] == "strip-0"
    assert r.adapted["translation_mm"] == pytest.approx(np.hypot(3.0, 2.5)) and r.adapted["rotation_deg"] == pytest.approx(1.5)
    assert r.verification.ok and r.verification.candidate == r.recommended
    assert len(r.candidates) + r.adapted["dropped"] == len(strip_plan.candidates) and len(r.candidates) >= 1
    assert np.array_equal(strip_plan.via_points, before)
    # every pass's planned path is the stored one carried by the part's move
    _, _, D = displacement(cell.X_WP, ctx.cell.X_WP)
    for old, new in zip(strip_plan.scan.passes, r.scan.passes):
        np.testing.assert_allclose(new.path_m, old.path_m @ D[:3, :3].T + D[:3, 3], atol=1e-6)
    # what the verifier measured on the passes of the recommended candidate
    assert all(f.path_deviation_m <= f.length_m and f.samples > 0 for f in r.scan.report)
    assert set(out.timings_ms) == {"adapt_ik", "adapt_certify", "adapt_retime", "adapt_verify"}
    # the wire form is valid and reads back
    from scancell.schemas.results import PlanResult

    back = PlanResult.from_wire(r.to_wire())
    assert back.adapted == r.adapted


def test_a_transition_that_collides_after_the_move_is_planned_again(cell, strip_plan):
    """A 3 cm box put on the tcp's path halfway through a stored transition (what a moved part can put
    in a transition's way) makes that transition's chords fail their certificate: OMPL plans it again,
    the passes keep their windows, and the adapted plan verifies with the box in the cell."""
    from scancell.cell import model as cell_model
    from scancell.cell.kinematics import fk_batch
    from scancell.service.planning.adapt import _runs

    scan = np.asarray(strip_plan.segments.scan, bool)
    best = None
    for a, b, is_pass in _runs(scan):
        if is_pass:
            continue
        _, X = fk_batch(cell, strip_plan.via_points[a:b + 1])
        P = X[:, :3, 3]
        for k in range(1, len(P) - 1):
            gap = min(np.linalg.norm(P[k] - P[0]), np.linalg.norm(P[k] - P[-1]))
            if best is None or gap > best[0]:
                best = (gap, P[k])
    doc = dict(cell.config.raw)
    doc["fixtures"] = list(doc["fixtures"]) + [{"name": "probe", "center": best[1].tolist(), "size": [0.03] * 3}]
    boxed = cell_model.from_document(doc, cell.config.source)
    ctx = TaskContext.of(parse(_moved(cell, STRIP, "strip-boxed", [0.002, 0.0, 0.0], 0.0)), boxed)
    out = adapt(strip_plan, cell.X_WP, ctx)
    assert out.ok, out.detail
    r = out.result
    assert r.adapted["replanned_transitions"] >= 1 and r.verification.ok
    assert len(r.transitions) == len(strip_plan.transitions) + r.adapted["replanned_transitions"]
    assert all(t.label.endswith("(adapted)") for t in r.transitions[len(strip_plan.transitions):])
    for old, new in zip(strip_plan.scan.passes, r.scan.passes):     # each pass's window still spans its segments
        assert new.via_window[1] - new.via_window[0] == old.via_window[1] - old.via_window[0]
        assert np.all(np.asarray(r.segments.scan)[new.via_window[0]:new.via_window[1]])


def test_a_move_beyond_the_bound_a_non_finite_pose_or_a_joints_plan_is_said_not_guessed(cell, strip_plan):
    far = TaskContext.of(parse(_moved(cell, STRIP, "strip-far", [0.011, 0.0, 0.0], 0.0)), cell)
    out = adapt(strip_plan, cell.X_WP, far)
    assert out.status is AdaptStatus.BEYOND_BOUND and out.result is None and "11.00 mm" in out.detail
    turned = TaskContext.of(parse(_moved(cell, STRIP, "strip-turned", [0.0, 0.0, 0.0], 3.5)), cell)
    assert adapt(strip_plan, cell.X_WP, turned).status is AdaptStatus.BEYOND_BOUND
    # a stored pose that is not a finite transform is never taken for a small move
    here = TaskContext.of(parse(_moved(cell, STRIP, "strip-nan", [0.001, 0.0, 0.0], 0.0)), cell)
    broken = np.array(cell.X_WP, float)
    broken[0, 3] = np.nan
    out = adapt(strip_plan, broken, here)
    assert out.status is AdaptStatus.BEYOND_BOUND and out.result is None and "not a finite" in out.detail
    # a joints task has nothing bound to the part
    from tests.helpers import small_joint_result

    joints = small_joint_result(cell)
    ctx = TaskContext.of(parse(_moved(cell, STRIP, "strip-j", [0.001, 0, 0], 0.0)), cell)
    assert adapt(joints, cell.X_WP, ctx).status is AdaptStatus.NOT_A_SCAN


def test_the_family_key_is_the_plan_key_without_the_part_s_pose(cell):
    def keys(doc):
        task = parse(doc)
        ctx = TaskContext.of(task, cell)
        return plan_key(task, ctx.cell, ctx.limits), family_key(task, ctx.cell, ctx.limits)

    k0, f0 = keys(copy.deepcopy(STRIP))
    k1, f1 = keys(_moved(cell, STRIP, "strip-m", [0.002, 0.0, 0.0], 0.0))
    assert k1 != k0 and f1 == f0
    other = copy.deepcopy(STRIP)
    other["waypoints"]["scan"]["coverage"] = 0.6
    assert keys(other)[1] != f0                                  # another task: another family
    scaled = _moved(cell, STRIP, "strip-s", [0.002, 0.0, 0.0], 0.0)
    scaled["workpiece"]["scale"] = 1.001
    assert keys(scaled)[1] != f0                                 # another mesh: another family


@pytest.mark.slow
def test_the_service_adapts_a_displaced_part_and_never_a_changed_one(cell, tmp_path):
    """Through the planner on loopback Zenoh: the part planned, then sent again 5 mm and 2 deg off is
    answered adapted (and a third time at that pose, reused exactly); a 15 mm move is planned afresh,
    or refused when the task requires adaptation; a changed mesh is planned afresh, never adapted; the
    family survives a restart of the service."""
    import zenoh

    from scancell.schemas.transport.client import PlannerClient
    from scancell.schemas.transport.session import wait_alive, zenoh_config
    from scancell.service.adapters.task_store import TaskStore
    from scancell.service.adapters.zenoh_service import PlannerService
    from tests.helpers import free_port

    ep = f"tcp/127.0.0.1:{free_port()}"
    a = zenoh.open(zenoh_config(listen=[ep]))
    client = PlannerClient(zenoh.open(zenoh_config(connect=[ep])), "cell1")
    state = tmp_path / "state.sqlite3"

    def serve():
        service = PlannerService(cell, a, store=TaskStore(state), start_from="task")
        wait_alive(client.session, "cell1", {"planner"}, 60)
        return service

    def stop(service):
        service.close(1.0)
        service.store.close()

    try:
        service = serve()
        try:
            ok, first = client.plan(json.dumps(STRIP).encode(), 180)
            assert ok and "adapted" not in first, first
        finally:
            stop(service)
        service = serve()                        # a restart: the family is in the state file
        try:
            moved = _moved(cell, STRIP, "strip-1", [-0.004, 0.003, 0.0], 2.0)
            ok, adapted = client.plan(json.dumps(moved).encode(), 180)
            assert ok and adapted["adapted"]["from_task"] == "strip-0", adapted
            assert adapted["verification"]["ok"] and service.counts["adapted"] == 1
            ok, again = client.plan(json.dumps({**moved, "task_id": "strip-2"}).encode(), 180)
            assert ok and again["reused_from"] == "strip-1"           # the adapted plan, stored under its own key
            far = _moved(cell, STRIP, "strip-3", [0.015, 0.0, 0.0], 0.0)
            ok, err = client.plan(json.dumps({**far, "adaptation": "require"}).encode(), 180)
            assert not ok and err["code"] == "INVALID_REQUEST" and err["details"]["field"] == "workpiece.pose", err
            ok, fresh = client.plan(json.dumps({**far, "task_id": "strip-4"}).encode(), 180)
            assert ok and "adapted" not in fresh and "reused_from" not in fresh
            other = _moved(cell, STRIP, "strip-5", [-0.004, 0.003, 0.0], 2.0)
            other["workpiece"]["scale"] = 1.001               # another mesh: its own family, planned afresh
            ok, fresh = client.plan(json.dumps(other).encode(), 180)
            assert ok and "adapted" not in fresh and service.counts["adapted"] == 1
            # a stored pose that does not read as a transform (a damaged state file): planned afresh
            service.store._db.execute("UPDATE plans SET pose = ? WHERE task_id = 'strip-0'", (json.dumps([[1.0]]),))
            service.store._db.execute("DELETE FROM plans WHERE task_id != 'strip-0'")
            ok, fresh = client.plan(json.dumps(_moved(cell, STRIP, "strip-7", [-0.002, 0.0, 0.0], 1.0)).encode(), 180)
            assert ok and "adapted" not in fresh and service.counts["adapted"] == 1
            ok, err = client.plan(json.dumps({**other, "task_id": "strip-6", "workpiece": {
                "pose": other["workpiece"]["pose"], "scale": 1.002}, "adaptation": "require"}).encode(), 180)
            assert not ok and err["code"] == "INVALID_REQUEST" and err["details"]["field"] == "adaptation"
        finally:
            stop(service)
    finally:
        client.session.close()
        a.close()
