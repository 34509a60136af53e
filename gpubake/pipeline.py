"""The bake pipeline, top to bottom: load -> layout -> bake -> colour -> pack -> export.

Each stage is a function over plain arrays (see :mod:`gpubake.stages`); the options
are one validated :class:`~gpubake.options.BakeOptions`. The output folder is checked
first (:func:`gpubake.outdir.check_target`: nothing a user owns is replaced), written
under a temporary name beside it and swapped into place when complete, so a failed or
interrupted bake leaves the previous output (or none).
"""

from __future__ import annotations

import os
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from ._version import __version__
from .check import CheckAccumulator
from .colour import CHROMATICITIES
from .colour_driver import Colourer
from .exchange.export import export
from .exchange.gltf import check_camera, load_gltf
from .exchange.html import check_viewer_assets
from .exchange.images import EXR_WHITE_LUMINANCE, exr_luminance_header, write_image
from .exchange.upaxis import turn_scene
from .falsecolor import illuminance_scene
from .layout import make_charts, pack_charts, page_inputs
from .options import BakeOptions, false_color_table, input_paths
from .outdir import LEGEND, check_target, json_bytes, staged
from .pagestore import Budget, PageStore
from .stages import BakedPage, ExportMesh, Layout, PageBaker, ProgressFn, Scene
from .summary import scene_summary

#: threads of the colour pass's gutter fill and of its PNG writer, each: page p's fill
#: (or encode) may run beside page p - 1's, where the draws outpace them (a GPU: draws of
#: milliseconds against ~0.1 s of NumPy or zlib, which release the GIL); with llvmpipe a
#: draw takes longer than a fill, so the second thread is rarely busy
PAGE_THREADS = min(2, os.cpu_count() or 1)


# ---------------------------------------------------------------- progress
class Progress:
    """Progress on stderr: bars redrawn in place on a terminal; elsewhere (CI logs, files)
    one plain line per finished stage with its time. Silent when quiet."""

    def __init__(self, quiet: bool, stream=None) -> None:
        self.quiet = quiet
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._start: dict[str, float] = {}
        self._last = time.perf_counter()  # end of the previous stage

    def __call__(self, stage: str, done: int, total: int) -> None:
        if self.quiet:
            return
        now = time.perf_counter()
        t0 = self._start.setdefault(stage, self._last if done >= total else now)
        finished = done >= total
        if self.tty:
            width = 30
            fill = int(width * done / max(total, 1))
            end = "\n" if finished else ""
            self.stream.write(f"\r{stage:<8} [{'#' * fill}{'.' * (width - fill)}] "
                              f"{done}/{total}{end}")
        elif finished:
            unit = "page" if stage in ("bake", "color") else "step"
            count = f" {total} {unit}{'s' if total != 1 else ''}," if total > 1 else ""
            self.stream.write(f"gpubake: {stage}:{count} {now - t0:.2f} s\n")
        if finished:
            self._start.pop(stage, None)
            self._last = now
        self.stream.flush()


# ---------------------------------------------------------------- bake
def make_baker(scene: Scene, opts: BakeOptions, gl=None) -> tuple[PageBaker, str]:
    """The page baker of the options' backend and its renderer string.

    gl: the GL session (GL backend; the caller owns it).
    """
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

    baker = GLBaker(gl, scene.materials, scene.textures)
    return baker.bake_page, _renderer(gl)


def _renderer(gl) -> str:
    return gl.renderer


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
    y, face = page_groups(lum, owner, primaries)
    return y, face_area[face]


