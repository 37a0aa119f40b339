"""Duration optimisation: the time-optimal anchor, NSGA-II over (time, jerk, energy), and the
paper's weighted-sum method (grey wolf optimiser, and pymoo's DE for comparison).

Problem (:class:`service.timing.TimingProblem`), algorithm settings (:class:`OptimizerSettings`),
termination (generations) and result (:class:`TimingResult`) are kept apart, as in pymoo.
"""
from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum

import numpy as np
from pymoo.core.callback import Callback
from pymoo.core.problem import Problem
from pymoo.core.termination import Termination as PymooTermination
from pymoo.termination.max_gen import MaximumGenerationTermination
from scipy.optimize import minimize as scipy_minimize

from scancell.cell.config import OptimizerConfig
from scancell.schemas.errors import ErrorCode, PlanError
from scancell.service.planning.termination import NEVER, Termination
from scancell.service.planning.timing import JOINT_LIMITS, Evaluation, TimingProblem

_DEFAULT = OptimizerConfig()     # the defaults of every operator setting: written once, in cell.config


class Algorithm(str, Enum):
    NSGA2 = "nsga2"
    WEIGHTED = "weighted"


@dataclass(frozen=True)
class OptimizerSettings:
    """Population, generations and seed come from the cell's planning config (or the paper's
    reference for its experiment); the operators are the paper's (crossover 0.8, mutation 0.05 per
    variable; GWO with 10 agents and 10 iterations)."""

    population: int
    generations: int
    seed: int
    algorithm: Algorithm = Algorithm(_DEFAULT.algorithm)
    crossover: float = _DEFAULT.crossover
    mutation: float = _DEFAULT.mutation
    weights: tuple[float, float, float] = _DEFAULT.weights
    weighted_solver: str = _DEFAULT.weighted_solver        # gwo | de
    gwo_agents: int = _DEFAULT.gwo_agents
    gwo_iterations: int = _DEFAULT.gwo_iterations
    de_population: int = _DEFAULT.de_population
    de_generations: int = _DEFAULT.de_generations

    @staticmethod
    def of(config: OptimizerConfig) -> OptimizerSettings:
        """From a :class:`scancell.cell.config.OptimizerConfig` (a cell's, with a task's overrides)."""
        return OptimizerSettings(int(config.population), int(config.generations), int(config.seed),
                                 Algorithm(config.algorithm), float(config.crossover), float(config.mutation),
                                 config.weights, config.weighted_solver, int(config.gwo_agents),
                                 int(config.gwo_iterations), int(config.de_population), int(config.de_generations))


@dataclass(frozen=True)
class Anchor:
    """A decision vector x (m,) and its evaluation; ``durations_s`` (n,) are its segment durations."""

    x: np.ndarray
    evaluation: Evaluation

    @property
    def durations_s(self) -> np.ndarray:
        return self.evaluation.H[0]


@dataclass
class TimingResult:
    """Non-dominated feasible decision vectors X (K, m) with objectives F (K, 3), and the anchors
    (``evaluation.H`` (K, n) holds their segment durations)."""

    X: np.ndarray
    F: np.ndarray
    evaluation: Evaluation
    fastest: Anchor
    slowest: Anchor
    algorithm: str
    n_evaluations: int
    timings_ms: dict = field(default_factory=dict)
    history: list = field(default_factory=list)   # per generation: (gen, n_front, min F)


ProgressFn = Callable[[str, int, int, np.ndarray | None], None]


def _feasible_scale(problem: TimingProblem, h: np.ndarray, lo: float = 1e-3, hi: float = 1e3) -> float:
    """Smallest uniform factor s in [lo, hi] with s * h feasible (kinematic limits scale monotonically)."""
    grid = np.geomspace(lo, hi, 48)
    for _ in range(4):
        ev = problem.evaluate(grid[:, None] * h[None, :])
        ok = ev.feasible
        if not ok.any():
            return np.inf
        k = int(np.argmax(ok))
        if k == 0:
            return float(grid[0])
        grid = np.geomspace(grid[k - 1], grid[k], 16)
    ok = problem.evaluate(grid[:, None] * h[None, :]).feasible
    return float(grid[int(np.argmax(ok))])


