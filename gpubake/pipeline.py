"""The bake pipeline, top to bottom: load -> layout -> bake -> colour -> pack -> export.

Each stage is a function over plain arrays (see :mod:`gpubake.stages`). The
output folder is written under a temporary name beside it and renamed into
place when complete, so an interrupted bake never leaves a half-written one.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from . import __version__
from .exchange.gltf import load_gltf
from .exchange.images import write_image
from .layout import LayoutOptions, face_data, make_charts, pack_charts, page_faces
from .minimise import MinimiseOptions
from .stages import BakedPage, ExportMesh, Layout, Scene
from .summary import scene_summary


@dataclass(frozen=True)
class BakeOptions:
    layout: LayoutOptions = field(default_factory=LayoutOptions)
    backend: str = "gl"  # "gl" or "reference"
    gl_backend: str = "auto"  # "auto", "egl", "osmesa"
    device: int | None = None
    formats: tuple[str, ...] = ("vrml",)
    tonemap: str = "reinhard"
    exposure: float | None = None
    tonemap_params: dict = field(default_factory=dict)  # operator parameters by name
    primaries: str = "rec709"  # CIE Y weights: "rec709" or "radiance"
    false_color: str | None = None  # table file (JSON/CSV), or "generated" for --fc-*
    fc_max: float | None = None
    fc_steps: int = 8
    fc_log: float | None = None
    fc_palette: str = "def"
    fc_smooth: bool = False
    fc_contours: bool = False
    hdr: bool = False
    png: str = "fast"  # atlas PNG encoding: "fast" or "small" (images.PNG_COMPRESSION)
    page_memory_mb: int = 2048  # float pages kept in memory between passes; beyond: disk
    check: bool = False
    gzip: bool = False
    collision: bool = True
    quiet: bool = False
    minimise: MinimiseOptions = field(default_factory=MinimiseOptions)


class Progress:
    """One-line progress bars on stderr (silenced by -q or when not a TTY in CI)."""

    def __init__(self, quiet: bool) -> None:
        self.quiet = quiet

    def __call__(self, stage: str, done: int, total: int) -> None:
        if self.quiet:
            return
        width = 30
        fill = int(width * done / max(total, 1))
        end = "\n" if done >= total else ""
        sys.stderr.write(f"\r{stage:<8} [{'#' * fill}{'.' * (width - fill)}] {done}/{total}{end}")
        sys.stderr.flush()


# ---------------------------------------------------------------- bake
def make_baker(scene: Scene, opts: BakeOptions):
    """A callable (page index, size, FaceData, first face) -> BakedPage for the backend."""
    if opts.backend == "reference":
        from . import reference

        def bake(index, size, faces, first_face):
            L, covered, owner, _area = reference.bake_page(
                faces.xy, faces.e_front, faces.e_back, faces.uv0, faces.material,
                scene.materials, scene.textures, size[0], size[1])
            owner = np.where(owner >= 0, owner + first_face, -1).astype(np.int32)
            return BakedPage(index, L.astype(np.float32), covered, owner)

        return bake, "numpy-reference (float64)"
    from .gl.bake import GLBaker
    from .gl.context import get_context, renderer_string

    ctx = get_context(opts.gl_backend, opts.device)
    baker = GLBaker(ctx, scene.materials, scene.textures)
    return (lambda i, size, faces, first: baker.bake_page(i, size, faces, first)), \
        renderer_string(ctx)


def face_texel_area(layout: Layout) -> np.ndarray:
    """(F,) float64 world area (m^2) one texel of each face's chart represents:
    1/density^2 (the statistics' texel weights)."""
    from .layout import world_area_per_texel

    return world_area_per_texel(None, layout)[layout.face_chart]


def page_values(lum: np.ndarray, owner: np.ndarray, face_area: np.ndarray,
                primaries: str) -> tuple[np.ndarray, np.ndarray]:
    """Compact statistics input of one page: ``(y, w)``, (n,) float64 CIE Y
    (:func:`gpubake.colour.luminance` in float64) and world area of its n covered
    texels, row-major.  lum (H, W, 3) float32, owner (H, W) int32 (-1 uncovered)."""
    from .colour import y_weights

    o = owner.ravel()
    c = o >= 0
    wr, wg, wb = y_weights(primaries)
    w64 = np.asarray((wr, wg, wb), np.float64)  # float64 weights: float64 products
    y = lum[:, :, 0] * w64[0]
    y += lum[:, :, 1] * w64[1]
    y += lum[:, :, 2] * w64[2]
    return y.ravel()[c], face_area[o[c]]


# ---------------------------------------------------------------- colour
def false_color_table(opts: BakeOptions):
    """The false-colour table of the options, or None (tone mapping)."""
    from . import falsecolor

    if opts.false_color is None:
        return None
    if opts.false_color != "generated":
        return falsecolor.load_table(opts.false_color)
    if opts.fc_max is None:
        from .errors import OptionError

        raise OptionError("--fc-steps/--fc-log/--fc-palette need --fc-max (the top of the "
                          "scale, cd/m2)")
    return falsecolor.generated_table(opts.fc_max, opts.fc_steps, opts.fc_log, opts.fc_palette,
                                      opts.fc_smooth)


class Colourer:
    """Turns a float page into 8-bit display colours: tone mapping of the final L, or
    false colours of its photometric Y. The GL backend runs colour.frag; the reference
    backend runs the NumPy twins."""

    def __init__(self, opts: BakeOptions, stats, table) -> None:
        from . import colour, falsecolor

        self.opts = opts
        self.stats = stats
        self.table = table
        self.params = None
        self.gl = None
        if table is None:
            self.params = replace(colour.default_params(opts.tonemap), **opts.tonemap_params)
            if opts.tonemap == "exposure" and opts.exposure is not None:
                self.params = replace(self.params, scale=opts.exposure)
        if opts.backend == "gl":
            from .gl.colour import GLColour
            from .gl.context import get_context

            ctx = get_context(opts.gl_backend, opts.device)
            if table is None:
                setup = colour.shader_setup(opts.tonemap, stats, self.params)
                self.gl = GLColour(ctx, {setup.define: True}, setup.uniforms, setup.lut,
                                   output="dither")
            else:
                defs: dict[str, object] = {"FALSECOLOR": True}
                if table.smooth:
                    defs["FALSECOLOR_SMOOTH"] = True
                u = dict(falsecolor.shader_setup(table))
                u["u_y_weights"] = colour.y_weights(opts.primaries)
                self.gl = GLColour(ctx, defs, u,
                                   output="float" if opts.fc_contours else "round")

    def __call__(self, lum: np.ndarray, covered: np.ndarray) -> np.ndarray:
        from . import colour, falsecolor, post

        if self.gl is not None:
            disp = self.gl.apply(lum)
            if disp.dtype == np.uint8:
                return disp  # dithered / rounded in the shader
        elif self.table is None:
            disp = colour.tonemap_rgb(lum, None, self.opts.tonemap, self.stats, self.params)
        else:
            y = colour.luminance(lum.astype(np.float64), self.opts.primaries)
            disp = falsecolor.false_color(y, None, self.table)
        if self.table is None:
            return post.dither_to_uint8(disp)
        if self.opts.fc_contours:
            y = colour.luminance(lum.astype(np.float64), self.opts.primaries)
            m = falsecolor.contour_mask(y, covered, self.table)
            disp = disp.copy()
            disp[m] = 0.0
        return post.quantize_uint8(disp)  # exact band colours: no dither

    def display(self, lum: np.ndarray) -> np.ndarray:
        """Display values of L in 8-bit steps (floats, before dither): the NumPy twin."""
        from . import colour, falsecolor

        if self.table is None:
            return colour.tonemap_rgb(lum, None, self.opts.tonemap, self.stats,
                                      self.params).astype(np.float64) * 255.0
        y = colour.luminance(np.asarray(lum, np.float64), self.opts.primaries)
        return falsecolor.false_color(y, None, self.table).astype(np.float64) * 255.0

    def describe(self) -> dict:
        if self.table is None:
            return {"mode": "tonemap", "operator": self.opts.tonemap,
                    "parameters": asdict(self.params), "primaries": self.stats.primaries,
                    "statistics": _stats_dict(self.stats), "dither": "ordered (Bayer 8x8)",
                    "encoding": "sRGB (IEC 61966-2-1 piecewise)"}
        return {"mode": "false-color", "table": self.table.to_dict(),
                "primaries": self.opts.primaries, "contours": self.opts.fc_contours,
                "legend": "legend.png", "statistics": _stats_dict(self.stats)}


# ---------------------------------------------------------------- export
def export_mesh(scene: Scene, layout: Layout, page_files: tuple[str, ...]) -> ExportMesh:
    side = layout.face_side.astype(bool)
    rev = np.where(side[:, None], np.array([0, 2, 1]), np.array([0, 1, 2]))
    pos = scene.positions[layout.face_tri[:, None], rev]
    sizes = layout.page_sizes[layout.face_page].astype(np.float64)  # (F, 2)
    uv = layout.face_xy.astype(np.float64) / sizes[:, None, :]
    return ExportMesh(positions=pos, page_uv=uv, page=layout.face_page,
                      object_id=scene.mesh[layout.face_tri],
                      object_names=tuple(m.name for m in scene.meshes),
                      page_files=page_files, page_sizes=layout.page_sizes, camera=scene.camera)


def _export(scene: Scene, layout: Layout, files: tuple[str, ...], stage_dir: Path,
            stem: str, opts: BakeOptions) -> list[str]:
    mesh = export_mesh(scene, layout, files)
    written: list[str] = []
    solid = True  # both sides of two-sided surfaces whose sides differ are separate faces
    for fmt in opts.formats:
        if fmt == "vrml":
            from .exchange.vrml import write_vrml

            ext = ".wrz" if opts.gzip else ".wrl"
            written += write_vrml(str(stage_dir / f"{stem}{ext}"), mesh, gzip=opts.gzip,
                                  collision=opts.collision, solid=solid)
        elif fmt in ("x3d", "x3dv"):
            from .exchange.x3d import write_x3d

            written += write_x3d(str(stage_dir / f"{stem}.x3dv"), mesh, encoding="classic",
                                 solid=solid)
            if fmt == "x3d":
                written += write_x3d(str(stage_dir / f"{stem}.x3d"), mesh, encoding="xml",
                                     solid=solid)
        elif fmt in ("gltf", "glb"):
            from .exchange.gltf_out import write_glb

            written += write_glb(str(stage_dir / f"{stem}.glb"), mesh, solid=solid)
    return [os.path.basename(str(w)) for w in written]


# ---------------------------------------------------------------- output folder
def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _stage_dir(outdir: Path) -> Path:
    """A fresh temporary folder beside ``outdir``; leftovers of killed bakes
    (``.NAME.partial-PID`` / ``.NAME.old-PID`` of dead processes) are removed."""
    outdir.parent.mkdir(parents=True, exist_ok=True)
    for kind in ("partial", "old"):
        for left in outdir.parent.glob(f".{outdir.name}.{kind}-*"):
            pid = left.name.rsplit("-", 1)[-1]
            if pid.isdigit() and int(pid) != os.getpid() and not _pid_alive(int(pid)):
                shutil.rmtree(left, ignore_errors=True)
    tmp = outdir.parent / f".{outdir.name}.partial-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    return tmp


def _exchange(a: Path, b: Path) -> bool:
    """Atomically swap two paths (Linux renameat2 RENAME_EXCHANGE); False if unsupported."""
    import ctypes

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd, rename_exchange = -100, 2
    return fn(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0


def _commit_dir(tmp: Path, outdir: Path) -> None:
    """Move the finished folder into place. Where the kernel can swap two folders in one
    step the output path always holds a complete output (the previous one, then the new
    one); elsewhere there is a moment with none, never a mix."""
    if outdir.exists():
        old = outdir.parent / f".{outdir.name}.old-{os.getpid()}"
        if _exchange(tmp, outdir):
            shutil.rmtree(tmp, ignore_errors=True)  # tmp now holds the previous output
            return
        os.replace(outdir, old)
        os.replace(tmp, outdir)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, outdir)


# ---------------------------------------------------------------- main entry
def bake(scene_path: str | os.PathLike, outdir: str | os.PathLike,
         opts: BakeOptions = BakeOptions(), extra_report: dict | None = None,
         page_baker=None, progress=None) -> dict:
    """Bake a scene into ``outdir``; returns the report (also written as report.json).

    extra_report: entries merged into report.json (e.g. a batch's input hash), written
    before the folder is renamed into place. page_baker: optional replacement of
    :func:`make_baker`'s callable, ``(page, size, FaceData, first_face) -> BakedPage``
    (used to bake pages elsewhere, e.g. on Dask workers; an optional
    ``page_baker.prepare(scene, layout)`` is called before each layout's pages).
    progress: ``(stage, done, total)`` callback (default: bars on stderr unless quiet).
    """
    progress = progress or Progress(opts.quiet)
    timings: dict[str, float] = {}
    t_all = time.perf_counter()

    t = time.perf_counter()
    table = false_color_table(opts)  # a bad table fails before any work too
    scene = load_gltf(scene_path)  # validates everything before any work
    timings["load"] = time.perf_counter() - t

    t = time.perf_counter()
    charts = make_charts(scene, opts.layout)
    layout = pack_charts(scene, charts, opts.layout)
    timings["layout"] = time.perf_counter() - t

    outdir = Path(outdir)
    stem = Path(scene_path).stem
    stage = _stage_dir(outdir)
    try:
        report = _bake_into(scene, charts, layout, stage, stem, opts, progress, timings,
                            page_baker, table)
        report.update(extra_report or {})
        report["timings_s"]["total"] = time.perf_counter() - t_all
        (stage / "report.json").write_text(
            json.dumps(_finite(report), indent=2, default=_json_default, allow_nan=False))
        _commit_dir(stage, outdir)
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    return report


def _finite(o):
    """The report with non-finite floats (e.g. the log-average of an all-black scene)
    as null: report.json stays strict JSON."""
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_finite(v) for v in o]
    if isinstance(o, (float, np.floating)) and not np.isfinite(o):
        return None
    return o


