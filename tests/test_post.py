"""Tests of gpubake.post: gutter guarantee (bilinear + box mips), sRGB, 8-bit."""

from __future__ import annotations

import numpy as np
import pytest

from gpubake.pack import pack_rects
from gpubake.post import (
    BAYER8,
    dither_to_uint8,
    downsample_box,
    fill_gutter,
    quantize_uint8,
    ring_sources,
    srgb_decode,
    srgb_encode,
)

# (padding, align, K): box-mip levels 1..K are guaranteed clean (module docstring)
CONFIGS = [(1, 2, 1), (2, 4, 2), (3, 4, 2), (4, 4, 2), (4, 8, 3), (8, 16, 4)]


def make_pages(padding, align, partial, seed=0, n=45, page_size=256):
    """Pages of constant-colour charts placed by pack_rects.

    Charts 0, 10, 20, ... are black, chart 1 white, the others random colours.  With
    ``partial`` a chart covers only the lower-left triangle of its rectangle.
    Uncovered texels hold NaN (they must be ignored).  Yields per page:
    (img, covered, chart_id, charts) with charts = [(id, x, y, w, h, colour)].
    """
    rng = np.random.default_rng(seed)
    w = rng.integers(1, 41, n)
    h = rng.integers(1, 41, n)
    w[:3], h[:3] = (1, 2, 40), (1, 40, 2)  # tiny and thin charts
    colours = rng.random((n, 3)).astype(np.float32)
    colours[::10] = 0.0
    colours[1] = 1.0
    pk = pack_rects(w, h, page_size, padding, align, shrink_last=False)
    for q in range(pk.page_count):
        H, W = int(pk.page_sizes[q, 1]), int(pk.page_sizes[q, 0])
        img = np.full((H, W, 3), np.nan, np.float32)
        covered = np.zeros((H, W), bool)
        chart_id = np.full((H, W), -1, np.int32)
        charts = []
        for i in np.flatnonzero(pk.page == q).tolist():
            x, y, cw, ch = int(pk.x[i]), int(pk.y[i]), int(w[i]), int(h[i])
            jj, ii = np.mgrid[0:ch, 0:cw]
            mask = (ii * ch <= jj * cw) if partial else np.ones((ch, cw), bool)
            sub = covered[y : y + ch, x : x + cw]
            sub |= mask
            img[y : y + ch, x : x + cw][mask] = colours[i]
            chart_id[y : y + ch, x : x + cw][mask] = i
            charts.append((i, x, y, cw, ch, colours[i]))
        yield img, covered, chart_id, charts


def bilinear(img, u, v):
    """GL_LINEAR lookup at page texel coordinates (u, v), clamp-to-edge."""
    H, W = img.shape[:2]
    x = np.asarray(u, np.float64) - 0.5
    y = np.asarray(v, np.float64) - 0.5
    x0 = np.floor(x).astype(int)
    y0 = np.floor(y).astype(int)
    fx = (x - x0)[:, None]
    fy = (y - y0)[:, None]

    def at(yy, xx):
        return img[np.clip(yy, 0, H - 1), np.clip(xx, 0, W - 1)].astype(np.float64)

    top = at(y0, x0) * (1 - fx) + at(y0, x0 + 1) * fx
    bot = at(y0 + 1, x0) * (1 - fx) + at(y0 + 1, x0 + 1) * fx
    return top * (1 - fy) + bot * fy


def lookup_points(covered_sub, x, y):
    """Points within half a texel of the covered texels of a chart: the corners,
    edge midpoints and centre of every covered texel's square grown by 0.5."""
    jj, ii = np.nonzero(covered_sub)
    offs = np.array([-0.5, 0.0, 0.5, 1.0, 1.5])
    du, dv = np.meshgrid(offs, offs)
    u = (x + ii)[:, None] + du.ravel()[None, :]
    v = (y + jj)[:, None] + dv.ravel()[None, :]
    return u.ravel(), v.ravel()


def bilinear_at_level(mips, k, u, v):
    """Bilinear lookup in mip level k at level-0 texel coordinates (u, v)."""
    return bilinear(mips[k], np.asarray(u) / 2**k, np.asarray(v) / 2**k)


def chart_mask(covered, chart_id, i, x, y, w, h):
    return covered[y : y + h, x : x + w] & (chart_id[y : y + h, x : x + w] == i)


