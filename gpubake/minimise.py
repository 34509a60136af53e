"""Minimisation: skip texels the output does not need.

After the full-density bake, every untextured chart is examined in display
units (its tone-mapped 8-bit values as floats, before dither):

* a chart whose covered texels are all within ``max_error`` of their mean is
  *constant* and becomes a 4 x 4 block;
* otherwise the chart's density is divided by the largest power of two
  ``k`` (up to ``max_factor``) for which the bilinear reconstruction of its
  ``k x k`` block averages stays within ``max_error`` of the full-density
  values at every covered texel (a prediction of baking it at 1/k);
* textured charts keep their texture's density.

The final bake is then checked against the full-density bake (bilinear lookup
of the final chart at every full-density texel centre, in the same display
units); a chart that misses the bound returns to the next larger density.
All comparisons are against the *full-density bake*, in 8-bit steps of the
output after tone mapping (false colour: a chart is constant when all its
texels fall in one band; smooth scaling is not used, bands are exact).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .layout import Charts
from .stages import Layout


@dataclass(frozen=True)
class MinimiseOptions:
    max_error: float = 0.5  # 8-bit steps (LSB) of the output
    max_factor: int = 64  # largest density reduction for smooth charts
    min_saving: float = 0.02  # re-bake only when it saves at least this fraction of texels


@dataclass(frozen=True)
class Decision:
    """scale: (C,) density factor, constant: (C,) bool, predicted: (C,) error in LSB."""

    scale: np.ndarray
    constant: np.ndarray
    predicted: np.ndarray


DisplayFn = Callable[[np.ndarray], np.ndarray]  # (..., 3) L -> (..., 3) display, 0..255 float
PageFn = Callable[[int], tuple[np.ndarray, np.ndarray]]  # p -> (L (H, W, 3), owner (H, W))
#: chart c -> (L of its rectangle (h, w, 3) float32, (h, w) bool: the texels its faces own)
TexelsFn = Callable[[int], tuple[np.ndarray, np.ndarray]]


def chart_texels(layout: Layout, lum: np.ndarray, owner: np.ndarray, c: int
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Chart ``c``'s rectangle of a page: (a view of L, the mask of the texels its faces
    own)."""
    x, y, w, h = (int(v) for v in layout.chart_rect[c])
    sub_o = owner[y:y + h, x:x + w]
    mask = sub_o >= 0
    mask[mask] = layout.face_chart[sub_o[mask]] == c
    return lum[y:y + h, x:x + w], mask


def candidates(layout: Layout, charts: Charts) -> np.ndarray:
    """The charts :func:`decide` examines (untextured representatives), in page order."""
    n = charts.count
    cand = np.nonzero(~charts.textured & (layout.chart_rep == np.arange(n)))[0]
    return cand[np.argsort(layout.chart_page[cand], kind="stable")]


def page_texels(layout: Layout, pages: PageFn) -> TexelsFn:
    """Charts' texels read from their pages, the last page read kept (callers go in page
    order)."""
    last: list = [None, None]

    def texels(c: int):
        p = int(layout.chart_page[c])
        if last[0] != p:
            last[0], last[1] = p, pages(p)
        return chart_texels(layout, *last[1], c)

    return texels


