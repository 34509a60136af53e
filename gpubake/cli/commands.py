"""The subcommands: ``bake``, ``demo``, ``view``, ``info``, ``convert``, ``illuminate``,
``batch``, ``serve``.

Each ``register_*`` adds one subparser; each ``cmd_*`` runs it and returns an exit code.
Errors are raised as :class:`~gpubake.errors.GpubakeError` and reported by
:func:`gpubake.cli.main.run`.
"""

from __future__ import annotations

import argparse
import json
import os
from importlib import resources
from pathlib import Path

from ..errors import OptionError, SceneDataError, SceneReferenceError
from .common import add_bake_options, add_output, bake_options, print_summary, print_warnings

DEMO_FORMATS = "vrml,html"  # the demo's --format: the scene and its viewer page


# ---------------------------------------------------------------- bake / demo
def register_bake(sub) -> None:
    p = sub.add_parser("bake", help="bake a glTF scene",
                       description="Bake one .glb/.gltf scene into OUTDIR.")
    p.add_argument("scene", help="input .glb or .gltf (glTF 2.0, docs/SCENE_FORMAT.md)")
    add_output(p, required=True)
    add_bake_options(p)
    p.add_argument("--dask", metavar="ADDRESS", default=None,
                   help="bake the pages on a Dask distributed cluster "
                        "(e.g. tcp://scheduler:8786); output identical to a local bake")
    p.set_defaults(func=cmd_bake)


def register_demo(sub) -> None:
    p = sub.add_parser("demo", help="bake the built-in room scene",
                       description="Bake the built-in room scene (textured, two-sided, "
                                   "self-luminous) into OUTDIR. Without --format it writes "
                                   f"{DEMO_FORMATS}: room.wrl and the viewer page index.html "
                                   "(gpubake view OUTDIR shows it).")
    add_output(p, required=True)
    add_bake_options(p)
    p.add_argument("--illuminate", action="store_true",
                   help="first light the room with Radiance (gpubake illuminate: point lights "
                        "in its four lamp shades, the window panel) instead of using its "
                        "stored illuminance; needs pip install 'gpubake[radiance]'")
    p.add_argument("--illuminate-quality", default=None, choices=["low", "medium", "high"],
                   help="with --illuminate: low, medium or high (default low)")
    p.set_defaults(func=cmd_demo)


def _bake(scene, a: argparse.Namespace) -> int:
    from ..pipeline import bake

    opts = bake_options(a)
    if getattr(a, "dask", None) is not None:  # "" too: connect names what is missing
        from ..distributed import bake_distributed

        report = bake_distributed(scene, a.output, opts, a.dask, overwrite=a.overwrite)
    else:
        report = bake(scene, a.output, opts, overwrite=a.overwrite)
    print_warnings(report)
    if not opts.quiet:
        print_summary(report, Path(a.output))
    return 0


def cmd_bake(a: argparse.Namespace) -> int:
    return _bake(a.scene, a)


def cmd_demo(a: argparse.Namespace) -> int:
    if not hasattr(a, "format"):  # the demo's default: also the viewer page
        a.format = DEMO_FORMATS
    scene = resources.files("gpubake.data").joinpath("room.glb")
    if a.illuminate_quality is not None and not a.illuminate:
        raise OptionError("--illuminate-quality needs --illuminate")
    with resources.as_file(scene) as path:
        if not a.illuminate:
            return _bake(path, a)
        return _demo_illuminated(Path(path), a)


def _demo_illuminated(room: Path, a: argparse.Namespace) -> int:
    """``demo --illuminate``: the room with lamps (in memory), lit by Radiance into a
    temporary folder, then baked like the plain demo."""
    import tempfile

    from ..radiance import IlluminateOptions, demo_lamps, illuminate

    quiet = bool(getattr(a, "quiet", False))
    opts = IlluminateOptions(quality=a.illuminate_quality or "low",
                             up=getattr(a, "up", "y"), quiet=quiet)
    opts.check()
    with tempfile.TemporaryDirectory(prefix="gpubake-demo-") as tmp:
        lamps = Path(tmp) / "room_lamps.glb"
        lamps.write_bytes(demo_lamps(room))
        lit = Path(tmp) / "room.glb"
        illuminate(lamps, lit, opts)
        return _bake(lit, a)


