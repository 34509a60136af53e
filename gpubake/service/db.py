"""The job store: one SQLite database in WAL mode, shared by the API and the workers.

States: ``queued`` -> ``running`` -> ``done`` | ``failed`` | ``cancelled``
(``queued`` -> ``cancelled`` too). A job left ``running`` by a service that
stopped is queued again when the next one starts (:meth:`JobStore.recover`).
Every state change is a single conditional UPDATE, so a worker finishing a
job that was cancelled or timed out meanwhile changes nothing.
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
from pathlib import Path
from typing import Any

STATES = ("queued", "running", "done", "failed", "cancelled")
ACTIVE = ("queued", "running")

_SCHEMA = """
CREATE TABLE IF NOT EXISTS jobs (
    n          INTEGER PRIMARY KEY AUTOINCREMENT,
    id         TEXT UNIQUE NOT NULL,
    state      TEXT NOT NULL,
    scene      TEXT NOT NULL,
    scene_path TEXT NOT NULL,
    source     TEXT NOT NULL,
    options    TEXT NOT NULL,
    timeout_s  REAL NOT NULL,
    created    REAL NOT NULL,
    started    REAL,
    finished   REAL,
    deadline   REAL,
    progress   REAL NOT NULL DEFAULT 0,
    stage      TEXT,
    error      TEXT,
    exit_code  INTEGER,
    attempts   INTEGER NOT NULL DEFAULT 0,
    worker_pid INTEGER,
    result     TEXT,
    bytes      INTEGER NOT NULL DEFAULT 0,
    idem_key   TEXT,
    request    TEXT
);
CREATE INDEX IF NOT EXISTS jobs_by_state ON jobs(state, n);
CREATE TABLE IF NOT EXISTS workers (
    slot      INTEGER PRIMARY KEY,
    pid       INTEGER,
    renderer  TEXT,
    error     TEXT,
    job       TEXT,
    started   REAL,
    heartbeat REAL
);
"""

# columns added after the first release, with their declarations (ALTER TABLE)
_ADDED = (("bytes", "INTEGER NOT NULL DEFAULT 0"), ("idem_key", "TEXT"), ("request", "TEXT"))
_INDEXES = """
CREATE UNIQUE INDEX IF NOT EXISTS jobs_by_key ON jobs(idem_key) WHERE idem_key IS NOT NULL;
CREATE INDEX IF NOT EXISTS jobs_by_finished ON jobs(finished) WHERE finished IS NOT NULL;
"""
FINISHED = ("done", "failed", "cancelled")


class JobStore:
    """Thread-safe access (one connection per thread) to the jobs database."""

    def __init__(self, path: str | Path) -> None:
        self.path = str(path)
        self._local = threading.local()
        Path(self.path).parent.mkdir(parents=True, exist_ok=True)
        con = self._con()
        con.executescript(_SCHEMA)
        have = {r[1] for r in con.execute("PRAGMA table_info(jobs)")}
        for col, decl in _ADDED:  # databases of earlier versions
            if col not in have:
                con.execute(f"ALTER TABLE jobs ADD COLUMN {col} {decl}")
        con.executescript(_INDEXES)

    def _con(self) -> sqlite3.Connection:
        con = getattr(self._local, "con", None)
        if con is None:
            con = sqlite3.connect(self.path, timeout=30.0, isolation_level=None)
            con.row_factory = sqlite3.Row
            con.execute("PRAGMA journal_mode=WAL")
            con.execute("PRAGMA synchronous=FULL")
            con.execute("PRAGMA busy_timeout=30000")
            self._local.con = con
        return con

    def close(self) -> None:
        con = getattr(self._local, "con", None)
        if con is not None:
            con.close()
            self._local.con = None

    def journal_mode(self) -> str:
        return self._con().execute("PRAGMA journal_mode").fetchone()[0]

    # ------------------------------------------------------------ jobs
    def create(self, job_id: str, scene: str, scene_path: str, source: str,
               options: dict, timeout_s: float, *, nbytes: int = 0,
               idem_key: str | None = None, request: str | None = None) -> dict:
        """A queued job. ``idem_key`` already used: :class:`sqlite3.IntegrityError`."""
        self._con().execute(
            "INSERT INTO jobs (id, state, scene, scene_path, source, options, timeout_s, "
            "created, bytes, idem_key, request) VALUES (?, 'queued', ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (job_id, scene, scene_path, source, json.dumps(options), timeout_s, time.time(),
             int(nbytes), idem_key, request))
        return self.get(job_id)

    def by_key(self, idem_key: str) -> dict | None:
        row = self._con().execute("SELECT * FROM jobs WHERE idem_key = ?",
                                  (idem_key,)).fetchone()
        return dict(row) if row else None

    def ids(self) -> set[str]:
        return {r[0] for r in self._con().execute("SELECT id FROM jobs")}

    def add_bytes(self, job_id: str, nbytes: int) -> None:
        self._con().execute("UPDATE jobs SET bytes = bytes + ? WHERE id = ?",
                            (int(nbytes), job_id))

    def storage_bytes(self) -> int:
        return int(self._con().execute("SELECT COALESCE(SUM(bytes), 0) FROM jobs").fetchone()[0])

    def finished_before(self, cutoff: float) -> list[str]:
        """Finished jobs (done, failed, cancelled) that finished before ``cutoff``."""
        return [r[0] for r in self._con().execute(
            "SELECT id FROM jobs WHERE finished IS NOT NULL AND finished < ? AND state IN "
            "('done', 'failed', 'cancelled') ORDER BY finished", (cutoff,))]

    def oldest_finished(self, limit: int = 100) -> list[tuple[str, int]]:
        """(id, bytes) of finished jobs, the oldest first."""
        return [(r[0], int(r[1])) for r in self._con().execute(
            "SELECT id, bytes FROM jobs WHERE finished IS NOT NULL AND state IN "
            "('done', 'failed', 'cancelled') ORDER BY finished LIMIT ?", (limit,))]

    def get(self, job_id: str) -> dict | None:
        row = self._con().execute("SELECT * FROM jobs WHERE id = ?", (job_id,)).fetchone()
        return dict(row) if row else None

    def list(self, state: str | None = None, limit: int = 100, offset: int = 0) -> list[dict]:
        if state:
            rows = self._con().execute(
                "SELECT * FROM jobs WHERE state = ? ORDER BY n DESC LIMIT ? OFFSET ?",
                (state, limit, offset))
        else:
            rows = self._con().execute("SELECT * FROM jobs ORDER BY n DESC LIMIT ? OFFSET ?",
                                       (limit, offset))
        return [dict(r) for r in rows]

    def counts(self) -> dict[str, int]:
        out = dict.fromkeys(STATES, 0)
        for state, n in self._con().execute("SELECT state, COUNT(*) FROM jobs GROUP BY state"):
            out[state] = n
        return out

    def active_count(self) -> int:
        return self._con().execute(
            "SELECT COUNT(*) FROM jobs WHERE state IN ('queued', 'running')").fetchone()[0]

    def claim(self, slot: int, pid: int) -> dict | None:
        """Atomically take the oldest queued job for worker ``slot``."""
        con = self._con()
        con.execute("BEGIN IMMEDIATE")
        try:
            row = con.execute("SELECT id, timeout_s FROM jobs WHERE state = 'queued' "
                              "ORDER BY n LIMIT 1").fetchone()
            if row is None:
                con.execute("COMMIT")
                return None
            now = time.time()
            con.execute(
                "UPDATE jobs SET state = 'running', started = ?, deadline = ?, finished = NULL, "
                "attempts = attempts + 1, worker_pid = ?, progress = 0, stage = 'starting', "
                "error = NULL, exit_code = NULL WHERE id = ?",
                (now, now + row["timeout_s"], pid, row["id"]))
            con.execute("UPDATE workers SET job = ?, heartbeat = ? WHERE slot = ?",
                        (row["id"], now, slot))
            con.execute("COMMIT")
        except BaseException:
            con.execute("ROLLBACK")
            raise
        return self.get(row["id"])

    def progress(self, job_id: str, stage: str, fraction: float) -> bool:
        """Record progress; False when the job is no longer running (cancelled, timed out)."""
        cur = self._con().execute(
            "UPDATE jobs SET stage = ?, progress = ? WHERE id = ? AND state = 'running'",
            (stage, float(fraction), job_id))
        return cur.rowcount == 1

    def finish(self, job_id: str, state: str, *, error: str | None = None,
               exit_code: int | None = None, result: dict | None = None,
               only_running: bool = True) -> bool:
        assert state in ("done", "failed", "cancelled", "queued")
        sql = ("UPDATE jobs SET state = ?, finished = ?, error = ?, exit_code = ?, result = ?, "
               "progress = CASE WHEN ? = 'done' THEN 1.0 ELSE progress END, "
               "stage = CASE WHEN ? = 'done' THEN 'done' ELSE stage END WHERE id = ?")
        args: list[Any] = [state, None if state == "queued" else time.time(), error, exit_code,
                           json.dumps(result) if result is not None else None, state, state,
                           job_id]
        if only_running:
            sql += " AND state = 'running'"
        return self._con().execute(sql, args).rowcount == 1

    def cancel(self, job_id: str) -> bool:
        cur = self._con().execute(
            "UPDATE jobs SET state = 'cancelled', finished = ?, error = 'cancelled by request' "
            "WHERE id = ? AND state IN ('queued', 'running')", (time.time(), job_id))
        return cur.rowcount == 1

    def delete(self, job_id: str) -> bool:
        cur = self._con().execute(
            "DELETE FROM jobs WHERE id = ? AND state NOT IN ('queued', 'running')", (job_id,))
        return cur.rowcount == 1

    def requeue(self, job_id: str, reason: str, max_attempts: int) -> str:
        """A running job whose worker died: queue it again, or fail it after max_attempts."""
        job = self.get(job_id)
        if job is None or job["state"] != "running":
            return job["state"] if job else "missing"
        if job["attempts"] >= max_attempts:
            self.finish(job_id, "failed", error=f"{reason}; gave up after {job['attempts']} "
                        "attempt(s)", exit_code=1)
            return "failed"
        self._con().execute(
            "UPDATE jobs SET state = 'queued', worker_pid = NULL, stage = NULL, progress = 0, "
            "started = NULL, deadline = NULL WHERE id = ? AND state = 'running'", (job_id,))
        return "queued"

    def release(self, job_id: str) -> bool:
        """A running job the service stops: queued again, the attempt not counted."""
        cur = self._con().execute(
            "UPDATE jobs SET state = 'queued', attempts = MAX(attempts - 1, 0), "
            "worker_pid = NULL, stage = NULL, progress = 0, started = NULL, deadline = NULL "
            "WHERE id = ? AND state = 'running'", (job_id,))
        return cur.rowcount == 1

    def recover(self) -> int:
        """At start-up: jobs a stopped (or killed) service left running are queued again;
        the service's end is not the job's failure, so that attempt is not counted."""
        cur = self._con().execute(
            "UPDATE jobs SET state = 'queued', attempts = MAX(attempts - 1, 0), "
            "worker_pid = NULL, stage = NULL, progress = 0, started = NULL, deadline = NULL "
            "WHERE state = 'running'")
        self._con().execute("DELETE FROM workers")
        return cur.rowcount

    # ------------------------------------------------------------ workers
    def worker_started(self, slot: int, pid: int) -> None:
        self._con().execute(
            "INSERT OR REPLACE INTO workers (slot, pid, renderer, error, job, started, heartbeat) "
            "VALUES (?, ?, NULL, NULL, NULL, ?, ?)", (slot, pid, time.time(), time.time()))

    def worker_status(self, slot: int, pid: int, renderer: str | None = None,
                      error: str | None = None) -> None:
        self._con().execute(
            "UPDATE workers SET renderer = ?, error = ?, heartbeat = ? WHERE slot = ? AND pid = ?",
            (renderer, error, time.time(), slot, pid))

    def worker_idle(self, slot: int, pid: int) -> None:
        self._con().execute("UPDATE workers SET job = NULL, heartbeat = ? WHERE slot = ? "
                            "AND pid = ?", (time.time(), slot, pid))

    def heartbeat(self, slot: int, pid: int) -> None:
        self._con().execute("UPDATE workers SET heartbeat = ? WHERE slot = ? AND pid = ?",
                            (time.time(), slot, pid))

    def workers(self) -> list[dict]:
        return [dict(r) for r in self._con().execute("SELECT * FROM workers ORDER BY slot")]

    def forget_worker(self, slot: int) -> None:
        self._con().execute("DELETE FROM workers WHERE slot = ?", (slot,))
