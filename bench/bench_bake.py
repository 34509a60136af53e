"""GPU bake vs the float64 reference, and the bake's texel throughput vs its ceiling.

    python bench/bench_bake.py [--repeat 3] [--large 1M] [--reference-pages 2] [--json F]

Tables printed (and reproduced in BENCHMARKS.md):

1. **GPU vs reference, room scene** -- ``gpubake.pipeline.bake`` end to end with
   ``backend="gl"`` (median of ``--repeat`` runs) and ``backend="reference"``
   (one run, it is slow): total and bake-stage wall time.
2. **GPU vs reference, large scene** (``gpubake.scenegen`` preset, default 1M
   triangles with TEXCOORD_1): the bake stage page by page (GLBaker on every page;
   the reference on ``--reference-pages`` sample pages, extrapolated to all pages
   by covered texels -- the reference needs ~3 us per texel, i.e. many minutes
   for the whole scene). The same-pages ratio is exact, the whole-scene one an
   estimate; both are printed.
3. **Throughput vs ceiling** (room and large scene) -- for every page:
   ``GLBaker.bake_page`` wall time (draw + read back of the RGBA32F luminance and
   R32I owner attachments) vs the *ceiling*: the same framebuffer filled by two
   page-sized triangles running the same per-texel luminance arithmetic
   (``bench/ceiling.frag``: barycentrics, interpolation, bilinear texture with
   wrap, L formula, both outputs; no coverage emulation, no nearest point, no
   per-triangle work). The ceiling of a page mixes the material variants
   (TEXTURED / TRANSMISSIVE / EMISSIVE) in the proportion of the page's covered
   texels. Ratio = (covered texels / bake time) / (page texels / ceiling time),
   given with and without the read-back (which both pay equally).

``LP_NUM_THREADS`` is set to ``os.cpu_count()`` unless already set, and printed.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


#: report.json timing stages, in pipeline order (the benchmarks' columns)
STAGES = ("load", "layout", "bake", "color", "minimise", "pack", "export")

def set_lp_threads() -> str:
    """LP_NUM_THREADS for llvmpipe: explicit, before any GL context exists; and, as the
    command line does, freed memory kept in the process (gpubake.memory)."""
    from gpubake.memory import tune_process_memory

    tune_process_memory()
    os.environ.setdefault("LP_NUM_THREADS", str(os.cpu_count() or 1))
    return os.environ["LP_NUM_THREADS"]


def machine() -> dict:
    """What the numbers were measured on."""
    import platform

    info = {"date": time.strftime("%Y-%m-%d %H:%M %Z"), "cpus": os.cpu_count(),
            "python": platform.python_version(), "LP_NUM_THREADS": os.environ.get(
                "LP_NUM_THREADS"), "platform": platform.platform()}
    try:
        import subprocess

        head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                              capture_output=True, text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--",
                                "gpubake", "shaders"], capture_output=True, text=True,
                               timeout=10).stdout.strip()
        info["commit"] = head + ("+dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        pass
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                info["cpu"] = line.split(":", 1)[1].strip()
                break
        info["loadavg"] = Path("/proc/loadavg").read_text().split()[:3]
    except OSError:
        pass
    return info


def renderer() -> str:
    from gpubake.gl.session import shared_session

    return shared_session().renderer


def fmt_table(headers: list[str], rows: list[list], title: str | None = None) -> str:
    """A Markdown table."""
    def cell(v):
        if isinstance(v, float):
            if v == 0:
                return "0"
            a = abs(v)
            if a >= 1000:
                return f"{v:,.0f}"
            if a >= 10:
                return f"{v:.1f}"
            if a >= 0.01:
                return f"{v:.3f}"
            return f"{v:.2e}"
        if isinstance(v, int):
            return f"{v:,}"
        return str(v)

    out = []
    if title:
        out.append(f"\n{title}\n")
    out.append("| " + " | ".join(headers) + " |")
    out.append("|" + "|".join("---" for _ in headers) + "|")
    for r in rows:
        out.append("| " + " | ".join(cell(v) for v in r) + " |")
    return "\n".join(out)


def add_json_args(ap) -> None:
    """The ``--json F`` / ``--from-json F`` options every benchmark has."""
    ap.add_argument("--json", type=Path, help="also write the raw numbers to this file")
    ap.add_argument("--from-json", type=Path, help="only print the tables of a saved run")


def print_saved(a, tables) -> bool:
    """``--from-json``: print the tables of a saved run; True if it did."""
    if a.from_json:
        print(tables(json.loads(a.from_json.read_text())))
        return True
    return False


def emit(res: dict, tables, json_path) -> None:
    """Write ``res`` to ``--json`` (if given) and print its tables."""
    if json_path:
        json_path.write_text(json.dumps(res, indent=1, default=float))
    print(tables(res))


def median(xs):
    return statistics.median(xs) if xs else float("nan")


# ---------------------------------------------------------------- the ceiling
class Ceiling:
    """Two page-sized triangles through bench/ceiling.vert/.frag into the baker's FBO."""

    def __init__(self, ctx, baker) -> None:
        self.ctx = ctx
        self.baker = baker
        self._progs: dict = {}

    def _program(self, feats: tuple[str, ...]):
        prog = self._progs.get(feats)
        if prog is None:
            head = "#version 450 core\n" + "".join(f"#define {f}\n" for f in feats) + "#line 1\n"
            from gpubake.gl.programs import expand_includes

            frag = expand_includes((HERE / "ceiling.frag").read_text())  # texture.glsl
            prog = self.ctx.program(vertex_shader=head + (HERE / "ceiling.vert").read_text(),
                                    fragment_shader=head + frag)
            self._progs[feats] = prog
        return prog

    def fill(self, size: tuple[int, int], mat_index: int) -> tuple[float, float]:
        """Fill a page of ``size`` with material ``mat_index``'s variant.
        Returns (draw seconds incl. finish, read-back seconds)."""
        import moderngl
        import numpy as np

        ctx = self.ctx
        mat = self.baker.materials[mat_index]
        feats = tuple(sorted(mat.features()))
        if "TEXTURED" in feats:  # the texture's wrap modes compiled in, as GLBaker does
            tex = self.baker.textures[mat.texture]
            feats += (f"WRAP_S {int(tex.wrap_s)}", f"WRAP_T {int(tex.wrap_t)}")
        prog = self._program(feats)
        w, h = size
        tris = np.array([[[0, 0], [w, 0], [w, h]], [[0, 0], [w, h], [0, h]]], np.float32)
        e = np.array([[100.0, 200.0, 300.0], [5000.0, 10.0, 1.0], [1.0, 1.0, 1.0]], np.float32)
        rows = []
        for t in tris:
            for k in range(3):
                r = [*t[0], *t[1], *t[2], *t[k], *e[0], *e[1], *e[2]]
                if "TEXTURED" in feats:
                    r += [*t[0], *t[1], *t[2]]  # one texture pixel per texel (magnification)
                rows.append(r)
        names = ["in_p0", "in_p1", "in_p2", "in_pos", "in_e0", "in_e1", "in_e2"]
        fmt = ["2f", "2f", "2f", "2f", "3f", "3f", "3f"]
        if "TEXTURED" in feats:
            names += ["in_uv0", "in_uv1", "in_uv2"]
            fmt += ["2f", "2f", "2f"]
        data = np.asarray(rows, np.float32)
        fbo = self.baker._framebuffer(tuple(size))
        fbo.use()
        fbo.viewport = (0, 0, w, h)
        ctx.finish()
        t0 = time.perf_counter()
        fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        ctx.enable_only(moderngl.DEPTH_TEST)
        ctx.depth_func = "<"
        vbo = ctx.buffer(data.tobytes())
        vao = ctx.vertex_array(prog, [(vbo, " ".join(fmt), *names)])
        prog["u_page_size"].value = (float(w), float(h))
        prog["u_mat"].value = int(mat_index)
        self.baker._material_table().use(1)
        prog["u_mats"].value = 1
        if "TEXTURED" in feats:
            self.baker._texture(mat.texture).use(0)
            prog["u_tex"].value = 0
        vao.render(moderngl.TRIANGLES)
        ctx.finish()
        t1 = time.perf_counter()
        lum = self.baker._lum.read()
        owner = self.baker._owner.read()
        t2 = time.perf_counter()
        vao.release()
        vbo.release()
        assert len(lum) == w * h * 16 and len(owner) == w * h * 4
        return t1 - t0, t2 - t1


