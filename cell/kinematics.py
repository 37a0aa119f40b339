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
from scancell.cell.config import DHTable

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


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % _TWO_PI - np.pi


def ik_dh(table: DHTable, X_0F: np.ndarray, singular_tol: float = 1e-9,
          q6_free: float = 0.0) -> tuple[list[tuple[np.ndarray, tuple[int, int, int]]], str]:
    """All (up to 8) analytic solutions for the flange pose X_0F (4, 4) in DH frame 0.

    For arms with a spherical-free UR-like wrist (axes 2, 3, 4 parallel). Returns the solutions as
    controller angles wrapped to (-pi, pi], each with its (shoulder, elbow, wrist) branch signs, and
    the reason when there are none. At the wrist singularity (q5 = 0 or pi) q6 takes ``q6_free``.
    """
    rows = table.rows
    _d1, a2, a3, d4, _d5, d6 = rows[0, 2], rows[1, 1], rows[2, 1], rows[3, 2], rows[4, 2], rows[5, 2]
    R = X_0F[:3, :3]
    p = X_0F[:3, 3]
    x6, y6, z6 = R[:, 0], R[:, 1], R[:, 2]
    p5 = p - d6 * z6
    r = np.hypot(p5[0], p5[1])
    D = -d4
    if r < abs(D) - 1e-12:
        return [], (f"wrist centre {r:.4f} m from the base axis, closer than the shoulder offset "
                    f"{abs(D):.4f} m: no shoulder angle reaches it")
    phi = np.arctan2(p5[0], p5[1])
    c = np.clip(D / r, -1.0, 1.0) if r > 0 else 1.0
    reasons = []
    out = []
    for s1 in (1, -1):
        th1 = -phi + s1 * np.arccos(c)
        z1 = np.array([-np.sin(th1), np.cos(th1), 0.0])
        c5 = -float(z6 @ z1)
        c5 = float(np.clip(c5, -1.0, 1.0))
        for s5 in (1, -1):
            th5 = s5 * np.arccos(c5)
            s5v = np.sin(th5)
            if abs(s5v) < singular_tol:
                th6 = q6_free  # wrist singular: q4 and q6 are coupled, pick q6 and solve q4
            else:
                th6 = np.arctan2((y6 @ z1) / s5v, -(x6 @ z1) / s5v)
            X01 = _dh_link(rows[0], th1)
            X45 = _dh_link(rows[4], th5)
            X56 = _dh_link(rows[5], th6)
            X14 = tf.inverse(X01) @ X_0F @ tf.inverse(X45 @ X56)
            x, y = X14[0, 3], X14[1, 3]
            c3 = (x * x + y * y - a2 * a2 - a3 * a3) / (2.0 * a2 * a3)
            if abs(c3) > 1.0 + 1e-12:
                reasons.append(f"wrist {np.hypot(x, y):.4f} m from the shoulder, outside the arm's reach "
                               f"[{abs(abs(a2) - abs(a3)):.4f}, {abs(a2) + abs(a3):.4f}] m")
                continue
            c3 = float(np.clip(c3, -1.0, 1.0))
            for s3 in (1, -1):
                th3 = s3 * np.arccos(c3)
                th2 = np.arctan2(y, x) - np.arctan2(a3 * np.sin(th3), a2 + a3 * np.cos(th3))
                M = X14[:3, :3] @ _rx(rows[3, 0]).T @ _rx(rows[2, 0]).T
                phi4 = np.arctan2(M[1, 0], M[0, 0])
                th4 = th2 + th3 - phi4
                theta = np.array([th1, th2, th3, th4, th5, th6])
                q = _wrap((theta - table.offset) * table.sign)
                out.append((q, (s1, s3, s5)))
    return out, (reasons[0] if reasons else "")


def _rx(alpha: float) -> np.ndarray:
    c, s = np.cos(alpha), np.sin(alpha)
    return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])


def _dh_link(row: np.ndarray, theta: float) -> np.ndarray:
    alpha, a, d = row
    ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
    return np.array([[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st], [0, sa, ca, d], [0, 0, 0, 1.0]])


