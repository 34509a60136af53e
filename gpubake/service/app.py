"""The HTTP API (FastAPI; OpenAPI docs at ``/docs``, schema at ``/openapi.json``).

    POST   /jobs               submit: multipart ``file`` (.glb, self-contained .gltf, or
                               .zip of a .gltf and its files) or ``scene`` (a name under
                               the input root); optional ``options`` (JSON object) and
                               ``timeout_s``
    GET    /jobs               list (newest first; ?state=, ?limit=, ?offset=)
    GET    /jobs/{id}          status, progress, error, result summary
    GET    /jobs/{id}/result   the output folder as a zip
    POST   /jobs/{id}/cancel   cancel a queued or running job
    DELETE /jobs/{id}          forget a finished job and its files
    GET    /health             liveness, workers, queue (no token needed)

Every endpoint but /health (and the docs) needs ``Authorization: Bearer TOKEN``.
Errors are JSON ``{"error": {"status": N, "message": "..."}}``, never a traceback.
"""

import fcntl
import hmac
import json
import logging
import os
import re
import shutil
import signal
import stat
import uuid
import zipfile
from contextlib import asynccontextmanager
from pathlib import Path, PurePosixPath
from typing import Annotated, Any

from fastapi import Depends, FastAPI, File, Form, Query, Request, UploadFile
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse, Response
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from pydantic import BaseModel
from starlette.exceptions import HTTPException as StarletteHTTPException

from .. import __version__
from ..errors import GpubakeError, OptionError
from .config import LimitError, ServiceConfig, job_options
from .db import STATES, JobStore
from .worker import WorkerPool, clean_message

log = logging.getLogger("gpubake.service")

_ID = re.compile(r"^[0-9a-f]{32}$")
_UPLOAD_SUFFIXES = (".glb", ".gltf", ".zip")
_MAX_ZIP_MEMBERS = 1000
_ZIP_EXPANSION = 4  # a zip may unpack to at most 4 x the upload limit


# ---------------------------------------------------------------- response models (docs)
class JobError(BaseModel):
    message: str
    exit_code: int | None = None


class Job(BaseModel):
    id: str
    state: str
    scene: str
    source: str
    created: float
    started: float | None = None
    finished: float | None = None
    progress: float
    stage: str | None = None
    attempts: int
    timeout_s: float
    options: dict[str, Any]
    error: JobError | None = None
    result: dict[str, Any] | None = None
    links: dict[str, str]


class JobList(BaseModel):
    jobs: list[Job]
    counts: dict[str, int]


class Health(BaseModel):
    status: str
    version: str
    workers: int
    workers_alive: int
    workers_ready: int
    queued: int
    running: int


class ErrorBody(BaseModel):
    status: int
    message: str
    exit_code: int | None = None


class ErrorResponse(BaseModel):
    error: ErrorBody


def _job_json(row: dict) -> dict:
    jid = row["id"]
    links = {"self": f"/jobs/{jid}"}
    if row["state"] == "done":
        links["result"] = f"/jobs/{jid}/result"
    if row["state"] in ("queued", "running"):
        links["cancel"] = f"/jobs/{jid}/cancel"
    return {
        "id": jid, "state": row["state"], "scene": row["scene"], "source": row["source"],
        "created": row["created"], "started": row["started"], "finished": row["finished"],
        "progress": row["progress"], "stage": row["stage"], "attempts": row["attempts"],
        "timeout_s": row["timeout_s"], "options": json.loads(row["options"]),
        "error": ({"message": row["error"], "exit_code": row["exit_code"]}
                  if row["error"] else None),
        "result": json.loads(row["result"]) if row["result"] else None,
        "links": links,
    }


def _error(status: int, message: str, exit_code: int | None = None,
           headers: dict | None = None) -> JSONResponse:
    body: dict[str, Any] = {"status": status, "message": message}
    if exit_code is not None:
        body["exit_code"] = exit_code
    return JSONResponse({"error": body}, status_code=status, headers=headers)


class ApiError(StarletteHTTPException):
    def __init__(self, status: int, message: str, exit_code: int | None = None,
                 headers: dict | None = None) -> None:
        super().__init__(status, message, headers)
        self.exit_code = exit_code


