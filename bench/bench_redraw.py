"""A page's second draw, given the owner map of its first (pass 2 with ``--page-spill
redraw``, the default on GL): the faces' triangles with every fragment but the owner's
discarded (``OWNED``), against quads over the faces' tiles reading each texel's face from
storage buffers (``DEFERRED``, ``GLBaker.deferred_redraw``), on the hall building.

    python bench/bench_redraw.py [--halls 27] [--subdiv 2] [--pages 8] [--repeat 3]
                                 [--cache DIR] [--json F]

For ``--pages`` pages spread over the layout (default options' full-density layout):
the first draw, then the two redraws alternated ``--repeat`` times (medians), each
checked bit for bit against the first draw (luminance and owner). Printed per page:
faces, covered texels, the three times (draw + read back, as ``GLBaker.bake_page``),
deferred / owned; and the sums.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
for p in (ROOT, HERE):
    if str(p) not in sys.path:
        sys.path.insert(0, str(p))

from bench_bake import add_json_args, emit, fmt_table, machine, median, print_saved  # noqa: E402
from bench_floor import hall_scene  # noqa: E402


def run(halls: int, subdiv: int, npages: int, repeat: int, cache: Path) -> dict:
    import numpy as np

    from bench_bake import set_lp_threads
    from gpubake.exchange.gltf import load_gltf
    from gpubake.gl.bake import GLBaker
    from gpubake.gl.session import shared_session
    from gpubake.layout import LayoutOptions, make_charts, pack_charts, page_inputs

    lp = set_lp_threads()
    path, _ = hall_scene(halls, subdiv, cache)
    scene = load_gltf(path)
    opts = LayoutOptions()
    layout = pack_charts(scene, make_charts(scene, opts), opts)
    session = shared_session()
    baker = GLBaker(session, scene.materials, scene.textures)
    pages = sorted(set(np.linspace(0, layout.page_count - 1, npages).round().astype(int)))
    rows = []
    try:
        for p in pages:
            inp = page_inputs(scene, layout, int(p))
            size = tuple(int(v) for v in layout.page_sizes[p])
            baker.bake_page(p, size, inp.faces, inp.first)  # compiles, uploads
            session.finish()
            t = time.perf_counter()
            first = baker.bake_page(p, size, inp.faces, inp.first)
            t_first = time.perf_counter() - t
            lum, hint = first.luminance.copy(), first.owner.copy()
            times: dict[str, list[float]] = {"owned": [], "deferred": []}
            for _ in range(repeat):
                for way in ("owned", "deferred"):
                    baker.deferred_redraw = way == "deferred"
                    session.finish()
                    t = time.perf_counter()
                    again = baker.bake_page(p, size, inp.faces, inp.first, owner_hint=hint)
                    times[way].append(time.perf_counter() - t)
                    same = (np.array_equal(again.owner, hint) and np.array_equal(
                        again.luminance.view(np.uint32), lum.view(np.uint32)))
                    if not same:
                        raise SystemExit(f"page {p}: the {way} redraw differs from the "
                                         "first draw")
            baker.deferred_redraw = True
            row = {"page": int(p), "faces": int(inp.faces.xy.shape[0]),
                   "covered": int((hint >= 0).sum()), "first": t_first,
                   "owned": median(times["owned"]), "deferred": median(times["deferred"])}
            rows.append(row)
            print(f"page {p}: {row['faces']:,} faces, {row['covered']:,} texels, first "
                  f"{t_first:.3f} s, owned {row['owned']:.3f} s, deferred "
                  f"{row['deferred']:.3f} s", file=sys.stderr, flush=True)
    finally:
        baker.release()
    tot = {k: sum(r[k] for r in rows) for k in ("first", "owned", "deferred")}
    return {"machine": machine(), "lp_threads": lp, "scene": str(path),
            "triangles": scene.triangle_count, "pages_total": layout.page_count,
            "repeat": repeat, "rows": rows, "sums": tot,
            "deferred_over_owned": tot["deferred"] / tot["owned"],
            "deferred_over_first": tot["deferred"] / tot["first"]}


def tables(res: dict) -> str:
    rows = [[r["page"], f"{r['faces']:,}", f"{r['covered']:,}", f"{r['first']:.3f}",
             f"{r['owned']:.3f}", f"{r['deferred']:.3f}", f"{r['deferred'] / r['owned']:.2f}"]
            for r in res["rows"]]
    s = res["sums"]
    rows.append(["sum", "", "", f"{s['first']:.3f}", f"{s['owned']:.3f}",
                 f"{s['deferred']:.3f}", f"{res['deferred_over_owned']:.2f}"])
    return fmt_table(["page", "faces", "covered", "first draw s", "owned redraw s",
                      "deferred redraw s", "deferred / owned"], rows,
                     title=f"Redraws given the owner map, {res['triangles']:,} triangles, "
                           f"{res['pages_total']} pages; medians of {res['repeat']}, "
                           f"every redraw bit-identical to the first draw")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--halls", type=int, default=27)
    ap.add_argument("--subdiv", type=int, default=2)
    ap.add_argument("--pages", type=int, default=8)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--cache", type=Path, default=Path("/tmp/gpubake-bench"))
    add_json_args(ap)
    a = ap.parse_args(argv)
    if print_saved(a, tables):
        return 0
    res = run(a.halls, a.subdiv, a.pages, a.repeat, a.cache)
    emit(res, tables, a.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