def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o))


def _bake_pages(scene, layout, bake_page, store: PageStore, progress, check=None,
                stats_acc=None) -> list[int]:
    """Bake every page of ``layout`` into ``store``; returns the covered-texel count of
    each page."""
    prepare = getattr(bake_page, "prepare", None)
    if prepare is not None:
        prepare(scene, layout)
    face_area = face_texel_area(layout) if stats_acc is not None else None

    def finish(p: int, page: BakedPage) -> int:
        # statistics and spill of page p, on a worker thread while page p + 1 is drawn;
        # one worker, pages in order: the float sums are deterministic
        if stats_acc is not None:
            stats_acc.add_values(*page_values(page.luminance, page.owner, face_area,
                                              stats_acc.primaries))
        store.put(p, page)
        return int(page.covered.sum())

    from concurrent.futures import ThreadPoolExecutor

    cover = []
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="gpubake-page") as worker:
        pending = None
        for p in range(layout.page_count):
            sl = page_faces(layout, p)
            faces = face_data(scene, layout, sl)
            size = tuple(int(v) for v in layout.page_sizes[p])
            page = bake_page(p, size, faces, sl.start)
            if check is not None:
                check.add(p, size, faces, sl.start, page)
            if pending is not None:
                cover.append(pending.result())  # at most two pages in memory
            pending = worker.submit(finish, p, page)
            progress("bake", p + 1, layout.page_count)
        if pending is not None:
            cover.append(pending.result())
    return cover


