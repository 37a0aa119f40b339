"""Collision scene: robot capsules and scanner box against the table, the workpiece, fixtures and
each other (minus the ignored pairs), in two independent implementations.

``SceneSpec`` is immutable and built once per cell (geometry, BVH of the workpiece, the pair list,
and the same scene as a Pinocchio GeometryModel over coal). ``CollisionWorkspace`` owns python-fcl
objects whose poses a query sets pair by pair: the verifier's. ``CoalWorkspace`` answers the
planner's questions (clearance of a state, every pair's distance) for all pairs of a configuration
in one Pinocchio call, C++ throughout. The two check each other in the tests. Poses of robot bodies
come from Pinocchio frame placements of the payload model.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import coal
import fcl
import numpy as np
import pinocchio as pin
from scipy.spatial.transform import Rotation

from scancell.cell import transforms as tf

if TYPE_CHECKING:
    from scancell.cell.model import CellModel



@dataclass(frozen=True)
class RobotBody:
    name: str          # e.g. "link3/1"
    link: str          # link (or "scanner") it belongs to
    frame_id: int      # Pinocchio frame of that link
    X_LG: np.ndarray   # (4, 4) geometry in the link frame
    make: Any          # () -> fcl geometry


@dataclass(frozen=True)
class EnvBody:
    name: str
    X_WG: np.ndarray
    geometry: Any      # shared fcl geometry (immutable after construction)
    bound: Any = None              # cheap fcl box enclosing a mesh: its distance bounds the mesh's from below
    X_WBound: np.ndarray | None = None


def _capsule_pose(p0: np.ndarray, p1: np.ndarray) -> tuple[np.ndarray, float]:
    axis = p1 - p0
    length = float(np.linalg.norm(axis))
    R = np.eye(3) if length < 1e-12 else Rotation.align_vectors([axis / length], [[0.0, 0.0, 1.0]])[0].as_matrix()
    return tf.make(R, (p0 + p1) / 2.0), length


def _body_extent(body: RobotBody, cell: CellModel) -> float:
    """Largest distance of a point of the body from its link frame origin."""
    if body.link == "scanner":
        half = np.asarray(cell.config.scanner.body_size) / 2.0
        corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half
        return float(np.linalg.norm(corners + body.X_LG[:3, 3], axis=1).max())
    cap = next(c for c in cell.robot.capsules if c.link == body.link
               and np.allclose((c.p0 + c.p1) / 2.0, body.X_LG[:3, 3]))
    return float(max(np.linalg.norm(cap.p0), np.linalg.norm(cap.p1)) + cap.radius)


def _body_reach(model, body: RobotBody, cell: CellModel) -> tuple[int, np.ndarray]:
    """(k, r): the body rides on joint k (1-based, 0 for the base) and r[j] (6,) bounds its points'
    distance from joint j+1's axis, by the triangle inequality along the chain."""
    n = model.njoints - 1
    frame = model.frames[body.frame_id]
    k = int(frame.parentJoint)
    local = float(np.linalg.norm(frame.placement.translation)) + _body_extent(body, cell)
    r = np.zeros(n)
    for j in range(1, k + 1):
        chain = sum(float(np.linalg.norm(model.jointPlacements[i].translation)) for i in range(j + 1, k + 1))
        r[j - 1] = chain + local
    return k, r


def _pair_weights(model, bodies, cell: CellModel, pairs_env, pairs_self) -> np.ndarray:
    """W (pairs, 6): for a joint displacement dq, the distance of a checked pair changes by at most
    W @ |dq|. A body against the environment moves with every joint up to its own; two robot bodies
    move relative to each other only through the joints between them."""
    reach = [_body_reach(model, b, cell) for b in bodies]
    rows = [reach[i][1] for i, _ in pairs_env]
    for i, j in pairs_self:
        (ki, ri), (kj, rj) = reach[i], reach[j]
        lo, hi, r = (ki, kj, rj) if ki <= kj else (kj, ki, ri)
        w = np.zeros_like(r)
        w[lo:hi] = r[lo:hi]
        rows.append(w)
    return np.array(rows)