def rest_to_rest_estimate(problem: TimingProblem) -> np.ndarray:
    """Per-segment durations of a rest-to-rest quintic under the limits: a shape for the first guess."""
    dq = np.abs(np.diff(problem.via_points, axis=0))          # (n, J)
    lim = problem.limits
    t = np.maximum.reduce([1.875 * dq / lim.velocity_rad_s,
                           np.sqrt(5.7735 * dq / lim.acceleration_rad_s2),
                           np.cbrt(60.0 * dq / lim.jerk_rad_s3)])
    return np.maximum(t.max(axis=1), 1e-2)


def _segment_ratios(ev: Evaluation, extra_orders) -> np.ndarray:  # (P, n)
    """(P, n) per segment the factor its duration should grow by to meet its tightest limit."""
    G = ev.G_segments                                          # (P, n, 5, J)
    ratio = np.zeros(G.shape[:2])
    for k, order in enumerate(c.order for c in JOINT_LIMITS):
        if order:
            r = np.maximum(G[:, :, k, :].max(axis=2) + 1.0, 1e-9) ** (1.0 / order)
            ratio = np.maximum(ratio, r)
    for k, order in enumerate(extra_orders):
        if order:
            r = np.maximum(ev.G_extra_segments[:, :, k] + 1.0, 1e-9) ** (1.0 / order)
            ratio = np.maximum(ratio, r)
    return np.where(ratio > 0, ratio, 1.0)


def _rebalance(problem: TimingProblem, h: np.ndarray, iterations: int = 30) -> np.ndarray:
    """Per-segment rescaling towards every segment being as tight as its neighbours allow: each
    segment's duration moves by the (damped) factor its tightest limit asks for, then the vector is
    scaled back to feasibility. Keeps the best feasible vector; cheap for many segments."""
    extra_orders = tuple(c.order for c in problem.constraints)
    w = problem.time_weights
    best = h.copy()
    ev = problem.evaluate(h[None])
    for _ in range(iterations):
        ratio = _segment_ratios(ev, extra_orders)
        ratio = (ratio if problem.variables is None else problem.variables.per_variable_max(ratio))[0]
        # damped steps, each scaled up towards feasibility: a batch of tries instead of a search
        # (constraints that do not scale with the durations, such as pass tracking, can refuse a full step)
        tries = np.vstack([np.geomspace(1.0, 1.3, 8)[:, None] * (h * ratio ** damp)[None] for damp in (0.6, 0.3, 0.1)])
        evs = problem.evaluate(tries)
        ok = np.flatnonzero(evs.feasible)
        if not len(ok):
            break
        k = int(ok[np.argmin(tries[ok] @ w)])
        h = tries[k]
        ev = problem.evaluate(h[None])
        if h @ w < best @ w:
            best = h.copy()
        if np.all(np.abs(ratio - 1.0) < 2e-3):
            break
    return best