class ChartStore:
    """Minimisation's float texels between the passes: each candidate chart's rectangle of
    L and its mask, copied out of its page as pass 1 bakes it, while the bake's shared
    page budget lasts (:class:`gpubake.pagestore.Budget`); a chart not kept is read from
    its page again (``pages``: the page store -- kept, spilled or drawn again).

    ``put`` runs on the bake's worker thread (pages in order), ``texels`` after pass 1.
    """

    def __init__(self, budget, layout: Layout, charts: np.ndarray, pages: PageFn) -> None:
        self.budget = budget
        self.layout = layout
        cp = layout.chart_page[charts]
        self._by_page = {int(p): charts[cp == p] for p in np.unique(cp)}
        self._mem: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._bytes = 0
        self._pages = pages
        self._read = page_texels(layout, pages)
        self.kept = 0  # charts held in memory
        self.not_kept = 0  # charts read from their page again when asked for

    def put(self, p: int, lum: np.ndarray, owner: np.ndarray) -> None:
        for c in self._by_page.get(p, ()):
            sub, mask = chart_texels(self.layout, lum, owner, int(c))
            nbytes = sub.shape[0] * sub.shape[1] * 13  # float32 RGB + bool
            if nbytes <= self.budget.left:
                self.budget.left -= nbytes
                self._bytes += nbytes
                self._mem[int(c)] = (np.array(sub, np.float32), mask)
                self.kept += 1
            else:
                self.not_kept += 1

    def texels(self, c: int) -> tuple[np.ndarray, np.ndarray]:
        kept = self._mem.get(int(c))
        return kept if kept is not None else self._read(int(c))

    def close(self) -> None:
        """Forget every chart (the memory goes back to the budget) and the page last read
        for the charts not kept (a 64 MB page held past its store's life otherwise)."""
        self._mem.clear()
        self.budget.left += self._bytes
        self._bytes = 0
        self._read = page_texels(self.layout, self._pages)