def _pair_movers(model, bodies, pairs_env, pairs_self):
    """Per pair: the body whose motion changes the pair's distance and the joints [lo, hi) that move
    it relative to the other side."""
    k = [int(model.frames[b.frame_id].parentJoint) for b in bodies]
    mover, lo, hi = [], [], []
    for i, _ in pairs_env:
        mover.append(i), lo.append(0), hi.append(k[i])
    for i, j in pairs_self:
        a, b = (i, j) if k[i] <= k[j] else (j, i)
        mover.append(b), lo.append(k[a]), hi.append(k[b])
    return np.array(mover), np.array(lo), np.array(hi)


def _body_points(body: RobotBody, cell: CellModel) -> tuple[np.ndarray, float]:
    """Points (m, 3) in the link frame whose spheres of the returned radius cover the body."""
    if body.link == "scanner":
        half = np.asarray(cell.config.scanner.body_size) / 2.0
        corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half
        return corners + body.X_LG[:3, 3], 0.0
    cap = next(c for c in cell.robot.capsules if c.link == body.link
               and np.allclose((c.p0 + c.p1) / 2.0, body.X_LG[:3, 3]))
    return np.stack([cap.p0, cap.p1]), float(cap.radius)


def _bvh(vertices: np.ndarray, triangles: np.ndarray) -> fcl.BVHModel:
    m = fcl.BVHModel()
    m.beginModel(len(vertices), len(triangles))
    m.addSubModel(np.asarray(vertices, dtype=float), np.asarray(triangles, dtype=np.int64))
    m.endModel()
    return m


@dataclass(frozen=True)
class SceneSpec:
    """Everything constant about collision checking in one cell."""

    robot: tuple[RobotBody, ...]
    env: tuple[EnvBody, ...]
    pairs_env: tuple[tuple[int, int], ...]    # (robot body index, env body index)
    pairs_self: tuple[tuple[int, int], ...]   # (robot body index, robot body index)
    X_WB: np.ndarray
    pin_model: Any
    axis_reach: np.ndarray   # (6,) R_j: no robot-body point is farther than R_j from joint j's axis
    pair_weights: np.ndarray  # (pairs, 6): a pair's distance changes by at most W @ |dq|
    pair_mover: np.ndarray    # (pairs,) body index whose motion changes the pair's distance
    pair_joints: np.ndarray   # (pairs, 2) joints [lo, hi) that move it
    body_reach: np.ndarray    # (bodies, 6) chain bound of each body's distance from each joint axis
    body_points: tuple               # per body: (points (m, 3) in its link frame, radius)
    coal: Any                        # CoalScene: the same bodies and pairs for coal

    @staticmethod
    def from_cell(cell: CellModel) -> SceneSpec:
        model = cell.pin_model
        bodies: list[RobotBody] = []
        counts: dict[str, int] = {}
        for c in cell.robot.capsules:
            X, length = _capsule_pose(c.p0, c.p1)
            k = counts.get(c.link, 0)
            counts[c.link] = k + 1
            r = c.radius
            bodies.append(RobotBody(f"{c.link}/{k}", c.link, model.getFrameId(c.link), tf.frozen(X),
                                    lambda r=r, length=length: fcl.Capsule(r, length)))
        s = cell.config.scanner
        size = tuple(float(v) for v in s.body_size)
        bodies.append(RobotBody("scanner/0", "scanner", model.getFrameId("scanner"),
                                tf.frozen(tf.make(np.eye(3), s.body_center)), lambda size=size: fcl.Box(*size)))

        cfg = cell.config
        env: list[EnvBody] = []
        tsize = cfg.table_size
        center = np.array([cfg.table_center_xy[0], cfg.table_center_xy[1], cfg.table_top_z - tsize[2] / 2.0])
        env.append(EnvBody("table", tf.frozen(tf.make(np.eye(3), center)), fcl.Box(*tsize)))
        wp = cell.workpiece
        lo, hi = wp.bounds
        X_WBound = cfg.X_WP @ tf.make(np.eye(3), (lo + hi) / 2.0)
        env.append(EnvBody("workpiece", tf.frozen(cfg.X_WP), _bvh(wp.vertices, wp.triangles),
                           fcl.Box(*np.maximum(hi - lo, 1e-6)), tf.frozen(X_WBound)))
        for f in cfg.fixtures:
            env.append(EnvBody(f"fixture:{f.name}", tf.frozen(tf.make(np.eye(3), f.center)), fcl.Box(*f.size)))

        ignored = cell.robot.self_collision_ignored
        static = set(cell.robot.static_links)
        pairs_env = tuple((i, j) for i, b in enumerate(bodies) for j, e in enumerate(env)
                          if not (e.name == "table" and b.link in static))
        pairs_self = tuple((i, j) for i in range(len(bodies)) for j in range(i + 1, len(bodies))
                           if bodies[i].link != bodies[j].link
                           and frozenset((bodies[i].link, bodies[j].link)) not in ignored)
        W = _pair_weights(model, bodies, cell, pairs_env, pairs_self)
        mover, lo, hi = _pair_movers(model, bodies, pairs_env, pairs_self)
        reach = np.array([_body_reach(model, b, cell)[1] for b in bodies])
        return SceneSpec(tuple(bodies), tuple(env), pairs_env, pairs_self, cfg.X_WB, model,
                         tf.frozen(W.max(axis=0)), tf.frozen(W), mover, np.stack([lo, hi], 1), tf.frozen(reach),
                         tuple(_body_points(b, cell) for b in bodies),
                         CoalScene.build(model, bodies, env, pairs_env, pairs_self, cfg.X_WB, wp))

    def pair_names(self) -> list[tuple[str, str]]:
        return ([(self.robot[i].name, self.env[j].name) for i, j in self.pairs_env]
                + [(self.robot[i].name, self.robot[j].name) for i, j in self.pairs_self])


