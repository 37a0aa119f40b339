"""A joint trajectory in its authoritative form: a clamped degree-5 B-spline (DESIGN §5)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.interpolate import BSpline

from scancell.cell.motion import spline
from scancell.schemas.messages import JointTrajectory
from scancell.schemas.trajectory_scan import TrajectoryScan


@dataclass(frozen=True)
class Trajectory:
    """``knots`` (m,) clamped, from 0 s; ``control_points`` (m - 6, J); evaluated by scipy's BSpline."""

    knots: np.ndarray
    control_points: np.ndarray
    degree: int = spline.DEGREE

    @staticmethod
    def through(via_points: np.ndarray, durations: np.ndarray) -> Trajectory:
        """The rest-to-rest quintic through via_points (n+1, J) with segment durations (n,)."""
        bs = spline.bspline(via_points, durations)
        return Trajectory(np.asarray(bs.t, dtype=float), np.asarray(bs.c, dtype=float), int(bs.k))

    @staticmethod
    def from_message(msg: JointTrajectory | dict) -> Trajectory:
        if isinstance(msg, JointTrajectory):
            return Trajectory(np.asarray(msg.knots, float), np.asarray(msg.control_points, float), int(msg.degree))
        rows = [r["q"] if isinstance(r, dict) else r for r in msg["control_points"]]   # the wire's {q} (or older rows)
        return Trajectory(np.asarray(msg["knots"], dtype=float), np.asarray(rows, dtype=float), int(msg["degree"]))

    @property
    def bspline(self) -> BSpline:
        return BSpline(self.knots, self.control_points, self.degree, extrapolate=False)

    @property
    def duration_s(self) -> float:
        return float(self.knots[-1] - self.knots[0])

    def times(self, period_s: float) -> np.ndarray:
        """Sample times from 0 to the end inclusive, at ``period_s``."""
        n = int(np.floor(self.duration_s / period_s + 1e-9))
        t = np.arange(n + 1) * period_s
        if self.duration_s - t[-1] > 1e-12:
            t = np.append(t, self.duration_s)
        return t

    def evaluate(self, t: npt.ArrayLike, order: int = 0) -> np.ndarray:
        """(len(t), J) derivative ``order`` at times t (clipped into the trajectory)."""
        t = np.clip(np.asarray(t, dtype=float), self.knots[0], self.knots[-1])
        return BSpline(self.knots, self.control_points, self.degree)(t, nu=order)

    def samples(self, period_s: float) -> list[dict]:
        """Streaming samples ``{"t", "q", "qd", "qdd"}`` at ``period_s``."""
        t = self.times(period_s)
        q, qd, qdd = (self.evaluate(t, k) for k in range(3))
        return [{"t": float(ti), "q": qi.tolist(), "qd": vi.tolist(), "qdd": ai.tolist()}
                for ti, qi, vi, ai in zip(t, q, qd, qdd)]

    def to_message(self, trajectory_id: str, task_id: str, joint_names, sample_period_s: float = 0.004,
                   stamp_ns: int | None = None, scan_windows_s: list | None = None,
                   scan: TrajectoryScan | None = None) -> JointTrajectory:
        """The wire ``JointTrajectory``."""
        return JointTrajectory(trajectory_id, task_id, list(joint_names), self.degree, self.knots.tolist(),
                               self.control_points.tolist(), sample_period_s, self.samples(sample_period_s),
                               scan_windows_s, stamp_ns, scan)
