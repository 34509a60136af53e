"""Run time against error: what a viewer shows vs the truth, over the knobs that trade
time for error.

    python bench/bench_error.py [--points 200000] [--repeat 1] [--scene room.glb] [--json F]

Truth: ``--points`` random points on the surfaces (area-weighted over the baked faces
-- both sides of two-sided transmissive surfaces --, uniform inside each face, fixed
seed); at each the exact L in float64 from the *scene* (E+, E- and TEXCOORD_0
interpolated with the point's barycentrics, the source texture sampled bilinearly
with its wrap modes, ``L = color tex (kd E+ + ktd E-)/pi + color tex SelfLum``, via
``gpubake.reference.luminance``).

Shown: the bilinear lookup (level 0, clamp at the page border) at the point's
lightmap coordinate in

* the float page (``--hdr`` EXR, gutters filled): **linear relative error**
  ``max_c |dL_c| / max(max_c L_c, 1e-6 L_p99.9)``, mean / p99 / max;
* the 8-bit PNG as written (tone mapped, sRGB, dithered): **8-bit error** vs
  ``255 * tonemap(L_exact)`` with the bake's own scene statistics, RMSE and p99 of
  the per-point max over channels. (``tm float`` = the same without quantisation:
  tone map of the EXR lookup.)

Rows (one ``pipeline.bake`` each, ``--repeat`` runs, median wall time):

* ``texel-size`` 0.01 / 0.02 (default) / 0.04 / 0.08 m; ``--no-texture-density``
  at 0.02 and 0.01; ``--padding`` 1 / 8 (level-0 lookups only need 1 texel of
  gutter: padding matters for the mip levels viewers make, not measured here);
* ``RGBA16F`` (emulated: the GL page rounded to float16 before the colour stage,
  which is what a half-float attachment stores);
* ``centre coverage`` (emulated: bake.frag additionally discards texels whose
  centre is outside the triangle, i.e. plain GL rasterization coverage -- texels
  whose centre is outside every triangle are left to the gutter fill);
* ``vertex colour`` (the method's Fig. 1): the tone-mapped colour of every vertex,
  ``TM(color (kd E+ + ktd E-)/pi + color SelfLum)``, interpolated across the face,
  times the 8-bit sRGB texture (what a viewer does with Color x ImageTexture).

* ``--max-error`` (minimisation) 0 (off) / 0.5 (default) / 2 LSB.

The sample points are drawn on the faces of the layout the output actually uses (the
final one, after minimisation re-packed the charts), captured from
``pipeline.export_mesh``. The Pareto front over (wall time, 8-bit RMSE) is marked ``*``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))

from bench_bake import fmt_table, machine, median, renderer, set_lp_threads  # noqa: E402


# ---------------------------------------------------------------- truth
def sample_points(scene, layout, n: int, seed: int = 0):
    """(face (n,), barycentrics (n, 3)): area-weighted over the layout's faces."""
    p = scene.positions[layout.face_tri]
    a3 = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    rng = np.random.default_rng(seed)
    face = rng.choice(a3.size, size=n, p=a3 / a3.sum())
    r1 = np.sqrt(rng.random(n))
    r2 = rng.random(n)
    bary = np.stack([1 - r1, r1 * (1 - r2), r1 * r2], axis=1)
    return face, bary


def face_corners(scene, layout, face):
    """Per point: corner attributes in the face's own corner order (from the scene)."""
    tri = layout.face_tri[face]
    side = layout.face_side[face].astype(bool)
    rev = np.where(side[:, None], np.array([0, 2, 1]), np.array([0, 1, 2]))
    rows = tri[:, None]
    ep = scene.e_pos[rows, rev].astype(np.float64)
    en = scene.e_neg[rows, rev].astype(np.float64)
    ef = np.where(side[:, None, None], en, ep)
    eb = np.where(side[:, None, None], ep, en)
    return ef, eb, scene.uv0[rows, rev], scene.material[tri]


