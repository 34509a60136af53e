"""Scaling: generated scenes of 10k, 100k, 1M (and, with --4m, 4M) triangles.

    python bench/bench_scale.py [--sizes 10k 100k 1M] [--4m] [--uv1-only] [--repeat 3]
                                [--repeat-large 1] [--timeout 1200] [--json F]

Scenes come from :mod:`gpubake.scenegen` (rooms of ``gpubake/data/room.glb`` on a
grid, every triangle subdivided, attributes interpolated; presets in
``scenegen.PRESETS``), each with TEXCOORD_1 given (the "<= 60 s at 1M" goal) and,
unless ``--uv1-only``, without (gpubake unwraps with xatlas).
A ``12 rooms x 1`` scene (same texels as 1M, 1/9 of its triangles) separates the
cost per triangle from the cost per texel.

Every bake runs ``gpubake.pipeline.bake`` in a fresh child process (default options,
``quiet``) with ``LP_NUM_THREADS`` set explicitly; reported: wall time per stage and
total (median of ``--repeat`` runs for scenes under 200k triangles and <= 3 rooms, of
``--repeat-large`` runs, default one, otherwise; every run's total is listed), peak RSS
of the baking process (``VmHWM``) and of its xatlas workers
(``ru_maxrss`` of the forked workers: includes the pages shared with the parent at
fork), pages,
utilisation, layout+pack share of the total. A least-squares fit
``t_stage = a + b * triangles + c * covered_texels`` over the runs with TEXCOORD_1
says how each stage grows.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))

from bench_bake import (  # noqa: E402
    STAGES,
    add_json_args,
    emit,
    fmt_table,
    machine,
    median,
    print_saved,
    renderer,
    set_lp_threads,
)

_CHILD = r"""
import json, resource, sys, time
from gpubake.memory import tune_process_memory
from gpubake.pipeline import BakeOptions, bake
tune_process_memory()  # as the command line does
t = time.perf_counter()
rep = bake(sys.argv[1], sys.argv[2], BakeOptions(quiet=True))
wall = time.perf_counter() - t
# VmHWM: this process's own peak RSS. (ru_maxrss is not: Linux carries the parent's RSS
# at fork over exec into it, so a child of a big benchmark process reports the parent's.)
me = next(int(line.split()[1]) for line in open("/proc/self/status")
          if line.startswith("VmHWM"))
kids = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
json.dump({"wall": wall, "timings": rep["timings_s"], "pages": rep["atlases"]["count"],
           "utilisation": rep["atlases"]["utilisation_overall"],
           "covered": rep["atlases"]["covered_texels"],
           "page_texels": sum(w * h for w, h in rep["atlases"]["sizes"]),
           "charts": rep["layout"]["charts"], "faces": rep["layout"]["faces"],
           "triangles": rep["input"].get("triangles"),
           "minimisation": rep["layout"].get("minimisation"),
           "rss_kb": me, "rss_workers_kb": kids}, open(sys.argv[3], "w"))
