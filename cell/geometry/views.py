"""Face groups of a scan region and the directions each is scanned from (view planning).

A scan region is one or more *face groups*: the workpiece triangles a pass set is planned for
together, each with its outward mean normal. ``faces`` in a task chooses them:

- ``"top"``: the triangles whose normal lies within ``max_normal_angle_deg`` of the workpiece +z
  (one group, scanned from above: the behaviour of single-view tasks);
- ``"all_visible"``: the part cut into the workpiece-frame axis groups ``+z``, ``+x``, ``-x``,
  ``+y``, ``-y`` by nearest axis (each triangle in exactly one; ``-z`` faces the table and is left
  out);
- a list of groups: an axis name (``"+x"``: that axis's cell of the same partition), a named mesh
  group of the workpiece, ``"top"`` (as above, unless the mesh names a group of its own so), or
  ``{"name", "normal": [x, y, z] (workpiece frame), "max_normal_angle_deg"}``.
  A triangle belongs to the first group that claims it. A named group facing all round (a
  housing's ``walls``) is clustered by normal into one group per axis (``walls+x``, ...).

Each group has candidate *views*: the direction ``z_W`` from the surface towards the scanner (the
laser axis reversed) that its raster is laid out across, and the rotation ``R_W`` that takes the
group's footprint normals into that view (identity when the view is the group's own normal). A
side group (its normal more than 60 degrees from +z) is offered its own normal and that normal
raised towards +z by ``SIDE_ELEVATIONS_DEG``: looking slightly down at a wall keeps the scanner
body and the wrist off the table; the set cover over all candidate passes decides which is used.
A group facing straight down (a bottom on the table) has only its own normal, which looks into the
table: its samples are not visible, and it is reported ``occluded``."""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from scancell.schemas.errors import ErrorCode, PlanError

if TYPE_CHECKING:
    from scancell.cell.model import CellModel


AXES = {"+z": (0.0, 0.0, 1.0), "+x": (1.0, 0.0, 0.0), "-x": (-1.0, 0.0, 0.0), "+y": (0.0, 1.0, 0.0),
        "-y": (0.0, -1.0, 0.0), "-z": (0.0, 0.0, -1.0)}
ALL_VISIBLE = ("+z", "+x", "-x", "+y", "-y")
SIDE_ANGLE_DEG = 60.0          # a group whose normal is farther than this from +z is a side group
SPLIT_ANGLE_DEG = 75.0         # a named group whose normals spread wider is split by nearest axis
SIDE_ELEVATIONS_DEG = (30.0, 55.0)  # extra views of a side group: its normal raised towards +z by these
AWAY_TILT_DEG = 20.0           # extra views of a group beside a fixture: its normal leant away from the fixture
AWAY_REACH_M = 0.12            # ... over the part of the group within this of the fixture (in the table plane)
AWAY_YAW_DEG = 35.0            # extra views of a side group facing a fixture: its normal turned aside by this
AWAY_FRONT_M = 0.45            # ... when the fixture stands within this in front of it (the standoff and the body)


@dataclass(frozen=True)
class View:
    """One direction a face group is scanned from: ``z_W`` (3,) from the surface towards the
    scanner; ``R_W`` (3, 3) rotates the group's footprint normals into the view; ``R_WV`` (3, 3) the
    view frame (z = ``z_W``; x horizontal where it can be, else the workpiece x)."""

    z_W: np.ndarray
    R_W: np.ndarray
    R_WV: np.ndarray
    elevation_deg: float = 0.0
    away_from: str = ""                              # a fixture this view leans away from ...
    near_xy_W: tuple | None = None                   # ... scanning only what lies in ((x0, y0), (x1, y1)) world
    raster_W: np.ndarray | None = None               # ... along this direction (the fixture's long axis)


