"""Batched rigid-body inverse dynamics (recursive Newton-Euler), vectorised over samples.

The optimiser evaluates whole populations of trajectories at once; ``pinocchio.rnea`` is per sample.
:class:`RneaParams` reads the joint placements and link inertias of a Pinocchio model (so the two
agree by construction; the tests check it to 1e-9) and :func:`rnea` runs the recursion over
(..., 6) arrays with NumPy. Only serial chains of revolute-z joints are supported, as in the URDF.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from cell import transforms as tf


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
    def from_pinocchio(model: pin.Model) -> "RneaParams":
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


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.stack([a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1],
                     a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
                     a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]], axis=1)


def _cross_c(a: np.ndarray, c: np.ndarray) -> np.ndarray:
    """a (N, 3) x constant c (3,)."""
    return np.stack([a[:, 1] * c[2] - a[:, 2] * c[1],
                     a[:, 2] * c[0] - a[:, 0] * c[2],
                     a[:, 0] * c[1] - a[:, 1] * c[0]], axis=1)


def rnea(params: RneaParams, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
    """Joint torques tau (..., n) = M(q) qdd + C(q, qd) qd + g(q) for q, qd, qdd of shape (..., n)."""
    q = np.asarray(q, dtype=float)
    shape = q.shape
    n = shape[-1]
    q = q.reshape(-1, n)
    qd = np.asarray(qd, dtype=float).reshape(-1, n)
    qdd = np.asarray(qdd, dtype=float).reshape(-1, n)
    N = q.shape[0]
    cq, sq = np.cos(q), np.sin(q)
    zeros = np.zeros(N)

    w = np.zeros((N, 3))
    dw = np.zeros((N, 3))
    a = np.broadcast_to(-params.gravity, (N, 3))
    F, Nm = [], []
    for i in range(n):
        Rp, p = params.R_parent[i], params.p_parent[i]
        c, s = cq[:, i], sq[:, i]
        a_p = a + _cross_c(dw, p) + _cross(w, _cross_c(w, p))
        u_w, u_dw, u_a = w @ Rp, dw @ Rp, a_p @ Rp         # parent vectors in the joint frame at q = 0
        w_in = np.stack([c * u_w[:, 0] + s * u_w[:, 1], -s * u_w[:, 0] + c * u_w[:, 1], u_w[:, 2]], 1)
        dw_in = np.stack([c * u_dw[:, 0] + s * u_dw[:, 1], -s * u_dw[:, 0] + c * u_dw[:, 1], u_dw[:, 2]], 1)
        a = np.stack([c * u_a[:, 0] + s * u_a[:, 1], -s * u_a[:, 0] + c * u_a[:, 1], u_a[:, 2]], 1)
        w = w_in + np.stack([zeros, zeros, qd[:, i]], 1)
        dw = dw_in + np.stack([w_in[:, 1] * qd[:, i], -w_in[:, 0] * qd[:, i], qdd[:, i]], 1)
        com = params.com[i]
        a_c = a + _cross_c(dw, com) + _cross(w, _cross_c(w, com))
        F.append(params.mass[i] * a_c)
        Ic = params.inertia_c[i]
        Nm.append(dw @ Ic.T + _cross(w, w @ Ic.T))

    tau = np.empty((N, n))
    f = np.zeros((N, 3))
    nt = np.zeros((N, 3))
    for i in range(n - 1, -1, -1):
        if i < n - 1:
            Rp, p = params.R_parent[i + 1], params.p_parent[i + 1]
            c, s = cq[:, i + 1], sq[:, i + 1]
            # child vectors into frame i: R = Rp Rz(q_{i+1})
            fz = np.stack([c * f[:, 0] - s * f[:, 1], s * f[:, 0] + c * f[:, 1], f[:, 2]], 1) @ Rp.T
            nz = np.stack([c * nt[:, 0] - s * nt[:, 1], s * nt[:, 0] + c * nt[:, 1], nt[:, 2]], 1) @ Rp.T
            f_next, n_next = fz, nz - _cross_c(fz, p)  # p x f = -(f x p)
        else:
            f_next, n_next = 0.0, 0.0
        f = F[i] + f_next
        nt = Nm[i] - _cross_c(F[i], params.com[i]) + n_next
        tau[:, i] = nt[:, 2] + params.armature[i] * qdd[:, i]
    return tau.reshape(shape)


def inverse_dynamics(cell, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, payload: bool = True) -> np.ndarray:
    """Joint torques (..., 6) of the cell's arm, with or without the scanner payload."""
    return rnea(cell.rnea if payload else cell.rnea_bare, q, qd, qdd)
