"""Pack chart rectangles into square lightmap pages.

``pack_rects`` places ``N`` axis-aligned rectangles of *content* texels (one per
chart, never rotated) into as few pages as it can and returns where the
content of every rectangle lands.

Geometry guarantees
-------------------
With ``p = padding`` and ``a = align`` every chart ``i`` placed at
``(x[i], y[i])`` on page ``page[i]`` (page texel space, ``x`` right, ``y``
down, see :mod:`gpubake.stages`) satisfies:

* **alignment** -- ``x[i]`` and ``y[i]`` are multiples of ``a``: the content
  origin itself is aligned (not only a slot around it), so a ``2^k`` mip block
  with ``2^k | a`` never straddles a chart's left or top edge;
* **page borders** -- ``p <= x[i]`` and ``x[i] + w[i] + p <= page width``
  (same for ``y`` / height): at least ``p`` texels of gutter at every border;
* **between charts** -- the *gutter rectangles* ``[x - p, x + w + p) x
  [y - p, y + h + p)`` of two charts on the same page never overlap, i.e. the
  contents of two charts are at least ``2p`` texels apart along ``x`` or along
  ``y``: every chart owns a ring of ``p`` texels that is closer to it (in the
  chessboard metric) than to any other chart.  ``Packing.gutter_rects()``
  returns these rectangles.

How it is done: each chart reserves a *cell* of ``ceil((w + 2p) / a) x
ceil((h + 2p) / a)`` grid units of ``a`` texels, with the content at the
cell's top-left corner and the whole gap of ``>= 2p`` texels to its right and
below.  Cells are packed without overlap into the page region
``[m, m + L)^2`` with ``m = ceil(p / a) * a`` (the first aligned position at
least ``p`` from the border) and ``L = floor((S + p - m) / a) * a`` (so that a
cell's content ends ``>= p`` before the far border: its trailing gap is
``>= 2p`` and may hang ``p`` texels over the border).  A chart fits a page of
size ``S`` iff ``ceil((w + 2p) / a) * a <= L``, i.e. ``w <= L - 2p``
(:func:`max_content_size`); larger charts raise ``ValueError`` (the caller
lowers the texel density beforehand).

Algorithm
---------
Rectangles are sorted by cell height, then cell width (both descending, ties
by index) and runs of equal cell size are placed together.  Each page is a
*skyline* of column heights on the ``a``-texel grid with a *waste map*: a
rectangle goes into the best-short-side-fitting free rectangle of the waste
map when one fits (identical rectangles fill it as a grid, the remainder is
split guillotine-style), otherwise to the lowest, then leftmost skyline
position (identical rectangles go side by side at that level); the gaps
below a rectangle that spans lower skyline columns become waste-map rectangles.
Pages are filled first-fit: every rectangle goes to the first page it fits
(implemented page by page, which gives the same result).  For up to
``MULTI_ORDER_MAX`` rectangles a few other sort orders are tried as well and
the packing with the fewest pages (then the emptiest last page) is kept.
Everything is integer arithmetic in a fixed order: the same input gives the
same output, bit for bit.  No page is ever empty.

The last page is shrunk (``shrink_last=True``) to the smallest power-of-two
page -- width and height chosen independently, so it may be non-square
(e.g. 2048 x 512), unless ``last_square=True`` -- whose area is smaller than
the full page and that holds all of the last page's rectangles, repacked
alone.  Candidates are tried by increasing area, then squarer first, then
wider first.  Every other page is ``page_size x page_size``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Up to this many rectangles, several sort orders are tried and the best kept.
MULTI_ORDER_MAX = 2000


@dataclass(frozen=True, eq=False)
class Packing:
    """Where every rectangle's content lands.

    page:       (N,) int32, page index of each rectangle.
    x, y:       (N,) int32, texel position of the content's top-left corner
                (the gutter is *not* included: the chart occupies
                ``[x, x + w) x [y, y + h)``).
    w, h:       (N,) int32, the content sizes that were packed.
    page_count: number of pages ``P`` (no page is empty).
    page_sizes: (P, 2) int32, (width, height) of each page.
    used_area:  (P,) int64, content texels (sum of ``w * h``) on each page.
    padding, align: the parameters the packing was made with.
    """

    page: np.ndarray
    x: np.ndarray
    y: np.ndarray
    w: np.ndarray
    h: np.ndarray
    page_count: int
    page_sizes: np.ndarray
    used_area: np.ndarray
    padding: int
    align: int

    def gutter_rects(self) -> np.ndarray:
        """(N, 4) int32 ``(x, y, w, h)`` of each content grown by ``padding`` on all
        sides: inside its page and pairwise disjoint on a page."""
        p = self.padding
        return np.stack([self.x - p, self.y - p, self.w + 2 * p, self.h + 2 * p], axis=1).astype(
            np.int32
        )


def max_content_size(page_size: int, padding: int, align: int = 4) -> int:
    """Largest content width (or height) that fits a page of ``page_size`` texels."""
    _, length = _region(page_size, padding, align)
    return max(0, length - 2 * padding)


def utilisation(packing: Packing, per_page: bool = False):
    """Fraction of page texels covered by chart content: overall (a float, pages
    weighted by their area) or, with ``per_page=True``, a (P,) float64 array."""
    areas = packing.page_sizes[:, 0].astype(np.float64) * packing.page_sizes[:, 1]
    used = packing.used_area.astype(np.float64)
    if per_page:
        return used / np.maximum(areas, 1.0)
    total = float(areas.sum())
    return float(used.sum()) / total if total > 0 else 0.0


def _region(size: int, padding: int, align: int) -> tuple[int, int]:
    """(offset m, length L) in texels of the aligned region cells are packed into."""
    m = -(-padding // align) * align
    length = (size + padding - m) // align * align
    return m, max(0, length)


class _Page:
    """One page under construction: skyline + waste map, in grid units."""

    __slots__ = (
        "nw",
        "nh",
        "sky",
        "skymin",
        "mr_h",
        "mr",
        "minw",
        "minh",
        "fx",
        "fy",
        "fw",
        "fh",
        "wdirty",
        "wmaxw",
        "wmaxh",
        "warr",
    )

    def __init__(self, nw: int, nh: int, minw: int, minh: int):
        self.nw, self.nh = nw, nh
        self.sky = np.zeros(nw, np.int64)
        self.skymin = 0
        self.mr_h = -1  # cell height the cached max run is for
        self.mr = 0
        self.minw, self.minh = minw, minh
        self.fx: list[int] = []
        self.fy: list[int] = []
        self.fw: list[int] = []
        self.fh: list[int] = []
        self.wdirty = False
        self.wmaxw = 0
        self.wmaxh = 0
        self.warr = None

    # -- waste map -------------------------------------------------------
    def _add_free(self, x: int, y: int, w: int, h: int) -> None:
        if w >= self.minw and h >= self.minh:
            self.fx.append(x)
            self.fy.append(y)
            self.fw.append(w)
            self.fh.append(h)
            self.wdirty = True
            self.warr = None

    def _refresh(self) -> None:
        if self.wdirty:
            self.wmaxw = max(self.fw, default=0)
            self.wmaxh = max(self.fh, default=0)
            self.wdirty = False

    def _find_free(self, wc: int, hc: int) -> int:
        if self.warr is None:
            fw = np.array(self.fw, np.int64)
            fh = np.array(self.fh, np.int64)
            o = np.argsort(fw, kind="stable")
            self.warr = (fw, fh, fw[o], np.maximum.accumulate(fh[o][::-1])[::-1])
        fw, fh, sw, smax = self.warr
        j = int(np.searchsorted(sw, wc))
        if j >= sw.shape[0] or smax[j] < hc:
            return -1
        score = np.where((fw >= wc) & (fh >= hc), np.minimum(fw - wc, fh - hc), 1 << 40)
        return int(np.argmin(score))

    def _take_free(self, i: int, wc: int, hc: int, count: int, out: list) -> int:
        x, y, fw, fh = self.fx[i], self.fy[i], self.fw[i], self.fh[i]
        cols = min(fw // wc, count)
        rows = min(fh // hc, count // cols)
        for r in range(rows):
            yy = y + r * hc
            for c in range(cols):
                out.append((x + c * wc, yy))
        bw, bh = cols * wc, rows * hc
        last = len(self.fx) - 1
        for lst in (self.fx, self.fy, self.fw, self.fh):
            lst[i] = lst[last]
            lst.pop()
        self.wdirty = True
        self.warr = None
        # guillotine split along the shorter axis of the free rectangle
        if fw < fh:
            self._add_free(x + bw, y, fw - bw, bh)
            self._add_free(x, y + bh, fw, fh - bh)
        else:
            self._add_free(x + bw, y, fw - bw, fh)
            self._add_free(x, y + bh, bw, fh - bh)
        return rows * cols

    # -- skyline ---------------------------------------------------------
    def _max_run(self, hc: int) -> int:
        if self.mr_h != hc:
            free = self.sky <= self.nh - hc
            if not free.any():
                self.mr = 0
            else:
                d = np.diff(np.concatenate(([0], free.view(np.int8), [0])))
                self.mr = int((np.flatnonzero(d == -1) - np.flatnonzero(d == 1)).max())
            self.mr_h = hc
        return self.mr

    def _sky_place(self, wc: int, hc: int, count: int, out: list) -> int:
        sky = self.sky
        # sliding-window maximum of width wc by doubling
        cur, width = sky, 1
        while 2 * width <= wc:
            cur = np.maximum(cur[:-width], cur[width:])
            width *= 2
        n = sky.shape[0] - wc + 1
        win = cur[:n] if width == wc else np.maximum(cur[:n], cur[wc - width : wc - width + n])
        level = int(win.min())
        if level > self.nh - hc:
            return 0
        placed = 0
        nxt = -1
        for c in np.flatnonzero(win == level).tolist():
            if c < nxt:
                continue
            seg = sky[c : c + wc]
            if int(seg.min()) < level:  # holes under the rectangle -> waste map
                br = np.flatnonzero(np.diff(seg)) + 1
                st = np.concatenate(([0], br))
                en = np.concatenate((br, [wc]))
                for s, e, hh in zip(st.tolist(), en.tolist(), seg[st].tolist()):
                    if hh < level:
                        self._add_free(c + s, hh, e - s, level - hh)
            sky[c : c + wc] = level + hc
            out.append((c, level))
            placed += 1
            nxt = c + wc
            if placed == count:
                break
        self.skymin = int(sky.min())
        self.mr_h = -1
        return placed

    def place(self, wc: int, hc: int, count: int, out: list) -> int:
        """Place up to ``count`` cells of ``wc x hc``; append (gx, gy) to ``out``."""
        left = count
        self._refresh()
        while left and wc <= self.wmaxw and hc <= self.wmaxh:
            i = self._find_free(wc, hc)
            if i < 0:
                break
            left -= self._take_free(i, wc, hc, left, out)
            self._refresh()
        while left and hc <= self.nh - self.skymin and wc <= self._max_run(hc):
            k = self._sky_place(wc, hc, left, out)
            if k == 0:
                break
            left -= k
        return count - left


def _pack_cells(cw: np.ndarray, ch: np.ndarray, order: np.ndarray, nw: int, nh: int):
    """First-fit packing of cells (grid units) in the given order.

    Returns (page, gx, gy, page_count); cells must all fit an empty page."""
    n = cw.shape[0]
    page = np.empty(n, np.int32)
    gx = np.empty(n, np.int64)
    gy = np.empty(n, np.int64)
    if n == 0:
        return page, gx, gy, 0
    scw = cw[order]
    sch = ch[order]
    brk = np.flatnonzero((scw[1:] != scw[:-1]) | (sch[1:] != sch[:-1])) + 1
    starts = np.concatenate(([0], brk)).tolist()
    ends = np.concatenate((brk, [n])).tolist()
    groups = [[int(scw[s]), int(sch[s]), s, e] for s, e in zip(starts, ends)]
    minw, minh = int(cw.min()), int(ch.min())
    npages = 0
    while groups:
        pg = _Page(nw, nh, minw, minh)
        rest = []
        placed = 0
        for g in groups:
            wc, hc, s, e = g
            out: list = []
            k = pg.place(wc, hc, e - s, out)
            if k:
                idx = order[s : s + k]
                arr = np.asarray(out, np.int64)
                page[idx] = npages
                gx[idx] = arr[:, 0]
                gy[idx] = arr[:, 1]
                g[2] = s + k
                placed += k
            if g[2] < e:
                rest.append(g)
        if not placed:  # cannot happen: every cell fits an empty page
            raise AssertionError("packing made no progress")  # pragma: no cover
        groups = rest
        npages += 1
    return page, gx, gy, npages


def _orders(cw: np.ndarray, ch: np.ndarray, multi: bool) -> list[np.ndarray]:
    idx = np.arange(cw.shape[0])
    out = [np.lexsort((idx, -cw, -ch))]  # height, then width, descending
    if multi:
        out.append(np.lexsort((idx, -np.minimum(cw, ch), -np.maximum(cw, ch))))  # long side
        out.append(np.lexsort((idx, -cw, -ch, -(cw * ch))))  # area
        out.append(np.lexsort((idx, -ch, -cw)))  # width, then height
    return out


def _best_packing(cw, ch, nw, nh, multi):
    best = None
    for order in _orders(cw, ch, multi):
        page, gx, gy, npages = _pack_cells(cw, ch, order, nw, nh)
        last = int((cw * ch)[page == npages - 1].sum()) if npages else 0
        key = (npages, last)
        if best is None or key < best[0]:
            best = (key, page, gx, gy, npages)
    return best[1:]


def _as_sizes(a, name: str) -> np.ndarray:
    arr = np.asarray(a)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be one-dimensional, got shape {arr.shape}")
    if arr.size and not np.issubdtype(arr.dtype, np.integer):
        if not np.all(np.isfinite(arr)) or not np.all(arr == np.round(arr)):
            raise ValueError(f"{name} must hold whole numbers of texels")
    arr = arr.astype(np.int64)
    if arr.size and arr.min() < 1:
        i = int(np.argmin(arr))
        raise ValueError(f"rect {i}: {name} = {arr[i]} must be >= 1")
    return arr


def pack_rects(
    w: np.ndarray,
    h: np.ndarray,
    page_size: int,
    padding: int,
    align: int = 4,
    *,
    shrink_last: bool = True,
    last_square: bool = False,
) -> Packing:
    """Pack rectangles of ``w x h`` content texels into ``page_size``-square pages.

    See the module docstring for the guarantees (alignment of the content origin
    to ``align``, ``>= padding`` texels to page borders, ``>= 2 * padding``
    texels between charts) and the algorithm.  Raises ``ValueError`` for bad
    arguments or when a rectangle does not fit a page (the message names its
    index and the largest size that fits).
    """
    w = _as_sizes(w, "w")
    h = _as_sizes(h, "h")
    if w.shape != h.shape:
        raise ValueError(f"w and h differ in length: {w.shape[0]} != {h.shape[0]}")
    page_size, padding, align = int(page_size), int(padding), int(align)
    if page_size < 1 or padding < 0 or align < 1:
        raise ValueError(
            f"need page_size >= 1, padding >= 0, align >= 1 (got {page_size}, {padding}, {align})"
        )
    n = w.shape[0]
    m, length = _region(page_size, padding, align)
    ng = length // align
    cw = -(-(w + 2 * padding) // align)
    ch = -(-(h + 2 * padding) // align)
    bad = np.flatnonzero((cw > ng) | (ch > ng))
    if bad.size:
        i = int(bad[0])
        raise ValueError(
            f"rect {i} ({w[i]}x{h[i]} texels) does not fit a {page_size}x{page_size} page "
            f"with padding {padding} and align {align}: the largest content that fits is "
            f"{max_content_size(page_size, padding, align)} texels per side"
        )

    page, gx, gy, npages = _best_packing(cw, ch, ng, ng, n <= MULTI_ORDER_MAX)
    x = m + gx * align
    y = m + gy * align
    sizes = np.full((npages, 2), page_size, np.int32)

    if shrink_last and npages:
        sel = np.flatnonzero(page == npages - 1)
        found = _shrink(cw[sel], ch[sel], page_size, padding, align, last_square)
        if found is not None:
            (pw, ph), sgx, sgy = found
            mx, _ = _region(pw, padding, align)
            my, _ = _region(ph, padding, align)
            x[sel] = mx + sgx * align
            y[sel] = my + sgy * align
            sizes[-1] = (pw, ph)

    used = np.bincount(page, weights=(w * h).astype(np.float64), minlength=npages)
    return Packing(
        page=_ro(page.astype(np.int32)),
        x=_ro(x.astype(np.int32)),
        y=_ro(y.astype(np.int32)),
        w=_ro(w.astype(np.int32)),
        h=_ro(h.astype(np.int32)),
        page_count=int(npages),
        page_sizes=_ro(sizes),
        used_area=_ro(np.rint(used).astype(np.int64)),
        padding=padding,
        align=align,
    )


def _shrink(cw, ch, page_size, padding, align, square):
    """Smallest power-of-two page (area < page_size^2) holding all these cells."""
    full = page_size * page_size
    pows = [1 << k for k in range(0, 31) if (1 << k) <= page_size]
    cands = [
        (pw * ph, abs(pw.bit_length() - ph.bit_length()), -pw, pw, ph)
        for pw in pows
        for ph in pows
        if pw * ph < full and (not square or pw == ph)
    ]
    need = int((cw * ch).sum())
    for _, _, _, pw, ph in sorted(cands):
        _, lw = _region(pw, padding, align)
        _, lh = _region(ph, padding, align)
        nw, nh = lw // align, lh // align
        if nw * nh < need or int(cw.max()) > nw or int(ch.max()) > nh:
            continue
        page, gx, gy, npages = _best_packing(cw, ch, nw, nh, cw.shape[0] <= MULTI_ORDER_MAX)
        if npages == 1:
            return (pw, ph), gx, gy
    return None


def _ro(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a
