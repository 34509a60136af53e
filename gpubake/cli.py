"""Command-line interface: ``gpubake bake | info | demo``."""

from __future__ import annotations

import argparse
import json
import sys
from importlib import resources
from pathlib import Path

from .errors import GpubakeError, OptionError

FORMATS = ("vrml", "x3d", "x3dv", "gltf")


def _formats(text: str) -> tuple[str, ...]:
    out = tuple(f.strip().lower() for f in text.split(",") if f.strip())
    bad = [f for f in out if f not in FORMATS]
    if bad or not out:
        raise argparse.ArgumentTypeError(
            f"unknown format {', '.join(bad) or text!r}; choose from {', '.join(FORMATS)}")
    return out


def _positive(kind):
    def conv(text: str):
        v = kind(text)
        if not v > 0:
            raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
        return v
    return conv


def _add_bake_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("-o", "--output", required=True, metavar="OUTDIR",
                   help="output folder (written under a temporary name, then renamed)")
    p.add_argument("--format", type=_formats, default=("vrml",),
                   help="comma-separated: vrml (default), x3d (.x3dv + .x3d), x3dv, gltf")
    p.add_argument("--atlas-size", type=_positive(int), default=2048, help="page size in texels")
    p.add_argument("--texel-size", type=_positive(float), default=0.02,
                   help="metres per texel for untextured surfaces (default 0.02)")
    p.add_argument("--padding", type=int, default=4,
                   help="gutter texels between charts and at page borders (default 4)")
    p.add_argument("--no-texture-density", action="store_true",
                   help="do not raise textured charts to their texture's density")
    p.add_argument("--tonemap", default="reinhard",
                   choices=["reinhard", "exposure", "drago", "ward-histogram"])
    tm = p.add_argument_group("tone-mapping parameters")
    tm.add_argument("--exposure", type=_positive(float), default=None,
                    help="exposure: manual scale, 1/(cd/m2) (default: Ward 1994 automatic)")
    tm.add_argument("--key", type=_positive(float), default=None,
                    help="reinhard: key value a (default 0.18)")
    tm.add_argument("--white", type=_positive(float), default=None,
                    help="reinhard: world luminance mapped to white, cd/m2 (default: the "
                         "scene maximum)")
    tm.add_argument("--bias", type=_positive(float), default=None,
                    help="drago: bias (default 0.85)")
    tm.add_argument("--ldmax", type=_positive(float), default=None,
                    help="exposure (automatic), drago, ward-histogram: display maximum "
                         "luminance, cd/m2 (default 100)")
    tm.add_argument("--lddyn", type=_positive(float), default=None,
                    help="ward-histogram: display dynamic range (default 100)")
    tm.add_argument("--human-contrast", action="store_true",
                    help="ward-histogram: human contrast sensitivity ceiling (pcond -s)")
    p.add_argument("--primaries", choices=["rec709", "radiance"], default="rec709",
                   help="CIE Y weights of the RGB primaries for luminance statistics and "
                        "false colours (default rec709: 0.2126 0.7152 0.0722)")
    fc = p.add_argument_group("false colour (instead of tone mapping)")
    fc.add_argument("--false-color", metavar="TABLE", default=None,
                    help="luminance bands table (.json or .csv, see README)")
    fc.add_argument("--fc-max", type=_positive(float), default=None,
                    help="generated scale: top of the scale in cd/m2 (like Radiance falsecolor)")
    fc.add_argument("--fc-steps", type=_positive(int), default=8, help="generated scale: bands")
    fc.add_argument("--fc-log", type=_positive(float), default=None, metavar="DECADES",
                    help="generated scale: logarithmic over DECADES decades below --fc-max")
    fc.add_argument("--fc-palette", choices=["def", "viridis"], default="def",
                    help="generated scale: falsecolor's default palette or viridis")
    fc.add_argument("--fc-smooth", action="store_true",
                    help="generated scale: continuous colours instead of steps")
    fc.add_argument("--fc-contours", action="store_true",
                    help="draw band-edge contour lines (black, one texel wide per side)")
    p.add_argument("--max-error", type=float, default=0.5, metavar="LSB",
                   help="minimisation: largest error a chart may get from a lower density, in "
                        "8-bit steps of the output (default 0.5); 0 disables minimisation")
    p.add_argument("--hdr", action="store_true",
                   help="also write atlas_NNN.exr (linear L, float32 RGB + coverage alpha)")
    p.add_argument("--png", choices=["fast", "small"], default="fast",
                   help="atlas PNG encoding: fast (zlib 1, up filter; default) or small "
                        "(zlib 6, adaptive filters: ~17 %% smaller, ~7x slower to write)")
    p.add_argument("--page-memory", type=int, default=2048, metavar="MB",
                   help="float pages kept in memory between the passes (default 2048 MB: "
                        "a 2048^2 page is 64 MB); the rest wait on disk; 0: all on disk")
    p.add_argument("--backend", choices=["gl", "reference"], default="gl",
                   help="gl: OpenGL bake (default); reference: float64 NumPy (slow, exact)")
    p.add_argument("--gl", dest="gl_backend", choices=["auto", "egl", "osmesa"], default="auto",
                   help="OpenGL context: EGL, then OSMesa (default auto)")
    p.add_argument("--device", type=int, default=None, help="EGL device index")
    p.add_argument("--check", action="store_true",
                   help="also bake with the reference and add a 'check' block to report.json")
    p.add_argument("--gzip", action="store_true", help="write .wrz (gzipped VRML)")
    p.add_argument("--no-collision", action="store_true",
                   help="wrap shapes in Collision { collide FALSE } (faster loading)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress output")


