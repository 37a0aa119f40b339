"""Cell and robot description files: loading, validation, typed immutable views.

A bad file raises :class:`cell.errors.CellConfigError` naming the dotted field and the problem.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, replace
from functools import cache
from importlib import resources
from pathlib import Path

import jsonschema
import numpy as np
import yaml

from scancell.cell import transforms as tf
from scancell.cell.errors import CellConfigError
from scancell.cell.units import parse_angle

CELL_DIR = Path(__file__).resolve().parent
DEFAULT_CELL = CELL_DIR / "cells" / "default.yaml"
ROBOT_DIR = CELL_DIR / "robots"


@cache
def schema(name: str) -> dict:
    """A JSON Schema shipped in the ``schemas`` package (read once; do not modify it)."""
    return json.loads(resources.files("scancell.schemas").joinpath(f"{name}.schema.json").read_text())


def field_path(path) -> str:
    """A JSON Schema error's path as a dotted field name (``waypoints.joints[2]``; ``(root)``)."""
    out = ""
    for part in path:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "(root)"


def validate(document: object, schema_name: str, source: str = "") -> None:
    """Validate against a shipped schema; the first error (by path) becomes a CellConfigError."""
    validator = jsonschema.Draft202012Validator(schema(schema_name))
    errors = sorted(validator.iter_errors(document), key=lambda e: list(map(str, e.absolute_path)))
    if errors:
        e = errors[0]
        raise CellConfigError(field_path(e.absolute_path), e.message, source)


def read_yaml(path: Path) -> dict:
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise CellConfigError("(file)", f"cannot read {path}: {exc.strerror}", str(path)) from exc
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise CellConfigError("(file)", f"not valid YAML: {exc}", str(path)) from exc
    if not isinstance(doc, dict):
        raise CellConfigError("(root)", "expected a mapping at the top level", str(path))
    return doc


@dataclass(frozen=True)
class ScannerSpec:
    """Laser line profiler mounted on the flange (frames S: scanner body, T: tcp)."""

    mass_kg: float
    X_FS: np.ndarray            # (4, 4) scanner body frame in flange
    body_size: np.ndarray       # (3,) box edge lengths in S
    body_center: np.ndarray     # (3,) box centre in S
    X_FT: np.ndarray            # (4, 4) tcp (measuring origin, +z along the laser) in flange
    profile_rate_hz: float
    points_per_profile: int
    fan_angle_deg: float
    measuring_range_m: tuple[float, float]
    standoff_m: float
    sigma_at_near_m: float
    sigma_at_far_m: float
    grazing_limit_deg: float


@dataclass(frozen=True)
class Fixture:
    name: str
    center: np.ndarray  # (3,) world
    size: np.ndarray    # (3,)


@dataclass(frozen=True)
class OptimizerConfig:
    """Default optimiser settings for a cell's tasks (a task's ``optimizer`` overrides them)."""

    algorithm: str = "nsga2"                        # nsga2 | weighted
    population: int = 40
    generations: int = 50
    seed: int = 1
    weights: tuple[float, float, float] = (0.2, 0.3, 0.5)   # the weighted method's (time, jerk, energy)
    # the operators: the paper's (crossover 0.8 per mating, mutation 0.05 per variable; GWO 10 x 10)
    crossover: float = 0.8
    mutation: float = 0.05
    weighted_solver: str = "gwo"                   # gwo | de (pymoo's differential evolution)
    gwo_agents: int = 10
    gwo_iterations: int = 10
    de_population: int = 50
    de_generations: int = 100

    def merged(self, overrides: dict | None) -> OptimizerConfig:
        """These settings with a task's ``optimizer`` section applied."""
        if not overrides:
            return self
        d = {k: v for k, v in overrides.items() if k in self.__dataclass_fields__}
        if "weights" in d:
            d["weights"] = tuple(float(w) for w in d["weights"])
        return replace(self, **d)