# ---------------------------------------------------------------- body size limit
class BodyLimit:
    """Pure ASGI middleware: refuse request bodies over ``max_bytes`` with a JSON 413,
    by Content-Length before reading, or while reading (chunked uploads)."""

    def __init__(self, app, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        message = f"request body is larger than this service's limit of {self.max_bytes:,} bytes"
        for k, v in scope.get("headers", []):
            if k == b"content-length":
                try:
                    n = int(v)
                except ValueError:
                    return await _send_json(send, 400, "bad Content-Length")
                if n > self.max_bytes:
                    return await _send_json(send, 413, message)
        seen = 0
        over = False
        more = True
        replaced = False

        async def limited_receive():
            nonlocal seen, over, more
            msg = await receive()
            if msg["type"] == "http.request":
                seen += len(msg.get("body", b""))
                more = bool(msg.get("more_body"))
                if seen > self.max_bytes:
                    over = True
                    raise ApiError(413, message)
            return msg

        async def refuse():
            # read (and drop) a bounded rest of the body first, so that a client still
            # sending gets the answer instead of a reset connection
            nonlocal replaced, more
            replaced = True
            drained = 0
            while more and drained <= self.max_bytes:
                msg = await receive()
                if msg["type"] != "http.request":
                    break
                drained += len(msg.get("body", b""))
                more = bool(msg.get("more_body"))
            await _send_json(send, 413, message)

        async def guarded_send(msg):
            if over:
                if not replaced:
                    await refuse()
                return
            await send(msg)

        try:
            await self.app(scope, limited_receive, guarded_send)
        except ApiError:
            if over and not replaced:
                await refuse()
            elif not over:
                raise


async def _send_json(send, status: int, message: str) -> None:
    body = json.dumps({"error": {"status": status, "message": message}}).encode()
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"),
                            (b"content-length", str(len(body)).encode()),
                            (b"connection", b"close")]})
    await send({"type": "http.response.body", "body": body})


# ---------------------------------------------------------------- uploads
def _safe_filename(name: str | None) -> str:
    base = PurePosixPath((name or "").replace("\\", "/")).name
    stem, dot, suffix = base.rpartition(".")
    suffix = ("." + suffix.lower()) if dot else ""
    if suffix not in _UPLOAD_SUFFIXES:
        raise ApiError(415, f"upload a .glb, a self-contained .gltf or a .zip of a .gltf and "
                            f"its files (got {base[:80]!r})")
    stem = re.sub(r"[^A-Za-z0-9._-]", "_", stem)[:100].strip("._") or "scene"
    return stem + suffix


def _safe_member(name: str) -> PurePosixPath:
    if "\\" in name or "\x00" in name:
        raise ApiError(422, f"zip member {name[:120]!r}: unsafe name")
    p = PurePosixPath(name)
    if p.is_absolute() or ".." in p.parts or (p.parts and ":" in p.parts[0]):
        raise ApiError(422, f"zip member {name[:120]!r}: absolute or '..' names are refused")
    return p


def _extract_zip(src: Path, dest: Path, limit: int) -> Path:
    """Unpack an uploaded zip safely; returns its one .gltf/.glb scene."""
    try:
        z = zipfile.ZipFile(src)
    except (zipfile.BadZipFile, OSError) as exc:
        raise ApiError(422, f"not a readable zip: {exc}") from None
    total = 0
    scenes: list[Path] = []
    with z:
        infos = z.infolist()
        if len(infos) > _MAX_ZIP_MEMBERS:
            raise ApiError(422, f"the zip has {len(infos)} members; at most {_MAX_ZIP_MEMBERS}")
        for info in infos:
            rel = _safe_member(info.filename)
            mode = info.external_attr >> 16
            if stat.S_ISLNK(mode):
                raise ApiError(422, f"zip member {info.filename!r}: links are refused")
            if info.is_dir() or not rel.parts:
                continue
            target = dest.joinpath(*rel.parts)
            if dest.resolve() not in target.resolve().parents:
                raise ApiError(422, f"zip member {info.filename!r} escapes the upload")
            target.parent.mkdir(parents=True, exist_ok=True)
            try:
                with z.open(info) as fin, open(target, "wb") as fout:
                    while True:
                        chunk = fin.read(1 << 20)
                        if not chunk:
                            break
                        total += len(chunk)
                        if total > limit:
                            raise ApiError(413, f"the zip unpacks to more than {limit:,} bytes")
                        fout.write(chunk)
            except (zipfile.BadZipFile, zipfile.LargeZipFile, OSError, EOFError,
                    RuntimeError, NotImplementedError) as exc:
                raise ApiError(422, f"zip member {info.filename!r}: {exc}") from None
            if target.suffix.lower() in (".gltf", ".glb"):
                scenes.append(target)
    if len(scenes) != 1:
        raise ApiError(422, f"the zip must hold exactly one .gltf or .glb scene, it holds "
                            f"{len(scenes)}")
    return scenes[0]


