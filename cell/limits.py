"""Joint limits: position ranges, velocity, acceleration, jerk and torque per joint (SI)."""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from scancell.cell import transforms as tf
from scancell.cell.config import RobotDescription


@dataclass(frozen=True)
class JointLimits:
    """Per-joint bounds; ``position_rad`` is (6, 2) [lower, upper], the rest (6,) magnitudes."""

    position_rad: np.ndarray
    velocity_rad_s: np.ndarray
    acceleration_rad_s2: np.ndarray
    jerk_rad_s3: np.ndarray
    torque_nm: np.ndarray
    name: str = "custom"

    @staticmethod
    def vendor(robot: RobotDescription) -> JointLimits:
        """The real arm's ranges, speeds and (unverified) efforts; acceleration/jerk from the robot YAML."""
        return JointLimits(robot.position_rad, robot.velocity_rad_s, robot.acceleration_rad_s2,
                           robot.jerk_rad_s3, robot.effort_nm, "vendor")

    @staticmethod
    def paper(robot: RobotDescription) -> JointLimits:
        """Table 1 of the seed paper: ranges are symmetric (the 'displacement limit' is the width)."""
        p = robot.paper_limits
        half = np.radians(np.asarray(p["position_range_deg"], float)) / 2.0
        return JointLimits(tf.frozen(np.stack([-half, half], 1)), tf.frozen(np.radians(p["velocity_deg_s"])),
                           tf.frozen(np.radians(p["acceleration_deg_s2"])), tf.frozen(np.radians(p["jerk_deg_s3"])),
                           robot.effort_nm, "paper")

    def with_overrides(self, overrides: dict | None) -> JointLimits:
        """A copy with any of ``velocity_rad_s``, ``acceleration_rad_s2``, ``jerk_rad_s3``, ``torque_nm`` replaced.

        Values must be 6 positive finite numbers (the caller validates the request first).
        """
        if not overrides:
            return self
        fields = {k: tf.frozen(v) for k, v in overrides.items()
                  if k in ("velocity_rad_s", "acceleration_rad_s2", "jerk_rad_s3", "torque_nm")}
        return replace(self, name=f"{self.name}+overrides", **fields)

    def min_duration_s(self, Q: np.ndarray) -> tuple[float, int, str]:
        """A lower bound on the duration of any rest-to-rest motion through the via-points Q (N, 6) in
        order, under these limits, with the joint and the limit that set it. Joint j travels at least
        its total variation L_j = sum |dq_j|; with |v| <= v_j that takes L_j / v_j; starting and ending
        at rest with |a| <= a_j, |v(t)| <= a_j min(t, T - t), so L_j <= a_j T^2 / 4; with the acceleration
        also zero at both ends and |jerk| <= j_j, L_j <= j_j T^3 / 24. Sound for any interpolation."""
        L = np.abs(np.diff(np.asarray(Q, float), axis=0)).sum(axis=0)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            bounds = np.stack([np.where(L > 0, L / self.velocity_rad_s, 0.0),
                               np.where(L > 0, 2.0 * np.sqrt(L / self.acceleration_rad_s2), 0.0),
                               np.where(L > 0, np.cbrt(24.0 * L / self.jerk_rad_s3), 0.0)])
        bounds = np.nan_to_num(bounds, nan=np.inf, posinf=np.inf)
        k, j = np.unravel_index(int(np.argmax(bounds)), bounds.shape)
        return float(bounds[k, j]), int(j), ("velocity_rad_s", "acceleration_rad_s2", "jerk_rad_s3")[k]

    def as_dict(self) -> dict:
        return {"name": self.name, "position_rad": self.position_rad.tolist(),
                "velocity_rad_s": self.velocity_rad_s.tolist(), "acceleration_rad_s2": self.acceleration_rad_s2.tolist(),
                "jerk_rad_s3": self.jerk_rad_s3.tolist(), "torque_nm": self.torque_nm.tolist()}
