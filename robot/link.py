"""The robot role's side of the Zenoh contract, whichever arm fills it: the joint-state and status
publishers (blocking, so a state or a fault is never dropped for congestion), the trajectory and stop
subscriptions, the liveliness token, a status that is always sendable, and the current status for a
screen that starts late (a queryable on the status key, answered with the last status sent)."""
from __future__ import annotations

import time
from collections.abc import Callable

import zenoh

from scancell.robot.admission import plain
from scancell.schemas.errors import PlanError
from scancell.schemas.keys import CellKeys, Component
from scancell.schemas.messages import RobotState, RobotStatus, StopRequest
from scancell.schemas.signing import TrustStore
from scancell.schemas.transport.session import encoding_for, undeclare


def status_payload(state: RobotState | str, traj_id, progress: float, reason) -> bytes:
    """A RobotStatus on the wire; a reason that cannot be sent as it is (non-finite figures, odd types) is
    sent as text, so a fault is always published."""
    try:
        return RobotStatus(time.time_ns(), RobotState(state), traj_id, float(progress), plain(reason)).to_wire()
    except PlanError:
        return RobotStatus(time.time_ns(), RobotState(state), None if traj_id is None else str(traj_id)[:128],
                           float(progress), None if reason is None else {"message": repr(reason)[:2000]}).to_wire()


def stop_sender(payload: bytes, trust: TrustStore) -> dict:
    """Who a stop says it is from, whatever its payload (a stop is obeyed before anything is known of it)."""
    try:
        return StopRequest.sender(payload, trust)
    except Exception as exc:  # noqa: BLE001 - the stop is obeyed whatever its payload does
        return {"verdict": "unreadable", "detail": repr(exc)[:200]}


class RobotLink:
    """The robot role's publishers, subscriptions and token on one session."""

    def __init__(self, session, cell_id: str, on_trajectory: Callable, on_stop: Callable):
        self.session = session
        self.keys = k = CellKeys(cell_id)
        self.pub_js = session.declare_publisher(k.joint_states, congestion_control=zenoh.CongestionControl.BLOCK,
                                                encoding=encoding_for(k.joint_states))
        self.pub_st = session.declare_publisher(k.robot_status, congestion_control=zenoh.CongestionControl.BLOCK,
                                                encoding=encoding_for(k.robot_status))
        self.sub = session.declare_subscriber(k.trajectory, on_trajectory)
        self.sub_stop = session.declare_subscriber(k.robot_stop, on_stop)
        self.token = session.liveliness().declare_token(k.alive(Component.ROBOT))
        self.current: bytes | None = None             # the last status put: what a late joiner is told
        self.q_status = session.declare_queryable(k.robot_status, self._on_status_query)

    def status(self, state: RobotState | str, traj_id, progress: float, reason) -> None:
        self.put_status(status_payload(state, traj_id, progress, reason))

    def put_status(self, payload: bytes) -> None:
        """Put a status, and keep it as the one a late joiner's query is answered with."""
        self.current = payload
        self.pub_st.put(payload)

    def _on_status_query(self, query) -> None:
        try:
            current = self.current
            if current is not None:
                query.reply(self.keys.robot_status, current, encoding=encoding_for(self.keys.robot_status))
        finally:
            query.drop()

    def redeclare_token(self) -> None:
        """Drop and declare the liveliness token again (observers see the arm go and come back)."""
        try:
            self.token.undeclare()
        finally:
            self.token = self.session.liveliness().declare_token(self.keys.alive(Component.ROBOT))

    def close(self) -> None:
        undeclare(self.q_status, self.sub, self.sub_stop, self.pub_js, self.pub_st, self.token)
