import numpy as np
import pytest

from scancell.cell import transforms as tf
from scancell.cell.kinematics import IKStatus, dh_fk, fk, fk_batch, ik, ik_many


def random_q(cell, rng, n):
    lo, hi = cell.robot.position_rad[:, 0], cell.robot.position_rad[:, 1]
    return rng.uniform(lo, hi, (n, 6))


def test_fk_matches_paper_dh_table(cell, ws, rng):
    """Our URDF flange vs the paper's Table 1 DH (with the facts file's controller map): 1 mm, 0.01 deg."""
    Q = random_q(cell, rng, 1000)
    X_paper = dh_fk(cell.robot.dh_paper, Q)
    worst_p = worst_r = 0.0
    for q, Xp in zip(Q, X_paper):
        X_WF, _ = fk(cell, ws, q)
        dp, dr = tf.pose_error(X_WF, cell.X_WB @ Xp)
        worst_p, worst_r = max(worst_p, dp), max(worst_r, dr)
    assert worst_p < 1e-3
    assert np.degrees(worst_r) < 0.01
    # The only difference is d1 (0.0955 paper vs 0.096 vendor): exactly 0.5 mm.
    assert worst_p == pytest.approx(5e-4, abs=1e-9)


def test_fk_batch_equals_pinocchio(cell, ws, rng):
    Q = random_q(cell, rng, 200)
    X_WF_b, X_WT_b = fk_batch(cell, Q)
    for q, XF, XT in zip(Q, X_WF_b, X_WT_b):
        X_WF, X_WT = fk(cell, ws, q)
        assert max(tf.pose_error(X_WF, XF)) < 1e-12
        assert max(tf.pose_error(X_WT, XT)) < 1e-12


def test_paper_via_points_look_down_at_the_table(cell, ws):
    from tests.conftest import PAPER_VIA_POINTS

    for q in PAPER_VIA_POINTS:
        X_WF, X_WT = fk(cell, ws, q)
        assert 0.39 < X_WF[2, 3] < 0.88
        assert X_WF[2, 2] < -0.79          # flange z points down
        assert X_WT[2, 3] < X_WF[2, 3]     # the tcp is below the flange


@pytest.mark.parametrize("frame", ["flange", "tcp"])
def test_ik_round_trip(cell, ws, rng, frame):
    """Every branch reproduces the pose to 1e-9; each configuration is among its own pose's branches."""
    Q = random_q(cell, rng, 500)
    Q[:, 2] = rng.uniform(-2.7, 2.7, len(Q))
    for q in Q:
        X_WF, X_WT = fk(cell, ws, q)
        target = X_WF if frame == "flange" else X_WT
        res = ik(cell, target, frame, q_near=q)
        assert res.status is IKStatus.OK, res.reason
        assert 1 <= len(res.solutions) <= 8
        for s in res.solutions:
            Xf, Xt = fk(cell, ws, s)
            dp, dr = tf.pose_error(Xf if frame == "flange" else Xt, target)
            assert dp < 1e-9 and dr < 1e-9
            assert np.all(s >= cell.robot.position_rad[:, 0] - 1e-12)
            assert np.all(s <= cell.robot.position_rad[:, 1] + 1e-12)
        assert np.min(np.abs(res.solutions - q).max(axis=1)) < 1e-8


def test_ik_sorted_nearest_first_and_distinct_branches(cell, ws, rng):
    counts = []
    for q in random_q(cell, rng, 100):
        X_WF, _ = fk(cell, ws, q)
        for near in (q, np.zeros(6), np.array(cell.robot.home_q)):
            res = ik(cell, X_WF, "flange", q_near=near)
            d = np.linalg.norm(res.solutions - near, axis=1)
            assert np.all(np.diff(d) >= -1e-12)
            assert len(set(res.branches)) == len(res.branches)
        counts.append(len(res.solutions))
    assert max(counts) == 8 and np.mean(counts) > 5


