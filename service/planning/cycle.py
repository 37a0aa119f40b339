"""A lower bound on a route's execution time, to say how far the fastest candidate is from what the
route could ever do (pure: no transport).

The trajectory passes through every via-point in order, so each segment takes at least its largest
joint displacement over that joint's velocity limit; a scan pass's measured section also takes at
least its length at the task's top tcp speed (the profile spacing at the scanner's profile rate). The
bound is the sum of these, per segment outside the measured sections and per measured section the
larger of the two. It ignores acceleration and jerk (so it holds whatever the speeds at the junctions).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from scancell.cell.limits import JointLimits
from scancell.schemas.results import PlanResult


@dataclass(frozen=True)
class CycleBound:
    """Seconds: ``passes_s`` the measured sections, ``transitions_s`` the rest of the route."""

    passes_s: float
    transitions_s: float
    per_pass_s: tuple[float, ...]

    @property
    def total_s(self) -> float:
        return self.passes_s + self.transitions_s


def segment_bounds_s(via_points: np.ndarray, velocity_rad_s: np.ndarray) -> np.ndarray:
    """(n,) each segment's least duration: its largest joint displacement over that joint's velocity limit."""
    Q = np.asarray(via_points, float)
    return (np.abs(np.diff(Q, axis=0)) / np.asarray(velocity_rad_s, float)[None, :]).max(axis=1)


def lower_bound(result: PlanResult, limits: JointLimits | None = None) -> CycleBound:
    """The bound for ``result``'s route under ``limits`` (default: the result's own)."""
    lim = limits if limits is not None else result.limits
    if lim is None:
        raise ValueError("the result carries no limits: pass the limits it was planned under")
    seg = segment_bounds_s(result.via_points, lim.velocity_rad_s)
    measured = np.zeros(len(seg), bool)
    per_pass = []
    if result.scan is not None:
        v_top = float(result.scan.max_tcp_speed_m_s)
        for p in result.scan.passes:
            a, b = p.via_window
            measured[a:b] = True
            per_pass.append(max(float(p.length_m) / v_top, float(seg[a:b].sum())))
    return CycleBound(float(sum(per_pass)), float(seg[~measured].sum()), tuple(per_pass))
