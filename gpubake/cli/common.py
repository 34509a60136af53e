"""What the subcommands share: the bake options (from :data:`gpubake.options.SPECS`),
reading them back into :class:`~gpubake.options.BakeOptions`, the summary line and the
warnings on stderr."""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

from ..options import SPECS, BakeOptions, build_options

_GROUPS = {"tonemap": "tone mapping (the operator and its parameters)",
           "false": "false colour (instead of tone mapping)"}


def add_output(p: argparse.ArgumentParser, *, required: bool, metavar: str = "OUTDIR",
               help: str | None = None) -> None:
    p.add_argument("-o", "--output", required=required, metavar=metavar, default=None,
                   help=help or "output folder: a new or empty folder, or a previous gpubake "
                                "output (replaced as a whole when the bake is complete)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the output folder even when it holds files gpubake did not "
                        "write (never a folder holding an input)")


def add_bake_options(p: argparse.ArgumentParser) -> None:
    """One flag per option of :data:`~gpubake.options.SPECS`; values are converted and
    checked by :func:`~gpubake.options.build_options` (one set of rules for every front
    end), so argparse keeps them as text and records only what was given."""
    groups = {k: p.add_argument_group(v) for k, v in _GROUPS.items()}
    for s in SPECS:
        target = groups.get(s.group, p)
        flags = [s.flag] if s.cli != "-q" else ["-q", "--quiet"]
        help_ = s.help.replace("%", "%%")  # argparse formats help with %
        if s.kind == "bool":
            target.add_argument(*flags, dest=s.name, action="store_const",
                                const=not s.negate, default=argparse.SUPPRESS, help=help_)
        else:
            default = s.default if not isinstance(s.default, tuple) else ",".join(s.default)
            if "default" not in s.help and default is not None:
                help_ = f"{help_} (default {default})"
            target.add_argument(*flags, dest=s.name, default=argparse.SUPPRESS,
                                metavar=s.metavar or s.name.upper(), help=help_)


def given_options(a: argparse.Namespace) -> dict:
    """The bake options given on the command line (flat names; only those given)."""
    return {s.name: getattr(a, s.name) for s in SPECS if hasattr(a, s.name)}


def bake_options(a: argparse.Namespace) -> BakeOptions:
    return build_options(given_options(a), style="cli")


def print_summary(report: dict, out: Path) -> None:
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


def print_warnings(report: dict, stream=None) -> None:
    """report.json's warnings, one line per kind with a count, on stderr."""
    stream = stream or sys.stderr
    warnings = [*((report.get("layout") or {}).get("warnings") or []),
                *((report.get("input") or {}).get("skipped_primitives") or []),
                *((report.get("input") or {}).get("notes") or [])]
    for line in warning_lines(warnings):
        stream.write(f"gpubake: warning: {line} (all in report.json)\n")


def warning_lines(warnings: list[str]) -> list[str]:
    """report.json's warnings as one line per kind with a count (for stderr)."""
    kinds: dict[str, list] = {}
    for w in warnings:
        m = re.match(r"\.\.\. and (\d+) more charts capped", w)
        if m:
            kinds.setdefault("capped", [0, None])[0] += int(m.group(1))
            continue
        if "density capped" in w:
            key = "capped"
        elif "box projection used" in w:
            key = "xatlas"
        elif w.startswith("skipped") or "skipped" in w.split(":")[0]:
            key = "skipped"
        else:
            key = w
        entry = kinds.setdefault(key, [0, None])
        entry[0] += 1
        entry[1] = entry[1] or w
    text = {"capped": "chart(s) larger than a page: density capped",
            "xatlas": "mesh(es) xatlas could not unwrap: box projection used",
            "skipped": "primitive(s) skipped"}
    out = []
    for key, (n, first) in kinds.items():
        if key in text:
            out.append(f"{n} {text[key]} (first: {first})")
        else:
            out.append(key if n == 1 else f"{key} (x{n})")
    return out
