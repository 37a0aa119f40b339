"""The robot's memory of the trajectories it accepted: a trajectory runs once, across restarts.

A controller that forgets what it ran on restart lets anyone who recorded a signed trajectory run it
again; the ids are kept in SQLite (WAL, synchronous writes) beside the controller when it is given a
path, and in memory otherwise (a test or a throw-away simulator). Trajectories also expire (the
planner stamps an expiry, the robot refuses stale ones), so the memory only has to outlive that; it
keeps the newest ``limit`` ids.
"""
from __future__ import annotations

import sqlite3
import threading
import time
from pathlib import Path

SCHEMA = """
CREATE TABLE IF NOT EXISTS accepted (
    trajectory_id  TEXT PRIMARY KEY,
    accepted_ns    INTEGER NOT NULL
);
CREATE INDEX IF NOT EXISTS accepted_by_time ON accepted (accepted_ns);
"""


class ReplayMemory:
    """Accepted trajectory ids. Thread-safe; ``path`` None keeps them in memory only."""

    def __init__(self, path: str | Path | None = None, limit: int = 100_000):
        self.path = None if path is None else Path(path)
        self.limit = limit
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._db = sqlite3.connect(":memory:" if self.path is None else str(self.path), check_same_thread=False,
                                   isolation_level=None)
        if self.path is not None:
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=FULL")        # an accepted id survives power loss
        self._db.executescript(SCHEMA)
        self._added = 0

    def __contains__(self, trajectory_id: str) -> bool:
        with self._lock:
            return self._db.execute("SELECT 1 FROM accepted WHERE trajectory_id = ?",
                                    (trajectory_id,)).fetchone() is not None

    def add(self, trajectory_id: str) -> bool:
        """Remember an accepted id (written before the arm moves); False when it was there already."""
        with self._lock:
            cur = self._db.execute("INSERT OR IGNORE INTO accepted (trajectory_id, accepted_ns) VALUES (?, ?)",
                                   (trajectory_id, time.time_ns()))
            fresh = cur.rowcount == 1
            self._added += fresh
            if fresh and self._added % 1000 == 0:
                self._db.execute("DELETE FROM accepted WHERE trajectory_id IN (SELECT trajectory_id FROM accepted "
                                 "ORDER BY accepted_ns DESC LIMIT -1 OFFSET ?)", (self.limit,))
            return fresh

    def __len__(self) -> int:
        with self._lock:
            return int(self._db.execute("SELECT COUNT(*) FROM accepted").fetchone()[0])

    def close(self) -> None:
        with self._lock:
            self._db.close()