# ---------------------------------------------------------------- view
def register_view(sub) -> None:
    p = sub.add_parser(
        "view", help="serve a bake's viewer page to a web browser",
        description="Serve OUTDIR (a bake with --format html: index.html) over HTTP on "
                    "127.0.0.1, for browsers that refuse the page's requests from file://. "
                    "Prints the URL; Ctrl-C stops. Only the folder's files are served.")
    p.add_argument("folder", metavar="OUTDIR", help="a bake's output folder with index.html")
    p.add_argument("--port", type=int, default=0, help="port (default: a free one)")
    p.add_argument("--open", action="store_true", help="open the page in the web browser")
    p.set_defaults(func=cmd_view)


def cmd_view(a: argparse.Namespace) -> int:
    from ..exchange.html import serve

    if not 0 <= a.port <= 65535:
        raise OptionError(f"--port {a.port}: must be 0 (a free port) to 65535")
    return serve(a.folder, a.port, open_browser=a.open)


# ---------------------------------------------------------------- info
def register_info(sub) -> None:
    p = sub.add_parser("info", help="describe a scene (no GL needed)",
                       description="Counts, features, degenerate triangles, illuminance "
                                   "range; for a scene that cannot be baked, what is missing.")
    p.add_argument("scene")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.add_argument("--up", default="y", metavar="UP", help="the scene's up axis: y (glTF "
                   "2.0; default) or z (bounds shown turned +Y up, as bake --up z)")
    p.set_defaults(func=cmd_info)


def cmd_info(a: argparse.Namespace) -> int:
    from ..exchange.gltf import load_gltf
    from ..exchange.upaxis import turn_scene
    from ..options import SPEC, convert
    from ..summary import scene_summary

    up = convert(SPEC["up"], a.up, "--up")  # OptionError (exit 2) for another axis
    try:
        s = scene_summary(turn_scene(load_gltf(a.scene), up))
    except (SceneDataError, SceneReferenceError) as exc:
        return _info_unbakeable(a, exc)
    if a.json:
        print(json.dumps({**s, "bakeable": True}, indent=2))
        return 0
    print(f"{s['file']}: {s['triangles']:,} triangles in {s['meshes']} meshes, "
          f"{s['materials']} materials, {s['textures']} textures")
    print(f"  features: {', '.join(s['features']) or 'none'}")
    print(f"  textured: {', '.join(s['textured_materials']) or '-'}")
    print(f"  transmissive (ktd > 0): {', '.join(s['transmissive_materials']) or '-'}")
    print(f"  self-luminous: {', '.join(s['self_luminous_materials']) or '-'}")
    print(f"  TEXCOORD_1: {'yes' if s['has_texcoord1'] else 'no'}; "
          f"_ILLUMINANCE_NEG: {'yes' if s['has_illuminance_neg'] else 'no'}")
    print(f"  degenerate triangles: {s['degenerate_triangles_3d']} (3-D), "
          f"{s['degenerate_triangles_uv0']} (TEXCOORD_0 of textured)")
    lo, hi = s["illuminance_pos_lux"]
    print(f"  illuminance E+: {lo:.4g} .. {hi:.4g} lux")
    lo, hi = s["illuminance_neg_lux"]
    print(f"  illuminance E-: {lo:.4g} .. {hi:.4g} lux")
    for w in [*s["skipped_primitives"], *s.get("notes", [])]:
        print(f"  warning: {w}")
    return 0


def _info_unbakeable(a: argparse.Namespace, exc: Exception) -> int:
    """A glTF the loader refuses: describe it and say what is missing (exit 0)."""
    from ..exchange.preflight import inspect_gltf

    d = inspect_gltf(a.scene)
    reasons = list(d.get("missing") or []) + list(d.get("problems") or [])
    if not reasons:
        reasons = [str(exc)]
    if a.json:
        print(json.dumps({**d, "bakeable": False, "error": str(exc)}, indent=2))
        return 0
    print(f"{d['file']}: {d['triangles']:,} triangles in {d['meshes']} meshes, "
          f"{d['materials']} materials, {d['textures']} textures")
    print(f"  attributes: {', '.join(d.get('attributes') or []) or '-'}")
    print("  cannot be baked as it is (docs/SCENE_FORMAT.md lists what a scene needs):")
    for r in reasons:
        print(f"    - {r}")
    code = getattr(exc, "exit_code", None)
    print(f"  `gpubake bake` refuses it (exit {code})." if isinstance(code, int)
          else "  `gpubake bake` refuses it.")
    return 0


