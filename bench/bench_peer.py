"""Peer comparison: gpubake's GL page bake vs Blender Cycles' emission bake of the same data.

    python bench/bench_peer.py [--bpy-python PY] [--repeat 3] [--points 200000]
                               [--samples 1 4 16] [--json F] [--from-json F]

Blender (PyPI ``bpy``, the optional extra ``gpubake[peer]``) runs in a child process:
``--bpy-python`` (or ``$GPUBAKE_BPY_PYTHON``; default: this interpreter) must be able to
``import bpy``; otherwise the benchmark prints ``skipped: bpy not installed`` and exits
0. bpy 5.0.1 pins ``numpy<2``, so it normally lives in its own venv; the two processes
exchange plain ``.npz`` / ``.npy`` files and a JSON, and the child imports only numpy
and bpy (not gpubake).

Same data, same lightmap: the scene is loaded and laid out once by gpubake
(``load_gltf``, ``make_charts`` + ``pack_charts`` with default ``LayoutOptions``: the
layout ``pipeline.bake`` uses before minimisation). Blender gets one mesh of the
layout's drawn faces (both sides of two-sided surfaces whose sides differ, each side
its own face with its own corners), UV map ``lightmap`` = the faces' page coordinates
normalised to the page, UV map ``uv0`` = TEXCOORD_0 (shifted by whole periods as
gpubake's ``face_data`` does), one float32 image per page of the layout's page size,
one material per (page, source material): ``Emission(strength 1, colour = Lv x
factor x ImageTexture(uv0))`` where ``Lv`` is a float corner colour attribute,
``(kd E_shown + ktd E_other)/pi + SelfLum`` at the face's corners. Since L is linear in
the interpolated E, interpolating Lv and multiplying by ``factor x tex`` is exactly
gpubake's ``L = color tex (kd E+ + ktd E-)/pi + color tex SelfLum``. Textures are the
linear float pixels gpubake decoded, ``Linear`` (bilinear) interpolation, the glTF wrap
mode as extension. Cycles: CPU device, ``render.threads`` = CPU count, denoising and
adaptive sampling off, ``bpy.ops.object.bake(type='EMIT')`` into all page images in one
call, margin = the layout's padding (``EXTEND``), ``--samples`` per texel.

Timed, in the same run, ``--repeat`` times each (median):

* gpubake: setup = GL context + ``GLBaker`` (first run also compiles the shaders) +
  ``GLBaker.reserve`` (the page render targets allocated and the textures uploaded: the
  counterpart of Blender's bake images and textures in its scene build), the page bake
  (``GLBaker.bake_page`` on every page: upload, draw, read back RGBA32F) and the gutter
  fill (``post.fill_gutter``, the counterpart of Blender's margin), page p's fill on a
  second thread beside page p + 1's draw, as the pipeline's colour pass fills beside its
  draws (``--fill serial``: after each draw, on one thread; the bake call is then the sum);
* Blender: building the scene (factory settings, mesh, attributes, images, materials),
  the bake call (``bpy.ops.object.bake``, margin included), reading the pixels back.
  ``import bpy`` and the child's start are reported once.
  gpubake runs ``--repeat`` times before Blender's child, once right before each timed
  run of the child's first configuration (the child waits for it: the two side by side,
  round by round, in the same minute of the machine) and ``--repeat`` times after the
  child (its row: the median of all; printed apart: each round's ratio and their median,
  the medians before and after and Cycles' ratio to each -- the machine's drift -- and
  whether the before and after pages are byte-identical).
  Load + layout (shared: Blender bakes gpubake's layout) are reported separately.

Error, as ``bench_error.py``: ``--points`` area-weighted random points (seed 0) on the
layout's faces, exact float64 L from the scene (``gpubake.reference.luminance``), the
bilinear lookup (level 0, clamp) of each baker's float page at the point's lightmap
coordinate, linear relative error mean / p99 / max. Coverage: texels gpubake covers
(conservative) that a margin-0 Blender bake leaves empty (Cycles bakes a texel when its
centre is inside a face) and vice versa; on texels both cover, the relative
difference of the two pages.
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

SKIP_LINE = "skipped: bpy not installed"
#: the child's line before each timed run of its first configuration; it then waits for a
#: line on stdin (the parent times one gpubake bake call meanwhile: the two side by side)
PAIR_LINE = "gpubake-peer: pair"
# glTF / GL wrap modes -> Blender image texture extension
GL_REPEAT, GL_CLAMP_TO_EDGE, GL_MIRRORED_REPEAT = 10497, 33071, 33648
EXTENSION = {GL_REPEAT: "REPEAT", GL_CLAMP_TO_EDGE: "EXTEND", GL_MIRRORED_REPEAT: "MIRROR"}
SENTINEL = -1.0  # initial value of Blender's page pixels: what the bake did not write


# ---------------------------------------------------------------- pure helpers
def vertex_luminance(e_front: np.ndarray, e_back: np.ndarray, material: np.ndarray,
                     materials) -> np.ndarray:
    """(F, 3, 3) float64 corner luminance without ``color x tex``:
    ``(kd E_shown + ktd E_other)/pi + SelfLum`` per face corner."""
    mat = np.asarray(material).reshape(-1)
    kd = np.array([m.kd for m in materials], np.float64)[mat]
    ktd = np.array([m.ktd for m in materials], np.float64)[mat]
    sl = np.array([m.self_luminance for m in materials], np.float64).reshape(-1, 3)[mat]
    ef = np.asarray(e_front, np.float64)
    eb = np.asarray(e_back, np.float64)
    return (kd[:, None, None] * ef + ktd[:, None, None] * eb) / np.pi + sl[:, None, :]


def blender_uv(uv: np.ndarray) -> np.ndarray:
    """glTF / gpubake image coordinates (v down from the top) -> Blender UV (v up)."""
    out = np.array(uv, np.float64, copy=True)
    out[..., 1] = 1.0 - out[..., 1]
    return out


def export_inputs(scene, layout, path: Path) -> dict:
    """Write what the Blender child needs (drawn faces only) to ``path`` (.npz).
    Returns a summary (counts)."""
    from gpubake.layout import face_data

    drawn = np.flatnonzero(layout.face_baked) if layout.face_baked is not None else \
        np.arange(layout.face_count)
    fd = face_data(scene, layout, drawn)
    side = layout.face_side[drawn].astype(bool)
    rev = np.where(side[:, None], np.array([0, 2, 1]), np.array([0, 1, 2]))
    pos = scene.positions[layout.face_tri[drawn][:, None], rev]
    page = layout.face_page[drawn].astype(np.int32)
    sizes = layout.page_sizes.astype(np.float64)[page]  # (F, 2) width, height
    lm = fd.xy.astype(np.float64) / sizes[:, None, :]
    lv = vertex_luminance(fd.e_front, fd.e_back, fd.material, scene.materials)
    arrays = {
        "pos": pos.astype(np.float32), "lm": lm, "uv0": np.asarray(fd.uv0, np.float64),
        "lv": lv.astype(np.float32), "material": fd.material.astype(np.int32), "page": page,
        "page_sizes": layout.page_sizes.astype(np.int32),
        "mat_color": np.array([m.color for m in scene.materials], np.float64).reshape(-1, 3),
        "mat_texture": np.array([-1 if m.texture is None else m.texture
                                 for m in scene.materials], np.int32),
        "tex_wrap": np.array([[t.wrap_s, t.wrap_t] for t in scene.textures],
                             np.int32).reshape(-1, 2),
    }
    for k, t in enumerate(scene.textures):
        arrays[f"tex{k}"] = np.asarray(t.pixels, np.float32)
    np.savez(path, **arrays)
    return {"faces": int(drawn.size), "faces_all": int(layout.face_count),
            "back_faces": int(side.sum()), "pages": int(layout.page_count),
            "page_texels": int(np.prod(layout.page_sizes, axis=1).sum())}


def bpy_probe(python: str, timeout: float = 120.0) -> str | None:
    """Blender's version if ``python -c 'import bpy'`` works, else None."""
    try:
        r = subprocess.run([python, "-c", "import bpy; print(bpy.app.version_string)"],
                           capture_output=True, text=True, timeout=timeout)
    except (OSError, subprocess.SubprocessError):
        return None
    if r.returncode != 0:
        return None
    lines = r.stdout.strip().splitlines()
    return lines[-1] if lines else "?"


