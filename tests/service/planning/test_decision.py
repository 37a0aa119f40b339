import numpy as np
import pytest

from scancell.service.planning import decision


def front():
    t = np.linspace(10, 40, 31)
    return np.stack([t, 1000 / t ** 2, 40 + 0.01 * (t - 25) ** 2], axis=1)


def test_extremes():
    F = front()
    assert decision.select(F, "min_time") == 0
    assert decision.select(F, "min_jerk") == 30
    assert decision.select(F, "min_energy") == 15


def test_knee_is_interior_and_sensible():
    F = np.array([[0.0, 1.0, 0.0], [0.1, 0.1, 0.0], [1.0, 0.0, 0.0], [0.5, 0.05, 0.0]])
    assert decision.knee(F) == 1
    k = decision.knee(front())
    assert 0 < k < 30


def test_pseudo_weights_sum_to_one_and_point_to_extremes():
    F = front()
    w = decision.pseudo_weights(F)
    assert np.allclose(w.sum(axis=1), 1.0) and np.all(w >= 0)
    assert np.argmax(w[:, 0]) == 0           # the fastest has most weight on time
    assert decision.by_pseudo_weight(F, [1, 0, 0]) == 0


def test_unknown_policy():
    with pytest.raises(ValueError, match="policy"):
        decision.select(front(), "fastest")


def test_single_candidate():
    F = np.array([[1.0, 2.0, 3.0]])
    assert decision.knee(F) == 0 and decision.pseudo_weights(F).shape == (1, 3)