def exact_luminance(scene, layout, face, bary):
    from gpubake import reference

    ef, eb, uv0, mat = face_corners(scene, layout, face)
    return reference.luminance(bary, ef, eb, uv0, mat, scene.materials, scene.textures)


def bilinear(img: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear lookup of (H, W, C) at page texel coordinates (x right, y down),
    texel centres at +0.5, clamp to edge."""
    h, w = img.shape[:2]
    fx = x - 0.5
    fy = y - 0.5
    x0 = np.floor(fx)
    y0 = np.floor(fy)
    ax = (fx - x0)[:, None]
    ay = (fy - y0)[:, None]
    x0 = x0.astype(np.int64)
    y0 = y0.astype(np.int64)
    xa, xb = np.clip(x0, 0, w - 1), np.clip(x0 + 1, 0, w - 1)
    ya, yb = np.clip(y0, 0, h - 1), np.clip(y0 + 1, 0, h - 1)
    im = img.astype(np.float64) if img.dtype != np.float64 else img
    return ((1 - ay) * ((1 - ax) * im[ya, xa] + ax * im[ya, xb])
            + ay * ((1 - ax) * im[yb, xa] + ax * im[yb, xb]))


def read_image(path: Path) -> np.ndarray:
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise OSError(oiio.geterror())
    try:
        spec = inp.spec()
        fmt = oiio.UINT8 if spec.format == oiio.UINT8 else oiio.FLOAT
        px = inp.read_image(0, 0, 0, spec.nchannels, fmt)
    finally:
        inp.close()
    return np.asarray(px).reshape(spec.height, spec.width, spec.nchannels)


def stats_from_report(rep: dict):
    from gpubake.colour import SceneStats

    s = rep["color"]["statistics"]
    has_hist = s["histogram"] is not None  # only the ward-histogram operator bins
    hist = np.asarray(s["histogram"] if has_hist else np.zeros(100), np.float64)
    return SceneStats(primaries=s["primaries"], texels=s["texels"], area=s["area"],
                      zero_texels=s["zero_texels"], zero_area=s["zero_area"],
                      log_mean=s["log_mean"] if s["log_mean"] is not None else -np.inf,
                      y_min=s["y_min"], y_max=s["y_max"], hist=hist, hist_lo=s["hist_lo"],
                      hist_hi=s["hist_hi"], hist_log_mean=s.get("hist_log_mean", s["log_mean"]),
                      has_histogram=has_hist)


def tonemap_points(L: np.ndarray, rep: dict) -> np.ndarray:
    """(N, 3) linear cd/m2 -> (N, 3) sRGB-encoded [0, 1] with the bake's operator."""
    from gpubake import colour

    c = rep["color"]
    stats = stats_from_report(rep)
    params = type(colour.default_params(c["operator"]))(**c["parameters"])
    return colour.tonemap_rgb(L.reshape(-1, 1, 3).astype(np.float32), None, c["operator"],
                              stats, params).reshape(-1, 3).astype(np.float64)


def rel_error(Ls: np.ndarray, Lx: np.ndarray) -> np.ndarray:
    scale = float(np.percentile(Lx.max(axis=1), 99.9))
    den = np.maximum(Lx.max(axis=1), 1e-6 * scale)
    den = np.where(den > 0, den, 1.0)
    return np.abs(Ls - Lx).max(axis=1) / den


def err8(shown: np.ndarray, truth01: np.ndarray) -> dict:
    d = shown - 255.0 * truth01
    per = np.abs(d).max(axis=1)
    return {"rmse8": float(np.sqrt(np.mean(d * d))), "p99_8": float(np.percentile(per, 99)),
            "max8": float(per.max())}


def evaluate(scene, layout, outdir: Path, rep: dict, face, bary, Lx) -> dict:
    """Errors of one bake output folder at the sample points."""
    page = layout.face_page[face]
    xy = np.einsum("nk,nkc->nc", bary, layout.face_xy[face].astype(np.float64))
    Ls = np.zeros_like(Lx)
    shown8 = np.zeros_like(Lx)
    for p in np.unique(page):
        sel = np.flatnonzero(page == p)
        exr = read_image(outdir / rep["atlases"]["hdr_files"][p])
        Ls[sel] = bilinear(exr[:, :, :3], xy[sel, 0], xy[sel, 1])
        del exr
        png = read_image(outdir / rep["atlases"]["files"][p])
        shown8[sel] = bilinear(png[:, :, :3], xy[sel, 0], xy[sel, 1])
        del png
    truth = tonemap_points(Lx, rep)
    rel = rel_error(Ls, Lx)
    out = {"rel_mean": float(rel.mean()), "rel_p99": float(np.percentile(rel, 99)),
           "rel_max": float(rel.max()), "nonfinite": int((~np.isfinite(Ls)).sum())}
    out.update(by_surface(scene, layout, face, rel))
    out.update(err8(shown8, truth))
    tmf = err8(255.0 * tonemap_points(np.nan_to_num(Ls, posinf=3e38), rep), truth)
    out["rmse8_float"] = tmf["rmse8"]
    out["p99_8_float"] = tmf["p99_8"]
    return out


def by_surface(scene, layout, face, rel) -> dict:
    """Relative error p99 and point counts by kind of surface, front sides (the positive
    side of every face): untextured; textured on texture-aligned charts; textured on
    resampled charts."""
    tex = np.array([m.textured for m in scene.materials], bool)[scene.material[
        layout.face_tri[face]]]
    front = layout.face_side[face] == 0
    al = (layout.chart_aligned if layout.chart_aligned is not None
          else np.zeros(layout.chart_rect.shape[0], bool))[layout.face_chart[face]]
    out = {}
    for key, sel in (("untextured", front & ~tex), ("aligned", front & tex & al),
                     ("resampled", front & tex & ~al)):
        out[f"n_{key}"] = int(sel.sum())
        out[f"p99_{key}"] = float(np.percentile(rel[sel], 99)) if sel.any() else None
    return out


def vertex_colour(scene, layout, face, bary, Lx, rep: dict) -> dict:
    """The method's Fig. 1: tone-mapped vertex colours interpolated, x the 8-bit texture."""
    from gpubake import colour, reference

    t = time.perf_counter()
    ef, eb, uv0, mat = face_corners(scene, layout, face)
    n = face.size
    Lv = np.zeros((n, 3, 3))
    T = np.ones((n, 3))
    uv = np.einsum("nk,nkc->nc", bary, uv0)
    for mi in np.unique(mat):
        s = np.flatnonzero(mat == mi)
        m = scene.materials[int(mi)]
        col = np.asarray(m.color, np.float64)
        Lv[s] = col * (m.kd * ef[s] + m.ktd * eb[s]) / np.pi + col * np.asarray(
            m.self_luminance, np.float64)
        if m.texture is not None:
            tex = scene.textures[m.texture]
            enc = np.round(colour.srgb_encode(np.clip(tex.pixels[:, :, :3], 0, 1)) * 255) / 255
            T[s] = reference.sample_texture(enc, tex.wrap_s, tex.wrap_t, uv[s])
    Dv = tonemap_points(Lv.reshape(-1, 3), rep).reshape(n, 3, 3)
    D = np.einsum("nk,nkc->nc", bary, Dv)
    shown = 255.0 * np.clip(T * D, 0, 1)
    wall = time.perf_counter() - t
    out = err8(shown, tonemap_points(Lx, rep))
    out.update(rel_mean=float("nan"), rel_p99=float("nan"), rel_max=float("nan"),
               rmse8_float=float("nan"), p99_8_float=float("nan"), nonfinite=0)
    return out, wall


# ---------------------------------------------------------------- emulated variants
class _Half:
    """page_baker: the GL bake rounded to float16 (an RGBA16F attachment)."""

    def __init__(self, scene, opts) -> None:
        from gpubake.pipeline import make_baker

        gl = None
        if opts.backend == "gl":
            from gpubake.gl.session import shared_session

            gl = shared_session(opts.gl_backend, opts.device)
        self.inner, self.renderer = make_baker(scene, opts, gl=gl)
        self.renderer += " (RGBA16F emulated)"

    def __call__(self, i, size, faces, first):
        from gpubake.stages import BakedPage

        p = self.inner(i, size, faces, first)
        with np.errstate(over="ignore"):
            lum = p.luminance.astype(np.float16).astype(np.float32)
        return BakedPage(p.index, lum, p.covered, p.owner)


_CENTRE = "BENCH_CENTRE_COVERAGE"


def _install_centre_patch() -> None:
    """Make the BENCH_CENTRE_COVERAGE define keep only texels whose centre is inside
    the triangle (closed), i.e. plain GL rasterization coverage, in bake.frag."""
    from gpubake.gl import programs

    if getattr(programs, "_bench_centre_patched", False):
        return
    orig = programs._with_defines

    line = "vec3 w = nearest_bary(r0, r1, r2, s);"
    test = ("vec3 wc = s * vec3(r1.x * r2.y - r1.y * r2.x, r2.x * r0.y - r2.y * r0.x, "
            "r0.x * r1.y - r0.y * r1.x);\n    if (wc.x < 0.0 || wc.y < 0.0 || wc.z < 0.0) "
            "discard;\n    ")

    def patched(src, defines):
        if _CENTRE in defines and line in src:
            src = src.replace(line, test + line)
        return orig(src, defines)

    programs._with_defines = patched
    programs._bench_centre_patched = True


class _Centre:
    """page_baker: GLBaker with plain (texel-centre) rasterization instead of conservative."""

    def __init__(self, scene) -> None:
        from gpubake.gl.bake import GLBaker
        from gpubake.gl.session import shared_session

        _install_centre_patch()

        class CentreBaker(GLBaker):
            def variant(self, mat):
                d = super().variant(mat)
                d[_CENTRE] = True
                return d

        session = shared_session()
        self.baker = CentreBaker(session, scene.materials, scene.textures)
        self.renderer = session.renderer + " (centre coverage emulated)"

    def __call__(self, i, size, faces, first):
        return self.baker.bake_page(i, size, faces, first)


# ---------------------------------------------------------------- the sweep
def configs() -> list[tuple[str, dict, dict, str | None]]:
    """(name, LayoutOptions overrides, BakeOptions overrides, emulation)."""
    return [
        ("default (0.02 m, density on, pad 4, max-error 0.5, RGBA32F, conservative)", {}, {},
         None),
        ("no texture align (textures resampled)", {"texture_align": False}, {}, None),
        ("texel-size 0.01", {"texel_size": 0.01}, {}, None),
        ("texel-size 0.04", {"texel_size": 0.04}, {}, None),
        ("texel-size 0.08", {"texel_size": 0.08}, {}, None),
        ("no texture density, 0.02", {"texture_density": False}, {}, None),
        ("no texture density, 0.01", {"texture_density": False, "texel_size": 0.01}, {}, None),
        ("max-error 0 (no minimisation)", {}, {"max_error": 0.0}, None),
        ("max-error 2", {}, {"max_error": 2.0}, None),
        ("padding 1", {"padding": 1}, {}, None),
        ("padding 8", {"padding": 8}, {}, None),
        ("RGBA16F (emulated)", {}, {}, "half"),
        ("centre coverage (emulated)", {}, {}, "centre"),
    ]


class capture_layout:
    """Context manager: records the (scene, layout) that pipeline.bake exports -- the
    final layout, after minimisation re-packs the charts."""

    def __enter__(self):
        from gpubake import pipeline

        self.pipeline = pipeline
        self.orig = pipeline.export_mesh
        self.got: dict = {}

        def spy(scene, layout, *a, **k):
            self.got["scene"], self.got["layout"] = scene, layout
            return self.orig(scene, layout, *a, **k)

        pipeline.export_mesh = spy
        return self

    def __exit__(self, *exc):
        self.pipeline.export_mesh = self.orig
        return False


def pareto(rows: list[dict], x: str, y: str, tol_x: float = 0.10,
           tol_y: float = 0.01) -> list[bool]:
    """Rows no other row dominates. Wall times within ``tol_x`` (10 %: run-to-run noise
    on a shared 2-core machine) and errors within ``tol_y`` (1 %) count as ties. Rows
    with ``baseline`` set (the vertex-colour approach: not an output gpubake can make)
    neither dominate nor are on the front."""
    def dominates(o, r):
        le = o[x] <= r[x] * (1 + tol_x) and o[y] <= r[y] * (1 + tol_y)
        lt = o[x] < r[x] * (1 - tol_x) or o[y] < r[y] * (1 - tol_y)
        return le and lt

    cand = [o for o in rows if np.isfinite(o[y]) and not o.get("baseline")]
    return [bool(np.isfinite(r[y]) and not r.get("baseline") and not any(
        dominates(o, r) for o in cand if o is not r)) for r in rows]


def bake_options(lay: dict, bk: dict):
    from gpubake.layout import LayoutOptions
    from gpubake.pipeline import BakeOptions

    kw = {"layout": replace(LayoutOptions(), **lay), "hdr": True, "quiet": True}
    if "max_error" in bk:
        from gpubake.minimise import MinimiseOptions

        kw["minimise"] = MinimiseOptions(max_error=bk["max_error"])
    return BakeOptions(**kw)


def run(scene_path: Path, points: int = 200_000, repeat: int = 1, seed: int = 0,
        only: list[str] | None = None) -> dict:
    from gpubake.exchange.gltf import load_gltf
    from gpubake.pipeline import bake

    scene0 = load_gltf(scene_path)
    rows = []
    vc_row = None
    for name, lay, bk, emu in configs():
        if only and not any(o in name for o in only):
            continue
        opts = bake_options(lay, bk)
        walls, rep = [], None
        with tempfile.TemporaryDirectory(prefix="gpubake-err-") as d:
            for k in range(repeat):
                pb = None
                if emu == "half":
                    pb = _Half(scene0, opts)
                elif emu == "centre":
                    pb = _Centre(scene0)
                out = Path(d) / f"o{k}"
                with capture_layout() as cap:
                    t = time.perf_counter()
                    rep = bake(scene_path, out, opts, page_baker=pb)
                    walls.append(time.perf_counter() - t)
            scene, layout = cap.got["scene"], cap.got["layout"]
            assert rep["atlases"]["sizes"] == layout.page_sizes.tolist(), "layout not captured"
            face, bary = sample_points(scene, layout, points, seed)
            Lx = exact_luminance(scene, layout, face, bary)
            err = evaluate(scene, layout, out, rep, face, bary, Lx)
            if vc_row is None:
                vc, vc_wall = vertex_colour(scene, layout, face, bary, Lx, rep)
                vc_row = {"name": "vertex colour (Fig. 1: TM per vertex x texture)",
                          "baseline": True,
                          "wall": rep["timings_s"]["load"] + vc_wall, "runs": 1, "bake": 0.0,
                          "pages": 0, "covered": 0, "page_texels": 0, **vc}
        page_tex = int(sum(w * h for w, h in rep["atlases"]["sizes"]))
        mini = rep.get("minimisation") or {}
        row = {"name": name, "wall": median(walls), "runs": repeat,
               "bake": rep["timings_s"]["bake"], "pages": rep["atlases"]["count"],
               "covered": rep["atlases"]["covered_texels"], "page_texels": page_tex,
               "texels_saved": mini.get("texels_saved", 0), **err}
        rows.append(row)
        print(f"  {name}: {row['wall']:.1f} s, rmse8 {row['rmse8']:.2f}, rel p99 "
              f"{row['rel_p99']:.2e}", file=sys.stderr)
        if len(rows) == 1:
            rows.append(vc_row)
    for r, f in zip(rows, pareto(rows, "wall", "rmse8")):
        r["pareto"] = f
    return {"machine": {**machine(), "renderer": renderer()}, "scene": str(scene_path),
            "points": points, "seed": seed, "repeat": repeat, "rows": rows}


def tables(res: dict) -> str:
    m = res["machine"]
    head = (f"Scene {Path(res['scene']).name}, {res['points']:,} area-weighted points (seed "
            f"{res['seed']}); {m.get('cpu', '?')}, {m['cpus']} cores, {m['renderer']}, "
            f"LP_NUM_THREADS={m['LP_NUM_THREADS']}, load {m.get('loadavg')}, {m['date']}, "
            f"gpubake {m.get('commit', '?')}")
    by_tex = pareto([dict(r, covered=float(r["covered"])) for r in res["rows"]], "covered",
                    "rmse8", tol_x=0.01)
    rows = [["*" if r["pareto"] else ("baseline" if r.get("baseline") else ""),
             "*" if bt else "", r["name"], r["wall"], r["pages"], r["covered"],
             r.get("texels_saved", 0), r["rel_mean"], r["rel_p99"], r["rmse8"], r["p99_8"],
             r["rmse8_float"]] for r, bt in zip(res["rows"], by_tex)]
    return head + "\n" + fmt_table(
        ["Pareto (time)", "Pareto (texels)", "configuration",
         f"wall s (median of {res.get('repeat', 1)})", "pages", "covered texels",
         "texels saved by minimisation", "rel. err mean", "rel. err p99", "8-bit RMSE",
         "8-bit p99", "8-bit RMSE (tm float)"], rows,
        "**Run time vs error (`*` = Pareto front over wall time, or covered texels, and "
        "8-bit RMSE)**") + "\n\n" + surface_table(res)


def surface_table(res: dict) -> str:
    """Relative error p99 by kind of surface (front sides): untextured, textured on
    texture-aligned charts, textured on resampled charts (points in brackets)."""
    def cell(r, k):
        v = r.get(f"p99_{k}")
        return "-" if v is None else f"{100 * v:.3g} % ({r.get(f'n_{k}', 0):,})"

    rows = [[r["name"], r["wall"], r["pages"], cell(r, "untextured"), cell(r, "aligned"),
             cell(r, "resampled")] for r in res["rows"] if "n_aligned" in r]
    return fmt_table(["configuration", "wall s", "pages", "untextured p99",
                      "textured, aligned charts p99", "textured, resampled charts p99"],
                     rows, "**Relative error p99 at random points by surface, front sides "
                     "(points)**")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", type=Path, default=ROOT / "gpubake" / "data" / "room.glb")
    ap.add_argument("--points", type=int, default=200_000)
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--only", nargs="*", help="substrings of configuration names")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--from-json", type=Path, help="only print the tables of a saved run")
    a = ap.parse_args(argv)
    if a.from_json:
        res = json.loads(a.from_json.read_text())
        for r in res["rows"]:
            r.setdefault("baseline", r["name"].startswith("vertex colour"))
        for r, f in zip(res["rows"], pareto(res["rows"], "wall", "rmse8")):
            r["pareto"] = f
        print(tables(res))
        return 0
    print(f"LP_NUM_THREADS={set_lp_threads()}")
    res = run(a.scene, a.points, a.repeat, a.seed, a.only)
    if a.json:
        a.json.write_text(json.dumps(res, indent=1))
    print(tables(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