@pytest.mark.parametrize("partial", [False, True], ids=["full", "triangle"])
@pytest.mark.parametrize("padding,align,K", CONFIGS)
def test_gutter_guarantee(padding, align, K, partial):
    use_ids = partial  # the guarantee holds with and without chart_id
    for img, covered, chart_id, charts in make_pages(padding, align, partial, seed=padding):
        filled = fill_gutter(img, covered, chart_id if use_ids else None)
        assert filled.dtype == np.float32 and filled.shape == img.shape
        assert np.all(np.isfinite(filled))
        # covered texels untouched, black ones included (bit for bit)
        np.testing.assert_array_equal(filled[covered], img[covered])
        if any(i % 10 == 0 for i, *_ in charts):
            assert np.any(np.all(filled[covered] == 0.0, axis=-1))

        mips = [filled.astype(np.float64)]
        for _ in range(K):
            mips.append(downsample_box(mips[-1]))
        sample_levels = [k for k in range(1, K + 1) if 1.5 * 2**k <= padding]

        for i, x, y, w, h, colour in charts:
            cov = chart_mask(covered, chart_id, i, x, y, w, h)
            # (a) bilinear lookups within half a texel of the chart: only its colour
            u, v = lookup_points(cov, x, y)
            got = bilinear(filled, u, v)
            np.testing.assert_allclose(got, np.broadcast_to(colour, got.shape), atol=1e-6)
            # (a') the same lookups in mip level k, for 1.5 * 2^k <= padding
            for k in sample_levels:
                got = bilinear_at_level(mips, k, u, v)
                np.testing.assert_allclose(
                    got,
                    np.broadcast_to(colour, got.shape),
                    atol=1e-6,
                    err_msg=f"chart {i} bleeds in bilinear lookups at mip level {k}",
                )
            # (b) box-filtered mip levels 1..K: blocks holding chart texels are pure
            jj, ii = np.nonzero(cov)
            for k in range(1, K + 1):
                by, bx = (y + jj) >> k, (x + ii) >> k
                blocks = mips[k][by, bx]
                np.testing.assert_allclose(
                    blocks,
                    np.broadcast_to(colour, blocks.shape),
                    atol=1e-6,
                    err_msg=f"chart {i} bleeds at mip level {k}",
                )


def test_gutter_ring_is_exact_copy_of_own_chart():
    """Every texel within `padding` (chessboard) of a chart holds exactly its colour."""
    p = 4
    for img, covered, chart_id, charts in make_pages(p, 8, partial=False, seed=3):
        filled, src = fill_gutter(img, covered, chart_id, return_chart=True)
        H, W = covered.shape
        for i, x, y, w, h, colour in charts:
            ring = filled[max(0, y - p) : y + h + p, max(0, x - p) : x + w + p]
            assert np.all(ring == colour)
            assert np.all(src[max(0, y - p) : y + h + p, max(0, x - p) : x + w + p] == i)


def test_harness_detects_bleeding():
    """Negative control: pure push-pull (rings=0) mixes charts at their edges, and
    the bilinear check used above notices it."""
    bled = 0
    for img, covered, _, charts in make_pages(2, 4, partial=False, seed=1):
        filled = fill_gutter(img, covered, rings=0)
        assert np.all(np.isfinite(filled))
        for _, x, y, w, h, colour in charts:
            u, v = lookup_points(np.ones((h, w), bool), x, y)
            got = bilinear(filled, u, v)
            bled += not np.allclose(got, colour, atol=1e-6)
    assert bled > 0


def test_fill_everything_and_smooth_far_from_charts():
    H = W = 128
    img = np.zeros((H, W, 1), np.float32)
    covered = np.zeros((H, W), bool)
    covered[10:20, 10:20] = True
    img[10:20, 10:20] = 1.0
    covered[100:120, 90:120] = True
    img[100:120, 90:120] = 0.0
    covered[10:14, 110:126] = True
    img[10:14, 110:126] = 0.5
    out = fill_gutter(img, covered, rings=4)
    assert np.all(np.isfinite(out))
    assert out.min() >= 0.0 and out.max() <= 1.0
    np.testing.assert_array_equal(out[covered], img[covered])
    # beyond the dilated rings the push-pull fill varies slowly
    from scipy import ndimage

    far = ndimage.distance_transform_cdt(~covered, metric="chessboard") > 6
    dx = np.abs(np.diff(out[:, :, 0], axis=1))[far[:, 1:] & far[:, :-1]]
    dy = np.abs(np.diff(out[:, :, 0], axis=0))[far[1:, :] & far[:-1, :]]
    assert max(dx.max(), dy.max()) < 0.1


