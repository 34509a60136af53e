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

import asyncio
import errno
import fcntl
import hashlib
import hmac
import json
import logging
import os
import re
import shutil
import signal
import sqlite3
import stat
import time
import uuid
import zipfile
from contextlib import asynccontextmanager
from pathlib import Path, PurePosixPath
from typing import Annotated, Any

from fastapi import Depends, FastAPI, File, Form, Header, Query, Request, UploadFile
from fastapi.concurrency import run_in_threadpool
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse, Response, StreamingResponse
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from pydantic import BaseModel
from starlette.exceptions import HTTPException as StarletteHTTPException

from .. import __version__
from ..errors import GpubakeError, OptionError
from .config import LimitError, ServiceConfig, job_options
from .db import FINISHED, STATES, JobStore
from .retention import Janitor, folder_bytes, remove_job, sweep_orphans
from .worker import WorkerPool, clean_message

log = logging.getLogger("gpubake.service")

_ID = re.compile(r"^[0-9a-f]{32}$")
_UPLOAD_SUFFIXES = (".glb", ".gltf", ".zip")
_MAX_ZIP_MEMBERS = 1000
_ZIP_EXPANSION = 4  # a zip may unpack to at most 4 x the upload limit
_MAX_ZIP_DEPTH = 32  # folders a member name may nest
_MAX_ZIP_NAME = 1024  # bytes in a member name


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
    disk_free_bytes: int
    storage_bytes: int
    problems: list[str]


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


async def _send_json(send, status: int, message: str,
                     headers: list[tuple[bytes, bytes]] | None = None) -> None:
    body = json.dumps({"error": {"status": status, "message": message}}).encode()
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"),
                            (b"content-length", str(len(body)).encode()),
                            (b"connection", b"close"), *(headers or [])]})
    await send({"type": "http.response.body", "body": body})


# ---------------------------------------------------------------- authentication
PUBLIC_PATHS = frozenset({"/health", "/docs", "/docs/oauth2-redirect", "/openapi.json",
                          "/redoc"})
AUTH_FAILED = "missing or wrong bearer token"


def token_ok(token: str | None, authorization: bytes | str | None) -> bool:
    """Whether an ``Authorization`` header value carries ``token`` (constant time)."""
    if token is None:
        return True
    if isinstance(authorization, str):
        authorization = authorization.encode("latin-1", "replace")
    scheme, _, cred = (authorization or b"").strip().partition(b" ")
    return scheme.lower() == b"bearer" and hmac.compare_digest(cred.strip(), token.encode())


class TokenGate:
    """Pure ASGI middleware: every path but :data:`PUBLIC_PATHS` needs the bearer token,
    checked on the request headers, before any of the body is read (an unauthenticated
    upload is never spooled anywhere)."""

    def __init__(self, app, token: str | None) -> None:
        self.app = app
        self.token = token

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http" or self.token is None or scope["path"] in PUBLIC_PATHS:
            return await self.app(scope, receive, send)
        auth = next((v for k, v in scope.get("headers", []) if k == b"authorization"), None)
        if not token_ok(self.token, auth):
            return await _send_json(send, 401, AUTH_FAILED, [(b"www-authenticate", b"Bearer")])
        return await self.app(scope, receive, send)


class CatchAll:
    """Pure ASGI middleware: an unexpected exception becomes a JSON 500, logged once with
    its traceback here (Starlette's own handler would log it a second time)."""

    def __init__(self, app) -> None:
        self.app = app

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        started = False

        async def tracked(msg):
            nonlocal started
            if msg["type"] == "http.response.start":
                started = True
            await send(msg)

        try:
            await self.app(scope, receive, tracked)
        except Exception as exc:  # noqa: BLE001 - answered, logged once
            log.error("internal error on %s %s", scope.get("method"), scope.get("path"),
                      exc_info=exc)
            if not started:
                await _send_json(send, 500, "internal server error (see the service log)")