@dataclass(frozen=True)
class PlanningConfig:
    """Path planning and optimisation settings of a cell: the one place their defaults live
    (``planning`` in the cell YAML; ``schemas/cell.schema.json`` documents each)."""

    rrt_time_budget_s: float = 5.0                   # per transition, wall clock: an upper bound only
    rrt_max_iterations: int = 500                    # RRT* iterations per sampling box at most
    rrt_converge_iterations: int = 200               # ... and stops when its path has not shortened
    rrt_converge_ratio: float = 0.02                 # by this fraction for that many iterations
    rrt_seed: int = 1                                # OMPL's sampling seed: the same task plans the same
    rrt_box_pads_rad: tuple[float, ...] = (0.4, 0.9, 1.6)
    rrt_range_rad: float = 0.3
    motion_resolution_rad: float = 0.03              # OMPL motion validation step
    planning_slack_m: float = 0.01                   # RRT* keeps margin + slack from obstacles
    max_via_step_rad: float = 0.25                   # transitions are densified to this joint step
    arm_state_max_age_s: float = 2.0                 # a joint state older than this is not where the arm is
    arm_rest_wait_s: float = 10.0                    # while the arm moves, wait this long for it to rest
    start_tolerance_rad: float = 1e-3                # a plan starts where the arm is within this, per joint
    selection_lifetime_s: float = 300.0              # a signed selection expires at most this long after it is made
    trajectory_lifetime_s: float = 120.0             # the robot refuses to start a trajectory older than this
    clock_skew_s: float = 5.0                        # how far ahead of the receiver's clock a stamp may be
    adapt_max_translation_m: float = 0.010           # a stored plan is adapted to a part moved at most this far
    adapt_max_rotation_deg: float = 3.0              # ... and turned at most this far; beyond, planned afresh
    optimizer: OptimizerConfig = OptimizerConfig()

    @staticmethod
    def from_doc(doc: dict | None) -> PlanningConfig:
        d = dict(doc or {})
        opt = OptimizerConfig().merged(d.pop("optimizer", None))
        if "rrt_box_pads_rad" in d:
            d["rrt_box_pads_rad"] = tuple(float(v) for v in d["rrt_box_pads_rad"])
        return PlanningConfig(optimizer=opt, **d)


@dataclass(frozen=True)
class ControllerConfig:
    """The arm's controller (``robot.controller`` of the cell file). ``sim``: scancell's simulated EC66
    on Zenoh; ``elite``: an Elite EC controller through its own protocol (JSON-RPC on ``cmd_port``, the
    monitor stream on ``monitor_port``), driven by ``scancell robot ec66``. The streaming figures are
    transparent transmission's: a point every ``period_ms``, the controller's ``lookahead_ms`` and
    ``smoothness``; the adapter keeps ``stream_ahead_s`` of points buffered, calls the link lost after
    ``monitor_timeout_periods`` monitor periods without a packet, starts a trajectory only within
    ``start_tol_rad`` of the measured joints and calls it done within ``done_tol_rad`` of its end."""

    kind: str = "sim"
    host: str = "192.168.1.200"
    cmd_port: int = 8055
    monitor_port: int = 8056
    period_ms: int = 8
    lookahead_ms: int = 200
    smoothness: float = 0.1
    stream_ahead_s: float = 0.5
    monitor_timeout_periods: int = 3
    start_tol_rad: float = 1e-3
    done_tol_rad: float = 1e-3

    @staticmethod
    def from_doc(doc: dict | None) -> ControllerConfig:
        return ControllerConfig(**(doc or {}))


@dataclass(frozen=True)
class CellConfig:
    """The validated contents of a cell YAML file."""

    cell_id: str
    robot_description: str
    X_WB: np.ndarray
    default_limits: str
    table_center_xy: np.ndarray
    table_size: np.ndarray
    table_top_z: float
    workpiece_source: str
    workpiece_scale: float
    X_WP: np.ndarray
    fixtures: tuple[Fixture, ...]
    scanner: ScannerSpec
    collision_margin_m: float
    source: str
    raw: dict
    planning: PlanningConfig = PlanningConfig()
    controller: ControllerConfig = ControllerConfig()
    trust: dict | None = None        # public keys ({planner, operators}); None: an open cell


def _pose(doc: dict, field: str, source: str) -> np.ndarray:
    try:
        return tf.frozen(tf.from_pose(doc))
    except ValueError as exc:
        raise CellConfigError(field, str(exc), source) from exc


