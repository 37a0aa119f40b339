"""The project's URDF of the arm and its scanner, generated from ``cell/robots/*.yaml`` and the cell.

Capsules (not in URDF) are written as a cylinder and two spheres, their exact union.
"""
from __future__ import annotations

import warnings
from xml.sax.saxutils import quoteattr

import numpy as np
from scipy.spatial.transform import Rotation

from scancell.cell import transforms as tf
from scancell.cell.config import Capsule, RobotDescription, ScannerSpec


def _f(v) -> str:
    return " ".join(repr(float(x)) for x in np.atleast_1d(v))


def _origin(X: np.ndarray, rpy=None) -> str:
    if rpy is None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # gimbal lock still yields an exact rotation
            rpy = Rotation.from_matrix(X[:3, :3]).as_euler("xyz")
    return f'<origin xyz="{_f(X[:3, 3])}" rpy="{_f(rpy)}"/>'


def _capsule_xml(c: Capsule) -> str:
    axis = c.p1 - c.p0
    length = float(np.linalg.norm(axis))
    mid = (c.p0 + c.p1) / 2.0
    out = []
    if length > 1e-9:
        R = Rotation.align_vectors([axis / length], [[0.0, 0.0, 1.0]])[0].as_matrix()
        cyl = f'<geometry><cylinder radius="{float(c.radius)!r}" length="{length!r}"/></geometry>'
        out.append(f"{_origin(tf.make(R, mid))}{cyl}")
    for p in (c.p0, c.p1):
        out.append(f'{_origin(tf.make(np.eye(3), p))}<geometry><sphere radius="{float(c.radius)!r}"/></geometry>')
    return "".join(f"<collision>{g}</collision><visual>{g}</visual>" for g in out)


def _inertial(mass: float, com, inertia) -> str:
    ixx, iyy, izz, ixy, ixz, iyz = (float(v) for v in inertia)
    return (f'<inertial><origin xyz="{_f(com)}" rpy="0 0 0"/><mass value="{float(mass)!r}"/>'
            f'<inertia ixx="{ixx!r}" ixy="{ixy!r}" ixz="{ixz!r}" iyy="{iyy!r}" iyz="{iyz!r}" izz="{izz!r}"/></inertial>')


def box_inertia(mass: float, size) -> list[float]:
    """[ixx, iyy, izz, ixy, ixz, iyz] of a solid box about its centre."""
    x, y, z = size
    return [mass * (y * y + z * z) / 12, mass * (x * x + z * z) / 12, mass * (x * x + y * y) / 12, 0.0, 0.0, 0.0]


def build_urdf(robot: RobotDescription, scanner: ScannerSpec | None) -> str:
    """URDF text of the arm, a ``flange`` frame and, if given, the scanner body and ``tcp`` frame."""
    caps: dict[str, list[Capsule]] = {}
    for c in robot.capsules:
        caps.setdefault(c.link, []).append(c)
    parts = [f'<?xml version="1.0"?>\n<robot name={quoteattr(robot.name)}>']
    link_names = [robot.base_link] + [j.child for j in robot.joints]
    for name in link_names:
        inert = robot.links[name]
        geom = "".join(_capsule_xml(c) for c in caps.get(name, []))
        parts.append(f'<link name="{name}">{_inertial(inert["mass"], inert["com"], inert["inertia"])}{geom}</link>')
    lo, hi = robot.position_rad[:, 0], robot.position_rad[:, 1]
    for i, j in enumerate(robot.joints):
        X = tf.make(tf.rpy_matrix(j.rpy), j.xyz)
        parts.append(
            f'<joint name="{j.name}" type="revolute"><parent link="{j.parent}"/><child link="{j.child}"/>'
            f'{_origin(X, j.rpy)}<axis xyz="0 0 1"/>'
            f'<limit lower="{float(lo[i])!r}" upper="{float(hi[i])!r}" effort="{float(robot.effort_nm[i])!r}" '
            f'velocity="{float(robot.velocity_rad_s[i])!r}"/></joint>')
    parts.append('<link name="flange"/>')
    parts.append(f'<joint name="flange_fixed" type="fixed"><parent link="{robot.flange_link}"/><child link="flange"/>'
                 f'{_origin(np.eye(4))}</joint>')
    if scanner is not None:
        box = f'<geometry><box size="{_f(scanner.body_size)}"/></geometry>'
        body = f"{_origin(tf.make(np.eye(3), scanner.body_center))}{box}"
        parts.append(f'<link name="scanner">{_inertial(scanner.mass_kg, scanner.body_center, box_inertia(scanner.mass_kg, scanner.body_size))}'
                     f"<collision>{body}</collision><visual>{body}</visual></link>")
        parts.append(f'<joint name="scanner_mount" type="fixed"><parent link="flange"/><child link="scanner"/>'
                     f"{_origin(scanner.X_FS)}</joint>")
        parts.append('<link name="tcp"/>')
        X_ST = tf.inverse(scanner.X_FS) @ scanner.X_FT
        parts.append(f'<joint name="tcp_fixed" type="fixed"><parent link="scanner"/><child link="tcp"/>{_origin(X_ST)}</joint>')
    parts.append("</robot>\n")
    return "\n".join(parts)