def read_back(baker) -> float:
    t = time.perf_counter()
    baker._lum.read()
    baker._owner.read()
    return time.perf_counter() - t


def throughput(scene, layout, pages=None, repeat: int = 1, progress: bool = True) -> dict:
    """Bake every page (or ``pages``) with GLBaker, and fill it with the ceiling.

    Returns per-page rows and totals (see module docstring)."""
    import numpy as np

    from gpubake.gl.bake import GLBaker
    from gpubake.gl.session import shared_session
    from gpubake.layout import page_inputs

    session = shared_session()  # the one session of this process: Ceiling uses its ctx
    ctx = session.make_current()
    baker = GLBaker(session, scene.materials, scene.textures)
    ceil = Ceiling(ctx, baker)
    pages = range(layout.page_count) if pages is None else pages
    fmat = scene.material[layout.face_tri]
    variant_mat: dict = {}
    for mi, m in enumerate(scene.materials):
        variant_mat.setdefault(tuple(sorted(m.features())), mi)
    ceil_cache: dict = {}

    def ceiling_time(size, feats):
        key = (size, feats)
        if key not in ceil_cache:
            mi = variant_mat[feats]
            ceil.fill(size, mi)  # warm-up (program compile, texture upload)
            ts = [ceil.fill(size, mi) for _ in range(3)]
            ceil_cache[key] = (median([a for a, _ in ts]), median([b for _, b in ts]))
        return ceil_cache[key]

    rows = []
    first = True
    for p in pages:
        inp = page_inputs(scene, layout, p)
        faces, sl = inp.faces, slice(inp.first, inp.first + inp.faces.xy.shape[0])
        size = tuple(int(v) for v in layout.page_sizes[p])
        if first:  # compile every variant of the page before timing
            baker.bake_page(p, size, faces, sl.start)
            first = False
        tb = []
        for _ in range(repeat):
            ctx.finish()
            t = time.perf_counter()
            page = baker.bake_page(p, size, faces, sl.start)
            tb.append(time.perf_counter() - t)
        t_bake = median(tb)
        t_read = median([read_back(baker) for _ in range(2)])
        cov = page.covered
        ncov = int(cov.sum())
        owner_mat = fmat[inp.owners(page.owner)[cov]]  # ring texels: the piece they fill
        fr: dict = {}
        for mi, n in zip(*np.unique(owner_mat, return_counts=True)):
            feats = tuple(sorted(scene.materials[int(mi)].features()))
            fr[feats] = fr.get(feats, 0) + int(n) / max(ncov, 1)
        c_draw = sum(f * ceiling_time(size, v)[0] for v, f in fr.items())
        c_read = sum(f * ceiling_time(size, v)[1] for v, f in fr.items())
        rows.append({"page": int(p), "size": list(size), "faces": sl.stop - sl.start,
                     "covered": ncov, "t_bake": t_bake, "t_read": t_read,
                     "t_ceiling_draw": c_draw, "t_ceiling_read": c_read,
                     "variants": {"+".join(k) or "plain": v for k, v in fr.items()}})
        if progress:
            print(f"  page {p}: {ncov:,} texels, {sl.stop - sl.start:,} faces, bake "
                  f"{t_bake:.3f} s (read {t_read:.3f}), ceiling {c_draw + c_read:.3f} s",
                  file=sys.stderr)
    page_tex = sum(r["size"][0] * r["size"][1] for r in rows)
    cov = sum(r["covered"] for r in rows)
    tb = sum(r["t_bake"] for r in rows)
    tr = sum(r["t_read"] for r in rows)
    cd = sum(r["t_ceiling_draw"] for r in rows)
    crd = sum(r["t_ceiling_read"] for r in rows)
    bake_rate = cov / tb
    ceil_rate = page_tex / (cd + crd)
    bake_rate_draw = cov / max(tb - tr, 1e-9)
    ceil_rate_draw = page_tex / cd
    return {"pages": rows, "page_texels": page_tex, "covered": cov, "t_bake": tb,
            "t_read": tr, "t_ceiling": cd + crd, "t_ceiling_draw": cd,
            "bake_mtexel_s": bake_rate / 1e6, "ceiling_mtexel_s": ceil_rate / 1e6,
            "ratio": bake_rate / ceil_rate,
            "bake_mtexel_s_draw": bake_rate_draw / 1e6,
            "ceiling_mtexel_s_draw": ceil_rate_draw / 1e6,
            "ratio_draw": bake_rate_draw / ceil_rate_draw,
            "draw_calls_per_page": baker.draw_calls / max(1, len(rows) * (repeat + 0))}


