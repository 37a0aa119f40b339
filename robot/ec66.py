"""The robot role of the cell for an Elite EC66 controller (``scancell robot ec66``): the cell's
trajectories executed through the vendor's own protocol, its state published on Zenoh.

Before motion it applies every check the simulated arm applies (``robot/admission.py``: signature and
selection, replay, structure, limits for all t, collision, scan passes, the start against the joints
the controller measures) and the controller's own readiness (remote mode, servos on, no e-stop,
collision or alarm). It then streams the verified spline, sampled at the controller's period, through
transparent transmission, keeping ``stream_ahead_s`` of points in its buffer, and publishes
``robot/joint_states`` and ``robot/status`` from the 8 ms monitor stream (wall-clock stamps; the
trajectory time of each state is the time the controller is executing, one lookahead behind the stream).

Faults become ``robot/status`` faults with the controller's own code and text: e-stop, collision,
servo off, alarm, a refused command, a lost link (no monitor packet within ``monitor_timeout_periods``
periods), a buffer underrun. ``robot/stop`` stops the arm through the controller, and the adapter
stops it too when its Zenoh session or either link drops, or when it is closed while the arm moves.
"""
from __future__ import annotations

import collections
import threading
import time
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from scancell.cell.config import controller_alarms
from scancell.cell.motion.trajectory import Trajectory
from scancell.cell.motion.verify import verify
from scancell.robot.admission import Admission, Admitted
from scancell.robot.elite_client import ControllerError, EliteClient, LinkLost, MonitorStream
from scancell.robot.link import RobotLink, status_payload, stop_sender
from scancell.schemas import elite
from scancell.schemas.elite import RobotMode, RobotState
from scancell.schemas.messages import JointState
from scancell.schemas.messages import RobotState as Status

if TYPE_CHECKING:
    from scancell.cell.config import ControllerConfig
    from scancell.cell.model import CellModel

IDLE_STATE_PERIOD_S = 0.1
OFFSET_WINDOW = 250               # packets (2 s) over which the controller's clock is tied to this one
# alarm codes (cell/controllers/elite_alarms.yaml) that name a fault of their own
ALARM_KINDS = {1001: "estop", 1002: "collision", 1003: "servo_off", 1004: "underrun", 1008: "link_lost",
               1009: "protective_stop"}
STATUS_PERIOD_S = 0.1


@dataclass
class _Run:
    """One trajectory on its way through the controller."""
    trajectory_id: str
    traj: Trajectory                  # as executed (time-scaled by speed_scale)
    points_deg: np.ndarray            # (N, 6) the samples at the controller's period
    period_s: float
    lookahead_s: float
    scale: float                      # plan seconds per executed second
    cancel: threading.Event = field(default_factory=threading.Event)
    t0: float | None = None           # monotonic: when the controller starts on point 0 (first sent + lookahead)
    sent: int = 0
    finished: bool = False

    def plan_time(self, now: float) -> float | None:
        """The time of the plan the controller is executing at monotonic ``now``."""
        if self.t0 is None:
            return None
        return float(np.clip((now - self.t0) * self.scale, 0.0, self.traj.duration_s * self.scale))


