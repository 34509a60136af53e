"""Scale-out on Dask distributed: ``gpubake bake --dask ADDR`` and ``batch --dask ADDR``.

* ``bake --dask``: the client loads the scene and makes the layout; the pages
  are baked on the workers (a sliding window of ``2 x workers`` pages in
  flight) and gathered back into the ordinary pipeline, which tone-maps,
  packs and exports locally. The output is byte-identical to a local bake
  (only report.json's timings and renderer differ).
* ``batch --dask``: one task per scene. The client ships the scene file and
  the files it references to a worker, the worker bakes into a temporary
  folder and returns the files, and the client writes them into the output
  folder under a temporary name and renames it into place: no shared file
  system is needed, and outputs are never half-written.

Every worker process keeps one OpenGL context
(:func:`gpubake.gl.session.shared_session`), created and used on one dedicated
thread (GL contexts are current per thread; Dask may run tasks on any thread
of its pool). Workers need gpubake installed, Mesa (or a GPU) as for a local
bake, and ``distributed`` (``pip install 'gpubake[dask]'``).
"""

from __future__ import annotations

import concurrent.futures as cf
import json
import math
import multiprocessing
import os
import shutil
import tempfile
import threading
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path, PurePosixPath
from typing import Any

from .errors import GLUnavailableError, GpubakeError, OptionError
from .options import GENERATED

# ---------------------------------------------------------------- worker side
_GL_LOCK = threading.Lock()
_GL_POOL: cf.ThreadPoolExecutor | None = None
_BAKERS: dict[str, Any] = {}  # scene token -> GLBaker (the last few scenes)
_MAX_BAKERS = 2
PAGES_BAKED = [0]  # pages this worker process baked (for tests and monitoring)


def pages_baked() -> int:
    return PAGES_BAKED[0]


def _gl_pool() -> cf.ThreadPoolExecutor:
    global _GL_POOL
    with _GL_LOCK:
        if _GL_POOL is None:
            _GL_POOL = cf.ThreadPoolExecutor(max_workers=1, thread_name_prefix="gpubake-gl")
        return _GL_POOL


def in_gl_thread(fn, *args, **kwargs):
    """Run ``fn`` on this process's one GL thread (where its context is current)."""
    return _gl_pool().submit(fn, *args, **kwargs).result()


def _session(gl_backend: str, device: int | None):
    """This worker process's GL session (created once, on the GL thread; the worker
    process owns it for its life)."""
    from .gl.session import shared_session
    from .memory import tune_process_memory

    tune_process_memory()  # this worker bakes page after page (gpubake.memory)
    return shared_session(gl_backend, device)


def _session_for(opts):
    """The worker's GL session for ``opts`` (None for the reference backend)."""
    return _session(opts.gl_backend, opts.device) if opts.backend != "reference" else None


def _worker_renderer(gl_backend: str, device: int | None) -> str:
    def probe():
        try:
            return _session(gl_backend, device).renderer
        except GpubakeError as exc:
            return f"error: {exc}"

    return in_gl_thread(probe)


@dataclass(frozen=True)
class _SceneShading:
    """What a worker needs besides each page's faces (scattered once per scene)."""

    token: str
    materials: tuple
    textures: tuple


def _page_task(shading: _SceneShading, index: int, size: tuple[int, int], faces,
               first_face: int, opts):
    """Bake one page with the same baker a local bake uses (pipeline.make_baker)."""

    def work():
        from types import SimpleNamespace

        from .pipeline import make_baker

        bake = _BAKERS.get(shading.token)
        if bake is None:
            gl = _session_for(opts)
            bake, _ = make_baker(SimpleNamespace(materials=shading.materials,
                                                 textures=shading.textures), opts, gl)
            while len(_BAKERS) >= _MAX_BAKERS:
                _BAKERS.pop(next(iter(_BAKERS)))
            _BAKERS[shading.token] = bake
        page = bake(index, size, faces, first_face)
        PAGES_BAKED[0] += 1
        return page

    return in_gl_thread(work)


@contextmanager
def _allow_children():
    """Dask workers are daemonic processes by default, and daemonic processes may not
    start children; the layout's xatlas pool needs one (shut down before it returns)."""
    proc = multiprocessing.current_process()
    daemon = proc._config.get("daemon")
    if daemon:
        proc._config["daemon"] = False
    try:
        yield
    finally:
        if daemon:
            proc._config["daemon"] = daemon


def _safe_rel(name: str) -> PurePosixPath:
    p = PurePosixPath(name)
    if p.is_absolute() or not p.parts or ".." in p.parts or "\\" in name:
        raise OptionError(f"refusing file name {name!r}")
    return p


