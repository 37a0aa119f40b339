"""NSGA-II as a vectorised loop over numpy arrays, built from pymoo's own operators: simulated binary
crossover (``cross_sbx``), polynomial mutation (``mut_pm``), fast non-dominated sorting and the
crowding distance, with pymoo's NSGA-II rules around them (binary tournament by constraint violation,
then dominance, then crowding; survival of the feasible by rank and crowding, the infeasible by
violation; offspring that duplicate a parent or each other are drawn again).

What it leaves out is pymoo's object machinery (``Population``, ``Individual``, callbacks,
termination objects), which on the paper's problem costs more than the evaluation of 50 x 200
individuals. The operators and their parameters are the same as :func:`optimize.nsga2_pymoo`'s
(SBX eta 15 with the crossover probability per mating, PM eta 20 with the mutation probability per
variable), so the loop is the same algorithm; ``benchmarks/bench_nsga2.py`` compares the two."""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from pymoo.operators.crossover.sbx import cross_sbx
from pymoo.operators.mutation.pm import mut_pm
from pymoo.operators.survival.rank_and_crowding.metrics import calc_crowding_distance
from pymoo.util.nds.non_dominated_sorting import NonDominatedSorting
from pymoo.util.randomized_argsort import randomized_argsort

Evaluate = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]    # X (P, m) -> F (P, k), G (P, c)


@dataclass
class LoopPopulation:
    """A population as arrays: decision vectors, objectives, constraint values, their violation
    (pymoo's: the sum of the positive parts), rank and crowding distance."""

    X: np.ndarray
    F: np.ndarray
    G: np.ndarray
    CV: np.ndarray
    rank: np.ndarray
    crowding: np.ndarray

    def take(self, idx: np.ndarray) -> LoopPopulation:
        return LoopPopulation(self.X[idx], self.F[idx], self.G[idx], self.CV[idx], self.rank[idx], self.crowding[idx])


def _violation(G: np.ndarray) -> np.ndarray:
    return np.maximum(G, 0.0).sum(axis=1) if G.shape[1] else np.zeros(len(G))


def survive(X: np.ndarray, F: np.ndarray, G: np.ndarray, n: int, rng: np.random.Generator) -> LoopPopulation:
    """pymoo's NSGA-II survival: the feasible by non-dominated rank, the splitting front by crowding
    distance (ties broken at random); then the infeasible by least violation."""
    CV = _violation(G)
    rank = np.full(len(X), np.iinfo(np.int64).max)
    crowding = np.zeros(len(X))
    feas = np.flatnonzero(CV <= 0.0)
    keep: list[int] = []
    if len(feas):
        fronts = NonDominatedSorting().do(F[feas], n_stop_if_ranked=min(n, len(feas)))
        for k, front in enumerate(fronts):
            idx = feas[front]
            cd = calc_crowding_distance(F[idx])
            rank[idx], crowding[idx] = k, cd
            if len(keep) + len(idx) > n:
                order = randomized_argsort(cd, order="descending", method="numpy", random_state=rng)
                keep += idx[order[:n - len(keep)]].tolist()
                break
            keep += idx.tolist()
            if len(keep) == n:
                break
    if len(keep) < n:
        infeas = np.flatnonzero(CV > 0.0)
        keep += infeas[np.argsort(CV[infeas], kind="stable")[:n - len(keep)]].tolist()
    pop = LoopPopulation(X, F, G, CV, rank, crowding)
    return pop.take(np.asarray(keep, dtype=np.int64))


def _dominates(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.all(a <= b, axis=1) & np.any(a < b, axis=1)


def tournament(pop: LoopPopulation, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` winners of binary tournaments (pymoo's ``binary_tournament``, comparison by dominance
    and crowding): the smaller violation if either is infeasible, else the dominating one, else the
    larger crowding distance, else either at random."""
    P = len(pop.X)
    perms = np.concatenate([rng.permutation(P) for _ in range(int(np.ceil(2 * n / P)))])[:2 * n]
    a, b = perms[0::2], perms[1::2]
    pick_a = rng.random(n) < 0.5                                      # the tie-break
    infeasible = (pop.CV[a] > 0.0) | (pop.CV[b] > 0.0)
    by_cv = np.where(pop.CV[a] < pop.CV[b], True, np.where(pop.CV[b] < pop.CV[a], False, pick_a))
    a_dom, b_dom = _dominates(pop.F[a], pop.F[b]), _dominates(pop.F[b], pop.F[a])
    by_cd = np.where(pop.crowding[a] > pop.crowding[b], True,
                     np.where(pop.crowding[b] > pop.crowding[a], False, pick_a))
    by_dom = np.where(a_dom, True, np.where(b_dom, False, by_cd))
    return np.where(np.where(infeasible, by_cv, by_dom), a, b)


def offspring(pop: LoopPopulation, n: int, xl: np.ndarray, xu: np.ndarray, crossover: float, mutation: float,
              rng: np.random.Generator, max_tries: int = 10) -> np.ndarray:
    """``n`` new decision vectors: tournament parents, SBX (eta 15) on a share ``crossover`` of the
    matings, PM (eta 20) on every child with ``mutation`` per variable; duplicates of the population
    or of each other are dropped and drawn again (pymoo's duplicate elimination)."""
    m = pop.X.shape[1]
    seen = {x.tobytes() for x in pop.X}
    out: list[np.ndarray] = []
    for _ in range(max_tries):
        k = int(np.ceil((n - len(out)) / 2))
        parents = tournament(pop, 2 * k, rng).reshape(k, 2)
        X = np.swapaxes(pop.X[parents], 0, 1).astype(float)             # (2, k, m)
        Q = X.copy()
        cross = rng.random(k) < crossover
        if cross.any():
            C = cross_sbx(X, xl, xu, np.full((k, 1), 15.0), np.full((k, 1), 0.5), np.full((k, 1), 0.5),
                          random_state=rng)
            Q[:, cross] = C[:, cross]
        children = Q.reshape(2 * k, m)
        children = mut_pm(children, xl, xu, np.full(2 * k, 20.0), np.full(2 * k, mutation), False, random_state=rng)
        for x in children:
            key = x.tobytes()
            if key not in seen:
                seen.add(key)
                out.append(x)
        if len(out) >= n:
            break
    return np.array(out[:n]) if out else np.empty((0, m))


def run(evaluate: Evaluate, X0: np.ndarray, xl: np.ndarray, xu: np.ndarray, generations: int, crossover: float,
        mutation: float, rng: np.random.Generator,
        on_generation: Callable[[int, LoopPopulation], None] | None = None) -> LoopPopulation:
    """NSGA-II from the population ``X0`` for ``generations`` (the initial one counts as the first,
    as in pymoo); ``on_generation(gen, population)`` after each (it may raise to stop)."""
    size = len(X0)
    F, G = evaluate(X0)
    pop = survive(X0, F, G, size, rng)
    if on_generation is not None:
        on_generation(1, pop)
    for gen in range(2, generations + 1):
        Xo = offspring(pop, size, xl, xu, crossover, mutation, rng)
        if len(Xo):
            Fo, Go = evaluate(Xo)
            pop = survive(np.vstack([pop.X, Xo]), np.vstack([pop.F, Fo]), np.vstack([pop.G, Go]), size, rng)
        if on_generation is not None:
            on_generation(gen, pop)
    return pop