def page_groups(lum: np.ndarray, owner: np.ndarray, primaries: str
                ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`page_values` with the owners instead of their areas: ``(y, face)``, the
    input of :meth:`gpubake.colour.StatsAccumulator.add_grouped` (weights
    ``face_texel_area(layout)``): no per-texel gather of areas."""
    from .colour import y_weights

    wr, wg, wb = y_weights(primaries)
    # float64 products of the float32 channels with float64 weights, summed in order, over
    # the whole page (channel views: a page store's RGBA rows are read in place, cheaper
    # than gathering the covered texels first), then the covered texels, row-major
    lum = np.asarray(lum)
    y = lum[:, :, 0] * np.float64(wr)
    y += lum[:, :, 1] * np.float64(wg)
    y += lum[:, :, 2] * np.float64(wb)
    cov = owner >= 0
    return y[cov], owner[cov]


def export_mesh(scene: Scene, layout: Layout, page_files: tuple[str, ...]) -> ExportMesh:
    side = layout.face_side.astype(bool)
    rev = np.where(side[:, None], np.array([0, 2, 1]), np.array([0, 1, 2]))
    # flat corner indices gathered with np.take (~3x faster than a two-array index)
    corner = layout.face_tri.astype(np.int64)[:, None] * 3 + rev
    pos = np.take(scene.positions.reshape(-1, 3), corner, axis=0)
    sizes = layout.page_sizes[layout.face_page].astype(np.float64)  # (F, 2)
    uv = layout.face_xy.astype(np.float64) / sizes[:, None, :]
    return ExportMesh(positions=pos, page_uv=uv, page=layout.face_page,
                      object_id=scene.mesh[layout.face_tri],
                      object_names=tuple(m.name for m in scene.meshes),
                      page_files=page_files, page_sizes=layout.page_sizes, camera=scene.camera)


# ---------------------------------------------------------------- main entry
def bake(scene_path: str | os.PathLike | Scene, outdir: str | os.PathLike,
         opts: BakeOptions | None = None, *, overwrite: bool = False,
         extra_report: dict | None = None, page_baker: PageBaker | None = None,
         progress: ProgressFn | None = None, gl=None,
         flags: tuple[str, str] = ("-o", "--overwrite")) -> dict:
    """Bake a scene into the folder ``outdir``; returns the report (also report.json).

    scene_path: a .glb/.gltf file, or a :class:`~gpubake.stages.Scene` already loaded
    or built from arrays (the load step is then skipped; the output folder is checked
    against the files it came from, and its outputs are named after the file, or
    ``scene.*`` for arrays). overwrite: replace ``outdir`` even when it holds files
    gpubake did not write (never a folder holding an input). extra_report: entries
    merged into report.json (e.g. a batch's input hash). page_baker: bakes the pages
    instead of the options' backend (:class:`~gpubake.stages.PageBaker`: Dask workers,
    a service's limits). progress: ``(stage, done, total)`` (default: :class:`Progress`
    on stderr unless quiet). gl: a :class:`~gpubake.gl.session.GLSession` to use (the
    caller keeps owning it); otherwise the bake opens one for the GL backend and
    releases it. flags: the front end's names of ``outdir`` and ``overwrite`` in the
    messages of a refused output folder.
    """
    opts = opts if opts is not None else BakeOptions()
    progress = progress or Progress(opts.quiet)
    timings: dict[str, float] = {}
    t_all = time.perf_counter()
    # the false-colour table and the viewer-assets folder: inputs like the scene's files
    other_inputs = input_paths(opts)
    given = scene_path if isinstance(scene_path, Scene) else None
    inputs = list(given.source_files) if given is not None else [scene_path]
    # refused before any work; once loaded, the files the scene references are known too
    names = dict(flag=flags[0], overwrite_flag=flags[1])
    target = check_target(outdir, overwrite=overwrite, protect=[*inputs, *other_inputs],
                          **names)

    t = time.perf_counter()
    table = false_color_table(opts)  # a bad table fails before any work too
    if opts.viewer_assets is not None:  # so does a viewer-assets folder without the scripts
        check_viewer_assets(opts.viewer_assets, opts.formats)
    if given is None:
        scene = load_gltf(scene_path)  # validates everything before any work
    else:
        scene = given  # validated when it was built
    check_camera(str(scene.path), scene.camera)  # a Scene edited after it was built too
    scene = turn_scene(scene, opts.up)  # --up z: turned once, every output +Y up
    if opts.fc_quantity == "illuminance":  # false colours of E: neutral materials
        scene = illuminance_scene(scene)
    if given is None:
        check_target(target, overwrite=overwrite, protect=[*scene.source_files, *other_inputs],
                     **names)
    timings["load"] = time.perf_counter() - t
    progress("load", 1, 1)
    stem = "scene" if scene.in_memory else Path(scene.path).stem

    t = time.perf_counter()
    charts = make_charts(scene, opts.layout)
    layout = pack_charts(scene, charts, opts.layout)
    timings["layout"] = time.perf_counter() - t
    progress("layout", 1, 1)

    own_gl = gl is None and opts.backend == "gl"
    if own_gl:
        from .gl.session import GLSession

        gl = GLSession(opts.gl_backend, opts.device)
    try:
        with staged(target) as stage:
            report = _bake_into(scene, charts, layout, stage, stem, opts, progress, timings,
                                page_baker, table, gl)
            report.update(extra_report or {})
            report["timings_s"]["total"] = time.perf_counter() - t_all
            (stage / "report.json").write_bytes(json_bytes(report))
    finally:
        if own_gl:
            gl.release()
    return report


def _bake_into(scene, charts, layout, stage, stem, opts, progress, timings, page_baker, table,
               gl) -> dict:
    if page_baker is not None:
        bake_page, renderer = page_baker, getattr(page_baker, "renderer", "external")
    else:
        bake_page, renderer = make_baker(scene, opts, gl)
    budget = Budget(max(0, int(opts.page_memory_mb)) << 20)
    minimising = opts.minimise.max_error > 0

    t = time.perf_counter()
    spill = _spill_policy(opts, external=page_baker is not None)
    full_store = _store(spill, budget, stage / ".float-full", scene, layout, bake_page)
    check = CheckAccumulator(scene, layout) if opts.check and not minimising else None
    # minimisation's candidate charts are kept first (they are read again by decide and
    # verify), whole pages with what is left of the budget
    charts_kept = None
    if minimising:
        from .minimise import ChartStore, candidates

        charts_kept = ChartStore(budget, layout, candidates(layout, charts), full_store.get)
    stats_acc, page_cover = _pass_full(scene, layout, bake_page, full_store, progress, check,
                                       opts.primaries, charts_kept)
    timings["bake"] = time.perf_counter() - t

    t = time.perf_counter()
    stats = _pass_histogram(layout, full_store, stats_acc, opts, table)
    colourer = Colourer(opts, stats, table, gl)
    timings["color"] = time.perf_counter() - t

    final, final_store, mini = layout, full_store, None
    if minimising:
        t = time.perf_counter()
        final, final_store, page_cover, mini = _minimise(
            scene, charts, layout, charts_kept, page_cover, stage, colourer, bake_page, opts,
            progress, budget, spill)
        # candidate charts whose full-density texels were kept in memory after pass 1, and
        # those read from their page again (beyond --page-memory: drawn again or from disk)
        mini.update(candidate_charts_kept=charts_kept.kept,
                    candidate_charts_reread=charts_kept.not_kept)
        charts_kept.close()
        final_store = final_store or full_store  # None: nothing re-baked
        if opts.check:
            check = _check_pages(scene, final, final_store)
        timings["minimise"] = time.perf_counter() - t
    if final_store is not full_store:
        full_store.close()  # the minimised pages replace the full-density ones

    t = time.perf_counter()
    files, hdr_files, t_pack, t_wait = _pass_write(final, final_store, colourer, stage, opts,
                                                   table, progress)
    # pack: the gutter fill's own seconds, on a thread beside the redraws and colours;
    # color: the rest of the pass's wall time (the waits for the fill excluded)
    timings["color"] += time.perf_counter() - t - t_wait
    timings["pack"] = t_pack

    t = time.perf_counter()
    exported = export(opts.formats, stage, stem, export_mesh(scene, final, tuple(files)),
                      gzip=opts.gzip, collision=opts.collision,
                      viewer_assets=opts.viewer_assets)
    timings["export"] = time.perf_counter() - t
    progress("export", 1, 1)
    # pages that did not fit --page-memory: written to disk, or drawn again
    # (redraws given the first draw's owner map, and those whose owners came out different)
    kept: dict = {"policy": spill}
    stores = {"full": full_store}
    if final_store is not full_store:
        stores["final"] = final_store
    for key, attr in (("spilled", "spilled"), ("redrawn", "redrawn"), ("hinted", "hinted"),
                      ("hint_bytes", "hint_peak")):
        kept[key] = {k: getattr(st, attr) for k, st in stores.items()}
    kept["misses"] = {k: getattr(st.redraw, "misses", 0) for k, st in stores.items()}
    report = _report(scene, final, renderer, opts, page_cover, files, hdr_files, kept,
                     colourer, mini, exported, timings, check)
    if table is not None:
        report["atlases"]["legend"] = LEGEND
    report["layout"].update(capped_charts=charts.capped, split_charts=charts.split,
                            split=charts.split_info or {},
                            texture_alignment=texture_alignment(scene, final))
    return report


# ---------------------------------------------------------------- the passes
def _pass_full(scene, layout, bake_page, store: PageStore, progress, check, primaries,
               charts_kept=None):
    """Pass 1: bake every page at full density into ``store`` (and minimisation's
    candidate charts into ``charts_kept``), accumulating the scene's statistics; returns
    (statistics accumulator, covered texels of each page)."""
    from .colour import StatsAccumulator

    stats_acc = StatsAccumulator(primaries)
    cover = _bake_pages(scene, layout, bake_page, store, progress, check, stats_acc,
                        charts_kept)
    return stats_acc, cover


def _pass_histogram(layout, store: PageStore, stats_acc, opts: BakeOptions, table):
    """Statistics, pass 2: the log histogram between the limits pass 1 found (only for
    the operator that uses it); returns the scene statistics."""
    histogram = table is None and opts.tonemap == "ward-histogram"
    if histogram:
        face_area = face_texel_area(layout)
        for p in range(layout.page_count):
            lum, owner = store.get(p)
            stats_acc.add_histogram_values(*page_values(lum, owner, face_area, opts.primaries))
    return stats_acc.result(histogram=histogram)


def _check_pages(scene, layout, store: PageStore) -> CheckAccumulator:
    """``--check`` of the final (minimised) pages."""
    check = CheckAccumulator(scene, layout)
    for p in range(layout.page_count):
        inp = page_inputs(scene, layout, p)
        lum, owner = store.get(p)
        check.add(p, tuple(int(v) for v in layout.page_sizes[p]), inp.faces, inp.first,
                  BakedPage(p, lum, owner >= 0, owner), inp.owners)
    return check


def _pass_write(layout, store: PageStore, colourer, stage: Path, opts: BakeOptions, table,
                progress):
    """Pass 2: gutter (in float), colour, 8-bit, write the pages; returns (PNG names, EXR
    names, seconds of the gutter fill on its thread, seconds this thread waited for it)."""
    from . import post

    files: list[str] = []
    hdr_files: list[str] = []
    if table is not None:
        from .falsecolor import write_legend

        write_legend(stage / LEGEND, table)
    npages = layout.page_count
    t_fill: list[float] = []
    t_wait = 0.0  # this thread's waits for the filler

    def fill(page: np.ndarray) -> np.ndarray:
        # filled in place (ring texels copy whole texels, push-pull fills RGB); charts
        # never mix: no chart map needed
        tp = time.perf_counter()
        covered = page[:, :, 3].view(np.int32) >= 0
        post.fill_gutter(page, covered, inplace=True, channels=3)
        t_fill.append(time.perf_counter() - tp)
        return covered

    def finish(job: tuple) -> None:
        # page p's gutter filled (waiting for the filler), then coloured and queued
        nonlocal t_wait
        p, page, filled = job
        tw = time.perf_counter()
        covered = filled.result()
        t_wait += time.perf_counter() - tw
        img = colourer(page, covered)  # RGB of the RGBA page (no 3-of-4 copy on GL)
        name = f"atlas_{p:03d}.png"
        writes.append(writer.submit(write_image, str(stage / name), img, opts.png))
        files.append(name)
        if opts.hdr:
            hname = f"atlas_{p:03d}.exr"
            rgba = page
            rgba[:, :, 3] = covered  # alpha = coverage (the owner bits are not needed)
            # lux with --fc-quantity illuminance: no whiteLuminance (cd/m2)
            lum = opts.fc_quantity != "illuminance"
            header = exr_luminance_header(CHROMATICITIES[opts.primaries],
                                          EXR_WHITE_LUMINANCE if lum else None)
            writes.append(writer.submit(write_image, str(stage / hname), rgba,
                                        attributes=header))
            hdr_files.append(hname)
        while len(writes) > 4:  # bounded: pages wait in memory for at most a few writes
            writes.pop(0).result()
        progress("color", p + 1, npages)

    # a pipeline: this thread draws page p + 1 (or reads it back) and colours page p
    # (GL), the fillers fill page p + 1's gutter meanwhile (and page p's, if it is not
    # done), the writers encode the pages (zlib, ISA-L and NumPy release the GIL); pages
    # in order, at most two float pages in flight besides the store's
    writes: list = []
    with ThreadPoolExecutor(max_workers=PAGE_THREADS, thread_name_prefix="gpubake-write"
                            ) as writer, \
            ThreadPoolExecutor(max_workers=PAGE_THREADS, thread_name_prefix="gpubake-fill"
                               ) as filler:
        pending = None
        for p in range(npages):
            page = store.get_rgba(p)  # (H, W, 4): L and the owner's bits
            store.drop(p)  # memory back as the pages are written; the array is ours now
            job = (p, page, filler.submit(fill, page))
            if pending is not None:
                finish(pending)
            pending = job
        if pending is not None:
            finish(pending)
        for w in writes:
            w.result()  # re-raises a failed write
    store.close()
    return files, hdr_files, sum(t_fill), t_wait


def _report(scene, layout, renderer, opts, page_cover, files, hdr_files, kept, colourer,
            mini, exported, timings, check) -> dict:
    npages = layout.page_count
    page_texels = [int(w * h) for w, h in layout.page_sizes]
    covered_total = sum(page_cover)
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
            # float pages that did not fit in --page-memory (--page-spill: disk or redraw)
            "page_spill": kept["policy"],
            "float_pages_spilled": kept["spilled"],
            "float_pages_redrawn": kept["redrawn"],
            "float_pages_redrawn_with_owner_map": kept["hinted"],
            "owner_map_misses": kept["misses"],
            "owner_maps_peak_bytes": kept["hint_bytes"],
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
        "options": opts.to_dict(),
    }
    if check is not None:
        report["check"] = check.result()
    return report


def _spill_policy(opts: BakeOptions, external: bool) -> str:
    """--page-spill auto: ``redraw`` with the GL backend (any renderer, llvmpipe too:
    nothing goes to disk, memory follows the pages in flight), ``disk`` for the NumPy
    reference backend and page bakers of unknown cost (Dask workers, a service's), whose
    draw is far dearer than writing and reading back a page."""
    if opts.page_spill != "auto":
        return opts.page_spill
    return "disk" if external or opts.backend != "gl" else "redraw"


def _store(spill: str, budget: Budget, folder: Path, scene, layout, bake_page) -> PageStore:
    if spill == "disk":
        return PageStore(budget, folder=folder)
    return PageStore(budget, redraw=_Redrawer(scene, layout, bake_page))


def _draw_page(scene, layout, bake_page, p: int, owner_hint=None):
    """Page ``p`` of ``layout`` drawn: (its PageInputs, the BakedPage with ring texels
    owned by the piece they fill, the baker's own owner map of the draw).

    owner_hint: the baker's owner map of an earlier draw of the page, for a baker that
    takes it (:func:`accepts_owner_hint`: it then skips resolving ownership)."""
    inp = page_inputs(scene, layout, p)
    size = tuple(int(v) for v in layout.page_sizes[p])
    if owner_hint is None:
        page = bake_page(p, size, inp.faces, inp.first)
    else:
        page = bake_page(p, size, inp.faces, inp.first, owner_hint=owner_hint)
    raw = page.owner
    if inp.ring_owner.size:
        page = BakedPage(page.index, page.luminance, page.covered, inp.owners(page.owner))
    return inp, page, raw


def accepts_owner_hint(bake_page) -> bool:
    """Whether the page baker takes ``owner_hint=`` (:class:`gpubake.stages.PageBaker`)."""
    return bool(getattr(bake_page, "accepts_owner_hint", False))


class _Redrawer:
    """``redraw(p[, owner_hint])``: page ``p`` of ``layout`` drawn again, as
    :func:`_bake_pages` drew it (--page-spill redraw: the page stores' source for pages
    beyond --page-memory), given the owner map of that first draw when it was kept. A
    draw whose owner map comes out different from the hint is made again without it
    (``misses``: 0 with a deterministic baker; the report shows it)."""

    def __init__(self, scene, layout, bake_page) -> None:
        self.scene, self.layout, self.bake_page = scene, layout, bake_page
        self.misses = 0

    def __call__(self, p: int, owner_hint=None) -> BakedPage:
        _, page, raw = _draw_page(self.scene, self.layout, self.bake_page, p, owner_hint)
        if owner_hint is not None and not np.array_equal(raw, owner_hint):
            self.misses += 1
            _, page, _ = _draw_page(self.scene, self.layout, self.bake_page, p)
        return page


def _bake_pages(scene, layout, bake_page, store: PageStore, progress, check=None,
                stats_acc=None, charts_kept=None) -> list[int]:
    """Bake every page of ``layout`` into ``store``; returns the covered-texel count of
    each page."""
    prepare = getattr(bake_page, "prepare", None)
    if prepare is not None:
        prepare(scene, layout)
    face_area = face_texel_area(layout) if stats_acc is not None else None
    hints = store.redraw is not None and accepts_owner_hint(bake_page)

    def finish(p: int, page: BakedPage, raw: np.ndarray) -> int:
        # statistics and storing of page p, on a worker thread while page p + 1 is drawn;
        # one worker, pages in order: the float sums are deterministic
        if stats_acc is not None:
            stats_acc.add_grouped(*page_groups(page.luminance, page.owner,
                                               stats_acc.primaries), face_area)
        if charts_kept is not None:
            charts_kept.put(p, page.luminance, page.owner)
        store.put(p, page, raw if hints else None)
        return int(page.covered.sum())

    cover = []
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="gpubake-page") as worker:
        pending = None
        for p in range(layout.page_count):
            inp, page, raw = _draw_page(scene, layout, bake_page, p)
            if check is not None:
                check.add(p, tuple(int(v) for v in layout.page_sizes[p]), inp.faces,
                          inp.first, page, inp.owners)
            if pending is not None:
                cover.append(pending.result())  # at most two pages in memory
            pending = worker.submit(finish, p, page, raw)
            progress("bake", p + 1, layout.page_count)
        if pending is not None:
            cover.append(pending.result())
    return cover


def _minimise(scene, charts, full, charts_kept, full_cover, stage, colourer, bake_page,
              opts, progress, budget, spill):
    """Choose chart densities from the full bake (its candidate charts' texels:
    ``charts_kept``), bake the minimised layout, verify it against the full bake and give
    charts that miss the bound their density back. Returns (final layout, its page
    store -- None when nothing is re-baked --, covered texels per page, the report's
    entry)."""
    from . import minimise

    chart_texels = charts_kept.texels  # the full bake's texels of a candidate chart
    display = colourer.display
    dec = minimise.decide(full, charts, chart_texels, display, opts.minimise,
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
        return full, None, full_cover, info
    scale, constant = dec.scale.copy(), dec.constant.copy()
    for attempt in range(3):
        final = pack_charts(scene, charts, opts.layout, scale, constant)
        final_store = _store(spill, budget, stage / f".float-final{attempt}", scene, final,
                             bake_page)
        cover = _bake_pages(scene, final, bake_page, final_store, progress)
        err = minimise.verify(full, final, charts, chart_texels, final_store.get, display)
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


def texture_alignment(scene: Scene, layout: Layout) -> dict:
    """Textured charts (baked ones, deduplicated copies not counted) on the texture's own
    texel grid ("aligned": the texture is copied) and the others ("resampled"), with
    their texels (chart boxes); constant blocks are neither."""
    n = layout.chart_rect.shape[0]
    tex = np.zeros(n, bool)
    tex[layout.face_chart] = np.array([m.textured for m in scene.materials],
                                      bool)[scene.material[layout.face_tri]]
    reps = layout.chart_rep == np.arange(n) if layout.chart_rep is not None else True
    al = layout.chart_aligned if layout.chart_aligned is not None else np.zeros(n, bool)
    if layout.chart_constant is not None:
        tex &= ~layout.chart_constant  # 4 x 4 constant blocks (black negative sides)
    texels = layout.chart_rect[:, 2].astype(np.int64) * layout.chart_rect[:, 3]
    out = {}
    for key, sel in (("aligned", tex & al & reps), ("resampled", tex & ~al & reps)):
        out[f"{key}_charts"] = int(sel.sum())
        out[f"{key}_texels"] = int(texels[sel].sum())
    return out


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


__all__ = ["BakeOptions", "Progress", "bake", "export_mesh", "make_baker", "scene_summary"]
