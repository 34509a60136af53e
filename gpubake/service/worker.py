"""Bake worker processes and their supervisor.

Each worker is a separate (spawned) process holding one OpenGL context for its
life; it takes the oldest queued job, bakes it with the ordinary pipeline
(output folder written under a temporary name, then renamed), zips the
output and records the result. The supervisor, a thread of the API process,
restarts dead workers, re-queues the job of a worker that died (once), and
kills the worker of a job that ran past its timeout or was cancelled.

A worker dies with the service: it asks the kernel for SIGKILL when its
parent goes (``PR_SET_PDEATHSIG``) and also checks its parent between jobs
and at every progress step.
"""

from __future__ import annotations

import contextlib
import errno
import json
import logging
import multiprocessing as mp
import os
import shutil
import signal
import sqlite3
import sys
import tempfile
import threading
import time
import traceback
import zipfile
from pathlib import Path, PurePosixPath

from ..errors import GpubakeError, OutputWriteError, PageLimitError
from ..procs import die_with_parent, main_not_reimported
from .config import LimitError, ServiceConfig, job_options
from .db import JobStore

log = logging.getLogger("gpubake.service")

# stage -> (start, span) of the overall progress fraction
_STAGES = {"load": (0.0, 0.05), "bake": (0.1, 0.6), "color": (0.7, 0.25), "zip": (0.95, 0.05)}
_STORED = (".png", ".exr", ".glb", ".wrz", ".jpg", ".zip")


class _Cancelled(BaseException):
    """The job stopped being ``running`` (cancelled, timed out): abandon the bake."""


def resolve_scene(cfg: ServiceConfig, job: dict) -> Path:
    """The scene file of a job (uploads: under the data dir; names: under the input root)."""
    rel = PurePosixPath(job["scene_path"])
    if rel.is_absolute() or ".." in rel.parts:
        raise LimitError(f"scene path {job['scene_path']!r} is not allowed")
    if job["source"] == "upload":
        base = cfg.data_dir.resolve()
    else:
        if cfg.input_root is None:
            raise LimitError("this service has no input root any more")
        base = cfg.input_root.resolve()
    path = (base / rel).resolve()
    if base not in path.parents:
        raise LimitError(f"scene {job['scene']!r} resolves outside its folder")
    return path


def clean_message(cfg: ServiceConfig, job: dict | None, msg: str) -> str:
    """Messages name files relative to the upload / input root, not server paths."""
    bases = []
    if job is not None:
        bases.append(str(cfg.job_dir(job["id"]) / "input") + os.sep)
        bases.append(str(cfg.job_dir(job["id"])) + os.sep)
    if cfg.input_root is not None:
        bases.append(str(cfg.input_root) + os.sep)
    bases.append(str(cfg.data_dir) + os.sep)
    for b in bases:
        msg = msg.replace(b, "")
        resolved = str(Path(b).resolve()) + os.sep
        msg = msg.replace(resolved, "")
    return msg


def clean_partials(job_dir: Path) -> None:
    """Remove temporary folders a killed bake left beside ``out``."""
    for p in job_dir.glob(".out.*"):
        shutil.rmtree(p, ignore_errors=True)
    for p in [*job_dir.glob("result.zip.tmp*"), *job_dir.glob(".result.*.tmp.zip")]:
        p.unlink(missing_ok=True)


def zip_output(out: Path, dest: Path) -> list[str]:
    """Zip ``out``'s files (relative POSIX names only, no links) atomically into ``dest``."""
    from ..outdir import atomic_file

    names = []
    with atomic_file(dest) as f, zipfile.ZipFile(f, "w") as z:
        for p in sorted(out.rglob("*")):
            if p.is_symlink() or not p.is_file():
                continue
            rel = PurePosixPath(p.relative_to(out).as_posix())
            if rel.is_absolute() or ".." in rel.parts or not rel.parts:
                raise GpubakeError(f"refusing to zip {rel}")
            kind = zipfile.ZIP_STORED if p.suffix.lower() in _STORED else zipfile.ZIP_DEFLATED
            z.write(p, str(rel), compress_type=kind)
            names.append(str(rel))
    return names