def _predict(d: np.ndarray, mask: np.ndarray, k: int) -> float:
    """Max |bilinear reconstruction of k x k block means - d| over the chart's texels."""
    from .post import fill_gutter

    h, w = mask.shape
    hb, wb = -(-h // k), -(-w // k)
    pad = np.zeros((hb * k, wb * k, d.shape[2]))
    m = np.zeros((hb * k, wb * k))
    pad[:h, :w] = np.where(mask[..., None], d, 0)
    m[:h, :w] = mask
    sums = pad.reshape(hb, k, wb, k, -1).sum(axis=(1, 3))
    cnt = m.reshape(hb, k, wb, k).sum(axis=(1, 3))
    cov = cnt > 0
    low = np.divide(sums, cnt[..., None], out=np.zeros_like(sums), where=cov[..., None])
    if not cov.all():
        low = fill_gutter(low.astype(np.float32), cov).astype(np.float64)
    # bilinear lookup of the low-res chart at the full-res texel centres (the lookup
    # positions depend on the column and the row alone: the separable form)
    rec = _bilinear_grid(low, (np.arange(w) + 0.5) / k - 0.5, (np.arange(h) + 0.5) / k - 0.5)
    return float(np.abs(rec - d)[mask].max(initial=0.0))


def _bilinear(img: np.ndarray, fx: np.ndarray, fy: np.ndarray) -> np.ndarray:
    """Bilinear lookup of (H, W, C) ``img`` at texel coordinates (fx, fy) (texel (i, j)
    at (i, j)), clamped to the edge like a viewer's clamp-to-edge sampler: (N, C)."""
    h, w = img.shape[:2]
    x0 = np.clip(np.floor(fx), 0, w - 1).astype(int)
    y0 = np.clip(np.floor(fy), 0, h - 1).astype(int)
    x1 = np.minimum(x0 + 1, w - 1)
    y1 = np.minimum(y0 + 1, h - 1)
    tx = np.clip(fx - x0, 0, 1)[:, None]
    ty = np.clip(fy - y0, 0, 1)[:, None]
    return ((1 - ty) * ((1 - tx) * img[y0, x0] + tx * img[y0, x1])
            + ty * ((1 - tx) * img[y1, x0] + tx * img[y1, x1]))


def _bilinear_grid(img: np.ndarray, fx: np.ndarray, fy: np.ndarray) -> np.ndarray:
    """:func:`_bilinear` at every (fy[j], fx[i]) of a grid: (len(fy), len(fx), C), bit
    for bit its values there (the same float64 operations in the same order: the
    columns' two taps first, for every row of ``img``, then the rows')."""
    h, w = img.shape[:2]
    x0 = np.clip(np.floor(fx), 0, w - 1).astype(int)
    y0 = np.clip(np.floor(fy), 0, h - 1).astype(int)
    x1 = np.minimum(x0 + 1, w - 1)
    y1 = np.minimum(y0 + 1, h - 1)
    tx = np.clip(fx - x0, 0, 1)[None, :, None]
    ty = np.clip(fy - y0, 0, 1)[:, None, None]
    cols = (1 - tx) * img[:, x0] + tx * img[:, x1]  # (h, len(fx), C)
    return (1 - ty) * cols[y0] + ty * cols[y1]


def decide(layout: Layout, charts: Charts, texels: TexelsFn, display: DisplayFn,
           opts: MinimiseOptions, smooth: bool = True) -> Decision:
    """Choose per-chart density factors from the full-density bake.

    texels(c) -> chart c's texels in the full-density bake (:data:`TexelsFn`; asked for
    the :func:`candidates` in their order: :func:`page_texels` of the pages, or a
    :class:`ChartStore`); display(L) -> display values in 8-bit steps (floats, before
    dither).
    """
    n = charts.count
    scale = np.ones(n)
    constant = np.zeros(n, bool)
    predicted = np.zeros(n)
    for c in candidates(layout, charts):
        sub, mask = texels(int(c))
        if not mask.any():
            constant[c] = True
            continue
        d = display(sub)
        vals = d[mask]
        spread = float(np.abs(vals - vals.mean(axis=0)).max())
        if spread <= opts.max_error:
            constant[c] = True
            predicted[c] = spread
            continue
        if not smooth:
            continue
        k = 2
        while k <= opts.max_factor and min(mask.shape) >= 2 * k:
            e = _predict(d, mask, k)
            if e > opts.max_error:
                break
            scale[c] = 1.0 / k
            predicted[c] = e
            k *= 2
    # duplicates follow their representative
    scale = scale[layout.chart_rep]
    constant = constant[layout.chart_rep]
    return Decision(scale=scale, constant=constant, predicted=predicted[layout.chart_rep])


def verify(full: Layout, final: Layout, charts: Charts, full_texels: TexelsFn,
           final_pages: PageFn, display: DisplayFn) -> np.ndarray:
    """(C,) max error (8-bit steps) of every chart of ``final`` against ``full``: the final
    chart's display values, gutter-filled, looked up bilinearly at each full-density
    texel centre of the chart (mapped through the chart's own scaling).

    full_texels(c): the chart's texels in the full bake (as :func:`decide` reads them);
    final_pages(p): the final bake's pages."""
    from .post import fill_gutter

    n = charts.count
    err = np.zeros(n)
    changed = np.nonzero((final.chart_scale < 1) | final.chart_constant)[0]
    changed = changed[final.chart_rep[changed] == changed]
    # the final pages in order (each read once), the full texels in their page order
    changed = changed[np.lexsort((full.chart_page[changed], final.chart_page[changed]))]
    final_texels = page_texels(final, final_pages)
    for c in changed:
        sub_f, m_f = full_texels(int(c))
        sub_n, m_n = final_texels(int(c))
        if not m_f.any():
            continue
        d_f = display(sub_f)
        d_n = display(fill_gutter(np.array(sub_n, np.float32), m_n, inplace=True)
                      if m_n.any() else sub_n)
        ii, jj = np.arange(m_f.shape[1]), np.arange(m_f.shape[0])  # separable lookups
        if final.chart_constant[c]:
            big = max(float(charts.ext[c].max()), 1e-30)
            fx = 1.0 + (ii + 0.5) * 2.0 / big - 0.5
            fy = 1.0 + (jj + 0.5) * 2.0 / big - 0.5
        else:
            s = float(final.chart_scale[c])
            fx = (ii + 0.5) * s - 0.5
            fy = (jj + 0.5) * s - 0.5
        rec = _bilinear_grid(d_n, fx, fy)
        err[c] = float(np.abs(rec - d_f)[m_f].max())
    return err[final.chart_rep]
