"""Batched rigid-body inverse dynamics (recursive Newton-Euler), vectorised over samples.

The optimiser evaluates whole populations of trajectories at once; ``pinocchio.rnea`` is one sample
per Python call (about 1 µs of call overhead each). :class:`RneaParams` reads the joint placements
and link inertias of a Pinocchio model (so the two agree by construction; the tests check it to
1e-9) and :func:`rnea` runs the recursion over (..., 6) arrays in one compiled (numba) loop.
Only serial chains of revolute-z joints are supported, as in the URDF.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin
from numba import njit

from scancell.cell import transforms as tf

if TYPE_CHECKING:
    from scancell.cell.model import CellModel



@dataclass(frozen=True)
class RneaParams:
    """Constants of a serial revolute-z chain, per joint i (0-based)."""

    R_parent: np.ndarray    # (n, 3, 3) joint frame i at q = 0 in frame i-1
    p_parent: np.ndarray    # (n, 3) its origin in frame i-1
    mass: np.ndarray        # (n,)
    com: np.ndarray         # (n, 3) centre of mass in frame i
    inertia_c: np.ndarray   # (n, 3, 3) rotational inertia about the COM, frame i axes
    armature: np.ndarray    # (n,)
    gravity: np.ndarray     # (3,) in the base frame

    @staticmethod
    def from_pinocchio(model: pin.Model) -> RneaParams:
        for i in range(1, model.njoints):
            if model.joints[i].shortname() != "JointModelRZ" or model.parents[i] != i - 1:
                raise ValueError(f"joint {model.names[i]} is not a revolute-z joint of a serial chain")
        n = model.njoints - 1
        R = np.array([model.jointPlacements[i].rotation for i in range(1, n + 1)])
        p = np.array([model.jointPlacements[i].translation for i in range(1, n + 1)])
        m = np.array([model.inertias[i].mass for i in range(1, n + 1)])
        c = np.array([model.inertias[i].lever for i in range(1, n + 1)])
        Ic = np.array([model.inertias[i].inertia for i in range(1, n + 1)])
        return RneaParams(tf.frozen(R), tf.frozen(p), tf.frozen(m), tf.frozen(c), tf.frozen(Ic),
                          tf.frozen(np.asarray(model.armature)), tf.frozen(model.gravity.linear))


@njit(cache=True, nogil=True, fastmath=True, inline="always")
def rnea_point(R_parent, p_parent, mass, com, inertia_c, armature, gravity, cq, sq, qd, qdd, F, M,
               tau):  # pragma: no cover
    """One sample of the recursion: cq, sq = cos, sin of q (n,); qd, qdd (n,); F, M (n, 3) scratch; tau (n,) out."""
    n = cq.shape[0]
    pw0 = 0.0
    pw1 = 0.0
    pw2 = 0.0
    pd0 = 0.0
    pd1 = 0.0
    pd2 = 0.0
    pa0 = -gravity[0]
    pa1 = -gravity[1]
    pa2 = -gravity[2]
    for i in range(n):
        px, py, pz = p_parent[i, 0], p_parent[i, 1], p_parent[i, 2]
        # acceleration of this joint's origin, parent frame: a + dw x p + w x (w x p)
        cx = pw1 * pz - pw2 * py
        cy = pw2 * px - pw0 * pz
        cz = pw0 * py - pw1 * px
        ax = pa0 + (pd1 * pz - pd2 * py) + (pw1 * cz - pw2 * cy)
        ay = pa1 + (pd2 * px - pd0 * pz) + (pw2 * cx - pw0 * cz)
        az = pa2 + (pd0 * py - pd1 * px) + (pw0 * cy - pw1 * cx)
        c = cq[i]
        s = sq[i]
        R = R_parent[i]
        # into the joint frame: Rz(q)^T R^T v
        uw0 = R[0, 0] * pw0 + R[1, 0] * pw1 + R[2, 0] * pw2
        uw1 = R[0, 1] * pw0 + R[1, 1] * pw1 + R[2, 1] * pw2
        uw2 = R[0, 2] * pw0 + R[1, 2] * pw1 + R[2, 2] * pw2
        ud0 = R[0, 0] * pd0 + R[1, 0] * pd1 + R[2, 0] * pd2
        ud1 = R[0, 1] * pd0 + R[1, 1] * pd1 + R[2, 1] * pd2
        ud2 = R[0, 2] * pd0 + R[1, 2] * pd1 + R[2, 2] * pd2
        ua0 = R[0, 0] * ax + R[1, 0] * ay + R[2, 0] * az
        ua1 = R[0, 1] * ax + R[1, 1] * ay + R[2, 1] * az
        ua2 = R[0, 2] * ax + R[1, 2] * ay + R[2, 2] * az
        wi0 = c * uw0 + s * uw1
        wi1 = -s * uw0 + c * uw1
        wi2 = uw2
        qdi = qd[i]
        pw0, pw1, pw2 = wi0, wi1, wi2 + qdi
        pd0 = c * ud0 + s * ud1 + wi1 * qdi
        pd1 = -s * ud0 + c * ud1 - wi0 * qdi
        pd2 = ud2 + qdd[i]
        pa0 = c * ua0 + s * ua1
        pa1 = -s * ua0 + c * ua1
        pa2 = ua2
        # Newton-Euler at the COM
        gx, gy, gz = com[i, 0], com[i, 1], com[i, 2]
        cx = pw1 * gz - pw2 * gy
        cy = pw2 * gx - pw0 * gz
        cz = pw0 * gy - pw1 * gx
        m = mass[i]
        F[i, 0] = m * (pa0 + (pd1 * gz - pd2 * gy) + (pw1 * cz - pw2 * cy))
        F[i, 1] = m * (pa1 + (pd2 * gx - pd0 * gz) + (pw2 * cx - pw0 * cz))
        F[i, 2] = m * (pa2 + (pd0 * gy - pd1 * gx) + (pw0 * cy - pw1 * cx))
        I = inertia_c[i]  # noqa: E741 - the link's inertia tensor, as in the RNEA's equations
        Iw0 = I[0, 0] * pw0 + I[0, 1] * pw1 + I[0, 2] * pw2
        Iw1 = I[1, 0] * pw0 + I[1, 1] * pw1 + I[1, 2] * pw2
        Iw2 = I[2, 0] * pw0 + I[2, 1] * pw1 + I[2, 2] * pw2
        M[i, 0] = I[0, 0] * pd0 + I[0, 1] * pd1 + I[0, 2] * pd2 + (pw1 * Iw2 - pw2 * Iw1)
        M[i, 1] = I[1, 0] * pd0 + I[1, 1] * pd1 + I[1, 2] * pd2 + (pw2 * Iw0 - pw0 * Iw2)
        M[i, 2] = I[2, 0] * pd0 + I[2, 1] * pd1 + I[2, 2] * pd2 + (pw0 * Iw1 - pw1 * Iw0)
    f0 = 0.0
    f1 = 0.0
    f2 = 0.0
    n0 = 0.0
    n1 = 0.0
    n2 = 0.0
    for i in range(n - 1, -1, -1):
        if i < n - 1:
            # child wrench into this frame: R = R_parent Rz(q)
            c = cq[i + 1]
            s = sq[i + 1]
            R = R_parent[i + 1]
            v0 = c * f0 - s * f1
            v1 = s * f0 + c * f1
            v2 = f2
            f0 = R[0, 0] * v0 + R[0, 1] * v1 + R[0, 2] * v2
            f1 = R[1, 0] * v0 + R[1, 1] * v1 + R[1, 2] * v2
            f2 = R[2, 0] * v0 + R[2, 1] * v1 + R[2, 2] * v2
            v0 = c * n0 - s * n1
            v1 = s * n0 + c * n1
            v2 = n2
            px, py, pz = p_parent[i + 1, 0], p_parent[i + 1, 1], p_parent[i + 1, 2]
            n0 = R[0, 0] * v0 + R[0, 1] * v1 + R[0, 2] * v2 + (py * f2 - pz * f1)
            n1 = R[1, 0] * v0 + R[1, 1] * v1 + R[1, 2] * v2 + (pz * f0 - px * f2)
            n2 = R[2, 0] * v0 + R[2, 1] * v1 + R[2, 2] * v2 + (px * f1 - py * f0)
        gx, gy, gz = com[i, 0], com[i, 1], com[i, 2]
        n0 += M[i, 0] + (gy * F[i, 2] - gz * F[i, 1])
        n1 += M[i, 1] + (gz * F[i, 0] - gx * F[i, 2])
        n2 += M[i, 2] + (gx * F[i, 1] - gy * F[i, 0])
        f0 += F[i, 0]
        f1 += F[i, 1]
        f2 += F[i, 2]
        tau[i] = n2 + armature[i] * qdd[i]


@njit(cache=True, nogil=True)
def _rnea_kernel(R_parent, p_parent, mass, com, inertia_c, armature, gravity, cq, sq, qd, qdd, tau):  # pragma: no cover
    N, n = cq.shape
    F = np.empty((n, 3))
    M = np.empty((n, 3))
    for k in range(N):
        rnea_point(R_parent, p_parent, mass, com, inertia_c, armature, gravity, cq[k], sq[k], qd[k], qdd[k],
                   F, M, tau[k])


def rnea(params: RneaParams, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
    """Joint torques tau (..., n) = M(q) qdd + C(q, qd) qd + g(q) for q, qd, qdd of shape (..., n)."""
    q = np.asarray(q, dtype=float)
    shape = q.shape
    n = shape[-1]
    q2 = np.ascontiguousarray(q.reshape(-1, n))
    qd2 = np.ascontiguousarray(np.broadcast_to(np.asarray(qd, dtype=float), shape).reshape(-1, n))
    qdd2 = np.ascontiguousarray(np.broadcast_to(np.asarray(qdd, dtype=float), shape).reshape(-1, n))
    tau = np.empty_like(q2)
    _rnea_kernel(params.R_parent, params.p_parent, params.mass, params.com, params.inertia_c,
                 params.armature, params.gravity, np.cos(q2), np.sin(q2), qd2, qdd2, tau)
    return tau.reshape(shape)


def inverse_dynamics(cell: CellModel, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray,
                     payload: bool = True) -> np.ndarray:
    """Joint torques (..., 6) of the cell's arm, with or without the scanner payload."""
    return rnea(cell.rnea if payload else cell.rnea_bare, q, qd, qdd)