class EC66Robot:
    """The adapter: one Zenoh session, one command link and one monitor link to the controller."""

    def __init__(self, cell: CellModel, session, config: ControllerConfig | None = None, *,
                 speed_scale: float = 1.0, replay_db: str | None = None, log=lambda m: None):
        if not 0.0 < speed_scale <= 1.0:
            raise ValueError(f"speed_scale {speed_scale} must lie in (0, 1]")
        self.cell, self.session, self.log = cell, session, log
        self.cfg = config or cell.config.controller
        self.speed_scale = speed_scale
        self.limits = cell.limits_vendor
        self.admission = Admission(cell, self.limits, replay_db, start_tol=self.cfg.start_tol_rad)
        self.trust = self.admission.trust
        self.alarms = controller_alarms()
        self.names = list(cell.joint_names)
        self.timeout_s = self.cfg.monitor_timeout_periods * elite.MONITOR_PERIOD_S
        self.lock = threading.RLock()
        self.pub_lock = threading.Lock()
        self._undeclared = False
        self.latest: dict[str, Any] | None = None
        self.latest_mono = 0.0
        self.offsets: collections.deque[int] = collections.deque(maxlen=OFFSET_WINDOW)
        self.last_stamp = 0
        self.last_idle_state = 0.0
        self.run: _Run | None = None
        self.link_down: str | None = None        # why the links are down, while they are
        self.stops: list[dict] = []
        self.counts = {"accepted": 0, "refused": 0, "states": 0, "stops": 0, "faults": 0}
        self._closing = threading.Event()
        self.client = EliteClient(self.cfg.host, self.cfg.cmd_port)
        self.monitor: MonitorStream | None = MonitorStream(self.cfg.host, self.cfg.monitor_port, self._on_packet,
                                                           self._on_monitor_closed)
        self.link = RobotLink(session, cell.cell_id, self._on_trajectory, self._on_stop)
        self.watchdog = threading.Thread(target=self._watch, name="ec66-watchdog", daemon=True)
        self.watchdog.start()
        self._status(Status.IDLE, None, 0.0, None)
        self.log(f"EC66 at {self.cfg.host}:{self.cfg.cmd_port} (monitor {self.cfg.monitor_port}), "
                 f"{self.client.call('getSoftVersion')}")

    # ---- publishing ------------------------------------------------------------------------------
    def _status(self, state: Status, traj_id, progress: float, reason) -> None:
        self._put(self.link.put_status, status_payload(state, traj_id, progress, reason))

    def _put(self, put, payload: bytes) -> None:
        """One put at a time on the adapter's publishers (a Zenoh publisher is not shared between threads)."""
        with self.pub_lock:
            if not self._undeclared:
                put(payload)

    def _fault(self, traj_id, reason: dict) -> None:
        with self.lock:
            self.counts["faults"] += 1
        self.log(f"fault {traj_id!r}: {reason.get('message')}")
        self._status(Status.FAULT, traj_id, 0.0, reason)

    def _controller_fault(self, fault: str, message: str, code=None, traj_id=None, **extra) -> dict:
        """A fault the controller reports (or the link to it): its code and text, and the arm's state."""
        with self.lock:
            latest = self.latest
        state = RobotState(latest["robotState"]).name if latest is not None else "unknown"
        reason = {"check": "controller", "fault": fault, "code": code, "message": message,
                  "controller_state": state, **extra}
        self._fault(traj_id, reason)
        return reason

    # ---- the monitor stream ----------------------------------------------------------------------
    def _state_time(self, fields: dict, received_ns: int, now: float) -> tuple[int, float]:
        """(wall ns, monotonic s) of the state a packet carries: the controller's own stamp (ms) on this
        clock, by the smallest offset between its stamps and their arrival seen lately (the least delayed
        packet), so a packet that waited in a busy host's queue is not taken for a later state."""
        offset = received_ns - int(fields["TimeStamp"]) * 1_000_000
        self.offsets.append(offset)
        stamp = int(fields["TimeStamp"]) * 1_000_000 + min(self.offsets)
        stamp = min(max(stamp, self.last_stamp + 1), received_ns)      # increasing, never after its arrival
        self.last_stamp = stamp
        return stamp, now - (received_ns - stamp) / 1e9

    def _on_packet(self, fields: dict, received_ns: int) -> None:
        received_ns, now = self._state_time(fields, received_ns, time.monotonic())
        q = np.radians(np.asarray(fields["machinePos"][:6], dtype=float))
        qd = np.radians(np.asarray(fields["joint_speed"][:6], dtype=float))
        tau = np.asarray(fields["torque"][:6], dtype=float)
        with self.lock:
            self.latest, self.latest_mono = fields, time.monotonic()
            if self.link_down is not None:
                self.log("monitor stream back")
                self.link_down = None
            run = self.run
        t_plan = self._plan_time_at(run, now, q) if run is not None else None
        if run is not None or now - self.last_idle_state >= IDLE_STATE_PERIOD_S:
            self.last_idle_state = now
            msg = JointState(received_ns, self.names, q.tolist(), qd.tolist(), tau.tolist(),
                             run.trajectory_id if run is not None else None, t_plan)
            self._put(self.link.pub_js.put, msg.to_wire(check=False))
            self.counts["states"] += 1
        if run is not None and not run.cancel.is_set():
            self._check_motion(run, fields)

    @staticmethod
    def _plan_time_at(run: _Run, now: float, q: np.ndarray) -> float | None:
        """The plan's time at the measured joints ``q``: the stream's clock (one lookahead after the first point)
        refined by Newton steps onto the plan's path, within four periods of the clock; the scanner poses its
        exposures from the plan at this time, so it is where the arm is, not where a late packet says it was."""
        t = run.plan_time(now)
        if t is None:
            return None
        T = run.traj.duration_s * run.scale
        lo, hi = max(0.0, t - 4 * run.period_s * run.scale), min(T, t + 4 * run.period_s * run.scale)
        tau = t / run.scale
        for _ in range(3):
            qp, vp = run.traj.evaluate([tau])[0], run.traj.evaluate([tau], 1)[0]
            speed2 = float(vp @ vp)
            if speed2 < 1e-8:
                break
            tau = float(np.clip(tau + (q - qp) @ vp / speed2, lo / run.scale, hi / run.scale))
        return float(tau * run.scale)

    def _check_motion(self, run: _Run, fields: dict) -> None:
        """The faults the monitor shows during motion: e-stop, collision, alarm, servo off."""
        state = RobotState(fields["robotState"])
        if fields["emergencyStopState"] or state == RobotState.ESTOP:
            kind = "estop"
        elif fields["collision"] or state == RobotState.COLLISION:
            kind = "collision"
        elif state == RobotState.PAUSE:
            kind = "protective_stop"
        elif state == RobotState.ERROR:
            kind = "alarm"
        elif not fields["servoReady"]:
            kind = "servo_off"
        else:
            return
        threading.Thread(target=self._abort, args=(run, kind), name="ec66-abort", daemon=True).start()

    def _cause(self) -> str | None:
        """The fault the controller is in, if any (asked, not read from the last packet)."""
        try:
            state = RobotState(self.client.call("getRobotState"))
            servo = bool(self.client.call("getServoStatus"))
        except (ControllerError, LinkLost, ValueError):
            return None
        return {RobotState.ESTOP: "estop", RobotState.COLLISION: "collision", RobotState.ERROR: "alarm",
                RobotState.PAUSE: "protective_stop"}.get(state, None if servo else "servo_off")

    def _alarm(self) -> tuple[int | None, str | None]:
        """The controller's newest alarm: its code and the text the alarm table gives it."""
        try:
            codes = [int(c) for c in (self.client.call("getAlarmNum") or []) if int(c)]
        except (ControllerError, LinkLost, TypeError, ValueError):
            return None, None
        if not codes:
            return None, None
        return codes[-1], self.alarms.get(codes[-1], f"controller alarm {codes[-1]}")

    def _abort(self, run: _Run, kind: str, code=None, message: str | None = None) -> None:
        """Stop the arm for a fault and say why (once per run)."""
        with self.lock:
            if run.cancel.is_set():
                return
            run.cancel.set()
        self._halt()
        if message is None:
            code, text = self._alarm()
            kind = ALARM_KINDS.get(code, kind) if code is not None else kind
            message = {"estop": "emergency stop", "collision": "collision detected", "servo_off": "servo power off",
                       "alarm": "controller alarm", "protective_stop": "protective stop"}.get(kind, kind)
            message = f"{message}: {text}" if text else message
        t_plan = run.plan_time(time.monotonic())
        self._controller_fault(kind, message, code, run.trajectory_id, t_s=t_plan)
        with self.lock:
            if self.run is run:
                self.run = None

    def _halt(self) -> None:
        """Stop the arm through the controller and drop what is buffered (a link that fails is reported)."""
        for method, params in (("stop", None), ("tt_clear_servo_joint_buf", {"clear": 0})):
            try:
                self.client.call(method, params)
            except (ControllerError, LinkLost) as exc:
                self.log(f"{method} failed: {exc}")

    def _on_monitor_closed(self, reason: str) -> None:
        self.log(f"monitor stream closed: {reason}")

    def _watch(self) -> None:
        """The link watchdog: no packet within the timeout is a lost link (the arm is stopped and the
        links reopened); a closed Zenoh session stops the arm too."""
        period = elite.MONITOR_PERIOD_S
        while not self._closing.wait(period):
            now = time.monotonic()
            with self.lock:
                age = now - self.latest_mono if self.latest is not None else None
                run, down = self.run, self.link_down
            if getattr(self.session, "is_closed", lambda: False)():
                if run is not None:
                    self.log("the Zenoh session closed: stopping the arm")
                    run.cancel.set()
                    self._halt()
                return
            if age is not None and age > self.timeout_s and down is None:
                why = f"no monitor packet for {age * 1e3:.0f} ms (more than {self.cfg.monitor_timeout_periods} periods)"
                with self.lock:
                    self.link_down = why
                if run is not None:
                    self._abort(run, "link_lost", None, why)
                else:
                    self._controller_fault("link_lost", why)
            if down is not None or (self.monitor is not None and not self.monitor.thread.is_alive()):
                self._reconnect()

    def _reconnect(self) -> None:
        """Reopen whichever link is closed (at most every half second)."""
        if getattr(self, "_next_reconnect", 0.0) > time.monotonic():
            return
        self._next_reconnect = time.monotonic() + 0.5
        try:
            if self.monitor is None or not self.monitor.thread.is_alive():
                self.monitor = MonitorStream(self.cfg.host, self.cfg.monitor_port, self._on_packet,
                                             self._on_monitor_closed)
            self.client.call("getRobotState")
        except LinkLost:
            try:
                self.client.close()
                self.client = EliteClient(self.cfg.host, self.cfg.cmd_port)
            except LinkLost:
                pass
        except ControllerError:
            pass

    # ---- trajectories ----------------------------------------------------------------------------
    def _measured_q(self) -> np.ndarray | None:
        with self.lock:
            if self.latest is None or time.monotonic() - self.latest_mono > self.timeout_s:
                return None
            q = np.radians(np.asarray(self.latest["machinePos"][:6], dtype=float))
        return q if np.all(np.isfinite(q)) else None          # a controller's NaN is no position

    def _on_trajectory(self, sample) -> None:
        try:
            self._consider(sample.payload.to_bytes())
        except Exception as exc:  # noqa: BLE001 - whatever arrives, the answer is a fault and no motion
            self._fault(None, {"check": "internal", "message": f"could not check the trajectory: {exc!r}"})

    def _readiness(self) -> dict | None:
        """Why the controller may not start a motion now (its mode, power, e-stop, collision, alarm)."""
        try:
            mode = RobotMode(self.client.call("getRobotMode"))
            servo = bool(self.client.call("getServoStatus"))
            estop = int(self.client.call("get_estop_status"))
            collision = int(self.client.call("getCollisionState"))
            state = RobotState(self.client.call("getRobotState"))
        except ControllerError as exc:
            return {"fault": "refused", "code": exc.code, "message": f"the controller refused {exc.method}: "
                    f"{exc.message}"}
        except (LinkLost, ValueError) as exc:
            return {"fault": "link_lost", "code": None, "message": str(exc)}
        if mode != RobotMode.REMOTE:
            return {"fault": "mode", "code": int(mode), "message": f"the controller is in {mode.name.lower()} mode; "
                    "switch it to remote on the teach pendant"}
        if estop:
            return {"fault": "estop", "code": self._alarm()[0], "message": "the emergency stop is pressed"}
        if collision:
            return {"fault": "collision", "code": self._alarm()[0], "message": "a collision is latched; reset it "
                    "(resetCollisionState) after checking the cell"}
        if not servo:
            return {"fault": "servo_off", "code": None, "message": "servo power is off; switch it on (set_servo_status)"}
        if state != RobotState.STOP:
            code, text = self._alarm()
            fault = {RobotState.ERROR: "alarm", RobotState.PAUSE: "protective_stop"}.get(state, "busy")
            return {"fault": fault, "code": code,
                    "message": f"the controller is in state {state.name}" + (f": {text}" if text else "")}
        return None

    def _consider(self, payload: bytes) -> None:
        q_now = self._measured_q()
        with self.lock:
            busy = self.run.trajectory_id if self.run is not None else None
        if q_now is None:
            self._fault(None, {"check": "controller", "fault": "link_lost", "code": None,
                               "message": "no current state from the controller: the trajectory is not started"})
            return
        adm = self.admission.check(payload, q_now, busy)
        if not isinstance(adm, Admitted):
            self.counts["refused"] += 1
            self._fault(adm.trajectory_id, adm.reason)
            return
        why = self._readiness()
        if why is not None:
            self.counts["refused"] += 1
            self._fault(adm.trajectory_id, {"check": "controller", **why})
            return
        traj = adm.traj
        if self.speed_scale != 1.0:
            traj = Trajectory(traj.knots / self.speed_scale, traj.control_points, traj.degree)
            rep = verify(traj, self.limits, adm.cell, start_q=q_now, start_tol=self.cfg.start_tol_rad,
                         certify_collision=True)
            if not rep.ok:
                self._fault(adm.trajectory_id, {"check": rep.violations[0].kind, "message": "the time-scaled "
                                                f"trajectory fails: {rep.violations[0].describe()}"})
                return
        with self.lock:
            refused = self.admission.commit(adm)       # written (durably) before the arm moves
            if refused is None:
                period = self.cfg.period_ms / 1000.0
                t = np.arange(int(np.ceil(traj.duration_s / period - 1e-9)) + 1) * period
                run = _Run(adm.trajectory_id, traj, np.degrees(traj.evaluate(t)), period,
                           self.cfg.lookahead_ms / 1000.0, self.speed_scale)
                self.run = run
                self.counts["accepted"] += 1
        if refused is not None:
            self._fault(refused.trajectory_id, refused.reason)
            return
        self.log(f"executing {adm.trajectory_id!r} ({traj.duration_s:.2f} s, {len(run.points_deg)} points)")
        self._status(Status.EXECUTING, adm.trajectory_id, 0.0, None)
        threading.Thread(target=self._execute, args=(run,), name="ec66-stream", daemon=True).start()

    def _execute(self, run: _Run) -> None:
        """Stream the points at the period, ``stream_ahead_s`` ahead; then wait for the arm to rest at the end."""
        cfg = self.cfg
        try:
            self.client.call("transparent_transmission_init", {"lookahead": cfg.lookahead_ms, "t": cfg.period_ms,
                                                               "smoothness": cfg.smoothness})
            ahead = int(np.ceil(cfg.stream_ahead_s / run.period_s))
            first = time.monotonic()
            for k, point in enumerate(run.points_deg):
                if run.cancel.is_set():
                    return
                due = first + (k - ahead) * run.period_s
                delay = due - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                self.client.call("tt_put_servo_joint_to_buf", {"targetPos": point.tolist()})
                if k == 0:
                    run.t0 = first + run.lookahead_s
                run.sent = k + 1
                self._progress(run)
        except ControllerError as exc:
            cause = self._cause()        # a point refused because of an alarm is that alarm's fault
            if cause is not None:
                self._abort(run, cause)
            else:
                self._abort(run, "refused", exc.code, f"the controller refused {exc.method}: {exc.message}")
            return
        except LinkLost as exc:
            self._abort(run, "link_lost", None, str(exc))
            return
        q_end = np.radians(run.points_deg[-1])
        end = (run.t0 or time.monotonic()) + run.traj.duration_s
        while not run.cancel.wait(elite.MONITOR_PERIOD_S):
            self._progress(run)
            now = time.monotonic()
            with self.lock:
                latest = self.latest
            if latest is None or now < end:
                continue
            q = np.radians(np.asarray(latest["machinePos"][:6], dtype=float))
            if RobotState(latest["robotState"]) == RobotState.STOP and np.max(np.abs(q - q_end)) <= cfg.done_tol_rad:
                break
            if now > end + 2.0 + 10 * run.lookahead_s:
                self._abort(run, "underrun", None, f"the arm did not come to rest at the end (state "
                            f"{RobotState(latest['robotState']).name}, {np.degrees(np.max(np.abs(q - q_end))):.3f} "
                            "deg off)")
                return
        with self.lock:
            if run.cancel.is_set() or self.run is not run:
                return
            self.run = None
            run.finished = True
        self.log(f"done {run.trajectory_id!r}")
        self._status(Status.DONE, run.trajectory_id, 1.0, None)

    def _progress(self, run: _Run) -> None:
        now = time.monotonic()
        if now - getattr(run, "_last_status", 0.0) < STATUS_PERIOD_S:
            return
        run._last_status = now  # type: ignore[attr-defined]
        t = run.plan_time(now)
        if t is not None:
            self._status(Status.EXECUTING, run.trajectory_id, t / (run.traj.duration_s * run.scale), None)

    # ---- stops -----------------------------------------------------------------------------------
    def _on_stop(self, sample) -> None:
        """Obey every stop (never blocked by its form or signature); note who it says it is from."""
        sender = stop_sender(sample.payload.to_bytes(), self.trust)
        with self.lock:
            self.counts["stops"] += 1
            self.stops = [*self.stops[-99:], sender]
            run = self.run
            if run is not None:
                run.cancel.set()
                self.run = None
        self._halt()
        if run is None:
            return
        tid = f"{run.trajectory_id}:stop"
        self.log("protective stop")
        self._status(Status.EXECUTING, tid, 0.0, None)
        threading.Thread(target=self._await_rest, args=(tid,), name="ec66-stop", daemon=True).start()

    def _await_rest(self, tid: str, timeout_s: float = 10.0) -> None:
        limit = time.monotonic() + timeout_s
        while time.monotonic() < limit and not self._closing.is_set():
            with self.lock:
                latest = self.latest
            if latest is not None and RobotState(latest["robotState"]) != RobotState.PLAY:
                self._status(Status.DONE, tid, 1.0, None)
                return
            time.sleep(elite.MONITOR_PERIOD_S)
        self._controller_fault("stop", f"the arm did not come to rest within {timeout_s:g} s of the stop", None, tid)

    def close(self) -> None:
        """Stop the arm if it moves, then close the links and the Zenoh side."""
        with self.lock:
            run = self.run
            self.run = None
        if run is not None:
            run.cancel.set()
            self.log("closing while the arm moves: stopping it")
            self._halt()
        self._closing.set()
        self.watchdog.join(2)
        if self.monitor is not None:
            self.monitor.close()
        with self.pub_lock:
            self._undeclared = True
            self.link.close()
        self.client.close()
        self.admission.close()


def with_endpoint(cfg: ControllerConfig, host: str | None = None, cmd_port: int | None = None,
                  monitor_port: int | None = None) -> ControllerConfig:
    """The cell's controller section with the command line's host and ports over it."""
    return replace(cfg, kind="elite", host=host or cfg.host, cmd_port=cmd_port or cfg.cmd_port,
                   monitor_port=monitor_port or cfg.monitor_port)
