"""Post-processing of baked pages: gutter fill, sRGB curve, 8-bit quantisation.

Small pure functions over float images ``(H, W, C)`` (row 0 = top, see
:mod:`gpubake.stages`).  Nothing here looks at the GPU.

Gutter fill and what it guarantees
----------------------------------
:func:`fill_gutter` writes every texel that no face covers and never touches a
covered one (validity comes from the ``covered`` mask only, so black covered
texels are kept and the uncovered input values -- even NaN -- are ignored).
It works in two phases:

1. **Nearest covered texel** for every uncovered texel at chessboard distance
   ``d <= rings`` (16 by default) from the covered texels: it copies the
   value of one covered texel at chessboard distance exactly ``d``, found ring
   by ring (:func:`ring_sources`): a ring-``d`` texel takes the source of its
   first ring-``d-1`` neighbour, the 4-neighbours before the diagonals.  Beyond
   a straight edge that is the edge texel straight across (clamp-to-edge),
   beyond a convex corner the corner texel.  A texel's value is a copy of a
   single covered texel, so no texel ever mixes two charts.  The work is
   proportional to the ring texels, not to the page.
2. **Push-pull** for what is left (texels farther than ``rings`` from every
   covered texel): a coverage-weighted 2x2 pyramid is built down to 1x1 (from
   blocks of ``2^k <= rings + 1`` texels, the finest level that can hold a
   covered texel near such a texel), holes are pulled up from the coarser
   level by bilinear upsampling and read bilinearly, which gives a smooth fill
   of the empty parts of a page.  A page with no covered texel at all is filled
   with zeros.

Both phases are deterministic: the same input gives the same bytes.

Guarantee (G).  Let ``d_A(t)`` be the chessboard distance from texel ``t`` to
the covered texels of chart ``A``.  If ``d_A(t) <= rings`` and ``d_A(t) <
d_B(t)`` for every other chart ``B``, then ``t`` receives the value of a
covered texel of ``A`` (for a chart of one constant colour: exactly that
colour), because every covered texel at chessboard distance ``d_A(t)`` from
``t`` belongs to ``A``.  (G) needs no ``chart_id``.

With the layout of :func:`gpubake.pack.pack_rects` (content origins multiples
of ``align``, contents ``>= 2 * padding`` texels apart, covered texels of a
chart inside its rectangle) every texel within chessboard distance ``p =
padding`` of a chart's covered texels is at distance ``>= p + 1`` from every
other chart, so (G) applies to it.  For chart ``A`` this gives:

* **bilinear at level 0**: a lookup anywhere within half a texel of ``A``'s
  covered texels reads only texels at chessboard distance ``<= 1`` from them:
  clean whenever ``p >= 1``;
* **box-filtered mip level k** (the 2x2 box filter applied k times, i.e.
  aligned blocks of ``B = 2^k`` texels): every block that contains a covered
  texel of ``A`` averages only ``A``'s values, provided ``rings >= B - 1`` and
  either ``B <= p + 1`` (any alignment) or ``B`` divides ``align`` and
  ``B <= 2p``.  (An aligned block cannot start left of / above an aligned
  content origin, so it reaches at most ``B - 1`` texels beyond the content to
  the right / bottom, where the next chart's content, aligned too, is
  ``>= B + 1`` texels further.)  Hence levels ``1 .. K`` are clean with
  ``K = log2(2p)`` when ``p`` is a power of two and ``align`` a multiple of
  ``2p``: ``p = 2, align = 4``: ``K = 2``; ``p = 4, align = 8``: ``K = 3``;
  ``p = 8, align = 16``: ``K = 4``.  Each level halves the gutter (``p / 2^k``
  texels at level ``k``); level ``log2(p) + 1``, half a texel of gutter, is
  the last one that can be clean.
* **bilinear at mip level k** (what a trilinear viewer reads): a lookup within
  half a level-0 texel of ``A``'s covered texels reads level-k texels whose
  blocks lie within chessboard distance ``1.5 B`` of them, so it is clean when
  ``1.5 * 2^k <= p`` (and ``rings >= 1.5 * 2^k``), whatever the alignment:
  ``p = 2``: level 0 only; ``p = 3`` or ``4``: levels 0-1; ``p = 8``: 0-2.

Not guaranteed: texels of a chart's rectangle far from its covered texels,
levels beyond these bounds (their lookups at a chart's edge blend a fraction
of the neighbouring gutter in, as in any atlas).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "fill_gutter",
    "downsample_box",
    "srgb_encode",
    "srgb_decode",
    "quantize_uint8",
    "dither_to_uint8",
    "BAYER8",
]


def fill_gutter(
    img: np.ndarray,
    covered: np.ndarray,
    chart_id: np.ndarray | None = None,
    *,
    rings: int = 16,
    return_chart: bool = False,
    inplace: bool = False,
    channels: int | None = None,
):
    """Fill every uncovered texel of ``img``; covered texels are returned unchanged.

    img:      (H, W, C) (or (H, W)) float image; values at uncovered texels are
              ignored (they may be anything, NaN included).
    covered:  (H, W) bool, texels that hold valid data.
    chart_id: optional (H, W) int, the chart of each covered texel (>= 0; values
              at uncovered texels are ignored, -1 by convention).  It is not
              needed for the guarantee (every gutter texel copies one covered
              texel, so charts never mix); it is validated and used for the
              ``return_chart`` map.
    rings:    chessboard distance up to which uncovered texels copy their nearest
              covered texel; farther texels are filled by push-pull.
    return_chart: also return an (H, W) int32 map of the chart each texel's
              value comes from (``chart_id`` of the source texel, 0 for every
              chart when ``chart_id`` is None; -1 for push-pull texels).
    inplace:  fill ``img`` itself (a C-contiguous, writable float32 (H, W, C)
              array) instead of a copy, and return it.
    channels: only the first ``channels`` channels are image values (push-pull
              fills those); ring texels copy all C channels of their source, so
              an RGBA page whose alpha holds other data is filled without
              splitting it (the other channels of push-pull texels become 0).

    Returns a new float32 array of the shape of ``img`` (``img`` itself with
    ``inplace``), and the chart map.
    See the module docstring for the exact guarantee.  Cost: one pass over the
    page for ring 1 and the push-pull base, then work proportional to the
    texels of the rings.
    """
    img = np.asarray(img)
    squeeze = img.ndim == 2
    if squeeze:
        img = img[:, :, None]
    if img.ndim != 3:
        raise ValueError(f"img must be (H, W, C) or (H, W), got shape {img.shape}")
    hh, ww, cc = img.shape
    covered = np.asarray(covered, dtype=bool)
    if covered.shape != (hh, ww):
        raise ValueError(f"covered has shape {covered.shape}, expected {(hh, ww)}")
    if rings < 0:
        raise ValueError(f"rings must be >= 0, got {rings}")
    if chart_id is not None:
        chart_id = np.asarray(chart_id)
        if chart_id.shape != (hh, ww):
            raise ValueError(f"chart_id has shape {chart_id.shape}, expected {(hh, ww)}")
        if covered.any() and int(chart_id[covered].min()) < 0:
            raise ValueError("chart_id must be >= 0 at every covered texel")

    cv = cc if channels is None else int(channels)
    if not 1 <= cv <= cc:
        raise ValueError(f"channels must be in 1..{cc}, got {channels}")
    # every uncovered texel is overwritten below (a ring copy or push-pull)
    if inplace:
        if img.dtype != np.float32 or not img.flags.c_contiguous or not img.flags.writeable:
            raise ValueError("inplace needs a C-contiguous, writable float32 image")
        out = img
    else:
        # C order: the texel views below must alias ``out`` (an F-ordered copy would make
        # them copies, and the fill would go nowhere)
        out = img.astype(np.float32, order="C", copy=True)
    src_chart = None
    if return_chart:
        src_chart = np.full((hh, ww), -1, np.int32)
        if chart_id is None:
            src_chart[covered] = 0
        else:
            src_chart[covered] = chart_id[covered]

    flat = _texels(out)
    if covered.any() and not covered.all() and rings > 0:
        # phase 1: every texel of rings 1..`rings` copies one covered texel at
        # chessboard distance exactly its ring number
        t, s, far = ring_sources(covered, rings)
        flat[t] = flat[s]  # whole texels, bytes as they are
        if src_chart is not None:
            src_chart.ravel()[t] = src_chart.ravel()[s]
    else:
        far = ~covered

    if far.any():
        # phase 2: push-pull for the rest (all zeros when nothing is covered)
        holes = np.flatnonzero(far)
        flat[holes] = 0
        # every channel is pushed and pulled (contiguous sums are ~7x faster than sums
        # of a strided RGB view); only the first ``cv`` are kept, the others are 0
        with np.errstate(invalid="ignore", over="ignore"):  # other data in the others
            _push_pull(out, flat, far, holes, _base_level(rings), cv)

    res = out[:, :, 0] if squeeze else out
    return (res, src_chart) if return_chart else res


_TEXEL_VIEW = {1: np.float32, 2: np.float64, 4: np.complex128}


def _texels(img: np.ndarray) -> np.ndarray:
    """A C-contiguous (H, W, C) float32 image with one element per texel: a 1-D view of
    4, 8 or 16-byte items for C = 1, 2, 4 (gathers and scatters of whole texels ~4x
    faster than of (N, C) rows; the bytes are moved, never converted), else (H W, C)."""
    view = _TEXEL_VIEW.get(img.shape[2])
    if view is not None and img.flags.c_contiguous:
        return img.view(view).reshape(-1)
    return img.reshape(-1, img.shape[2])


# neighbour preference of the ring fill: the 4-neighbours (N, S, W, E), then the
# diagonals -- beyond a straight edge the texel straight across wins (clamp-to-edge)
_OFFSETS = ((-1, 0), (1, 0), (0, -1), (0, 1), (-1, -1), (-1, 1), (1, -1), (1, 1))
_FAR = 255  # level of a texel that no ring reached
_BORDER = 254  # level of the one-texel frame around the page (never filled, never a source)


def ring_sources(covered: np.ndarray, rings: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The gutter rings of a coverage mask, breadth first.

    covered: (H, W) bool with at least one covered texel; rings: 1 .. 253.

    Ring ``d`` is the set of uncovered texels at chessboard distance ``d`` from
    the covered ones (8-connected breadth-first search from them, which on a grid
    is exactly the chessboard distance transform).  A ring-1 texel's source is its
    first covered neighbour in ``_OFFSETS`` order, a ring-``d`` texel's the source
    of its first ring-``d-1`` neighbour, so every source is a covered texel at
    chessboard distance exactly ``d`` (it is at most ``1 + (d - 1)`` away, and
    nothing covered is nearer).

    Returns ``(targets, sources, far)``: int64 flat indices (row-major, ``y * W +
    x``) of the ring texels, ring by ring (in no particular order within a ring),
    and of their source texels, and the (H, W) bool mask of the uncovered texels
    farther than ``rings``.
    """
    if not 1 <= rings <= 253:
        raise ValueError(f"rings must be in 1..253, got {rings}")
    covered = np.ascontiguousarray(covered, dtype=bool)
    hh, ww = covered.shape
    wp = ww + 2  # a one-texel frame: neighbours never leave the array
    n = (hh + 2) * wp
    level = np.empty((hh + 2, wp), np.uint8)
    level[0] = level[-1] = _BORDER
    level[:, 0] = level[:, -1] = _BORDER
    # covered 0, uncovered 255 = _FAR (1 - 1 and 0 - 1 in uint8)
    np.subtract(covered.view(np.uint8), np.uint8(1), out=level[1:-1, 1:-1])
    lev = level.ravel()
    # ring 1: uncovered texels with a covered 8-neighbour (separable 3x3 dilation on the
    # flat framed page: a shift by one texel never carries a covered texel across a row,
    # the frame columns are not covered; each shift reads the previous array)
    c = lev == 0
    h = c.copy()
    np.logical_or(h[1:], c[:-1], out=h[1:])
    np.logical_or(h[:-1], c[1:], out=h[:-1])
    dil = c  # c is not needed any more
    np.copyto(dil, h)
    np.logical_or(dil[wp:], h[:-wp], out=dil[wp:])
    np.logical_or(dil[:-wp], h[wp:], out=dil[:-wp])
    dil &= np.equal(lev, _FAR, out=h)  # uncovered, not the frame
    idx = np.int32 if n < 2**31 else np.int64
    ring = np.flatnonzero(dil).astype(idx)
    offs = np.array([dy * wp + dx for dy, dx in _OFFSETS], idx)
    # the level page seen through each neighbour offset: shifted[k][i - m] = lev[i +
    # offs[k]] for every texel i inside the frame (no (n, 8) neighbour index array)
    m = wp + 1
    shifted = [lev[m + o : n - m + o] for o in offs]
    # per texel: a ring texel's source, a candidate's stamp (only slots written in this
    # call are read)
    src_of = np.empty(n, idx)
    targets, sources = [], []
    for d in range(1, rings + 1):
        if ring.size == 0:
            break
        # the ring at level d first: its texels are not candidates of the next ring
        lev[ring] = d
        # the levels of every ring texel's 8 neighbours, neighbour by neighbour (8, n)
        # (mode="clip": in range by construction, and take buffers `out` for "raise")
        r = ring - m
        lv = np.empty((8, ring.size), np.uint8)
        for k in range(8):
            np.take(shifted[k], r, out=lv[k], mode="clip")
        # its source comes from the first neighbour in _OFFSETS order at level d - 1
        # (every ring-d texel has one): bit k of a byte = neighbour k, the lowest one
        eq = (lv == d - 1).view(np.uint8)
        bits = eq[7] << 7
        for k in range(6, -1, -1):
            bits |= eq[k] << k
        pick = ring + np.take(offs, np.take(_LOWEST_BIT, bits))
        src = pick if d == 1 else np.take(src_of, pick)
        targets.append(ring)
        sources.append(src)
        if d < rings:
            src_of[ring] = src
            # the next ring: unreached neighbours, each once -- every candidate stamps its
            # position into its (unreached, so free) slot, the last stamp of a texel wins
            # and that occurrence is kept (~4x faster than a sort and a compare)
            unreached = lv == _FAR
            cand = np.concatenate([ring[unreached[k]] + offs[k] for k in range(8)])
            pos = np.arange(cand.size, dtype=idx)
            src_of[cand] = pos
            ring = cand[np.take(src_of, cand) == pos]
    far = level[1:-1, 1:-1] == _FAR
    if not targets:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), far

    def unpad(i: np.ndarray) -> np.ndarray:
        # (y - 1) W + (x - 1) with x = i - y (W + 2): i - 2 y - (W + 1); a division by a
        # scalar (libdivide), not divmod
        out = i.astype(np.int64)
        out -= 2 * (i // wp).astype(np.int64)
        out -= ww + 1
        return out

    return unpad(np.concatenate(targets)), unpad(np.concatenate(sources)), far


#: the lowest set bit of a byte (0 for 0, which is never looked up)
_LOWEST_BIT = np.array([(v & -v).bit_length() - 1 if v else 0 for v in range(256)], np.uint8)


def _base_level(rings: int) -> int:
    """The finest pyramid level push-pull needs: an aligned block of ``2^k <= rings
    + 1`` texels around a texel farther than ``rings`` from every covered texel
    holds no covered texel, so levels below ``k`` contribute nothing there."""
    return max(0, int(rings + 1).bit_length() - 1)


#: push-pull computes a band of page rows whole (and copies it where it has holes) when
#: at least this fraction of it are holes, else hole by hole: the same values either way
_DENSE_BAND = 0.25


def _push_pull(img: np.ndarray, flat: np.ndarray, far: np.ndarray, holes: np.ndarray,
               base: int, keep: int) -> None:
    """Fill the flat indices ``holes`` of ``img`` (through ``flat``, its :func:`_texels`
    view): a coverage-weighted 2x2 pyramid from level ``base`` (blocks of ``2^base``
    texels) down to 1x1, every level's unknown texels pulled up from the coarser level by
    bilinear upsampling, and the holes read bilinearly from level ``base``; channels
    from ``keep`` on are set to 0.  ``img`` must be 0 at the holes; every other texel is
    known.  ``far``: the (H, W) bool mask of the holes, ``holes`` its flat indices
    (ascending)."""
    hh, ww, cc = img.shape
    b = 1 << base
    ph, pw = -hh % b, -ww % b
    col = img.astype(np.float32, copy=False)
    if ph or pw:
        col = np.pad(col, ((0, ph), (0, pw), (0, 0)))
    hb, wb = col.shape[0] // b, col.shape[1] // b
    if base:  # block sums, rows first (contiguous reductions), then a block's columns
        rs = col.reshape(hb, b, -1).sum(axis=1).reshape(hb, wb, b, cc)
        if cc == 1:
            col = rs.sum(axis=2)  # contiguous: NumPy's pairwise sum
        else:
            # in order, one column at a time: what .sum(axis=2) adds over a strided axis,
            # ~2.5x faster
            col = rs[:, :, 0].copy()
            for k in range(1, b):
                col += rs[:, :, k]
    # the weights: a block's page texels less its holes (the exact counts that float32
    # sums of a 0/1 mask gave, without the page-sized mask)
    ny = np.minimum(b, hh - b * np.arange(hb))
    nx = np.minimum(b, ww - b * np.arange(wb))
    wgt = (ny[:, None] * nx[None, :] - _block_counts(far, b)).astype(np.float32)
    levels = [(col, wgt)]
    while col.shape[0] > 1 or col.shape[1] > 1:
        col = _sum2x2(col)
        wgt = _sum2x2(wgt[:, :, None])[:, :, 0]
        levels.append((col, wgt))
    col, wgt = levels[-1]
    cur = col / np.maximum(wgt, 1e-30)[:, :, None]  # 0 where nothing is known at all
    for col, wgt in reversed(levels[:-1]):
        up = _upsample2(cur, col.shape[:2])
        with np.errstate(invalid="ignore", divide="ignore"):
            own = col / wgt[:, :, None]
        cur = np.where(wgt[:, :, None] > 0, own, up)
    cur = np.ascontiguousarray(cur)  # (the upsampling's axis moves leave it strided)
    # the holes: bilinear lookups of level `base` (texel centres aligned, clamped),
    # separable: every column of the page first, then two rows per hole
    (x0, wx0), (x1, wx1) = _taps_scaled(np.arange(ww), b, cur.shape[1])
    # (np.take: C-ordered, where cur[:, x0] is not; the same products and sum)
    rows = np.take(cur, x0, axis=1)
    rows *= wx0[None, :, None]
    t1 = np.take(cur, x1, axis=1)
    t1 *= wx1[None, :, None]
    rows += t1
    (y0, wy0), (y1, wy1) = _taps_scaled(np.arange(hh), b, cur.shape[0])
    r2 = rows.reshape(-1, cc)
    # block row by block row (at least 16 page rows): a band mostly of holes is computed
    # whole and copied where it has holes, a band of few holes hole by hole -- the same
    # float32 products and sum either way; each step's arrays stay in the cache
    band = max(b, 16)
    edges = np.searchsorted(holes, np.arange(0, hh + band, band) * ww)
    for k, y in enumerate(range(0, hh, band)):
        lo, hi = edges[k], edges[k + 1]
        if lo == hi:
            continue
        ye = min(hh, y + band)
        sl = slice(y * ww, ye * ww)
        if hi - lo >= _DENSE_BAND * (ye - y) * ww:
            v0 = _blend(rows[y0[y:ye]], wy0[y:ye, None, None], rows[y1[y:ye]],
                        wy1[y:ye, None, None], keep)
            dst = flat[sl]
            where = far[y:ye].reshape(-1)
            if flat.ndim == 1:
                np.copyto(dst, v0.view(flat.dtype).reshape(-1), where=where)
            else:
                np.copyto(dst, v0.reshape(-1, cc), where=where[:, None])
            continue
        # the two row taps of every hole gathered by flat index (np.take: ~3x faster than
        # a two-array fancy index)
        h = holes[lo:hi]
        hy = h // ww  # a division by a scalar (libdivide), not divmod
        hx = h - hy * ww
        v0 = _blend(np.take(r2, y0[hy] * ww + hx, axis=0), wy0[hy, None],
                    np.take(r2, y1[hy] * ww + hx, axis=0), wy1[hy, None], keep)
        flat[h] = v0.view(flat.dtype).reshape(-1) if flat.ndim == 1 else v0


def _blend(v0: np.ndarray, w0: np.ndarray, v1: np.ndarray, w1: np.ndarray, keep: int
           ) -> np.ndarray:
    """``v0 w0 + v1 w1`` in float32, in place in ``v0`` (fresh arrays of texels, the
    channel last), channels from ``keep`` on set to 0."""
    v0 *= w0
    v1 *= w1
    v0 += v1
    v0[..., keep:] = 0.0
    return v0


def _block_counts(mask: np.ndarray, b: int) -> np.ndarray:
    """(ceil(H / b), ceil(W / b)) int64: the True texels of an (H, W) bool mask in each
    aligned block of b x b texels."""
    hh, ww = mask.shape
    if b == 1:
        return mask.astype(np.int64)
    if 8 <= b <= 128 and b % 8 == 0 and hh % b == 0 and ww % b == 0 and mask.flags.c_contiguous:
        # a block row's b bytes (0 or 1) as b / 8 words: their sum has bytes <= b / 8, the
        # multiply adds a word's 8 bytes into its top byte (<= b, no carry out)
        w = mask.view(np.uint64).reshape(hh, ww // b, b // 8)
        v = w[:, :, 0].copy()
        for k in range(1, b // 8):
            v += w[:, :, k]
        v *= np.uint64(0x0101010101010101)
        v >>= np.uint64(56)
        return v.reshape(hh // b, b, ww // b).sum(axis=1).astype(np.int64)
    m = np.pad(mask, ((0, -hh % b), (0, -ww % b))).view(np.uint8)
    return m.reshape(m.shape[0] // b, b, m.shape[1] // b, b).sum(axis=(1, 3), dtype=np.int64)


def _taps_scaled(j: np.ndarray, b: int, n_in: int):
    """The two bilinear taps (index, weight) at level-0 texel ``j`` of a level whose
    texels are ``b`` level-0 texels wide: centre ``(j + 0.5) / b - 0.5``, clamped."""
    u = (j + 0.5) / b - 0.5
    i0 = np.floor(u)
    f = (u - i0).astype(np.float32)
    i0 = i0.astype(np.int64)
    return ((np.clip(i0, 0, n_in - 1), 1 - f), (np.clip(i0 + 1, 0, n_in - 1), f))


def _sum2x2(a: np.ndarray) -> np.ndarray:
    """2x2 block sums; odd sizes are padded with zeros (zero weight)."""
    h, w = a.shape[:2]
    ph, pw = h % 2, w % 2
    if ph or pw:
        a = np.pad(a, ((0, ph), (0, pw), (0, 0)))
    return a[0::2, 0::2] + a[1::2, 0::2] + a[0::2, 1::2] + a[1::2, 1::2]


def _upsample2(a: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Bilinear upsampling by 2 (texel centres aligned, edges clamped), cropped
    to ``shape``: output texel ``2i`` is ``a[i - 1] / 4 + 3 a[i] / 4``, ``2i + 1``
    is ``3 a[i] / 4 + a[i + 1] / 4``."""
    for axis, n_out in ((0, shape[0]), (1, shape[1])):
        a = np.moveaxis(a, axis, 0)
        p = np.concatenate([a[:1], a, a[-1:]], axis=0)
        mid = 0.75 * p[1:-1]
        out = np.empty((2 * a.shape[0],) + a.shape[1:], np.float32)
        out[0::2] = mid + 0.25 * p[:-2]
        out[1::2] = mid + 0.25 * p[2:]
        a = np.moveaxis(out[:n_out], 0, axis)
    return a


def downsample_box(img: np.ndarray) -> np.ndarray:
    """One 2x2 box-filtered mip level (what viewers' mipmap generation does).

    (H, W, ...) -> (max(1, H // 2), max(1, W // 2), ...); an odd row/column
    count drops the last row/column, a size of 1 stays 1.  Computed in float64
    and returned as float64.
    """
    a = np.asarray(img, dtype=np.float64)
    if a.shape[0] > 1:
        n = a.shape[0] // 2 * 2
        a = 0.5 * (a[0:n:2] + a[1:n:2])
    if a.shape[1] > 1:
        n = a.shape[1] // 2 * 2
        a = 0.5 * (a[:, 0:n:2] + a[:, 1:n:2])
    return a


# -- sRGB -------------------------------------------------------------------------


def _float(x) -> np.ndarray:
    a = np.asarray(x)
    if not np.issubdtype(a.dtype, np.floating):
        a = a.astype(np.float64)
    return a


def srgb_encode(linear) -> np.ndarray:
    """Linear [0, 1] -> sRGB-encoded [0, 1] (IEC 61966-2-1 piecewise curve).

    ``12.92 x`` for ``x <= 0.0031308``, else ``1.055 x^(1/2.4) - 0.055``.  Input
    is clamped to [0, 1] (NaN -> 0), 0 and 1 map exactly to 0 and 1; the result
    has the input's float dtype (float64 for non-float input), computed in
    float64.
    """
    a = _float(linear)
    x = np.clip(np.nan_to_num(a.astype(np.float64), nan=0.0), 0.0, 1.0)
    y = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)
    y = np.where(x >= 1.0, 1.0, y)  # 0 and 1 map exactly
    return np.clip(y, 0.0, 1.0).astype(a.dtype, copy=False)


def srgb_decode(encoded) -> np.ndarray:
    """sRGB-encoded [0, 1] -> linear [0, 1], the inverse of :func:`srgb_encode`.

    ``x / 12.92`` for ``x <= 0.04045``, else ``((x + 0.055) / 1.055)^2.4``;
    clamped to [0, 1] (NaN -> 0), dtype as in :func:`srgb_encode`.
    """
    a = _float(encoded)
    x = np.clip(np.nan_to_num(a.astype(np.float64), nan=0.0), 0.0, 1.0)
    y = np.where(x <= 0.04045, x / 12.92, np.power((x + 0.055) / 1.055, 2.4))
    y = np.where(x >= 1.0, 1.0, y)  # 0 and 1 map exactly
    return np.clip(y, 0.0, 1.0).astype(a.dtype, copy=False)


# -- 8-bit quantisation ---------------------------------------------------------


def _bayer(n: int) -> np.ndarray:
    m = np.zeros((1, 1), np.int64)
    while m.shape[0] < n:
        m = np.block([[4 * m, 4 * m + 2], [4 * m + 3, 4 * m + 1]])
    return m


#: 8x8 Bayer index matrix (values 0..63), ``BAYER8[row % 8, col % 8]``.
BAYER8 = _bayer(8)
BAYER8.setflags(write=False)


def _unit(img01) -> np.ndarray:
    a = np.asarray(img01, dtype=np.float64)
    return np.clip(np.nan_to_num(a, nan=0.0), 0.0, 1.0)


def quantize_uint8(img01) -> np.ndarray:
    """[0, 1] -> uint8 by rounding ``255 x`` to nearest (halves up); clamped, NaN -> 0."""
    return np.floor(_unit(img01) * 255.0 + 0.5).astype(np.uint8)


def dither_to_uint8(img01, origin: tuple[int, int] = (0, 0)) -> np.ndarray:
    """[0, 1] -> uint8 with an ordered 8x8 Bayer dither.

    ``q = floor(255 x + t)`` with the threshold ``t = (BAYER8[(row + oy) % 8,
    (col + ox) % 8] + 0.5) / 64`` in (0, 1), the same for every channel, where
    ``origin = (ox, oy)`` shifts the pattern (e.g. a tile's position in a larger
    image).  Deterministic: it depends on the value and the texel position only
    (not on coverage), so the same input gives byte-identical output.  Every
    exactly representable level ``k / 255`` -- 0 and 1 included -- maps to ``k``
    (``t`` stays within (1/128, 127/128)); in between, the mean over an 8x8 tile
    is ``255 x`` to within 1/64.  Input clamped to [0, 1], NaN -> 0.  Accepts
    (H, W) or (H, W, C).
    """
    x = _unit(img01)
    if x.ndim < 2:
        raise ValueError(f"image must be (H, W) or (H, W, C), got shape {x.shape}")
    hh, ww = x.shape[:2]
    ox, oy = int(origin[0]), int(origin[1])
    rows = (np.arange(hh) + oy) % 8
    cols = (np.arange(ww) + ox) % 8
    t = (BAYER8[rows[:, None], cols[None, :]] + 0.5) / 64.0
    if x.ndim == 3:
        t = t[:, :, None]
    q = np.floor(x * 255.0 + t)
    return np.clip(q, 0, 255).astype(np.uint8)
