"""Tool poses to joint via-points: analytic IK with one branch held along a pass (no flips).

For a sequence of tcp poses every IK branch (shoulder, elbow, wrist) that reaches all of them is a
candidate; along it each joint takes the 2*pi-equivalent nearest to the previous pose, so joints
move continuously. Candidates that jump more than ``max_step_rad`` between poses (a flip through a
singularity), leave the joint ranges or collide are dropped; of the rest the one nearest to the
previous configuration wins. Failures name the pose index and the reason.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from scancell.cell.kinematics import ik_many
from scancell.schemas.errors import ErrorCode, PlanError

if TYPE_CHECKING:
    from scancell.cell.model import CellModel


_TWO_PI = 2 * np.pi


@dataclass(frozen=True)
class JointChain:
    Q: np.ndarray                 # (K, 6)
    branch: tuple[int, int, int]
    clearance_m: np.ndarray       # (K,)


def _unwrap(q: np.ndarray, ref: np.ndarray, ranges: np.ndarray) -> np.ndarray | None:
    out = q.copy()
    for j in range(len(q)):
        cands = [q[j] + k * _TWO_PI for k in (-2, -1, 0, 1, 2)]
        cands = [c for c in cands if ranges[j, 0] - 1e-9 <= c <= ranges[j, 1] + 1e-9]
        if not cands:
            return None
        out[j] = min(cands, key=lambda c: abs(c - ref[j]))
    return out


def solve_chain(cell: CellModel, ws, X_WT: np.ndarray, q_prev: np.ndarray, ranges: np.ndarray, margin_m: float,
                max_step_rad: float = 0.6, label: str = "pose", frame: str = "tcp",
                index_offset: int = 0) -> JointChain:
    """Joint configurations (K, 6) for poses X_WT (K, 4, 4), one branch throughout."""
    K = len(X_WT)
    sols = []
    for k, r in enumerate(ik_many(cell, X_WT, frame, q_near=q_prev, position_rad=ranges)):
        if not r.ok:
            raise PlanError(ErrorCode.UNREACHABLE, f"{label} {k + index_offset} is unreachable: {r.reason}",
                            {"pose_index": k + index_offset, "reason": r.reason})
        sols.append(dict(zip(r.branches, r.solutions)))
    common = set(sols[0])
    for k in range(1, K):
        nxt = common & set(sols[k])
        if not nxt:
            raise PlanError(ErrorCode.UNREACHABLE,
                            f"no single IK branch reaches {label}s {index_offset}..{k + index_offset}: the arm "
                            f"would have to flip its shoulder, elbow or wrist at {label} {k + index_offset}",
                            {"pose_index": k + index_offset, "reason": "branch change"})
        common = nxt
    best, reasons = None, []
    for br in sorted(common):
        Q = np.empty((K, 6))
        ref = q_prev
        ok = True
        for k in range(K):
            q = _unwrap(sols[k][br], ref, ranges)
            if q is None or (k > 0 and np.abs(q - Q[k - 1]).max() > max_step_rad):
                reasons.append(f"branch {br} flips or leaves the joint ranges at {label} {k + index_offset}")
                ok = False
                break
            Q[k] = q
            ref = q
        if not ok:
            continue
        clear = np.array([ws.collision.min_distance(q) for q in Q])
        bad = np.flatnonzero(clear < margin_m)
        if len(bad):
            reasons.append(f"branch {br} is within {margin_m} m of an obstacle at {label} {bad[0] + index_offset}")
            continue
        cost = np.abs(Q[0] - q_prev).sum() + np.abs(np.diff(Q, axis=0)).sum()
        if best is None or cost < best[0]:
            best = (cost, JointChain(Q, br, clear))
    if best is None:
        code = ErrorCode.IN_COLLISION if any("obstacle" in r for r in reasons) else ErrorCode.UNREACHABLE
        raise PlanError(code, f"no collision-free, flip-free IK branch for the {label}s: " + "; ".join(reasons[:4]),
                        {"reasons": reasons})
    return best[1]


def pose_codes(cell: CellModel, ws, X_WT: np.ndarray, q_near: np.ndarray, ranges: np.ndarray,
               margin_m: float) -> np.ndarray:
    """(K,) per tcp pose (K, 4, 4): 0 when some IK branch within the joint ranges keeps ``margin_m``
    clearance, ``coverage.REACH`` when no branch reaches it, ``coverage.COLLISION`` when every one collides."""
    from scancell.cell.geometry.coverage import COLLISION, REACH

    out = np.zeros(len(X_WT), np.int8)
    for k, r in enumerate(ik_many(cell, X_WT, "tcp", q_near=q_near, position_rad=ranges)):
        if not r.ok:
            out[k] = REACH
        elif not any(ws.collision.has_clearance(q, margin_m) for q in r.solutions):
            out[k] = COLLISION
    return out
