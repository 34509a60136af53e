"""The ``batch`` and ``serve`` subcommands, and ``bake --dask``.

``register(subparsers)`` is called at the end of :func:`gpubake.cli.build_parser`.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from .errors import OptionError


def register(sub) -> None:
    """Add ``batch`` and ``serve`` to the ``gpubake`` subparsers, ``--dask`` to ``bake``."""
    from .cli import _add_bake_options

    p = sub.add_parser(
        "batch", help="bake a folder of scenes or a JSON/CSV manifest",
        description="Bake every scene of a folder (into OUTROOT/<stem>/) or of a JSON/CSV "
                    "manifest (scene, output, options). Scenes whose inputs and options are "
                    "unchanged since their last bake are skipped; --force rebakes. Writes "
                    "batch.json (per-scene status, error, timings). Exit code 1 when any "
                    "scene failed.")
    p.add_argument("jobs", metavar="JOBS", help="folder of .glb/.gltf, or manifest .json/.csv")
    _add_bake_options(p)
    for action in p._actions:  # -o is the output root here, and optional for manifests
        if action.dest == "output":
            action.required = False
            action.metavar = "OUTROOT"
            action.help = ("output root: OUTROOT/<scene stem>/ for scenes without an output "
                           "(required for a folder; default: the manifest's folder)")
    p.add_argument("--force", action="store_true", help="rebake even unchanged scenes")
    p.add_argument("--report", metavar="PATH", default=None,
                   help="batch.json path (default: OUTROOT/batch.json or beside the manifest)")
    p.add_argument("--dask", metavar="ADDRESS", default=None,
                   help="bake on a Dask distributed cluster, e.g. tcp://scheduler:8786")
    p.set_defaults(func=cmd_batch)

    p = sub.add_parser(
        "serve", help="run the HTTP bake service",
        description="HTTP API (OpenAPI docs at /docs) with jobs persisted in SQLite: submit a "
                    "scene (upload or name under --input-root), poll, download a zip, list, "
                    "cancel. Needs a bearer token (GPUBAKE_TOKEN or --token-file) unless "
                    "--insecure-local.")
    p.add_argument("--host", default=os.environ.get("GPUBAKE_HOST", "127.0.0.1"),
                   help="bind address (default 127.0.0.1, or $GPUBAKE_HOST)")
    p.add_argument("--port", type=int, default=int(os.environ.get("GPUBAKE_PORT", "8000")),
                   help="port (default 8000, or $GPUBAKE_PORT)")
    p.add_argument("--data-dir", default=os.environ.get("GPUBAKE_DATA_DIR", "gpubake-data"),
                   help="jobs database, uploads and results (default ./gpubake-data or "
                        "$GPUBAKE_DATA_DIR)")
    p.add_argument("--input-root", default=os.environ.get("GPUBAKE_INPUT_ROOT"),
                   help="folder whose scenes jobs may name instead of uploading")
    p.add_argument("--workers", type=int, default=1,
                   help="bake worker processes, each with its own GL context (default 1)")
    p.add_argument("--token-file", default=None,
                   help="file holding the bearer token (else $GPUBAKE_TOKEN)")
    p.add_argument("--insecure-local", action="store_true",
                   help="allow running without a token (only when bound to loopback)")
    p.add_argument("--max-upload-mb", type=float, default=256.0,
                   help="largest request body (default 256 MB)")
    p.add_argument("--max-triangles", type=int, default=5_000_000,
                   help="largest scene in triangles (default 5,000,000)")
    p.add_argument("--max-pages", type=int, default=64,
                   help="most atlas pages a job may produce (default 64)")
    p.add_argument("--max-atlas-size", type=int, default=8192,
                   help="largest atlas_size a job may ask for (default 8192)")
    p.add_argument("--max-texture-mpix", type=float, default=67.2,
                   help="largest texture in megapixels, from its header (default 67.2: 8192^2)")
    p.add_argument("--job-timeout", type=float, default=3600.0,
                   help="seconds a job may run before it is killed (default 3600)")
    p.add_argument("--gl", dest="gl_backend", choices=["auto", "egl", "osmesa"],
                   default="auto", help="workers' OpenGL context (default auto)")
    p.add_argument("--device", type=int, default=None, help="EGL device index for workers")
    p.add_argument("--log-level", default="info",
                   choices=["critical", "error", "warning", "info", "debug"])
    p.set_defaults(func=cmd_serve)

    bake = sub.choices.get("bake")
    if bake is not None:
        bake.add_argument("--dask", metavar="ADDRESS", default=None,
                          help="bake the pages on a Dask distributed cluster "
                               "(e.g. tcp://scheduler:8786); output identical to a local bake")
        local = bake.get_default("func")

        def cmd_bake_any(a: argparse.Namespace) -> int:
            if getattr(a, "dask", None):
                return cmd_bake_dask(a)
            return local(a)

        bake.set_defaults(func=cmd_bake_any)


def cmd_bake_dask(a: argparse.Namespace) -> int:
    from .cli import _bake_options, _print_summary
    from .distributed import bake_distributed

    report = bake_distributed(a.scene, a.output, _bake_options(a), a.dask)
    if not a.quiet:
        _print_summary(report, Path(a.output))
    return 0


def cmd_batch(a: argparse.Namespace) -> int:
    from .batch import load_jobs, run_batch, summary_table
    from .cli import _bake_options

    entries = load_jobs(a.jobs, a.output)
    jobs = Path(a.jobs)
    if a.report:
        report = Path(a.report)
    elif a.output:
        report = Path(a.output) / "batch.json"
    else:
        report = jobs.parent / "batch.json"
    quiet = a.quiet
    doc = run_batch(entries, _bake_options(a), force=a.force, report_path=report,
                    dask=a.dask, quiet=quiet)
    if not quiet:
        print(summary_table(doc["scenes"]))
        print(f"batch report: {report}")
    return 1 if doc["counts"].get("failed") else 0


def cmd_serve(a: argparse.Namespace) -> int:
    from .service.config import ServiceConfig

    cfg = ServiceConfig.from_args(a)  # refuses to start without a token first
    try:
        from .service.app import serve
    except ImportError as exc:
        raise OptionError(f"gpubake serve needs FastAPI, uvicorn and python-multipart "
                          f"({exc.name} is missing): pip install 'gpubake[service]'") from None
    try:
        serve(cfg, host=a.host, port=a.port, log_level=a.log_level)
    except KeyboardInterrupt:
        pass
    return 0
