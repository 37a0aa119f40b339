"""Forward and analytic inverse kinematics of the arm (world, flange and tcp frames).

FK of single configurations uses Pinocchio on the URDF; batched FK and the IK use the standard
DH table ``dh_ik`` of the robot YAML, which is checked at load time to equal the URDF chain.
"""
from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np
import pinocchio as pin
from numba import njit

from scancell.cell import transforms as tf
from scancell.cell.config import DHTable, IKRules

_TWO_PI = 2.0 * np.pi


def dh_fk(table: DHTable, q: np.ndarray) -> np.ndarray:
    """(..., 4, 4) pose of DH frame 6 in DH frame 0 for controller angles q (..., 6)."""
    q = np.asarray(q, dtype=float)
    theta = table.offset + table.sign * q
    X = np.broadcast_to(np.eye(4), q.shape[:-1] + (4, 4)).copy()
    for i in range(6):
        alpha, a, d = table.rows[i]
        ct, st = np.cos(theta[..., i]), np.sin(theta[..., i])
        ca, sa = np.cos(alpha), np.sin(alpha)
        A = np.zeros(q.shape[:-1] + (4, 4))
        A[..., 0, 0] = ct
        A[..., 0, 1] = -st * ca
        A[..., 0, 2] = st * sa
        A[..., 0, 3] = a * ct
        A[..., 1, 0] = st
        A[..., 1, 1] = ct * ca
        A[..., 1, 2] = -ct * sa
        A[..., 1, 3] = a * st
        A[..., 2, 1] = sa
        A[..., 2, 2] = ca
        A[..., 2, 3] = d
        A[..., 3, 3] = 1.0
        X = X @ A
    return X


def fk(model, ws, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(X_WF, X_WT): flange and tcp in world, each (4, 4), from Pinocchio."""
    q = np.asarray(q, dtype=float)
    pin.framesForwardKinematics(model.pin_model, ws.data, q)
    X_BF = ws.data.oMf[model.flange_frame].homogeneous
    X_BT = ws.data.oMf[model.tcp_frame].homogeneous
    return model.X_WB @ X_BF, model.X_WB @ X_BT


def frame_origins_W(model, q: np.ndarray) -> np.ndarray:
    """(K, 3) origins in world of the frames of ``link_transforms`` (base to tcp, in chain order): the arm
    drawn as a polyline, for screens without the meshes."""
    X = np.eye(4)
    out = []
    for _, _, X_pc in link_transforms(model, q):
        X = X @ X_pc
        out.append(X[:3, 3].copy())
    return np.array(out)


def link_transforms(model, q: np.ndarray) -> list[tuple[str, str, np.ndarray]]:
    """(parent, child, X_parent_child (4, 4)) of every URDF joint at ``q``, from ``world`` to ``tcp``:
    the frame tree a viewer needs to move the URDF, each frame with one parent."""
    robot, sc = model.robot, model.config.scanner
    out = [("world", robot.base_link, np.asarray(model.X_WB, float))]
    for j, qj in zip(robot.joints, np.asarray(q, float)):
        c, s_ = np.cos(qj), np.sin(qj)
        Rz = np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])
        out.append((j.parent, j.child, tf.make(tf.rpy_matrix(j.rpy) @ Rz, j.xyz)))
    out.append((robot.flange_link, "flange", np.eye(4)))
    out.append(("flange", "scanner", np.asarray(sc.X_FS, float)))
    out.append(("scanner", "tcp", tf.inverse(sc.X_FS) @ sc.X_FT))
    return out


def fk_batch(model, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(X_WF, X_WT) for a batch of configurations Q (N, 6): two (N, 4, 4) arrays."""
    X_WF = model.X_WB @ dh_fk(model.robot.dh_ik, Q)
    return X_WF, X_WF @ model.X_FT


def check_ik_table(model, n: int = 64, tol: float = 1e-9) -> None:
    """Raise if the IK's DH table does not reproduce the URDF flange (the IK would be wrong)."""
    from scancell.cell.errors import CellConfigError

    data = model.pin_model.createData()
    rng = np.random.default_rng(0)
    Q = rng.uniform(-np.pi, np.pi, (n, 6))
    X_dh = dh_fk(model.robot.dh_ik, Q)
    worst = 0.0
    for q, X in zip(Q, X_dh):
        pin.framesForwardKinematics(model.pin_model, data, q)
        dp, dr = tf.pose_error(data.oMf[model.flange_frame].homogeneous, X)
        worst = max(worst, dp, dr)
    if worst > tol:
        raise CellConfigError("dh_ik", f"DH table differs from the joint chain by {worst:.3g} (m or rad)",
                              model.robot.source)


class IKStatus(str, Enum):
    OK = "OK"
    UNREACHABLE = "UNREACHABLE"


@dataclass(frozen=True)
class IKResult:
    """All IK branches within the joint ranges, nearest to the reference first.

    ``solutions`` is (K, 6); ``status`` is UNREACHABLE with a ``reason`` when K == 0.
    ``branches`` names each solution's (shoulder, elbow, wrist) branch.
    """

    status: IKStatus
    solutions: np.ndarray
    branches: tuple[tuple[int, int, int], ...]
    reason: str = ""

    @property
    def ok(self) -> bool:
        return self.status is IKStatus.OK


# Why a pose has no analytic solution at all (the solvers' ``cause`` per pose).
_SOLVED, _SHOULDER, _REACH = 0, 1, 2
# The (shoulder, elbow, wrist) branch signs of the solvers' 8 slots: shoulder outermost, then wrist, elbow.
SLOT_BRANCHES = tuple((s1, s3, s5) for s1 in (1, -1) for s5 in (1, -1) for s3 in (1, -1))


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % _TWO_PI - np.pi


def _rx(alpha: float) -> np.ndarray:
    c, s = np.cos(alpha), np.sin(alpha)
    return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])