def _scene_task(payload: dict) -> dict:
    """Bake one scene shipped as bytes; return the output folder's files as bytes."""
    from .pipeline import bake

    t0 = time.perf_counter()
    tmp = Path(tempfile.mkdtemp(prefix="gpubake-dask-"))
    try:
        src = tmp / "in"
        for rel, data in payload["files"].items():
            target = src / _safe_rel(rel)
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(data)
        out = tmp / "out"
        opts = payload["opts"]
        if payload.get("table"):  # the client's table, shipped: read from here
            opts = replace(opts, false_color=str(src / _safe_rel(payload["table"])))

        def work():
            gl = _session_for(opts)
            with _allow_children():
                return bake(src / _safe_rel(payload["scene"]), out, opts, gl=gl,
                            extra_report=payload.get("extra_report"))

        try:
            report = in_gl_thread(work)
        except Exception as exc:  # noqa: BLE001 - reported per scene
            msg = str(exc).replace(str(src), payload.get("origin", "."))
            if isinstance(exc, GpubakeError):
                return {"error": msg, "exit_code": exc.exit_code,
                        "wall_s": time.perf_counter() - t0}
            return {"error": f"internal error: {type(exc).__name__}: {msg}", "exit_code": 1,
                    "wall_s": time.perf_counter() - t0}
        files = {p.relative_to(out).as_posix(): p.read_bytes()
                 for p in sorted(out.rglob("*")) if p.is_file()}
        return {"report": report, "files": files}
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


# ---------------------------------------------------------------- client side
def connect(address: str):
    """A ``distributed.Client`` for ``address`` (clear errors when Dask is missing/down;
    $GPUBAKE_DASK_TIMEOUT seconds to connect, default 30)."""
    if not isinstance(address, str) or not address.strip():
        raise OptionError("--dask needs the scheduler's address, e.g. tcp://scheduler:8786")
    raw = os.environ.get("GPUBAKE_DASK_TIMEOUT", "30")
    try:
        timeout = float(raw)
    except ValueError:
        timeout = math.nan
    if not (math.isfinite(timeout) and timeout > 0):
        raise OptionError(f"GPUBAKE_DASK_TIMEOUT={raw!r}: expected the seconds to wait for the "
                          "scheduler (a number > 0)")
    try:
        from distributed import Client
    except ImportError:
        raise OptionError("--dask needs the 'distributed' package: "
                          "pip install 'gpubake[dask]'") from None
    try:
        return Client(address, timeout=timeout)
    except (ValueError, TypeError) as exc:  # the address (no port, a protocol not here)
        raise OptionError(f"--dask {address}: not a scheduler address ({exc}); e.g. "
                          "tcp://scheduler:8786") from None
    except (OSError, TimeoutError) as exc:
        raise OptionError(f"cannot reach the Dask scheduler at {address}: {exc}") from None


class DaskPageBaker:
    """A pipeline ``page_baker`` that bakes the pages on Dask workers.

    ``prepare(scene, layout)`` (called before the pages of each layout are baked)
    scatters the materials and textures to the workers once per scene and submits
    the layout's first pages; each call returns its page, keeping ``window``
    pages in flight. A call for a page that was not prefetched is submitted as is.
    """

    def __init__(self, client, opts, window: int | None = None) -> None:
        self.client = client
        self.opts = opts
        if opts.backend == "reference":
            info = dict.fromkeys(client.scheduler_info().get("workers", {}),
                                 "numpy-reference (float64)")
        else:
            info = client.run(_worker_renderer, opts.gl_backend, opts.device)
        bad = {w: r for w, r in info.items() if r.startswith("error:")}
        if bad or not info:
            raise GLUnavailableError("Dask workers have no OpenGL context: " + ("; ".join(
                f"{w}: {r}" for w, r in bad.items()) if bad else "no workers"))
        self.workers = len(info)
        self.renderer = f"dask ({len(info)} workers): " + "; ".join(sorted(set(info.values())))
        self.window = window or 2 * self.workers
        self._futures: dict[int, tuple[tuple, Any]] = {}
        self._scene = None
        self._layout = None
        self._shading = None
        self._next = 0

    def prepare(self, scene, layout, opts=None) -> None:
        if self._layout is layout:
            return  # already prepared (idempotent)
        if self._scene is not scene:
            shading = _SceneShading(uuid.uuid4().hex, scene.materials, scene.textures)
            self._shading = self.client.scatter(shading, broadcast=True, hash=False)
            self._scene = scene
        self.close()
        self._layout = layout
        self._next = 0
        self._fill()

    def _submit(self, p: int, size, faces, first_face: int):
        faces = self.client.scatter(faces, hash=False)  # data, not task graph
        return self.client.submit(
            _page_task, self._shading, p, size, faces, first_face, self.opts,
            key=f"gpubake-page-{uuid.uuid4().hex}", pure=False, priority=-p)

    def _fill(self) -> None:
        from .layout import page_inputs

        layout = self._layout
        while self._next < layout.page_count and len(self._futures) < self.window:
            p = self._next
            inp = page_inputs(self._scene, layout, p)
            size = tuple(int(v) for v in layout.page_sizes[p])
            sig = (size, inp.first, int(inp.faces.xy.shape[0]))
            self._futures[p] = (sig, self._submit(p, size, inp.faces, inp.first))
            self._next += 1

    def __call__(self, index: int, size, faces, first_face: int):
        if self._shading is None:
            raise RuntimeError("DaskPageBaker.prepare(scene, layout) was not called")
        sig = (tuple(int(v) for v in size), int(first_face), int(faces.xy.shape[0]))
        got = self._futures.pop(index, None)
        if got is not None and got[0] == sig:
            fut = got[1]
        else:  # not the page that was prefetched: bake exactly what was asked
            if got is not None:
                got[1].cancel()
            fut = self._submit(index, tuple(size), faces, first_face)
        if self._layout is not None:
            self._fill()
        page = fut.result()
        fut.release()
        return page

    def close(self) -> None:
        for _sig, f in self._futures.values():
            f.cancel()
        self._futures.clear()


