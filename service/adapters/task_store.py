"""Durable task state: every task's digest, state, result, error and selection in SQLite (WAL) beside
the planner, so "the same task gets its stored answer" and "a task executes once" hold across
eviction from memory, ``kill -9`` and restarts.

Writes happen before the effect they record (a selection is stored before its trajectory is sent),
so a crash can lose an execution but never repeat one. Payloads are the messages' wire forms.
"""
from __future__ import annotations

import json
import sqlite3
import threading
import time
from dataclasses import dataclass
from pathlib import Path

SCHEMA = """
CREATE TABLE IF NOT EXISTS tasks (
    task_id     TEXT PRIMARY KEY,
    digest      TEXT NOT NULL,
    task        BLOB NOT NULL,           -- the ScanTask as received (JSON)
    state       TEXT NOT NULL,
    result      BLOB,                    -- PlanResult wire form
    error       BLOB,                    -- ErrorReply wire form
    selection   BLOB,                    -- SelectionAck wire form
    robot       BLOB,                    -- the robot's reason when it refused or faulted (JSON)
    created_ns  INTEGER NOT NULL,
    updated_ns  INTEGER NOT NULL
);
CREATE TABLE IF NOT EXISTS plans (       -- plans by content address (service.planning.reuse.plan_key)
    key         TEXT PRIMARY KEY,
    task_id     TEXT NOT NULL,           -- the task it was planned for
    result      BLOB NOT NULL,           -- PlanResult wire form
    created_ns  INTEGER NOT NULL,
    used_ns     INTEGER NOT NULL,
    family      TEXT,                    -- the same address without the part's pose (reuse.family_key)
    pose        TEXT                     -- the part's pose X_WP it was planned at (JSON 4x4)
);
CREATE TABLE IF NOT EXISTS nonces (      -- the selection nonces seen per task: a selection is accepted once
    task_id     TEXT NOT NULL,
    nonce       TEXT NOT NULL,
    seen_ns     INTEGER NOT NULL,
    PRIMARY KEY (task_id, nonce)
);
"""


@dataclass(frozen=True)
class StoredTask:
    task_id: str
    digest: str
    task: bytes
    state: str
    result: bytes | None
    error: bytes | None
    selection: bytes | None
    robot: bytes | None


class TaskStore:
    """One cell's task table. Thread-safe (one connection, serialised)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._db = sqlite3.connect(str(self.path), check_same_thread=False, isolation_level=None)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=FULL")         # a stored selection survives power loss
        self._db.executescript(SCHEMA)
        columns = {row[1] for row in self._db.execute("PRAGMA table_info(plans)")}
        for column in ("family", "pose"):              # a state file from before adaptation: add them
            if column not in columns:
                self._db.execute(f"ALTER TABLE plans ADD COLUMN {column} TEXT")
        self._db.execute("CREATE INDEX IF NOT EXISTS plans_by_family ON plans (family, used_ns)")

    def get(self, task_id: str) -> StoredTask | None:
        with self._lock:
            row = self._db.execute("SELECT task_id, digest, task, state, result, error, selection, robot FROM tasks "
                                   "WHERE task_id = ?", (task_id,)).fetchone()
        return None if row is None else StoredTask(*row)

    def put(self, task_id: str, digest: str, task: bytes, state: str) -> None:
        now = time.time_ns()
        with self._lock:
            self._db.execute("INSERT OR REPLACE INTO tasks (task_id, digest, task, state, created_ns, updated_ns) "
                             "VALUES (?, ?, ?, ?, ?, ?)", (task_id, digest, task, state, now, now))

    def update(self, task_id: str, state: str, **payloads: bytes | None) -> None:
        """Set the state and any of ``result``, ``error``, ``selection``, ``robot``."""
        cols = [k for k in ("result", "error", "selection", "robot") if k in payloads]
        sets = ", ".join(["state = ?", "updated_ns = ?"] + [f"{c} = ?" for c in cols])
        with self._lock:
            self._db.execute(f"UPDATE tasks SET {sets} WHERE task_id = ?",
                             (state, time.time_ns(), *[payloads[c] for c in cols], task_id))

    def delete(self, task_id: str) -> None:
        with self._lock:
            self._db.execute("DELETE FROM tasks WHERE task_id = ?", (task_id,))
            self._db.execute("DELETE FROM nonces WHERE task_id = ?", (task_id,))

    def plan_get(self, key: str) -> bytes | None:
        """The stored plan under ``key`` (marked used now), or None."""
        with self._lock:
            row = self._db.execute("SELECT result FROM plans WHERE key = ?", (key,)).fetchone()
            if row is not None:
                self._db.execute("UPDATE plans SET used_ns = ? WHERE key = ?", (time.time_ns(), key))
        return None if row is None else bytes(row[0])

    def plan_put(self, key: str, task_id: str, result: bytes, keep: int = 256, family: str | None = None,
                 pose: list | None = None) -> None:
        """Store a plan under its content address (and its family: the part wherever it lies, with the
        pose it was planned at); the ``keep`` most recently used are kept."""
        now = time.time_ns()
        with self._lock:
            self._db.execute("INSERT OR REPLACE INTO plans (key, task_id, result, created_ns, used_ns, family, pose) "
                             "VALUES (?, ?, ?, ?, ?, ?, ?)", (key, task_id, result, now, now, family,
                                                              None if pose is None else json.dumps(pose)))
            self._db.execute("DELETE FROM plans WHERE key IN (SELECT key FROM plans ORDER BY used_ns DESC "
                             "LIMIT -1 OFFSET ?)", (keep,))

    def plan_of_family(self, family: str) -> tuple[bytes, list] | None:
        """The most recently used plan of the family and the part's pose it was planned at, or None."""
        with self._lock:
            row = self._db.execute("SELECT result, pose FROM plans WHERE family = ? AND pose IS NOT NULL "
                                   "ORDER BY used_ns DESC LIMIT 1", (family,)).fetchone()
        return None if row is None else (bytes(row[0]), json.loads(row[1]))

    def plan_count(self) -> int:
        with self._lock:
            return int(self._db.execute("SELECT COUNT(*) FROM plans").fetchone()[0])

    def spend_nonce(self, task_id: str, nonce: str) -> bool:
        """Record a selection nonce of a task; False when it was seen before (a replay)."""
        with self._lock:
            cur = self._db.execute("INSERT OR IGNORE INTO nonces (task_id, nonce, seen_ns) VALUES (?, ?, ?)",
                                   (task_id, nonce, time.time_ns()))
            return cur.rowcount == 1

    def interrupted(self, states: tuple[str, ...]) -> list[str]:
        """Task ids left in one of ``states`` (a planner that died while planning them)."""
        marks = ", ".join("?" * len(states))
        with self._lock:
            return [r[0] for r in self._db.execute(f"SELECT task_id FROM tasks WHERE state IN ({marks})", states)]

    def count(self) -> int:
        with self._lock:
            return int(self._db.execute("SELECT COUNT(*) FROM tasks").fetchone()[0])

    def close(self) -> None:
        with self._lock:
            self._db.close()