def _bake_into(scene, charts, layout, stage, stem, opts, progress, timings, page_baker=None,
               table=None) -> dict:
    from . import colour, post

    if page_baker is not None:
        bake_page, renderer = page_baker, getattr(page_baker, "renderer", "external")
    else:
        bake_page, renderer = make_baker(scene, opts)
    budget = _Budget(max(0, int(opts.page_memory_mb)) << 20)
    full_store = PageStore(stage / ".float-full", budget)

    # pass 1: bake every page at full density, accumulate scene statistics
    t = time.perf_counter()
    stats_acc = colour.StatsAccumulator(opts.primaries)
    minimising = opts.minimise.max_error > 0
    check = None if minimising or not opts.check else CheckAccumulator(scene, layout)
    page_cover = _bake_pages(scene, layout, bake_page, full_store, progress, check, stats_acc)
    timings["bake"] = time.perf_counter() - t

    # statistics, pass 2: the log histogram between the limits pass 1 found (only for
    # the operator that uses it)
    t = time.perf_counter()
    histogram = table is None and opts.tonemap == "ward-histogram"
    if histogram:
        face_area = face_texel_area(layout)
        for p in range(layout.page_count):
            lum, owner = full_store.get(p)
            stats_acc.add_histogram_values(*page_values(lum, owner, face_area, opts.primaries))
    stats = stats_acc.result(histogram=histogram)
    colourer = Colourer(opts, stats, table)
    timings["color"] = time.perf_counter() - t

    # minimisation: constant charts to 4x4 blocks, smooth ones to lower densities
    final, final_store, mini = layout, full_store, None
    if minimising:
        t = time.perf_counter()
        final, final_store, page_cover, mini = _minimise(
            scene, charts, layout, full_store, page_cover, stage, colourer, bake_page, opts,
            progress, budget)
        if opts.check:
            check = CheckAccumulator(scene, final)
            for p in range(final.page_count):
                sl = page_faces(final, p)
                lum, owner = final_store.get(p)
                check.add(p, tuple(int(v) for v in final.page_sizes[p]),
                          face_data(scene, final, sl), sl.start,
                          BakedPage(p, lum, owner >= 0, owner))
        timings["minimise"] = time.perf_counter() - t
    spilled = {"full": full_store.spilled}
    if final_store is not full_store:
        full_store.close()  # the minimised pages replace the full-density ones
        spilled["final"] = final_store.spilled
    layout = final
    npages = layout.page_count
    covered_total = sum(page_cover)

    # pass 2: gutter (in float), tone map, 8-bit, write pages
    t = time.perf_counter()
    files = []
    hdr_files = []
    if table is not None:
        from .falsecolor import write_legend

        write_legend(stage / "legend.png", table)
    t_pack = 0.0
    # page images are encoded on a writer thread (zlib and OpenImageIO release the GIL)
    # while the next page is filled and coloured
    from concurrent.futures import ThreadPoolExecutor

    writer = ThreadPoolExecutor(max_workers=1, thread_name_prefix="gpubake-write")
    writes = []
    for p in range(npages):
        lum, owner = final_store.get(p)
        final_store.drop(p)  # memory back as the pages are written
        covered = owner >= 0
        tp = time.perf_counter()
        filled = post.fill_gutter(lum, covered)  # charts never mix: no chart map needed
        t_pack += time.perf_counter() - tp
        img = colourer(filled, covered)
        name = f"atlas_{p:03d}.png"
        writes.append(writer.submit(write_image, str(stage / name), img, opts.png))
        files.append(name)
        if opts.hdr:
            hname = f"atlas_{p:03d}.exr"
            rgba = np.concatenate([filled, covered[:, :, None].astype(np.float32)], axis=2)
            writes.append(writer.submit(write_image, str(stage / hname), rgba))
            hdr_files.append(hname)
        while len(writes) > 4:  # bounded: pages wait in memory for at most a few writes
            writes.pop(0).result()
        progress("color", p + 1, npages)
    for w in writes:
        w.result()  # re-raises a failed write
    writer.shutdown()
    final_store.close()
    timings["color"] += time.perf_counter() - t - t_pack
    timings["pack"] = t_pack

    t = time.perf_counter()
    exported = _export(scene, layout, tuple(files), stage, stem, opts)
    timings["export"] = time.perf_counter() - t

    page_texels = [int(w * h) for w, h in layout.page_sizes]
    report = {
        "gpubake_version": __version__,
        "input": scene_summary(scene),
        "renderer": renderer,
        "backend": opts.backend,
        "atlases": {
            "count": npages, "files": files, "hdr_files": hdr_files,
            "sizes": layout.page_sizes.tolist(),
            "utilisation": [c / n for c, n in zip(page_cover, page_texels)],
            "utilisation_overall": covered_total / max(sum(page_texels), 1),
            "covered_texels": covered_total,
            # float pages that did not fit in --page-memory and went to disk
            "float_pages_spilled": spilled,
        },
        "layout": {
            "faces": layout.face_count,
            "back_faces": int(layout.face_side.sum()),
            "charts": int(layout.chart_rect.shape[0]),
            "padding": layout.padding,
            "density_texels_per_m": {
                "min": float(layout.chart_density.min()),
                "max": float(layout.chart_density.max()),
                "median": float(np.median(layout.chart_density)),
            },
            "density_per_material": _density_per_material(scene, layout),
            "warnings": list(layout.warnings),
        },
        "color": colourer.describe(),
        "minimisation": mini,
        "outputs": exported,
        "timings_s": timings,
        "options": _options_dict(opts),
    }
    if check is not None:
        report["check"] = check.result()
    return report