def bake_distributed(scene_path, outdir, opts, address: str, *, overwrite: bool = False,
                     extra_report: dict | None = None, client=None) -> dict:
    """Bake one scene with its pages baked on the Dask cluster at ``address`` (the
    colour, pack and export stages run here, as :func:`gpubake.pipeline.bake`)."""
    from .pipeline import bake

    own = client is None
    client = client or connect(address)
    try:
        baker = DaskPageBaker(client, opts)
        try:
            return bake(scene_path, outdir, opts, overwrite=overwrite,
                        extra_report=extra_report, page_baker=baker)
        finally:
            baker.close()
    finally:
        if own:
            client.close()


#: where a shipped false-colour table lands in a worker's copy of the inputs (a name no
#: scene file has: the scene's own files are relative paths below its folder)
_TABLE_DIR = "..gpubake-table"


def _payload(item: dict) -> dict:
    scene = Path(item["scene"])
    base = scene.parent.resolve()
    files = {}
    for f in item["input_files"]:
        p = base / f["file"]
        if p.is_file():
            files[f["file"]] = p.read_bytes()
    opts = replace(item["opts"], quiet=True)
    table = None
    if opts.false_color not in (None, GENERATED):  # the table travels with the scene
        src = Path(opts.false_color)
        try:
            data = src.read_bytes()
        except OSError as exc:
            raise OptionError(f"--false-color {src}: {exc.strerror or exc}") from None
        table = f"{_TABLE_DIR}/{src.name}"
        files[table] = data
    return {"scene": os.path.relpath(scene.resolve(), base).replace(os.sep, "/"),
            "files": files, "opts": opts, "table": table,
            "extra_report": item.get("extra_report"), "origin": str(scene.parent)}


def _write_output(item: dict, result: dict, overwrite: bool) -> None:
    """Write a worker's files into the item's output folder (checked, staged, swapped)."""
    from .outdir import check_target, json_bytes, staged

    outdir = check_target(item["output"], overwrite=overwrite, flag="output",
                          protect=item.get("protect", ()))
    with staged(outdir) as stage:
        for rel, data in result["files"].items():
            target = stage / _safe_rel(rel)
            target.parent.mkdir(parents=True, exist_ok=True)
            if rel == "report.json":
                report = json.loads(data)
                report.setdefault("input", {})["file"] = item["scene"]
                table = item["opts"].false_color
                if table not in (None, GENERATED) and isinstance(report.get("options"), dict):
                    report["options"]["false_color"] = table  # the client's, not the copy
                result["report"] = report
                data = json_bytes(report)
            target.write_bytes(data)


class DaskSceneExecutor:
    """A batch executor (:class:`gpubake.batch.Executor`): one Dask task per scene.

    The client ships the scene file and the files it references to a worker, the
    worker bakes into a temporary folder and returns the files, and the client writes
    them into the output folder (:mod:`gpubake.outdir`): no shared file system."""

    def __init__(self, address: str, client=None) -> None:
        self.address = address
        self.name = f"dask {address}"
        self._own = client is None
        self.client = client or connect(address)

    def run(self, items: list[tuple[int, dict]], stage=None, *, overwrite: bool = False
            ) -> Iterator[tuple[int, dict]]:
        from distributed import as_completed

        if not items:
            return
        client = self.client
        nworkers = max(len(client.scheduler_info().get("workers", {})), 1)
        pending = list(items)
        futs: dict[Any, tuple[int, dict]] = {}
        ac = as_completed()

        def submit_next() -> None:
            i, item = pending.pop(0)
            fut = client.submit(_scene_task, _payload(item), pure=False,
                                key=f"gpubake-scene-{uuid.uuid4().hex}")
            futs[fut] = (i, item)
            ac.add(fut)

        while pending and len(futs) < 2 * nworkers:
            submit_next()
        for fut in ac:
            i, item = futs.pop(fut)
            try:
                result = fut.result()
                if "files" in result:
                    _write_output(item, result, overwrite)
                    result = {"report": result["report"]}
            except Exception as exc:  # noqa: BLE001 - one bad scene fails only itself
                code = exc.exit_code if isinstance(exc, GpubakeError) else 1
                msg = str(exc) if isinstance(exc, GpubakeError) else (
                    f"{type(exc).__name__}: {exc}")
                result = {"error": msg, "exit_code": code}
            fut.release()
            if pending:
                submit_next()
            yield i, result

    def close(self) -> None:
        if self._own:
            self.client.close()


__all__ = ["DaskPageBaker", "DaskSceneExecutor", "bake_distributed", "connect",
           "in_gl_thread"]