def _disk_full() -> ApiError:
    return ApiError(507, "the service is out of disk space; try again later (its operator "
                         "can free space in the data folder)", headers={"Retry-After": "60"})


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
    if len(p.parts) > _MAX_ZIP_DEPTH:
        raise ApiError(422, f"zip member {name[:120]!r}: more than {_MAX_ZIP_DEPTH} folders "
                            "deep")
    if len(name.encode()) > _MAX_ZIP_NAME or any(len(x.encode()) > 255 for x in p.parts):
        raise ApiError(422, f"zip member {name[:120]!r}...: name too long (at most 255 bytes "
                            f"a part, {_MAX_ZIP_NAME} in all)")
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
        seen: dict[PurePosixPath, bool] = {}  # member path -> is a file
        for info in infos:
            rel = _safe_member(info.filename)
            mode = info.external_attr >> 16
            if stat.S_ISLNK(mode):
                raise ApiError(422, f"zip member {info.filename!r}: links are refused")
            if info.is_dir() or not rel.parts:
                continue
            for k in range(1, len(rel.parts) + 1):  # a file and a folder of one name
                part = PurePosixPath(*rel.parts[:k])
                is_file = k == len(rel.parts)
                if part in seen and (is_file or seen[part]):
                    what = ("appears twice" if is_file and seen[part] else
                            f"{part} is both a file and a folder in this zip")
                    raise ApiError(422, f"zip member {info.filename!r}: {what}")
                seen[part] = is_file
            target = dest.joinpath(*rel.parts)
            try:
                if dest.resolve() not in target.resolve().parents:
                    raise ApiError(422, f"zip member {info.filename!r} escapes the upload")
                target.parent.mkdir(parents=True, exist_ok=True)
                with z.open(info) as fin, open(target, "wb") as fout:
                    while True:
                        chunk = fin.read(1 << 20)
                        if not chunk:
                            break
                        total += len(chunk)
                        if total > limit:
                            raise ApiError(413, f"the zip unpacks to more than {limit:,} bytes")
                        fout.write(chunk)
            except OSError as exc:  # strerror only: the exception's text names server paths
                if exc.errno == errno.ENOSPC:
                    raise _disk_full() from None
                raise ApiError(422, f"zip member {info.filename!r}: "
                                    f"{exc.strerror or type(exc).__name__}") from None
            except (zipfile.BadZipFile, zipfile.LargeZipFile, EOFError, RuntimeError,
                    NotImplementedError) as exc:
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


# ---------------------------------------------------------------- submissions
_IDEM_KEY = re.compile(r"^[\x21-\x7e]{1,255}$")
_MAX_OPTIONS_CHARS = 64 << 10
_SSE_POLL_S = 0.25  # how often an event stream looks at its job
_SSE_KEEPALIVE_S = 15.0  # a comment line this often keeps proxies from closing the stream


def _parse_options(text: str | None) -> dict:
    """The job's ``options`` form field: a JSON object (bounded in size and depth)."""
    if not text:
        return {}
    if len(text) > _MAX_OPTIONS_CHARS:
        raise ApiError(422, f"options: more than {_MAX_OPTIONS_CHARS:,} characters")
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ApiError(422, f"options: not JSON: {exc}") from None
    except ValueError as exc:  # an integer of more than 4300 digits
        raise ApiError(422, f"options: {exc}") from None
    except RecursionError:
        raise ApiError(422, "options: nested too deeply") from None
    if not isinstance(doc, dict):
        raise ApiError(422, "options: expected a JSON object")
    return doc


def _fingerprint(file: UploadFile | None, scene: str | None, options: dict,
                 timeout: float) -> str:
    """SHA-256 of what a submission asks for: the upload's name and bytes (or the scene
    name), the options and the timeout. Two requests with one Idempotency-Key must match."""
    h = hashlib.sha256()
    if file is not None:
        h.update(b"file\0" + (file.filename or "").encode("utf-8", "replace") + b"\0")
        file.file.seek(0)
        while chunk := file.file.read(1 << 20):
            h.update(chunk)
        file.file.seek(0)
    else:
        h.update(b"scene\0" + (scene or "").encode("utf-8", "replace"))
    h.update(b"\0" + json.dumps(options, sort_keys=True, default=str).encode())
    h.update(b"\0" + repr(float(timeout)).encode())
    return h.hexdigest()


def _replay(response: Response, earlier: dict, request_id: str) -> dict:
    if earlier.get("request") != request_id:
        raise ApiError(422, "Idempotency-Key was used before for a different request (other "
                            f"file, scene, options or timeout): job {earlier['id']}")
    response.status_code = 200
    response.headers["Location"] = f"/jobs/{earlier['id']}"
    response.headers["Idempotent-Replayed"] = "true"
    return _job_json(earlier)


def _sse(event: str, data: dict, seq: int) -> str:
    return f"id: {seq}\nevent: {event}\ndata: {json.dumps(data)}\n\n"