def parse_cell(doc: dict, source: str = "<memory>", base_dir: Path | None = None) -> CellConfig:
    """Validate a cell document (schema, then semantics) and return its typed view."""
    validate(doc, "cell", source)
    s = doc["scanner"]
    near, far = s["measuring_range_m"]
    if not near < far:
        raise CellConfigError("scanner.measuring_range_m", f"near ({near}) must be less than far ({far})", source)
    if not near <= s["standoff_m"] <= far:
        raise CellConfigError("scanner.standoff_m",
                              f"{s['standoff_m']} m lies outside the measuring range [{near}, {far}] m", source)
    noise = s["noise"]
    scanner = ScannerSpec(
        mass_kg=float(s["mass_kg"]),
        X_FS=_pose(s["X_FS"], "scanner.X_FS", source),
        body_size=tf.frozen(s["body_size"]),
        body_center=tf.frozen(s["body_center"]),
        X_FT=_pose(s["X_FT"], "scanner.X_FT", source),
        profile_rate_hz=float(s["profile_rate_hz"]),
        points_per_profile=int(s["points_per_profile"]),
        fan_angle_deg=float(s["fan_angle_deg"]),
        measuring_range_m=(float(near), float(far)),
        standoff_m=float(s["standoff_m"]),
        sigma_at_near_m=float(noise["sigma_at_near_m"]),
        sigma_at_far_m=float(noise["sigma_at_far_m"]),
        grazing_limit_deg=float(noise["grazing_limit_deg"]),
    )
    robot = doc["robot"]
    if not (ROBOT_DIR / f"{robot['description']}.yaml").is_file():
        known = sorted(p.stem for p in ROBOT_DIR.glob("*.yaml"))
        raise CellConfigError("robot.description", f"unknown robot '{robot['description']}'; known: {known}", source)
    wp = doc["workpiece"]
    src = wp["source"]
    if not src.startswith("builtin:"):
        path = Path(src)
        if not path.is_absolute() and base_dir is not None:
            path = base_dir / path
        if path.suffix.lower() not in (".stl", ".ply", ".obj"):
            raise CellConfigError("workpiece.source", f"'{src}' is neither builtin:<name> nor an .stl/.ply/.obj mesh",
                                  source)
        if not path.is_file():
            raise CellConfigError("workpiece.source", f"mesh file '{path}' does not exist", source)
        src = str(path)
    names = [f["name"] for f in doc.get("fixtures", [])]
    if len(set(names)) != len(names):
        raise CellConfigError("fixtures", f"fixture names must be unique, got {names}", source)
    fixtures = tuple(Fixture(f["name"], tf.frozen(f["center"]), tf.frozen(f["size"])) for f in doc.get("fixtures", []))
    table = doc["table"]
    return CellConfig(
        cell_id=doc["cell_id"],
        robot_description=robot["description"],
        X_WB=_pose(robot["X_WB"], "robot.X_WB", source),
        default_limits=robot.get("limits", "vendor"),
        table_center_xy=tf.frozen(table["center_xy"]),
        table_size=tf.frozen(table["size"]),
        table_top_z=float(table["top_z"]),
        workpiece_source=src,
        workpiece_scale=float(wp.get("scale", 1.0)) * {"m": 1.0, "mm": 1e-3}[wp.get("units", "m")],
        X_WP=_pose(wp["X_WP"], "workpiece.X_WP", source),
        fixtures=fixtures,
        scanner=scanner,
        collision_margin_m=float(doc.get("collision", {}).get("margin_m", 0.01)),
        source=source,
        raw=doc,
        planning=PlanningConfig.from_doc(doc.get("planning")),
        controller=ControllerConfig.from_doc(robot.get("controller")),
        trust=doc.get("trust"),
    )


def controller_alarms() -> dict[int, str]:
    """An Elite controller's alarm codes and their texts (``cell/controllers/elite_alarms.yaml``): what the
    simulated controller raises and the text the adapter publishes with a code."""
    return {int(k): str(v) for k, v in read_yaml(CELL_DIR / "controllers" / "elite_alarms.yaml")["alarms"].items()}


def load_cell(path: Path | str | None = None) -> CellConfig:
    """Load and validate a cell YAML file (the default cell when ``path`` is None)."""
    path = Path(path) if path is not None else DEFAULT_CELL
    return parse_cell(read_yaml(path), str(path), path.parent)


@dataclass(frozen=True)
class JointSpec:
    name: str
    parent: str
    child: str
    xyz: np.ndarray  # (3,)
    rpy: np.ndarray  # (3,)


@dataclass(frozen=True)
class Capsule:
    link: str
    p0: np.ndarray  # (3,) in link frame
    p1: np.ndarray  # (3,)
    radius: float


@dataclass(frozen=True)
class DHTable:
    """Standard DH rows (alpha, a, d) and the controller-to-DH map theta = offset + sign * q."""

    rows: np.ndarray    # (6, 3)
    offset: np.ndarray  # (6,)
    sign: np.ndarray    # (6,)