@dataclass(frozen=True)
class FaceGroup:
    """``triangles`` (F,) bool over the workpiece's triangles; ``normal_W`` (3,) their area-weighted
    outward mean normal; ``max_angle_deg`` the largest angle between a member's normal and it;
    ``views`` the candidate views; ``own_frame`` for the top (``"top"``), scanned in the workpiece
    frame and held to the task's ``max_normal_angle_deg``, as single-view tasks always were."""

    name: str
    triangles: np.ndarray
    normal_W: np.ndarray
    max_angle_deg: float
    views: tuple
    own_frame: bool = False


def view_frame(z_W: np.ndarray, R_WP: np.ndarray) -> np.ndarray:
    """(3, 3) a right-handed frame with z along ``z_W``: x is the workpiece x when the view is
    nearly the workpiece z (so a top view is the workpiece frame itself), else horizontal
    (workpiece z cross the view), so a wall's raster lines run level."""
    z = np.asarray(z_W, float) / np.linalg.norm(z_W)
    ref = R_WP[:, 0] if abs(z @ R_WP[:, 2]) > 0.9 else np.cross(R_WP[:, 2], z)
    x = ref - (ref @ z) * z
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def _rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(3, 3) the smallest rotation taking unit vector a to unit vector b."""
    v, c = np.cross(a, b), float(a @ b)
    if np.linalg.norm(v) < 1e-12:
        return np.eye(3)
    K = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + K + K @ K / (1.0 + c)


def _views(normal_W: np.ndarray, R_WP: np.ndarray, own_frame: bool) -> tuple:
    z_P = R_WP[:, 2]
    if own_frame:
        return (View(z_P.copy(), np.eye(3), R_WP.copy()),)
    out = [View(normal_W, np.eye(3), view_frame(normal_W, R_WP))]
    tilt = np.degrees(np.arccos(np.clip(normal_W @ z_P, -1.0, 1.0)))
    horiz = normal_W - (normal_W @ z_P) * z_P
    if tilt > SIDE_ANGLE_DEG and np.linalg.norm(horiz) > 1e-6:   # a group facing straight down has no side to rise from
        horiz /= np.linalg.norm(horiz)
        for e in SIDE_ELEVATIONS_DEG:
            z = np.cos(np.radians(e)) * horiz + np.sin(np.radians(e)) * z_P
            if z @ normal_W < np.cos(np.radians(80.0)):
                continue
            out.append(View(z, _rotation(normal_W, z), view_frame(z, R_WP), float(e)))
    return tuple(out)


def _away_views(cell: CellModel, normal_W: np.ndarray, R_WP: np.ndarray, points_W: np.ndarray) -> list[View]:
    """Views of an upward group beside a fixture that rises above it: its normal leant by
    ``AWAY_TILT_DEG`` to either side of the fixture, about the fixture's long horizontal axis, each
    for the group's part within ``AWAY_REACH_M`` of it. Leaning away keeps the scanner body clear of
    the fixture while the laser still reaches the surface next to it (a vertical view loses a strip
    the width of the body's half there)."""
    out: list[View] = []
    if not len(points_W):
        return out
    lo_g, hi_g = points_W.min(axis=0), points_W.max(axis=0)
    for f in cell.config.fixtures:
        c, h = np.asarray(f.center, float), np.asarray(f.size, float) / 2.0
        if c[2] + h[2] <= hi_g[2]:
            continue                                   # it does not rise above the group
        if np.any(c[:2] + h[:2] + AWAY_REACH_M < lo_g[:2]) or np.any(c[:2] - h[:2] - AWAY_REACH_M > hi_g[:2]):
            continue                                   # too far from the group to be in its way
        axis = np.array([1.0, 0.0, 0.0]) if h[0] >= h[1] else np.array([0.0, 1.0, 0.0])
        across = np.cross([0.0, 0.0, 1.0], axis)
        k = int(np.argmax(np.abs(across[:2])))         # the table-plane coordinate across the fixture
        j = 1 - k
        t = np.radians(AWAY_TILT_DEG)
        for side in (-1.0, 1.0):
            z = np.cos(t) * normal_W + side * np.sin(t) * across
            z /= np.linalg.norm(z)
            # what lies on this side of the fixture, within the reach: from its middle outwards
            edge = c[k] + side * np.sign(across[k]) * (h[k] + AWAY_REACH_M)
            box_lo, box_hi = np.zeros(2), np.zeros(2)
            box_lo[k], box_hi[k] = min(c[k], edge), max(c[k], edge)
            box_lo[j], box_hi[j] = c[j] - h[j] - AWAY_REACH_M, c[j] + h[j] + AWAY_REACH_M
            out.append(View(z, _rotation(normal_W, z), view_frame(z, R_WP), 0.0, f.name,
                            (tuple(float(v) for v in box_lo), tuple(float(v) for v in box_hi)), axis.copy()))
    return out


def _wall_away_views(cell: CellModel, normal_W: np.ndarray, R_WP: np.ndarray, points_W: np.ndarray) -> list[View]:
    """Views of a side group (a wall) facing a fixture that stands in front of it (within
    ``AWAY_FRONT_M`` along its normal and across from it): its normal turned by ``AWAY_YAW_DEG``
    about the vertical to either side, level and at the first side elevation, so the scanner stands
    beside the fixture instead of in front of it (a view along the normal puts the body against it:
    the housing's wall facing the clamp bridge lost 23 % to it)."""
    out: list[View] = []
    z_P = R_WP[:, 2]
    horiz = normal_W - (normal_W @ z_P) * z_P
    if not len(points_W) or np.linalg.norm(horiz) < 1e-6:
        return out
    horiz /= np.linalg.norm(horiz)
    lateral = np.cross(z_P, horiz)
    mid = points_W.mean(axis=0)
    span = (points_W - mid) @ lateral
    for f in cell.config.fixtures:
        c, h = np.asarray(f.center, float), np.asarray(f.size, float) / 2.0
        corners = c + h * np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], float)
        front, across = (corners - mid) @ horiz, (corners - mid) @ lateral
        if front.max() <= 0.0 or front.min() > AWAY_FRONT_M:
            continue                                   # behind the wall, or too far in front to be in the way
        if across.max() < span.min() - AWAY_REACH_M or across.min() > span.max() + AWAY_REACH_M:
            continue                                   # beside it, not in front
        yaw = np.radians(AWAY_YAW_DEG)
        for side in (-1.0, 1.0):
            turned = np.cos(yaw) * horiz + side * np.sin(yaw) * lateral
            for e in (0.0, SIDE_ELEVATIONS_DEG[0]):
                z = np.cos(np.radians(e)) * turned + np.sin(np.radians(e)) * z_P
                if z @ normal_W < np.cos(np.radians(80.0)):
                    continue
                out.append(View(z, _rotation(normal_W, z), view_frame(z, R_WP), float(e), f.name))
    return out