def reference_pages(scene, layout, pages) -> list[dict]:
    """Reference bake time of ``pages`` (float64 NumPy), with GLBaker's on the same pages."""
    from gpubake import reference
    from gpubake.layout import page_inputs

    out = []
    for p in pages:
        f = page_inputs(scene, layout, p).faces
        w, h = (int(v) for v in layout.page_sizes[p])
        t = time.perf_counter()
        _, cov, _, _ = reference.bake_page(f.xy, f.e_front, f.e_back, f.uv0, f.material,
                                           scene.materials, scene.textures, w, h)
        out.append({"page": int(p), "t_ref": time.perf_counter() - t, "covered": int(cov.sum())})
        print(f"  reference page {p}: {out[-1]['t_ref']:.1f} s", file=sys.stderr)
    return out


def pipeline_runs(scene_path, backend: str, repeat: int, **kw) -> list[dict]:
    from gpubake.pipeline import BakeOptions, bake

    runs = []
    for _ in range(repeat):
        with tempfile.TemporaryDirectory(prefix="gpubake-bench-") as d:
            t = time.perf_counter()
            rep = bake(scene_path, Path(d) / "out", BakeOptions(backend=backend, quiet=True, **kw))
            wall = time.perf_counter() - t
        runs.append({"wall": wall, **rep["timings_s"], "pages": rep["atlases"]["count"],
                     "covered": rep["atlases"]["covered_texels"]})
    return runs


