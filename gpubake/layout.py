"""Lightmap layout: faces, charts, texel density, packing into pages.

* Faces: every triangle shows its positive side. Two-sided materials also get
  a reversed face for the negative side, showing that side's own luminance
  ``color (kd E- + ktd E+)/pi + color SelfLum``: its own chart of texels where
  the sides differ, a 4 x 4 black block where the negative side is unlit, the
  positive side's texels where both sides are equal. One-sided materials show
  nothing from behind (the exports are ``solid TRUE``). Triangles with zero
  3-D area are invisible and dropped.
* Texture-aligned charts first: planar patches of a textured object whose
  TEXCOORD_0 is one affine map are laid out on the texture's own texel grid
  (:mod:`gpubake.align`), so the bake copies the texture instead of resampling it.
* Charts of the other faces: connected islands of TEXCOORD_1 per object when the
  primitive has it, otherwise xatlas charts computed per object in a worker process
  with a timeout, falling back to a box projection per face group when xatlas fails.
* Density (texels per metre) per chart: ``1 / texel_size`` for untextured
  charts; for textured ones at least the source texture's own density
  (``sqrt(texture pixels covered / 3-D area)``, max over the chart's
  triangles), so the texture is not blurred.
* Charts larger than a page are split into pieces that fit one, at the same
  density (:func:`split_charts`; faces go whole to a piece, the pieces' boxes may
  overlap, each on whole texels of the chart's grid); only a piece that is a
  single face larger than a page is capped, with a warning.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp
import os
from dataclasses import dataclass, fields

import numpy as np

from .align import aligned_groups
from .errors import LayoutError, PageLimitError
from .graph import components as _components
from .graph import scatter_reduce as _scatter
from .graph import weld as _weld
from .procs import die_with_parent, main_not_reimported
from .stages import FaceData, Layout, Scene, draw_groups
from .threads import ordered_map, thread_count


@dataclass(frozen=True)
class LayoutOptions:
    atlas_size: int = 2048
    texel_size: float = 0.02  # metres per texel for untextured surfaces
    # Gutter texels between charts and at page borders, and the alignment of chart
    # origins. Each mip level a viewer makes halves a gutter: padding 4 with origins on
    # multiples of 8 keeps bilinear lookups clean at full and half resolution and every
    # box-filtered mip block clean down to 1/8 resolution (gpubake.post.fill_gutter).
    padding: int = 4
    align: int = 8
    texture_density: bool = True  # textured charts get >= the texture's density
    # planar patches with an affine TEXCOORD_0 are laid out on the texture's own texel
    # grid (gpubake.align); patches smaller than align_min_texels texture pixels (the
    # faces of curved surfaces) keep the resampling layout: their gutter would cost more
    texture_align: bool = True
    align_min_texels: float = 1024.0
    xatlas_timeout_s: float = 60.0
    workers: int = 0  # 0 = os.cpu_count()
    # refuse a layout of more pages than this (0: no limit): a scene in millimetres asks
    # for 10^6 times the texels of the same scene in metres, and would otherwise unwrap
    # and split charts for hours before baking tens of thousands of pages
    max_pages: int = 1000


def _tri_area3(p: np.ndarray) -> np.ndarray:
    # np.cross and np.linalg.norm's own arithmetic, written out (same bits, ~3x faster)
    a = p[:, 1] - p[:, 0]
    b = p[:, 2] - p[:, 0]
    cx = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    cy = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    cz = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return 0.5 * np.sqrt(cx * cx + cy * cy + cz * cz)


def _tri_area2(uv: np.ndarray) -> np.ndarray:
    d1 = uv[:, 1] - uv[:, 0]
    d2 = uv[:, 2] - uv[:, 0]
    return 0.5 * np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])


def triangle_density(scene: Scene, opts: LayoutOptions, a3: np.ndarray | None = None
                     ) -> np.ndarray:
    """(T,) float64 texels per metre each triangle asks for (the density rule); a3: the
    triangles' areas when the caller has them (:func:`_tri_area3`)."""
    base = 1.0 / opts.texel_size
    dens = np.full(scene.triangle_count, base)
    if not opts.texture_density:
        return dens
    if a3 is None:
        a3 = _tri_area3(scene.positions)
    for mi, mat in enumerate(scene.materials):
        if mat.texture is None:
            continue
        sel = (scene.material == mi) & (a3 > 0)
        w, h = scene.textures[mat.texture].size
        apx = _tri_area2(scene.uv0[sel]) * (w * h)
        dens[sel] = np.maximum(base, np.sqrt(apx / a3[sel]))
    return dens


def _too_many_pages(opts: LayoutOptions, pages: str, detail: str) -> PageLimitError:
    return PageLimitError(
        f"the layout needs {pages} pages of {opts.atlas_size}x{opts.atlas_size} texels, more "
        f"than --max-pages {opts.max_pages}{detail}. Scene units are metres (glTF): a scene "
        "written in millimetres or centimetres must be scaled first; otherwise raise "
        "--texel-size, --atlas-size or --max-pages (0: no limit)", pages=pages,
        limit=opts.max_pages)


def texel_need(scene: Scene, opts: LayoutOptions, a3: np.ndarray, dens: np.ndarray
               ) -> np.ndarray:
    """(T,) float64: texels each triangle takes at least in the layout (one side), as
    :func:`check_texel_need` explains. a3: (T,) areas (m^2), dens: (T,) densities."""
    from .pack import max_content_size

    usable = max(1.0, float(max_content_size(opts.atlas_size, opts.padding, opts.align)) - 1)
    p = scene.positions
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        edge = np.sqrt(np.max([((p[:, i] - p[:, (i + 1) % 3]) ** 2).sum(axis=1)
                               for i in range(3)], axis=0))
        d = np.minimum(dens, usable / edge)  # the capped density's lower bound
        return a3 * d * d


