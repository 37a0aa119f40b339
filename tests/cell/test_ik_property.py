"""The two IK implementations cannot drift: the numpy reference (``ik``, ``ik_many(compiled=False)``)
and the compiled solver (``ik_many``) answer 10^5 seeded random poses alike.

Poses: reachable ones from random configurations, each singularity (wrist q5 = 0 and within 1e-6 of
it, elbow stretched q3 = 0 and near it, the wrist centre on the shoulder-offset cylinder), just and
far out of reach, against full and narrow joint ranges. Status, reason and branch set must be equal,
and every returned solution must reproduce its pose. Solutions must be equal to 1e-9 rad except
where the pose itself fixes an angle less precisely than that: q4 and q6 within 1e-6 of the wrist
singularity (determined only to ~1e-16 / |sin q5|; their sum stays exact) and q2..q4 at a stretched
elbow (to ~sqrt(1e-16) / ...); there the tolerance is that conditioning, stated below.
"""
import numpy as np

from scancell.cell import transforms as tf
from scancell.cell.kinematics import IKStatus, dh_fk, fk_batch, ik, ik_many

N_POSES = 100_000
CHUNK = 5_000


def _poses(cell, rng, kind: str, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(X_WF (n, 4, 4), the configurations they came from (n, 6)) for one family of poses."""
    lo, hi = cell.robot.position_rad[:, 0], cell.robot.position_rad[:, 1]
    Q = rng.uniform(lo, hi, (n, 6))
    if kind == "wrist_singular":
        Q[:, 4] = 0.0
    elif kind == "near_wrist":
        Q[:, 4] = rng.choice([-1.0, 1.0], n) * 10.0 ** rng.uniform(-15, -6, n)
    elif kind == "elbow_stretched":
        Q[:, 2] = 0.0
    elif kind == "near_elbow":
        Q[:, 2] = rng.choice([-1.0, 1.0], n) * 10.0 ** rng.uniform(-15, -6, n)
    X_WF, _ = fk_batch(cell, Q)
    X_WF = X_WF.copy()
    if kind == "shoulder":
        # move the wrist centre onto the cylinder |p5_xy| = |d4| (to rounding, and just inside/outside)
        X_BF = tf.inverse(cell.X_WB) @ X_WF
        d4, d6 = cell.robot.dh_ik.rows[3, 2], cell.robot.dh_ik.rows[5, 2]
        p5 = X_BF[:, :3, 3] - d6 * X_BF[:, :3, 2]
        r = np.hypot(p5[:, 0], p5[:, 1])
        target = abs(d4) * (1.0 + rng.choice([0.0, 1e-13, -1e-13, 1e-9, -1e-9, 1e-6, -1e-6], n))
        p5[:, :2] *= (target / r)[:, None]
        X_BF[:, :3, 3] = p5 + d6 * X_BF[:, :3, 2]
        X_WF = cell.X_WB @ X_BF
    elif kind == "just_out":
        # a stretched arm pushed outwards along the shoulder-to-wrist direction by 1 nm .. 1 mm
        Q[:, 2] = 0.0
        X_WF, _ = fk_batch(cell, Q)
        X_WF = X_WF.copy()
        shoulder = (cell.X_WB @ dh_fk_prefix(cell, Q))[:, :3, 3]
        out = X_WF[:, :3, 3] - shoulder
        out /= np.linalg.norm(out, axis=1, keepdims=True)
        X_WF[:, :3, 3] += out * 10.0 ** rng.uniform(-9, -3, n)[:, None]
    elif kind == "far_out":
        X_WF[:, :3, 3] += rng.normal(size=(n, 3)) * 2.0
    return X_WF, Q


def dh_fk_prefix(cell, Q: np.ndarray) -> np.ndarray:
    """DH frame 1 (the shoulder) for configurations Q: the first link of the IK's table."""
    t = cell.robot.dh_ik
    theta1 = t.offset[0] + t.sign[0] * Q[:, 0]
    alpha, a, d = t.rows[0]
    X = np.broadcast_to(np.eye(4), (len(Q), 4, 4)).copy()
    X[:, 0, 0], X[:, 0, 1], X[:, 0, 2] = np.cos(theta1), -np.sin(theta1) * np.cos(alpha), np.sin(theta1) * np.sin(alpha)
    X[:, 1, 0], X[:, 1, 1], X[:, 1, 2] = np.sin(theta1), np.cos(theta1) * np.cos(alpha), -np.cos(theta1) * np.sin(alpha)
    X[:, 2, 1], X[:, 2, 2], X[:, 2, 3] = np.sin(alpha), np.cos(alpha), d
    return X


KINDS = {"reachable": 0.35, "wrist_singular": 0.1, "near_wrist": 0.1, "elbow_stretched": 0.1, "near_elbow": 0.1,
         "shoulder": 0.1, "just_out": 0.1, "far_out": 0.05}


def _tolerance(sol: np.ndarray) -> np.ndarray:
    """Per joint, how precisely the pose fixes each angle of a solution (rad): 1e-9 in general;
    q4, q6 near the wrist singularity, q2..q4 near a stretched elbow, by their conditioning. Near the
    wrist singularity q2 and q3 follow q6's error too (the wrist's position is found through q6 and
    the d5 offset), by up to q6's bound over sin q3 (the elbow resolves a wrist moved by d5 times
    q6's error with gain 1/sin q3): on an AMD EPYC q5 = 1.9e-8 gave 2.9e-9 in q2, and q5 = 2 pi -
    7e-9 with q3 = 1.9e-4 gave 2.4e-5, each with the pose reproduced to 1e-9 (checked on its own)."""
    atol = np.full(sol.shape, 1e-9)
    s5 = np.abs(np.sin(sol[:, 4]))
    s3 = np.abs(np.sin(sol[:, 2]))
    with np.errstate(divide="ignore"):
        wrist = np.minimum(np.pi, 1e-13 / s5)
        elbow = np.minimum(1e-7, 1e-14 / s3)
    atol[:, [3, 5]] = np.maximum(atol[:, [3, 5]], wrist[:, None])
    with np.errstate(divide="ignore"):
        both = np.minimum(np.pi, wrist / s3)                  # ... amplified by the elbow's own conditioning
    atol[:, 1:4] = np.maximum(atol[:, 1:4], both[:, None])
    atol[:, 1:4] = np.maximum(atol[:, 1:4], elbow[:, None])
    return atol


def test_the_reference_and_the_compiled_ik_agree_on_1e5_random_poses(cell):
    rng = np.random.default_rng(20261221)
    lo, hi = cell.robot.position_rad[:, 0], cell.robot.position_rad[:, 1]
    pose_tol = cell.robot.ik_rules.pose_tol
    seen = dict.fromkeys(KINDS, 0)
    n_ok = n_unreachable = n_solutions = 0
    for kind, share in KINDS.items():
        n_kind = int(round(N_POSES * share))
        for start in range(0, n_kind, CHUNK):
            n = min(CHUNK, n_kind - start)
            X, Q = _poses(cell, rng, kind, n)
            frame = "flange" if rng.random() < 0.5 else "tcp"
            X_in = X if frame == "flange" else X @ cell.X_FT
            near = rng.uniform(lo, hi)
            if rng.random() < 0.4:   # a narrow window around one of the configurations
                w = 10.0 ** rng.uniform(-3, 0)
                ranges = np.stack([Q[0] - w, Q[0] + w], 1)
            else:
                ranges = cell.robot.position_rad
            a = ik_many(cell, X_in, frame, q_near=near, position_rad=ranges, compiled=False)
            b = ik_many(cell, X_in, frame, q_near=near, position_rad=ranges)
            for ra, rb in zip(a, b):
                assert (ra.status, ra.reason, ra.branches) == (rb.status, rb.reason, rb.branches), kind
                assert ra.ok or (ra.reason and ra.solutions.shape == (0, 6) == rb.solutions.shape)
            ok = [k for k, r in enumerate(a) if r.ok]
            seen[kind] += n
            n_ok += len(ok)
            n_unreachable += n - len(ok)
            if not ok:
                continue
            pose = np.concatenate([np.full(len(a[k].solutions), k) for k in ok])
            S_a = np.concatenate([a[k].solutions for k in ok])
            S_b = np.concatenate([b[k].solutions for k in ok])
            n_solutions += len(S_a)
            assert np.all(np.abs(S_a - S_b) <= _tolerance(S_a)), kind
            for S in (S_a, S_b):
                dp, dr = tf.pose_errors(cell.X_WB @ dh_fk(cell.robot.dh_ik, S), X[pose])
                assert np.max(np.maximum(dp, dr)) <= pose_tol, kind
                assert np.all(ranges[:, 0] - 1e-12 <= S) and np.all(ranges[:, 1] + 1e-12 >= S)
    assert sum(seen.values()) >= N_POSES
    # every family was exercised on both sides of the answer
    assert n_ok > 0.4 * N_POSES and n_unreachable > 0.1 * N_POSES and n_solutions > 2 * n_ok


def test_ik_is_the_reference_pose_by_pose(cell, rng):
    """``ik`` answers one pose exactly as the reference batch does."""
    lo, hi = cell.robot.position_rad[:, 0], cell.robot.position_rad[:, 1]
    Q = rng.uniform(lo, hi, (50, 6))
    Q[:10, 4] = 0.0
    X, _ = fk_batch(cell, Q)
    batch = ik_many(cell, X, q_near=Q[3], compiled=False)
    for x, b in zip(X, batch):
        a = ik(cell, x, q_near=Q[3])
        assert (a.status, a.reason, a.branches) == (b.status, b.reason, b.branches)
        assert np.array_equal(a.solutions, b.solutions)
    assert sum(r.status is IKStatus.OK for r in batch) >= 40