# ---------------------------------------------------------------- convert
def register_convert(sub) -> None:
    p = sub.add_parser(
        "convert", help="make a scene from an OBJ, PLY, OFF or STL mesh",
        description="Convert a mesh (OBJ, PLY, OFF or STL, read by trimesh) with per-vertex "
                    "illuminance into a gpubake scene (.glb) that `gpubake bake` reads. The "
                    "illuminance comes from PLY vertex properties illuminance_pos_r/_g/_b "
                    "(and illuminance_neg_r/_g/_b) or from --illuminance; materials from "
                    "--materials (README, \"Converting a mesh\").")
    p.add_argument("mesh", help="input .obj, .ply, .off or .stl")
    p.add_argument("-o", "--output", required=True, metavar="SCENE.glb",
                   help="the scene to write (.glb; written under a temporary name, loaded "
                        "back, then renamed; never over an input)")
    p.add_argument("--illuminance", metavar="FILE", default=None,
                   help="per-vertex illuminance in lux: CSV or NPY, one row per vertex of the "
                        "mesh file, in its order (OBJ v lines, PLY/OFF vertices, STL three per "
                        "facet); 3 columns (E+ r g b) or 6 (E+ r g b, E- r g b)")
    p.add_argument("--materials", metavar="JSON", default=None,
                   help='materials by the mesh\'s material names: {"default": {...}, '
                        '"materials": {"NAME": {"color": [r, g, b], "kd": K, "ktd": K, '
                        '"self_luminance": [r, g, b], "texture": "PATH", "double_sided": '
                        'true}}}; texture paths relative to the JSON')
    p.add_argument("--overwrite", action="store_true",
                   help="replace an existing output file (never an input)")
    p.add_argument("-q", "--quiet", action="store_true", help="no summary line")
    p.set_defaults(func=cmd_convert)


def cmd_convert(a: argparse.Namespace) -> int:
    from ..exchange.mesh_in import convert_mesh

    s = convert_mesh(a.mesh, a.output, illuminance=a.illuminance, materials=a.materials,
                     overwrite=a.overwrite)
    if not a.quiet:
        sides = "E+ and E-" if s["illuminance_neg"] else "E+"
        print(f"{s['output']}: {s['triangles']:,} triangles in {s['meshes']} meshes, "
              f"{len(s['materials'])} materials ({', '.join(s['materials'])}), "
              f"{s['textures']} textures; illuminance ({sides}) of {s['vertices']:,} vertices "
              f"from {s['illuminance']}")
    return 0


