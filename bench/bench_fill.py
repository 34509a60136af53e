"""Versions of the gutter fill (``gpubake/post.py``) timed page by page on real pages (A/B).

    python bench/bench_fill.py [REV ...] [--scene SCENE.glb] [--pages 0,1] [--repeat 7]
                               [--json F]

REV: a git revision whose ``gpubake/post.py`` is loaded as a module of its own (``HEAD``,
``ad131df~1``), or ``work`` (the checkout's file as it is; the default is ``work``
alone). The pages: the scene's layout (default options) baked once by ``GLBaker``, each
page as the write pass fills it (``pagestore.page_rgba``: RGBA32F with the owner's bits
in alpha, ``fill_gutter(..., inplace=True, channels=3)``). Process memory as the command
line sets it (``gpubake.memory.tune_process_memory``). One warm-up fill per version
and page, then ``--repeat`` rounds, the versions alternated within each page of a round
(this machine's speed drifts over minutes); each fill works on a fresh copy of the
page, the copy not timed. Printed per page: size, covered share, ring and far (push-pull)
texels, each version's median and its ratio to the first version's, and whether every
version's filled page is byte-identical to the first's. Default scene: the room.
"""

from __future__ import annotations

import argparse
import hashlib
import importlib.util
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
for _p in (ROOT, HERE):
    if str(_p) not in sys.path:
        sys.path.insert(0, str(_p))


def load_version(rev: str):
    """``gpubake/post.py`` at ``rev`` (``work``: the checkout's) as a module of its own."""
    if rev == "work":
        text = (ROOT / "gpubake" / "post.py").read_text()
    else:
        text = subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:gpubake/post.py"],
                              check=True, capture_output=True, text=True).stdout
    name = "bench_fill_post_" + hashlib.sha1(rev.encode()).hexdigest()[:8]
    spec = importlib.util.spec_from_loader(name, loader=None)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod  # (dataclasses and the like look their module up)
    exec(compile(text, f"{rev}:gpubake/post.py", "exec"), mod.__dict__)
    return mod


def baked_pages(scene_path: Path, pages: list[int] | None) -> tuple[list, str]:
    """[(page index, RGBA32F page as the write pass fills it, covered mask)], renderer."""
    from gpubake.exchange.gltf import load_gltf
    from gpubake.gl.session import shared_session
    from gpubake.layout import make_charts, pack_charts, page_inputs
    from gpubake.options import BakeOptions
    from gpubake.pagestore import page_rgba
    from gpubake.pipeline import make_baker

    scene = load_gltf(scene_path)
    opts = BakeOptions()
    layout = pack_charts(scene, make_charts(scene, opts.layout), opts.layout)
    bake_page, rend = make_baker(scene, opts, gl=shared_session())
    out = []
    for p in pages if pages is not None else range(layout.page_count):
        inp = page_inputs(scene, layout, p)
        size = tuple(int(v) for v in layout.page_sizes[p])
        page = bake_page(p, size, inp.faces, inp.first)
        out.append((p, page_rgba(page).copy(), page.owner >= 0))
    return out, rend


def time_versions(pages: list, versions: dict, repeat: int) -> list[dict]:
    """Per page: each version's fill times (``repeat`` rounds after a warm-up), the ring
    and far texel counts, and whether its result is byte-identical to the first
    version's. ``pages``: [(index, (H, W, 4) float32, (H, W) bool)]; ``versions``:
    {label: module with fill_gutter and ring_sources}."""
    rows = []
    for p, rgba, covered in pages:
        first = next(iter(versions.values()))
        t, _, far = first.ring_sources(covered, 16) if covered.any() and not covered.all() \
            else (np.zeros(0), None, ~covered)
        times: dict[str, list[float]] = {k: [] for k in versions}
        want = None
        same = {}
        for k, mod in versions.items():  # warm-up, and the bytes
            a = rgba.copy()
            mod.fill_gutter(a, covered, inplace=True, channels=3)
            if want is None:
                want = a
            same[k] = a.tobytes() == want.tobytes()
        for _ in range(repeat):
            for k, mod in versions.items():
                a = rgba.copy()
                t0 = time.perf_counter()
                mod.fill_gutter(a, covered, inplace=True, channels=3)
                times[k].append(time.perf_counter() - t0)
        rows.append({"page": p, "size": [int(covered.shape[1]), int(covered.shape[0])],
                     "covered": float(covered.mean()), "ring": int(t.size),
                     "far": int(far.sum()), "times": times, "same": same})
    return rows


def tables(res: dict) -> str:
    from bench_bake import fmt_table, median

    labels = res["versions"]
    head = [f"`{k}` s" for k in labels]
    rows = []
    tot = {k: 0.0 for k in labels}
    for r in res["rows"]:
        med = {k: median(r["times"][k]) for k in labels}
        for k in labels:
            tot[k] += med[k]
        rows.append([r["page"], "x".join(map(str, r["size"])), r["covered"], r["ring"],
                     r["far"], *[med[k] for k in labels],
                     *[med[k] / med[labels[0]] for k in labels[1:]],
                     "yes" if all(r["same"].values()) else "NO"])
    rows.append(["**total**", "", "", "", "", *[tot[k] for k in labels],
                 *[tot[k] / tot[labels[0]] for k in labels[1:]], ""])
    m = res["machine"]
    return (f"{m.get('cpu', '?')}, {m['cpus']} cores, {m['renderer']}, load "
            f"{m.get('loadavg')}, {m['date']}, gpubake {m.get('commit', '?')}; scene "
            f"{Path(res['scene']).name}, median of {res['repeat']} fills per version and "
            f"page\n" + fmt_table(
                ["page", "size", "covered", "ring texels", "far texels", *head,
                 *[f"`{k}` / `{labels[0]}`" for k in labels[1:]],
                 "bytes = the first version's"], rows,
                "**Gutter fill (`post.fill_gutter`, in place, RGB of the RGBA page) by "
                "version**"))


def main(argv=None) -> int:
    from bench_bake import add_json_args, emit, machine, print_saved, set_lp_threads

    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("revs", nargs="*", default=["work"])
    ap.add_argument("--scene", type=Path, default=ROOT / "gpubake" / "data" / "room.glb")
    ap.add_argument("--pages", help="comma-separated page indices (default: all)")
    ap.add_argument("--repeat", type=int, default=7)
    add_json_args(ap)
    a = ap.parse_args(argv)
    if print_saved(a, tables):
        return 0
    set_lp_threads()  # and the command line's process memory settings
    versions = {rev: load_version(rev) for rev in a.revs}
    pages, rend = baked_pages(a.scene, [int(x) for x in a.pages.split(",")] if a.pages
                              else None)
    rows = time_versions(pages, versions, a.repeat)
    res = {"machine": {**machine(), "renderer": rend}, "scene": str(a.scene),
           "versions": list(versions), "repeat": a.repeat, "rows": rows}
    emit(res, tables, a.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