def large_scene(preset: str, uv1: bool = True, cache: Path | None = None) -> Path:
    """Generate (or reuse) a scenegen preset scene."""
    from gpubake import scenegen

    cache = cache or Path(tempfile.gettempdir()) / "gpubake-bench"
    cache.mkdir(parents=True, exist_ok=True)
    path = cache / f"scene_{preset}_{'uv1' if uv1 else 'nouv1'}.glb"
    if not path.exists():
        scenegen.generate(path, **scenegen.PRESETS[preset], uv1=uv1)
    return path


def run(repeat: int = 3, large: str | None = "1M", ref_pages: int = 2,
        room_reference: bool = True) -> dict:
    import numpy as np

    from gpubake.exchange.gltf import load_gltf
    from gpubake.layout import LayoutOptions, make_layout

    res: dict = {"machine": machine()}
    res["machine"]["renderer"] = renderer()
    room = ROOT / "gpubake" / "data" / "room.glb"
    print("room: GPU pipeline", file=sys.stderr)
    gl_runs = pipeline_runs(room, "gl", repeat)
    res["room_gl"] = gl_runs
    if room_reference:
        print("room: reference pipeline", file=sys.stderr)
        res["room_ref"] = pipeline_runs(room, "reference", 1)
    scene = load_gltf(room)
    layout = make_layout(scene, LayoutOptions())
    print("room: throughput", file=sys.stderr)
    res["room_thr"] = throughput(scene, layout, repeat=repeat)
    if large:
        path = large_scene(large, uv1=True)
        scene = load_gltf(path)
        layout = make_layout(scene, LayoutOptions())
        print(f"{large}: throughput ({layout.page_count} pages)", file=sys.stderr)
        thr = throughput(scene, layout, repeat=1)
        res["large_thr"] = thr
        res["large"] = {"preset": large, "triangles": scene.triangle_count,
                        "pages": layout.page_count}
        # reference on sample pages: the fullest page and one from the middle
        full = [r for r in thr["pages"]]
        order = sorted(full, key=lambda r: -r["covered"])
        picks = sorted({order[0]["page"], full[len(full) // 2]["page"]})[:max(ref_pages, 0)]
        if ref_pages > 2:
            rng = np.random.default_rng(0)
            extra = rng.choice(len(full), size=min(len(full), ref_pages), replace=False)
            picks = sorted(set(picks) | {int(full[i]["page"]) for i in extra})[:ref_pages]
        res["large_ref"] = reference_pages(scene, layout, picks)
    return res


def tables(res: dict) -> str:
    out = []
    m = res["machine"]
    out.append(f"Machine: {m.get('cpu', '?')}, {m['cpus']} cores, {m['renderer']}, "
               f"LP_NUM_THREADS={m['LP_NUM_THREADS']}, load average {m.get('loadavg')}, "
               f"{m['date']}, gpubake {m.get('commit', '?')}")
    g = res["room_gl"]
    rows = [["gl (GLBaker, llvmpipe)", len(g), median([r["total"] for r in g]),
             median([r["bake"] for r in g]), g[0]["pages"], g[0]["covered"]]]
    if "room_ref" in res:
        r = res["room_ref"]
        rows.append(["reference (float64 NumPy)", len(r), median([x["total"] for x in r]),
                     median([x["bake"] for x in r]), r[0]["pages"], r[0]["covered"]])
        rows.append(["reference / gl", "", rows[1][2] / rows[0][2], rows[1][3] / rows[0][3],
                     "", ""])
    out.append(fmt_table(["backend", "runs", "total s (median)", "bake stage s", "pages",
                          "covered texels"], rows,
                         "**GPU vs reference, room scene (pipeline.bake end to end)**"))
    if "large_ref" in res:
        thr = res["large_thr"]
        byp = {r["page"]: r for r in thr["pages"]}
        ref = res["large_ref"]
        t_ref = sum(r["t_ref"] for r in ref)
        t_gl = sum(byp[r["page"]]["t_bake"] for r in ref)
        cov_s = sum(r["covered"] for r in ref)
        est = t_ref / cov_s * thr["covered"]
        lg = res["large"]
        rows = [[f"{len(ref)} sample pages {[r['page'] for r in ref]}", cov_s, t_gl, t_ref,
                 t_ref / t_gl],
                [f"all {lg['pages']} pages (reference extrapolated by texels)", thr["covered"],
                 thr["t_bake"], est, est / thr["t_bake"]]]
        out.append(fmt_table(["pages", "covered texels", "gl bake s", "reference bake s",
                              "reference / gl"], rows,
                             f"**GPU vs reference, bake stage, {lg['preset']} scene "
                             f"({lg['triangles']:,} triangles, TEXCOORD_1 given)**"))
    rows = []
    for key, name in (("room_thr", "room"), ("large_thr", res.get("large", {}).get("preset"))):
        if key not in res:
            continue
        t = res[key]
        rows.append([name, len(t["pages"]), t["covered"], t["page_texels"], t["t_bake"],
                     t["t_read"], t["bake_mtexel_s"], t["ceiling_mtexel_s"], t["ratio"],
                     t["bake_mtexel_s_draw"], t["ceiling_mtexel_s_draw"], t["ratio_draw"]])
    out.append(fmt_table(["scene", "pages", "covered texels", "page texels", "bake s",
                          "of which read-back s", "bake Mtexel/s", "ceiling Mtexel/s",
                          "ratio", "bake Mtexel/s (draw only)", "ceiling Mtexel/s (draw only)",
                          "ratio (draw only)"], rows,
                         "**Bake throughput vs ceiling (covered texels/s vs page texels/s of "
                         "two page-sized triangles with the same luminance arithmetic)**"))
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--large", default="1M", help="scenegen preset, or 'none'")
    ap.add_argument("--reference-pages", type=int, default=2)
    ap.add_argument("--no-room-reference", action="store_true")
    add_json_args(ap)
    a = ap.parse_args(argv)
    if print_saved(a, tables):
        return 0
    lp = set_lp_threads()
    print(f"LP_NUM_THREADS={lp}")
    res = run(a.repeat, None if a.large == "none" else a.large, a.reference_pages,
              not a.no_room_reference)
    emit(res, tables, a.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
