"""Homogeneous transforms and the wire pose format ``{"position", "quaternion": [x, y, z, w]}``.

A transform ``X_AB`` is a (4, 4) array: frame B expressed in frame A (Drake's monogram notation).
"""
from __future__ import annotations

import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation


def make(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    """(4, 4) transform from a (3, 3) rotation and a (3,) translation."""
    X = np.eye(4)
    X[:3, :3] = R
    X[:3, 3] = p
    return X


def inverse(X: np.ndarray) -> np.ndarray:
    """Inverse of a (..., 4, 4) rigid transform."""
    R = X[..., :3, :3]
    p = X[..., :3, 3]
    out = np.zeros_like(X)
    Rt = np.swapaxes(R, -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, p)
    out[..., 3, 3] = 1.0
    return out


def from_pose(pose: dict) -> np.ndarray:
    """(4, 4) transform from a wire pose; the quaternion is normalised (it must not be zero)."""
    q = np.asarray(pose["quaternion"], dtype=float)
    n = np.linalg.norm(q)
    if not np.isfinite(n) or n < 1e-9:
        raise ValueError("quaternion must be a non-zero [x, y, z, w]")
    return make(Rotation.from_quat(q / n).as_matrix(), np.asarray(pose["position"], dtype=float))


def to_pose(X: np.ndarray) -> dict:
    """Wire pose of a (4, 4) transform, quaternion with w >= 0."""
    q = Rotation.from_matrix(X[:3, :3]).as_quat()
    if q[3] < 0:
        q = -q
    return {"position": [float(v) for v in X[:3, 3]], "quaternion": [float(v) for v in q]}


def rpy_matrix(rpy: np.ndarray) -> np.ndarray:
    """URDF fixed-axis roll-pitch-yaw: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    return Rotation.from_euler("xyz", rpy).as_matrix()


def frozen(a: npt.ArrayLike) -> np.ndarray:
    """A read-only copy, for arrays held by immutable models."""
    b = np.array(a, dtype=float)
    b.setflags(write=False)
    return b


def pose_error(X_a: np.ndarray, X_b: np.ndarray) -> tuple[float, float]:
    """(position error m, rotation angle error rad) between two (4, 4) transforms; the angle from the
    skew and symmetric parts together (arccos alone loses half the digits near 0)."""
    dp, dr = pose_errors(X_a, X_b)
    return float(dp), float(dr)


def pose_errors(X_a: np.ndarray, X_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`pose_error` over broadcast stacks (..., 4, 4): position errors (m) and rotation angles (rad)."""
    dp = np.linalg.norm(X_a[..., :3, 3] - X_b[..., :3, 3], axis=-1)
    dR = np.swapaxes(X_a[..., :3, :3], -1, -2) @ X_b[..., :3, :3]
    c = np.clip((np.trace(dR, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    s = np.linalg.norm(np.stack([dR[..., 2, 1] - dR[..., 1, 2], dR[..., 0, 2] - dR[..., 2, 0],
                                 dR[..., 1, 0] - dR[..., 0, 1]], axis=-1), axis=-1) / 2.0
    return dp, np.arctan2(s, c)