class LimitedBaker:
    """A pipeline ``page_baker``: checks the job's triangle limit when a layout is known
    (``prepare``; the page limit is the layout's ``max_pages``, set by
    :func:`~gpubake.service.config.job_options`), then bakes with this worker's context
    (:func:`gpubake.pipeline.make_baker`)."""

    def __init__(self, cfg: ServiceConfig, opts) -> None:
        self.cfg = cfg
        self.opts = opts
        self.gl = None
        if opts.backend == "reference":
            self.renderer = "numpy-reference (float64)"
        else:
            from ..gl.session import shared_session

            self.gl = shared_session(opts.gl_backend, opts.device)  # the worker's, for life
            self.renderer = self.gl.renderer
        self._bake = None
        self._layouts: set[int] = set()

    def prepare(self, scene, layout, opts=None) -> None:
        if id(layout) in self._layouts:
            return
        if scene.triangle_count > self.cfg.max_triangles:
            raise LimitError(f"the scene has {scene.triangle_count:,} triangles; this service "
                             f"accepts at most {self.cfg.max_triangles:,}")
        if self._bake is None:
            from ..pipeline import make_baker

            self._bake, _ = make_baker(scene, self.opts, self.gl)
        self._layouts.add(id(layout))

    def __call__(self, index, size, faces, first_face):
        if self._bake is None:
            raise RuntimeError("LimitedBaker.prepare(scene, layout) was not called")
        return self._bake(index, size, faces, first_face)


class _Progress:
    def __init__(self, store: JobStore, job_id: str, parent_pid: int) -> None:
        self.store = store
        self.job_id = job_id
        self.parent_pid = parent_pid
        self.last = 0.0
        self.fraction = 0.0

    def set(self, stage: str, fraction: float, force: bool = False) -> None:
        if os.getppid() != self.parent_pid:
            os._exit(0)
        # never backwards (minimisation bakes a second layout)
        self.fraction = max(self.fraction, min(max(fraction, 0.0), 1.0))
        now = time.monotonic()
        if not force and now - self.last < 0.2:
            return
        self.last = now
        if not self.store.progress(self.job_id, stage, self.fraction):
            raise _Cancelled()

    def __call__(self, stage: str, done: int, total: int) -> None:
        start, span = _STAGES.get(stage, (0.1, 0.0))
        self.set(stage, start + span * done / max(total, 1), force=done >= total)


DISK_FULL = ("the service ran out of disk space while baking this job; submit it again "
             "once its operator has freed space in the data folder")


def _disk_full(exc: BaseException) -> bool:
    if isinstance(exc, OSError) and exc.errno == errno.ENOSPC:
        return True
    if isinstance(exc, OutputWriteError) and "no space left" in str(exc).lower():
        return True
    return isinstance(exc, sqlite3.OperationalError) and "full" in str(exc)


@contextlib.contextmanager
def job_tempdir(job_dir: Path):
    """Temporary files of a job (any library's, through :mod:`tempfile`) inside the job's
    folder, not the system's /tmp: a worker killed mid-job leaves nothing behind that
    the job's removal does not remove."""
    tmp = job_dir / "tmp"
    shutil.rmtree(tmp, ignore_errors=True)  # a killed attempt's
    tmp.mkdir(parents=True, exist_ok=True)
    saved = tempfile.tempdir
    tempfile.tempdir = str(tmp)
    try:
        yield tmp
    finally:
        tempfile.tempdir = saved
        shutil.rmtree(tmp, ignore_errors=True)


def _record_failure(cfg: ServiceConfig, store: JobStore, job: dict, out: Path,
                    message: str, exit_code: int) -> str:
    # the partial output goes first: on a full disk that is what frees room for the record
    shutil.rmtree(out, ignore_errors=True)
    for attempt in range(3):
        try:
            store.finish(job["id"], "failed", error=message, exit_code=exit_code)
            return "failed"
        except sqlite3.OperationalError as exc:
            log.error("job %s: could not record its failure (%s)", job["id"], exc)
            time.sleep(0.5 * (attempt + 1))
    return "running"  # the supervisor's timeout ends it


def run_job(cfg: ServiceConfig, store: JobStore, job: dict, parent_pid: int) -> str:
    """Bake one claimed job; returns its final state."""
    job_dir = cfg.job_dir(job["id"])
    job_dir.mkdir(parents=True, exist_ok=True)
    clean_partials(job_dir)
    with job_tempdir(job_dir):
        return _run_job(cfg, store, job, parent_pid, job_dir)


