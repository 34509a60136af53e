"""The machine's floor for a bake's page work, side by side with a real bake (issue 16).

    python bench/bench_floor.py [--halls 27] [--subdiv 2] [--quick] [--repeat 1]
                                [--timeout 1200] [--cache DIR] [--keep DIR] [--json F]
                                [--variant '--page-spill disk' ...]

Scene: :func:`gpubake.scenegen.generate_halls` (the "hall building": tiled floor
texture at 560 texels/m, textured table and painting, translucent shades, a
self-luminous panel, TEXCOORD_1 given; ``--halls 27 --subdiv 2`` = 1.05 M triangles,
160 pages of 2048^2). ``--quick``: 2 halls, subdiv 1 (a smoke run).

1. **Wall**: ``python -m gpubake bake SCENE -o OUT`` with default options, in a child
   process (``--repeat`` runs, median), end-to-end wall time including interpreter start
   and load; the stage timings, pages and covered texels come from its ``report.json``,
   the peak RSS from the child's ``ru_maxrss``.
2. **Floor**, in this process, for every page size the bake used:
   (a) fill a whole page with the luminance arithmetic of the bake
   (``bench/ceiling.frag`` through :class:`bench_bake.Ceiling`: two page-sized triangles
   into the baker's own RGBA32F + R32I framebuffer, the TEXTURED variant of the floor
   material: barycentrics, interpolation, bilinear texture with wrap, the L formula; no
   coverage emulation), (b) read the RGBA32F attachment back as float (``read_into``
   a preallocated array, as ``GLBaker`` does; the R32I owner read is printed apart and
   not in the floor), (c) encode each of the bake's own pages (its ``atlas_NNN.png``,
   decoded) as PNG with :func:`gpubake.exchange.images.write_image` (``--png fast``,
   the default: the bake's own writer, ISA-L's deflate). floor = sum over pages of
   a + b + c; medians of 3 after a warm-up. Printed beside it: (c') the same pages
   through libpng's zlib level 1 (issue 16's definition of the floor, from before the
   bake wrote its pages with ISA-L) and floor / wall with (c') in place of (c).
   (a) and (b) are measured twice, right before the bakes (the page sizes from the
   same layout, made in this process) and right after them, and the floor takes their
   mean: this machine's speed drifts by up to 2x within minutes, and a floor measured
   in one minute against a wall of another moved the ratio by ~0.1. The ratios with
   the before and the after floor are printed too: their spread is the drift's.

Printed: floor s/page, wall s/page, floor/wall, machine, commit, stage timings.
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

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))

from bench_bake import (  # noqa: E402
    STAGES,
    Ceiling,
    add_json_args,
    emit,
    fmt_table,
    machine,
    median,
    print_saved,
    renderer,
    set_lp_threads,
)


def hall_scene(halls: int, subdiv: int, cache: Path) -> tuple[Path, dict]:
    from dataclasses import asdict

    from gpubake import scenegen

    cache.mkdir(parents=True, exist_ok=True)
    path = cache / f"halls_h{halls}_s{subdiv}.glb"
    meta = path.with_suffix(".json")
    if path.exists() and meta.exists():
        return path, json.loads(meta.read_text())
    t = time.perf_counter()
    info = asdict(scenegen.generate_halls(path, halls=halls, subdiv=subdiv))
    info["generate_s"] = time.perf_counter() - t
    meta.write_text(json.dumps(info))
    return path, info


def bake_cli(scene: Path, out: Path, timeout: float, extra: tuple[str, ...] = ()) -> dict:
    """One end-to-end ``gpubake bake`` (default options + ``extra``) in a child process;
    its own peak RSS and CPU time from ``wait4``."""
    import threading

    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    cmd = [sys.executable, "-m", "gpubake", "bake", str(scene), "-o", str(out), "--overwrite",
           *extra]
    t = time.perf_counter()
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL)
    timer = threading.Timer(timeout, proc.kill)
    timer.start()
    try:
        _, status, ru = os.wait4(proc.pid, 0)
    finally:
        timer.cancel()
    proc.returncode = os.waitstatus_to_exitcode(status)
    wall = time.perf_counter() - t
    if proc.returncode < 0:
        return {"error": f"killed (signal {-proc.returncode}; timeout {timeout:.0f} s)"}
    if proc.returncode:
        return {"error": f"exit code {proc.returncode}"}
    rep = json.loads((out / "report.json").read_text())
    at = rep["atlases"]
    return {"wall": wall, "timings": rep["timings_s"], "pages": at["count"],
            "sizes": [list(s) for s in at["sizes"]], "covered": at["covered_texels"],
            "utilisation": at.get("utilisation_overall"),
            "triangles": rep["input"].get("triangles"),
            "page_spill": at.get("page_spill"),
            "spilled": sum(at.get("float_pages_spilled", {}).values()),
            "redrawn": sum(at.get("float_pages_redrawn", {}).values()),
            "cpu_s": ru.ru_utime + ru.ru_stime, "rss_mb": ru.ru_maxrss / 1024}


def page_pngs(out: Path) -> list[Path]:
    return sorted(p for p in out.rglob("atlas_*.png"))


def layout_sizes(scene) -> list[tuple[int, int]]:
    """The page sizes of the (loaded) scene's layout with default options (as the bake
    makes it)."""
    from gpubake.layout import make_charts, pack_charts
    from gpubake.options import BakeOptions

    opts = BakeOptions()
    layout = pack_charts(scene, make_charts(scene, opts.layout), opts.layout)
    return [tuple(int(v) for v in s) for s in layout.page_sizes]


def fill_probe(scene, sizes: list[tuple[int, int]], reps: int = 3) -> dict:
    """(a) fill and (b) float read-back (and the owner read) per page size of the
    (loaded) scene: medians."""
    import numpy as np

    from gpubake.gl.bake import GLBaker
    from gpubake.gl.session import shared_session

    session = shared_session()
    ctx = session.make_current()
    baker = GLBaker(session, scene.materials, scene.textures)
    ceil = Ceiling(ctx, baker)
    mat = next(i for i, m in enumerate(scene.materials) if m.name == "floor_tiles")
    per_size = {}
    for size in sorted(set(sizes)):
        ceil.fill(size, mat)  # warm-up: compile, texture upload, framebuffer
        fills = [ceil.fill(size, mat) for _ in range(reps)]
        rgba = np.empty((size[1], size[0], 4), np.float32)
        lum_reads = []
        for _ in range(reps):
            ctx.finish()
            t = time.perf_counter()
            baker._lum.read_into(rgba)
            lum_reads.append(time.perf_counter() - t)
        owner_reads = []
        for _ in range(reps):
            t = time.perf_counter()
            baker._owner.read()
            owner_reads.append(time.perf_counter() - t)
        per_size[f"{size[0]}x{size[1]}"] = {
            "fill_s": median([a for a, _ in fills]), "read_float_s": median(lum_reads),
            "read_owner_s": median(owner_reads)}
    baker.release()
    return per_size


def floor(scene_path: Path, sizes: list[tuple[int, int]], pngs: list[Path],
          reps: int = 3, before: dict | None = None) -> dict:
    """(a) fill + (b) float read-back per page size, (c) PNG encode of every real page.
    before: :func:`fill_probe` of the same sizes before the bake: (a) and (b) are then
    the mean of that and this one (both kept: ``fill_before_s``, ``fill_after_s``...)."""
    import OpenImageIO as oiio

    from gpubake.exchange.gltf import load_gltf
    from gpubake.exchange.images import PNG_COMPRESSION, _encode, write_image
    from gpubake.outdir import atomic_file

    after = fill_probe(load_gltf(str(scene_path)), sizes, reps)
    if before is not None:  # a size only the final layout has (minimisation): after's
        before = {k: before.get(k, v) for k, v in after.items()}
    per_size = {}
    for key, a in after.items():
        b = (before or {}).get(key, a)
        per_size[key] = {k: (a[k] + b[k]) / 2 for k in a}
    encodes, libpng = [], []
    level, filt = PNG_COMPRESSION["fast"]
    with tempfile.TemporaryDirectory(prefix="gpubake-floor-") as d:
        for p in pngs:
            inp = oiio.ImageInput.open(str(p))
            px = inp.read_image(format=oiio.UINT8)
            inp.close()
            dst = str(Path(d) / p.name)
            ts, tl = [], []
            for _ in range(reps if len(pngs) <= 8 else 1):
                t = time.perf_counter()
                write_image(dst, px, png="fast")  # the bake's own writer
                ts.append(time.perf_counter() - t)
                # issue 16's floor: libpng's zlib level 1 + up filter through OpenImageIO
                spec = oiio.ImageSpec(px.shape[1], px.shape[0], px.shape[2], oiio.UINT8)
                spec.attribute("png:compressionLevel", level)
                spec.attribute("png:filter", filt)
                t = time.perf_counter()
                data = _encode(oiio, dst, spec, px)
                with atomic_file(dst) as f:
                    f.write(data)
                tl.append(time.perf_counter() - t)
            encodes.append(median(ts))
            libpng.append(median(tl))
    def total(sizes_: dict, part: str) -> float:
        return sum(sizes_[f"{w}x{h}"][part] for w, h in sizes)

    fill = total(per_size, "fill_s")
    read = total(per_size, "read_float_s")
    enc = sum(encodes)
    res = {"per_size": per_size, "fill_s": fill, "read_float_s": read, "encode_s": enc,
           "encode_libpng_s": sum(libpng), "encode_pages": len(encodes),
           "total_s": fill + read + enc, "total_libpng_s": fill + read + sum(libpng)}
    for when, probe in (("before", before), ("after", after)):
        if probe is not None:
            res[f"fill_{when}_s"] = total(probe, "fill_s")
            res[f"read_float_{when}_s"] = total(probe, "read_float_s")
            res[f"total_{when}_s"] = res[f"fill_{when}_s"] + res[f"read_float_{when}_s"] + enc
            res[f"total_libpng_{when}_s"] = res[f"total_{when}_s"] - enc + sum(libpng)
    return res


def run(halls: int, subdiv: int, repeat: int, timeout: float, cache: Path,
        keep: Path | None, variants: list[str] = ()) -> dict:
    scene, info = hall_scene(halls, subdiv, cache)
    # the floor's fill and read-back right before the bakes too (its mean with the one
    # after them is the floor): the page sizes of the same layout
    from gpubake.exchange.gltf import load_gltf

    loaded = load_gltf(str(scene))  # once for both (the bake loads its own)
    before = fill_probe(loaded, sorted(set(layout_sizes(loaded))))
    del loaded
    runs = []
    also: dict[str, list[dict]] = {v: [] for v in variants}
    with tempfile.TemporaryDirectory(prefix="gpubake-floor-bake-") as d:
        out = keep or Path(d) / "out"
        for i in range(repeat):
            # the variants interleaved with the default bake (the machine's load drifts)
            for v in variants:
                print(f"  bake {i + 1}/{repeat} [{v}]", file=sys.stderr)
                r = bake_cli(scene, Path(d) / "variant", timeout, tuple(v.split()))
                also[v].append(r)
                if "error" not in r:
                    print(f"    {r['wall']:.1f} s", file=sys.stderr)
            print(f"  bake {i + 1}/{repeat}: {info['triangles']:,} triangles", file=sys.stderr)
            r = bake_cli(scene, out, timeout)
            runs.append(r)
            if "error" in r:
                return {"machine": {**machine(), "renderer": renderer()}, "scene": info,
                        "error": r["error"]}
            print(f"    {r['wall']:.1f} s, {r['pages']} pages", file=sys.stderr)
        pngs = page_pngs(out)
        sizes = [tuple(s) for s in runs[0]["sizes"]]
        print(f"  floor: {len(sizes)} pages, {len(pngs)} PNGs", file=sys.stderr)
        fl = floor(scene, sizes, pngs, before=before)
    pages = runs[0]["pages"]
    wall = median([r["wall"] for r in runs])
    timings = {s: median([r["timings"].get(s, 0.0) for r in runs])
               for s in (*STAGES, "total")}
    return {"machine": {**machine(), "renderer": renderer()}, "scene": info,
            "halls": halls, "subdiv": subdiv, "pages": pages, "covered": runs[0]["covered"],
            "utilisation": runs[0]["utilisation"], "walls": [r["wall"] for r in runs],
            "wall_s": wall, "timings": timings, "floor": fl,
            "floor_per_page": fl["total_s"] / pages, "wall_per_page": wall / pages,
            "ratio": fl["total_s"] / wall, "ratio_libpng": fl["total_libpng_s"] / wall,
            "ratio_before": fl["total_before_s"] / wall,
            "ratio_after": fl["total_after_s"] / wall,
            "ratio_libpng_before": fl["total_libpng_before_s"] / wall,
            "ratio_libpng_after": fl["total_libpng_after_s"] / wall,
            "rss_children_mb": max(r["rss_mb"] for r in runs),
            "runs": runs, "variants": also}


def tables(res: dict) -> str:
    m = res["machine"]
    out = [f"{m.get('cpu', '?')}, {m['cpus']} cores, {m['renderer']}, "
           f"LP_NUM_THREADS={m['LP_NUM_THREADS']}, load {m.get('loadavg')}, {m['date']}, "
           f"gpubake {m.get('commit', '?')}"]
    sc = res["scene"]
    if "error" in res:
        return "\n".join(out + [f"bake failed: {res['error']}"])
    fl = res["floor"]
    n = res["pages"]
    out.append(fmt_table(
        ["scene", "triangles", "pages", "covered texels", "utilisation", "wall s (runs)",
         "wall s/page", "floor s/page", "floor / wall", "peak RSS MB (bake)"],
        [[f"{res['halls']} halls x subdiv {res['subdiv']}", sc["triangles"], n,
          res["covered"], f"{100 * (res['utilisation'] or 0):.1f} %",
          " / ".join(f"{w:.1f}" for w in res["walls"]), res["wall_per_page"],
          res["floor_per_page"], f"{res['ratio']:.2f}", res["rss_children_mb"]]],
        "**Floor vs wall (end-to-end `gpubake bake`, default options)**"))
    rows = []
    for name, rs in [("default options", res.get("runs", []))] + list(
            res.get("variants", {}).items()):
        for r in rs:
            if "error" in r:
                rows.append([name, r["error"], *[""] * 8])
                continue
            rows.append([name, r["wall"], r["wall"] / n, res["floor_per_page"],
                         f"{res['floor']['total_s'] / r['wall']:.2f}", r.get("page_spill"),
                         r.get("spilled"), r.get("redrawn"), r.get("cpu_s"), r.get("rss_mb")])
    if rows:
        out.append(fmt_table(
            ["bake", "wall s", "wall s/page", "floor s/page", "floor / wall", "page spill",
             "float pages to disk", "pages drawn again", "CPU s", "peak RSS MB"], rows,
            "**Every bake of the run (variants interleaved with the default bake)**"))
    rows = [[k, v["fill_s"], v["read_float_s"], v["read_owner_s"]]
            for k, v in fl["per_size"].items()]
    out.append(fmt_table(["page size", "(a) fill s", "(b) RGBA32F read s",
                          "R32I owner read s (not in the floor)"], rows,
                         "**Floor per page size (median of 3)**"))
    out.append(fmt_table(
        ["part", "total s", "s/page"],
        [["(a) fill", fl["fill_s"], fl["fill_s"] / n],
         ["(b) float read-back", fl["read_float_s"], fl["read_float_s"] / n],
         [f"(c) PNG encode (fast) of the {fl['encode_pages']} real pages", fl["encode_s"],
          fl["encode_s"] / n],
         ["floor", fl["total_s"], fl["total_s"] / n],
         ["(c') the same pages through libpng (zlib 1 + up: issue 16's encode)",
          fl.get("encode_libpng_s", float("nan")), fl.get("encode_libpng_s", float("nan")) / n],
         ["floor with (c') for (c): floor / wall "
          f"{res.get('ratio_libpng', float('nan')):.2f}",
          fl.get("total_libpng_s", float("nan")), fl.get("total_libpng_s", float("nan")) / n]],
        "**Floor parts** ((a) and (b): the mean of the probes before and after the bakes)"))
    if "fill_before_s" in fl:
        nan = float("nan")
        out.append(fmt_table(
            ["probe", "(a) fill s/page", "(b) read s/page", "floor s/page", "floor / wall",
             "floor / wall with (c')"],
            [[when, fl[f"fill_{when}_s"] / n, fl[f"read_float_{when}_s"] / n,
              fl[f"total_{when}_s"] / n, f"{res.get(f'ratio_{when}', nan):.2f}",
              f"{res.get(f'ratio_libpng_{when}', nan):.2f}"] for when in ("before", "after")],
            "**The floor's fill measured before and after the bakes** (the spread: the "
            "machine's drift)"))
    t = res["timings"]
    out.append(fmt_table([*STAGES, "total (report)", "wall (CLI)"],
                         [[*(t.get(s, 0.0) for s in STAGES), t["total"], res["wall_s"]]],
                         "**Stage timings of the bake (report.json, s; median)**"))
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--halls", type=int, default=27)
    ap.add_argument("--subdiv", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="2 halls, subdiv 1 (smoke run)")
    ap.add_argument("--repeat", type=int, default=1, help="bake runs (median)")
    ap.add_argument("--timeout", type=float, default=1200.0)
    ap.add_argument("--cache", type=Path,
                    default=Path(tempfile.gettempdir()) / "gpubake-bench")
    ap.add_argument("--keep", type=Path, help="bake into this folder and keep it")
    ap.add_argument("--variant", action="append", default=[], metavar="ARGS",
                    help="also bake with these extra CLI arguments (e.g. '--page-spill "
                         "disk'), interleaved with the default bake; repeatable")
    add_json_args(ap)
    a = ap.parse_args(argv)
    if print_saved(a, tables):
        return 0
    if a.quick:
        a.halls, a.subdiv = 2, 1
    print(f"LP_NUM_THREADS={set_lp_threads()}")
    res = run(a.halls, a.subdiv, a.repeat, a.timeout, a.cache, a.keep, a.variant)
    emit(res, tables, a.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