# ---------------------------------------------------------------- illuminate
def register_illuminate(sub) -> None:
    p = sub.add_parser(
        "illuminate", help="compute a scene's per-vertex illuminance with Radiance",
        description="Light a glTF scene with Radiance (rtrace -I at every vertex, both sides "
                    "of two-sided and transmissive materials) and write it as LIT.glb with "
                    "_ILLUMINANCE_POS/_NEG in lux, ready for gpubake bake; the report "
                    "(Radiance command lines, timings) goes to illuminate.json beside it. "
                    "Light sources: KHR_lights_punctual point/spot/directional lights "
                    "(candela, lux), extras.ies on a light node (ies2rad), self-luminous "
                    "materials (extras.self_luminance, cd/m2), an optional sky. Needs "
                    "pip install 'gpubake[radiance]'.")
    p.add_argument("scene", help="input .glb or .gltf (glTF 2.0, docs/SCENE_FORMAT.md; "
                                 "_ILLUMINANCE_* optional: they are replaced)")
    p.add_argument("-o", "--output", required=True, metavar="LIT.glb",
                   help="the lit scene (.glb); never an input of the scene")
    p.add_argument("--quality", default="medium", choices=["low", "medium", "high"],
                   help="rtrace presets like Radiance's rad: low (-ab 3 -ad 256 -aa .25), "
                        "medium (-ab 5 -ad 512 -aa .15), high (-ab 7 -ad 1024 -aa .1) "
                        "(default medium)")
    for flag, dest, kind, what in (
            ("--ab", "ab", int, "ambient bounces"),
            ("--aa", "aa", float, "ambient accuracy (0: no irradiance cache, pure Monte Carlo)"),
            ("--ar", "ar", int, "ambient resolution"),
            ("--ad", "ad", int, "ambient divisions"),
            ("--as", "as_", int, "ambient super-samples")):
        p.add_argument(flag, type=kind, default=None, dest=dest,
                       metavar="N" if kind is int else "X",
                       help=f"rtrace {flag[1:]}: {what} (default: the --quality preset's)")
    p.add_argument("--rtrace-args", default="", metavar="ARGS",
                   help="more rtrace options, appended last, e.g. \"-ds .05 -dj .7\"")
    sky = p.add_mutually_exclusive_group()
    sky.add_argument("--sky", default=None, metavar="CMD",
                     help="a sky by a Radiance generator, e.g. \"gensky 3 21 12 +s\" or "
                          "\"gendaylit 6 21 12 -W 800 120\" (zenith = the scene's up axis, "
                          "north = -Z of a +Y-up scene)")
    sky.add_argument("--gendaylit", default=None, metavar="ARGS",
                     help="the same as --sky \"gendaylit ARGS\"")
    p.add_argument("--up", default="y", choices=["y", "z"],
                   help="the scene's up axis, where a sky's zenith is (default y, glTF)")
    p.add_argument("--split-angle", type=float, default=30.0, metavar="DEG",
                   help="a vertex whose faces' normals differ by more than DEG gets one "
                        "vertex per group of faces (a box corner: one per face; default 30)")
    p.add_argument("--offset", type=float, default=None, metavar="M",
                   help="sample points this far off the surface (default 1e-5 x the scene's "
                        "diagonal, at least 1e-5 m)")
    p.add_argument("--point-radius", type=float, default=0.001, metavar="M",
                   help="radius of the light spheres of point and spot lights (default "
                        "0.001 m)")
    p.add_argument("--processes", type=int, default=None, metavar="N",
                   help="rtrace -n (default: the CPUs available)")
    p.add_argument("--report", default=None, metavar="PATH",
                   help="the JSON report (default illuminate.json beside the output)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an output or report file gpubake did not write (never an "
                        "input)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress output")
    p.set_defaults(func=cmd_illuminate)


def cmd_illuminate(a: argparse.Namespace) -> int:
    from ..radiance import IlluminateOptions, illuminate

    sky = a.sky if a.sky is not None else (f"gendaylit {a.gendaylit}"
                                           if a.gendaylit is not None else None)
    opts = IlluminateOptions(quality=a.quality, ab=a.ab, aa=a.aa, ar=a.ar, ad=a.ad,
                             as_=a.as_, rtrace_args=a.rtrace_args, sky=sky, up=a.up,
                             split_angle=a.split_angle, offset=a.offset,
                             point_radius=a.point_radius, processes=a.processes,
                             quiet=a.quiet)
    illuminate(a.scene, a.output, opts, report=a.report, overwrite=a.overwrite)
    return 0


# ---------------------------------------------------------------- batch
def register_batch(sub) -> None:
    p = sub.add_parser(
        "batch", help="bake a folder of scenes or a JSON/CSV manifest",
        description="Bake every scene of a folder (into OUTROOT/<stem>/) or of a JSON/CSV "
                    "manifest (scene, output, options). Scenes whose inputs and options are "
                    "unchanged since their last bake are skipped; --force rebakes. Writes "
                    "batch.json (per-scene status, error, timings). Exit code 1 when any "
                    "scene failed.")
    p.add_argument("jobs", metavar="JOBS", help="folder of .glb/.gltf, or manifest .json/.csv")
    add_output(p, required=False, metavar="OUTROOT",
               help="output root: OUTROOT/<scene stem>/ for scenes without an output "
                    "(required for a folder; default: the manifest's folder)")
    add_bake_options(p)
    p.add_argument("--force", action="store_true", help="rebake even unchanged scenes")
    p.add_argument("--report", metavar="PATH", default=None,
                   help="batch.json path (default: OUTROOT/batch.json or beside the manifest); "
                        "replaces only a previous batch report (with --overwrite any file "
                        "but an input)")
    p.add_argument("--dask", metavar="ADDRESS", default=None,
                   help="bake on a Dask distributed cluster, e.g. tcp://scheduler:8786")
    p.set_defaults(func=cmd_batch)