def _run_job(cfg: ServiceConfig, store: JobStore, job: dict, parent_pid: int,
             job_dir: Path) -> str:
    from ..pipeline import bake

    out = job_dir / "out"
    progress = _Progress(store, job["id"], parent_pid)
    t0 = time.perf_counter()
    try:
        progress.set("load", 0.0, force=True)
        opts = job_options(cfg, json.loads(job["options"]))
        scene = resolve_scene(cfg, job)
        shutil.rmtree(out, ignore_errors=True)  # a killed attempt's output: this job's own
        baker = LimitedBaker(cfg, opts)
        try:
            report = bake(scene, out, opts, page_baker=baker, progress=progress, gl=baker.gl)
        except PageLimitError as exc:  # the layout's own refusal, at this service's limit
            raise LimitError(f"the layout needs {exc.pages} atlas pages; this service "
                             f"allows at most {exc.limit} (raise atlas_size or texel_size)"
                             ) from None
        progress.set("zip", 0.95, force=True)
        names = zip_output(out, job_dir / "result.zip")
        at = report.get("atlases", {})
        result = {"pages": at.get("count"), "files": names, "outputs": report.get("outputs"),
                  "renderer": report.get("renderer"), "timings_s": report.get("timings_s"),
                  "utilisation": at.get("utilisation_overall"),
                  "triangles": (report.get("input") or {}).get("triangles"),
                  "zip_bytes": (job_dir / "result.zip").stat().st_size,
                  "wall_s": time.perf_counter() - t0}
        # the folder holds its input and result alone before the job is called done (a
        # client, or a test, may look the moment it is)
        shutil.rmtree(out, ignore_errors=True)
        shutil.rmtree(job_dir / "tmp", ignore_errors=True)  # job_tempdir's, nothing uses it
        if store.finish(job["id"], "done", result=result):
            store.add_bytes(job["id"], result["zip_bytes"])
            return "done"
        (job_dir / "result.zip").unlink(missing_ok=True)  # cancelled meanwhile
        return store.get(job["id"])["state"]
    except _Cancelled:
        shutil.rmtree(out, ignore_errors=True)
        return store.get(job["id"])["state"]
    except Exception as exc:  # noqa: BLE001 - recorded, the worker goes on
        (job_dir / "result.zip").unlink(missing_ok=True)
        if _disk_full(exc):
            log.error("job %s: disk full: %s", job["id"], exc)
            return _record_failure(cfg, store, job, out, DISK_FULL, OutputWriteError.exit_code)
        if isinstance(exc, GpubakeError):
            return _record_failure(cfg, store, job, out, clean_message(cfg, job, str(exc)),
                                   exc.exit_code)
        log.error("job %s: %s", job["id"], traceback.format_exc())
        return _record_failure(cfg, store, job, out, clean_message(
            cfg, job, f"internal error: {type(exc).__name__}: {exc}"), 1)


def apply_lp_num_threads(environ, suggested: int | None) -> None:
    """llvmpipe's thread count: LP_NUM_THREADS as the user set it, else the worker's
    share of the cores (N workers do not each start one thread per core)."""
    if suggested and "LP_NUM_THREADS" not in environ:
        environ["LP_NUM_THREADS"] = str(int(suggested))


def worker_main(cfg_dict: dict, slot: int, parent_pid: int) -> None:
    """Entry point of a worker process."""
    from ..memory import tune_process_memory

    tune_process_memory()
    die_with_parent(parent_pid)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the service stops its workers itself
    cfg = ServiceConfig.from_dict(cfg_dict)
    apply_lp_num_threads(os.environ, cfg_dict.get("_lp_num_threads"))
    logging.basicConfig(level=logging.INFO, format=f"gpubake worker {slot}: %(message)s")
    store = JobStore(cfg.db_path)
    pid = os.getpid()
    try:
        from ..gl.session import shared_session

        gl = shared_session(cfg.gl_backend, cfg.device)  # this process's, for its life
        store.worker_status(slot, pid, renderer=gl.renderer)
    except Exception as exc:  # noqa: BLE001 - shown by /health
        store.worker_status(slot, pid, error=f"{type(exc).__name__}: {exc}")
        log.error("no OpenGL context: %s", exc)
        sys.exit(3)
    last_beat = 0.0
    while True:
        if os.getppid() != parent_pid:
            os._exit(0)
        job = store.claim(slot, pid)
        if job is None:
            now = time.monotonic()
            if now - last_beat > 2.0:
                store.heartbeat(slot, pid)
                last_beat = now
            time.sleep(cfg.poll_s)
            continue
        try:
            state = run_job(cfg, store, job, parent_pid)
            log.info("job %s %s", job["id"], state)
        finally:
            store.worker_idle(slot, pid)