def _minimise(scene, charts, full, full_store, full_cover, stage, colourer, bake_page, opts,
              progress, budget):
    """Choose chart densities from the full bake, bake the minimised layout, verify it
    against the full bake and give charts that miss the bound their density back."""
    from . import minimise

    full_pages = full_store.get

    display = colourer.display
    dec = minimise.decide(full, charts, full_pages, display, opts.minimise,
                          smooth=colourer.table is None)
    full_texels = int(full.chart_rect[full.chart_rep == np.arange(charts.count), 2:].prod(1).sum())
    info = {"max_error_lsb": opts.minimise.max_error, "constant_charts": 0, "scaled_charts": 0,
            "texels_full": full_texels, "texels_final": full_texels, "texels_saved": 0,
            "rebaked_charts": 0, "verified_max_error_lsb": 0.0,
            "deduplicated_charts": int((full.chart_rep != np.arange(charts.count)).sum()),
            "pages_full": full.page_count}
    reps = full.chart_rep == np.arange(charts.count)
    ext = np.maximum(1, np.ceil(charts.ext * dec.scale[:, None])).prod(axis=1)
    forced = charts.constant if charts.constant is not None else False
    predicted = int(np.where(dec.constant | forced, 16, ext)[reps].sum())
    info["texels_predicted"] = predicted
    if full_texels - predicted < opts.minimise.min_saving * full_texels:
        # not worth a second bake: keep the full-density pages
        info["pages_final"] = full.page_count
        info["skipped"] = (f"predicted saving {full_texels - predicted} texels < "
                           f"{opts.minimise.min_saving:.0%} of {full_texels}")
        return full, full_store, full_cover, info
    scale, constant = dec.scale.copy(), dec.constant.copy()
    for attempt in range(3):
        final = pack_charts(scene, charts, opts.layout, scale, constant)
        final_store = PageStore(stage / f".float-final{attempt}", budget)
        cover = _bake_pages(scene, final, bake_page, final_store, progress)
        err = minimise.verify(full, final, charts, full_pages, final_store.get, display)
        bad = err > opts.minimise.max_error
        if not bad.any() or attempt == 2:
            break
        # a chart whose prediction failed gets twice its density (a constant one its full)
        info["rebaked_charts"] += int(bad.sum())
        scale[bad & constant] = 1.0
        constant[bad] = False
        scale[bad] = np.minimum(1.0, scale[bad] * 2)
        final_store.close()
    reps = final.chart_rep == np.arange(charts.count)
    info.update(constant_charts=int((final.chart_constant & reps).sum()),
                scaled_charts=int(((final.chart_scale < 1) & ~final.chart_constant & reps).sum()),
                texels_final=int(final.chart_rect[reps, 2:].prod(1).sum()),
                verified_max_error_lsb=float(err.max(initial=0.0)),
                charts_over_bound=int(bad.sum()), pages_final=final.page_count)
    info["texels_saved"] = info["texels_full"] - info["texels_final"]
    return final, final_store, cover, info


