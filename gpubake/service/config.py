"""Service configuration: paths, limits, the bearer token."""

from __future__ import annotations

import ipaddress
import math
import os
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from ..errors import GpubakeError, OptionError
from ..options import OUTPUT_OPTIONS, build_options
from ..outdir import check_folder

MIN_TOKEN_LENGTH = 16


class LimitError(GpubakeError):
    """A job exceeds one of the service's limits (triangles, pages, atlas size, time)."""

    exit_code = 2


@dataclass(frozen=True)
class ServiceConfig:
    data_dir: Path
    input_root: Path | None = None
    token: str | None = None
    workers: int = 1
    max_upload_bytes: int = 256 << 20
    max_triangles: int = 5_000_000
    max_pages: int = 64
    max_atlas_size: int = 4096
    allow_reference: bool = False  # the float64 NumPy backend (slow) only when allowed
    max_texture_pixels: int = 8192 * 8192  # largest texture, any format (header checked)
    max_node_instances: int = 1_000_000  # scene-graph nodes the loader would visit
    job_timeout_s: float = 3600.0
    max_active_jobs: int = 1000  # queued + running; more submissions get 429
    max_attempts: int = 2  # a job whose worker process dies is retried once
    gl_backend: str = "auto"
    device: int | None = None
    poll_s: float = 0.2  # how often idle workers look for a job
    keep_results_s: float = 7 * 86400.0  # finished jobs removed this long after finishing
    max_storage_bytes: int = 20 << 30  # jobs folder; oldest finished jobs removed beyond
    min_free_bytes: int = 512 << 20  # below: submit 507, /health degraded
    header_timeout_s: float = 10.0  # a request's headers must arrive within this
    body_timeout_s: float = 30.0  # longest pause between body chunks
    max_client_connections: int = 32  # open connections per client address
    max_connections: int = 1024  # open connections in all
    defaults: dict[str, Any] = field(default_factory=dict)  # service-wide option overrides

    @property
    def db_path(self) -> Path:
        return self.data_dir / "jobs.sqlite"

    @property
    def jobs_dir(self) -> Path:
        return self.data_dir / "jobs"

    def job_dir(self, job_id: str) -> Path:
        return self.jobs_dir / job_id

    @classmethod
    def from_args(cls, a) -> ServiceConfig:
        token = read_token(a.token_file)
        if token is None and not a.insecure_local:
            raise OptionError(
                "refusing to start without a bearer token: set GPUBAKE_TOKEN or pass "
                "--token-file FILE (or --insecure-local for a loopback-only test service)")
        if token is None and not is_loopback(a.host):
            raise OptionError(f"--insecure-local binds to loopback only, not {a.host!r}")
        if a.workers < 1:
            raise OptionError(f"--workers must be >= 1, got {a.workers}")
        for name in ("max_upload_mb", "max_triangles", "max_pages", "max_atlas_size",
                     "max_texture_mpix", "job_timeout", "keep_results", "max_storage",
                     "header_timeout", "body_timeout", "max_client_connections",
                     "max_connections"):
            if not 0 < getattr(a, name) < math.inf:  # NaN fails too
                raise OptionError(f"--{name.replace('_', '-')} must be > 0 and finite")
        if not 0 <= a.min_free_mb < math.inf:
            raise OptionError("--min-free-mb must be >= 0 and finite")
        if not 1 <= a.port <= 65535:
            raise OptionError(f"--port must be in 1..65535, got {a.port}")
        # the operator's context settings, checked once here instead of failing every job
        build_options({"gl": a.gl_backend, "device": a.device}, style="cli")
        check_folder(a.data_dir, f"--data-dir {a.data_dir}")
        root = None
        if a.input_root:
            root = Path(a.input_root).resolve()
            if not root.is_dir():
                raise OptionError(f"--input-root {a.input_root}: no such folder")
        return cls(data_dir=Path(a.data_dir).resolve(), input_root=root, token=token,
                   workers=a.workers, max_upload_bytes=int(a.max_upload_mb * (1 << 20)),
                   max_triangles=a.max_triangles, max_pages=a.max_pages,
                   max_atlas_size=a.max_atlas_size, job_timeout_s=a.job_timeout,
                   max_texture_pixels=int(a.max_texture_mpix * 1e6),
                   gl_backend=a.gl_backend, device=a.device,
                   allow_reference=a.allow_reference,
                   keep_results_s=a.keep_results * 86400.0,
                   max_storage_bytes=int(a.max_storage * (1 << 30)),
                   min_free_bytes=int(a.min_free_mb * (1 << 20)),
                   header_timeout_s=a.header_timeout, body_timeout_s=a.body_timeout,
                   max_client_connections=a.max_client_connections,
                   max_connections=a.max_connections)

    def to_dict(self) -> dict:
        d = dict(self.__dict__)
        d["data_dir"] = str(self.data_dir)
        d["input_root"] = str(self.input_root) if self.input_root else None
        d["token"] = None  # workers do not need it
        return d

    @classmethod
    def from_dict(cls, d: dict) -> ServiceConfig:
        known = {f.name for f in fields(cls)}
        d = {k: v for k, v in d.items() if k in known}
        d["data_dir"] = Path(d["data_dir"])
        d["input_root"] = Path(d["input_root"]) if d.get("input_root") else None
        return cls(**d)