def ik(model, X_W: np.ndarray, frame: str = "flange", q_near: np.ndarray | None = None,
       position_rad: np.ndarray | None = None, tol: float = 1e-9) -> IKResult:
    """All IK branches for a flange or tcp pose X_W (4, 4) in world, within joint ranges.

    Each geometric branch (shoulder, elbow, wrist: up to 8) is returned once, as the 2*pi-equivalent
    closest to ``q_near`` (default: home) inside ``position_rad`` (6, 2) (default: the arm's ranges).
    Solutions are sorted by distance to ``q_near``; each is checked against the Pinocchio FK to ``tol``.
    """
    if frame not in ("flange", "tcp"):
        raise ValueError(f"frame must be 'flange' or 'tcp', got {frame!r}")
    q_ref = np.asarray(model.robot.home_q if q_near is None else q_near, dtype=float)
    ranges = np.asarray(model.robot.position_rad if position_rad is None else position_rad, dtype=float)
    X_WF = X_W if frame == "flange" else X_W @ tf.inverse(model.X_FT)
    X_BF = tf.inverse(model.X_WB) @ X_WF
    raw, reason = ik_dh(model.robot.dh_ik, X_BF, q6_free=float(q_ref[5]))
    if not raw:
        return IKResult(IKStatus.UNREACHABLE, np.zeros((0, 6)), (), reason)
    sols, branches, out_of_range = [], [], 0
    for q, br in raw:
        k = np.round((q_ref - q) / _TWO_PI)
        cand = q + k * _TWO_PI
        # nearest equivalent may lie outside the range: try the neighbours
        options = [cand, cand - _TWO_PI, cand + _TWO_PI]
        best = None
        for j in range(6):
            vals = [o[j] for o in options if ranges[j, 0] - 1e-12 <= o[j] <= ranges[j, 1] + 1e-12]
            if not vals:
                best = None
                break
            v = min(vals, key=lambda v: abs(v - q_ref[j]))
            best = cand.copy() if best is None else best
            best[j] = v
        if best is None:
            out_of_range += 1
            continue
        sols.append(best)
        branches.append(br)
    if not sols:
        return IKResult(IKStatus.UNREACHABLE, np.zeros((0, 6)), (),
                        f"all {len(raw)} IK branches violate the joint ranges")
    S = np.array(sols)
    order = np.argsort(np.linalg.norm(S - q_ref, axis=1), kind="stable")
    S = S[order]
    ordered = tuple(branches[i] for i in order)
    X_check = model.X_WB @ dh_fk(model.robot.dh_ik, S)
    keep = [i for i in range(len(S)) if max(tf.pose_error(X_check[i], X_WF)) <= tol]
    if not keep:
        return IKResult(IKStatus.UNREACHABLE, np.zeros((0, 6)), (), "no branch reproduces the pose (numerical)")
    S = tf.frozen(S[keep])
    return IKResult(IKStatus.OK, S, tuple(ordered[i] for i in keep))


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
def _ik_kernel(rows, offset, sign, X_0F, q6_free, singular_tol, sols, valid, branch):  # pragma: no cover
    """:func:`ik_dh` for K flange poses X_0F (K, 4, 4) at once: up to 8 solutions per pose into sols
    (K, 8, 6), in the same order, with ``valid`` (K, 8) and their branch signs (K, 8, 3)."""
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
        if r < abs(D) - 1e-12:
            continue
        phi = np.arctan2(p5x, p5y)
        c = min(1.0, max(-1.0, D / r)) if r > 0 else 1.0
        slot = 0
        for s1 in (1, -1):
            th1 = -phi + s1 * np.arccos(c)
            z1x, z1y = -np.sin(th1), np.cos(th1)
            c5 = -(X[0, 2] * z1x + X[1, 2] * z1y)
            c5 = min(1.0, max(-1.0, c5))
            for s5 in (1, -1):
                th5 = s5 * np.arccos(c5)
                s5v = np.sin(th5)
                if abs(s5v) < singular_tol:
                    th6 = q6_free
                else:
                    th6 = np.arctan2((X[0, 1] * z1x + X[1, 1] * z1y) / s5v, -(X[0, 0] * z1x + X[1, 0] * z1y) / s5v)
                _dh_link_into(rows[0, 0], rows[0, 1], rows[0, 2], th1, X01)
                _dh_link_into(rows[4, 0], rows[4, 1], rows[4, 2], th5, X45)
                _dh_link_into(rows[5, 0], rows[5, 1], rows[5, 2], th6, X56)
                X14 = _rigid_inverse(X01) @ X @ _rigid_inverse(X45 @ X56)
                x, y = X14[0, 3], X14[1, 3]
                c3 = (x * x + y * y - a2 * a2 - a3 * a3) / (2.0 * a2 * a3)
                if abs(c3) > 1.0 + 1e-12:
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
                    branch[k, slot, 0], branch[k, slot, 1], branch[k, slot, 2] = s1, s3, s5
                    slot += 1


