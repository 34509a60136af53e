"""Tests of gpubake.pack: geometry invariants, determinism, density, scale."""

from __future__ import annotations

import numpy as np
import pytest

from gpubake.pack import MULTI_ORDER_MAX, Packing, max_content_size, pack_rects, utilisation


def chart_sizes(n: int, seed: int = 0, big: int = 1024) -> tuple[np.ndarray, np.ndarray]:
    """Sizes drawn like real charts: 90 % small (4-64), 9 % medium (64-256),
    1 % large (256-``big``), log-uniform, independent width and height."""
    rng = np.random.default_rng(seed)
    u = rng.random(n)
    lo = np.where(u < 0.90, 4, np.where(u < 0.99, 64, 256))
    hi = np.minimum(np.where(u < 0.90, 64, np.where(u < 0.99, 256, big)), big)
    lo = np.minimum(lo, hi)

    def draw():
        return np.exp(rng.uniform(np.log(lo), np.log(hi + 1))).astype(np.int64)

    return np.clip(draw(), 1, big), np.clip(draw(), 1, big)


def cells(w, h, page_size, padding, align):
    """The cell problem pack_rects solves: cell sizes and region size in texels."""
    m = -(-padding // align) * align
    region = (page_size + padding - m) // align * align
    cw = -(-(np.asarray(w) + 2 * padding) // align) * align
    ch = -(-(np.asarray(h) + 2 * padding) // align) * align
    return cw, ch, region


def check_packing(pk: Packing, w, h, page_size: int, overlap_pages=None) -> None:
    """Every documented invariant of a Packing."""
    w = np.asarray(w)
    h = np.asarray(h)
    n = w.shape[0]
    p, a = pk.padding, pk.align
    assert pk.page.shape == pk.x.shape == pk.y.shape == (n,)
    assert pk.page.dtype == pk.x.dtype == pk.y.dtype == np.int32
    assert pk.page_sizes.shape == (pk.page_count, 2) and pk.page_sizes.dtype == np.int32
    np.testing.assert_array_equal(pk.w, w)
    np.testing.assert_array_equal(pk.h, h)
    if n == 0:
        assert pk.page_count == 0
        return
    assert pk.page.min() == 0 and pk.page.max() == pk.page_count - 1
    # no empty page
    assert np.all(np.bincount(pk.page, minlength=pk.page_count) > 0)
    # all but the last page are full size; the last one is a power of two if shrunk
    assert np.all(pk.page_sizes[:-1] == page_size)
    lw, lh = (int(v) for v in pk.page_sizes[-1])
    if (lw, lh) != (page_size, page_size):
        assert lw & (lw - 1) == 0 and lh & (lh - 1) == 0 and lw * lh < page_size**2
    # alignment of the content origin
    assert np.all(pk.x % a == 0) and np.all(pk.y % a == 0)
    # >= padding to every page border
    pw = pk.page_sizes[pk.page, 0]
    ph = pk.page_sizes[pk.page, 1]
    assert np.all(pk.x >= p) and np.all(pk.y >= p)
    assert np.all(pk.x + w + p <= pw) and np.all(pk.y + h + p <= ph)
    # used area
    np.testing.assert_array_equal(pk.used_area, np.bincount(pk.page, weights=w * h).astype(int))
    # gutter rectangles pairwise disjoint on every page (2D difference array)
    g = pk.gutter_rects().astype(np.int64)
    pages = range(pk.page_count) if overlap_pages is None else overlap_pages
    for q in pages:
        sel = np.flatnonzero(pk.page == q)
        W, H = (int(v) for v in pk.page_sizes[q])
        x0, y0 = g[sel, 0], g[sel, 1]
        x1, y1 = x0 + g[sel, 2], y0 + g[sel, 3]
        d = np.zeros((H + 1, W + 1), np.int32)
        np.add.at(d, (y0, x0), 1)
        np.add.at(d, (y0, x1), -1)
        np.add.at(d, (y1, x0), -1)
        np.add.at(d, (y1, x1), 1)
        count = d.cumsum(axis=0).cumsum(axis=1)
        assert count.max() <= 1, f"gutter rectangles overlap on page {q}"
        assert int(count.sum()) == int((g[sel, 2] * g[sel, 3]).sum())


@pytest.mark.parametrize(
    "padding,align", [(0, 1), (1, 1), (2, 4), (3, 4), (4, 4), (4, 8), (8, 4), (8, 16), (5, 3)]
)
def test_invariants(padding, align):
    w, h = chart_sizes(600, seed=padding * 31 + align, big=300)
    pk = pack_rects(w, h, 512, padding, align)
    check_packing(pk, w, h, 512)
    assert pk.padding == padding and pk.align == align


def test_contents_are_two_paddings_apart():
    """Direct check of the separation between contents (not via gutter rects)."""
    w, h = chart_sizes(300, seed=5, big=200)
    p = 3
    pk = pack_rects(w, h, 512, p, 4)
    for q in range(pk.page_count):
        s = np.flatnonzero(pk.page == q)
        x0, y0 = pk.x[s].astype(int), pk.y[s].astype(int)
        x1, y1 = x0 + w[s], y0 + h[s]
        gap_x = np.maximum(x0[:, None] - x1[None, :], x0[None, :] - x1[:, None])
        gap_y = np.maximum(y0[:, None] - y1[None, :], y0[None, :] - y1[:, None])
        gap = np.maximum(gap_x, gap_y)
        np.fill_diagonal(gap, 10**9)
        assert gap.min() >= 2 * p


def test_identical_and_extreme_sizes():
    # many identical rects (the batched paths) plus page-sized ones
    big = max_content_size(256, 2, 4)
    assert big == 248
    w = np.array([big, 1, 1, big] + [12] * 700 + [5] * 300 + [big, 3])
    h = np.array([big, big, 1, 7] + [12] * 700 + [9] * 300 + [1, big])
    pk = pack_rects(w, h, 256, 2, 4)
    check_packing(pk, w, h, 256)
    pk1 = pack_rects([big], [big], 256, 2, 4)
    assert pk1.page_count == 1 and tuple(pk1.page_sizes[0]) == (256, 256)


def test_too_large_raises_with_index():
    limit = max_content_size(1024, 4, 8)
    pack_rects([10, limit], [limit, 10], 1024, 4, 8)  # fits exactly
    with pytest.raises(ValueError, match=r"rect 2 "):
        pack_rects([10, 20, limit + 1, 5], [10, 20, 30, 5], 1024, 4, 8)
    with pytest.raises(ValueError, match=r"rect 1 "):
        pack_rects([10, 20], [10, limit + 1], 1024, 4, 8)


def test_bad_arguments():
    with pytest.raises(ValueError):
        pack_rects([0, 3], [3, 3], 256, 2)
    with pytest.raises(ValueError):
        pack_rects([3, 3], [3], 256, 2)
    with pytest.raises(ValueError):
        pack_rects([2.5], [3], 256, 2)
    with pytest.raises(ValueError):
        pack_rects([3], [3], 256, -1)
    with pytest.raises(ValueError):
        pack_rects([3], [3], 256, 2, align=0)


def test_empty_input():
    pk = pack_rects(np.zeros(0, int), np.zeros(0, int), 2048, 4)
    assert pk.page_count == 0 and pk.page_sizes.shape == (0, 2)
    assert pk.page.shape == (0,) and utilisation(pk) == 0.0


def test_deterministic():
    w, h = chart_sizes(1000, seed=11, big=300)
    a = pack_rects(w, h, 512, 2, 4)
    b = pack_rects(w.copy(), h.copy(), 512, 2, 4)
    for f in ("page", "x", "y", "page_sizes", "used_area"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    # bigger than MULTI_ORDER_MAX takes the single-order path
    w, h = chart_sizes(MULTI_ORDER_MAX + 1, seed=12)
    a = pack_rects(w, h, 2048, 2, 4)
    b = pack_rects(w, h, 2048, 2, 4)
    for f in ("page", "x", "y", "page_sizes"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))


def test_result_is_immutable():
    pk = pack_rects([5, 6], [7, 8], 64, 1)
    with pytest.raises(ValueError):
        pk.x[0] = 3
    with pytest.raises(AttributeError):
        pk.page_count = 3  # type: ignore[misc]


def test_shrink_last():
    w, h = chart_sizes(40, seed=3, big=100)
    pk = pack_rects(w, h, 2048, 2, 4)
    assert pk.page_count == 1
    lw, lh = (int(v) for v in pk.page_sizes[0])
    assert lw * lh <= 512 * 512  # 40 small charts need far less than a full page
    check_packing(pk, w, h, 2048)
    sq = pack_rects(w, h, 2048, 2, 4, last_square=True)
    assert sq.page_sizes[0, 0] == sq.page_sizes[0, 1]
    assert sq.page_sizes[0, 0] * sq.page_sizes[0, 1] >= lw * lh
    check_packing(sq, w, h, 2048)
    full = pack_rects(w, h, 2048, 2, 4, shrink_last=False)
    assert tuple(full.page_sizes[0]) == (2048, 2048)
    assert utilisation(pk) > utilisation(full)
    # a single tiny chart gets a tiny page
    one = pack_rects([3], [5], 2048, 2, 4)
    assert tuple(one.page_sizes[0]) == (16, 16)
    check_packing(one, [3], [5], 2048)


def test_shrink_only_touches_last_page():
    w, h = chart_sizes(1200, seed=8, big=200)
    a = pack_rects(w, h, 512, 2, 4)
    b = pack_rects(w, h, 512, 2, 4, shrink_last=False)
    assert a.page_count == b.page_count > 1
    keep = a.page < a.page_count - 1
    np.testing.assert_array_equal(a.page, b.page)
    np.testing.assert_array_equal(a.x[keep], b.x[keep])
    np.testing.assert_array_equal(a.y[keep], b.y[keep])
    check_packing(a, w, h, 512)


def test_utilisation():
    pk = pack_rects([10, 20, 30], [10, 20, 30], 64, 1, 1)
    per = utilisation(pk, per_page=True)
    assert per.shape == (pk.page_count,)
    areas = pk.page_sizes[:, 0] * pk.page_sizes[:, 1]
    np.testing.assert_allclose(per, pk.used_area / areas)
    assert utilisation(pk) == pytest.approx(1400 / areas.sum())


def test_density_near_lower_bound():
    """All pages but the last are nearly full of cells (padding included)."""
    w, h = chart_sizes(MULTI_ORDER_MAX + 1000, seed=21, big=512)
    pk = pack_rects(w, h, 1024, 2, 4, shrink_last=False)
    cw, ch, region = cells(w, h, 1024, 2, 4)
    cell_area = np.bincount(pk.page, weights=cw * ch)
    fill = cell_area[:-1] / region**2
    assert fill.min() > 0.97, fill
    assert pk.page_count <= int(np.ceil((cw * ch).sum() / region**2)) + 1


@pytest.mark.parametrize("seed,page_size,big", [(1, 512, 256), (2, 512, 256), (0, 1024, 512)])
def test_density_vs_rectpack(seed, page_size, big):
    """Same cell problem given to rectpack (offline, best-fit bins, no rotation):
    pack_rects never needs more pages than rectpack's best of Guillotine-BSSF-SAS
    and MaxRects-BSSF, and its first pages are as full."""
    rp = pytest.importorskip("rectpack")
    w, h = chart_sizes(500, seed=seed, big=big)
    p, a = 2, 4
    pk = pack_rects(w, h, page_size, p, a, shrink_last=False)
    check_packing(pk, w, h, page_size)
    cw, ch, region = cells(w, h, page_size, p, a)
    best = None  # (pages, -fill of its full pages, fill per page) of the better rectpack
    for algo in (rp.GuillotineBssfSas, rp.MaxRectsBssf):
        packer = rp.newPacker(
            mode=rp.PackingMode.Offline,
            bin_algo=rp.PackingBin.BFF,
            pack_algo=algo,
            sort_algo=rp.SORT_AREA,
            rotation=False,
        )
        for i, (a_, b_) in enumerate(zip(cw.tolist(), ch.tolist())):
            packer.add_rect(a_, b_, i)
        packer.add_bin(region, region, count=float("inf"))
        packer.pack()
        assert sum(len(b) for b in packer) == len(w)
        fill = np.array([sum(r.width * r.height for r in b) for b in packer]) / region**2
        cand = (len(fill), -fill[:-1].mean(), fill)
        best = cand if best is None or cand[:2] < best[:2] else best
    npages, _, rp_fill = best
    assert pk.page_count <= npages
    # "as full": the full pages (all but the last) hold as much of the cells as rectpack's
    # do -- on average and page by page -- to 0.5 % of a page (measured: within 0.25 %;
    # pages ours fill less on some seeds, more on others)
    fill = np.bincount(pk.page, weights=cw * ch, minlength=pk.page_count) / region**2
    assert fill[:-1].mean() >= rp_fill[:-1].mean() - 0.005, (fill, rp_fill)
    assert fill[:-1].min() >= rp_fill[:-1].min() - 0.005, (fill, rp_fill)


def test_100k_rects(monkeypatch):
    """100,000 rectangles: valid, near the area bound, and the work stays linear-ish --
    counted, not timed (a loaded 2-core machine; the time is bench/bench_pack.py's, < 3 s
    here): one packing pass (one sort order above MULTI_ORDER_MAX), each page offering
    each still unplaced size group at most once, and cells placed in runs of equal cells
    (skyline / waste-map calls), not one at a time."""
    import gpubake.pack as P

    calls = {"place": 0, "runs": 0}
    passes: list[int] = []  # cells of each packing pass

    def counted(key, fn):
        def wrapper(*args, **kwargs):
            calls[key] += 1
            return fn(*args, **kwargs)

        return wrapper

    def pack_cells(cw, *args):
        passes.append(cw.shape[0])
        return real_pack(cw, *args)

    real_pack = P._pack_cells
    monkeypatch.setattr(P, "_pack_cells", pack_cells)
    monkeypatch.setattr(P._Page, "place", counted("place", P._Page.place))
    monkeypatch.setattr(P._Page, "_sky_place", counted("runs", P._Page._sky_place))
    monkeypatch.setattr(P._Page, "_take_free", counted("runs", P._Page._take_free))
    n = 100_000
    w, h = chart_sizes(n, seed=7)
    pk = pack_rects(w, h, 2048, 2, 4)
    q = pk.page_count
    cw, ch, region = cells(w, h, 2048, 2, 4)
    groups = len(set(zip((cw // 4).tolist(), (ch // 4).tolist())))  # equal cells (grid units)
    # measured: 1 pass, 277,139 place calls (bound 131 pages x 3,404 groups = 445,924),
    # 8,945 runs for 100,000 cells; shrinking the last page may re-pack only its cells
    assert passes[0] == n and set(passes[1:]) <= {int((pk.page == q - 1).sum())}, passes
    assert calls["place"] <= groups * q, (calls, groups, q)
    assert calls["runs"] <= n // 4, calls
    check_packing(pk, w, h, 2048, overlap_pages=sorted({0, q // 2, q - 2, q - 1}))
    assert q <= int(np.ceil((cw * ch).sum() / region**2)) + 1
