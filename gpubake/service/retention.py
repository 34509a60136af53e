"""What the service keeps, and for how long.

* Finished jobs (done, failed, cancelled) are removed ``keep_results_s`` after they
  finish: the database row first, then the job's folder (inputs and result).
* The jobs folder holds at most ``max_storage_bytes`` (each job's inputs and result as
  counted in its row): beyond it the oldest finished jobs go first. Queued and running
  jobs are never removed, nor the newest finished one (until its retention time).
* At start-up, job folders without a row (a service killed while a submission was
  being written) are removed; so is what a removed row left behind.

Only folders named like a job id (32 hex digits) under ``data_dir/jobs`` are ever
removed: nothing else in the data folder is touched.
"""

from __future__ import annotations

import logging
import os
import re
import shutil
import threading
import time
from pathlib import Path

from .config import ServiceConfig
from .db import JobStore

log = logging.getLogger("gpubake.service")

JOB_ID = re.compile(r"^[0-9a-f]{32}$")
TICK_S = 1.0  # how often the janitor looks (two indexed queries)


def folder_bytes(path: Path) -> int:
    """Bytes of the files under ``path`` (links not followed)."""
    total = 0
    for dirpath, _dirs, files in os.walk(path):
        for name in files:
            try:
                total += os.lstat(os.path.join(dirpath, name)).st_size
            except OSError:
                pass
    return total


def remove_job(cfg: ServiceConfig, store: JobStore, job_id: str) -> bool:
    """Forget a finished job and remove its folder; False if it is queued or running."""
    if not JOB_ID.match(job_id) or not store.delete(job_id):
        return False
    shutil.rmtree(cfg.job_dir(job_id), ignore_errors=True)
    return True


def sweep_orphans(cfg: ServiceConfig, store: JobStore) -> list[str]:
    """Remove job folders that have no row (call before the service accepts requests)."""
    if not cfg.jobs_dir.is_dir():
        return []
    known = store.ids()
    gone = []
    for p in sorted(cfg.jobs_dir.iterdir()):
        if JOB_ID.match(p.name) and p.name not in known and not p.is_symlink():
            shutil.rmtree(p, ignore_errors=True)
            gone.append(p.name)
    return gone


def expire(cfg: ServiceConfig, store: JobStore, now: float | None = None) -> list[str]:
    """Remove finished jobs older than the retention time; their ids."""
    cutoff = (time.time() if now is None else now) - cfg.keep_results_s
    return [j for j in store.finished_before(cutoff) if remove_job(cfg, store, j)]


def trim(cfg: ServiceConfig, store: JobStore) -> list[str]:
    """Remove the oldest finished jobs while storage is over the limit; their ids. The
    newest finished job is kept (its result is what a client is about to download)."""
    gone: list[str] = []
    used = store.storage_bytes()
    while used > cfg.max_storage_bytes:
        batch = store.oldest_finished(101)[:-1]
        if not batch:
            break  # only active jobs and the newest finished one left: nothing may go
        for job_id, nbytes in batch:
            if used <= cfg.max_storage_bytes:
                break
            if remove_job(cfg, store, job_id):
                gone.append(job_id)
                used -= nbytes
        used = store.storage_bytes()
    return gone


class Janitor:
    """A thread applying :func:`expire` and :func:`trim` every :data:`TICK_S`."""

    def __init__(self, cfg: ServiceConfig, store: JobStore) -> None:
        self.cfg = cfg
        self.store = store
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def run_once(self) -> list[str]:
        gone = expire(self.cfg, self.store) + trim(self.cfg, self.store)
        if gone:
            log.info("retention: removed %d finished job(s)", len(gone))
        return gone

    def _run(self) -> None:
        while not self._stop.wait(TICK_S):
            try:
                self.run_once()
            except Exception:  # noqa: BLE001 - the janitor must keep going
                log.exception("retention")

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="gpubake-janitor",
                                        daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(10)