def _shared_once(scene: Scene, need: np.ndarray) -> np.ndarray:
    """``need`` with every group of triangles of one material and the same illuminance
    values (both sides, corners in any order) but its least entry set to 0: identical
    charts -- the only ones the packer shares -- are made of such triangles, so what is
    left is still a lower bound of the packed texels."""
    e = np.concatenate([scene.e_pos.reshape(-1, 9), scene.e_neg.reshape(-1, 9)], axis=1)
    key = np.concatenate([scene.material[:, None].astype(np.float64),
                          np.sort(e.astype(np.float64), axis=1)], axis=1)
    _, inv = np.unique(key, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    with np.errstate(invalid="ignore"):
        order = np.lexsort((need, inv))  # by group, then by need: each group's least first
    first = np.ones(order.size, bool)
    first[1:] = inv[order][1:] != inv[order][:-1]
    out = np.zeros_like(need)
    out[order[first]] = need[order[first]]
    return out


def check_texel_need(scene: Scene, opts: LayoutOptions, a3: np.ndarray, dens: np.ndarray
                     ) -> None:
    """Refuse, before any unwrapping, a scene whose surfaces need more than
    ``opts.max_pages`` pages: a lower bound of the texels the layout will take, so a
    scene refused here could not have been laid out within the limit.

    Each triangle takes at least its area times its density squared (charts, gutters
    and second sides only add to it; charts the packer shares count once, as
    :func:`_shared_once` bounds them), except where a single face larger than a page has
    its density capped (:func:`split_charts`): its box's longest side is then scaled to
    the page's usable size ``m``, and since that side is at most the face's longest
    edge ``e`` times the density, the capped density is at least ``m / e``.
    a3: (T,) triangle areas (m^2), dens: (T,) their densities (texels per metre).
    Raises :class:`PageLimitError` naming the mesh that needs the most."""
    if opts.max_pages <= 0 or not a3.size:
        return
    page = float(opts.atlas_size) ** 2
    with np.errstate(over="ignore", invalid="ignore"):
        uncapped = float(np.sum(a3 * dens * dens))
    if uncapped <= opts.max_pages * page:  # the capped need is no larger: no edges needed
        return
    # NaN (areas or densities that overflowed: coordinates ~1e150 m and more) is no bound
    need = np.nan_to_num(texel_need(scene, opts, a3, dens), nan=np.inf, posinf=np.inf)
    with np.errstate(over="ignore"):
        total = float(need.sum())
    if total <= opts.max_pages * page:  # inf (coordinates ~1e19 m and more) fails
        return
    # identical charts are packed once (pack_charts' dedupe): they have the same material
    # and illuminance, so triangles alike in those count once, at the least need of theirs
    need = _shared_once(scene, need)
    with np.errstate(over="ignore"):
        total = float(need.sum())
    if total <= opts.max_pages * page:
        return
    per_mesh = [float(need[m.first_triangle:m.first_triangle + m.triangle_count].sum())
                for m in scene.meshes]
    detail = ""
    if per_mesh:
        info = scene.meshes[int(np.argmax(per_mesh))]
        sl = slice(info.first_triangle, info.first_triangle + info.triangle_count)
        detail = (f" (most: mesh {info.name!r}, {float(a3[sl].sum()):.4g} m^2 at up to "
                  f"{float(dens[sl].max()):.4g} texels per metre)")
    n = total / page
    shown = f"at least {n:,.0f}" if n < 1e9 else f"at least {n:.3g}" if n < np.inf else "more"
    raise _too_many_pages(opts, shown, detail)


def _xatlas_job(args: tuple[np.ndarray, float]) -> tuple[np.ndarray, np.ndarray]:
    """Worker: xatlas charts for one object. Returns (uv (t,3,2) texels, chart (t,))."""
    import xatlas

    pos, density = args
    t = pos.shape[0]
    verts, inv = _weld(pos.reshape(-1, 3))
    idx = inv.reshape(t, 3).astype(np.uint32)
    atlas = xatlas.Atlas()
    atlas.add_mesh(verts.astype(np.float32), idx)
    po = xatlas.PackOptions()
    po.texels_per_unit = float(density)
    po.padding = 0
    po.bilinear = False
    po.blockAlign = False
    co = xatlas.ChartOptions()
    atlas.generate(co, po)
    vmap, oidx, ouv = atlas[0]
    _, chart_of_vertex = atlas.get_mesh_vertex_assignment(0)
    if oidx.shape[0] != t:
        raise RuntimeError(f"xatlas returned {oidx.shape[0]} faces for {t}")
    uv = ouv[oidx] * np.array([atlas.width, atlas.height], np.float64)
    chart = chart_of_vertex[oidx[:, 0]].astype(np.int64)
    if (chart_of_vertex[oidx] != chart[:, None]).any() or (chart < 0).any() or (
            chart == 0xFFFFFFFF).any():
        raise RuntimeError("xatlas left faces without a chart")
    # xatlas places charts in one atlas; the charts are re-packed by gpubake
    return uv, chart


def box_unwrap(pos: np.ndarray, density: float) -> tuple[np.ndarray, np.ndarray]:
    """Fallback unwrap: faces grouped by dominant normal axis and connectivity,
    each group projected onto its axis plane. Returns (uv (t,3,2) texels, chart (t,))."""
    t = pos.shape[0]
    n = np.cross(pos[:, 1] - pos[:, 0], pos[:, 2] - pos[:, 0])
    ax = np.argmax(np.abs(n), axis=1)
    sign = np.sign(n[np.arange(t), ax]) >= 0
    cls = ax * 2 + sign
    verts, inv = _weld(pos.reshape(-1, 3))
    vid = inv.reshape(t, 3)
    # separate classes: offset vertex ids per class so groups never merge across classes
    lab = _components(vid + cls[:, None] * verts.shape[0], verts.shape[0] * 6)
    uv = np.zeros((t, 3, 2))
    for a in range(3):
        sel = ax == a
        other = [i for i in range(3) if i != a]
        uv[sel] = pos[sel][:, :, other]
    # mirror negative-facing groups so every face keeps a positive orientation
    flipu = ~sign
    uv[flipu, :, 0] *= -1
    return uv * density, lab


def _run_xatlas(jobs: list[tuple[np.ndarray, float]], opts: LayoutOptions,
                warnings: list[str], names: list[str]) -> list[tuple[np.ndarray, np.ndarray]]:
    """Run xatlas on each job in worker processes; a crash or time-out falls back."""
    workers = opts.workers or min(len(jobs), os.cpu_count() or 1)
    # spawn, not fork: the parent has threads (OpenImageIO's pool, a previous pool's
    # feeder after a crash), and a forked child can inherit one of their locks held
    ctx = mp.get_context("spawn")
    with main_not_reimported():  # the caller's script is not run again in them
        return _run_pools(jobs, opts, warnings, names, ctx, workers)


def _run_pools(jobs, opts, warnings, names, ctx, workers, fn=None):
    """Jobs on a pool of ``workers``; a job that crashes its helper, or a pool in which
    no job finishes for ``xatlas_timeout_s`` (xatlas can hang in its own threads), is
    retried alone in a fresh helper, then falls back to box projection. fn: the job
    function (default :func:`_xatlas_job`; tests pass others)."""
    fn = _xatlas_job if fn is None else fn
    results: list[tuple[np.ndarray, np.ndarray] | None] = [None] * len(jobs)
    pending = [i for i in range(len(jobs)) if jobs[i][0].shape[0] > 0]
    attempt_single = False
    while pending:
        # helpers die with this process, even when it is SIGKILLed mid-unwrap
        pool = cf.ProcessPoolExecutor(max_workers=1 if attempt_single else workers,
                                      mp_context=ctx, initializer=die_with_parent,
                                      initargs=(os.getpid(),))
        batch = pending[:1] if attempt_single else pending
        futs = {pool.submit(fn, jobs[i]): i for i in batch}
        broken = False
        try:
            left = set(futs)
            while left:
                # each finished job gives the running ones another full time-out: a
                # hung job is noticed after xatlas_timeout_s, not after its turn in
                # the queue times the time-out
                done, left = cf.wait(left, timeout=opts.xatlas_timeout_s,
                                     return_when=cf.FIRST_COMPLETED)
                if not done:
                    broken = True
                    break
                for fut in done:
                    i = futs[fut]
                    try:
                        results[i] = fut.result()
                    except cf.process.BrokenProcessPool:
                        broken = True
                    except Exception as exc:  # noqa: BLE001
                        warnings.append(f"xatlas failed on {names[i]} ({exc}); box "
                                        "projection used")
                        results[i] = box_unwrap(*jobs[i])
        finally:
            if broken:
                for p in list(getattr(pool, "_processes", {}).values()):
                    p.kill()
            pool.shutdown(wait=not broken, cancel_futures=True)
        done = {i for i in batch if results[i] is not None}
        if attempt_single:
            i = batch[0]
            if i not in done:
                warnings.append(f"xatlas crashed or timed out on {names[i]}; box projection used")
                results[i] = box_unwrap(*jobs[i])
            pending = [j for j in pending if j != i]
        else:
            pending = [j for j in pending if results[j] is None]
            attempt_single = bool(pending)
    return [r if r is not None else (np.zeros((0, 3, 2)), np.zeros(0, np.int64)) for r in results]


def _uv1_charts(uv1: np.ndarray, area3: np.ndarray, density: float
                ) -> tuple[np.ndarray, np.ndarray]:
    """Charts = connected islands of TEXCOORD_1; scaled so the chart has ``density``
    (area3: the faces' 3-D areas)."""
    t = uv1.shape[0]
    _, inv = _weld(uv1.reshape(-1, 2))
    lab = _components(inv.reshape(t, 3), inv.max() + 1)
    a3 = np.bincount(lab, area3)
    a2 = np.bincount(lab, _tri_area2(uv1))
    scale = density * np.sqrt(np.divide(a3, a2, out=np.zeros_like(a3), where=a2 > 0))
    return uv1 * scale[lab][:, None, None], lab


def _boxes(uv: np.ndarray, chart: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(n, 2) min and max corner of each chart's texel box."""
    cmin = np.full((n, 2), np.inf)
    cmax = np.full((n, 2), -np.inf)
    # each face's own box first (corner by corner: numpy reduces a 3-long middle axis
    # slowly), then the faces' boxes reduced per chart (a third of the values to scatter)
    lo, hi = uv[:, 0], uv[:, 0]
    for k in range(1, uv.shape[1]):
        lo, hi = np.minimum(lo, uv[:, k]), np.maximum(hi, uv[:, k])
    _scatter(np.minimum, cmin, chart, lo)
    _scatter(np.maximum, cmax, chart, hi)
    return cmin, cmax


def _split_pieces(uv: np.ndarray, limit: int) -> list[np.ndarray]:
    """Faces of one chart (uv (f, 3, 2) full-density texels) grouped into pieces whose
    boxes fit ``limit - 4`` texels, each box starting on a whole texel of the chart's
    grid (so pieces keep the chart's texel centres, and the texels along a cut are
    evaluated at the same points in both pieces).

    Faces go whole to a piece: a box too large gives the faces that lie within a page's
    width of its start along its longer side to a first piece (pieces that fill pages
    pack well), recursively; where that leaves no face or every face, the box is cut
    into equal slabs on whole texels by the faces' centroids, and a box whose centroids
    all fall in one slab is halved by centroid rank. A single face larger
    than a page stays alone in its piece (the caller caps it)."""
    gmin = uv.reshape(-1, 2).min(axis=0)
    cent = uv.mean(axis=1)
    # one texel of slack (a mirrored negative side floors the other way) and the texel a
    # piece's box grows by on each side (make_charts)
    fit = limit - 4
    out: list[np.ndarray] = []
    stack = [np.arange(uv.shape[0])]
    while stack:
        idx = stack.pop()
        pts = uv[idx].reshape(-1, 2)
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        ext = hi - (gmin + np.floor(lo - gmin))
        if ext.max() <= fit or idx.size == 1:
            out.append(idx)
            continue
        ax = int(np.argmax(ext))
        # a page-wide slab first: the faces that fit within ``fit`` texels of the box's
        # start (pieces that fill pages leave the pages' rest to other charts)
        start = gmin[ax] + np.floor(lo[ax] - gmin[ax])
        first = uv[idx, :, ax].max(axis=1) <= start + fit
        if first.any() and not first.all():
            stack.extend([idx[~first], idx[first]])
            continue
        k = max(2, int(np.ceil(ext[ax] / (fit - 1))))
        cuts = gmin[ax] + np.floor(lo[ax] - gmin[ax] + (hi[ax] - lo[ax]) * np.arange(1, k) / k)
        slab = np.searchsorted(cuts, cent[idx, ax], side="right")
        parts = [idx[slab == j] for j in range(k)]
        parts = [q for q in parts if q.size]
        if len(parts) < 2:
            order = idx[np.argsort(cent[idx, ax], kind="stable")]
            parts = [order[:order.size // 2], order[order.size // 2:]]
        stack.extend(parts[::-1])
    return sorted(out, key=lambda q: int(q[0]))


def split_charts(uv: np.ndarray, chart: np.ndarray, n: int, limit: int,
                 aligned: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, int]:
    """Split the charts whose box exceeds ``limit - 1`` texels into pieces that fit a
    page at the same density (:func:`_split_pieces`). Returns (new chart label of each
    face, (C',) parent chart of each chart, number of charts split). The first piece
    keeps its chart's index, the other pieces are appended. aligned: (n,) bool, charts
    whose box starts on a whole texel (``floor`` of its corner, make_charts)."""
    cmin, cmax = _boxes(uv, chart, n)
    if aligned is not None:
        cmin = np.where(aligned[:, None], np.floor(cmin), cmin)
    over = np.nonzero((cmax - cmin).max(axis=1) > limit - 1)[0]
    parent = list(range(n))
    if not over.size:
        return chart, np.asarray(parent, np.int64), 0
    order = np.argsort(chart, kind="stable")
    bounds = np.searchsorted(chart[order], np.arange(n + 1))
    chart = chart.copy()
    nsplit = 0
    for c in over:
        faces = order[bounds[c]:bounds[c + 1]]
        pieces = _split_pieces(uv[faces], limit)
        if len(pieces) < 2:
            continue
        nsplit += 1
        for q in pieces[1:]:
            chart[faces[q]] = len(parent)
            parent.append(int(c))
    return chart, np.asarray(parent, np.int64), nsplit


def _clip_box(pts: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A triangle (3, 2) clipped to the box [lo, hi] (Sutherland-Hodgman): the polygon's
    points (n, 2) and their barycentrics in the triangle (n, 3); n < 3 when nothing of
    positive area is left."""
    poly = [(pts[k], np.eye(3)[k]) for k in range(3)]
    for ax, bound, keep_lo in ((0, lo[0], True), (0, hi[0], False), (1, lo[1], True),
                               (1, hi[1], False)):
        out = []
        for k in range(len(poly)):
            (p, b), (q, c) = poly[k], poly[(k + 1) % len(poly)]
            pin = p[ax] >= bound if keep_lo else p[ax] <= bound
            qin = q[ax] >= bound if keep_lo else q[ax] <= bound
            if pin:
                out.append((p, b))
            if pin != qin:
                t = (bound - p[ax]) / (q[ax] - p[ax])
                x = p + t * (q - p)
                x[ax] = bound
                out.append((x, b + t * (c - b)))
        poly = out
        if len(poly) < 3:
            return np.zeros((0, 2)), np.zeros((0, 3))
    return np.array([p for p, _ in poly]), np.array([b for _, b in poly])


def _ring_faces(uv: np.ndarray, chart: np.ndarray, parent: np.ndarray, org: np.ndarray,
                ext: np.ndarray, want: np.ndarray):
    """The ring of each split piece ``c`` with ``want[c]``: the faces of its sibling pieces
    (same parent chart) that overlap its box, clipped to the box and fanned into
    triangles. They are baked with the piece (after its own faces, so its faces win
    ties) and not exported: the texels along a cut then hold the chart's values at
    their centres, as if the chart had not been split. Every attribute is linear over
    a face, so a clipped triangle with interpolated corners is exact.

    Returns (face (R,) int64 index into the face arrays, chart (R,) int64, bary (R, 3, 3)
    float64 barycentrics of each corner in its face, local (R, 3, 2) float64 texel
    coordinates in the chart's box)."""
    rf, rc, rb, rl = [], [], [], []
    if want.any():
        fmin, fmax = uv.min(axis=1), uv.max(axis=1)
        owner = parent[chart]
        order = np.argsort(owner, kind="stable")
        key = owner[order]
        for c in np.nonzero(want)[0]:
            a, b = np.searchsorted(key, [parent[c], parent[c] + 1])
            fc = order[a:b]
            lo, hi = org[c], org[c] + ext[c]
            near = fc[(chart[fc] != c) & (fmax[fc] > lo).all(axis=1) & (fmin[fc] < hi).all(
                axis=1)]
            for f in near:
                pts, bary = _clip_box(uv[f], lo, hi)
                for k in range(1, pts.shape[0] - 1):
                    tri = pts[[0, k, k + 1]]
                    d1, d2 = tri[1] - tri[0], tri[2] - tri[0]
                    if d1[0] * d2[1] - d1[1] * d2[0] == 0:
                        continue
                    rf.append(f)
                    rc.append(c)
                    rb.append(bary[[0, k, k + 1]])
                    rl.append(tri - lo)
    if not rf:
        return (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3, 3)),
                np.zeros((0, 3, 2)))
    return (np.array(rf, np.int64), np.array(rc, np.int64), np.array(rb), np.array(rl))


@dataclass(frozen=True)
class Charts:
    """Faces grouped into charts at their full density, before packing.

    tri, side: (F,) source triangle and side of each face; chart: (F,) int64;
    local: (F, 3, 2) float64 texel coordinates of each face inside its chart's
    box (origin at the box corner, full density); ext: (C, 2) float64 box size;
    density: (C,) texels per metre (charts larger than a page are split into pieces,
    only a single face larger than a page is capped);
    textured: (C,) bool; aligned: (C,) bool, laid out on the texture's texel grid
    (:mod:`gpubake.align`; chart texel centres are source texel centres);
    constant: (C,) bool, charts known to be constant (the
    black negative side of a surface lit on one side only); share: (C,) int, the
    chart whose texels this one shows (a negative side equal to its positive
    side), -1 for none.
    """

    tri: np.ndarray
    side: np.ndarray
    chart: np.ndarray
    local: np.ndarray
    ext: np.ndarray
    density: np.ndarray
    textured: np.ndarray
    warnings: tuple[str, ...] = ()
    constant: np.ndarray | None = None
    share: np.ndarray | None = None
    aligned: np.ndarray | None = None  # (C,) bool: on the texture's texel grid (align)
    capped: int = 0  # charts whose density was capped (a single face larger than a page)
    split: int = 0  # charts larger than a page split into pieces
    # split charts and their pieces (both sides), the pieces' texels (boxes) and what
    # the same charts would have taken capped to a page
    split_info: dict | None = None
    # the ring of each split piece (_ring_faces): (R,) face index (into tri/side) and
    # chart; (R, 3, 3) barycentrics of each corner in its face; (R, 3, 2) chart-local
    ring_face: np.ndarray | None = None
    ring_chart: np.ndarray | None = None
    ring_bary: np.ndarray | None = None
    ring_local: np.ndarray | None = None

    @property
    def count(self) -> int:
        return int(self.ext.shape[0])


def make_charts(scene: Scene, opts: LayoutOptions) -> Charts:
    """Faces and charts (xatlas per object, or TEXCOORD_1 islands) at full density."""
    warnings: list[str] = []
    with np.errstate(over="ignore", invalid="ignore"):  # absurd sizes: refused just below
        a3 = _tri_area3(scene.positions)
        dens_t = triangle_density(scene, opts, a3)
    check_texel_need(scene, opts, a3, dens_t)
    from .pack import max_content_size

    limit = max_content_size(opts.atlas_size, opts.padding, opts.align)
    if limit < 4:
        raise LayoutError(f"--atlas-size {opts.atlas_size} leaves no room for --padding "
                          f"{opts.padding}")

    tri_l, uv_l, chart_l, dens_l, al_l = [], [], [], [], []
    nchart = 0
    jobs, job_obj = [], []
    align = opts.texture_align and opts.texture_density
    def mesh_charts(oi: int):
        # one object's charts: [(faces, uv, chart labels from 0, densities, aligned)] in
        # chart order, and its xatlas job (None: it has TEXCOORD_1 or nothing is left)
        info = scene.meshes[oi]
        sl = slice(info.first_triangle, info.first_triangle + info.triangle_count)
        keep = np.nonzero(a3[sl] > 0)[0] + info.first_triangle
        parts: list[tuple] = []
        if keep.size == 0:
            return parts, None
        mat = scene.materials[info.material]
        if align and mat.texture is not None and info.has_uv0:
            # planar patches with an affine TEXCOORD_0: the texture's own texel grid
            tex = scene.textures[mat.texture]
            _, vinv = _weld(scene.positions[keep].reshape(-1, 3))
            island = None
            if info.has_uv1:  # the scene's own charts: a patch stays inside one
                _, uinv = _weld(scene.uv1[keep].reshape(-1, 2))
                island = _components(uinv.reshape(-1, 3), uinv.max() + 1)
            lab, px, dens = aligned_groups(
                scene.positions[keep], scene.uv0[keep], vinv.reshape(-1, 3), tex.size,
                (tex.wrap_s, tex.wrap_t), 1.0 / opts.texel_size, opts.align_min_texels,
                part=island)
            got = lab >= 0
            if got.any():
                parts.append((keep[got], px[got], lab[got], dens, True))
                keep = keep[~got]
                if keep.size == 0:
                    return parts, None
        density = float(dens_t[keep].max())
        if not info.has_uv1:
            # centre the object: float32 in xatlas must not lose world offsets of 1e6 m
            p = scene.positions[keep]
            return parts, ((p - p.reshape(-1, 3).mean(axis=0), density), (oi, keep, density))
        uv, lab = _uv1_charts(scene.uv1[keep], a3[keep], density)
        parts.append((keep, uv, lab, np.full(lab.max() + 1, density), False))
        return parts, None

    # objects on a few threads (NumPy releases the GIL), their charts numbered in order
    for parts, job in ordered_map(mesh_charts, range(len(scene.meshes)),
                                  thread_count(opts.workers)):
        for faces, uv, lab, dens, is_aligned in parts:
            tri_l.append(faces)
            uv_l.append(uv)
            chart_l.append(lab + nchart)
            dens_l.append(dens)
            al_l.append(np.full(dens.size, is_aligned))
            nchart += dens.size
        if job is not None:
            jobs.append(job[0])
            job_obj.append(job[1])
    if jobs:
        res = _run_xatlas(jobs, opts, warnings, [scene.meshes[o].name for o, _, _ in job_obj])
        for (_oi, keep, density), (uv, lab) in zip(job_obj, res):
            _, lab = np.unique(lab, return_inverse=True)
            lab = lab.reshape(-1)
            tri_l.append(keep)
            uv_l.append(uv)
            chart_l.append(lab + nchart)
            dens_l.append(np.full(lab.max() + 1, density))
            al_l.append(np.zeros(lab.max() + 1, bool))
            nchart += lab.max() + 1
    if not tri_l:
        raise LayoutError(f"{scene.path}: no triangle has a non-zero area")
    tri = np.concatenate(tri_l)
    uv = np.concatenate(uv_l)
    chart = np.concatenate(chart_l)
    chart_density = np.concatenate(dens_l)
    aligned = np.concatenate(al_l)
    side = np.zeros(tri.shape[0], np.int8)

    # charts larger than a page: split into pieces at the same density
    nfront = nchart
    chart, parent, nsplit = split_charts(uv, chart, nchart, limit, aligned)
    nchart = parent.size
    chart_density = chart_density[parent]
    aligned = aligned[parent]

    # negative sides of two-sided surfaces: a reversed copy of each face, its own chart
    # of texels where the two sides differ, the front's texels where they are equal
    mats = scene.materials
    two = np.array([mats[m.material].double_sided for m in scene.meshes], bool)
    back = two[scene.mesh[tri]]
    forced_constant = np.zeros(nchart, bool)
    share = np.full(nchart, -1, np.int64)
    if back.any():
        bt = tri[back]
        mat = scene.material[bt]
        kd = np.array([m.kd for m in mats])[mat]
        ktd = np.array([m.ktd for m in mats])[mat]
        emit = np.array([m.emissive for m in mats], bool)[mat]
        ep, en = scene.e_pos[bt], scene.e_neg[bt]
        # L_front = c (kd E+ + ktd E-), L_back = c (kd E- + ktd E+): equal iff
        # (kd - ktd)(E+ - E-) = 0; the back is black iff E- = 0, ktd E+ = 0, no SelfLum
        same_f = ((kd - ktd)[:, None, None] * (ep - en) == 0).all(axis=(1, 2))
        zero_f = (en == 0).all(axis=(1, 2)) & ((ktd[:, None, None] * ep) == 0).all(
            axis=(1, 2)) & ~emit
        bc, binv = np.unique(chart[back], return_inverse=True)
        binv = binv.reshape(-1)
        same_c = np.ones(bc.size, bool)
        zero_c = np.ones(bc.size, bool)
        _scatter(np.logical_and, same_c, binv, same_f)
        _scatter(np.logical_and, zero_c, binv, zero_f)
        # a split chart's negative side shares its positive side's texels in every piece
        # or in none: its pieces' coordinates (mirrored or not) and rings stay in one frame
        pc, pinv = np.unique(parent[bc], return_inverse=True)
        same_p = np.ones(pc.size, bool)
        np.logical_and.at(same_p, pinv.reshape(-1), same_c)
        same_c = same_p[pinv.reshape(-1)]
        tri = np.concatenate([tri, bt])
        # reversed corners; mirrored u keeps a new chart's orientation, a shared chart
        # keeps the front's own coordinates
        buv = uv[back][:, [0, 2, 1]].copy()
        buv[~same_c[binv], :, 0] *= -1
        uv = np.concatenate([uv, buv])
        chart = np.concatenate([chart, nchart + binv])
        chart_density = np.concatenate([chart_density, chart_density[bc]])
        aligned = np.concatenate([aligned, aligned[bc]])
        side = np.concatenate([side, np.ones(int(back.sum()), np.int8)])
        forced_constant = np.concatenate([forced_constant, zero_c & ~same_c])
        share = np.concatenate([share, np.where(same_c, bc, -1)])
        parent = np.concatenate([parent, nfront + parent[bc]])
        nchart += bc.size

    # chart boxes, the pieces of a split chart on whole texels of its grid (an unsplit
    # chart's box starts at its own corner); cap single faces that exceed a page
    cmin, cmax = _boxes(uv, chart, nchart)
    split_info = {"charts": 0, "pieces": 0, "texels": 0, "texels_if_capped": 0}
    if nsplit:  # both sides: a negative side is split with its positive side
        pieces = np.bincount(parent, minlength=2 * nfront)
        warnings.append(f"{int((pieces > 1).sum())} chart(s) larger than a page split into "
                        f"{int(pieces[pieces > 1].sum())} pieces at full density")
        # what splitting costs against capping: the pieces' boxes vs the whole chart's
        # box at the capped density
        big_p = np.nonzero(pieces > 1)[0]
        pmin = np.full((pieces.size, 2), np.inf)
        pmax = np.full((pieces.size, 2), -np.inf)
        np.minimum.at(pmin, parent, cmin)
        np.maximum.at(pmax, parent, cmax)
        pext = (pmax - pmin)[big_p]
        capped_ext = pext * np.minimum(1.0, (limit - 1) / pext.max(axis=1))[:, None]
        split_info = {"charts": int(big_p.size), "pieces": int(pieces[big_p].sum()),
                      "texels": 0, "texels_if_capped": int(np.ceil(capped_ext).prod(1).sum())}
    gmin = np.full((2 * nfront, 2), np.inf)
    np.minimum.at(gmin, parent, cmin)
    org = gmin[parent] + np.floor(cmin - gmin[parent])
    # texture-aligned charts: origins on whole texture pixels (texel centres on the
    # source's; a mirrored negative side's too)
    org[aligned] = np.floor(cmin[aligned])
    # a split chart's pieces: one texel more on every side, filled by the neighbouring
    # pieces' faces (the ring, below), so that a viewer's bilinear lookups anywhere on
    # a piece's faces read texels that hold the chart's own values
    piece = np.bincount(parent)[parent] > 1
    org[piece] -= 1
    ext = cmax - org
    ext[piece] += 1
    big = ext.max(axis=1)
    over = big > limit - 1
    scale = np.ones(nchart)
    aligned &= ~over & ~forced_constant
    if over.any():
        scale[over] = (limit - 1) / big[over]
        first_face = np.full(nchart, -1)
        first_face[chart[::-1]] = np.arange(chart.size)[::-1]
        for c in np.nonzero(over)[0][:20]:
            warnings.append(
                f"chart {c} of {scene.meshes[scene.mesh[tri[first_face[c]]]].name!r} needs "
                f"{big[c]:.1f} texels > page {limit - 1}: density capped from "
                f"{chart_density[c]:.1f} to {chart_density[c] * scale[c]:.1f} texels/m")
        if over.sum() > 20:
            warnings.append(f"... and {int(over.sum()) - 20} more charts capped")
        chart_density = chart_density * scale
    local = (uv - org[chart][:, None, :]) * scale[chart][:, None, None]
    ring = _ring_faces(uv, chart, parent, org, ext, piece & ~over & ~forced_constant)
    if split_info["charts"]:
        split_info["texels"] = int(np.ceil(ext[piece] * scale[piece, None]).prod(axis=1).sum())
    tex_mat = np.array([m.textured for m in scene.materials], bool)
    textured = np.zeros(nchart, bool)
    textured[chart] = tex_mat[scene.material[tri]]
    return Charts(tri=tri, side=side, chart=chart, local=local, ext=ext * scale[:, None],
                  density=chart_density, textured=textured, warnings=tuple(warnings),
                  constant=forced_constant, share=share, aligned=aligned,
                  capped=int(over.sum()), split=nsplit, split_info=split_info,
                  ring_face=ring[0], ring_chart=ring[1],
                  ring_bary=ring[2], ring_local=ring[3])


def _chart_keys(scene: Scene, charts: Charts, cw: np.ndarray, ch: np.ndarray,
                local: np.ndarray) -> np.ndarray:
    """(C,) int: charts with byte-identical bake inputs (same box, same face positions
    in it, same illuminance, texture coordinates and material) share a key."""
    import hashlib

    out = np.arange(charts.count, dtype=np.int64)
    # cheap signature first (face count, box, summed illuminance): only charts that
    # share it with another chart are hashed in full (the sums are only compared, so
    # any formula that is the same for the same faces does)
    nf = np.bincount(charts.chart, minlength=charts.count)
    t = scene.triangle_count
    esum_t = scene.e_pos.reshape(t, 9).sum(axis=1) + scene.e_neg.reshape(t, 9).sum(axis=1)
    esum = np.bincount(charts.chart, np.take(esum_t, charts.tri), minlength=charts.count)
    sig = np.stack([nf, cw, ch, esum.view(np.int64)], axis=1)
    _, sig_id, sig_n = np.unique(sig, axis=0, return_inverse=True, return_counts=True)
    cand = sig_n[sig_id.reshape(-1)] > 1
    if not cand.any():
        return out
    # the candidates' faces, grouped by chart (stable: in face order within a chart)
    sel = np.flatnonzero(cand[charts.chart])
    sel = sel[np.argsort(charts.chart[sel], kind="stable")]
    chart_s = charts.chart[sel]
    bounds = np.searchsorted(chart_s, np.arange(charts.count + 1))
    cand_c = np.nonzero(cand)[0]
    # the candidates in a few pieces of whole charts, hashed on threads (NumPy's
    # gathers and hashlib release the GIL), the keys then given in chart order
    pieces = np.array_split(cand_c, min(cand_c.size, 4 * thread_count()))

    def digests(cs: np.ndarray) -> list[bytes]:
        lo, hi = int(bounds[cs[0]]), int(bounds[cs[-1] + 1])
        faces = sel[lo:hi]
        tri = charts.tri[faces]
        # the bake's own inputs (TEXCOORD_0 shifted by the periods its wrap modes allow:
        # an odd shift under MIRRORED_REPEAT, or any under CLAMP_TO_EDGE, changes the
        # lookup)
        front, backe, uv0, _ = _corner_inputs(scene, tri, charts.side[faces])
        rec = np.concatenate([local[faces].reshape(-1, 6).astype(np.float32).view(np.uint32),
                              front.reshape(-1, 9).view(np.uint32),
                              backe.reshape(-1, 9).view(np.uint32),
                              uv0.reshape(-1, 6).astype(np.float32).view(np.uint32),
                              scene.material[tri][:, None].astype(np.uint32)], axis=1)
        got = []
        for c in cs:
            h = hashlib.blake2b(rec[bounds[c] - lo:bounds[c + 1] - lo].tobytes(),
                                digest_size=16)
            h.update(np.array([cw[c], ch[c]], np.int64).tobytes())
            got.append(h.digest())
        return got

    keys: dict[bytes, int] = {}
    for cs, ds in zip(pieces, ordered_map(digests, pieces)):
        for c, d in zip(cs, ds):
            out[c] = keys.setdefault(d, int(c))
    return out


def pack_charts(scene: Scene, charts: Charts, opts: LayoutOptions,
                scale: np.ndarray | None = None, constant: np.ndarray | None = None,
                dedupe: bool = True) -> Layout:
    """Pack charts into pages of ``opts.atlas_size``.

    scale: (C,) density factor per chart (<= 1; minimisation lowers smooth charts);
    constant: (C,) bool, charts whose output is constant: baked into a 4 x 4 block
    (the faces fill its inner 2 x 2 texels, so a viewer's bilinear lookups and mip
    levels only ever see that chart's colour). dedupe: charts with identical bake
    inputs are packed and baked once and share their texels.
    """
    n = charts.count
    scale = np.ones(n) if scale is None else np.asarray(scale, np.float64)
    constant = np.zeros(n, bool) if constant is None else np.asarray(constant, bool)
    if charts.constant is not None:
        constant = constant | charts.constant
    ext = charts.ext * scale[:, None]
    local = charts.local * scale[charts.chart][:, None, None]
    cw = np.maximum(1, np.ceil(ext[:, 0])).astype(np.int64)
    ch = np.maximum(1, np.ceil(ext[:, 1])).astype(np.int64)
    if constant.any():
        fc = constant[charts.chart]
        big = np.maximum(charts.ext.max(axis=1), 1e-30)
        local[fc] = 1.0 + charts.local[fc] * (2.0 / big[charts.chart[fc]])[:, None, None]
        cw[constant] = 4
        ch[constant] = 4
    aligned = np.zeros(n, bool) if charts.aligned is None else charts.aligned.copy()
    aligned &= ~constant & (scale == 1.0)
    rep = _chart_keys(scene, charts, cw, ch, local) if dedupe else np.arange(n)
    if charts.ring_chart is not None and charts.ring_chart.size:
        # a split piece's border texels hold its neighbours' values (its ring): it is
        # never the copy of another chart, nor another chart's original
        ringed = np.zeros(n, bool)
        ringed[charts.ring_chart] = True
        keep = ringed | ringed[rep]
        rep[keep] = np.arange(n)[keep]
    if charts.share is not None:
        shared = charts.share >= 0
        rep[shared] = rep[charts.share[shared]]
        cw[shared], ch[shared] = cw[charts.share[shared]], ch[charts.share[shared]]
    is_rep = rep == np.arange(n)
    from .pack import pack_rects

    reps = np.nonzero(is_rep)[0]
    packing = pack_rects(cw[reps], ch[reps], opts.atlas_size, opts.padding, opts.align)
    if 0 < opts.max_pages < len(packing.page_sizes):
        raise _too_many_pages(opts, f"{len(packing.page_sizes):,}", "")
    slot = np.zeros(n, np.int64)
    slot[reps] = np.arange(reps.size)
    s = slot[rep]
    cx, cy, cpage = packing.x[s], packing.y[s], packing.page[s].astype(np.int32)
    chart = charts.chart
    xy = local + np.stack([cx, cy], axis=1)[chart][:, None, :]
    face_page = cpage[chart]
    baked = is_rep[chart]
    side, tri = charts.side, charts.tri
    density = charts.density * scale
    if constant.any():
        density[constant] = charts.density[constant] * 2.0 / np.maximum(
            charts.ext[constant].max(axis=1), 1e-30)
    # draw order: by (page, baked first, draw group (variant + texture), material,
    # triangle, side); duplicates of a deduplicated chart follow and are not drawn
    mat = scene.material[tri]
    groups = draw_groups(scene.materials)
    order = np.lexsort((side, tri, mat, groups[mat], ~baked, face_page))
    ring = _pack_ring(scene, charts, chart[order], is_rep & ~constant, scale, cx, cy, cpage,
                      groups)
    return Layout(
        face_tri=tri[order].astype(np.int32), face_side=side[order],
        face_page=face_page[order], face_xy=xy[order].astype(np.float32),
        face_chart=chart[order].astype(np.int32), chart_page=cpage,
        chart_rect=np.stack([cx, cy, cw, ch], axis=1).astype(np.int32),
        chart_density=density, page_sizes=np.asarray(packing.page_sizes, np.int32),
        padding=opts.padding, warnings=charts.warnings, face_baked=baked[order],
        chart_scale=scale, chart_constant=constant, chart_rep=rep.astype(np.int32),
        chart_aligned=aligned, **ring)


def _pack_ring(scene, charts: Charts, face_chart: np.ndarray, drawn: np.ndarray,
               scale: np.ndarray, cx: np.ndarray, cy: np.ndarray, cpage: np.ndarray,
               groups: np.ndarray) -> dict:
    """The rings of the drawn split pieces placed on their pages (Layout's ring_* fields),
    sorted by (page, draw group, triangle); each ring face's owner is the first face of
    its piece in the layout's face order."""
    if charts.ring_chart is None or not charts.ring_chart.size:
        return {}
    rc = charts.ring_chart
    keep = drawn[rc]
    rc, rf = rc[keep], charts.ring_face[keep]
    first = np.full(drawn.size, -1, np.int64)
    first[face_chart[::-1]] = np.arange(face_chart.size)[::-1]
    xy = (charts.ring_local[keep] * scale[rc][:, None, None]
          + np.stack([cx, cy], axis=1)[rc][:, None, :])
    tri, page = charts.tri[rf], cpage[rc]
    order = np.lexsort((tri, groups[scene.material[tri]], page))
    return {"ring_tri": tri[order].astype(np.int32), "ring_side": charts.side[rf][order],
            "ring_bary": charts.ring_bary[keep][order], "ring_xy": xy[order].astype(np.float32),
            "ring_page": page[order], "ring_owner": first[rc][order].astype(np.int32)}


def make_layout(scene: Scene, opts: LayoutOptions) -> Layout:
    """Charts at full density packed into pages of ``opts.atlas_size``."""
    return pack_charts(scene, make_charts(scene, opts), opts)


def uv0_offset(uv0: np.ndarray, wrap_s: np.ndarray, wrap_t: np.ndarray) -> np.ndarray:
    """Whole-period shift per face keeping the texture lookup unchanged.

    uv0: (F, 3, 2) float64; wrap_s/t: (F,) GL wrap enums. The shift is the whole
    number of :data:`~gpubake.stages.WRAP_PERIOD` below the face's lowest coordinate:
    floor(min) under REPEAT, an even integer under MIRRORED_REPEAT, none under
    CLAMP_TO_EDGE.
    Returns (F, 1, 2) float64 offsets to subtract.
    """
    from .stages import WRAP_PERIOD

    # (F, 2); the corners' minimum written out (min(axis=1) over 3 strided corners is
    # several times slower, for the same values)
    lo = np.floor(np.minimum(np.minimum(uv0[:, 0], uv0[:, 1]), uv0[:, 2]))
    off = np.zeros_like(lo)
    for k, wrap in enumerate((wrap_s, wrap_t)):
        per = np.zeros(lo.shape[0])  # 0: no shift (CLAMP_TO_EDGE, untextured faces)
        for mode, p in WRAP_PERIOD.items():
            if np.isfinite(p):
                per[wrap == mode] = p
        off[:, k] = np.where(per > 0, per * np.floor(lo[:, k] / np.where(per > 0, per, 1.0)),
                             0.0)
    return off[:, None, :]


def face_data(scene: Scene, layout: Layout, faces: np.ndarray | slice = slice(None)) -> FaceData:
    """Gather the bake inputs of ``faces`` (default: all) of a layout."""
    e_front, e_back, uv0, mat = _corner_inputs(scene, layout.face_tri[faces],
                                               layout.face_side[faces])
    return FaceData(xy=layout.face_xy[faces], e_front=e_front.astype(np.float32),
                    e_back=e_back.astype(np.float32), uv0=uv0,
                    material=mat.astype(np.int32))


def ring_data(scene: Scene, layout: Layout, ring: slice) -> FaceData:
    """The bake inputs of ring faces (parts of faces, :func:`_ring_faces`): every corner
    attribute interpolated in float64 with the corner's barycentrics in its face."""
    e_front, e_back, uv0, mat = _corner_inputs(scene, layout.ring_tri[ring],
                                               layout.ring_side[ring])
    b = layout.ring_bary[ring]

    def lerp(a):
        return np.einsum("rjk,rkc->rjc", b, np.asarray(a, np.float64))

    return FaceData(xy=layout.ring_xy[ring], e_front=lerp(e_front).astype(np.float32),
                    e_back=lerp(e_back).astype(np.float32), uv0=lerp(uv0),
                    material=mat.astype(np.int32))


def page_ring(layout: Layout, page: int) -> slice:
    """The slice of the ring faces drawn on ``page`` (empty without rings)."""
    if layout.ring_page is None:
        return slice(0, 0)
    lo, hi = np.searchsorted(layout.ring_page, [page, page + 1])
    return slice(int(lo), int(hi))


@dataclass(frozen=True)
class PageInputs:
    """What is drawn on one page: its baked faces (global indices ``first`` ..
    ``first + own - 1``), then its ring faces, whose texels belong to ``ring_owner``
    (global face indices)."""

    faces: FaceData
    first: int
    own: int
    ring_owner: np.ndarray

    def owners(self, owner: np.ndarray) -> np.ndarray:
        """Global owner map (``first + i`` per drawn face ``i``, -1 for none) with ring
        faces replaced by the face they stand for."""
        k = owner - (self.first + self.own)
        ring = k >= 0
        if not ring.any():
            return owner
        out = owner.copy()
        out[ring] = self.ring_owner[k[ring]]
        return out


def page_inputs(scene: Scene, layout: Layout, page: int) -> PageInputs:
    """The faces drawn on ``page``: its baked faces, then its ring faces."""
    sl = page_faces(layout, page)
    faces = face_data(scene, layout, sl)
    rs = page_ring(layout, page)
    if rs.stop > rs.start:
        ring = ring_data(scene, layout, rs)
        faces = FaceData(*(np.concatenate([getattr(faces, f.name), getattr(ring, f.name)])
                           for f in fields(FaceData)))
        owners = layout.ring_owner[rs]
    else:
        owners = np.zeros(0, np.int32)
    return PageInputs(faces, sl.start, sl.stop - sl.start, owners)


def _corner_inputs(scene: Scene, tri: np.ndarray, side: np.ndarray):
    """Per face (triangle ``tri``, ``side``): E of the shown side and of the other
    (float32 as stored), TEXCOORD_0 shifted by whole periods (float64), material; in
    the face's corner order (reversed for side 1)."""
    side = side.astype(bool)
    rev = np.where(side[:, None], np.array([0, 2, 1]), np.array([0, 1, 2]))
    # flat corner indices gathered with np.take (~3x faster than a two-array index)
    corner = np.asarray(tri, np.int64)[:, None] * 3 + rev
    ep = np.take(scene.e_pos.reshape(-1, 3), corner, axis=0)
    en = np.take(scene.e_neg.reshape(-1, 3), corner, axis=0)
    back = side[:, None, None]
    e_front = np.where(back, en, ep)
    e_back = np.where(back, ep, en)
    uv0 = np.take(scene.uv0.reshape(-1, 2), corner, axis=0)
    mat = np.take(scene.material, tri)
    tex_of = np.array([m.texture if m.texture is not None else -1 for m in scene.materials])
    ws = np.array([scene.textures[t].wrap_s if t >= 0 else 0 for t in tex_of])[mat]
    wt = np.array([scene.textures[t].wrap_t if t >= 0 else 0 for t in tex_of])[mat]
    uv0 = uv0 - uv0_offset(uv0, ws, wt)
    return e_front, e_back, uv0, mat


def page_faces(layout: Layout, page: int) -> slice:
    """The contiguous slice of the faces baked on ``page`` (faces are sorted by page,
    baked faces first; duplicates of deduplicated charts are not drawn)."""
    lo, hi = layout.page_face_bounds[page]
    return slice(int(lo), int(hi))


def world_area_per_texel(scene: Scene, layout: Layout) -> np.ndarray:
    """(C,) float64 square metres per texel of each chart (1 / density^2)."""
    return 1.0 / np.maximum(layout.chart_density, 1e-30) ** 2