def _root_scene(cfg: ServiceConfig, name: str) -> tuple[Path, str]:
    """A scene named under the input root: (path, its relative POSIX name)."""
    if cfg.input_root is None:
        raise ApiError(400, "this service has no input root (start it with --input-root); "
                            "upload the scene instead")
    if not name or "\\" in name or "\x00" in name or len(name) > 1000:
        raise ApiError(422, "scene: give a relative path under the input root")
    rel = PurePosixPath(name)
    if rel.is_absolute() or ".." in rel.parts or (rel.parts and ":" in rel.parts[0]):
        raise ApiError(422, f"scene {name!r}: absolute paths and '..' are refused")
    if rel.suffix.lower() not in (".glb", ".gltf"):
        raise ApiError(422, f"scene {name!r}: not a .glb or .gltf")
    root = cfg.input_root.resolve()
    path = (root / rel).resolve()
    if root not in path.parents:
        raise ApiError(422, f"scene {name!r} resolves outside the input root")
    if not path.is_file():
        raise ApiError(404, f"scene {name!r} not found under the input root")
    return path, path.relative_to(root).as_posix()


# ---------------------------------------------------------------- the application
def create_app(cfg: ServiceConfig, start_workers: bool = True) -> FastAPI:
    store = JobStore(cfg.db_path)
    pool = WorkerPool(cfg, store)

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        cfg.jobs_dir.mkdir(parents=True, exist_ok=True)
        n = store.recover()
        if n:
            log.info("resuming %d job(s) left running", n)
        if start_workers:
            pool.start()
        yield
        pool.stop()

    app = FastAPI(
        title="gpubake", version=__version__, lifespan=lifespan,
        description="Bake per-vertex illuminance glTF scenes into tone-mapped texture "
                    "atlases + VRML/X3D/glTF. Submit a job, poll it, download the zip. "
                    "Send `Authorization: Bearer TOKEN`.",
        responses={401: {"model": ErrorResponse}, 422: {"model": ErrorResponse}})
    app.state.store = store
    app.state.pool = pool
    app.state.cfg = cfg
    app.add_middleware(BodyLimit, max_bytes=cfg.max_upload_bytes)

    bearer = HTTPBearer(auto_error=False, description="the service's token")

    def auth(creds: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)]) -> None:
        if cfg.token is None:
            return
        if creds is None or not hmac.compare_digest(creds.credentials.encode(),
                                                    cfg.token.encode()):
            raise ApiError(401, "missing or wrong bearer token",
                           headers={"WWW-Authenticate": "Bearer"})

    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, exc: StarletteHTTPException):
        msg = exc.detail if isinstance(exc.detail, str) else json.dumps(exc.detail)
        return _error(exc.status_code, msg, getattr(exc, "exit_code", None),
                      getattr(exc, "headers", None))

    @app.exception_handler(RequestValidationError)
    async def validation_error(request: Request, exc: RequestValidationError):
        parts = []
        for e in exc.errors()[:5]:
            loc = ".".join(str(x) for x in e.get("loc", ()) if x != "body")
            parts.append(f"{loc}: {e.get('msg', 'invalid')}" if loc else str(e.get("msg")))
        return _error(422, "invalid request: " + "; ".join(parts))

    @app.exception_handler(Exception)
    async def internal_error(request: Request, exc: Exception):
        log.error("internal error on %s %s", request.method, request.url.path, exc_info=exc)
        return _error(500, "internal server error (see the service log)")

    def get_job(job_id: str) -> dict:
        row = store.get(job_id) if _ID.match(job_id) else None
        if row is None:
            raise ApiError(404, f"no job {job_id[:64]!r}")
        return row

    @app.get("/health", response_model=Health, tags=["service"])
    def health() -> dict:
        counts = store.counts()
        rows = store.workers()
        ready = sum(1 for w in rows if w.get("renderer"))
        alive = pool.alive() if start_workers else 0
        ok = ready > 0 or not start_workers
        return {"status": "ok" if ok else "starting" if not any(
            w.get("error") for w in rows) else "degraded",
            "version": __version__, "workers": cfg.workers, "workers_alive": alive,
            "workers_ready": ready, "queued": counts["queued"], "running": counts["running"]}

    @app.post("/jobs", status_code=201, response_model=Job, tags=["jobs"],
              dependencies=[Depends(auth)],
              responses={413: {"model": ErrorResponse}, 415: {"model": ErrorResponse},
                         429: {"model": ErrorResponse}})
    def submit(
        response: Response,
        file: Annotated[UploadFile | None, File(description=".glb, .gltf or .zip")] = None,
        scene: Annotated[str | None, Form(description="a scene under the input root")] = None,
        options: Annotated[str | None, Form(description='JSON, e.g. {"atlas_size": 1024, '
                                                        '"format": "vrml,gltf"}')] = None,
        timeout_s: Annotated[float | None, Form(description="at most the service's")] = None,
    ) -> dict:
        if (file is None) == (scene is None):
            raise ApiError(422, "give either 'file' (an upload) or 'scene' (a name under the "
                                "input root)")
        try:
            overrides = json.loads(options) if options else {}
        except json.JSONDecodeError as exc:
            raise ApiError(422, f"options: not JSON: {exc}") from None
        if not isinstance(overrides, dict):
            raise ApiError(422, "options: expected a JSON object")
        try:
            job_options(cfg, overrides)
        except (OptionError, LimitError) as exc:
            raise ApiError(422, f"options: {exc}", exc.exit_code) from None
        timeout = cfg.job_timeout_s if timeout_s is None else timeout_s
        if not 0 < timeout <= cfg.job_timeout_s:
            raise ApiError(422, f"timeout_s must be in (0, {cfg.job_timeout_s:g}]")
        if store.active_count() >= cfg.max_active_jobs:
            raise ApiError(429, f"{cfg.max_active_jobs} jobs are queued or running; "
                                "try again later", headers={"Retry-After": "10"})
        job_id = uuid.uuid4().hex
        job_dir = cfg.job_dir(job_id)
        try:
            if file is not None:
                name = _safe_filename(file.filename)
                inp = job_dir / "input"
                inp.mkdir(parents=True)
                upload = inp / name
                n = 0
                with open(upload, "wb") as f:
                    while chunk := file.file.read(1 << 20):
                        n += len(chunk)
                        if n > cfg.max_upload_bytes:
                            raise ApiError(413, "upload larger than this service's limit of "
                                                f"{cfg.max_upload_bytes:,} bytes")
                        f.write(chunk)
                if upload.suffix == ".zip":
                    zdir = inp / "zip"
                    zdir.mkdir()
                    path = _extract_zip(upload, zdir, _ZIP_EXPANSION * cfg.max_upload_bytes)
                    upload.unlink()
                else:
                    path = upload
                scene_name = path.relative_to(inp).as_posix()
                scene_path = path.relative_to(cfg.data_dir).as_posix()
                source = "upload"
            else:
                path, scene_name = _root_scene(cfg, scene)
                scene_path = scene_name
                source = "root"
            _check_scene(cfg, path, job_id)
            row = store.create(job_id, scene_name, scene_path, source, overrides, timeout)
        except BaseException:
            shutil.rmtree(job_dir, ignore_errors=True)
            raise
        response.headers["Location"] = f"/jobs/{job_id}"
        return _job_json(row)

    def _check_scene(cfg: ServiceConfig, path: Path, job_id: str) -> None:
        from ..exchange.preflight import preflight

        try:
            pf = preflight(path, strict=True)
        except GpubakeError as exc:
            raise ApiError(422, clean_message(cfg, {"id": job_id}, str(exc)),
                           exc.exit_code) from None
        if pf.triangles > cfg.max_triangles:
            raise ApiError(413, f"the scene has {pf.triangles:,} triangles; this service "
                                f"accepts at most {cfg.max_triangles:,}", LimitError.exit_code)
        if pf.node_instances > cfg.max_node_instances:
            raise ApiError(413, f"the scene graph has {pf.node_instances:,} node instances; "
                                f"this service accepts at most {cfg.max_node_instances:,}",
                           LimitError.exit_code)
        for i, wh in enumerate(pf.image_sizes):
            if wh and wh[0] * wh[1] > cfg.max_texture_pixels:
                raise ApiError(413, f"image {i} is {wh[0]} x {wh[1]} pixels; this service "
                                    f"accepts at most {cfg.max_texture_pixels:,} pixels",
                               LimitError.exit_code)

    @app.get("/jobs", response_model=JobList, tags=["jobs"], dependencies=[Depends(auth)])
    def list_jobs(state: Annotated[str | None, Query(description=", ".join(STATES))] = None,
                  limit: Annotated[int, Query(ge=1, le=1000)] = 100,
                  offset: Annotated[int, Query(ge=0)] = 0) -> dict:
        if state is not None and state not in STATES:
            raise ApiError(422, f"state must be one of {', '.join(STATES)}")
        return {"jobs": [_job_json(r) for r in store.list(state, limit, offset)],
                "counts": store.counts()}

    @app.get("/jobs/{job_id}", response_model=Job, tags=["jobs"],
             dependencies=[Depends(auth)], responses={404: {"model": ErrorResponse}})
    def job_status(job_id: str) -> dict:
        return _job_json(get_job(job_id))

    @app.get("/jobs/{job_id}/result", tags=["jobs"], dependencies=[Depends(auth)],
             response_class=FileResponse,
             responses={200: {"content": {"application/zip": {}}},
                        404: {"model": ErrorResponse}, 409: {"model": ErrorResponse}})
    def job_result(job_id: str):
        row = get_job(job_id)
        if row["state"] != "done":
            raise ApiError(409, f"job {job_id} is {row['state']}, no result to download")
        path = cfg.job_dir(job_id) / "result.zip"
        if not path.is_file():
            raise ApiError(410, f"job {job_id}'s result is gone from the data folder")
        stem = re.sub(r"[^A-Za-z0-9._-]", "_", PurePosixPath(row["scene"]).stem)[:80]
        return FileResponse(path, media_type="application/zip",
                            filename=f"{stem or 'scene'}-{job_id[:8]}.zip")

    @app.post("/jobs/{job_id}/cancel", response_model=Job, tags=["jobs"],
              dependencies=[Depends(auth)],
              responses={404: {"model": ErrorResponse}, 409: {"model": ErrorResponse}})
    def cancel(job_id: str) -> dict:
        get_job(job_id)
        if not store.cancel(job_id):
            raise ApiError(409, f"job {job_id} is already {store.get(job_id)['state']}")
        return _job_json(store.get(job_id))

    @app.delete("/jobs/{job_id}", status_code=204, tags=["jobs"], dependencies=[Depends(auth)],
                responses={404: {"model": ErrorResponse}, 409: {"model": ErrorResponse}})
    def delete(job_id: str) -> Response:
        row = get_job(job_id)
        if not store.delete(job_id):
            raise ApiError(409, f"job {job_id} is {row['state']}; cancel it first")
        shutil.rmtree(cfg.job_dir(job_id), ignore_errors=True)
        return Response(status_code=204)

    return app


