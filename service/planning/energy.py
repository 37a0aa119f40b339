"""Energy models over sampled trajectories (trapezoidal rule on S+1 points per segment).

``rigid``: the paper's eq. 13, sum_j int |tau_j qd_j| dt: mechanical work with no regeneration,
tau from rigid-body inverse dynamics.

``motor``: electrical energy drawn by the joint drives: per joint, with gear ratio G, torque
constant k_t and winding resistance R, the copper loss (R / (k_t G)^2) tau_m^2 plus the positive
mechanical power tau_m qd, where tau_m = tau + tau_f includes Coulomb and viscous friction
tau_f = F_c sign(qd) + F_v qd. Regenerated power is not recovered. Its figures live in the robot YAML
(``motor_model``) and are assumptions, not vendor data.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class EnergyModel:
    name: str = "rigid"
    copper_coeff: np.ndarray | None = None   # (J,) R / (k_t G)^2 in W / (N m)^2
    coulomb_nm: np.ndarray | None = None     # (J,)
    viscous_nms: np.ndarray | None = None    # (J,)

    @staticmethod
    def rigid() -> "EnergyModel":
        return EnergyModel("rigid")

    @staticmethod
    def motor(robot) -> "EnergyModel":
        m = robot.motor_model
        if m is None:
            raise ValueError(f"robot '{robot.name}' has no motor_model in its YAML")
        G = np.asarray(m["gear_ratio"], float)
        kt = np.asarray(m["torque_constant_nm_a"], float)
        R = np.asarray(m["winding_resistance_ohm"], float)
        return EnergyModel("motor", R / (kt * G) ** 2, np.asarray(m["coulomb_friction_nm"], float),
                           np.asarray(m["viscous_friction_nms"], float))

    def power(self, tau: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """Summed power over joints (...) from tau, qd (..., J)."""
        if self.name == "rigid":
            return np.abs(tau * qd).sum(axis=-1)
        tau_m = tau + self.coulomb_nm * np.sign(qd) + self.viscous_nms * qd
        return (np.maximum(tau_m * qd, 0.0) + self.copper_coeff * tau_m * tau_m).sum(axis=-1)

    @staticmethod
    def weights(u: np.ndarray) -> np.ndarray:
        """Trapezoidal weights (S+1,) for uniform fractions u of a segment (multiply by its duration)."""
        w = np.full(len(u), u[1] - u[0])
        w[0] = w[-1] = 0.5 * (u[1] - u[0])
        return w

    def kernel_arrays(self, J: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        z = np.zeros(J)
        if self.name == "rigid":
            return z, z, z
        return self.copper_coeff, self.coulomb_nm, self.viscous_nms
