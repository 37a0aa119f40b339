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
    from scancell.cell.motion import spline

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


def test_scan_tasks_default_to_the_drive_model_and_via_point_tasks_to_eq_13():
    from scancell.schemas.task import parse

    scan = parse({"task_id": "s", "waypoints": {"scan": {}}})
    joints = parse({"task_id": "j", "waypoints": {"joints": PAPER_VIA_POINTS[:2].tolist()}})
    chosen = parse({"task_id": "c", "waypoints": {"scan": {}}, "objectives": {"energy_model": "rigid"}})
    assert (scan.energy_model, joints.energy_model, chosen.energy_model) == ("motor", "rigid", "rigid")


def test_regeneration_returns_braking_power_only_when_the_robot_says_so(cell):
    """A joint lowering a load (tau qd < 0): no regeneration draws only copper loss; at 60 % the supply
    gets 60 % of the braking power back; regenerating is never more than braking."""
    import dataclasses

    tau, qd = np.array([[-40.0, 0, 0, 0, 0, 0]]), np.array([[1.0, 0, 0, 0, 0, 0]])
    plain = MotorEnergy.of(cell.robot)
    regen = dataclasses.replace(plain, regeneration=0.6)
    tau_m = -40.0 + plain.coulomb_nm[0] + plain.viscous_nms[0]
    copper = plain.copper_coeff[0] * tau_m ** 2
    assert plain.regeneration == 0.0
    assert plain.power(tau, qd)[0] == pytest.approx(copper)
    assert regen.power(tau, qd)[0] == pytest.approx(copper + 0.6 * tau_m)
    bad = dataclasses.replace(cell.robot, motor_model={**cell.robot.motor_model, "regeneration_efficiency": 1.5})
    with pytest.raises(ValueError, match="regeneration_efficiency"):
        MotorEnergy.of(bad)


def test_the_spread_of_a_front_says_how_much_each_objective_varies():
    from scancell.service.planning.decision import spread

    rows = spread(np.array([[10.0, 5.0, 300.0], [20.0, 2.0, 303.0]]))
    assert [r["objective"] for r in rows] == ["time", "jerk", "energy"]
    assert [round(r["spread"], 4) for r in rows] == [1.0, 1.5, 0.01]
