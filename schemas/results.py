"""The ``PlanResult`` of DESIGN §5, fully typed: candidates, the route's figures, the verification of
the recommended candidate and, for scan tasks, the passes and the coverage they reach.

``to_doc``/``from_doc`` are exact inverses over the wire form, so a result read off the wire or
from ``plan.json`` is the same object the planner built.
"""
from __future__ import annotations

import base64
from dataclasses import dataclass, field, fields
from typing import ClassVar

import numpy as np

from scancell.cell.limits import JointLimits
from scancell.cell.motion.verify import PassFigures, Peaks, VerificationReport, Violation
from scancell.schemas.messages import Message, _wire_value

PEAK_KINDS = ("velocity_rad_s", "acceleration_rad_s2", "jerk_rad_s3", "torque_nm")


def _arr(v) -> np.ndarray | None:
    return None if v is None else np.asarray(v, float)


@dataclass(frozen=True)
class Candidate:
    """One timing of the route: segment durations, objectives, exact peaks per joint, certified clearance."""

    index: int
    durations_s: np.ndarray                       # (n,)
    time_s: float
    jerk_deg_s3: float
    energy_j: float
    peaks: Peaks                                  # kind -> (J,)
    min_clearance_m: float | None
    pseudo_weights: np.ndarray | None = None      # (3,)
    pass_speeds_m_s: np.ndarray | None = None     # scan tasks: the tcp speed of each pass's measured section

    @property
    def objectives(self) -> np.ndarray:
        return np.array([self.time_s, self.jerk_deg_s3, self.energy_j])

    def to_dict(self) -> dict:
        d = {"index": self.index, "durations_s": [float(v) for v in self.durations_s], "time_s": self.time_s,
             "jerk_deg_s3": self.jerk_deg_s3, "energy_j": self.energy_j,
             "peaks": {k: [float(x) for x in v] for k, v in self.peaks.items()}}
        if self.min_clearance_m is not None:
            d["min_clearance_m"] = self.min_clearance_m
        if self.pseudo_weights is not None:
            d["pseudo_weights"] = [float(x) for x in self.pseudo_weights]
        if self.pass_speeds_m_s is not None:
            d["pass_speeds_m_s"] = [float(x) for x in self.pass_speeds_m_s]
        return d

    @staticmethod
    def from_dict(d: dict) -> Candidate:
        return Candidate(int(d["index"]), np.asarray(d["durations_s"], float), float(d["time_s"]),
                         float(d["jerk_deg_s3"]), float(d["energy_j"]),
                         {k: np.asarray(v, float) for k, v in d["peaks"].items()}, d.get("min_clearance_m"),
                         _arr(d.get("pseudo_weights")), _arr(d.get("pass_speeds_m_s")))


@dataclass(frozen=True)
class Transition:
    """How one connection of the route was made."""

    label: str
    method: str                  # straight | rrtstar | rrtconnect
    via_points: int
    planning_ms: float
    states_checked: int
    min_clearance_m: float


@dataclass(frozen=True)
class Segments:
    """Per segment of the route: whether it is part of a scan pass, and its chord's certified clearance."""

    scan: list
    chord_clearance_m: list


@dataclass(frozen=True)
class Verification:
    """The independent verifier's report on the recommended candidate."""

    ok: bool
    period_s: float
    n_samples: int
    violations: list[Violation]
    min_clearance_m: float | None
    peaks: Peaks
    passes: tuple[PassFigures, ...]  # per scan pass: its tracking figures
    candidate: int

    @staticmethod
    def of(report: VerificationReport, candidate: int) -> Verification:
        """The wire form of the verifier's report on ``candidate``."""
        d = report.to_dict()
        return Verification(report.ok, report.period_s, report.n_samples, d["violations"], report.min_clearance_m,
                            d["peaks"], tuple(report.passes), int(candidate))

    @staticmethod
    def from_dict(d: dict) -> Verification:
        return Verification(bool(d["ok"]), float(d["period_s"]), int(d["n_samples"]), list(d["violations"]),
                            d.get("min_clearance_m"), dict(d["peaks"]),
                            tuple(PassFigures.from_dict(p) for p in d.get("passes", ())), int(d["candidate"]))