class _Budget:
    """Bytes of float pages the page stores of one bake may still keep in memory."""

    def __init__(self, total: int) -> None:
        self.left = total


class PageStore:
    """Float pages between passes: kept in memory while a shared byte budget lasts
    (``--page-memory``), spilled to ``folder`` beyond it, so memory does not grow
    with the page count and fast disks are not needed for scenes that fit.

    A page is one (H, W, 4) float32 array: L and the owner's int32 bits. ``put`` is
    called from the bake's worker thread, ``get`` after the pages are baked.
    """

    def __init__(self, folder: Path, budget: _Budget) -> None:
        self.folder = folder
        self.budget = budget
        self._mem: dict[int, np.ndarray] = {}
        self.spilled = 0

    def put(self, p: int, page: BakedPage) -> None:
        lum = page.luminance
        base = lum.base
        if (isinstance(base, np.ndarray) and base.dtype == np.float32
                and base.shape == lum.shape[:2] + (4,) and base.flags.c_contiguous
                and base.flags.writeable and lum.ctypes.data == base.ctypes.data
                and lum.strides == base.strides):
            arr = base  # lum is the RGB of the bake's RGBA read-back buffer: its alpha is free
        else:
            arr = np.empty(lum.shape[:2] + (4,), np.float32)
            arr[:, :, :3] = lum
        arr[:, :, 3] = page.owner.view(np.float32)
        if arr.nbytes <= self.budget.left:
            self.budget.left -= arr.nbytes
            self._mem[p] = arr
            return
        self.folder.mkdir(exist_ok=True)
        np.save(self.folder / f"{p}.npy", arr)
        self.spilled += 1

    def get(self, p: int) -> tuple[np.ndarray, np.ndarray]:
        """(L (H, W, 3) float32, owner (H, W) int32): views of the stored array."""
        arr = self._mem.get(p)
        if arr is None:
            arr = np.load(self.folder / f"{p}.npy")
        return arr[:, :, :3], arr[:, :, 3].view(np.int32)

    def drop(self, p: int) -> None:
        """Forget page ``p`` (its memory goes back to the budget)."""
        arr = self._mem.pop(p, None)
        if arr is not None:
            self.budget.left += arr.nbytes
        (self.folder / f"{p}.npy").unlink(missing_ok=True)

    def close(self) -> None:
        for p in list(self._mem):
            self.drop(p)
        shutil.rmtree(self.folder, ignore_errors=True)


