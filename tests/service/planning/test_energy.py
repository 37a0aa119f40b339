"""Energy models as objects: one formula each, used by the optimiser's kernel and anyone else."""
import numpy as np
import pytest

from scancell.service.planning.energy import ENERGY_MODELS, MotorEnergy, RigidEnergy, energy_model, trapezoid_weights
from scancell.service.planning.timing import TimingProblem
from tests.conftest import PAPER_VIA_POINTS


def test_the_registry_names_every_model(cell):
    assert set(ENERGY_MODELS) == {"rigid", "motor"}
    assert isinstance(energy_model("rigid", cell.robot), RigidEnergy)
    assert isinstance(energy_model("motor", cell.robot), MotorEnergy)
    with pytest.raises(ValueError, match="unknown energy model"):
        energy_model("nuclear", cell.robot)


def test_the_problem_s_energy_is_the_model_s_integral_of_power(cell):
    """The kernel only computes torques; the energy is the model's power integrated with the trapezoid rule."""
    from scancell.cell.dynamics import inverse_dynamics
    from scancell.service.planning import spline

    H = np.full(len(PAPER_VIA_POINTS) - 1, 1.5)
    for name in ENERGY_MODELS:
        model = energy_model(name, cell.robot)
        prob = TimingProblem(PAPER_VIA_POINTS, cell.limits_paper, H * 0.1, H * 10, cell.rnea, model,
                             samples_per_segment=16)
        e = prob.evaluate(H[None]).F[0, 2]
        u = np.linspace(0, 1, 17)
        q, qd, qdd = spline.population(PAPER_VIA_POINTS, H[None]).sample(u)
        tau = inverse_dynamics(cell, q.reshape(-1, 6), qd.reshape(-1, 6), qdd.reshape(-1, 6)).reshape(q.shape)
        ref = ((model.power(tau, qd) * trapezoid_weights(17)).sum(axis=2) * H).sum()
        assert e == pytest.approx(ref, rel=1e-9)