def _field(i: int | None = None) -> str:
    return "waypoints.scan.region.faces" + ("" if i is None else f"[{i}]")


def face_groups(cell: CellModel, spec, V_W: np.ndarray, T: np.ndarray, normals_W: np.ndarray, area: np.ndarray) -> list:
    """The face groups of ``spec.faces`` over the workpiece mesh (vertices ``V_W`` (V, 3) in world,
    triangles ``T`` (F, 3), their unit ``normals_W`` (F, 3) and ``area`` (F,)); groups without area
    are left out. Raises INVALID_REQUEST for an unknown group name."""
    R_WP = cell.X_WP[:3, :3]
    faces = spec.faces
    n_P = normals_W @ R_WP
    nearest = np.argmax(n_P @ np.array([AXES[k] for k in AXES]).T, axis=1)
    axis_index = {k: i for i, k in enumerate(AXES)}
    claimed = np.zeros(len(T), bool)
    items: list = []
    top = ("top", n_P[:, 2] >= np.cos(np.radians(spec.max_normal_angle_deg)), float(spec.max_normal_angle_deg), True)
    if faces == "top":
        items.append(top)
    else:
        entries = ALL_VISIBLE if faces == "all_visible" else tuple(faces)
        named = getattr(cell.workpiece, "groups", None) or {}
        for i, e in enumerate(entries):
            field = _field(None if faces == "all_visible" else i)
            if isinstance(e, dict):
                n = np.asarray(e["normal"], float)
                if not np.all(np.isfinite(n)) or np.linalg.norm(n) < 1e-9:
                    raise PlanError(ErrorCode.INVALID_REQUEST, f"{field}.normal must be a non-zero direction",
                                    {"field": f"{field}.normal"})
                n = n / np.linalg.norm(n)
                ang = float(e.get("max_normal_angle_deg", spec.max_normal_angle_deg))
                member = n_P @ n >= np.cos(np.radians(ang))
                items.append((str(e.get("name") or f"normal_{i}"), member, None, False))
            elif e == "top" and "top" not in named:
                items.append(top)
            elif e in AXES:
                items.append((e, nearest == axis_index[e], None, False))
            elif e in named:
                member = np.zeros(len(T), bool)
                member[np.asarray(named[e], int)] = True
                items.append((e, member, None, False))
            else:
                known = ["top", *sorted(AXES), *sorted(named)]
                raise PlanError(ErrorCode.INVALID_REQUEST, f"{field}: '{e}' is neither an axis group nor a face group "
                                f"of the workpiece; known: {known}, or give {{'normal': [x, y, z]}}",
                                {"field": field, "known": known})
    names = [it[0] for it in items]
    for i, name in enumerate(names):
        if name in names[:i]:
            raise PlanError(ErrorCode.INVALID_REQUEST, f"{_field(i)}: the face group name '{name}' is given twice; "
                            "every group needs its own name (its coverage is reported by name)",
                            {"field": _field(i)})
    groups = []
    for name, member, max_angle, own in items:
        member = member & ~claimed & (area > 0)
        claimed |= member
        normal, spread = _mean_normal(member, normals_W, area)
        if normal is None:
            continue
        if max_angle is None and spread > SPLIT_ANGLE_DEG:      # faces all round (a named "walls"): one group per axis
            for k, axis in enumerate(AXES):
                sub = member & (nearest == k)
                n_sub, spread_sub = _mean_normal(sub, normals_W, area)
                if n_sub is not None:
                    groups.append(FaceGroup(f"{name}{axis}", sub, n_sub, spread_sub,
                                            _views(n_sub, R_WP, False) + _beside(cell, n_sub, R_WP, V_W[T[sub]])))
            continue
        views = _views(normal, R_WP, own) + _beside(cell, normal, R_WP, V_W[T[member]])
        groups.append(FaceGroup(name, member, normal, spread if max_angle is None else max_angle, views, own))
    return groups


