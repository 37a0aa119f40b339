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


# --- coal (the planner's queries) against python-fcl (the verifier's) and against geometry ---------

def _random_near(cell, rng, n):
    """Configurations (n, 6) uniform in the joint ranges."""
    lim = np.asarray(cell.limits_vendor.position_rad, float)
    return rng.uniform(lim[:, 0], lim[:, 1], size=(n, 6))


def _surface_points(X, shape, step=1e-3):
    """Points (m, 3) in world on the surface of a box (its faces on a grid of ``step``, edges included)
    or on the axis of a capsule (``step`` / 20 apart), and the radius to subtract."""
    import fcl

    if isinstance(shape, fcl.Capsule):
        s = np.linspace(-shape.lz / 2, shape.lz / 2, int(shape.lz / (step / 20)) + 2)
        return X[:3, 3] + s[:, None] * X[:3, 2], float(shape.radius)
    h = np.asarray(shape.side, float) / 2
    pts = []
    for ax in range(3):
        u, v = [a for a in range(3) if a != ax]
        gu = np.linspace(-h[u], h[u], int(2 * h[u] / step) + 2)
        gv = np.linspace(-h[v], h[v], int(2 * h[v] / step) + 2)
        U, V = np.meshgrid(gu, gv)
        for sign in (-1, 1):
            P = np.zeros((U.size, 3))
            P[:, u], P[:, v], P[:, ax] = U.ravel(), V.ravel(), sign * h[ax]
            pts.append(P)
    P = np.concatenate(pts)
    return P @ X[:3, :3].T + X[:3, 3], 0.0


def _distance_to(P, X, shape, mesh_scene=None):
    """(m,) exact distances of world points P (m, 3) to a box, a capsule or (through open3d) the mesh."""
    import fcl

    if mesh_scene is not None:
        import open3d as o3d

        return mesh_scene.compute_distance(o3d.core.Tensor(P.astype(np.float32))).numpy().astype(float)
    L = (P - X[:3, 3]) @ X[:3, :3]
    if isinstance(shape, fcl.Capsule):
        z = np.clip(L[:, 2], -shape.lz / 2, shape.lz / 2)
        return np.linalg.norm(L - np.c_[np.zeros((len(L), 2)), z], axis=1) - shape.radius
    return np.linalg.norm(np.maximum(np.abs(L) - np.asarray(shape.side) / 2, 0.0), axis=1)


def test_coal_distances_of_every_pair_kind_match_geometry_and_never_exceed_it(cell, rng):
    """Capsule-box, capsule-capsule, capsule-mesh, box-box and box-mesh pairs within 8 cm at random
    configurations: coal's distance is at most the true one (the certificate relies on it) and within
    the sampling's resolution of it."""
    import fcl
    import open3d as o3d

    from scancell.cell.collision import CoalWorkspace, CollisionWorkspace

    spec = cell.scene
    cw, fw = CoalWorkspace(spec), CollisionWorkspace(spec)
    V = cell.workpiece.transformed(cell.X_WP)
    mesh = o3d.t.geometry.RaycastingScene()
    mesh.add_triangles(o3d.core.Tensor(V.astype(np.float32)),
                       o3d.core.Tensor(np.asarray(cell.workpiece.triangles, np.uint32)))
    names = spec.pair_names()
    pairs = [(i, ("env", j)) for i, j in spec.pairs_env] + [(i, ("robot", j)) for i, j in spec.pairs_self]
    seen: dict[str, int] = {}
    for q in _random_near(cell, rng, 400):
        dc = cw.pair_distances(q)
        fw.set_configuration(q)
        for k in np.flatnonzero((dc > 1e-3) & (dc < 0.08)):
            i, (kind, j) = pairs[k]
            a = spec.robot[i].make()
            Xa = _pose(fw.robot[i])
            if kind == "env":
                e = spec.env[j]
                b, Xb, scene = e.geometry, np.asarray(e.X_WG), (mesh if e.bound is not None else None)
            else:
                b, Xb, scene = spec.robot[j].make(), _pose(fw.robot[j]), None
            kinds = "-".join(sorted(("mesh" if scene is not None else type(b).__name__.lower(),
                                     type(a).__name__.lower())))
            if seen.get(kinds, 0) >= 25:
                continue
            seen[kinds] = seen.get(kinds, 0) + 1
            P, r = _surface_points(Xa, a)
            sampled = float((_distance_to(P, Xb, b, scene) - r).min())
            resolution = 2e-4 if isinstance(a, fcl.Capsule) else 1e-3
            assert dc[k] <= sampled + 1e-6, (names[k], dc[k], sampled)
            assert dc[k] >= sampled - resolution - 1e-4, (names[k], dc[k], sampled)
    assert {"box-capsule", "capsule-capsule", "capsule-mesh"} <= set(seen), seen