def _stats_dict(stats) -> dict:
    d = {k: getattr(stats, k) for k in ("primaries", "texels", "area", "zero_texels",
                                         "zero_area", "log_mean", "y_min", "y_max",
                                         "hist_lo", "hist_hi")}
    d["log_average"] = float(np.exp(stats.log_mean)) if np.isfinite(stats.log_mean) else 0.0
    d["histogram"] = np.asarray(stats.hist).tolist() if stats.has_histogram else None
    return d


def _density_per_material(scene: Scene, layout: Layout) -> dict:
    """Texels per metre the density rule gave each material's positive-side charts
    (minimised charts excluded: their reduction is reported under "minimisation")."""
    out = {}
    fmat = scene.material[layout.face_tri]
    keep = (layout.face_side == 0)
    if layout.chart_scale is not None:
        keep &= (layout.chart_scale == 1)[layout.face_chart] & ~layout.chart_constant[
            layout.face_chart]
    for i, m in enumerate(scene.materials):
        charts = np.unique(layout.face_chart[(fmat == i) & keep])
        if charts.size:
            d = layout.chart_density[charts]
            out[m.name] = {"min": float(d.min()), "max": float(d.max())}
    return out


def _options_dict(opts: BakeOptions) -> dict:
    d = asdict(opts)
    d["formats"] = list(opts.formats)
    return d


