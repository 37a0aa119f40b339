import numpy as np
import pytest

from tests.conftest import PAPER_VIA_POINTS

HITS_TABLE = [
    (np.array([1.0, 0.3, 0.5, 0.0, 0.0, 0.0]), "link2/0", "table"),        # upper arm swung down
    (np.array([0.0, -0.3, 1.2, 0.0, 1.57, 0.0]), "link3/1", "table"),      # forearm down
]
SELF_COLLIDES = [
    (np.array([0.0, -1.57, 2.7, 0.0, 0.0, 0.0]), "base_link/0", "link5/1"),  # elbow folded onto the base
    (np.array([0.0, -1.0, 2.6, 1.5, 1.5, 0.0]), "link3/1", "link6/0"),       # wrist folded onto the forearm
]
FREE = [np.array([0.0, -1.5708, 1.5708, 0.0, 0.0, 0.0]), np.array([-1.2, -1.3, 1.4, -1.6, -1.57, 0.0])]


@pytest.mark.parametrize("q,a,b", HITS_TABLE + SELF_COLLIDES)
def test_known_contacts(ws, q, a, b):
    contact = ws.collision.first_contact(q)
    assert contact is not None
    assert {contact.body_a, contact.body_b} == {a, b}
    assert ws.collision.in_collision(q)
    assert ws.collision.clearance(q).distance_m == 0.0


@pytest.mark.parametrize("q", FREE)
def test_free_configurations(ws, q):
    assert not ws.collision.in_collision(q)
    assert ws.collision.clearance(q).distance_m > 0.02


def test_paper_via_points_are_free(cell, ws):
    clear = ws.collision.clearance_batch(PAPER_VIA_POINTS)
    assert not ws.collision.in_collision_batch(PAPER_VIA_POINTS).any()
    assert np.all(clear > cell.config.collision_margin_m)


def test_clearance_consistent_with_collision(ws, rng):
    Q = rng.uniform(-np.pi, np.pi, (300, 6))
    hit = ws.collision.in_collision_batch(Q)
    clear = ws.collision.clearance_batch(Q)
    assert hit.any() and (~hit).any()
    assert np.all(clear[hit] == 0.0)
    assert np.all(clear[~hit] > 0.0)


def test_clearance_pruning_is_exact(ws, rng):
    """Mesh pairs skipped by the bounding-box lower bound never hold the minimum."""
    import fcl

    c = ws.collision
    for q in rng.uniform(-np.pi, np.pi, (25, 6)):
        fast = c.clearance(q).distance_m
        c.set_configuration(q)
        brute = min(fcl.distance(a, b, fcl.DistanceRequest(), fcl.DistanceResult()) for a, b, _, _ in c._pairs())
        assert fast == pytest.approx(max(brute, 0.0), abs=1e-9)


def test_ignored_pairs_are_not_checked(cell):
    names = {frozenset((a.split("/")[0], b.split("/")[0])) for a, b in cell.scene.pair_names()}
    for pair in cell.robot.self_collision_ignored:
        assert pair not in names
    assert frozenset(("base_link", "table")) not in names
    assert frozenset(("link2", "table")) in names
    assert frozenset(("scanner", "workpiece")) in names


def test_workspaces_are_independent(cell):
    a, b = cell.workspace(), cell.workspace()
    a.collision.set_configuration(SELF_COLLIDES[0][0])
    assert not b.collision.in_collision(FREE[0])
    assert a.collision.in_collision(SELF_COLLIDES[0][0])
