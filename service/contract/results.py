"""Plan results in the wire form of DESIGN §5 (``PlanResult``), built from a timing result."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from scancell.service.planning.timing import Evaluation


@dataclass(frozen=True)
class Candidate:
    index: int
    durations_s: np.ndarray
    time_s: float
    jerk_deg_s3: float
    energy_j: float
    peaks: dict
    min_clearance_m: float | None
    pseudo_weights: np.ndarray | None = None
    pass_speeds_m_s: np.ndarray | None = None    # scan tasks: the tcp speed of each pass's measured section

    def to_dict(self) -> dict:
        d = {"index": self.index, "durations_s": [float(v) for v in self.durations_s], "time_s": self.time_s,
             "jerk_deg_s3": self.jerk_deg_s3, "energy_j": self.energy_j,
             "peaks": {k: [float(x) for x in v] for k, v in self.peaks.items()},
             "min_clearance_m": self.min_clearance_m}
        if self.pseudo_weights is not None:
            d["pseudo_weights"] = [float(x) for x in self.pseudo_weights]
        if self.pass_speeds_m_s is not None:
            d["pass_speeds_m_s"] = [float(x) for x in self.pass_speeds_m_s]
        return d


def candidate_from_dict(d: dict) -> Candidate:
    """The inverse of :meth:`Candidate.to_dict`."""
    pw, ps = d.get("pseudo_weights"), d.get("pass_speeds_m_s")
    return Candidate(int(d["index"]), np.asarray(d["durations_s"], float), float(d["time_s"]), float(d["jerk_deg_s3"]),
                     float(d["energy_j"]), {k: np.asarray(v, float) for k, v in d["peaks"].items()},
                     d.get("min_clearance_m"), None if pw is None else np.asarray(pw, float),
                     None if ps is None else np.asarray(ps, float))


def candidates_from(H: np.ndarray, ev: Evaluation, clearances=None, weights=None, speeds=None) -> list[Candidate]:
    """Candidates from segment durations H (K, n) and their evaluation."""
    out = []
    for i in range(len(H)):
        peaks = {k: np.asarray(v[i]) for k, v in ev.peaks.items()}
        out.append(Candidate(i, np.asarray(H[i]), float(ev.F[i, 0]), float(ev.F[i, 1]), float(ev.F[i, 2]), peaks,
                             None if clearances is None else float(clearances[i]),
                             None if weights is None else np.asarray(weights[i]),
                             None if speeds is None else np.asarray(speeds[i])))
    return out


@dataclass
class PlanResult:
    task_id: str
    candidates: list
    recommended: int
    via_points: np.ndarray
    timings_ms: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        d = {"task_id": self.task_id, "candidates": [c.to_dict() for c in self.candidates],
             "recommended": int(self.recommended), "via_points": np.asarray(self.via_points).tolist(),
             "timings_ms": {k: float(v) for k, v in self.timings_ms.items()}}
        d.update(self.extra)
        return d

    @staticmethod
    def from_dict(doc: dict) -> "PlanResult":
        """The inverse of :meth:`to_dict` (a PlanResult read off the wire)."""
        core = ("task_id", "candidates", "recommended", "via_points", "timings_ms")
        return PlanResult(doc["task_id"], [candidate_from_dict(c) for c in doc["candidates"]], int(doc["recommended"]),
                          np.asarray(doc["via_points"], float), dict(doc.get("timings_ms", {})),
                          {k: v for k, v in doc.items() if k not in core})