"""


def scene_for(rooms: int, subdiv: int, uv1: bool, cache: Path) -> tuple[Path, dict]:
    from dataclasses import asdict

    from gpubake import scenegen

    cache.mkdir(parents=True, exist_ok=True)
    path = cache / f"gen_r{rooms}_s{subdiv}_{'uv1' if uv1 else 'nouv1'}.glb"
    meta = path.with_suffix(".json")
    if path.exists() and meta.exists():
        return path, json.loads(meta.read_text())
    t = time.perf_counter()
    info = asdict(scenegen.generate(path, rooms=rooms, subdiv=subdiv, uv1=uv1))
    info["generate_s"] = time.perf_counter() - t
    meta.write_text(json.dumps(info))
    return path, info


def bake_child(scene: Path, timeout: float) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    with tempfile.TemporaryDirectory(prefix="gpubake-scale-") as d:
        out = Path(d) / "res.json"
        try:
            subprocess.run([sys.executable, "-c", _CHILD, str(scene), str(Path(d) / "out"),
                            str(out)], env=env, check=True, timeout=timeout)
        except subprocess.TimeoutExpired:
            return {"error": f"timed out after {timeout:.0f} s"}
        except subprocess.CalledProcessError as exc:
            return {"error": f"exit code {exc.returncode}"}
        return json.loads(out.read_text())


def cases(sizes: list[str], four: bool, no_uv1: bool) -> list[tuple[str, int, int, bool]]:
    from gpubake.scenegen import PRESETS

    names = list(sizes) + (["4M"] if four and "4M" not in sizes else [])
    out = []
    for n in names:
        out.append((n, PRESETS[n]["rooms"], PRESETS[n]["subdiv"], True))
    if "1M" in names:
        out.append(("110k (12 rooms x1)", 12, 1, True))
    if no_uv1:
        for n in names:
            if n == "4M":
                continue  # xatlas on 4M triangles is out of the time budget
            out.append((n, PRESETS[n]["rooms"], PRESETS[n]["subdiv"], False))
    return out


def fit(rows: list[dict]) -> dict:
    """t_stage = a + b T + c X over rows (least squares, non-negative not enforced)."""
    ok = [r for r in rows if "error" not in r and r["uv1"]]
    if len(ok) < 3:
        return {}
    T = np.array([r["triangles"] for r in ok], float)
    X = np.array([r["covered"] for r in ok], float)
    A = np.stack([np.ones_like(T), T, X], axis=1)
    out = {}
    for s in (*STAGES, "total"):
        if not all(s in r["timings"] for r in ok):
            continue
        y = np.array([r["timings"][s] for r in ok])
        coef, *_ = np.linalg.lstsq(A, y, rcond=None)
        out[s] = {"a_s": coef[0], "us_per_triangle": coef[1] * 1e6,
                  "ns_per_texel": coef[2] * 1e9}
    return out


def run(sizes=("10k", "100k", "1M"), four=False, no_uv1=True, repeat=3, timeout=1200.0,
        cache: Path | None = None, repeat_large: int = 1) -> dict:
    cache = cache or Path(tempfile.gettempdir()) / "gpubake-bench"
    rows = []
    for name, rooms, subdiv, uv1 in cases(list(sizes), four, no_uv1):
        path, info = scene_for(rooms, subdiv, uv1, cache)
        n = repeat if info["triangles"] < 200_000 and rooms <= 3 else repeat_large
        runs = []
        for _ in range(n):
            print(f"  {name} uv1={uv1}: baking ({info['triangles']:,} triangles)",
                  file=sys.stderr)
            r = bake_child(path, timeout)
            runs.append(r)
            if "error" in r:
                break
        good = [r for r in runs if "error" not in r]
        row = {"name": name, "rooms": rooms, "subdiv": subdiv, "uv1": uv1,
               "triangles": info["triangles"], "file_mb": info["bytes"] / 2**20, "runs": len(good)}
        if not good:
            row["error"] = runs[-1]["error"]
        else:
            row["timings"] = {s: median([r["timings"].get(s, 0.0) for r in good])
                              for s in (*STAGES, "total")}
            row["totals"] = [r["timings"]["total"] for r in good]
            for k in ("pages", "utilisation", "covered", "page_texels", "charts", "faces",
                      "minimisation"):
                row[k] = good[0].get(k)
            row["rss_mb"] = max(r["rss_kb"] for r in good) / 1024
            row["rss_workers_mb"] = max(r["rss_workers_kb"] for r in good) / 1024
        rows.append(row)
        if "timings" in row:
            print(f"    total {row['timings']['total']:.1f} s, {row['pages']} pages, "
                  f"RSS {row['rss_mb']:.0f} MB", file=sys.stderr)
    return {"machine": {**machine(), "renderer": renderer()}, "rows": rows, "fit": fit(rows)}


def tables(res: dict) -> str:
    m = res["machine"]
    out = [f"{m.get('cpu', '?')}, {m['cpus']} cores, {m['renderer']}, "
           f"LP_NUM_THREADS={m['LP_NUM_THREADS']}, load {m.get('loadavg')}, {m['date']}, "
           f"gpubake {m.get('commit', '?')}"]
    rows = []
    for r in res["rows"]:
        if "error" in r:
            rows.append([r["name"], "yes" if r["uv1"] else "no", r["triangles"], r["error"]]
                        + [""] * 14)
            continue
        t = r["timings"]
        lp = t["layout"]
        other = t["total"] - sum(t.get(k, 0.0) for k in STAGES if k != "minimise")
        rows.append([r["name"], "yes" if r["uv1"] else "no", r["triangles"], r["runs"],
                     t["load"], t["layout"], t["bake"], t["color"], other, t["pack"],
                     t["export"], t["total"],
                     " / ".join(f"{v:.1f}" for v in r.get("totals", [])),
                     f"{100 * lp / t['total']:.1f} %", r["pages"],
                     r["covered"],
                     f"{100 * r['utilisation']:.1f} %", r["rss_mb"], r["rss_workers_mb"]])
    out.append(fmt_table(["scene", "TEXCOORD_1", "triangles", "runs", "load s", "layout s",
                          "bake s", "color s", "minimise (+ rest) s", "pack (gutter) s",
                          "export s", "total s", "totals of the runs s",
                          "layout (charts + rect packing) share", "pages", "covered texels",
                          "utilisation",
                          "peak RSS MB", "xatlas workers peak RSS MB"], rows,
                         "**Scaling (median wall time per stage over the runs)**"))
    if res.get("fit"):
        rows = [[s, f["a_s"], f["us_per_triangle"], f["ns_per_texel"]]
                for s, f in res["fit"].items()]
        out.append(fmt_table(["stage", "constant s", "us per triangle", "ns per covered texel"],
                             rows, "**Cost model, runs with TEXCOORD_1: t = a + b T + c X**"))
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", nargs="*", default=["10k", "100k", "1M"])
    ap.add_argument("--4m", dest="four", action="store_true", help="also the 4M scene")
    ap.add_argument("--uv1-only", action="store_true", help="skip the scenes without TEXCOORD_1")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--repeat-large", type=int, default=1,
                    help="runs of the scenes of more than 3 rooms or 200k triangles")
    ap.add_argument("--timeout", type=float, default=1200.0)
    ap.add_argument("--cache", type=Path)
    add_json_args(ap)
    a = ap.parse_args(argv)
    if print_saved(a, tables):
        return 0
    print(f"LP_NUM_THREADS={set_lp_threads()}")
    res = run(a.sizes, a.four, not a.uv1_only, a.repeat, a.timeout, a.cache, a.repeat_large)
    emit(res, tables, a.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
