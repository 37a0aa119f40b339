import numpy as np
import pinocchio as pin
import pytest

from scancell.cell.dynamics import inverse_dynamics, rnea


@pytest.mark.parametrize("payload", [True, False])
def test_batched_rnea_equals_pinocchio(cell, rng, payload):
    model = cell.pin_model if payload else cell.pin_model_bare
    data = model.createData()
    n = 2000
    q = rng.uniform(-np.pi, np.pi, (n, 6))
    qd = rng.uniform(-3, 3, (n, 6))
    qdd = rng.uniform(-20, 20, (n, 6))
    tau = inverse_dynamics(cell, q, qd, qdd, payload=payload)
    ref = np.array([pin.rnea(model, data, a, b, c) for a, b, c in zip(q, qd, qdd)])
    assert np.max(np.abs(tau - ref)) < 1e-9


def test_payload_adds_scanner_weight(cell):
    q = np.array(cell.robot.home_q)
    z = np.zeros(6)
    g_with = inverse_dynamics(cell, q, z, z, payload=True)
    g_bare = inverse_dynamics(cell, q, z, z, payload=False)
    # At home the forearm is horizontal: joint 2 carries the scanner's weight at about 0.4 m.
    extra = abs(g_with[1] - g_bare[1])
    assert 0.5 * cell.config.scanner.mass_kg * 9.81 * 0.3 < extra < cell.config.scanner.mass_kg * 9.81 * 0.6


def test_batch_shapes(cell, rng):
    q = rng.uniform(-1, 1, (4, 5, 6))
    tau = inverse_dynamics(cell, q, q, q)
    assert tau.shape == (4, 5, 6)
    assert np.allclose(tau[2, 3], inverse_dynamics(cell, q[2, 3], q[2, 3], q[2, 3]))
    single = rnea(cell.rnea, q[0, 0], q[0, 0], q[0, 0])
    assert single.shape == (6,)


def test_gravity_follows_base_pose(rng):
    """A base mounted upside down reverses the gravity torques."""
    from scancell.cell import model as cell_model
    from scancell.cell.config import load_cell

    doc = dict(load_cell().raw)
    doc["robot"] = dict(doc["robot"], X_WB={"position": [0, 0, 1.5], "quaternion": [1, 0, 0, 0]})
    flipped = cell_model.from_document(doc)
    upright = cell_model.load()
    q = rng.uniform(-1, 1, 6)
    z = np.zeros(6)
    assert np.allclose(inverse_dynamics(flipped, q, z, z), -inverse_dynamics(upright, q, z, z), atol=1e-12)