def _coal_shape(shape, workpiece):
    if isinstance(shape, fcl.Capsule):
        return coal.Capsule(float(shape.radius), float(shape.lz))
    if isinstance(shape, fcl.Box):
        return coal.Box(*[float(v) for v in shape.side])
    m = coal.BVHModelOBBRSS()
    m.beginModel(len(workpiece.triangles), len(workpiece.vertices))
    m.addVertices(np.asarray(workpiece.vertices, dtype=float))
    m.addTriangles(np.asarray(workpiece.triangles, dtype=np.int32))
    m.endModel()
    return m


@dataclass(frozen=True)
class CoalScene:
    """The scene as one Pinocchio GeometryModel: robot bodies on their frames, the environment on
    the universe (in the base frame: the arm's model has its base at the origin). Collision pairs
    0..n-1 are the scene's pairs in :meth:`SceneSpec.pair_names` order; after them, one pair per
    mesh pair with the mesh's bounding box, a cheap lower bound of the mesh's distance."""

    model: Any                    # pinocchio.GeometryModel
    n_pairs: int
    mesh_pairs: tuple[int, ...]   # pairs with a mesh
    bound_pairs: tuple[int, ...]  # for each, its (body, bounding box) pair

    @staticmethod
    def build(model, bodies, env, pairs_env, pairs_self, X_WB, workpiece) -> CoalScene:
        gm = pin.GeometryModel()
        X_BW = tf.inverse(X_WB)
        robot = []
        for b in bodies:
            f = model.frames[b.frame_id]
            robot.append(gm.addGeometryObject(pin.GeometryObject(
                b.name, f.parentJoint, b.frame_id, f.placement * pin.SE3(b.X_LG), _coal_shape(b.make(), workpiece))))
        world, bound = [], {}
        for j, e in enumerate(env):
            world.append(gm.addGeometryObject(pin.GeometryObject(
                e.name, 0, 0, pin.SE3(X_BW @ e.X_WG), _coal_shape(e.geometry, workpiece))))
            if e.bound is not None:
                bound[j] = gm.addGeometryObject(pin.GeometryObject(
                    f"{e.name}:bound", 0, 0, pin.SE3(X_BW @ e.X_WBound), _coal_shape(e.bound, workpiece)))
        for i, j in pairs_env:
            gm.addCollisionPair(pin.CollisionPair(robot[i], world[j]))
        for i, j in pairs_self:
            gm.addCollisionPair(pin.CollisionPair(robot[i], robot[j]))
        n = len(pairs_env) + len(pairs_self)
        mesh = tuple(k for k, (i, j) in enumerate(pairs_env) if j in bound)
        for k in mesh:
            i, j = pairs_env[k]
            gm.addCollisionPair(pin.CollisionPair(robot[i], bound[j]))
        return CoalScene(gm, n, mesh, tuple(range(n, n + len(mesh))))