def test_python_fcl_over_estimates_a_capsule_box_distance_that_coal_gets_right(cell):
    """Found by benchmarks/bench_collision.py: libccd's GJK in python-fcl puts link 4's capsule 52.2 mm
    from the scanner box where it is 47.2 mm (dense sampling). Coal is right, which is why the
    verifier's clearance certificate takes the smaller of the two."""
    from scancell.cell.collision import CoalWorkspace, CollisionWorkspace

    spec = cell.scene
    cw, fw = CoalWorkspace(spec), CollisionWorkspace(spec)
    lim = np.asarray(cell.limits_vendor.position_rad, float)
    Q = np.random.default_rng(7).uniform(lim[:, 0], lim[:, 1], size=(5000, 6))
    k = spec.pair_names().index(("link4/0", "scanner/0"))
    d = np.array([[cw.pair_distances(q)[k], CollisionWorkspace.pair_distances(fw, q)[k]] for q in Q])
    worst = int(np.argmax(d[:, 1] - d[:, 0]))
    fw.set_configuration(Q[worst])
    i, j = spec.pairs_self[k - len(spec.pairs_env)]
    P, r = _surface_points(_pose(fw.robot[i]), spec.robot[i].make(), 5e-4)
    sampled = float((_distance_to(P, _pose(fw.robot[j]), spec.robot[j].make()) - r).min())
    assert d[worst, 1] - sampled > 3e-3                      # python-fcl: millimetres too far
    assert sampled - 2e-4 <= d[worst, 0] <= sampled          # coal: right, never too far
    assert cw.checked_pair_distances(Q[worst])[k] == d[worst, 0]


def _pose(obj):
    t = obj.getTransform()
    X = np.eye(4)
    X[:3, :3], X[:3, 3] = t.getRotation(), t.getTranslation()
    return X


def test_coal_and_fcl_agree_on_clearance_over_random_configurations(cell, rng):
    """The planner's yes/no (coal, one call) and the verifier's (python-fcl, pair by pair) agree at
    2000 random configurations and three clearances; below 8 cm coal's distance is never the larger by
    more than its tolerance, and the two differ by more than 1 mm only on capsule-box pairs (python-fcl's
    over-estimate)."""
    from scancell.cell.collision import CoalWorkspace, CollisionWorkspace

    cw, fw = CoalWorkspace(cell.scene), CollisionWorkspace(cell.scene)
    Q = _random_near(cell, rng, 2000)
    for required in (0.0, 0.01, 0.05):
        a = np.array([cw.has_clearance(q, required) for q in Q])
        b = np.array([fw.has_clearance(q, required) for q in Q])
        assert 0.05 < a.mean() < 0.95 and (a == b).mean() >= 0.998, (required, (a == b).mean())
    boxes = {b.name for b in cell.scene.robot if b.link == "scanner"} | {e.name for e in cell.scene.env
                                                                      if e.bound is None}
    names = cell.scene.pair_names()
    for q in Q[:500]:
        dc, df = cw.pair_distances(q), CollisionWorkspace.pair_distances(fw, q)
        near = np.minimum(dc, df) < 0.08
        assert np.all((dc - df)[near] <= 1e-4)
        for k in np.flatnonzero(near & (np.abs(dc - df) > 1e-3)):
            assert set(names[k]) & boxes, names[k]
        assert np.all(cw.checked_pair_distances(q) <= dc + 1e-12)


def test_coal_min_distance_is_the_smallest_exact_pair_distance(cell, rng):
    """The mesh is skipped only when its bounding box is already farther than the best pair."""
    from scancell.cell.collision import CoalWorkspace, CollisionWorkspace

    cw, fw = CoalWorkspace(cell.scene), CollisionWorkspace(cell.scene)
    for q in _random_near(cell, rng, 300):
        exact = cw.pair_distances(q, cap_m=np.inf).min()
        assert abs(cw.min_distance(q) - exact) < 1e-9
        assert cw.min_distance(q) <= fw.clearance(q).distance_m + 1e-4


def test_the_chord_motion_bound_certify_segment_uses_holds_along_random_chords(cell):
    """Seeded: between any two points of a chord, every pair's distance changes by no more than the
    chord's own bound (segment_weights: base @ |dq| + |dq| @ U @ |dq|), which certify_segment
    advances by; and the bound is never looser than the global pair weights."""
    col = cell.workspace().collision
    rng = np.random.default_rng(5)
    lim = np.asarray(cell.limits_vendor.position_rad)
    s = np.linspace(0.0, 1.0, 21)
    for _ in range(60):
        qa = rng.uniform(lim[:, 0] * 0.6, lim[:, 1] * 0.6)
        qb = qa + rng.normal(0.0, 0.3, 6)
        base, U = col.segment_weights(qa, qb)
        assert np.all(base <= col.spec.pair_weights + 1e-15)
        D = np.array([col.pair_distances(qa + si * (qb - qa), cap_m=10.0) for si in s])
        for i in range(0, 21, 4):
            for j in range(i + 1, 21, 2):
                step = np.abs((s[j] - s[i]) * (qb - qa))
                assert np.all(np.abs(D[j] - D[i]) <= base @ step + np.einsum("i,pij,j->p", step, U, step) + 1e-12)