class WorkerPool:
    """Starts ``cfg.workers`` worker processes and supervises them (a thread)."""

    def __init__(self, cfg: ServiceConfig, store: JobStore) -> None:
        self.cfg = cfg
        self.store = store
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._procs: dict[int, mp.Process] = {}
        self._started: dict[int, float] = {}
        self._fails: dict[int, int] = {}
        self._not_before: dict[int, float] = {}
        self._killed: set[int] = set()
        self._ctx = mp.get_context("spawn")
        self._cfg_dict = cfg.to_dict()
        cores = os.cpu_count() or 1
        self._cfg_dict["_lp_num_threads"] = max(1, cores // max(cfg.workers, 1))
        self.ready = threading.Event()

    def start(self) -> None:
        # workers are spawned by the supervisor thread: PR_SET_PDEATHSIG is tied to the
        # thread that forked, and this one lives as long as the pool
        self._thread = threading.Thread(target=self._run, name="gpubake-supervisor",
                                        daemon=True)
        self._thread.start()
        self.ready.wait(30)

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(30)

    def pids(self) -> list[int]:
        return [p.pid for p in self._procs.values() if p.pid and p.is_alive()]

    def alive(self) -> int:
        return sum(1 for p in self._procs.values() if p.is_alive())

    # ------------------------------------------------------------ supervisor thread
    def _spawn(self, slot: int) -> None:
        p = self._ctx.Process(target=worker_main, args=(self._cfg_dict, slot, os.getpid()),
                              name=f"gpubake-worker-{slot}", daemon=False)
        with main_not_reimported():  # a serving script is not run again in the worker
            p.start()
        self.store.worker_started(slot, p.pid)
        self._procs[slot] = p
        self._started[slot] = time.monotonic()

    def _run(self) -> None:
        try:
            for slot in range(self.cfg.workers):
                self._spawn(slot)
        finally:
            self.ready.set()
        while not self._stop.wait(0.2):
            try:
                self._check_workers()
                self._enforce()
            except Exception:  # noqa: BLE001 - the supervisor must keep going
                log.error("supervisor: %s", traceback.format_exc())
        self._shutdown()

    def _worker_rows(self) -> dict[int, dict]:
        return {w["slot"]: w for w in self.store.workers()}

    def _check_workers(self) -> None:
        rows = self._worker_rows()
        now = time.monotonic()
        for slot in range(self.cfg.workers):
            p = self._procs.get(slot)
            if p is not None and p.is_alive():
                continue
            if p is not None:
                code = p.exitcode
                p.join(0)
                row = rows.get(slot) or {}
                if row.get("job"):
                    why = (f"worker process died (signal {-code})" if code and code < 0
                           else f"worker process exited with code {code}")
                    state = self.store.requeue(row["job"], why, self.cfg.max_attempts)
                    log.warning("job %s: %s; %s", row["job"], why, state)
                lived = now - self._started.get(slot, now)
                early = lived < 10 and slot not in self._killed
                self._fails[slot] = self._fails.get(slot, 0) + 1 if early else 0
                self._killed.discard(slot)
                self._not_before[slot] = now + min(30.0, 0.5 * 2 ** self._fails[slot]) \
                    if self._fails[slot] else now
                self._procs.pop(slot, None)
            if now >= self._not_before.get(slot, 0.0):
                self._spawn(slot)

    def _kill(self, slot: int, why: str) -> None:
        p = self._procs.get(slot)
        if p is not None and p.is_alive():
            log.warning("killing worker %d: %s", slot, why)
            self._killed.add(slot)
            p.kill()
            p.join(5)

    def _enforce(self) -> None:
        now = time.time()
        for slot, row in self._worker_rows().items():
            job_id = row.get("job")
            if not job_id:
                continue
            job = self.store.get(job_id)
            if job is None:
                continue
            if job["state"] == "running" and job["deadline"] and now > job["deadline"]:
                # kill first, so that the job reads failed only once its folder is clean
                self._kill(slot, f"job {job_id} timed out")
                self._after_kill(slot, job_id)
                self.store.finish(job_id, "failed", exit_code=LimitError.exit_code,
                                  error=f"timed out after {job['timeout_s']:g} s")
            elif job["state"] in ("cancelled", "failed") and job["finished"] and \
                    now - job["finished"] > 2.0:
                # the worker did not notice (a long step without progress): stop it
                self._kill(slot, f"job {job_id} is {job['state']}")
                self._after_kill(slot, job_id)

    def _after_kill(self, slot: int, job_id: str) -> None:
        p = self._procs.get(slot)
        if p is not None and not p.is_alive():
            self.store.worker_idle(slot, p.pid)
        clean_partials(self.cfg.job_dir(job_id))
        shutil.rmtree(self.cfg.job_dir(job_id) / "out", ignore_errors=True)

    def _shutdown(self) -> None:
        rows = self._worker_rows()
        for p in self._procs.values():
            if p.is_alive():
                p.kill()
        for slot, p in self._procs.items():
            p.join(10)
            job = (rows.get(slot) or {}).get("job")
            if job:  # the next service resumes it
                self.store.release(job)
            self.store.forget_worker(slot)
        self._procs.clear()