def _tonemap_params(a: argparse.Namespace) -> dict:
    """The operator's parameters given on the command line (names of its dataclass)."""
    given = {"key": a.key, "white": a.white, "bias": a.bias, "ldmax": a.ldmax,
             "lddyn": a.lddyn, "human_contrast": a.human_contrast or None}
    given = {k: v for k, v in given.items() if v is not None}
    from dataclasses import fields

    from .colour import default_params

    allowed = {f.name for f in fields(default_params(a.tonemap))}
    wrong = sorted(set(given) - allowed)
    if wrong:
        names = ", ".join("--" + w.replace("_", "-") for w in wrong)
        raise OptionError(f"{names} do(es) not apply to --tonemap {a.tonemap}")
    return given


def _bake_options(a: argparse.Namespace):
    from .layout import LayoutOptions
    from .minimise import MinimiseOptions
    from .pipeline import BakeOptions

    if a.padding < 0:
        raise OptionError(f"--padding must be >= 0, got {a.padding}")
    if a.page_memory < 0:
        raise OptionError(f"--page-memory must be >= 0, got {a.page_memory}")
    if not a.max_error >= 0:
        raise OptionError(f"--max-error must be >= 0, got {a.max_error}")
    return BakeOptions(
        layout=LayoutOptions(atlas_size=a.atlas_size, texel_size=a.texel_size,
                             padding=a.padding, texture_density=not a.no_texture_density),
        backend=a.backend, gl_backend=a.gl_backend, device=a.device, formats=a.format,
        tonemap=a.tonemap, exposure=a.exposure, hdr=a.hdr, png=a.png, page_memory_mb=a.page_memory,
        primaries=a.primaries,
        tonemap_params=_tonemap_params(a),
        false_color=a.false_color or ("generated" if a.fc_max is not None else None),
        fc_max=a.fc_max, fc_steps=a.fc_steps, fc_log=a.fc_log, fc_palette=a.fc_palette,
        fc_smooth=a.fc_smooth, fc_contours=a.fc_contours, check=a.check, gzip=a.gzip,
        collision=not a.no_collision, quiet=a.quiet,
        minimise=MinimiseOptions(max_error=a.max_error))


def _print_summary(report: dict, out: Path) -> None:
    at = report["atlases"]
    t = report["timings_s"]
    print(f"{out}: {at['count']} atlas page(s), utilisation {at['utilisation_overall']:.1%}, "
          f"{', '.join(report['outputs'])}; {t['total']:.2f} s "
          f"(load {t['load']:.2f}, layout {t['layout']:.2f}, bake {t['bake']:.2f}, "
          f"color {t['color']:.2f}, pack {t['pack']:.2f}, export {t['export']:.2f}) "
          f"on {report['renderer']}")
    if "check" in report:
        c = report["check"]
        print(f"check: coverage mismatch {c['coverage_mismatch']}, rel error max "
              f"{c['rel_error_max']:.2e}, p99.9 {c['rel_error_p999']:.2e}")


def cmd_bake(a: argparse.Namespace) -> int:
    from .pipeline import bake

    report = bake(a.scene, a.output, _bake_options(a))
    if not a.quiet:
        _print_summary(report, Path(a.output))
    return 0


def cmd_demo(a: argparse.Namespace) -> int:
    from .pipeline import bake

    scene = resources.files("gpubake.data").joinpath("room.glb")
    with resources.as_file(scene) as path:
        report = bake(path, a.output, _bake_options(a))
    if not a.quiet:
        _print_summary(report, Path(a.output))
    return 0


def cmd_info(a: argparse.Namespace) -> int:
    from .exchange.gltf import load_gltf
    from .summary import scene_summary

    s = scene_summary(load_gltf(a.scene))
    if a.json:
        print(json.dumps(s, indent=2))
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
    for w in s["skipped_primitives"]:
        print(f"  warning: {w}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="gpubake",
        description="Bake per-vertex illuminance maps into tone-mapped texture atlases and "
                    "unlit VRML97 / X3D / glTF.")
    ap.add_argument("--version", action="version", version=f"gpubake {_version()}")
    sub = ap.add_subparsers(dest="command", required=True)
    p = sub.add_parser("bake", help="bake a glTF scene", description="Bake a .glb/.gltf scene.")
    p.add_argument("scene", help="input .glb or .gltf")
    _add_bake_options(p)
    p.set_defaults(func=cmd_bake)
    p = sub.add_parser("demo", help="bake the built-in room scene",
                       description="Bake the built-in room scene (textured, two-sided, "
                                   "self-luminous).")
    _add_bake_options(p)
    p.set_defaults(func=cmd_demo)
    p = sub.add_parser("info", help="describe a scene (no GL needed)",
                       description="Counts, features, degenerate triangles, illuminance range.")
    p.add_argument("scene")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_info)
    from .cli_ext import register
    register(sub)
    return ap


def _version() -> str:
    from . import __version__

    return __version__


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    a = ap.parse_args(argv)
    from .memory import tune_process_memory

    tune_process_memory()  # pages reuse the memory of the previous page (gpubake.memory)
    try:
        return a.func(a)
    except GpubakeError as exc:
        print(f"gpubake: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("gpubake: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
