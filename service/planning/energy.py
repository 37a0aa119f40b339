"""Energy models over sampled trajectories: objects the timing problem composes, one formula each.

``rigid``: the paper's eq. 13, sum_j int |tau_j qd_j| dt: mechanical work with no regeneration,
tau from rigid-body inverse dynamics.

``motor``: electrical energy drawn by the joint drives: per joint, with gear ratio G, torque
constant k_t and winding resistance R, the copper loss (R / (k_t G)^2) tau_m^2 plus the positive
mechanical power tau_m qd, where tau_m = tau + tau_f includes Coulomb and viscous friction
tau_f = F_c sign(qd) + F_v qd. Negative mechanical power is recovered at ``regeneration_efficiency``
(0 unless the robot's drive figures say otherwise: most cobot drives burn it in a brake resistor).
Its figures live in the robot YAML (``motor_model``) and are assumptions, not vendor data. It is the
default for scan tasks.

A model gives the summed joint power of sampled torques and velocities; the energy of a segment is
its power integrated with the trapezoidal rule over its S+1 uniform samples. New models register in
:data:`ENERGY_MODELS` by name.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum
from typing import ClassVar

import numpy as np
from numba import njit


class EnergyName(str, Enum):
    RIGID = "rigid"
    MOTOR = "motor"


@dataclass(frozen=True)
class EnergyModel:
    """Base: ``power`` (...) of torques and velocities (..., J); ``energy`` integrates it per individual."""

    name: ClassVar[str] = ""

    def power(self, tau: np.ndarray, qd: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def energy(self, tau: np.ndarray, qd: np.ndarray, H: np.ndarray) -> np.ndarray:
        """(P,) energy of samples tau, qd (P, n, S+1, J) at uniform fractions of segments lasting H (P, n)."""
        w = trapezoid_weights(tau.shape[2])
        return ((self.power(tau, qd) * w).sum(axis=2) * H).sum(axis=1)

    @staticmethod
    def rigid() -> EnergyModel:
        return RigidEnergy()

    @staticmethod
    def motor(robot) -> EnergyModel:
        return MotorEnergy.of(robot)


@dataclass(frozen=True)
class RigidEnergy(EnergyModel):
    name: ClassVar[str] = EnergyName.RIGID.value

    def power(self, tau, qd):
        return np.abs(tau * qd).sum(axis=-1)


@dataclass(frozen=True)
class MotorEnergy(EnergyModel):
    name: ClassVar[str] = EnergyName.MOTOR.value
    copper_coeff: np.ndarray      # (J,) R / (k_t G)^2 in W / (N m)^2
    coulomb_nm: np.ndarray        # (J,)
    viscous_nms: np.ndarray       # (J,)
    regeneration: float = 0.0     # share of negative mechanical power returned to the supply

    @staticmethod
    def of(robot) -> MotorEnergy:
        m = robot.motor_model
        if m is None:
            raise ValueError(f"robot '{robot.name}' has no motor_model in its YAML")
        G = np.asarray(m["gear_ratio"], float)
        kt = np.asarray(m["torque_constant_nm_a"], float)
        R = np.asarray(m["winding_resistance_ohm"], float)
        regen = float(m.get("regeneration_efficiency", 0.0))
        if not 0.0 <= regen < 1.0:
            raise ValueError(f"motor_model.regeneration_efficiency of robot '{robot.name}' is {regen}: it must be in [0, 1)")
        return MotorEnergy(R / (kt * G) ** 2, np.asarray(m["coulomb_friction_nm"], float),
                           np.asarray(m["viscous_friction_nms"], float), regen)

    def energy(self, tau, qd, H):
        out = np.empty(tau.shape[0])
        _motor_energy(np.ascontiguousarray(tau), np.ascontiguousarray(qd), np.ascontiguousarray(H),
                      trapezoid_weights(tau.shape[2]), self.copper_coeff, self.coulomb_nm, self.viscous_nms,
                      float(self.regeneration), out)
        return out

    def power(self, tau, qd):
        tau_m = tau + self.coulomb_nm * np.sign(qd) + self.viscous_nms * qd
        p = tau_m * qd
        out = np.maximum(p, 0.0) + self.copper_coeff * tau_m * tau_m
        if self.regeneration:
            out = out + self.regeneration * np.minimum(p, 0.0)
        return out.sum(axis=-1)


@njit(cache=True, nogil=True)
def _motor_energy(tau, qd, H, w, copper, coulomb, viscous, regen, out):  # pragma: no cover
    """:meth:`MotorEnergy.power` integrated per individual in one loop: out (P,) from tau, qd
    (P, n, S+1, J), H (P, n) and the trapezoid weights w (S+1,)."""
    P, n, S1, J = tau.shape
    for p in range(P):
        e = 0.0
        for i in range(n):
            seg = 0.0
            for s_ in range(S1):
                acc = 0.0
                for j in range(J):
                    v = qd[p, i, s_, j]
                    sgn = 1.0 if v > 0.0 else (-1.0 if v < 0.0 else 0.0)
                    tm = tau[p, i, s_, j] + coulomb[j] * sgn + viscous[j] * v
                    pm = tm * v
                    acc += (pm if pm > 0.0 else regen * pm) + copper[j] * tm * tm
                seg += w[s_] * acc
            e += seg * H[p, i]
        out[p] = e


def trapezoid_weights(count: int) -> np.ndarray:
    """Trapezoidal weights (count,) of uniform samples over a unit interval (times the duration)."""
    w = np.full(count, 1.0 / (count - 1))
    w[0] = w[-1] = 0.5 / (count - 1)
    return w


ENERGY_MODELS: dict[str, Callable[..., EnergyModel]] = {
    EnergyName.RIGID.value: lambda robot: RigidEnergy(),
    EnergyName.MOTOR.value: MotorEnergy.of,
}


def energy_model(name: str, robot) -> EnergyModel:
    """The registered model of that name for a robot."""
    try:
        return ENERGY_MODELS[EnergyName(name).value](robot)
    except ValueError:
        raise ValueError(f"unknown energy model {name!r}; one of {sorted(ENERGY_MODELS)}") from None