@dataclass(frozen=True)
class IKRules:
    """The analytic IK's numerical rules, read by both of its implementations (``ik_rules`` in the
    robot YAML): below ``singular_sin`` of |sin q5| the wrist is singular; ``boundary`` is the slack
    of the shoulder-offset (m) and elbow-reach (cosine) tests; ``range_slack_rad`` that of the joint
    ranges; a branch counts only when its FK reproduces the pose to ``pose_tol`` (m and rad); branches
    whose distances to the reference differ by less than ``tie_rad`` are tied and ordered by slot."""

    singular_sin: float
    boundary: float
    range_slack_rad: float
    pose_tol: float
    tie_rad: float


@dataclass(frozen=True)
class RobotDescription:
    name: str
    base_link: str
    flange_link: str
    joints: tuple[JointSpec, ...]
    home_q: np.ndarray
    links: dict
    position_rad: np.ndarray        # (6, 2)
    velocity_rad_s: np.ndarray      # (6,)
    effort_nm: np.ndarray           # (6,)
    acceleration_rad_s2: np.ndarray  # (6,)
    jerk_rad_s3: np.ndarray         # (6,)
    paper_limits: dict
    dh_paper: DHTable
    dh_ik: DHTable
    ik_rules: IKRules
    capsules: tuple[Capsule, ...]
    static_links: tuple[str, ...]
    self_collision_ignored: frozenset
    motor_model: dict | None
    source: str


def _dh(doc: dict, field: str, source: str) -> DHTable:
    rows = np.array([[parse_angle(v, f"{field}.rows") for v in r] for r in doc["rows"]])
    if rows.shape != (6, 3):
        raise CellConfigError(f"{field}.rows", f"expected 6 rows of [alpha, a, d], got shape {rows.shape}", source)
    return DHTable(tf.frozen(rows), tf.frozen([parse_angle(v, f"{field}.offset_rad") for v in doc["offset_rad"]]),
                   tf.frozen(doc["sign"]))


def _ik_rules(doc: dict, source: str) -> IKRules:
    vals = {}
    for f in ("singular_sin", "boundary", "range_slack_rad", "pose_tol", "tie_rad"):
        v = doc.get(f) if isinstance(doc, dict) else None
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not (0.0 < float(v) < 1e-3):
            raise CellConfigError(f"ik_rules.{f}", f"expected a number in (0, 1e-3), got {v!r}", source)
        vals[f] = float(v)
    return IKRules(**vals)


def load_robot(name: str) -> RobotDescription:
    """Load ``cell/robots/<name>.yaml``."""
    path = ROBOT_DIR / f"{name}.yaml"
    d = read_yaml(path)
    src = str(path)
    try:
        joints = tuple(
            JointSpec(j["name"], j["parent"], j["child"],
                      tf.frozen([parse_angle(v, f"joints[{i}].xyz") for v in j["xyz"]]),
                      tf.frozen([parse_angle(v, f"joints[{i}].rpy") for v in j["rpy"]]))
            for i, j in enumerate(d["joints"]))
        lim = d["limits"]
        caps = tuple(Capsule(link, tf.frozen(c["p0"]), tf.frozen(c["p1"]), float(c["radius"]))
                     for link, cs in d["collision"].items() for c in cs)
        desc = RobotDescription(
            name=d["name"], base_link=d["base_link"], flange_link=d["flange_link"], joints=joints,
            home_q=tf.frozen(d["home_q"]), links=d["links"],
            position_rad=tf.frozen(lim["position_rad"]), velocity_rad_s=tf.frozen(lim["velocity_rad_s"]),
            effort_nm=tf.frozen(lim["effort_nm"]), acceleration_rad_s2=tf.frozen(lim["acceleration_rad_s2"]),
            jerk_rad_s3=tf.frozen(lim["jerk_rad_s3"]), paper_limits=d["limits_paper"],
            dh_paper=_dh(d["dh_paper"], "dh_paper", src), dh_ik=_dh(d["dh_ik"], "dh_ik", src),
            ik_rules=_ik_rules(d["ik_rules"], src),
            capsules=caps, static_links=tuple(d.get("static_links", [d["base_link"]])),
            self_collision_ignored=frozenset(frozenset(p) for p in d["self_collision_ignored"]),
            motor_model=d.get("motor_model"),
            source=src,
        )
    except KeyError as exc:
        raise CellConfigError(str(exc.args[0]), "missing", src) from exc
    if len(desc.joints) != 6:
        raise CellConfigError("joints", f"expected 6 joints, got {len(desc.joints)}", src)
    return desc