# ---------------------------------------------------------------- --check
def relative_error(gpu: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """(H, W) relative error of a page: max over channels of |gpu - ref| divided by the
    reference texel's largest channel, floored at TOL.rel_floor x the page's largest value
    (float32 keeps 24 bits relative to a texel's magnitude, not to a channel that is 1e-5
    of the others)."""
    from .tolerances import TOL

    ref = np.asarray(ref, np.float64)
    mag = np.abs(ref).max(axis=2)
    den = np.maximum(mag, TOL.rel_floor * float(mag.max(initial=0.0)))
    diff = np.abs(np.asarray(gpu, np.float64) - ref).max(axis=2)
    return np.divide(diff, den, out=np.zeros_like(diff), where=den > 0)


class CheckAccumulator:
    """Bakes each page again with the float64 reference and compares."""

    def __init__(self, scene: Scene, layout: Layout) -> None:
        from .tolerances import TOL

        self.scene = scene
        self.layout = layout
        self.tol = TOL
        self.rel: list[np.ndarray] = []
        self.n = {"covered_gpu": [0, 0], "covered_ref": [0, 0], "mismatch": 0,
                  "mismatch_area_max": 0.0, "owner_differs": 0, "tie_texels": 0,
                  "tie_rel_max": 0.0}
        self.worst = (-1.0, None)

    def add(self, p: int, size, faces, first_face: int, page: BakedPage) -> None:
        from . import reference

        L, covered, owner, area = reference.bake_page(
            faces.xy, faces.e_front, faces.e_back, faces.uv0, faces.material,
            self.scene.materials, self.scene.textures, size[0], size[1])
        side = self.layout.face_side
        for s in (0, 1):
            g = page.covered & (side[np.maximum(page.owner, 0)] == s)
            r = covered & (side[np.maximum(owner + first_face, 0)] == s)
            self.n["covered_gpu"][s] += int(g.sum())
            self.n["covered_ref"][s] += int(r.sum())
        mism = page.covered != covered
        self.n["mismatch"] += int(mism.sum())
        if mism.any():
            self.n["mismatch_area_max"] = max(self.n["mismatch_area_max"],
                                              float(area[mism & covered].max(initial=0.0)))
        both = page.covered & covered
        differs = both & (page.owner != owner + first_face)
        self.n["owner_differs"] += int(differs.sum())
        err = relative_error(page.luminance, L)
        # ties of the rules (owner decided by a float32 near-tie in distance, or a texel the
        # owner only grazes) are reported apart: the sample point is ambiguous there
        ties = both & (differs | (area < self.tol.tie_area))
        if ties.any():
            self.n["tie_texels"] += int(ties.sum())
            self.n["tie_rel_max"] = max(self.n["tie_rel_max"], float(err[ties].max()))
        bb = both & ~ties
        if bb.any():
            self.rel.append(err[bb])
            j = np.unravel_index(np.argmax(np.where(bb, err, -1)), err.shape)
            if err[j] > self.worst[0]:
                self.worst = (float(err[j]), {"page": p, "x": int(j[1]), "y": int(j[0]),
                                              "gpu": page.luminance[j].tolist(),
                                              "reference": L[j].tolist()})

    def result(self) -> dict:
        rel = np.concatenate(self.rel) if self.rel else np.zeros(1)
        return {
            "covered_texels_gpu": {"front": self.n["covered_gpu"][0],
                                   "back": self.n["covered_gpu"][1]},
            "covered_texels_reference": {"front": self.n["covered_ref"][0],
                                         "back": self.n["covered_ref"][1]},
            "coverage_mismatch": self.n["mismatch"],
            "coverage_mismatch_max_area": self.n["mismatch_area_max"],
            "owner_differs": self.n["owner_differs"],
            "tie_texels": self.n["tie_texels"],
            "tie_rel_error_max": self.n["tie_rel_max"],
            "rel_error_max": float(rel.max()),
            "rel_error_p999": float(np.percentile(rel, 99.9)),
            "worst_texel": self.worst[1],
            "tolerances": asdict(self.tol),
        }


__all__ = ["BakeOptions", "bake", "scene_summary", "export_mesh", "replace"]