# ---------------------------------------------------------------- running it
class _DataLock:
    """One service per data folder (an flock held for the service's life)."""

    def __init__(self, data_dir: Path) -> None:
        data_dir.mkdir(parents=True, exist_ok=True)
        self.f = open(data_dir / "service.lock", "a+")  # noqa: SIM115 - held until exit
        try:
            fcntl.flock(self.f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self.f.close()
            raise OptionError(f"another gpubake serve is using {data_dir}") from None
        self.f.seek(0)
        self.f.truncate()
        self.f.write(str(os.getpid()))
        self.f.flush()


def serve(cfg: ServiceConfig, host: str = "127.0.0.1", port: int = 8000,
          log_level: str = "info") -> None:
    """Run the service until SIGINT/SIGTERM (workers are stopped, running jobs re-queued)."""
    try:
        import uvicorn
    except ImportError:
        raise OptionError("gpubake serve needs: pip install 'gpubake[service]'") from None
    lock = _DataLock(cfg.data_dir)
    logging.basicConfig(level=getattr(logging, log_level.upper(), logging.INFO),
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    if cfg.token is None:
        log.warning("running WITHOUT authentication (--insecure-local) on %s", host)
    app = create_app(cfg)

    def stopped(signum, frame):  # uvicorn re-raises SIGTERM after its graceful shutdown
        raise SystemExit(0)

    signal.signal(signal.SIGTERM, stopped)
    try:
        uvicorn.run(app, host=host, port=port, log_level=log_level, server_header=False,
                    limit_concurrency=256, timeout_keep_alive=10)
    finally:
        lock.f.close()