def read_token(token_file: str | None) -> str | None:
    """The token from ``token_file`` or $GPUBAKE_TOKEN; None when neither is set."""
    if token_file:
        try:
            token = Path(token_file).read_text().strip()
        except OSError as exc:
            raise OptionError(f"--token-file {token_file}: {exc.strerror or exc}") from None
        if not token:
            raise OptionError(f"--token-file {token_file} is empty")
    else:
        token = os.environ.get("GPUBAKE_TOKEN", "").strip() or None
    if token is not None and len(token) < MIN_TOKEN_LENGTH:
        raise OptionError(f"the bearer token is too short ({len(token)} characters; use at "
                          f"least {MIN_TOKEN_LENGTH}, e.g. `openssl rand -hex 32`)")
    return token


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False




def job_options(cfg: ServiceConfig, overrides: dict | None):
    """BakeOptions of a job: the defaults, the service's, the job's (validated by the one
    options layer, :func:`gpubake.options.build_options`); limits checked."""
    base = build_options({"quiet": True})
    base = build_options(cfg.defaults, base=base, allow=OUTPUT_OPTIONS)
    if base.layout.atlas_size > cfg.max_atlas_size:  # the default page fits the limit
        base = build_options({"atlas_size": cfg.max_atlas_size}, base=base)
    opts = build_options(overrides or {}, base=base, allow=OUTPUT_OPTIONS)
    if getattr(opts, "false_color", None) not in (None, "generated"):
        raise LimitError("false_color: tables from files are not accepted here; use "
                         "\"generated\" with fc_max, fc_steps, fc_log, fc_palette")
    if opts.viewer_assets is not None:
        raise LimitError("viewer_assets names a folder on the server; not accepted here (the "
                         "viewer page loads its pinned scripts from jsDelivr)")
    if opts.layout.atlas_size > cfg.max_atlas_size:
        raise LimitError(f"atlas_size {opts.layout.atlas_size} is over this service's limit "
                         f"of {cfg.max_atlas_size}")
    if opts.backend == "reference" and not cfg.allow_reference:
        raise LimitError("backend \"reference\": this service does not run the float64 "
                         "reference backend (one job can hold a core for an hour); its "
                         "operator can allow it with --allow-reference")
    if opts.backend == "gl":
        # the operator's context settings (checked when the service starts), not the job's
        opts = replace(opts, gl_backend=cfg.gl_backend, device=cfg.device)
    # this service's page limit is the layout's: a scene in millimetres is refused before
    # it is unwrapped, any other once its pages are packed (both a PageLimitError, which
    # the worker words as this service's limit)
    return replace(opts, layout=replace(opts.layout, max_pages=cfg.max_pages))
