"""A simulated Elite EC66 controller that speaks the vendor's own protocol (``schemas/elite.py``): JSON-RPC
commands on a TCP port (8055 on a real controller) and the monitor stream on another (8056), a packet
every 8 ms, from the simulated arm.

What it models, as the adapter meets it on a real controller:
- **Modes and power.** Teach / play / remote mode, servo power, encoder sync; transparent transmission
  (TT) is accepted only in remote mode with servos on and no alarm.
- **Transparent transmission.** ``transparent_transmission_init`` (period 2-100 ms, lookahead 10-1000 ms,
  smoothness 0-1) then points into a bounded buffer (``tt_put_servo_joint_to_buf``, degrees). The arm
  starts one lookahead after the first point and takes one point per period, interpolated every 1 ms
  (Catmull-Rom through the buffered points); it ends at rest on the last point. A buffer that runs dry
  while the arm moves is alarm 1004 (underrun).
- **Its own safety layer.** At every 1 ms step the arm's position range, velocity and acceleration are
  checked against the vendor limits (with ``tolerance``); a breach is an alarm and a stop.
- **Faults** a cell meets, injected by a test or a commissioning drill: e-stop (power off), collision
  (protective stop), servo off, an alarm by code, a command refused, the monitor stream gone silent,
  the links dropped. Every stop decelerates each joint at its acceleration limit.
- **What it executed**: every 1 ms state while a TT stream runs (``executed()``), the truth the tracking
  benchmark and tests compare with the plan.

Alarm codes and texts: ``cell/controllers/elite_alarms.yaml``. ``smoothness`` is accepted and reported,
not modelled (the simulated servo follows the interpolated reference exactly).
"""
from __future__ import annotations

import collections
import contextlib
import json
import socket
import threading
import time
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.spatial.transform import Rotation

from scancell.cell.config import controller_alarms
from scancell.cell.dynamics import inverse_dynamics
from scancell.cell.kinematics import fk_batch
from scancell.schemas import elite
from scancell.schemas.elite import RobotMode, RobotState

if TYPE_CHECKING:
    from scancell.cell.model import CellModel

SERVO_DT_S = 0.001
BUFFER_POINTS = 4000
FIRST_POINT_TOL_DEG = 0.1          # a stream starts where the arm is
REST_RAD_S = 0.01                  # a stream whose last segment is slower than this ends at rest
EXECUTED_KEEP = 600_000            # 1 ms states kept (10 minutes)


class _Stream:
    """One transparent-transmission stream: the points, when the first came, the period and lookahead."""

    def __init__(self, period_s: float, lookahead_s: float):
        self.period_s, self.lookahead_s = period_s, lookahead_s
        self.points: list[np.ndarray] = []
        self.t0: float | None = None           # monotonic time of the first point
        self.consumed = 0                      # points the arm has passed

    def start_s(self) -> float | None:
        return None if self.t0 is None else self.t0 + self.lookahead_s

    def reference(self, t: float) -> tuple[np.ndarray, bool, bool]:
        """(q, moving, dry) at monotonic time ``t``: Catmull-Rom through the points at the period;
        ``dry`` when ``t`` is past the last point."""
        P = self.points
        u = (t - (self.t0 or t) - self.lookahead_s) / self.period_s
        if u <= 0.0:
            return P[0], False, False
        n = len(P)
        i = int(np.floor(u))
        if i >= n - 2:          # on the last segment: the stream ends here, at rest, or it has run dry
            moving = n >= 2 and float(np.max(np.abs(P[-1] - P[-2]))) / self.period_s > REST_RAD_S
            if moving or i >= n - 1:
                return P[-1], moving, True
        s = u - i
        p0, p1, p2 = P[max(i - 1, 0)], P[i], P[i + 1]
        p3 = P[min(i + 2, n - 1)]
        m1, m2 = (p2 - p0) / 2.0, (p3 - p1) / 2.0
        h00, h10, h01, h11 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2
        self.consumed = i
        return h00 * p1 + h10 * m1 + h01 * p2 + h11 * m2, True, False


