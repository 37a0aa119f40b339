"""Selection as a pure stage: a planned task and an operator's choice -> the verified JointTrajectory.

The candidate is given or chosen by a decision policy; its trajectory is re-verified independently
(limits for all t, torque, collision, scan-pass tracking) in the cell and limits the task was
planned with, then built as the wire message. Nothing here publishes: the adapter sends it.
"""
from __future__ import annotations

import dataclasses
import uuid
from dataclasses import dataclass

from scancell.cell.limits import JointLimits
from scancell.service.contract.errors import ErrorCode, PlanError
from scancell.service.contract.messages import JointTrajectory, SelectionAck, now_ns
from scancell.service.contract.results import PlanResult
from scancell.service.planning import decision
from scancell.service.planning.plan import chosen_trajectory, trajectory_message
from scancell.service.planning.verify import VerificationReport, verify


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


def select(result: PlanResult, cell, limits: JointLimits, candidate: int | None = None, policy: str | None = None,
           operator: str | None = None, trajectory_id: str | None = None, origin: dict | None = None) -> Selection:
    """Choose, verify and build the trajectory of a candidate of ``result`` (planned in ``cell`` under
    ``limits``); a candidate that fails verification is INTERNAL, with the first violations.

    ``origin`` is the selection the trajectory is made for, carried in it verbatim (the operator's
    signed Selection document); without it the trajectory refers to this call's own choice."""
    k = choose(result, candidate, policy)
    traj, windows, specs = chosen_trajectory(result, k)
    vmax = None if result.scan is None else result.scan.max_tcp_speed_m_s
    report = verify(traj, limits, cell, start_q=result.via_points[0], end_q=result.via_points[-1],
                    certify_collision=True, scan_windows=windows, max_tcp_speed_m_s=vmax, passes=specs)
    if not report.ok:
        raise PlanError(ErrorCode.INTERNAL, f"candidate {k} failed independent verification: {report.summary()}",
                        {"violations": [v.to_dict() for v in report.violations[:5]]})
    trajectory_id = trajectory_id or f"{result.task_id}-{k}-{uuid.uuid4().hex[:8]}"
    stamp = now_ns()
    if origin is None:
        origin = {"task_id": result.task_id, **({"policy": policy or "knee"} if candidate is None else {"candidate": k}),
                  **({"operator": operator} if operator else {})}
    msg = dataclasses.replace(trajectory_message(result, k, trajectory_id, cell, stamp_ns=stamp), selection=origin)
    ack = SelectionAck(result.task_id, k, trajectory_id, operator, stamp,
                       {"ok": True, "min_clearance_m": report.min_clearance_m, "samples": report.n_samples})
    return Selection(k, msg, report, ack)
