"""Texture-aligned charts against resampled ones (issue 13), side by side.

    python bench/bench_align.py [--repeat 3] [--points 200000] [--json F]

Scenes: the demo room (gpubake/data/room.glb), and one hall of the hall building
(``gpubake.scenegen.generate_halls(halls=1, subdiv=1)``: a 10 x 7 m tiled floor at 560
texels/m, a textured table and a painting) without TEXCOORD_1 (xatlas charts) and with
it (its own 0.5 m floor-panel charts). Each scene is baked with the default options
(``--hdr`` added) and with ``--no-texture-align``, the two interleaved, ``--repeat``
times; wall time and stage times are medians. The error is bench_error.py's: a
viewer's bilinear lookup of the EXR pages at random surface points against the exact L
(source texture sampled bilinearly there), relative, p99 over the front sides of
untextured surfaces, textured surfaces on aligned charts and on resampled charts.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
for p in (ROOT, HERE):
    if str(p) not in sys.path:
        sys.path.insert(0, str(p))

from bench_bake import fmt_table, machine, renderer, set_lp_threads  # noqa: E402
from bench_error import capture_layout, evaluate, exact_luminance, sample_points  # noqa: E402


def scenes(cache: Path) -> list[tuple[str, Path]]:
    from gpubake import scenegen

    out = [("room", ROOT / "gpubake" / "data" / "room.glb")]
    for uv1 in (False, True):
        p = cache / f"hall1_uv1{int(uv1)}.glb"
        scenegen.generate_halls(p, halls=1, subdiv=1, uv1=uv1)
        out.append((f"hall, {'TEXCOORD_1 panels' if uv1 else 'xatlas charts'}", p))
    return out


def run(repeat: int, points: int) -> dict:
    from gpubake.layout import LayoutOptions
    from gpubake.pipeline import BakeOptions, bake

    rows = []
    with tempfile.TemporaryDirectory(prefix="gpubake-align-") as d:
        d = Path(d)
        for name, path in scenes(d):
            got: dict[bool, dict] = {True: {"walls": [], "t": []}, False: {"walls": [], "t": []}}
            for k in range(repeat):
                for al in (True, False):
                    out = d / f"o_{al}_{k}"
                    opts = BakeOptions(layout=LayoutOptions(texture_align=al), hdr=True,
                                       quiet=True)
                    with capture_layout() as cap:
                        t = time.perf_counter()
                        rep = bake(path, out, opts)
                        got[al]["walls"].append(time.perf_counter() - t)
                    got[al]["t"].append(rep["timings_s"])
                    if k == repeat - 1:
                        scene, lay = cap.got["scene"], cap.got["layout"]
                        face, bary = sample_points(scene, lay, points)
                        lx = exact_luminance(scene, lay, face, bary)
                        got[al]["err"] = evaluate(scene, lay, out, rep, face, bary, lx)
                        got[al]["rep"] = rep
            for al in (True, False):
                g, rep = got[al], got[al]["rep"]
                rows.append({
                    "scene": name, "aligned": al, "wall": statistics.median(g["walls"]),
                    "bake": statistics.median(t["bake"] for t in g["t"]),
                    "layout": statistics.median(t["layout"] for t in g["t"]),
                    "pages": rep["atlases"]["count"],
                    "covered": rep["atlases"]["covered_texels"],
                    "alignment": rep["layout"]["texture_alignment"],
                    "capped": rep["layout"]["capped_charts"], **g["err"]})
            a, r = rows[-2], rows[-1]
            print(f"  {name}: aligned {a['wall']:.2f} s, {a['pages']} pages, textured p99 "
                  f"{a['p99_aligned']}; resampled {r['wall']:.2f} s, {r['pages']} pages, "
                  f"p99 {r['p99_resampled']}", file=sys.stderr)
    return {"machine": {**machine(), "renderer": renderer()}, "repeat": repeat,
            "points": points, "rows": rows}


def table(res: dict) -> str:
    m = res["machine"]
    head = (f"{m.get('cpu', '?')}, {m['cpus']} cores, {m['renderer']}, LP_NUM_THREADS="
            f"{m['LP_NUM_THREADS']}, {m['date']}, gpubake {m.get('commit', '?')}; "
            f"{res['points']:,} points, wall = median of {res['repeat']} interleaved runs")

    def pct(v):
        return "-" if v is None else f"{100 * v:.3g} %"

    rows = []
    for r in res["rows"]:
        al = r["alignment"]
        rows.append([r["scene"], "aligned" if r["aligned"] else "--no-texture-align",
                     r["pages"], f"{r['covered']:,}", r["capped"],
                     f"{al['aligned_charts']} / {al['resampled_charts']}", r["wall"],
                     r["bake"], r["layout"], pct(r["p99_untextured"]),
                     pct(r["p99_aligned"]), pct(r["p99_resampled"]), r["rmse8"]])
    out = fmt_table(["scene", "layout", "pages", "covered texels", "capped charts",
                     "textured charts aligned / resampled", "wall s", "bake s", "layout s",
                     "untextured p99", "textured p99, aligned charts",
                     "textured p99, resampled charts", "8-bit RMSE"], rows,
                    "**Texture-aligned vs resampled charts (relative error p99 at random "
                    "points, front sides)**")
    ratios = []
    for a, r in zip(res["rows"][::2], res["rows"][1::2]):
        ratios.append([a["scene"], a["pages"] / r["pages"], a["wall"] / r["wall"],
                       a["covered"] / r["covered"]])
    return head + "\n\n" + out + "\n\n" + fmt_table(
        ["scene", "pages aligned / resampled", "wall aligned / resampled",
         "covered texels aligned / resampled"], ratios, "**Ratios**")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--points", type=int, default=200_000)
    ap.add_argument("--json", type=Path)
    a = ap.parse_args(argv)
    print(f"LP_NUM_THREADS={set_lp_threads()}")
    res = run(a.repeat, a.points)
    if a.json:
        a.json.write_text(json.dumps(res, indent=1))
    print(table(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