def cmd_batch(a: argparse.Namespace) -> int:
    from ..batch import LocalExecutor, load_jobs, run_batch, summary_table

    base = bake_options(a)
    entries = load_jobs(a.jobs, a.output)
    jobs = Path(a.jobs)
    if a.report:
        report = Path(a.report)
    elif a.output:
        report = Path(a.output) / "batch.json"
    else:
        report = jobs.parent / "batch.json"
    if a.dask is not None:
        from ..distributed import DaskSceneExecutor

        executor = DaskSceneExecutor(a.dask)
    else:
        executor = LocalExecutor()
    try:
        doc = run_batch(entries, base, force=a.force, report_path=report, executor=executor,
                        quiet=base.quiet, overwrite=a.overwrite,
                        manifest=jobs if jobs.is_file() else None)
    finally:
        executor.close()
    if not base.quiet:
        print(summary_table(doc["scenes"]))
        print(f"batch report: {report}")
    return 1 if doc["counts"].get("failed") else 0


# ---------------------------------------------------------------- serve
def register_serve(sub) -> None:
    p = sub.add_parser(
        "serve", help="run the HTTP bake service",
        description="HTTP API (OpenAPI docs at /docs) with jobs persisted in SQLite: submit a "
                    "scene (upload or name under --input-root), poll, download a zip, list, "
                    "cancel. Needs a bearer token (GPUBAKE_TOKEN or --token-file) unless "
                    "--insecure-local.")
    p.add_argument("--host", default=os.environ.get("GPUBAKE_HOST", "127.0.0.1"),
                   help="bind address (default 127.0.0.1, or $GPUBAKE_HOST)")
    # a string default goes through type=int too: a bad $GPUBAKE_PORT is a usage error
    p.add_argument("--port", type=int, default=os.environ.get("GPUBAKE_PORT", "8000"),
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
    p.add_argument("--max-atlas-size", type=int, default=4096,
                   help="largest atlas_size a job may ask for (default 4096)")
    p.add_argument("--allow-reference", action="store_true",
                   help="accept jobs asking for the float64 NumPy reference backend (one "
                        "such job can hold a core for an hour; refused by default)")
    p.add_argument("--max-texture-mpix", type=float, default=67.2,
                   help="largest texture in megapixels, from its header (default 67.2: 8192^2)")
    p.add_argument("--job-timeout", type=float, default=3600.0,
                   help="seconds a job may run before it is killed (default 3600)")
    p.add_argument("--keep-results", type=float, default=7.0, metavar="DAYS",
                   help="finished jobs (results, inputs, records) are removed this many days "
                        "after they finish (default 7)")
    p.add_argument("--max-storage", type=float, default=20.0, metavar="GB",
                   help="most disk the jobs folder may use; beyond it the oldest finished "
                        "jobs are removed first (default 20 GB)")
    p.add_argument("--min-free-mb", type=float, default=512.0,
                   help="submissions get 507 and /health reads degraded when the data "
                        "folder's disk has less free space than this (default 512 MB)")
    p.add_argument("--header-timeout", type=float, default=10.0, metavar="S",
                   help="seconds a client may take to send a request's headers (default 10)")
    p.add_argument("--body-timeout", type=float, default=30.0, metavar="S",
                   help="longest pause while a request body is read (default 30 s)")
    p.add_argument("--max-client-connections", type=int, default=32, metavar="N",
                   help="open connections per client address (default 32)")
    p.add_argument("--max-connections", type=int, default=1024, metavar="N",
                   help="open connections in all (default 1024)")
    p.add_argument("--gl", dest="gl_backend", choices=["auto", "egl", "osmesa"],
                   default="auto", help="workers' OpenGL context (default auto)")
    p.add_argument("--device", type=int, default=None, help="EGL device index for workers")
    p.add_argument("--log-level", default="info",
                   choices=["critical", "error", "warning", "info", "debug"])
    p.set_defaults(func=cmd_serve)


def cmd_serve(a: argparse.Namespace) -> int:
    from ..service.config import ServiceConfig

    cfg = ServiceConfig.from_args(a)  # refuses to start without a token first
    try:
        from ..service.app import serve
    except ImportError as exc:
        raise OptionError(f"gpubake serve needs FastAPI, uvicorn and python-multipart "
                          f"({exc.name} is missing): pip install 'gpubake[service]'") from None
    try:
        serve(cfg, host=a.host, port=a.port, log_level=a.log_level)
    except KeyboardInterrupt:
        pass
    return 0