@dataclass(frozen=True)
class PassPlan:
    """A scan pass as planned: its via-point window, its path and the tolerances its measured section keeps."""

    index: int
    via_window: tuple            # (first, last) via-point of the measured section
    length_m: float
    path_m: np.ndarray           # (K, 3) simplified planned tcp path in world
    standoff_m: float
    path_tolerance_m: float
    speed_tolerance: float
    standoff_tolerance_m: float
    max_normal_angle_deg: float
    face_group: str = ""         # the face group it scans (views.FaceGroup.name)

    def to_dict(self) -> dict:
        return {"index": self.index, "via_window": [int(v) for v in self.via_window], "length_m": self.length_m,
                "path_m": np.round(self.path_m, 7).tolist(), "standoff_m": self.standoff_m,
                "path_tolerance_m": self.path_tolerance_m, "speed_tolerance": self.speed_tolerance,
                "standoff_tolerance_m": self.standoff_tolerance_m, "max_normal_angle_deg": self.max_normal_angle_deg,
                "face_group": self.face_group}

    @staticmethod
    def from_dict(d: dict) -> PassPlan:
        return PassPlan(int(d["index"]), tuple(int(v) for v in d["via_window"]), float(d["length_m"]),
                        np.asarray(d["path_m"], float), float(d["standoff_m"]), float(d["path_tolerance_m"]),
                        float(d["speed_tolerance"]), float(d["standoff_tolerance_m"]),
                        float(d["max_normal_angle_deg"]), str(d.get("face_group", "")))


@dataclass(frozen=True)
class ScanSummary:
    """What the scan passes cover: the passes, the region's coverage and, for what is not covered,
    how much, where and why (``uncovered`` by cause); ``state_b64`` is the per-sample state of the
    region's area samples (int8 index into ``state_reasons``)."""

    passes: tuple
    coverage: float
    required_coverage: float
    uncovered: dict
    region: dict
    region_area_m2: float
    line_width_m: float
    standoff_m: float
    direction_deg: float
    max_tcp_speed_m_s: float
    state_b64: str
    state_reasons: tuple
    report: tuple[PassFigures, ...] = ()   # per pass: the verifier's figures for the recommended candidate
    groups: tuple = ()           # per face group: name, area, coverage, uncovered per cause, passes, views
    inspection: dict | None = None  # the task's inspection section (tolerances), carried to the assembler
    coverage_se: float = 0.0     # the sampling error of ``coverage`` (one standard deviation)

    @property
    def pass_count(self) -> int:
        return len(self.passes)

    @property
    def pass_windows(self) -> list:
        return [list(p.via_window) for p in self.passes]

    @property
    def state(self) -> np.ndarray:
        return np.frombuffer(base64.b64decode(self.state_b64), np.int8)

    def to_dict(self) -> dict:
        return {"pass_count": self.pass_count, "passes": [p.to_dict() for p in self.passes],
                "coverage": self.coverage, "coverage_se": self.coverage_se, "required_coverage": self.required_coverage,
                "uncovered": _wire_value(self.uncovered), "region": self.region,
                "region_area_m2": self.region_area_m2, "line_width_m": self.line_width_m,
                "standoff_m": self.standoff_m, "direction_deg": self.direction_deg,
                "max_tcp_speed_m_s": self.max_tcp_speed_m_s, "pass_windows": self.pass_windows,
                "state_b64": self.state_b64, "state_reasons": list(self.state_reasons),
                "report": _wire_value(list(self.report)), "groups": _wire_value(list(self.groups))} \
            | ({} if self.inspection is None else {"inspection": dict(self.inspection)})

    @staticmethod
    def from_dict(d: dict) -> ScanSummary:
        return ScanSummary(tuple(PassPlan.from_dict(p) for p in d["passes"]), float(d["coverage"]),
                           float(d["required_coverage"]), dict(d["uncovered"]), dict(d["region"]),
                           float(d["region_area_m2"]), float(d["line_width_m"]), float(d["standoff_m"]),
                           float(d["direction_deg"]), float(d["max_tcp_speed_m_s"]), d["state_b64"],
                           tuple(d["state_reasons"]), tuple(PassFigures.from_dict(f) for f in d.get("report", ())),
                           tuple(d.get("groups", ())), d.get("inspection"), float(d.get("coverage_se", 0.0)))


