"""The cell model: loaded once, immutable (like ``pinocchio.Model``); per-use state lives in a Workspace.

``CellModel`` holds the robot description, the Pinocchio models (with and without the scanner
payload), the geometry, the workpiece and the limits. ``Workspace`` holds the Pinocchio Data and
the FCL objects that queries mutate; make one per thread or request with :meth:`CellModel.workspace`.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from scancell.cell import workpiece as workpieces
from scancell.cell.config import CellConfig, RobotDescription, load_cell, load_robot, parse_cell
from scancell.cell.description import build_urdf
from scancell.cell.errors import CellConfigError
from scancell.cell.limits import JointLimits
from scancell.cell.workpiece import Workpiece

JOINT_NAMES = ("joint1", "joint2", "joint3", "joint4", "joint5", "joint6")


@dataclass(frozen=True, eq=False)
class CellModel:
    """Everything constant about a cell. Do not mutate the Pinocchio objects it holds."""

    config: CellConfig
    robot: RobotDescription
    urdf: str
    pin_model: pin.Model          # arm + scanner payload (fixed bodies merged into link6)
    pin_model_bare: pin.Model     # arm only
    pin_geometry: pin.GeometryModel
    flange_frame: int
    tcp_frame: int
    workpiece: Workpiece
    limits_vendor: JointLimits
    limits_paper: JointLimits
    rnea: Any = None             # cell.dynamics.RneaParams of pin_model
    rnea_bare: Any = None
    _scene: Any = field(default=None, repr=False)

    @property
    def cell_id(self) -> str:
        return self.config.cell_id

    @property
    def X_WB(self) -> np.ndarray:
        return self.config.X_WB

    @property
    def X_FT(self) -> np.ndarray:
        return self.config.scanner.X_FT

    @property
    def X_WP(self) -> np.ndarray:
        return self.config.X_WP

    @property
    def joint_names(self) -> tuple[str, ...]:
        return JOINT_NAMES

    @property
    def default_limits(self) -> JointLimits:
        return self.limits_paper if self.config.default_limits == "paper" else self.limits_vendor

    @property
    def scene(self):
        """The static collision scene description (robot capsules, scanner, environment)."""
        return self._scene

    def workspace(self) -> Workspace:
        return Workspace(self)


class Workspace:
    """Mutable per-use state for one thread: Pinocchio Data, coal and FCL collision objects."""

    def __init__(self, model: CellModel) -> None:
        from scancell.cell.collision import CoalWorkspace

        self.model = model
        self.data = model.pin_model.createData()
        self.data_bare = model.pin_model_bare.createData()
        self.collision = CoalWorkspace(model.scene)


def _pin_model(urdf: str, X_WB: np.ndarray) -> pin.Model:
    m = pin.buildModelFromXML(urdf)
    # Gravity is along -z of world; express it in the base frame.
    g_B = X_WB[:3, :3].T @ np.array([0.0, 0.0, -9.81])
    m.gravity = pin.Motion(g_B, np.zeros(3))
    return m


def build(config: CellConfig) -> CellModel:
    """Build the immutable cell model from a validated cell config."""
    from scancell.cell.collision import SceneSpec
    from scancell.cell.dynamics import RneaParams
    from scancell.cell.kinematics import check_ik_table

    robot = load_robot(config.robot_description)
    urdf = build_urdf(robot, config.scanner)
    model = _pin_model(urdf, config.X_WB)
    bare = _pin_model(build_urdf(robot, None), config.X_WB)
    names = tuple(model.names[1:])
    if names != JOINT_NAMES:
        raise CellConfigError("joints", f"expected joints {JOINT_NAMES}, the URDF has {names}", robot.source)
    geom = pin.buildGeomFromUrdfString(model, urdf, pin.GeometryType.COLLISION)
    wp = workpieces.load(config.workpiece_source, config.workpiece_scale)
    cell = CellModel(
        config=config, robot=robot, urdf=urdf, pin_model=model, pin_model_bare=bare, pin_geometry=geom,
        flange_frame=model.getFrameId("flange"), tcp_frame=model.getFrameId("tcp"), workpiece=wp,
        limits_vendor=JointLimits.vendor(robot), limits_paper=JointLimits.paper(robot),
        rnea=RneaParams.from_pinocchio(model), rnea_bare=RneaParams.from_pinocchio(bare),
    )
    check_ik_table(cell)
    object.__setattr__(cell, "_scene", SceneSpec.from_cell(cell))
    return cell


def load(path: Path | str | None = None) -> CellModel:
    """Load a cell YAML (the default cell when None) and build its model."""
    return build(load_cell(path))


def from_document(doc: dict, source: str = "<memory>", base_dir: Path | None = None) -> CellModel:
    return build(parse_cell(doc, source, base_dir))


def with_workpiece(cell: CellModel, source: str | None = None, X_WP: dict | None = None,
                   scale: float | None = None) -> CellModel:
    """The cell with another workpiece (``builtin:<name>`` or a mesh path), pose or scale; a relative
    mesh path resolves against the cell file's folder, as in the cell file itself. Returns ``cell``
    itself when nothing changes."""
    doc = dict(cell.config.raw)
    wp = dict(doc["workpiece"])
    if source is not None:
        wp["source"] = source
    if X_WP is not None:
        wp["X_WP"] = X_WP
    if scale is not None:
        wp["scale"] = scale           # the whole factor: it replaces units and scale
        wp.pop("units", None)
    if wp == doc["workpiece"]:
        return cell
    doc["workpiece"] = wp
    src = cell.config.source
    base = Path(src).parent if src and not src.startswith("<") else None
    return from_document(doc, src, base)