def bpy_python(arg: str | None) -> str:
    return arg or os.environ.get("GPUBAKE_BPY_PYTHON") or sys.executable


def page_coverage(rgba: np.ndarray) -> np.ndarray:
    """Texels a Blender bake wrote (the page was filled with SENTINEL before)."""
    return rgba[:, :, 3] > SENTINEL * 0.5


# ---------------------------------------------------------------- Blender child
def _child_build(bpy, d: dict, threads: int, margin_type: str):
    """Factory settings + the mesh, images and materials. Returns (object, page images)."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    sc = bpy.context.scene
    sc.render.engine = "CYCLES"
    sc.cycles.device = "CPU"
    sc.cycles.use_denoising = False
    sc.cycles.use_adaptive_sampling = False
    sc.render.threads_mode = "FIXED"
    sc.render.threads = threads
    sc.render.bake.margin_type = margin_type
    sc.render.bake.use_clear = False
    sc.render.bake.target = "IMAGE_TEXTURES"

    f = d["pos"].shape[0]
    me = bpy.data.meshes.new("layout")
    me.vertices.add(3 * f)
    me.vertices.foreach_set("co", d["pos"].reshape(-1))
    me.loops.add(3 * f)
    me.loops.foreach_set("vertex_index", np.arange(3 * f, dtype=np.int32))
    me.polygons.add(f)
    me.polygons.foreach_set("loop_start", np.arange(0, 3 * f, 3, dtype=np.int32))
    me.update(calc_edges=True)
    for name in ("lightmap", "uv0"):
        uv = me.uv_layers.new(name=name)
        uv.data.foreach_set("uv", blender_uv(d["lm" if name == "lightmap" else "uv0"])
                            .astype(np.float32).reshape(-1))
    ca = me.color_attributes.new(name="Lv", type="FLOAT_COLOR", domain="CORNER")
    rgba = np.concatenate([d["lv"], np.ones((f, 3, 1), np.float32)], axis=2)
    ca.data.foreach_set("color", rgba.astype(np.float32).reshape(-1))
    # UV map used by the bake: the active render UV layer
    me.uv_layers.active = me.uv_layers["lightmap"]
    me.uv_layers["lightmap"].active_render = True

    pages = []
    for p, (w, h) in enumerate(d["page_sizes"].tolist()):
        img = bpy.data.images.new(f"page{p}", int(w), int(h), alpha=True, float_buffer=True)
        img.pixels.foreach_set(np.full(int(w) * int(h) * 4, SENTINEL, np.float32))
        pages.append(img)
    texs = []
    k = 0
    while f"tex{k}" in d:
        px = d[f"tex{k}"]
        th, tw = px.shape[:2]
        img = bpy.data.images.new(f"tex{k}", tw, th, alpha=True, float_buffer=True)
        img.colorspace_settings.name = "Non-Color"
        rgba = np.concatenate([px[::-1, :, :3], np.ones((th, tw, 1), np.float32)], axis=2)
        img.pixels.foreach_set(np.ascontiguousarray(rgba, np.float32).reshape(-1))
        texs.append(img)
        k += 1

    pairs = sorted(set(zip(d["page"].tolist(), d["material"].tolist())))
    slot = {pm: i for i, pm in enumerate(pairs)}
    for p, m in pairs:
        mat = bpy.data.materials.new(f"p{p}m{m}")
        mat.use_nodes = True
        nt = mat.node_tree
        nt.nodes.clear()
        out = nt.nodes.new("ShaderNodeOutputMaterial")
        em = nt.nodes.new("ShaderNodeEmission")
        em.inputs["Strength"].default_value = 1.0
        at = nt.nodes.new("ShaderNodeAttribute")
        at.attribute_type = "GEOMETRY"
        at.attribute_name = "Lv"
        fac = nt.nodes.new("ShaderNodeVectorMath")
        fac.operation = "MULTIPLY"
        fac.inputs[1].default_value = [float(c) for c in d["mat_color"][m]]
        nt.links.new(at.outputs["Color"], fac.inputs[0])
        col = fac.outputs["Vector"]
        t = int(d["mat_texture"][m])
        if t >= 0:
            uvn = nt.nodes.new("ShaderNodeUVMap")
            uvn.uv_map = "uv0"
            tn = nt.nodes.new("ShaderNodeTexImage")
            tn.image = texs[t]
            tn.interpolation = "Linear"
            ws, wt = (int(v) for v in d["tex_wrap"][t])
            tn.extension = EXTENSION.get(ws, "REPEAT")  # one mode for s and t in Blender
            nt.links.new(uvn.outputs["UV"], tn.inputs["Vector"])
            mul = nt.nodes.new("ShaderNodeVectorMath")
            mul.operation = "MULTIPLY"
            nt.links.new(col, mul.inputs[0])
            nt.links.new(tn.outputs["Color"], mul.inputs[1])
            col = mul.outputs["Vector"]
        nt.links.new(col, em.inputs["Color"])
        nt.links.new(em.outputs["Emission"], out.inputs["Surface"])
        target = nt.nodes.new("ShaderNodeTexImage")
        target.image = pages[p]
        target.select = True
        nt.nodes.active = target
        me.materials.append(mat)
    me.polygons.foreach_set("material_index", np.array(
        [slot[pm] for pm in zip(d["page"].tolist(), d["material"].tolist())], np.int32))
    me.update()
    ob = bpy.data.objects.new("layout", me)
    sc.collection.objects.link(ob)
    bpy.context.view_layer.objects.active = ob
    ob.select_set(True)
    return ob, pages


def child_main(work: Path) -> int:
    """Runs under the bpy interpreter: bake every configuration of ``work/job.json``."""
    t_start = time.perf_counter()
    job = json.loads((work / "job.json").read_text())
    t = time.perf_counter()
    import bpy

    t_import = time.perf_counter() - t
    t = time.perf_counter()
    with np.load(work / "inputs.npz") as z:
        d = {k: z[k] for k in z.files}
    t_load = time.perf_counter() - t
    results = []
    for ci, cfg in enumerate(job["configs"]):
        runs = []
        for k in range(cfg["repeat"]):
            if ci == 0 and job.get("paired"):
                print(f"{PAIR_LINE} {k}", flush=True)
                sys.stdin.readline()  # the parent's gpubake run is done
            t = time.perf_counter()
            ob, pages = _child_build(bpy, d, job["threads"], job["margin_type"])
            sc = bpy.context.scene
            sc.cycles.samples = cfg["samples"]
            sc.render.bake.margin = cfg["margin"]
            t_build = time.perf_counter() - t
            t = time.perf_counter()
            r = bpy.ops.object.bake(type="EMIT", margin=cfg["margin"],
                                    margin_type=job["margin_type"], use_clear=False,
                                    target="IMAGE_TEXTURES")
            t_bake = time.perf_counter() - t
            if "FINISHED" not in r:
                raise RuntimeError(f"bake returned {r}")
            t_read = 0.0
            for p, img in enumerate(pages):
                t = time.perf_counter()
                w, h = img.size
                px = np.empty(w * h * 4, np.float32)
                img.pixels.foreach_get(px)
                t_read += time.perf_counter() - t
                if k == cfg["repeat"] - 1:  # not timed: the exchange with the parent
                    np.save(work / f"{cfg['name']}_p{p}.npy",
                            px.reshape(h, w, 4)[::-1])  # rows top-down, as gpubake's pages
            runs.append({"build": t_build, "bake": t_bake, "read": t_read,
                         "total": t_build + t_bake + t_read})
            print(f"  blender {cfg['name']} run {k + 1}: build {t_build:.2f} s, bake "
                  f"{t_bake:.2f} s, read {t_read:.2f} s", file=sys.stderr, flush=True)
        results.append({**cfg, "runs": runs})
    (work / "result.json").write_text(json.dumps({
        "blender": bpy.app.version_string, "import_bpy": t_import, "load_inputs": t_load,
        "child_wall": time.perf_counter() - t_start, "configs": results}, indent=1))
    return 0


# ---------------------------------------------------------------- parent
def gpubake_pages(scene, layout, repeat: int, fill: str = "pipelined", gl=None,
                  fillers: int | None = None) -> tuple[list, list, list[dict], str]:
    """GLBaker on every page + gutter fill, ``repeat`` times. Returns (filled pages,
    covered masks, per-run timings, renderer) of the last run.

    fill: "pipelined" -- page p's gutter filled on a second thread while page p + 1 is
    drawn, as the pipeline's colour pass fills beside its draws (``_pass_write``); the
    bake call is then the loop's wall time; "serial" -- each page filled after its draw
    on this thread (the bake call is the sum). gl: the GLSession (default: the process's
    shared one). fillers: threads of the pipelined fill (default: the pipeline's,
    ``pipeline.PAGE_THREADS``: page p + 1's fill may start before page p's is done)."""
    from concurrent.futures import ThreadPoolExecutor

    from gpubake import post
    from gpubake.gl.session import shared_session
    from gpubake.layout import page_inputs
    from gpubake.pagestore import page_rgba
    from gpubake.pipeline import PAGE_THREADS, BakeOptions, make_baker

    if fill not in ("pipelined", "serial"):
        raise ValueError(f"fill must be 'pipelined' or 'serial', got {fill!r}")

    def fill_page(page):
        # as pipeline._pass_write fills a page: the page store's RGBA array (GLBaker's
        # read-back buffer, owner bits in alpha) in place, RGB pushed-pulled (charts
        # never mix: no chart map)
        t = time.perf_counter()
        cov = page.owner >= 0
        arr = page_rgba(page)
        post.fill_gutter(arr, cov, inplace=True, channels=3)
        return arr[:, :, :3], cov, time.perf_counter() - t

    runs = []
    threads = PAGE_THREADS if fillers is None else int(fillers)
    with ThreadPoolExecutor(max_workers=threads, thread_name_prefix="peer-fill") as filler:
        for _ in range(repeat):
            t = time.perf_counter()
            # one session for all runs: context and programs made on the first run only
            bake_page, rend = make_baker(scene, BakeOptions(),
                                         gl=shared_session() if gl is None else gl)
            # setup, as Blender's scene build (its bake images, its textures): the page
            # render targets allocated and the textures uploaded before the first page
            bake_page.__self__.reserve(layout.page_sizes)
            t_init = time.perf_counter() - t
            t_bake = 0.0
            done = []
            t_call = time.perf_counter()
            for p in range(layout.page_count):
                t = time.perf_counter()
                inp = page_inputs(scene, layout, p)
                size = tuple(int(v) for v in layout.page_sizes[p])
                page = bake_page(p, size, inp.faces, inp.first)
                t_bake += time.perf_counter() - t
                done.append(filler.submit(fill_page, page) if fill == "pipelined"
                            else fill_page(page))
            if fill == "pipelined":
                done = [f.result() for f in done]
            t_call = time.perf_counter() - t_call
            filled = [d[0] for d in done]
            covered = [d[1] for d in done]
            t_fill = sum(d[2] for d in done)
            runs.append({"init": t_init, "bake": t_bake, "fill": t_fill,
                         "bake+fill": t_call, "total": t_init + t_call})
            print(f"  gpubake: init {t_init:.2f} s, bake {t_bake:.2f} s, fill {t_fill:.2f} s,"
                  f" bake call {t_call:.2f} s ({fill})", file=sys.stderr, flush=True)
    return filled, covered, runs, rend


def point_errors(layout, face, bary, Lx, pages) -> dict:
    """Linear relative error of bilinear lookups in ``pages`` ((H, W, >=3) each)."""
    from bench_error import bilinear, rel_error

    page = layout.face_page[face]
    xy = np.einsum("nk,nkc->nc", bary, layout.face_xy[face].astype(np.float64))
    Ls = np.zeros_like(Lx)
    for p in np.unique(page):
        sel = np.flatnonzero(page == p)
        Ls[sel] = bilinear(pages[p][:, :, :3], xy[sel, 0], xy[sel, 1])
    rel = rel_error(Ls, Lx)
    return {"rel_mean": float(rel.mean()), "rel_p99": float(np.percentile(rel, 99)),
            "rel_max": float(rel.max()), "nonfinite": int((~np.isfinite(Ls)).sum())}


def compare_coverage(gl_cov: list, bl_cov: list, gl_pages: list, bl_pages: list) -> dict:
    """Texel coverage of the two bakes and the relative difference where both cover."""
    n_gl = n_bl = gl_only = bl_only = 0
    diffs = []
    for gc, bc, gp, bp in zip(gl_cov, bl_cov, gl_pages, bl_pages):
        n_gl += int(gc.sum())
        n_bl += int(bc.sum())
        gl_only += int((gc & ~bc).sum())
        bl_only += int((bc & ~gc).sum())
        both = gc & bc
        a = gp[both][:, :3].astype(np.float64)
        b = bp[both][:, :3].astype(np.float64)
        den = np.maximum(a.max(axis=1), 1e-6 * max(float(a.max()) if a.size else 0.0, 1e-30))
        diffs.append(np.abs(a - b).max(axis=1) / np.where(den > 0, den, 1.0))
    d = np.concatenate(diffs) if diffs else np.zeros(0)
    return {"gl_covered": n_gl, "blender_covered": n_bl, "gl_only": gl_only,
            "blender_only": bl_only, "gl_only_frac": gl_only / max(n_gl, 1),
            "blender_only_frac": bl_only / max(n_bl, 1),
            "both_rel_mean": float(d.mean()) if d.size else float("nan"),
            "both_rel_p99": float(np.percentile(d, 99)) if d.size else float("nan"),
            "both_rel_max": float(d.max()) if d.size else float("nan")}


def run(scene_path: Path, python: str, points: int = 200_000, repeat: int = 3,
        samples: tuple[int, ...] = (1, 4, 16), seed: int = 0, keep: Path | None = None,
        margin_type: str = "EXTEND", fill: str = "pipelined") -> dict:
    from bench_bake import machine, median, renderer
    from bench_error import exact_luminance, sample_points

    from gpubake.exchange.gltf import load_gltf
    from gpubake.layout import LayoutOptions, make_charts, pack_charts

    t = time.perf_counter()
    scene = load_gltf(scene_path)
    t_load = time.perf_counter() - t
    lopts = LayoutOptions()
    t = time.perf_counter()
    layout = pack_charts(scene, make_charts(scene, lopts), lopts)
    t_layout = time.perf_counter() - t
    margin = int(layout.padding)

    # gpubake before and after the Blender runs: this machine's speed drifts within
    # minutes, the two brackets show by how much (the row: the median of all the runs)
    gl_filled, gl_cov, gl_before, rend = gpubake_pages(scene, layout, repeat, fill)

    tmp = tempfile.TemporaryDirectory(prefix="gpubake-peer-") if keep is None else None
    work = Path(tmp.name) if tmp else keep
    work.mkdir(parents=True, exist_ok=True)
    try:
        t = time.perf_counter()
        summary = export_inputs(scene, layout, work / "inputs.npz")
        t_export = time.perf_counter() - t
        configs = [{"name": f"s{s}_m{margin}", "samples": int(s), "margin": margin,
                    "repeat": repeat if s == samples[0] else 1} for s in samples]
        configs.append({"name": f"s{samples[0]}_m0", "samples": int(samples[0]), "margin": 0,
                        "repeat": 1})
        threads = os.cpu_count() or 1
        (work / "job.json").write_text(json.dumps({"configs": configs, "threads": threads,
                                                   "margin_type": margin_type,
                                                   "paired": True}))
        t = time.perf_counter()
        gl_paired = run_child(python, work, lambda: gpubake_pages(scene, layout, 1, fill)[2][0])
        t_child = time.perf_counter() - t
        bres = json.loads((work / "result.json").read_text())
        gl_again, _, gl_after, _ = gpubake_pages(scene, layout, repeat, fill)
        same_bytes = all(a.tobytes() == b.tobytes() for a, b in zip(gl_filled, gl_again))
        del gl_again
        gl_runs = gl_before + gl_paired + gl_after

        face, bary = sample_points(scene, layout, points, seed)
        Lx = exact_luminance(scene, layout, face, bary)
        rows = [{"name": "gpubake (GLBaker, llvmpipe, RGBA32F, conservative) + gutter fill"
                         + (" beside the next draw" if fill == "pipelined" else ", serial"),
                 "baker": "gpubake", "samples": None, "margin": margin, "runs": len(gl_runs),
                 "init": median([r["init"] for r in gl_runs]),
                 "bake": median([r["bake"] for r in gl_runs]),
                 "fill": median([r["fill"] for r in gl_runs]),
                 "bake_call": median([r["bake+fill"] for r in gl_runs]),
                 "total": median([r["total"] for r in gl_runs]),
                 "covered": int(sum(int(c.sum()) for c in gl_cov)),
                 **point_errors(layout, face, bary, Lx, gl_filled)}]
        bl_cov0 = None
        for cfg in bres["configs"]:
            pages = [np.load(work / f"{cfg['name']}_p{p}.npy") for p in range(layout.page_count)]
            cov = [page_coverage(px) for px in pages]
            vals = [np.where(c[:, :, None], px[:, :, :3], 0.0) for px, c in zip(pages, cov)]
            if cfg["margin"] == 0:
                bl_cov0 = (cov, vals)
            rs = cfg["runs"]
            rows.append({
                "name": f"Blender {bres['blender']} Cycles EMIT bake, CPU, {cfg['samples']} "
                        f"sample{'s' if cfg['samples'] > 1 else ''}, margin {cfg['margin']}",
                "baker": "blender", "samples": cfg["samples"], "margin": cfg["margin"],
                "runs": len(rs), "init": median([r["build"] for r in rs]),
                "bake": median([r["bake"] for r in rs]), "fill": 0.0,
                "bake_call": median([r["bake"] for r in rs]),
                "read": median([r["read"] for r in rs]),
                "total": median([r["total"] for r in rs]),
                "covered": int(sum(int(c.sum()) for c in cov)),
                **point_errors(layout, face, bary, Lx, vals)})
            del pages, vals
        coverage = compare_coverage(gl_cov, bl_cov0[0], gl_filled, bl_cov0[1]) \
            if bl_cov0 else {}
    finally:
        if tmp:
            tmp.cleanup()
    return {"machine": {**machine(), "renderer": rend if rend else renderer()},
            "scene": str(scene_path), "points": points, "seed": seed, "repeat": repeat,
            "fill": fill,
            "layout": {**summary, "padding": margin, "load_s": t_load, "layout_s": t_layout,
                       "export_s": t_export},
            "blender": {"version": bres["blender"], "python": python,
                        "import_bpy_s": bres["import_bpy"], "load_inputs_s": bres["load_inputs"],
                        "child_wall_s": bres["child_wall"], "child_run_s": t_child,
                        "threads": threads, "margin_type": margin_type},
            "rows": rows, "coverage": coverage,
            "bracket": bracket(gl_before, gl_after, rows, same_bytes),
            "pairs": pairs(gl_paired, bres["configs"][0]["runs"])}


def run_child(python: str, work: Path, gpubake_run) -> list[dict]:
    """Blender's child on ``work``; before each timed run of its first configuration it
    waits while ``gpubake_run()`` (one gpubake bake call) runs here. Returns those
    runs. The child's other output (Blender's "Info: Baking map saved ...") goes to
    stderr."""
    proc = subprocess.Popen([python, str(Path(__file__).resolve()), "--child", str(work)],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    paired = []
    try:
        for line in proc.stdout:
            if line.startswith(PAIR_LINE):
                paired.append(gpubake_run())
                proc.stdin.write("go\n")
                proc.stdin.flush()
            else:
                sys.stderr.write(line)
    finally:
        proc.stdin.close()
        rc = proc.wait()
    if rc:
        raise subprocess.CalledProcessError(rc, proc.args)
    return paired


def pairs(gl_paired: list[dict], blender_runs: list[dict]) -> dict:
    """Each Cycles run of the first configuration over the gpubake bake call timed right
    before it (the same minute of the machine), and their median."""
    from bench_bake import median

    r = [b["bake"] / g["bake+fill"] for g, b in zip(gl_paired, blender_runs)]
    return {"gpubake": [g["bake+fill"] for g in gl_paired],
            "cycles": [b["bake"] for b in blender_runs[: len(r)]], "ratios": r,
            "median": median(r)}


def bracket(before: list[dict], after: list[dict], rows: list[dict], same_bytes: bool
            ) -> dict:
    """gpubake's bake call (median) in the runs before and after Blender's, and Cycles'
    first (1-sample, margin = padding) bake call over each: the spread is the machine's
    drift between the two minutes."""
    from bench_bake import median

    b = median([r["bake+fill"] for r in before])
    a = median([r["bake+fill"] for r in after])
    cyc = next((r["bake_call"] for r in rows if r["baker"] == "blender"), float("nan"))
    return {"before": b, "after": a, "ratio_before": cyc / b, "ratio_after": cyc / a,
            "same_bytes": bool(same_bytes)}


def tables(res: dict) -> str:
    from bench_bake import fmt_table

    m, lay, b = res["machine"], res["layout"], res["blender"]
    head = (f"Scene {Path(res['scene']).name}, layout of {lay['faces']:,} drawn faces "
            f"({lay['back_faces']:,} back sides), {lay['pages']} pages ({lay['page_texels']:,} "
            f"texels), padding {lay['padding']}; {res['points']:,} area-weighted points (seed "
            f"{res['seed']}); {m.get('cpu', '?')}, {m['cpus']} cores, {m['renderer']}, "
            f"LP_NUM_THREADS={m['LP_NUM_THREADS']}, Cycles threads {b['threads']}, load "
            f"{m.get('loadavg')}, {m['date']}, gpubake {m.get('commit', '?')}, Blender "
            f"{b['version']}")
    gl = res["rows"][0]
    rows = []
    for r in res["rows"]:
        rows.append([r["name"], r["runs"], r["init"], r["bake"], r["fill"], r["bake_call"],
                     r["total"], r["bake_call"] / gl["bake_call"], r["total"] / gl["total"],
                     r["covered"], r["rel_mean"], r["rel_p99"], r["rel_max"]])
    out = head + "\n" + fmt_table(
        ["baker", "runs",
         "setup s (GL context, baker, page targets, textures / Blender scene build)",
         "bake s", "gutter fill s", "bake call s (bake + fill; Blender: margin inside)",
         "total s (setup + bake + fill / read back)", "bake call / gpubake",
         "total / gpubake", "covered texels", "rel. err mean", "rel. err p99",
         "rel. err max"], rows,
        f"**gpubake vs Blender Cycles, same layout, same pages (median of the runs where "
        f"runs > 1; gpubake: {res['repeat']} before and {res['repeat']} after Blender's)**")
    pr = res.get("pairs")
    if pr and pr["ratios"]:
        out += ("\n\nSide by side (gpubake's bake call, then Cycles' first row, round by "
                "round): " + ", ".join(f"{g:.3f} / {c:.3f} s = {r:.2f}x" for g, c, r in
                                      zip(pr["gpubake"], pr["cycles"], pr["ratios"]))
                + f"; **median {pr['median']:.2f}x**.")
    br = res.get("bracket")
    if br:
        out += (f"\n\ngpubake's bake call before / after Blender's runs: {br['before']:.3f} / "
                f"{br['after']:.3f} s; Cycles' first row over each: {br['ratio_before']:.2f}x / "
                f"{br['ratio_after']:.2f}x (the machine's drift); the pages of the two "
                f"brackets byte-identical: {'yes' if br['same_bytes'] else 'NO'}.")
    c = res.get("coverage") or {}
    if c:
        out += "\n" + fmt_table(
            ["gpubake covered", "Blender covered (margin 0)", "gpubake only",
             "gpubake only / gpubake", "Blender only", "Blender only / Blender",
             "both: rel. diff mean", "both: rel. diff p99", "both: rel. diff max"],
            [[c["gl_covered"], c["blender_covered"], c["gl_only"], c["gl_only_frac"],
              c["blender_only"], c["blender_only_frac"], c["both_rel_mean"],
              c["both_rel_p99"], c["both_rel_max"]]],
            "**Texel coverage (gpubake conservative vs Cycles margin-0 bake) and agreement "
            "on texels both cover**")
    out += (f"\n\nOnce per run: load {lay['load_s']:.2f} s + layout {lay['layout_s']:.2f} s "
            f"(gpubake; Blender bakes this layout), exchange file {lay['export_s']:.2f} s, "
            f"child start + `import bpy` {b['import_bpy_s']:.2f} s, reading the inputs "
            f"{b['load_inputs_s']:.2f} s, child wall {b['child_wall_s']:.1f} s in all.")
    return out


def main(argv=None) -> int:
    from bench_bake import add_json_args, emit, print_saved

    if argv is None:
        argv = sys.argv[1:]
    if argv[:1] == ["--child"]:
        return child_main(Path(argv[1]))
    for p in (ROOT, HERE):
        if str(p) not in sys.path:
            sys.path.insert(0, str(p))
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", type=Path, default=ROOT / "gpubake" / "data" / "room.glb")
    ap.add_argument("--bpy-python", help="interpreter with bpy (default: $GPUBAKE_BPY_PYTHON, "
                    "else this one)")
    ap.add_argument("--points", type=int, default=200_000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--samples", type=int, nargs="+", default=[1, 4, 16],
                    help="Cycles samples per texel; the first is repeated and used for coverage")
    ap.add_argument("--margin-type", default="EXTEND", choices=["EXTEND", "ADJACENT_FACES"])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--keep", type=Path, help="keep the exchange files in this folder")
    ap.add_argument("--fill", default="pipelined", choices=["pipelined", "serial"],
                    help="gpubake's gutter fill of page p beside the draw of page p + 1 "
                    "(as the pipeline's colour pass) or after each draw")
    add_json_args(ap)
    a = ap.parse_args(argv)
    if print_saved(a, tables):
        return 0
    python = bpy_python(a.bpy_python)
    version = bpy_probe(python)
    if version is None:
        print(f"{SKIP_LINE} (no `import bpy` in {python}: python3.11 -m venv V && "
              f"V/bin/pip install bpy==5.0.1, then --bpy-python V/bin/python)")
        return 0
    from bench_bake import set_lp_threads

    print(f"LP_NUM_THREADS={set_lp_threads()}; Blender {version} via {python}", flush=True)
    res = run(a.scene, python, a.points, a.repeat, tuple(a.samples), a.seed, a.keep,
              a.margin_type, a.fill)
    emit(res, tables, a.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
