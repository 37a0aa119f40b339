"""The assembler waits for the profiles of a scan it was told to expect, on a clock the test drives:
a scanner that begins late (it builds its ray-casting scene first, on a loaded host) still gets its
cloud assembled; one that stalls part way is assembled with what came, and says so."""
import time
from types import SimpleNamespace

import numpy as np

from scancell.cell import transforms as tf
from scancell.scanner_sim import assembler as asm
from scancell.scanner_sim.scanner import encode_profile
from scancell.schemas.messages import LaserProfile
from tests.helpers import LoopbackPair


class _Clock:
    """``time`` for the assembler module: monotonic time advances only when the assembler sleeps,
    and ``at`` runs actions when it passes their time (profiles arriving)."""

    def __init__(self, actions):
        self.t, self.actions = 1000.0, sorted(actions, key=lambda a: a[0])
        self.perf_counter, self.time_ns = time.perf_counter, time.time_ns

    def monotonic(self) -> float:
        return self.t

    def sleep(self, dt: float) -> None:
        self.t += dt
        while self.actions and self.actions[0][0] <= self.t - 1000.0:
            self.actions.pop(0)[1]()


def _profile(cell, k: int, trajectory_id: str) -> SimpleNamespace:
    """A sample carrying profile ``k``: 640 points across the part's top at the tcp (identity pose)."""
    x = np.linspace(-0.1, 0.1, 640)
    top = float(cell.workpiece.transformed(cell.X_WP)[:, 2].max())      # above the table, which is cropped
    pts = np.stack([x, np.full(640, 0.002 * k), np.zeros(640)], axis=1) + [*cell.X_WP[:2, 3], top]
    p64, v64 = encode_profile(pts, np.ones(640, bool))
    msg = LaserProfile(k, trajectory_id, 640, p64, v64, tf.to_pose(np.eye(4)), "late-task", 0)
    return SimpleNamespace(payload=SimpleNamespace(to_bytes=msg.to_wire))


def _assembler(cell, session, out, monkeypatch, actions):
    clock = _Clock(actions)
    monkeypatch.setattr(asm, "time", clock)
    logs: list[str] = []
    a = asm.Assembler(cell, session, out, log=logs.append)
    return a, logs


def test_a_scanner_that_begins_after_the_stall_time_still_gets_its_cloud(cell, tmp_path, monkeypatch):
    net = LoopbackPair()
    try:
        holder: dict = {}
        # the robot is done at t = 0; the scanner's first profile comes 45 s later (stall_s is 20 s)
        actions = [(45.0 + 0.1 * k, lambda k=k: holder["a"]._on_profile(_profile(cell, k, "late-traj")))
                   for k in range(30)]
        a, logs = _assembler(cell, net.client, tmp_path, monkeypatch, actions)
        holder["a"] = a
        a.expected["late-traj"] = 30
        try:
            q = a.finish("late-traj")
        finally:
            a.close()
        assert q is not None, logs
        assert q["profiles"] == 30 and q["profiles_expected"] == 30
        assert (tmp_path / "late-task.ply").exists()
    finally:
        net.close()


def test_a_scanner_that_stalls_part_way_is_assembled_with_what_came_and_says_so(cell, tmp_path, monkeypatch):
    net = LoopbackPair()
    try:
        holder: dict = {}
        actions = [(2.0 + 0.1 * k, lambda k=k: holder["a"]._on_profile(_profile(cell, k, "stalled")))
                   for k in range(12)]
        a, logs = _assembler(cell, net.client, tmp_path, monkeypatch, actions)
        holder["a"] = a
        a.expected["stalled"] = 40
        try:
            q = a.finish("stalled")
        finally:
            a.close()
        assert q is not None and q["profiles"] == 12 and q["profiles_expected"] == 40
        assert any("12 of 40 profiles" in m for m in logs), logs
        # the stall ended it, 20 s after the last profile, long before the 180 s bound
        assert asm.time.monotonic() - 1000.0 < 2.0 + 1.2 + 20.0 + 1.0
    finally:
        net.close()