def time_optimal(problem: TimingProblem, max_iter: int = 60, max_slsqp_segments: int = 40,
                 termination: Termination = NEVER) -> Anchor:
    """The fastest feasible duration vector under the problem's limits.

    A rest-to-rest estimate scaled to feasibility, rebalanced segment by segment, then refined by
    SLSQP on sum(h) with one constraint per segment (its tightest limit; finite-difference Jacobian
    from one batched evaluation) when there are at most ``max_slsqp_segments`` segments (its cost
    grows with n^3; beyond that the rebalanced vector is within a few per cent), and scaled back
    inside the feasible set. Raises INFEASIBLE naming
    the binding limit when nothing is feasible; TIMEOUT (BUSY) between SLSQP iterations once
    ``termination`` expires.
    """
    h0 = problem.variables_from(rest_to_rest_estimate(problem))
    s = _feasible_scale(problem, h0)
    if not np.isfinite(s):
        ev = problem.evaluate(h0[None] * 1e3)
        kind, joint, ratio = ev.binding(0, _joint_names(problem), problem.extra_kinds)
        where = f" of {joint}" if joint else ""
        raise PlanError(ErrorCode.INFEASIBLE,
                        f"no timing satisfies the limits even when very slow: {kind}{where} at "
                        f"{ratio:.2f}x its limit; check the via-points against the joint ranges",
                        {"limit": kind, "joint": joint, "ratio": ratio,
                         "segments": np.flatnonzero(ev.G_extra_segments[0].max(axis=1) > 0).tolist()
                         if ev.G_extra_segments.shape[2] else []})
    x0 = _rebalance(problem, s * h0 * 1.02)
    n = len(x0)
    if n > max_slsqp_segments or n * problem.n_segments > 4000:
        return Anchor(x0, problem.evaluate(x0[None]))
    n_seg = problem.n_segments
    w = problem.time_weights
    eps = 1e-6
    cache: dict = {}

    def seg_constraints(ev):
        g = np.concatenate([ev.G_segments.reshape(len(ev.F), n_seg, -1), ev.G_extra_segments], axis=2)
        return np.nan_to_num(g.max(axis=2), nan=1e3, posinf=1e3)

    def batch(x):
        key = x.tobytes()
        if key not in cache:
            X = np.vstack([x, x + eps * np.eye(n) * np.maximum(x, 1e-3)[:, None]])
            g = seg_constraints(problem.evaluate(X))
            cache.clear()
            cache[key] = (g[0], (g[1:] - g[0]) / (eps * np.maximum(x, 1e-3)[:, None]))
        return cache[key]

    res = scipy_minimize(
        lambda x: float(x @ w), x0, jac=lambda x: w, method="SLSQP",
        bounds=[(1e-3, None)] * n,
        constraints=[{"type": "ineq", "fun": lambda x: -batch(x)[0], "jac": lambda x: -batch(x)[1].T}],
        options={"maxiter": max_iter, "ftol": 1e-7}, callback=lambda xk: termination.check("anchor"),
    )
    x = np.maximum(res.x, 1e-3)
    best = x0
    if problem.evaluate(x[None]).feasible[0] and x @ w < best @ w:
        best = x
    else:
        sx = _feasible_scale(problem, x, 0.9, 1.2)
        if np.isfinite(sx) and sx * (x @ w) < x0 @ w:
            best = sx * x
    return Anchor(best, problem.evaluate(best[None]))


def _joint_names(problem: TimingProblem) -> tuple[str, ...]:
    return tuple(f"joint{i + 1}" for i in range(problem.via_points.shape[1]))


class _PymooTiming(Problem):
    """pymoo view of a TimingProblem: vectorised over the population."""

    def __init__(self, problem: TimingProblem, xl: np.ndarray, xu: np.ndarray):
        super().__init__(n_var=len(xl), n_obj=3, n_ieq_constr=problem.n_constraints, xl=xl, xu=xu)
        self.timing = problem
        self.n_calls = 0

    def _evaluate(self, X, out, *args, **kwargs):
        self.n_calls += len(X)
        out["F"], out["G"] = _finite_FG(self.timing.evaluate(X))


def _finite_FG(ev: Evaluation) -> tuple[np.ndarray, np.ndarray]:
    """Objectives and constraints with non-finite values (a failed evaluation) made merely very bad."""
    return np.where(np.isfinite(ev.F), ev.F, 1e12), np.where(np.isfinite(ev.G), ev.G, 1e12)


@dataclass(frozen=True)
class _Start:
    """Where NSGA-II starts: the anchors, the decision box and the seeded first population."""

    fastest: Anchor
    slowest: Anchor
    xl: np.ndarray
    xu: np.ndarray
    rng: np.random.Generator
    X0: np.ndarray
    anchors_ms: float


def _start(problem: TimingProblem, settings: OptimizerSettings, fastest: Anchor | None,
           termination: Termination) -> _Start:
    t0 = time.perf_counter()
    fastest = fastest or time_optimal(problem, termination=termination)
    xl, xu = bounds(problem, fastest)
    slowest = Anchor(xu.copy(), problem.evaluate(xu[None]))
    anchors_ms = (time.perf_counter() - t0) * 1e3
    rng = np.random.default_rng(settings.seed)
    return _Start(fastest, slowest, xl, xu, rng, seeded_population(fastest.x, xu, settings.population, rng),
                  anchors_ms)