def _dh_links(row: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """(..., 4, 4) DH link transforms of one row (alpha, a, d) at joint angles theta (...)."""
    alpha, a, d = row
    ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
    X = np.zeros(theta.shape + (4, 4))
    X[..., 0, 0], X[..., 0, 1], X[..., 0, 2], X[..., 0, 3] = ct, -st * ca, st * sa, a * ct
    X[..., 1, 0], X[..., 1, 1], X[..., 1, 2], X[..., 1, 3] = st, ct * ca, -ct * sa, a * st
    X[..., 2, 1], X[..., 2, 2], X[..., 2, 3] = sa, ca, d
    X[..., 3, 3] = 1.0
    return X


def ik_dh(table: DHTable, X_0F: np.ndarray, rules: IKRules,
          q6_free: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """All (up to 8) analytic solutions of K flange poses X_0F (K, 4, 4) in DH frame 0, in numpy.

    The readable reference of :func:`_ik_kernel` (the compiled solver :func:`ik_many` uses); both
    follow ``rules`` and fill the same arrays, and a property test holds them equal. For arms with a
    UR-like wrist (axes 2, 3, 4 parallel). Returns ``sols`` (K, 8, 6) as controller angles wrapped to
    (-pi, pi] in the slots of :data:`SLOT_BRANCHES`, ``valid`` (K, 8), and per pose
    ``cause`` (K,) with its ``measure`` (K,) when no slot is valid (shoulder: the wrist centre's distance
    from the base axis; reach: the first failing branch's wrist distance from the shoulder). The wrist
    angle comes from atan2(|z6 x z1|, -z6 . z1), exact to rounding near q5 = 0 where arccos loses half
    the digits; below ``rules.singular_sin`` q4 and q6 are coupled and q6 takes ``q6_free``.
    """
    X = np.asarray(X_0F, dtype=float).reshape(-1, 4, 4)
    K = len(X)
    rows = table.rows
    a2, a3, d4, d6 = rows[1, 1], rows[2, 1], rows[3, 2], rows[5, 2]
    D = -d4
    x6, y6, z6 = X[:, :3, 0], X[:, :3, 1], X[:, :3, 2]
    p5 = X[:, :3, 3] - d6 * z6
    r = np.hypot(p5[:, 0], p5[:, 1])
    shoulder_ok = ~(r < abs(D) - rules.boundary)
    phi = np.arctan2(p5[:, 0], p5[:, 1])
    with np.errstate(divide="ignore", invalid="ignore"):
        c = np.where(r > 0, np.clip(D / np.where(r > 0, r, 1.0), -1.0, 1.0), 1.0)
    s1 = np.array([1.0, -1.0])
    th1 = -phi[:, None] + s1 * np.arccos(c)[:, None]                               # (K, 2)
    z1 = np.stack([-np.sin(th1), np.cos(th1), np.zeros_like(th1)], axis=-1)       # (K, 2, 3)
    c5 = np.clip(-np.einsum("ki,kbi->kb", z6, z1), -1.0, 1.0)
    sin5 = np.linalg.norm(np.cross(z6[:, None, :], z1), axis=-1)                 # |sin q5|, exact near 0
    s5 = np.array([1.0, -1.0])
    th5 = s5 * np.arctan2(sin5, c5)[..., None]                                    # (K, 2, 2)
    s5v = np.sin(th5)
    singular = np.abs(s5v) < rules.singular_sin
    safe = np.where(singular, 1.0, s5v)
    ny = np.einsum("ki,kbi->kb", y6, z1)[..., None]
    nx = np.einsum("ki,kbi->kb", x6, z1)[..., None]
    th6 = np.where(singular, q6_free, np.arctan2(ny / safe, -nx / safe))
    th1b = np.broadcast_to(th1[..., None], th5.shape)
    X01 = _dh_links(rows[0], th1b)
    X45 = _dh_links(rows[4], th5)
    X56 = _dh_links(rows[5], th6)
    X14 = tf.inverse(X01) @ X[:, None, None] @ tf.inverse(X45 @ X56)              # (K, 2, 2, 4, 4)
    x, y = X14[..., 0, 3], X14[..., 1, 3]
    c3 = (x * x + y * y - a2 * a2 - a3 * a3) / (2.0 * a2 * a3)
    reach_ok = ~(np.abs(c3) > 1.0 + rules.boundary)                               # (K, 2, 2)
    c3 = np.clip(c3, -1.0, 1.0)
    M = X14[..., :3, :3] @ _rx(rows[3, 0]).T @ _rx(rows[2, 0]).T
    phi4 = np.arctan2(M[..., 1, 0], M[..., 0, 0])
    s3 = np.array([1.0, -1.0])
    th3 = s3 * np.arccos(c3)[..., None]                                           # (K, 2, 2, 2)
    th2 = np.arctan2(y, x)[..., None] - np.arctan2(a3 * np.sin(th3), a2 + a3 * np.cos(th3))
    th4 = th2 + th3 - phi4[..., None]
    full = th3.shape
    theta = np.stack([np.broadcast_to(th1[..., None, None], full), th2, th3, th4,
                      np.broadcast_to(th5[..., None], full), np.broadcast_to(th6[..., None], full)], axis=-1)
    sols = _wrap((theta - table.offset) * table.sign).reshape(K, 8, 6)
    valid = (shoulder_ok[:, None, None, None] & reach_ok[..., None] & np.ones(full, bool)).reshape(K, 8)
    cause = np.where(valid.any(axis=1), _SOLVED, np.where(shoulder_ok, _REACH, _SHOULDER))
    first_fail = np.argmax(~reach_ok.reshape(K, 4), axis=1)
    measure = np.where(shoulder_ok, np.hypot(x, y).reshape(K, 4)[np.arange(K), first_fail], r)
    return sols, valid, cause.astype(np.int64), measure


@njit(cache=True, nogil=True)
def _dh_link_into(alpha, a, d, theta, out):  # pragma: no cover
    ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
    out[0, 0], out[0, 1], out[0, 2], out[0, 3] = ct, -st * ca, st * sa, a * ct
    out[1, 0], out[1, 1], out[1, 2], out[1, 3] = st, ct * ca, -ct * sa, a * st
    out[2, 0], out[2, 1], out[2, 2], out[2, 3] = 0.0, sa, ca, d
    out[3, 0], out[3, 1], out[3, 2], out[3, 3] = 0.0, 0.0, 0.0, 1.0


@njit(cache=True, nogil=True)
def _rigid_inverse(X):  # pragma: no cover
    out = np.zeros((4, 4))
    for r in range(3):
        for c in range(3):
            out[r, c] = X[c, r]
        out[r, 3] = -(X[0, r] * X[0, 3] + X[1, r] * X[1, 3] + X[2, r] * X[2, 3])
    out[3, 3] = 1.0
    return out


@njit(cache=True, nogil=True)
def _ik_kernel(rows, offset, sign, X_0F, q6_free, singular_sin, boundary, sols, valid, cause,
               measure):  # pragma: no cover
    """:func:`ik_dh` compiled, one pose at a time: the same rules, slots and causes."""
    K = X_0F.shape[0]
    a2, a3, d4, d6 = rows[1, 1], rows[2, 1], rows[3, 2], rows[5, 2]
    D = -d4
    X01 = np.empty((4, 4))
    X45 = np.empty((4, 4))
    X56 = np.empty((4, 4))
    ca3, sa3, ca2, sa2 = np.cos(rows[3, 0]), np.sin(rows[3, 0]), np.cos(rows[2, 0]), np.sin(rows[2, 0])
    Rx3T = np.array([[1.0, 0.0, 0.0], [0.0, ca3, sa3], [0.0, -sa3, ca3]])
    Rx2T = np.array([[1.0, 0.0, 0.0], [0.0, ca2, sa2], [0.0, -sa2, ca2]])
    theta = np.empty(6)
    for k in range(K):
        for m in range(8):
            valid[k, m] = False
        X = X_0F[k]
        p5x = X[0, 3] - d6 * X[0, 2]
        p5y = X[1, 3] - d6 * X[1, 2]
        r = np.hypot(p5x, p5y)
        if r < abs(D) - boundary:
            cause[k] = 1
            measure[k] = r
            continue
        phi = np.arctan2(p5x, p5y)
        c = min(1.0, max(-1.0, D / r)) if r > 0 else 1.0
        slot = 0
        solved = False
        failed = False
        for s1 in (1, -1):
            th1 = -phi + s1 * np.arccos(c)
            z1x, z1y = -np.sin(th1), np.cos(th1)
            c5 = -(X[0, 2] * z1x + X[1, 2] * z1y)
            c5 = min(1.0, max(-1.0, c5))
            # |z6 x z1| with z1 = (z1x, z1y, 0)
            cx = -X[2, 2] * z1y
            cy = X[2, 2] * z1x
            cz = X[0, 2] * z1y - X[1, 2] * z1x
            sin5 = np.sqrt(cx * cx + cy * cy + cz * cz)
            for s5 in (1, -1):
                th5 = s5 * np.arctan2(sin5, c5)
                s5v = np.sin(th5)
                if abs(s5v) < singular_sin:
                    th6 = q6_free
                else:
                    th6 = np.arctan2((X[0, 1] * z1x + X[1, 1] * z1y) / s5v, -(X[0, 0] * z1x + X[1, 0] * z1y) / s5v)
                _dh_link_into(rows[0, 0], rows[0, 1], rows[0, 2], th1, X01)
                _dh_link_into(rows[4, 0], rows[4, 1], rows[4, 2], th5, X45)
                _dh_link_into(rows[5, 0], rows[5, 1], rows[5, 2], th6, X56)
                X14 = _rigid_inverse(X01) @ X @ _rigid_inverse(X45 @ X56)
                x, y = X14[0, 3], X14[1, 3]
                c3 = (x * x + y * y - a2 * a2 - a3 * a3) / (2.0 * a2 * a3)
                if abs(c3) > 1.0 + boundary:
                    if not failed:
                        measure[k] = np.hypot(x, y)
                        failed = True
                    slot += 2
                    continue
                c3 = min(1.0, max(-1.0, c3))
                M = np.ascontiguousarray(X14[:3, :3]) @ Rx3T @ Rx2T
                phi4 = np.arctan2(M[1, 0], M[0, 0])
                for s3 in (1, -1):
                    th3 = s3 * np.arccos(c3)
                    th2 = np.arctan2(y, x) - np.arctan2(a3 * np.sin(th3), a2 + a3 * np.cos(th3))
                    theta[0], theta[1], theta[2] = th1, th2, th3
                    theta[3], theta[4], theta[5] = th2 + th3 - phi4, th5, th6
                    for j in range(6):
                        v = (theta[j] - offset[j]) * sign[j]
                        sols[k, slot, j] = (v + np.pi) % _TWO_PI - np.pi
                    valid[k, slot] = True
                    solved = True
                    slot += 1
        cause[k] = 0 if solved else 2
        if solved:
            measure[k] = 0.0


def _unreachable(cause: int, measure: float, table: DHTable) -> str:
    """The reason a pose has no analytic solution, stated once for both solvers."""
    rows = table.rows
    if cause == _SHOULDER:
        return (f"wrist centre {measure:.4f} m from the base axis, closer than the shoulder offset "
                f"{abs(rows[3, 2]):.4f} m: no shoulder angle reaches it")
    a2, a3 = abs(rows[1, 1]), abs(rows[2, 1])
    return f"wrist {measure:.4f} m from the shoulder, outside the arm's reach [{abs(a2 - a3):.4f}, {a2 + a3:.4f}] m"


def _solve(model, X_W: np.ndarray, frame: str, q_near, position_rad, tol, compiled: bool) -> list[IKResult]:
    """Both entry points: the analytic solutions (compiled or numpy), then one rule for which branches
    count: each branch's 2*pi-equivalent nearest ``q_near`` inside the ranges (with the rules' slack),
    nearest first, kept only when its FK reproduces the pose to ``tol``."""
    if frame not in ("flange", "tcp"):
        raise ValueError(f"frame must be 'flange' or 'tcp', got {frame!r}")
    rules = model.robot.ik_rules
    tol = rules.pose_tol if tol is None else float(tol)
    X_W = np.asarray(X_W, dtype=float).reshape(-1, 4, 4)
    q_ref = np.asarray(model.robot.home_q if q_near is None else q_near, dtype=float)
    ranges = np.asarray(model.robot.position_rad if position_rad is None else position_rad, dtype=float)
    X_WF = X_W if frame == "flange" else X_W @ tf.inverse(model.X_FT)
    X_BF = np.ascontiguousarray(tf.inverse(model.X_WB) @ X_WF)
    K = len(X_BF)
    t = model.robot.dh_ik
    if compiled:
        raw, valid, cause, measure = np.zeros((K, 8, 6)), np.zeros((K, 8), bool), np.zeros(K, np.int64), np.zeros(K)
        _ik_kernel(np.ascontiguousarray(t.rows), np.ascontiguousarray(t.offset), np.ascontiguousarray(t.sign), X_BF,
                   float(q_ref[5]), rules.singular_sin, rules.boundary, raw, valid, cause, measure)
    else:
        raw, valid, cause, measure = ik_dh(t, X_BF, rules, q6_free=float(q_ref[5]))
    cand = raw + np.round((q_ref - raw) / _TWO_PI) * _TWO_PI
    opts = np.stack([cand, cand - _TWO_PI, cand + _TWO_PI])                       # (3, K, 8, 6)
    slack = rules.range_slack_rad
    inside = (opts >= ranges[:, 0] - slack) & (opts <= ranges[:, 1] + slack)
    dist = np.where(inside, np.abs(opts - q_ref), np.inf)
    pick = np.argmin(dist, axis=0)
    best = np.take_along_axis(opts, pick[None], axis=0)[0]                       # (K, 8, 6)
    usable = valid & np.isfinite(dist.min(axis=0)).all(axis=2)
    X_check = model.X_WB @ dh_fk(t, best)                                       # (K, 8, 4, 4)
    dp, dr = tf.pose_errors(X_check, X_WF[:, None])
    reproduces = np.maximum(dp, dr) <= tol
    # per pose: slots nearest first, those out of range after (they never count)
    # ties (a distance within tie_rad of the one before it, as at a wrist singularity where two
    # branches coincide) go by slot, so both solvers order them alike on any CPU
    d = np.where(usable, np.linalg.norm(best - q_ref, axis=2), np.inf)
    first = np.argsort(d, axis=1, kind="stable")
    d_sorted = np.take_along_axis(d, first, axis=1)
    with np.errstate(invalid="ignore"):
        step = np.diff(d_sorted, axis=1) > rules.tie_rad
    tie_group = np.concatenate([np.zeros((K, 1), np.int64), np.cumsum(step, axis=1)], axis=1)
    order = np.take_along_axis(first, np.argsort(tie_group * first.shape[1] + first, axis=1, kind="stable"), axis=1)
    counts = (usable & reproduces).sum(axis=1)
    n_usable, n_valid = usable.sum(axis=1), valid.sum(axis=1)
    solved = np.asarray(valid.any(axis=1))
    kept = np.take_along_axis(usable & reproduces, order, axis=1)
    out = []
    for k in range(K):
        if not solved[k]:
            out.append(IKResult(IKStatus.UNREACHABLE, np.zeros((0, 6)), (),
                                _unreachable(int(cause[k]), float(measure[k]), t)))
        elif not n_usable[k]:
            out.append(IKResult(IKStatus.UNREACHABLE, np.zeros((0, 6)), (),
                                f"all {int(n_valid[k])} IK branches violate the joint ranges"))
        elif not counts[k]:
            out.append(IKResult(IKStatus.UNREACHABLE, np.zeros((0, 6)), (),
                                "no branch reproduces the pose (numerical)"))
        else:
            keep = order[k][kept[k]]
            out.append(IKResult(IKStatus.OK, tf.frozen(best[k, keep]),
                                tuple(SLOT_BRANCHES[m] for m in keep)))
    return out


def ik(model, X_W: np.ndarray, frame: str = "flange", q_near: np.ndarray | None = None,
       position_rad: np.ndarray | None = None, tol: float | None = None) -> IKResult:
    """All IK branches for a flange or tcp pose X_W (4, 4) in world, within joint ranges.

    Each geometric branch (shoulder, elbow, wrist: up to 8) is returned once, as the 2*pi-equivalent
    closest to ``q_near`` (default: home) inside ``position_rad`` (6, 2) (default: the arm's ranges),
    nearest first; each reproduces the pose to ``tol`` (default: the robot's ``ik_rules.pose_tol``).
    Solved by the numpy reference :func:`ik_dh`.
    """
    return _solve(model, X_W, frame, q_near, position_rad, tol, compiled=False)[0]


def ik_many(model, X_W: np.ndarray, frame: str = "flange", q_near: np.ndarray | None = None,
            position_rad: np.ndarray | None = None, tol: float | None = None,
            compiled: bool = True) -> list[IKResult]:
    """:func:`ik` for K poses X_W (K, 4, 4) sharing one reference ``q_near``, solved by the compiled
    kernel (``compiled=False``: by the numpy reference, as :func:`ik`); the two give the same branches,
    order, reasons and solutions (property-tested)."""
    return _solve(model, X_W, frame, q_near, position_rad, tol, compiled=compiled)


@njit(cache=True, nogil=True)
def _tcp_state_kernel(rows, offset, sign, X_6T, q, qd, pos, vel):  # pragma: no cover
    """tcp position pos (N, 3) and linear velocity vel (N, 3) in the base frame for configurations
    q (N, 6) moving at qd (N, 6), from the DH chain."""
    N = q.shape[0]
    ca = np.cos(rows[:, 0])
    sa = np.sin(rows[:, 0])
    R = np.empty((3, 3))
    p = np.empty(3)
    org = np.empty((6, 3))
    zax = np.empty((6, 3))
    for k in range(N):
        for r in range(3):
            p[r] = 0.0
            for c in range(3):
                R[r, c] = 1.0 if r == c else 0.0
        for i in range(6):
            org[i, 0], org[i, 1], org[i, 2] = p[0], p[1], p[2]
            zax[i, 0], zax[i, 1], zax[i, 2] = R[0, 2], R[1, 2], R[2, 2]
            th = offset[i] + sign[i] * q[k, i]
            ct, st = np.cos(th), np.sin(th)
            a, d = rows[i, 1], rows[i, 2]
            # p += R @ [a ct, a st, d];  R = R @ Rz(th) Rx(alpha)
            for r in range(3):
                p[r] += R[r, 0] * a * ct + R[r, 1] * a * st + R[r, 2] * d
            for r in range(3):
                x0 = R[r, 0] * ct + R[r, 1] * st
                x1 = -R[r, 0] * st + R[r, 1] * ct
                x2 = R[r, 2]
                R[r, 0] = x0
                R[r, 1] = x1 * ca[i] + x2 * sa[i]
                R[r, 2] = -x1 * sa[i] + x2 * ca[i]
        tx = p[0] + R[0, 0] * X_6T[0, 3] + R[0, 1] * X_6T[1, 3] + R[0, 2] * X_6T[2, 3]
        ty = p[1] + R[1, 0] * X_6T[0, 3] + R[1, 1] * X_6T[1, 3] + R[1, 2] * X_6T[2, 3]
        tz = p[2] + R[2, 0] * X_6T[0, 3] + R[2, 1] * X_6T[1, 3] + R[2, 2] * X_6T[2, 3]
        v0 = 0.0
        v1 = 0.0
        v2 = 0.0
        for i in range(6):
            w = sign[i] * qd[k, i]
            rx, ry, rz = tx - org[i, 0], ty - org[i, 1], tz - org[i, 2]
            zx, zy, zz = zax[i, 0], zax[i, 1], zax[i, 2]
            v0 += w * (zy * rz - zz * ry)
            v1 += w * (zz * rx - zx * rz)
            v2 += w * (zx * ry - zy * rx)
        pos[k, 0], pos[k, 1], pos[k, 2] = tx, ty, tz
        vel[k, 0], vel[k, 1], vel[k, 2] = v0, v1, v2


def tcp_state(model, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """tcp position (..., 3) and linear velocity (..., 3) in world for configurations q (..., 6)
    moving at qd (..., 6)."""
    q = np.asarray(q, dtype=float)
    shape = q.shape[:-1]
    Q = np.ascontiguousarray(q.reshape(-1, 6))
    Qd = np.ascontiguousarray(np.broadcast_to(qd, q.shape).reshape(-1, 6))
    pos, vel = np.empty((len(Q), 3)), np.empty((len(Q), 3))
    t = model.robot.dh_ik
    _tcp_state_kernel(np.ascontiguousarray(t.rows), np.ascontiguousarray(t.offset), np.ascontiguousarray(t.sign),
                      np.ascontiguousarray(model.X_FT), Q, Qd, pos, vel)
    R, p = model.X_WB[:3, :3], model.X_WB[:3, 3]
    return (pos @ R.T + p).reshape(shape + (3,)), (vel @ R.T).reshape(shape + (3,))


def tcp_speed(model, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
    """TCP linear speed (...) in m/s for configurations q (..., 6) and joint velocities qd (..., 6)."""
    return np.linalg.norm(tcp_state(model, q, qd)[1], axis=-1)