@dataclass(frozen=True)
class PlanResult(Message):
    """The planner's answer to a task: the Pareto set of timings of one route and how it was made."""

    SCHEMA: ClassVar[str] = "plan_result"
    NAME: ClassVar[str] = "scancell.PlanResult"
    MAX_BYTES: ClassVar[int] = 64 << 20
    ROWS: ClassVar[dict[str, tuple[str, ...]]] = {"via_points": ("q",)}
    task_id: str
    candidates: list
    recommended: int
    via_points: np.ndarray                         # (n+1, J)
    timings_ms: dict = field(default_factory=dict)  # per stage
    algorithm: str | None = None
    energy_model: str | None = None
    limits: JointLimits | None = None
    bounds_s: list | None = None
    settings: dict | None = None
    clearance_period_s: float | None = None
    policies: dict | None = None
    policy: str | None = None
    hypervolume: dict | None = None
    time_optimal_s: float | None = None
    segments: Segments | None = None
    transitions: tuple | None = None
    verification: Verification | None = None
    scan: ScanSummary | None = None
    reused_from: str | None = None                 # the task whose stored plan this is (verified again)
    adapted: dict | None = None                    # the stored plan adapted to a moved part (planning.adapt)
    signature: dict | None = None

    @property
    def F(self) -> np.ndarray:
        """(K, 3) objectives of the candidates."""
        return np.array([c.objectives for c in self.candidates])

    def to_doc(self) -> dict:
        d: dict = {"task_id": self.task_id, "candidates": [c.to_dict() for c in self.candidates],
                   "recommended": int(self.recommended), "via_points": np.asarray(self.via_points).tolist(),
                   "timings_ms": {k: float(v) for k, v in self.timings_ms.items()}}
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in d or v is None:
                continue
            if f.name == "limits":
                d[f.name] = v.as_dict()
            elif hasattr(v, "to_dict"):
                d[f.name] = v.to_dict()
            elif f.name == "bounds_s":
                lower, upper = _wire_value(v)
                d[f.name] = {"lower": lower, "upper": upper}
            else:
                d[f.name] = _wire_value(v)
        return self._rows_to_wire(d)

    to_dict = to_doc

    @classmethod
    def _from_older(cls, doc: dict) -> dict:
        doc = super()._from_older(doc)
        b = doc.get("bounds_s")
        if isinstance(b, list) and len(b) == 2:                 # [lower, upper] before 0.5
            doc = {**doc, "bounds_s": {"lower": b[0], "upper": b[1]}}
        return doc

    @classmethod
    def _build(cls, values: dict) -> PlanResult:
        v = dict(values)
        v["candidates"] = [Candidate.from_dict(c) for c in v["candidates"]]
        v["recommended"] = int(v["recommended"])
        v["via_points"] = np.asarray(v["via_points"], float)
        v["timings_ms"] = dict(v.get("timings_ms", {}))
        if isinstance(v.get("bounds_s"), dict):
            v["bounds_s"] = [v["bounds_s"]["lower"], v["bounds_s"]["upper"]]
        if v.get("limits") is not None:
            lim = v["limits"]
            v["limits"] = JointLimits(**{k: np.asarray(x, float) for k, x in lim.items() if k != "name"},
                                      name=lim.get("name", "limits"))
        if v.get("segments") is not None:
            v["segments"] = Segments(**v["segments"])
        if v.get("transitions") is not None:
            v["transitions"] = tuple(Transition(**t) for t in v["transitions"])
        if v.get("verification") is not None:
            v["verification"] = Verification.from_dict(v["verification"])
        if v.get("scan") is not None:
            v["scan"] = ScanSummary.from_dict(v["scan"])
        return cls(**v)

    @staticmethod
    def from_dict(doc: dict) -> PlanResult:
        """A PlanResult from its wire form (as read from ``plan.json`` or a reply)."""
        return PlanResult.from_doc(doc)