def _no_feasible(problem: TimingProblem, fastest: Anchor) -> PlanError:
    """INFEASIBLE naming what binds the time-optimal anchor."""
    kind, joint, ratio = fastest.evaluation.binding(0, _joint_names(problem), problem.extra_kinds)
    return PlanError(ErrorCode.INFEASIBLE, f"NSGA-II found no feasible timing; binding: {kind} of {joint}",
                     {"limit": kind, "joint": joint, "ratio": ratio})


class _Progress(Callback):
    """Reports every ``total // 10`` generations (reading the front costs as much as a generation)."""

    def __init__(self, progress: ProgressFn | None, total: int, history: list):
        super().__init__()
        self.progress, self.total, self.history = progress, total, history
        self.every = max(1, total // 10)

    def notify(self, algorithm):
        if algorithm.n_gen % self.every and algorithm.n_gen != self.total:
            if self.progress is not None:
                self.progress("optimise", algorithm.n_gen, self.total, None)  # a tick: deadlines, cancellation
            return
        opt = algorithm.opt
        F = opt.get("F") if opt is not None and len(opt) else None
        feas = opt.get("FEAS").ravel() if F is not None else None
        best = F[feas].min(axis=0) if F is not None and feas.any() else None
        self.history.append((algorithm.n_gen, 0 if F is None else int(len(F)), best))
        if self.progress is not None:
            self.progress("optimise", algorithm.n_gen, self.total, best)


def bounds(problem: TimingProblem, fastest: Anchor) -> tuple[np.ndarray, np.ndarray]:
    """Decision bounds: at most the problem's upper bound, and never excluding the time-optimal vector."""
    xl = np.minimum(problem.lower_s, fastest.x)
    xu = np.maximum(problem.upper_s, fastest.x)
    return xl, xu


def seeded_population(fastest: np.ndarray, slowest: np.ndarray, size: int, rng: np.random.Generator) -> np.ndarray:
    """Anchors and geometric blends between them (the front's extremes and its spine), then random
    log-uniform vectors in the same box for diversity."""
    k = max(2, min(size // 4, 12))
    alphas = np.linspace(0.0, 1.0, k)
    blends = fastest[None] ** (1 - alphas[:, None]) * slowest[None] ** alphas[:, None]
    m = size - k
    lo, hi = np.log(fastest), np.log(slowest)
    rand = np.exp(lo + (hi - lo) * rng.random((m, len(fastest))))
    return np.vstack([blends, rand])[:size]


class _Generations(PymooTermination):
    """pymoo termination: the settings' generations, or earlier once the plan's termination expires."""

    def __init__(self, generations: int, termination: Termination):
        super().__init__()
        self.max_gen = MaximumGenerationTermination(generations)
        self.termination = termination

    def _update(self, algorithm):
        return 1.0 if self.termination.expired else self.max_gen.update(algorithm)


def nsga2(problem: TimingProblem, settings: OptimizerSettings, progress: ProgressFn | None = None,
          fastest: Anchor | None = None, termination: Termination = NEVER) -> TimingResult:
    """NSGA-II (pymoo's operators and rules in a vectorised loop, :mod:`nsga2_loop`) seeded with the
    time-optimal and slowest anchors; stops (TIMEOUT, or BUSY when cancelled) if ``termination`` expires."""
    from scancell.service.planning import nsga2_loop

    st = _start(problem, settings, fastest, termination)
    timings = {"anchors": st.anchors_ms}
    calls = [0]

    def evaluate(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        calls[0] += len(X)
        return _finite_FG(problem.evaluate(X))

    history: list = []
    every = max(1, settings.generations // 10)

    def on_generation(gen: int, pop) -> None:
        termination.check("optimise")
        if gen % every and gen != settings.generations:
            if progress is not None:
                progress("optimise", gen, settings.generations, None)      # a tick: deadlines, cancellation
            return
        front = (pop.rank == 0) & (pop.CV <= 0.0)
        best = pop.F[front].min(axis=0) if front.any() else None
        history.append((gen, int(front.sum()), best))
        if progress is not None:
            progress("optimise", gen, settings.generations, best)

    t1 = time.perf_counter()
    pop = nsga2_loop.run(evaluate, st.X0, st.xl, st.xu, settings.generations, settings.crossover,
                         settings.mutation, st.rng, on_generation)
    timings["nsga2"] = (time.perf_counter() - t1) * 1e3
    feasible = pop.CV <= 0.0
    if not feasible.any():
        raise _no_feasible(problem, st.fastest)
    X, ev = _front(problem, np.vstack([pop.X[feasible & (pop.rank == 0)], st.fastest.x[None]]))
    return TimingResult(X, ev.F, ev, st.fastest, st.slowest, "nsga2", calls[0], timings, history)


def nsga2_pymoo(problem: TimingProblem, settings: OptimizerSettings, progress: ProgressFn | None = None,
                fastest: Anchor | None = None, termination: Termination = NEVER) -> TimingResult:
    """NSGA-II through pymoo's ``minimize`` (its algorithm object, population and callbacks), seeded
    as :func:`nsga2` is: the reference the vectorised loop is benchmarked against."""
    from pymoo.algorithms.moo.nsga2 import NSGA2
    from pymoo.core.duplicate import HashDuplicateElimination
    from pymoo.operators.crossover.sbx import SBX
    from pymoo.operators.mutation.pm import PM
    from pymoo.optimize import minimize

    st = _start(problem, settings, fastest, termination)
    timings = {"anchors": st.anchors_ms}
    pm_problem = _PymooTiming(problem, st.xl, st.xu)
    algorithm = NSGA2(pop_size=settings.population, sampling=st.X0,
                      crossover=SBX(prob=settings.crossover, eta=15),
                      mutation=PM(prob=1.0, prob_var=settings.mutation, eta=20),
                      eliminate_duplicates=HashDuplicateElimination())
    history: list = []
    t1 = time.perf_counter()
    res = minimize(pm_problem, algorithm, _Generations(settings.generations, termination), seed=settings.seed,
                   callback=_Progress(progress, settings.generations, history), verbose=False)
    timings["nsga2"] = (time.perf_counter() - t1) * 1e3
    termination.check("optimise")
    if res.X is None:
        raise _no_feasible(problem, st.fastest)
    X, ev = _front(problem, np.vstack([np.atleast_2d(res.X), st.fastest.x[None]]))
    return TimingResult(X, ev.F, ev, st.fastest, st.slowest, "nsga2", pm_problem.n_calls, timings, history)


def _front(problem: TimingProblem, X: np.ndarray) -> tuple[np.ndarray, Evaluation]:
    """Feasible, mutually non-dominated, unique rows of X sorted by time, with their evaluation."""
    from pymoo.util.nds.non_dominated_sorting import NonDominatedSorting

    X = np.unique(np.round(X, 12), axis=0)
    ev = problem.evaluate(X)
    keep = np.flatnonzero(ev.feasible)
    if not len(keep):
        return X[keep], ev.take(keep)
    keep = keep[NonDominatedSorting().do(ev.F[keep], only_non_dominated_front=True)]
    keep = keep[np.argsort(ev.F[keep, 0], kind="stable")]
    return X[keep], ev.take(keep)


def normalised_weighted(F: np.ndarray, w: np.ndarray, f_min: np.ndarray, f_max: np.ndarray) -> np.ndarray:
    """The paper's weighted sum of objectives normalised to [0, 1] by the anchors' values."""
    span = np.where(f_max - f_min > 1e-12, f_max - f_min, 1.0)
    return ((F - f_min) / span) @ w


def gwo(fitness: Callable[[np.ndarray], np.ndarray], xl: np.ndarray, xu: np.ndarray, agents: int, iterations: int,
        rng: np.random.Generator, init: np.ndarray | None = None) -> tuple[np.ndarray, float, int]:
    """Grey wolf optimiser (Mirjalili et al. 2014), vectorised over the pack. Returns (x, f, evaluations)."""
    X = xl + (xu - xl) * rng.random((agents, len(xl)))
    if init is not None:
        X[: len(init)] = init[:agents]
    f = fitness(X)
    n_eval = agents
    order = np.argsort(f)
    leaders = X[order[:3]].copy()
    lf = f[order[:3]].copy()
    for it in range(iterations):
        a = 2.0 - 2.0 * it / max(iterations, 1)
        new = np.zeros_like(X)
        for L in leaders:
            A = 2 * a * rng.random(X.shape) - a
            C = 2 * rng.random(X.shape)
            new += L - A * np.abs(C * L - X)
        X = np.clip(new / 3.0, xl, xu)
        f = fitness(X)
        n_eval += agents
        allX = np.vstack([leaders, X])
        allf = np.concatenate([lf, f])
        order = np.argsort(allf)[:3]
        leaders, lf = allX[order].copy(), allf[order].copy()
    return leaders[0], float(lf[0]), n_eval


def weighted(problem: TimingProblem, settings: OptimizerSettings, weights=None, solver: str | None = None,
             fastest: Anchor | None = None) -> tuple[np.ndarray, Evaluation, int]:
    """The paper's weighted-sum method for one weight vector: (decision vector, evaluation, evaluations used)."""
    w = np.asarray(weights if weights is not None else settings.weights, dtype=float)
    solver = solver or settings.weighted_solver
    fastest = fastest or time_optimal(problem)
    xl, xu = bounds(problem, fastest)
    slow = problem.evaluate(xu[None])
    anchors = np.vstack([fastest.evaluation.F, slow.F])
    f_min, f_max = anchors.min(axis=0), anchors.max(axis=0)
    rng = np.random.default_rng(settings.seed)

    def fitness(X):
        ev = problem.evaluate(X)
        penalty = 1e3 * np.clip(ev.G, 0.0, 1e3).sum(axis=1)
        return normalised_weighted(ev.F, w, f_min, f_max) + penalty

    if solver == "gwo":
        x, _, n = gwo(fitness, xl, xu, settings.gwo_agents, settings.gwo_iterations, rng)
    elif solver == "de":
        from pymoo.algorithms.soo.nonconvex.de import DE
        from pymoo.optimize import minimize

        class _Weighted(Problem):
            def __init__(self):
                super().__init__(n_var=len(xl), n_obj=1, n_ieq_constr=problem.n_constraints, xl=xl, xu=xu)

            def _evaluate(self, X, out, *args, **kwargs):
                ev = problem.evaluate(X)
                f = normalised_weighted(ev.F, w, f_min, f_max)
                out["F"] = np.where(np.isfinite(f), f, 1e12)[:, None]
                out["G"] = np.where(np.isfinite(ev.G), ev.G, 1e12)

        X0 = seeded_population(fastest.x, xu, settings.de_population, rng)
        res = minimize(_Weighted(), DE(pop_size=settings.de_population, sampling=X0, variant="DE/rand/1/bin"),
                       ("n_gen", settings.de_generations), seed=settings.seed, verbose=False)
        x = np.atleast_2d(res.X)[0] if res.X is not None else fastest.x
        n = settings.de_population * settings.de_generations
    else:
        raise ValueError(f"unknown weighted solver {solver!r}")
    return x, problem.evaluate(x[None]), n


def _run_nsga2(problem: TimingProblem, settings: OptimizerSettings, fastest: Anchor, progress: ProgressFn | None,
               termination: Termination) -> tuple[np.ndarray, Evaluation]:
    res = nsga2(problem, settings, progress, fastest=fastest, termination=termination)
    return res.X, res.evaluation


def _run_weighted(problem: TimingProblem, settings: OptimizerSettings, fastest: Anchor, progress: ProgressFn | None,
                  termination: Termination) -> tuple[np.ndarray, Evaluation]:
    x, ev, _ = weighted(problem, settings, settings.weights, "de", fastest)
    termination.check("optimise")
    if not ev.feasible[0]:
        raise PlanError(ErrorCode.INFEASIBLE, "the weighted method found no feasible timing", {})
    return x[None], ev


AlgorithmFn = Callable[[TimingProblem, OptimizerSettings, Anchor, "ProgressFn | None", Termination],
                       tuple[np.ndarray, Evaluation]]
ALGORITHMS: dict[Algorithm, AlgorithmFn] = {Algorithm.NSGA2: _run_nsga2, Algorithm.WEIGHTED: _run_weighted}


def optimise(problem: TimingProblem, settings: OptimizerSettings, fastest: Anchor, progress: ProgressFn | None = None,
             termination: Termination = NEVER) -> tuple[np.ndarray, Evaluation]:
    """The settings' algorithm from the registry: feasible decision vectors X (K, m) and their evaluation."""
    return ALGORITHMS[settings.algorithm](problem, settings, fastest, progress, termination)
