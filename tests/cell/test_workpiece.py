"""The built-in parts are closed solids with outward winding; a drilled part's holes are where it
says, as round and as large as it says, and their bores are a face group of their own."""
from collections import Counter

import numpy as np
import pytest

from scancell.cell import workpiece as w


def closed_and_outward(wp: w.Workpiece) -> float:
    """The solid's volume, after checking that every directed edge is met once by its reverse."""
    T = np.asarray(wp.triangles, np.int64)
    e = Counter(map(tuple, np.concatenate([T[:, [0, 1]], T[:, [1, 2]], T[:, [2, 0]]]).tolist()))
    assert all(n == 1 and e.get((b, a)) == 1 for (a, b), n in e.items())
    V = np.asarray(wp.vertices)
    return float(np.einsum("ij,ij->i", V[T[:, 0]], np.cross(V[T[:, 1]], V[T[:, 2]])).sum() / 6.0)


@pytest.mark.parametrize("name", sorted(w.BUILTIN))
def test_every_builtin_part_is_a_closed_solid(name):
    assert closed_and_outward(w.BUILTIN[name]()) > 0


def test_the_bolted_housing_is_the_housing_less_its_holes():
    plain, bolted = w.housing(), w.bolted_housing()
    assert len(bolted.holes) == 4
    hole_volume = sum(np.pi * (h.diameter_m / 2) ** 2 * h.center_P[2] for h in bolted.holes)
    # the rim is a 64-gon: its area is within 0.2 % of the circle's
    assert closed_and_outward(bolted) == pytest.approx(closed_and_outward(plain) - hole_volume, rel=1e-5, abs=5e-9)
    V = np.asarray(bolted.vertices)
    for h in bolted.holes:
        top, bottom = V[h.ring[0]], V[h.ring[1]]
        assert np.allclose(np.linalg.norm(top[:, :2] - h.center_P[:2], axis=1), h.diameter_m / 2)
        assert np.allclose(top[:, 2], h.center_P[2]) and np.allclose(bottom[:, 2], 0.0)
    # the bores are their own group, not the body's walls; the other groups are as on the plain housing
    assert set(bolted.groups) == set(plain.groups) | {"bores"}
    assert len(bolted.groups["walls"]) == len(plain.groups["walls"])
    bores = np.asarray(bolted.triangles)[bolted.groups["bores"]]
    assert np.isin(bores, np.concatenate([h.ring.ravel() for h in bolted.holes])).all()


def test_a_scaled_builtin_part_scales_its_holes():
    wp = w.load("builtin:bolted_housing", scale=2.0)
    assert wp.holes[0].diameter_m == pytest.approx(0.022)
    assert np.allclose(wp.holes[0].center_P, 2.0 * w.bolted_housing().holes[0].center_P)