def _beside(cell: CellModel, normal_W: np.ndarray, R_WP: np.ndarray, tri_W: np.ndarray) -> tuple:
    """The extra views of a group beside a fixture (its triangles' corners ``tri_W`` (F, 3, 3)):
    leant away from it for an upward group, turned aside for a wall facing it."""
    P = tri_W.reshape(-1, 3)
    if np.degrees(np.arccos(np.clip(normal_W @ R_WP[:, 2], -1.0, 1.0))) <= SIDE_ANGLE_DEG:
        return tuple(_away_views(cell, normal_W, R_WP, P))
    return tuple(_wall_away_views(cell, normal_W, R_WP, P))


def _mean_normal(member: np.ndarray, normals_W: np.ndarray, area: np.ndarray) -> tuple:
    """(area-weighted mean unit normal (3,) or None when ``member`` is empty, largest angle of a
    member's normal from it in degrees)."""
    if not member.any():
        return None, 0.0
    m = (normals_W[member] * area[member, None]).sum(axis=0)
    if np.linalg.norm(m) < 1e-12 * area[member].sum():
        return np.array([0.0, 0.0, 1.0]), 180.0
    normal = m / np.linalg.norm(m)
    return normal, float(np.degrees(np.arccos(np.clip((normals_W[member] @ normal).min(), -1.0, 1.0))))
