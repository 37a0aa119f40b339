"""Selection as a pure stage: a planned task and an operator's choice -> the verified JointTrajectory.

The candidate is given or chosen by a decision policy; its trajectory is re-verified independently
(limits for all t, torque, collision, scan-pass tracking) in the cell and limits the task was
planned with, then built as the wire message. Nothing here publishes: the adapter sends it.
"""
from __future__ import annotations

import dataclasses
import uuid
from dataclasses import dataclass
from typing import TYPE_CHECKING

from scancell.cell.limits import JointLimits
from scancell.cell.motion.verify import VerificationReport
from scancell.schemas.errors import ErrorCode, PlanError
from scancell.schemas.messages import JointTrajectory, SelectionAck, now_ns
from scancell.schemas.results import PlanResult
from scancell.service.planning import decision
from scancell.service.planning.plan import trajectory_message, verify_candidate

if TYPE_CHECKING:
    from scancell.cell.model import CellModel



@dataclass(frozen=True)
class Selection:
    """A verified choice: the candidate, the message for the robot, the verifier's report and the ack."""

    candidate: int
    trajectory: JointTrajectory
    report: VerificationReport
    ack: SelectionAck


def choose(result: PlanResult, candidate: int | None, policy: str | None) -> int:
    """The candidate index: the given one (range-checked) or the policy's choice (default knee)."""
    n = len(result.candidates)
    if candidate is None:
        candidate = decision.select(result.F, decision.Policy(policy or decision.Policy.KNEE))
    if not 0 <= candidate < n:
        raise PlanError(ErrorCode.INVALID_REQUEST, f"candidate {candidate} is out of range: task '{result.task_id}' "
                        f"has candidates 0..{n - 1}", {"field": "candidate", "count": n})
    return int(candidate)


def select(result: PlanResult, cell: CellModel, limits: JointLimits | None, candidate: int | None = None, policy: str | None = None,
           operator: str | None = None, trajectory_id: str | None = None, origin: dict | None = None,
           planned_here: bool = False) -> Selection:
    """Choose, verify and build the trajectory of a candidate of ``result`` (planned in ``cell`` under
    ``limits``, None: the result's own); a candidate that fails verification is INTERNAL, with the first
    violations.

    ``origin`` is the selection the trajectory is made for, carried in it verbatim (the operator's
    signed Selection document); without it the trajectory refers to this call's own choice.
    ``planned_here``: ``result`` is what :func:`~scancell.service.planning.plan.plan` returned in this
    process for this ``cell`` and ``limits`` (an auto selection right after planning). Its own report
    on its recommended candidate is then the report of this very check
    (:func:`~scancell.service.planning.plan.verify_candidate`, the same verifier on the same trajectory)
    and stands for it; any other candidate, or a result read back from a store or the wire, is
    verified here."""
    limits = limits if limits is not None else result.limits
    if limits is None:
        raise PlanError(ErrorCode.INVALID_REQUEST, "the result names no limits: pass the limits it was planned under",
                        {"field": "limits"})
    k = choose(result, candidate, policy)
    v = result.verification
    if planned_here and v is not None and v.ok and v.candidate == k == result.recommended:
        report = VerificationReport(v.ok, v.period_s, v.n_samples, list(v.violations), dict(v.peaks),
                                    v.min_clearance_m, list(v.passes))
    else:
        report = verify_candidate(result, k, cell, limits)
    if not report.ok:
        raise PlanError(ErrorCode.INTERNAL, f"candidate {k} failed independent verification: {report.summary()}",
                        {"violations": [v.to_dict() for v in report.violations[:5]]})
    trajectory_id = trajectory_id or f"{result.task_id}-{k}-{uuid.uuid4().hex[:8]}"
    stamp = now_ns()
    if origin is None:
        origin = {"task_id": result.task_id, **({"policy": policy or "knee"} if candidate is None else {"candidate": k}),
                  **({"operator": operator} if operator else {})}
    # a trajectory is issued at ``stamp`` and expires after the cell's lifetime: the robot refuses to
    # start a stale one (one held back and sent later, or recorded and replayed)
    expires = stamp + int(cell.config.planning.trajectory_lifetime_s * 1e9)
    msg = dataclasses.replace(trajectory_message(result, k, trajectory_id, cell, stamp_ns=stamp), selection=origin,
                              expires_ns=expires)
    ack = SelectionAck(result.task_id, k, trajectory_id, operator, stamp,
                       {"ok": True, "min_clearance_m": report.min_clearance_m, "samples": report.n_samples})
    return Selection(k, msg, report, ack)
