"""Decision making on a Pareto front: knee, per-objective extremes and pseudo-weights (pymoo's MCDM).

Fronts are F (K, 3) = [time_s, jerk_deg_s3, energy_j]; all functions normalise to [0, 1] per
objective first so that trade-offs between seconds, degrees and joules are comparable.
"""
from __future__ import annotations

import warnings
from collections.abc import Callable
from enum import Enum

import numpy as np


class Policy(str, Enum):
    """The decision policies a task's auto-selection or an operator's shortcut may name."""

    KNEE = "knee"
    MIN_TIME = "min_time"
    MIN_JERK = "min_jerk"
    MIN_ENERGY = "min_energy"


def normalise(F: np.ndarray) -> np.ndarray:
    lo, hi = F.min(axis=0), F.max(axis=0)
    span = np.where(hi - lo > 1e-12, hi - lo, 1.0)
    return (F - lo) / span


def knee(F: np.ndarray) -> int:
    """The knee: among pymoo's high trade-off points the one nearest the ideal point; when pymoo
    finds none (small or evenly curved fronts), the point nearest the ideal point."""
    F = np.asarray(F, dtype=float)
    if len(F) <= 2:
        return int(np.argmin(np.linalg.norm(normalise(F), axis=1)))
    from pymoo.mcdm.high_tradeoff import HighTradeoffPoints

    N = normalise(F)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            idx = HighTradeoffPoints().do(N)
        except (ValueError, IndexError):
            idx = None
    dist = np.linalg.norm(N, axis=1)
    if idx is None or len(np.atleast_1d(idx)) == 0:
        return int(np.argmin(dist))
    idx = np.atleast_1d(idx)
    return int(idx[np.argmin(dist[idx])])


def _extreme(column: int) -> Callable[[np.ndarray], int]:
    def pick(F: np.ndarray) -> int:
        # ties on the chosen objective are broken by the normalised sum of the others
        order = np.lexsort((normalise(F).sum(axis=1), np.round(F[:, column], 9)))
        return int(order[0])
    return pick


POLICIES: dict[Policy, Callable[[np.ndarray], int]] = {
    Policy.KNEE: knee,
    Policy.MIN_TIME: _extreme(0),
    Policy.MIN_JERK: _extreme(1),
    Policy.MIN_ENERGY: _extreme(2),
}


def select(F: np.ndarray, policy: Policy | str) -> int:
    """Index of the candidate a policy picks from the front F (K, 3)."""
    try:
        rule = POLICIES[Policy(policy)]
    except ValueError:
        raise ValueError(f"unknown policy {policy!r}; one of {[p.value for p in Policy]}") from None
    return rule(np.asarray(F, dtype=float))


def pseudo_weights(F: np.ndarray) -> np.ndarray:
    """(K, 3) pseudo-weights of every candidate (pymoo's PseudoWeights), rows summing to 1."""
    from pymoo.mcdm.pseudo_weights import PseudoWeights

    F = np.asarray(F, dtype=float)
    if len(F) == 1:
        return np.full((1, F.shape[1]), 1.0 / F.shape[1])
    N = normalise(F)
    with np.errstate(divide="ignore", invalid="ignore"):
        _, w = PseudoWeights(np.full(F.shape[1], 1.0 / F.shape[1])).do(N, return_pseudo_weights=True)
    w = np.nan_to_num(w, nan=0.0)
    s = w.sum(axis=1, keepdims=True)
    return np.where(s > 0, w / np.where(s > 0, s, 1.0), 1.0 / F.shape[1])


def by_pseudo_weight(F: np.ndarray, weights) -> int:
    """The candidate whose pseudo-weights are closest to the given preference weights."""
    w = np.asarray(weights, dtype=float)
    return int(np.argmin(np.abs(pseudo_weights(F) - w / w.sum()).sum(axis=1)))


OBJECTIVES = (("time", "s"), ("jerk", "deg/s³"), ("energy", "J"))


def spread(F: np.ndarray) -> list[dict]:
    """How much each objective varies across a front F (N, 3): its least and largest value and
    (max - min) / |min|, so a report can say whether the front is a real trade-off in that objective."""
    lo, hi = F.min(axis=0), F.max(axis=0)
    return [{"objective": name, "unit": unit, "min": float(a), "max": float(b),
             "spread": float((b - a) / abs(a)) if a != 0 else float("inf")}
            for (name, unit), a, b in zip(OBJECTIVES, lo, hi)]