class EliteControllerSim:
    """The simulated controller: its arm, its two servers and its safety layer. ``cmd_port`` /
    ``monitor_port`` 0 pick free ports (read them back from the attributes)."""

    def __init__(self, cell: CellModel, host: str = "127.0.0.1", cmd_port: int = elite.CMD_PORT,
                 monitor_port: int = elite.MONITOR_PORT, q0: np.ndarray | None = None, servo_on: bool = True,
                 mode: RobotMode = RobotMode.REMOTE, tolerance: float = 1.05, log=lambda m: None):
        self.cell, self.log, self.tolerance = cell, log, tolerance
        self.limits = cell.limits_vendor
        self.alarm_text = controller_alarms()
        self.lock = threading.RLock()
        self.q = np.array(cell.robot.home_q if q0 is None else q0, dtype=float)
        self.t_state = time.monotonic()
        self.qd = np.zeros(6)
        self.qdd = np.zeros(6)
        self.mode, self.servo, self.synced = RobotMode(mode), bool(servo_on), True
        self.estop = self.collision = self.paused = False
        self.alarms: list[int] = []                        # active alarm codes, newest last
        self.history: collections.deque[int] = collections.deque(maxlen=5)
        self.stopping = False                              # decelerating to rest
        self.tt: _Stream | None = None                     # TT initialised: the current stream
        self.tt_response = True
        self.tt_client: object | None = None               # the connection that initialised TT
        self.refusals: dict[str, str] = {}                 # method -> message of an injected refusal
        self.delays: dict[str, float] = {}                 # method -> seconds its replies are held back
        self.monitor_silent = False
        self.executed_t: collections.deque[float] = collections.deque(maxlen=EXECUTED_KEEP)
        self.executed_q: collections.deque[np.ndarray] = collections.deque(maxlen=EXECUTED_KEEP)
        self.stream_starts: list[float] = []               # monotonic start (first point + lookahead) of each stream
        self.counts = {"commands": 0, "packets": 0, "points": 0}
        self._closing = threading.Event()
        self._clients: list[socket.socket] = []
        self._monitors: list[socket.socket] = []
        self.cmd_server = self._listen(host, cmd_port)
        self.monitor_server = self._listen(host, monitor_port)
        self.host = host
        self.cmd_port = self.cmd_server.getsockname()[1]
        self.monitor_port = self.monitor_server.getsockname()[1]
        self._threads = [
            threading.Thread(target=self._accept, args=(self.cmd_server, self._clients, self._serve_cmd),
                             name="ec-cmd", daemon=True),
            threading.Thread(target=self._accept, args=(self.monitor_server, self._monitors), name="ec-monitor",
                             daemon=True),
            threading.Thread(target=self._servo_loop, name="ec-servo", daemon=True)]
        for t in self._threads:
            t.start()

    @staticmethod
    def _listen(host: str, port: int) -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind((host, port))
        s.listen(8)
        s.settimeout(0.2)
        return s

    # ---- the state as the monitor and getRobotState report it -----------------------------------
    @property
    def state(self) -> RobotState:
        with self.lock:
            if self.estop:
                return RobotState.ESTOP
            if self.collision:
                return RobotState.COLLISION
            if self.paused:
                return RobotState.PAUSE
            if self.alarms:
                return RobotState.ERROR
            moving = bool(np.any(np.abs(self.qd) > 1e-9)) or (self.tt is not None and self.tt.t0 is not None)
            return RobotState.PLAY if moving else RobotState.STOP

    def _raise(self, code: int, **flags) -> None:
        """An alarm: recorded, the TT stream dropped and the arm brought to rest (lock held)."""
        if code not in self.alarms:
            self.alarms.append(code)
            self.history.append(code)
        for k, v in flags.items():
            setattr(self, k, v)
        self._halt()
        self.log(f"alarm {code}: {self.alarm_text.get(code, '?')}")

    def _halt(self) -> None:
        if self.tt is not None:
            self.tt = _Stream(self.tt.period_s, self.tt.lookahead_s)
        self.stopping = True

    # ---- fault injection (tests, drills) ---------------------------------------------------------
    def press_estop(self) -> None:
        with self.lock:
            self._raise(1001, estop=True, servo=False)

    def release_estop(self) -> None:
        with self.lock:
            self.estop = False

    def bump(self) -> None:
        """A collision the arm's own detection reports (a person or a part in the way)."""
        with self.lock:
            self._raise(1002, collision=True)

    def protective_stop(self) -> None:
        """A safeguard input opened (a light curtain, a door): the arm is paused and the stream dropped."""
        with self.lock:
            self._raise(1009, paused=True)

    def servo_power_off(self) -> None:
        with self.lock:
            moving = self.state == RobotState.PLAY
            self.servo = False
            if moving:
                self._raise(1003)
            self._halt()

    def alarm(self, code: int) -> None:
        with self.lock:
            self._raise(int(code))

    def refuse(self, method: str, message: str) -> None:
        """From now on ``method`` is answered with an error (the controller refuses it)."""
        with self.lock:
            self.refusals[method] = message

    def slow_down(self, method: str, seconds: float) -> None:
        """From now on ``method`` is answered ``seconds`` late (a congested link, an overloaded controller)."""
        with self.lock:
            self.delays[method] = float(seconds)

    def go_silent(self) -> None:
        """The monitor stream stops (a cable pulled on the state port, a frozen controller)."""
        self.monitor_silent = True

    def drop_links(self) -> None:
        """Close every connection, as a controller restart or a switch failure would."""
        with self.lock:
            socks = self._clients + self._monitors
            self._clients.clear()                       # in place: the accept loops hold these lists
            self._monitors.clear()
        for s in socks:
            with contextlib.suppress(OSError):
                s.shutdown(socket.SHUT_RDWR)
            s.close()

    def executed(self) -> tuple[np.ndarray, np.ndarray]:
        """(t (N,), q (N, 6)): the arm's 1 ms states during TT streams, monotonic seconds."""
        with self.lock:
            return np.array(self.executed_t), np.array(self.executed_q).reshape(-1, 6)

    # ---- the command port ------------------------------------------------------------------------
    def _accept(self, server: socket.socket, kept: list, serve=None) -> None:
        """Take connections on ``server`` (into ``kept``), each served by ``serve`` in a thread of its own if
        given (commands); the monitor's are only written to."""
        while not self._closing.is_set():
            try:
                conn, _ = server.accept()
            except (TimeoutError, OSError):
                continue
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            conn.settimeout(None if serve else 1.0)
            with self.lock:
                kept.append(conn)
            if serve is not None:
                threading.Thread(target=serve, args=(conn,), name="ec-cmd-client", daemon=True).start()

    def _serve_cmd(self, conn: socket.socket) -> None:
        buf = b""
        try:
            while not self._closing.is_set():
                chunk = conn.recv(65536)
                if not chunk:
                    break
                buf += chunk
                while b"\n" in buf:
                    line, buf = buf.split(b"\n", 1)
                    if line.strip():
                        out = self._answer(line, conn)
                        if out:
                            conn.sendall(out)
        except OSError:
            pass
        finally:
            with self.lock:
                if conn in self._clients:
                    self._clients.remove(conn)
                if self.tt_client is conn and self.tt is not None:
                    if self.tt.t0 is not None:
                        self._raise(1008)
                    self.tt, self.tt_client = None, None
            conn.close()

    def _answer(self, line: bytes, conn) -> bytes | None:
        try:
            req = json.loads(line.decode())
            method, params, rid = req["method"], req.get("params") or {}, req.get("id")
            if isinstance(params, str):
                params = json.loads(params)
            if not isinstance(method, str) or not isinstance(params, dict):
                raise ValueError("method must be text and params an object")
        except (ValueError, KeyError, TypeError, UnicodeDecodeError) as exc:
            return elite.error_line(None, -32700, f"parse error: {exc}")
        self.counts["commands"] += 1
        handler = getattr(self, "_rpc_" + method, None)
        if handler is None:
            return elite.error_line(rid, elite.METHOD_NOT_FOUND, f"unknown method {method!r}")
        with self.lock:
            refused, delay = self.refusals.get(method), self.delays.get(method, 0.0)
        if delay:
            time.sleep(delay)
        if refused is not None:
            return elite.error_line(rid, elite.REFUSED, refused)
        try:
            result = handler(params, conn)
        except _Refusal as exc:
            return elite.error_line(rid, elite.REFUSED, str(exc))
        except (KeyError, TypeError, ValueError) as exc:
            return elite.error_line(rid, elite.INVALID_PARAMS, f"{method}: bad params ({exc!r})")
        if method == "tt_put_servo_joint_to_buf" and not self.tt_response:
            return None
        return elite.reply_line(rid, result)

    # the methods, named as the SDK names them
    def _rpc_getRobotState(self, p, c):
        return int(self.state)

    def _rpc_getRobotMode(self, p, c):
        return int(self.mode)

    def _rpc_getServoStatus(self, p, c):
        return bool(self.servo)

    def _rpc_set_servo_status(self, p, c):
        on = int(p.get("status", 1)) == 1
        with self.lock:
            if on and (self.estop or self.mode != RobotMode.REMOTE):
                raise _Refusal("servo power needs remote mode and the e-stop released")
            if not on and self.state == RobotState.PLAY:
                self._raise(1003)
            self.servo = on
        return True

    def _rpc_getMotorStatus(self, p, c):
        return bool(self.synced)

    def _rpc_syncMotorStatus(self, p, c):
        self.synced = True
        return True

    def _rpc_get_estop_status(self, p, c):
        return int(self.estop)

    def _rpc_getCollisionState(self, p, c):
        return int(self.collision)

    def _rpc_resetCollisionState(self, p, c):
        with self.lock:
            self.collision = False
            self.alarms = [a for a in self.alarms if a != 1002]
        return True

    def _rpc_clearAlarm(self, p, c):
        with self.lock:
            if self.estop:
                return False
            self.alarms = []
            self.collision = self.paused = False
        return True

    def _rpc_getAlarmNum(self, p, c):
        return list(self.history) + [0] * (5 - len(self.history))

    def _rpc_stop(self, p, c):
        with self.lock:
            self._halt()
        return True

    def _rpc_getSoftVersion(self, p, c):
        return "v3.2.2 (scancell simulator)"

    def _rpc_get_joint_pos(self, p, c):
        with self.lock:
            return np.degrees(np.r_[self.q, 0.0, 0.0]).tolist()

    _rpc_getRobotPos = _rpc_get_joint_pos

    def _rpc_transparent_transmission_init(self, p, c):
        t, lookahead, smooth = int(p["t"]), int(p["lookahead"]), float(p["smoothness"])
        if not (2 <= t <= 100 and 10 <= lookahead <= 1000 and 0.0 <= smooth <= 1.0):
            raise _Refusal(f"t {t} ms must be 2-100, lookahead {lookahead} ms 10-1000, smoothness {smooth} 0-1")
        with self.lock:
            self._ready_for_motion()
            if self.tt is not None and self.tt.t0 is not None:
                raise _Refusal("a transparent transmission stream is running; clear its buffer first")
            self.tt = _Stream(t / 1000.0, lookahead / 1000.0)
            self.tt_response = int(p.get("response_enable", 1)) == 1
            self.tt_client = c
            self.smoothness = smooth
        return True

    def _ready_for_motion(self) -> None:
        if self.mode != RobotMode.REMOTE:
            raise _Refusal(f"the controller is in {self.mode.name.lower()} mode, not remote")
        if not self.servo:
            raise _Refusal("servo power is off")
        if self.estop or self.collision or self.paused or self.alarms:
            raise _Refusal(f"alarm active ({self.alarms}); clear it first")

    def _rpc_tt_put_servo_joint_to_buf(self, p, c):
        q = np.radians(np.asarray(p["targetPos"], dtype=float)[:6])
        if q.shape != (6,) or not np.all(np.isfinite(q)):
            raise ValueError("targetPos must hold 6 finite joint angles in degrees")
        with self.lock:
            if self.tt is None:
                raise _Refusal("transparent transmission is not initialised")
            self._ready_for_motion()
            st = self.tt
            if len(st.points) - st.consumed >= BUFFER_POINTS:
                raise _Refusal(f"the buffer is full ({BUFFER_POINTS} points)")
            if st.t0 is None:
                if float(np.max(np.abs(q - self.q))) > np.radians(FIRST_POINT_TOL_DEG):
                    raise _Refusal(f"the first point is {np.degrees(np.max(np.abs(q - self.q))):.3f} deg from the "
                                   f"arm's position (at most {FIRST_POINT_TOL_DEG} deg)")
                st.t0 = time.monotonic()
                self.stream_starts.append(st.t0 + st.lookahead_s)
            st.points.append(q)
            self.counts["points"] += 1
        return True

    def _rpc_tt_clear_servo_joint_buf(self, p, c):
        with self.lock:
            if self.tt is not None:
                moving = self.tt.t0 is not None
                self.tt = _Stream(self.tt.period_s, self.tt.lookahead_s)
                if moving:
                    self.stopping = True
        return True

    def _rpc_get_transparent_transmission_state(self, p, c):
        return int(self.tt is not None)

    # ---- the arm ---------------------------------------------------------------------------------
    def _servo_loop(self) -> None:
        last = time.monotonic()
        next_packet = last
        while not self._closing.is_set():
            now = time.monotonic()
            with self.lock:
                steps = min(int((now - last) / SERVO_DT_S), 2000)
                for _ in range(steps):
                    last += SERVO_DT_S
                    self._step(last)
                if steps == 2000:
                    last = now
            if now >= next_packet:
                try:
                    self._send_monitor()
                except Exception as exc:  # noqa: BLE001 - a state that cannot be sent is logged, the arm runs on
                    self.log(f"monitor packet not sent: {exc!r}")
                next_packet = max(next_packet + elite.MONITOR_PERIOD_S, now)
            time.sleep(max(0.0, min(next_packet - time.monotonic(), 0.002)))

    def _step(self, t: float) -> None:
        """One 1 ms servo step at monotonic time ``t`` (lock held)."""
        self.t_state = t
        q_prev, qd_prev = self.q, self.qd
        st = self.tt
        if self.stopping or st is None or st.t0 is None:
            a = self.limits.acceleration_rad_s2
            qd = np.sign(qd_prev) * np.maximum(np.abs(qd_prev) - a * SERVO_DT_S, 0.0)
            q = q_prev + 0.5 * (qd + qd_prev) * SERVO_DT_S
            if not np.any(qd):
                self.stopping = False
            self.q, self.qdd, self.qd = q, (qd - qd_prev) / SERVO_DT_S, qd
            return
        q, moving, dry = st.reference(t)
        if dry:
            if moving:
                self._raise(1004)
                return
            self.tt = _Stream(st.period_s, st.lookahead_s)      # the stream ended at rest: TT stays on
            self.executed_t.append(t)
            self.executed_q.append(q)
            self.q, self.qd, self.qdd = q, np.zeros(6), np.zeros(6)
            return
        qd = (q - q_prev) / SERVO_DT_S
        self.qdd = (qd - qd_prev) / SERVO_DT_S
        self.q, self.qd = q, qd
        if moving:
            self.executed_t.append(t)
            self.executed_q.append(q)
        lim, tol = self.limits, self.tolerance
        lo, hi = lim.position_rad[:, 0], lim.position_rad[:, 1]
        if np.any(q < lo - 1e-6) or np.any(q > hi + 1e-6):
            self._raise(1007)
        elif np.any(np.abs(qd) > lim.velocity_rad_s * tol):
            self._raise(1005)
        elif np.any(np.abs(self.qdd) > lim.acceleration_rad_s2 * tol * 1.5):
            self.log(f"acceleration {self.qdd.round(2).tolist()} at u {(t - st.t0 - st.lookahead_s) / st.period_s:.2f}"
                     f" of {len(st.points)} points")
            self._raise(1006)

    def _packet(self) -> bytes:
        with self.lock:
            q, qd, qdd = self.q.copy(), self.qd.copy(), self.qdd.copy()
            state, servo, mode = self.state, self.servo, self.mode
            collision, estop = self.collision, self.estop
            age_s = time.monotonic() - self.t_state         # the packet carries the time of its state
        if np.all(np.isfinite(q)):
            X_WF, X_WT = fk_batch(self.cell, q[None])
            tau = inverse_dynamics(self.cell, q[None], qd[None], qdd[None])[0]
        else:                                  # a failed encoder reads NaN: the packet says so, poses and all
            X_WF = X_WT = np.full((1, 4, 4), np.nan)
            tau = np.full(6, np.nan)

        def pose(X):
            if not np.all(np.isfinite(X)):
                return [float("nan")] * 6
            return np.r_[X[:3, 3] * 1000.0, Rotation.from_matrix(X[:3, :3]).as_euler("xyz")].tolist()

        values: dict[str, Any] = {
            "TimeStamp": (time.time_ns() - int(age_s * 1e9)) // 1_000_000, "autorun_cycleMode": 1,
            "machinePos": np.degrees(np.r_[q, 0, 0]).tolist(), "machinePose": pose(X_WT[0]),
            "machineUserPose": pose(X_WT[0]), "torque": np.r_[tau, 0, 0].tolist(), "robotState": int(state),
            "servoReady": int(servo), "can_motor_run": int(servo), "robotMode": int(mode),
            "collision": int(collision), "machineFlangePose": pose(X_WF[0]), "machineUserFlangePose": pose(X_WF[0]),
            "emergencyStopState": int(estop), "joint_speed": np.degrees(np.r_[qd, 0, 0]).tolist(),
            "jointacc": np.degrees(np.r_[qdd, 0, 0]).tolist(),
        }
        return elite.pack_monitor(values)

    def _send_monitor(self) -> None:
        with self.lock:
            clients = list(self._monitors)
        if not clients or self.monitor_silent:
            return
        packet = self._packet()
        self.counts["packets"] += 1
        for s in clients:
            try:
                s.sendall(packet)
            except OSError:
                with self.lock:
                    if s in self._monitors:
                        self._monitors.remove(s)
                s.close()

    def close(self) -> None:
        self._closing.set()
        for t in self._threads:
            t.join(2)
        self.drop_links()
        self.cmd_server.close()
        self.monitor_server.close()


class _Refusal(Exception):
    """A command the controller will not carry out in its present state."""