def test_fill_straight_edges_clamp():
    """Gutter texels beyond a straight edge repeat the edge texel (clamp-to-edge)."""
    H, W = 40, 40
    img = np.zeros((H, W, 3), np.float32)
    covered = np.zeros((H, W), bool)
    covered[10:30, 12:28] = True
    ramp = np.linspace(0, 1, 16, dtype=np.float32)
    img[10:30, 12:28] = ramp[None, :, None]
    out = fill_gutter(img, covered)
    for d in range(1, 6):
        np.testing.assert_array_equal(out[10 - d, 12:28], img[10, 12:28])
        np.testing.assert_array_equal(out[29 + d, 12:28], img[29, 12:28])
    np.testing.assert_array_equal(out[10:30, 7:12], np.repeat(img[10:30, 12:13], 5, axis=1))
    np.testing.assert_array_equal(out[5, 7], img[10, 12])  # corner region: corner texel


def test_fill_edge_cases():
    img = np.random.default_rng(0).random((8, 9, 2)).astype(np.float32)
    none = fill_gutter(img, np.zeros((8, 9), bool))
    assert np.all(none == 0.0)
    allc = fill_gutter(img, np.ones((8, 9), bool))
    np.testing.assert_array_equal(allc, img)
    # 2-D images, odd sizes, a single covered texel
    cov = np.zeros((7, 5), bool)
    cov[3, 2] = True
    g = np.full((7, 5), np.nan, np.float32)
    g[3, 2] = 0.25
    out = fill_gutter(g, cov, rings=1)
    assert out.shape == (7, 5)
    assert np.all(out[2:5, 1:4] == np.float32(0.25))
    np.testing.assert_allclose(out, 0.25, rtol=1e-6)
    out2 = fill_gutter(g, cov, rings=0)
    np.testing.assert_allclose(out2, 0.25, rtol=1e-6)
    with pytest.raises(ValueError):
        fill_gutter(img, np.ones((8, 8), bool))
    with pytest.raises(ValueError):
        fill_gutter(img, np.ones((8, 9), bool), np.full((8, 9), -1))  # covered without chart


@pytest.mark.parametrize("seed", range(6))
def test_ring_sources_match_chessboard_distance(seed):
    """Rings are the chessboard distance transform (scipy's, as the oracle), and
    every ring texel's source is a covered texel exactly that far away."""
    from scipy import ndimage

    rng = np.random.default_rng(seed)
    H, W = int(rng.integers(1, 90)), int(rng.integers(1, 90))
    covered = rng.random((H, W)) < [0.002, 0.01, 0.05, 0.3, 0.7, 0.95][seed]
    covered[rng.integers(H), rng.integers(W)] = True
    rings = int(rng.integers(1, 20))
    t, s, far = ring_sources(covered, rings)
    dist = ndimage.distance_transform_cdt(~covered, metric="chessboard")
    zone = ~covered & (dist <= rings)
    np.testing.assert_array_equal(np.sort(t), np.flatnonzero(zone))
    np.testing.assert_array_equal(far, ~covered & (dist > rings))
    assert np.all(covered.ravel()[s])
    ty, tx = np.divmod(t, W)
    sy, sx = np.divmod(s, W)
    np.testing.assert_array_equal(np.maximum(abs(ty - sy), abs(tx - sx)), dist.ravel()[t])
    with pytest.raises(ValueError):
        ring_sources(covered, 0)


def test_push_pull_far_texels_smooth_and_bounded():
    """Texels beyond the rings (push-pull from a coarse base level) stay inside the
    range of the covered values and vary slowly, for every base level."""
    from scipy import ndimage

    rng = np.random.default_rng(5)
    H, W = 150, 97  # not multiples of any block size
    covered = np.zeros((H, W), bool)
    img = np.full((H, W, 2), np.nan, np.float32)
    for _ in range(6):
        y, x = rng.integers(0, H - 8), rng.integers(0, W - 8)
        covered[y : y + 8, x : x + 8] = True
        img[y : y + 8, x : x + 8] = rng.random(2)
    lo = np.nanmin(img[covered], axis=0)
    hi = np.nanmax(img[covered], axis=0)
    for rings in (1, 3, 7, 16, 40):
        out = fill_gutter(img, covered, rings=rings)
        assert np.all(np.isfinite(out))
        assert np.all(out >= lo - 1e-6) and np.all(out <= hi + 1e-6)
        far = ndimage.distance_transform_cdt(~covered, metric="chessboard") > rings + 2
        dx = np.abs(np.diff(out, axis=1))[far[:, 1:] & far[:, :-1]]
        dy = np.abs(np.diff(out, axis=0))[far[1:, :] & far[:-1, :]]
        if dx.size and dy.size:
            assert max(dx.max(), dy.max()) < 0.2