# ---------------------------------------------------------------- the application
def create_app(cfg: ServiceConfig, start_workers: bool = True) -> FastAPI:
    store = JobStore(cfg.db_path)
    pool = WorkerPool(cfg, store)
    janitor = Janitor(cfg, store)

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        cfg.jobs_dir.mkdir(parents=True, exist_ok=True)
        n = store.recover()
        if n:
            log.info("resuming %d job(s) left running", n)
        orphans = sweep_orphans(cfg, store)
        if orphans:
            log.info("removed %d job folder(s) without a job (a submission cut short)",
                     len(orphans))
        janitor.run_once()
        janitor.start()
        if start_workers:
            pool.start()
        yield
        pool.stop()
        janitor.stop()

    app = FastAPI(
        title="gpubake", version=__version__, lifespan=lifespan,
        description="Bake per-vertex illuminance glTF scenes into tone-mapped texture "
                    "atlases + VRML/X3D/glTF. Submit a job, poll it, download the zip. "
                    "Send `Authorization: Bearer TOKEN`.",
        responses={401: {"model": ErrorResponse}, 422: {"model": ErrorResponse}})
    app.state.store = store
    app.state.pool = pool
    app.state.cfg = cfg
    # the last added is the outermost: errors, then the token (on the headers), then size
    app.add_middleware(BodyLimit, max_bytes=cfg.max_upload_bytes)
    app.add_middleware(TokenGate, token=cfg.token)
    app.add_middleware(CatchAll)

    bearer = HTTPBearer(auto_error=False, description="the service's token")

    def auth(request: Request,
             _creds: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)]) -> None:
        # TokenGate has answered already; this keeps the check beside each route (and the
        # OpenAPI security scheme) should a route ever be mounted outside the gate
        if not token_ok(cfg.token, request.headers.get("authorization")):
            raise ApiError(401, AUTH_FAILED, headers={"WWW-Authenticate": "Bearer"})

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

    def get_job(job_id: str) -> dict:
        row = store.get(job_id) if _ID.match(job_id) else None
        if row is None:
            raise ApiError(404, f"no job {job_id[:64]!r}")
        return row

    def disk_free() -> int:
        try:
            return shutil.disk_usage(cfg.data_dir).free
        except OSError:
            return 0

    @app.get("/health", response_model=Health, tags=["service"])
    def health() -> dict:
        counts = store.counts()
        rows = store.workers()
        ready = sum(1 for w in rows if w.get("renderer"))
        alive = pool.alive() if start_workers else 0
        free = disk_free()
        problems = [f"worker {w['slot']}: {w['error']}" for w in rows if w.get("error")]
        if free < cfg.min_free_bytes:
            problems.append(f"low disk space: {free / 2**20:,.0f} MB free in the data folder, "
                            f"less than the {cfg.min_free_bytes / 2**20:,.0f} MB floor; "
                            "submissions are refused (507)")
        if problems:
            status = "degraded"
        elif ready > 0 or not start_workers:
            status = "ok"
        else:
            status = "starting"
        return {"status": status, "version": __version__, "workers": cfg.workers,
                "workers_alive": alive, "workers_ready": ready, "queued": counts["queued"],
                "running": counts["running"], "disk_free_bytes": free,
                "storage_bytes": store.storage_bytes(), "problems": problems}

    @app.post("/jobs", status_code=201, response_model=Job, tags=["jobs"],
              dependencies=[Depends(auth)],
              responses={200: {"model": Job, "description": "the job an earlier request with "
                                                            "this Idempotency-Key created"},
                         409: {"model": ErrorResponse}, 413: {"model": ErrorResponse},
                         415: {"model": ErrorResponse}, 429: {"model": ErrorResponse},
                         507: {"model": ErrorResponse}})
    def submit(
        response: Response,
        file: Annotated[UploadFile | None, File(description=".glb, .gltf or .zip")] = None,
        scene: Annotated[str | None, Form(description="a scene under the input root")] = None,
        options: Annotated[str | None, Form(description='JSON, e.g. {"atlas_size": 1024, '
                                                        '"format": "vrml,gltf"}')] = None,
        timeout_s: Annotated[float | None, Form(description="at most the service's")] = None,
        idempotency_key: Annotated[str | None, Header(
            description="a client-chosen key (1-255 printable ASCII characters): a second "
                        "request with the same key and the same content returns the first "
                        "one's job (200) instead of a new one")] = None,
    ) -> dict:
        if (file is None) == (scene is None):
            raise ApiError(422, "give either 'file' (an upload) or 'scene' (a name under the "
                                "input root)")
        if idempotency_key is not None and not _IDEM_KEY.match(idempotency_key):
            raise ApiError(422, "Idempotency-Key: give 1 to 255 printable ASCII characters")
        overrides = _parse_options(options)
        try:
            job_options(cfg, overrides)
        except (OptionError, LimitError) as exc:
            raise ApiError(422, f"options: {exc}", exc.exit_code) from None
        timeout = cfg.job_timeout_s if timeout_s is None else timeout_s
        if not 0 < timeout <= cfg.job_timeout_s:
            raise ApiError(422, f"timeout_s must be in (0, {cfg.job_timeout_s:g}]")
        request_id = None  # what a retry must match: only keyed submissions hash theirs
        if idempotency_key is not None:
            request_id = _fingerprint(file, scene, overrides, timeout)
            earlier = store.by_key(idempotency_key)
            if earlier is not None:
                return _replay(response, earlier, request_id)
        if store.active_count() >= cfg.max_active_jobs:
            raise ApiError(429, f"{cfg.max_active_jobs} jobs are queued or running; "
                                "try again later", headers={"Retry-After": "10"})
        if disk_free() < cfg.min_free_bytes:
            raise _disk_full()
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
            row = store.create(job_id, scene_name, scene_path, source, overrides, timeout,
                               nbytes=folder_bytes(job_dir), idem_key=idempotency_key,
                               request=request_id)
        except sqlite3.IntegrityError:  # the same key, submitted meanwhile
            shutil.rmtree(job_dir, ignore_errors=True)
            earlier = store.by_key(idempotency_key) if idempotency_key else None
            if earlier is None:
                raise
            return _replay(response, earlier, request_id)
        except OSError as exc:
            shutil.rmtree(job_dir, ignore_errors=True)
            if exc.errno == errno.ENOSPC:
                raise _disk_full() from None
            raise
        except sqlite3.OperationalError as exc:
            shutil.rmtree(job_dir, ignore_errors=True)
            if "full" in str(exc):
                raise _disk_full() from None
            raise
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
                  offset: Annotated[int, Query(ge=0, le=2**62)] = 0) -> dict:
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
        if not remove_job(cfg, store, job_id):
            raise ApiError(409, f"job {job_id} is {row['state']}; cancel it first")
        return Response(status_code=204)

    @app.get("/jobs/{job_id}/events", tags=["jobs"], dependencies=[Depends(auth)],
             response_class=StreamingResponse,
             responses={200: {"content": {"text/event-stream": {}},
                              "description": "Server-Sent Events: `progress` (id, state, "
                                             "stage, progress) on every change, then one "
                                             "`end` (the whole job) when it is finished"},
                        404: {"model": ErrorResponse}})
    async def events(job_id: str, request: Request) -> StreamingResponse:
        await run_in_threadpool(get_job, job_id)

        async def stream():
            last = None
            seq = 0
            beat = time.monotonic()
            while True:
                row = await run_in_threadpool(store.get, job_id)
                if row is None:
                    yield _sse("gone", {"id": job_id, "message": "the job was removed"}, seq + 1)
                    return
                now = (row["state"], row["stage"], row["progress"])
                if now != last:
                    seq += 1
                    last = now
                    beat = time.monotonic()
                    yield _sse("progress", {"id": job_id, "state": row["state"],
                                            "stage": row["stage"],
                                            "progress": row["progress"]}, seq)
                if row["state"] in FINISHED:
                    yield _sse("end", _job_json(row), seq + 1)
                    return
                if time.monotonic() - beat > _SSE_KEEPALIVE_S:
                    beat = time.monotonic()
                    yield ": keep-alive\n\n"
                if await request.is_disconnected():
                    return
                await asyncio.sleep(_SSE_POLL_S)

        return StreamingResponse(stream(), media_type="text/event-stream",
                                 headers={"Cache-Control": "no-cache",
                                          "X-Accel-Buffering": "no"})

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

        from .guard import BodyTimeout, ConnectionGuard
    except ImportError:
        raise OptionError("gpubake serve needs: pip install 'gpubake[service]'") from None
    # uploads and results are the clients' data: everything the service (and its workers,
    # which inherit the umask) creates is private to its user, 0600 files, 0700 folders
    os.umask(0o077)
    lock = _DataLock(cfg.data_dir)
    logging.basicConfig(level=getattr(logging, log_level.upper(), logging.INFO),
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    if cfg.token is None:
        log.warning("running WITHOUT authentication (--insecure-local) on %s", host)
    # the connection guards (F4): per-address cap and header deadline in the protocol,
    # body timeout as the outermost middleware (it answers before BodyLimit and auth)
    guard = ConnectionGuard(cfg.header_timeout_s, cfg.max_client_connections)
    app = BodyTimeout(create_app(cfg), cfg.body_timeout_s)
    config = uvicorn.Config(app, host=host, port=port, log_level=log_level,
                            server_header=False, limit_concurrency=cfg.max_connections,
                            timeout_keep_alive=10, http=guard.protocol())
    server = uvicorn.Server(config)

    def stopped(signum, frame):  # uvicorn re-raises SIGTERM after its graceful shutdown
        raise SystemExit(0)

    signal.signal(signal.SIGTERM, stopped)
    try:
        server.run()
        if not server.started:  # a start-up that never got to serve (uvicorn logged why)
            raise OptionError(f"--host {host} --port {port}: the service could not listen "
                              "there (the port in use, or not allowed); choose another port")
    finally:
        lock.f.close()