def ik_many(model, X_W: np.ndarray, frame: str = "flange", q_near: np.ndarray | None = None,
            position_rad: np.ndarray | None = None, tol: float = 1e-9) -> list[IKResult]:
    """:func:`ik` for K poses X_W (K, 4, 4) sharing one reference ``q_near``: the analytic solutions of
    all poses in one compiled loop, then the same choice of 2*pi-equivalents, order and FK check, as
    arrays. A pose with no solution is answered by :func:`ik` itself (its reason names the cause)."""
    if frame not in ("flange", "tcp"):
        raise ValueError(f"frame must be 'flange' or 'tcp', got {frame!r}")
    X_W = np.asarray(X_W, dtype=float).reshape(-1, 4, 4)
    q_ref = np.asarray(model.robot.home_q if q_near is None else q_near, dtype=float)
    ranges = np.asarray(model.robot.position_rad if position_rad is None else position_rad, dtype=float)
    X_WF = X_W if frame == "flange" else X_W @ tf.inverse(model.X_FT)
    X_BF = np.ascontiguousarray(tf.inverse(model.X_WB) @ X_WF)
    K = len(X_BF)
    t = model.robot.dh_ik
    raw, valid, branch = np.zeros((K, 8, 6)), np.zeros((K, 8), bool), np.zeros((K, 8, 3), np.int64)
    _ik_kernel(np.ascontiguousarray(t.rows), np.ascontiguousarray(t.offset), np.ascontiguousarray(t.sign), X_BF,
               float(q_ref[5]), 1e-9, raw, valid, branch)
    cand = raw + np.round((q_ref - raw) / _TWO_PI) * _TWO_PI
    opts = np.stack([cand, cand - _TWO_PI, cand + _TWO_PI])                       # (3, K, 8, 6)
    inside = (opts >= ranges[:, 0] - 1e-12) & (opts <= ranges[:, 1] + 1e-12)
    dist = np.where(inside, np.abs(opts - q_ref), np.inf)
    pick = np.argmin(dist, axis=0)
    best = np.take_along_axis(opts, pick[None], axis=0)[0]                       # (K, 8, 6)
    usable = valid & np.isfinite(dist.min(axis=0)).all(axis=2)
    X_check = model.X_WB @ dh_fk(t, best)                                       # (K, 8, 4, 4)
    dp = np.linalg.norm(X_check[..., :3, 3] - X_WF[:, None, :3, 3], axis=-1)
    dR = np.swapaxes(X_check[..., :3, :3], -1, -2) @ X_WF[:, None, :3, :3]
    cos = np.clip((np.trace(dR, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    sin = np.linalg.norm(np.stack([dR[..., 2, 1] - dR[..., 1, 2], dR[..., 0, 2] - dR[..., 2, 0],
                                   dR[..., 1, 0] - dR[..., 0, 1]], axis=-1), axis=-1) / 2.0
    reproduces = np.maximum(dp, np.arctan2(sin, cos)) <= tol
    norms = np.linalg.norm(best - q_ref, axis=2)
    out = []
    for k in range(K):
        if not valid[k].any():
            out.append(ik(model, X_W[k], frame, q_near=q_ref, position_rad=ranges, tol=tol))
            continue
        slots = np.flatnonzero(usable[k])
        if not len(slots):
            out.append(IKResult(IKStatus.UNREACHABLE, np.zeros((0, 6)), (),
                                f"all {int(valid[k].sum())} IK branches violate the joint ranges"))
            continue
        slots = slots[np.argsort(norms[k, slots], kind="stable")]
        keep = slots[reproduces[k, slots]]
        if not len(keep):
            out.append(IKResult(IKStatus.UNREACHABLE, np.zeros((0, 6)), (), "no branch reproduces the pose (numerical)"))
            continue
        out.append(IKResult(IKStatus.OK, tf.frozen(best[k, keep]),
                            tuple((int(b[0]), int(b[1]), int(b[2])) for b in branch[k, keep])))
    return out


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