def test_fill_deterministic():
    for img, covered, chart_id, _ in make_pages(2, 4, partial=True, seed=9):
        a = fill_gutter(img, covered, chart_id)
        b = fill_gutter(img.copy(), covered.copy(), chart_id.copy())
        assert a.tobytes() == b.tobytes()
        c = fill_gutter(np.where(covered[:, :, None], img, 123.0), covered, chart_id)
        assert a.tobytes() == c.tobytes()  # uncovered input values are ignored


def test_fill_inplace_rgba_same_bytes_as_a_copy():
    """The write pass fills the page store's RGBA array in place (``channels=3``): RGB
    byte-identical to filling a copy of RGB; ring texels carry their source's alpha;
    push-pull texels get alpha 0; covered texels are untouched."""
    for img, covered, _, _ in make_pages(2, 4, partial=True, seed=4):
        img = img.astype(np.float32)
        want = fill_gutter(img, covered)
        # owner ids as int32 bits in alpha, as a page store keeps them (-1: a NaN pattern)
        alpha = np.random.default_rng(1).integers(-1, 9, covered.shape).astype(
            np.int32).view(np.float32)
        rgba = np.concatenate([img, alpha[:, :, None]], axis=2)
        out = fill_gutter(rgba, covered, inplace=True, channels=3)
        assert out is rgba
        assert rgba[:, :, :3].tobytes() == want.tobytes()
        t, s, far = ring_sources(covered, 16)
        bits, abits = rgba[:, :, 3].view(np.int32), alpha.view(np.int32)
        np.testing.assert_array_equal(bits.ravel()[t], abits.ravel()[s])
        np.testing.assert_array_equal(bits[covered], abits[covered])
        assert (bits[far] == 0).all()
        same = img.copy()
        assert fill_gutter(same, covered, inplace=True) is same
        assert same.tobytes() == want.tobytes()
    with pytest.raises(ValueError, match="C-contiguous"):
        fill_gutter(rgba[:, :, :3], covered, inplace=True)
    with pytest.raises(ValueError, match="channels"):
        fill_gutter(rgba, covered, channels=5)


def test_fill_any_memory_order_same_bytes():
    """A Fortran-ordered or strided input is filled like its C-ordered copy (the texel
    views must alias the copy the fill writes)."""
    for img, covered, _, _ in make_pages(2, 4, partial=True, seed=6):
        img = img.astype(np.float32)
        img[~covered] = np.nan
        want = fill_gutter(np.ascontiguousarray(img), covered)
        assert np.isfinite(want).all()
        for variant in (np.asfortranarray(img), img.transpose(1, 0, 2).copy().transpose(1, 0, 2)):
            assert not variant.flags.c_contiguous
            assert fill_gutter(variant, covered).tobytes() == want.tobytes()
        rgba = np.concatenate([img, np.ones_like(img[:, :, :1])], axis=2)
        out = fill_gutter(rgba[:, :, :3], covered)  # a strided view of the RGBA page
        assert out.tobytes() == want.tobytes()


def _ring_oracle(covered: np.ndarray, rings: int) -> dict:
    """The ring rule, texel by texel in plain Python: ring d's texels are the unreached
    8-neighbours of ring d - 1 (ring 0 = covered); each takes the source of its first
    neighbour one ring nearer in the order N, S, W, E, then the diagonals (a covered texel
    is its own source)."""
    order = ((-1, 0), (1, 0), (0, -1), (0, 1), (-1, -1), (-1, 1), (1, -1), (1, 1))
    hh, ww = covered.shape
    level = {(y, x): 0 for y, x in zip(*np.nonzero(covered))}
    src = {t: t for t in level}
    ring = list(level)
    for d in range(1, rings + 1):
        nxt = {(y + dy, x + dx) for y, x in ring for dy, dx in order
               if 0 <= y + dy < hh and 0 <= x + dx < ww and (y + dy, x + dx) not in level}
        for y, x in nxt:
            level[(y, x)] = d
        for y, x in nxt:
            first = next((y + dy, x + dx) for dy, dx in order
                         if level.get((y + dy, x + dx), -1) == d - 1)
            src[(y, x)] = src[first]
        ring = list(nxt)
    return {y * ww + x: s[0] * ww + s[1] for (y, x), s in src.items() if level[(y, x)] > 0}