@dataclass(frozen=True)
class Contact:
    """Closest or colliding pair of a configuration; distance < 0 is not reported (FCL gives 0 then)."""

    distance_m: float
    body_a: str
    body_b: str


def _fcl_tf(X: np.ndarray) -> fcl.Transform:
    return fcl.Transform(X[:3, :3], X[:3, 3])


class CollisionWorkspace:
    """FCL objects for one thread; queries set robot poses from a configuration then test pairs."""

    def __init__(self, spec: SceneSpec) -> None:
        self.spec = spec
        self.data = spec.pin_model.createData()
        self.robot = [fcl.CollisionObject(b.make(), fcl.Transform()) for b in spec.robot]
        self.env = [fcl.CollisionObject(e.geometry, _fcl_tf(e.X_WG)) for e in spec.env]
        self.env_bound = [None if e.bound is None or e.X_WBound is None else
                          fcl.CollisionObject(e.bound, _fcl_tf(e.X_WBound))
                          for e in spec.env]
        self._creq = fcl.CollisionRequest()
        self._dreq = fcl.DistanceRequest()
        self._axis_cache: dict[bytes, np.ndarray] = {}

    def set_configuration(self, q: np.ndarray) -> None:
        pin.framesForwardKinematics(self.spec.pin_model, self.data, np.asarray(q, dtype=float))
        X_WB = self.spec.X_WB
        for obj, body in zip(self.robot, self.spec.robot):
            X = X_WB @ self.data.oMf[body.frame_id].homogeneous @ body.X_LG
            obj.setTransform(_fcl_tf(X))

    def _pairs(self):
        for i, j in self.spec.pairs_env:
            yield self.robot[i], self.env[j], i, ("env", j)
        for i, j in self.spec.pairs_self:
            yield self.robot[i], self.robot[j], i, ("robot", j)

    def _name(self, kind_j) -> str:
        kind, j = kind_j
        return self.spec.env[j].name if kind == "env" else self.spec.robot[j].name

    def in_collision(self, q: np.ndarray) -> bool:
        """True if any checked pair touches at configuration q (6,)."""
        return self.first_contact(q) is not None

    def first_contact(self, q: np.ndarray) -> Contact | None:
        """The first colliding pair at q, or None when q is free."""
        self.set_configuration(q)
        for a, b, i, kj in self._pairs():
            res = fcl.CollisionResult()
            if fcl.collide(a, b, self._creq, res):
                return Contact(0.0, self.spec.robot[i].name, self._name(kj))
        return None

    def clearance(self, q: np.ndarray) -> Contact:
        """Minimum distance over all checked pairs at q (0 when in collision), and the pair.

        Exact: a mesh pair is skipped only when the distance to the mesh's bounding box (a lower
        bound) already exceeds the best distance found.
        """
        self.set_configuration(q)
        best_d, best = np.inf, ("", "")
        deferred = []
        for a, b, i, kj in self._pairs():
            bound = self.env_bound[kj[1]] if kj[0] == "env" else None
            if bound is not None:
                deferred.append((fcl.distance(a, bound, self._dreq, fcl.DistanceResult()), a, b, i, kj))
                continue
            d = fcl.distance(a, b, self._dreq, fcl.DistanceResult())
            if d < best_d:
                best_d, best = d, (self.spec.robot[i].name, self._name(kj))
        deferred.sort(key=lambda t: t[0])
        for lower, a, b, i, kj in deferred:
            if lower >= best_d:
                break
            d = fcl.distance(a, b, self._dreq, fcl.DistanceResult())
            if d < best_d:
                best_d, best = d, (self.spec.robot[i].name, self._name(kj))
        return Contact(max(float(best_d), 0.0), *best)

    def has_clearance(self, q: np.ndarray, required_m: float) -> bool:
        """True if every checked pair is at least ``required_m`` apart at q; stops at the first pair
        that is closer, and skips a mesh when its bounding box is already far enough."""
        self.set_configuration(q)
        for a, b, _, kj in self._pairs():
            bound = self.env_bound[kj[1]] if kj[0] == "env" else None
            if bound is not None and fcl.distance(a, bound, self._dreq, fcl.DistanceResult()) >= required_m:
                continue
            if fcl.distance(a, b, self._dreq, fcl.DistanceResult()) < required_m:
                return False
        return True

    def in_collision_batch(self, Q: np.ndarray) -> np.ndarray:
        """(N,) bool for configurations Q (N, 6)."""
        return np.array([self.in_collision(q) for q in np.asarray(Q, dtype=float)], dtype=bool)

    def clearance_batch(self, Q: np.ndarray) -> np.ndarray:
        """(N,) minimum clearance in m for configurations Q (N, 6)."""
        return np.array([self.clearance(q).distance_m for q in np.asarray(Q, dtype=float)])

    def motion_bound(self, dq: np.ndarray) -> np.ndarray:
        """Upper bound (...) of how far any robot point moves for joint displacements dq (..., 6)."""
        return np.abs(dq) @ self.spec.axis_reach

    def axis_distances(self, q: np.ndarray) -> np.ndarray:
        """(bodies, 6): the largest distance of each robot body from each joint's axis at q. The last
        few configurations are remembered (consecutive chords share their ends)."""
        q = np.asarray(q, dtype=float)
        key = q.tobytes()
        cache = self._axis_cache
        if key in cache:
            return cache[key]
        spec = self.spec
        model, data = spec.pin_model, self.data
        pin.framesForwardKinematics(model, data, q)       # the frames only: no collision object is moved
        nj = model.njoints - 1
        out = np.zeros((len(spec.robot), nj))
        O = np.array([data.oMi[j].translation for j in range(1, model.njoints)])  # noqa: E741 - joint origins (6, 3)
        Z = np.array([data.oMi[j].rotation[:, 2] for j in range(1, model.njoints)])  # (6, 3)
        for b, body in enumerate(spec.robot):
            pts, radius = spec.body_points[b]
            X = data.oMf[body.frame_id].homogeneous
            P = pts @ X[:3, :3].T + X[:3, 3]
            k = int(model.frames[body.frame_id].parentJoint)
            if k == 0:
                continue
            r = P[None, :, :] - O[:k, None, :]                                     # (k, points, 3)
            along = np.einsum("kpi,ki->kp", r, Z[:k])
            out[b, :k] = np.linalg.norm(r - along[..., None] * Z[:k, None, :], axis=2).max(axis=1) + radius
        if len(cache) >= 8:
            cache.pop(next(iter(cache)))
        out.setflags(write=False)
        cache[key] = out
        return out

    def segment_weights(self, qa: np.ndarray, qb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Tight motion bounds for the chord qa -> qb and small deviations dq from it.

        Returns (base (pairs, 6), U (pairs, 6, 6)) such that any pair's distance at chord point plus
        dq differs from its chord value by at most base @ |dq| + |dq| @ U @ |dq|: the pair's mover is
        at most base_j from joint j's axis along the chord (its actual distances at the ends plus
        half the motion the later joints give it), and the later joints' share of dq adds U.
        """
        spec = self.spec
        Da, Db = self.axis_distances(qa), self.axis_distances(qb)
        dq = np.abs(np.asarray(qb, float) - np.asarray(qa, float))
        R = spec.body_reach                                        # (bodies, 6)
        later = np.triu(np.ones((6, 6)), 1)                        # later[j, i] = 1 for i > j
        chord = (R * dq[None, :]) @ later.T                        # (bodies, 6): sum_{i>j} R_i |dq_i|
        per_body = (Da + Db + chord) / 2.0
        mover, (lo, hi) = spec.pair_mover, spec.pair_joints.T
        J = np.arange(6)
        active = (J[None, :] >= lo[:, None]) & (J[None, :] < hi[:, None])   # (pairs, 6)
        base = np.where(active, np.minimum(np.maximum(per_body[mover], 0.0), spec.pair_weights), 0.0)
        U = active[:, :, None] * later[None] * R[mover][:, None, :]
        return base, U

    def pair_distances(self, q: np.ndarray, cap_m: float = 0.08, only: np.ndarray | None = None) -> np.ndarray:
        """(pairs,) lower bounds of every checked pair's distance at q (0 when touching), exact below
        ``cap_m``; a mesh pair whose bounding box is already ``cap_m`` away reports the box distance.
        ``only`` (pairs,) bool: measure those pairs, the others are +inf."""
        self.set_configuration(q)
        out = np.full(len(self.spec.pairs_env) + len(self.spec.pairs_self), np.inf)
        for k, (a, b, _, kj) in enumerate(self._pairs()):
            if only is not None and not only[k]:
                continue
            bound = self.env_bound[kj[1]] if kj[0] == "env" else None
            if bound is not None:
                d = fcl.distance(a, bound, self._dreq, fcl.DistanceResult())
                if d >= cap_m:
                    out[k] = d
                    continue
            out[k] = fcl.distance(a, b, self._dreq, fcl.DistanceResult())
        return np.maximum(out, 0.0)

    def certify_segment(self, qa: np.ndarray, qb: np.ndarray, required_m: float, tol_m: float = 2e-3,
                        near_m: float = 0.06, max_checks: int = 2000, da: np.ndarray | None = None,
                        db: np.ndarray | None = None, weights: tuple | None = None) -> tuple[bool, np.ndarray, int]:
        """Is the straight joint motion qa -> qb at least ``required_m`` from every obstacle, for all s?

        Conservative advancement per pair: with distances d_a, d_b at the ends and the pair's motion
        bound L between them, every intermediate configuration has the pair at least (d_a + d_b - L) / 2
        apart; sub-segments whose bound is below ``required_m`` are bisected. L is the chord's own
        (:meth:`segment_weights`: base @ |dq| + |dq| @ U @ |dq| for a piece dq of the chord, the movers'
        actual distances from the axes along it), never more than the global ``pair_weights @ |dq|``.
        ``weights``: the chord's :meth:`segment_weights`, when the caller has them.
        Returns (certified, per-pair lower bounds (pairs,) over the whole segment, queries used).
        """
        qa, qb = np.asarray(qa, float), np.asarray(qb, float)
        base, U = weights if weights is not None else self.segment_weights(qa, qb)  # every point of the chord moves its pairs at most this
        W = self.spec.pair_weights
        checks = int(da is None) + int(db is None)
        da = self.pair_distances(qa) if da is None else da
        db = self.pair_distances(qb) if db is None else db
        lower = np.full(len(da), np.inf)
        stack = [(qa, qb, da, db)]
        while stack:
            a, b, d0, d1 = stack.pop()
            step = np.abs(b - a)
            reach = np.minimum(base @ step + np.einsum("i,pij,j->p", step, U, step), W @ step)
            lb = (d0 + d1 - reach) / 2.0
            sampled = np.minimum(d0, d1)
            if min(d0.min(), d1.min()) < required_m:
                lower = np.minimum(lower, np.minimum(lb, sampled))
                return False, np.maximum(lower, 0.0), checks
            if (lb.min() >= required_m and np.all(lb >= np.minimum(sampled - tol_m, near_m))) or reach.max() <= tol_m \
                    or checks >= max_checks:
                lower = np.minimum(lower, lb)
                continue
            m = (a + b) / 2.0
            dm = self.pair_distances(m)
            checks += 1
            stack.append((a, m, d0, dm))
            stack.append((m, b, dm, d1))
        return bool(lower.min() >= required_m), np.maximum(lower, 0.0), checks


class CoalWorkspace(CollisionWorkspace):
    """The planner's collision queries through coal, all pairs of a configuration in one call.

    ``has_clearance`` is one ``pinocchio.computeCollisions`` with every pair's security margin at the
    required clearance (coal culls the mesh by its bounding volumes); ``pair_distances`` is one
    ``pinocchio.computeDistances`` over the primitive pairs and the meshes' bounding boxes, then the
    exact mesh distance only where the box is nearer than the cap. Distances are lowered by
    ``DISTANCE_TOLERANCE_M``, more than GJK's duality gap at its absolute tolerance: a reported
    distance never exceeds the true one, which the clearance certificate needs. The python-fcl
    queries it inherits (contacts, the closest pair) stay the verifier's.
    """

    DISTANCE_TOLERANCE_M = 1e-5

    def __init__(self, spec: SceneSpec) -> None:
        super().__init__(spec)
        cs = spec.coal
        self._gm, self._n = cs.model, cs.n_pairs
        self._mesh = list(zip(cs.mesh_pairs, cs.bound_pairs))
        self._pdata = spec.pin_model.createData()
        self._gcol = pin.GeometryData(cs.model)      # the scene's pairs: yes or no
        self._gdist = pin.GeometryData(cs.model)     # primitives and mesh bounds: distances
        for k in cs.bound_pairs:
            self._gcol.deactivateCollisionPair(k)
        for k in cs.mesh_pairs:
            self._gdist.deactivateCollisionPair(k)
        for r in self._gcol.collisionRequests:
            r.enable_contact = False
        for r in self._gdist.distanceRequests:
            r.gjk_convergence_criterion = coal.GJKConvergenceCriterion.DualityGap
            r.gjk_convergence_criterion_type = coal.GJKConvergenceCriterionType.Absolute
            r.gjk_tolerance = self.DISTANCE_TOLERANCE_M / 10.0
        self._margin: float | None = None

    def has_clearance(self, q: np.ndarray, required_m: float) -> bool:
        """True if every checked pair is at least ``required_m`` apart at q (6,)."""
        if required_m != self._margin:
            for r in self._gcol.collisionRequests:
                r.security_margin = float(required_m)
            self._margin = required_m
        return not pin.computeCollisions(self.spec.pin_model, self._pdata, self._gm, self._gcol,
                                         np.asarray(q, dtype=float), True)

    def _distances(self, q: np.ndarray):
        """One computeDistances at q over the primitive pairs and the mesh bounds; their results."""
        pin.computeDistances(self.spec.pin_model, self._pdata, self._gm, self._gdist, np.asarray(q, dtype=float))
        return self._gdist.distanceResults

    def pair_distances(self, q: np.ndarray, cap_m: float = 0.08, only: np.ndarray | None = None) -> np.ndarray:
        """(pairs,) lower bounds of every checked pair's distance at q (0 when touching), exact below
        ``cap_m`` (to the tolerance); a mesh pair whose bounding box is ``cap_m`` away reports the box.
        ``only``: as the base class's (one call measures every pair; the others are reported +inf)."""
        if only is not None:
            return np.where(only, self.pair_distances(q, cap_m), np.inf)
        gd, res = self._gdist, self._distances(q)
        out = np.array([r.min_distance for r in res])[:self._n]       # iterated: each index would wrap anew
        for k, kb in self._mesh:
            d = res[kb].min_distance
            out[k] = d if d >= cap_m else pin.computeDistance(self._gm, gd, k).min_distance
        return np.maximum(out - self.DISTANCE_TOLERANCE_M, 0.0)

    def min_distance(self, q: np.ndarray) -> float:
        """The smallest pair distance at q (0 when touching), exact to the tolerance: a mesh pair is
        computed only when its bounding box is nearer than the best distance found."""
        gd, res = self._gdist, self._distances(q)
        mesh = {k for k, _ in self._mesh}
        best = min(res[k].min_distance for k in range(self._n) if k not in mesh)
        for d, k in sorted((res[kb].min_distance, k) for k, kb in self._mesh):
            if d >= best:
                break
            best = min(best, pin.computeDistance(self._gm, gd, k).min_distance)
        return max(float(best) - self.DISTANCE_TOLERANCE_M, 0.0)

    def checked_pair_distances(self, q: np.ndarray, cap_m: float = 0.08) -> np.ndarray:
        """(pairs,) the verifier's distances at q: coal's lower bound of every pair, and for each pair
        coal puts within ``cap_m`` the smaller of it and python-fcl's (libccd's GJK in python-fcl
        over-estimates some capsule-box distances, by 5 mm in one case found, so neither alone is
        trusted where a pair is near; a pair coal puts beyond the cap has that much slack)."""
        dc = self.pair_distances(q, cap_m)
        near = dc < cap_m
        if not near.any():
            return dc
        return np.minimum(dc, CollisionWorkspace.pair_distances(self, q, cap_m, near))