def test_ik_unreachable_has_reason(cell):
    far = tf.make(np.eye(3), [2.0, 0.0, 0.5])
    res = ik(cell, far, "flange")
    assert res.status is IKStatus.UNREACHABLE and not res.ok
    assert "reach" in res.reason and res.solutions.shape == (0, 6)
    # a wrist centre on the base axis cannot be reached (shoulder offset)
    on_axis = tf.make(np.diag([1.0, -1.0, -1.0]), [0.0, 0.0, 0.5 - 0.089])
    res = ik(cell, on_axis, "flange")
    assert res.status is IKStatus.UNREACHABLE and "shoulder offset" in res.reason


def test_ik_respects_narrow_ranges(cell, ws):
    q = np.array([0.3, -1.2, 1.1, -1.4, 1.5, 0.2])
    X_WF, _ = fk(cell, ws, q)
    narrow = np.stack([q - 0.1, q + 0.1], 1)
    res = ik(cell, X_WF, "flange", q_near=np.zeros(6), position_rad=narrow)
    assert len(res.solutions) == 1 and np.allclose(res.solutions[0], q, atol=1e-9)
    empty = np.stack([q + 0.5, q + 0.6], 1)
    res = ik(cell, X_WF, "flange", position_rad=empty)
    assert res.status is IKStatus.UNREACHABLE and "joint ranges" in res.reason


def test_ik_wrist_singularity(cell, ws):
    q = np.array([0.2, -1.0, 1.2, -0.5, 0.0, 0.7])  # q5 = 0: axes 4 and 6 aligned
    X_WF, _ = fk(cell, ws, q)
    res = ik(cell, X_WF, "flange", q_near=q)
    assert res.ok
    for s in res.solutions:
        assert max(tf.pose_error(fk(cell, ws, s)[0], X_WF)) < 1e-9


def test_the_link_frames_compose_to_the_tcp_and_each_has_one_parent(cell, ws, rng):
    from scancell.cell.kinematics import link_transforms

    for q in rng.uniform(-np.pi, np.pi, (20, 6)):
        chain = link_transforms(cell, q)
        children = [c for _, c, _ in chain]
        assert len(set(children)) == len(children) and chain[0][0] == "world"
        frames = {"world": np.eye(4)}
        for parent, child, X_pc in chain:
            frames[child] = frames[parent] @ X_pc
        X_WF, X_WT = fk(cell, ws, q)
        assert np.allclose(frames["flange"], X_WF, atol=1e-12) and np.allclose(frames["tcp"], X_WT, atol=1e-12)


@pytest.mark.parametrize("frame", ["flange", "tcp"])
def test_ik_many_answers_every_pose_as_ik_does(cell, rng, frame):
    """Seeded random poses (reachable, out of reach, at the wrist singularity) against narrow and full
    ranges: the batch gives the same status, reason, branches and solutions as one ik() per pose."""
    Q = random_q(cell, rng, 400)
    Q[:20, 4] = 0.0                                          # wrist singular
    X_WF, X_WT = fk_batch(cell, Q)
    X = (X_WF if frame == "flange" else X_WT).copy()
    X[380:, 0, 3] += 2.0                                     # out of reach
    near = Q[7] + 0.3
    for ranges in (cell.robot.position_rad, np.stack([Q[7] - 1.0, Q[7] + 1.0], 1)):
        batch = ik_many(cell, X, frame, q_near=near, position_rad=ranges)
        assert len(batch) == len(X)
        for x, b in zip(X, batch):
            a = ik(cell, x, frame, q_near=near, position_rad=ranges)
            assert (a.status, a.reason, a.branches) == (b.status, b.reason, b.branches)
            assert np.allclose(a.solutions, b.solutions, atol=1e-9, rtol=0)
    assert sum(r.ok for r in batch) < len(X) - 20 and any(r.ok for r in batch)
    with pytest.raises(ValueError, match="frame"):
        ik_many(cell, X[:1], "elbow")