@pytest.mark.parametrize("seed", range(8))
def test_ring_sources_follow_the_neighbour_order(seed):
    """Not just any source at the right distance: the one the ring rule picks (the
    fill's bytes depend on it), against a texel-by-texel oracle."""
    rng = np.random.default_rng(100 + seed)
    hh, ww = int(rng.integers(1, 60)), int(rng.integers(1, 60))
    covered = rng.random((hh, ww)) < [0.003, 0.02, 0.1, 0.4, 0.8, 0.01, 0.05, 0.2][seed]
    covered[rng.integers(hh), rng.integers(ww)] = True
    rings = int(rng.integers(1, 18))
    t, s, _ = ring_sources(covered, rings)
    assert dict(zip(t.tolist(), s.tolist())) == _ring_oracle(covered, rings)


def test_push_pull_bands_whole_or_hole_by_hole_same_bytes(monkeypatch):
    """A band of page rows computed whole and copied where it has holes gives the bytes of
    the hole-by-hole lookups (pages with empty regions, strips and scattered charts)."""
    from gpubake import post

    rng = np.random.default_rng(11)
    for shape, rings in (((256, 192), 16), ((100, 77), 7), ((64, 512), 3), ((160, 96), 40)):
        covered = np.zeros(shape, bool)
        for _ in range(8):
            y, x = rng.integers(0, shape[0]), rng.integers(0, shape[1] // 2)
            covered[y : y + int(rng.integers(1, 30)), x : x + int(rng.integers(1, 30))] = True
        img = rng.random(shape + (4,)).astype(np.float32)
        want = fill_gutter(img, covered, rings=rings)
        for frac in (0.0, 2.0):  # every band whole / every band hole by hole
            monkeypatch.setattr(post, "_DENSE_BAND", frac)
            assert fill_gutter(img, covered, rings=rings).tobytes() == want.tobytes()
        monkeypatch.undo()


def test_lowest_bit_table_is_the_first_set_neighbour():
    """ring_sources' first-neighbour pick (bit k of a byte = neighbour k) is the index of
    the lowest set bit, for every byte but 0 (a ring texel always has a neighbour one
    level nearer)."""
    from gpubake.post import _LOWEST_BIT

    for v in range(1, 256):
        bits = [(v >> k) & 1 for k in range(8)]
        assert _LOWEST_BIT[v] == bits.index(1), v


@pytest.mark.parametrize("b", [1, 2, 4, 8, 16, 32, 64, 128, 256])
def test_block_counts_match_a_loop(b):
    """Push-pull's weights come from the holes counted per aligned b x b block: the
    uint64 byte-sum path (b a multiple of 8 dividing both sides) and the padded one agree
    with a plain loop, partial blocks at the right and bottom included."""
    from gpubake.post import _block_counts

    rng = np.random.default_rng(b)
    for shape in ((256, 512), (37, 50), (512, 256), (8, 8)):
        mask = rng.random(shape) < rng.uniform(0.05, 0.95)
        hb, wb = -(-shape[0] // b), -(-shape[1] // b)
        want = np.array([[mask[i * b:(i + 1) * b, j * b:(j + 1) * b].sum() for j in range(wb)]
                         for i in range(hb)])
        np.testing.assert_array_equal(_block_counts(mask, b), want)
    np.testing.assert_array_equal(_block_counts(np.ones((256, 256), bool), min(b, 128)),
                                  min(b, 128) ** 2)  # a full block: no carry out of a byte


# -- downsample_box -------------------------------------------------------------


def test_downsample_box():
    a = np.arange(16, dtype=np.float32).reshape(4, 4)
    np.testing.assert_array_equal(downsample_box(a), [[2.5, 4.5], [10.5, 12.5]])
    b = np.ones((5, 1, 3))
    assert downsample_box(b).shape == (2, 1, 3)
    c = np.ones((1, 1, 3))
    assert downsample_box(c).shape == (1, 1, 3)


# -- sRGB -----------------------------------------------------------------------


def test_srgb_curve():
    x = np.array([0.0, 0.0031308, 0.5, 1.0])
    y = srgb_encode(x)
    np.testing.assert_allclose(y, [0.0, 12.92 * 0.0031308, 1.055 * 0.5 ** (1 / 2.4) - 0.055, 1.0])
    assert y[0] == 0.0 and y[-1] == 1.0
    assert srgb_decode(0.5) == pytest.approx(((0.5 + 0.055) / 1.055) ** 2.4, rel=1e-15)
    t = np.linspace(0, 1, 100001)
    np.testing.assert_allclose(srgb_decode(srgb_encode(t)), t, atol=1e-12)
    # the standard's two thresholds (0.0031308 and 0.04045) disagree by ~3e-8 at the seam
    back = srgb_encode(srgb_decode(t))
    np.testing.assert_allclose(back, t, atol=1e-7)
    seam = np.abs(t - 0.04045) < 1e-6
    np.testing.assert_allclose(back[~seam], t[~seam], atol=1e-12)
    assert np.all(np.diff(srgb_encode(t)) > 0)
    # both branches meet at the threshold (continuity of the standard curve)
    lo = 12.92 * 0.0031308
    hi = 1.055 * 0.0031308 ** (1 / 2.4) - 0.055
    assert abs(lo - hi) < 1e-6
    # clamping, NaN, dtypes
    np.testing.assert_array_equal(srgb_encode([-1.0, 2.0, np.nan]), [0.0, 1.0, 0.0])
    np.testing.assert_array_equal(srgb_decode([-1.0, 2.0, np.nan]), [0.0, 1.0, 0.0])
    assert srgb_encode(np.zeros(3, np.float32)).dtype == np.float32
    assert srgb_decode(np.zeros(3)).dtype == np.float64
    assert srgb_encode([0, 1]).dtype == np.float64


# -- 8-bit ----------------------------------------------------------------------


def test_bayer_matrix():
    assert BAYER8.shape == (8, 8)
    assert sorted(BAYER8.ravel().tolist()) == list(range(64))
    assert BAYER8[0, 0] == 0 and BAYER8[0, 1] == 32 and BAYER8[1, 1] == 16


def test_quantize_uint8():
    k = np.arange(256)
    np.testing.assert_array_equal(quantize_uint8(k / 255.0), k)
    np.testing.assert_array_equal(quantize_uint8(np.float32(k / 255.0)), k)
    q = quantize_uint8([-0.5, 0.0, 0.5 / 255, 0.49 / 255, 1.0, 7.0, np.nan])
    np.testing.assert_array_equal(q, [0, 0, 1, 0, 255, 255, 0])
    assert q.dtype == np.uint8


def test_dither_exact_levels_and_determinism():
    k = np.arange(256, dtype=np.float64)
    img = np.broadcast_to((k / 255.0)[:, None, None], (256, 16, 3))
    out = dither_to_uint8(img)
    assert out.dtype == np.uint8 and out.shape == img.shape
    np.testing.assert_array_equal(out, np.broadcast_to(k[:, None, None], img.shape))
    out32 = dither_to_uint8(img.astype(np.float32))
    np.testing.assert_array_equal(out32, out)
    r = np.random.default_rng(4).random((37, 29, 3))
    assert dither_to_uint8(r).tobytes() == dither_to_uint8(r.copy()).tobytes()
    np.testing.assert_array_equal(
        dither_to_uint8([[0.0, 1.0], [np.nan, 3.0]]), [[0, 255], [0, 255]]
    )


def test_dither_is_local_and_unbiased():
    r = np.random.default_rng(5).random((40, 40, 3))
    full = dither_to_uint8(r)
    # depends only on value and position: a crop with its origin gives the same bytes
    np.testing.assert_array_equal(
        dither_to_uint8(r[13:30, 5:22], origin=(5, 13)), full[13:30, 5:22]
    )
    # per 8x8 tile, the mean of a constant value is 255 v to within 1/128 of a level
    for v in np.linspace(0, 1, 1001):
        tile = dither_to_uint8(np.full((8, 8), v))
        assert abs(tile.mean() - 255 * v) <= 1 / 128 + 1e-9
        assert tile.max() - tile.min() <= 1
