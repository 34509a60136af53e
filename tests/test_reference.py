"""Tests of the CPU reference bake (gpubake.reference); no GL needed."""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial import ConvexHull, QhullError

from gpubake import reference as R
from gpubake.stages import CLAMP_TO_EDGE, MIRRORED_REPEAT, REPEAT, Material, Texture
from tests.helpers.audit import coverage_audit
from tests.helpers.generators import TRIANGLE_KINDS, random_triangles

# ---------------------------------------------------------------------------
# independent helpers
# ---------------------------------------------------------------------------


def tri_area(t: np.ndarray) -> np.ndarray:
    t = np.asarray(t, dtype=np.float64).reshape(-1, 3, 2)
    return 0.5 * np.abs(
        (t[:, 1, 0] - t[:, 0, 0]) * (t[:, 2, 1] - t[:, 0, 1])
        - (t[:, 1, 1] - t[:, 0, 1]) * (t[:, 2, 0] - t[:, 0, 0])
    )


def hull_area(tri: np.ndarray, ix: int, iy: int) -> float:
    """Area of triangle ∩ square as the convex hull of all boundary-intersection points."""
    tri = np.asarray(tri, dtype=np.float64)
    sq = np.array([[ix, iy], [ix + 1, iy], [ix + 1, iy + 1], [ix, iy + 1]], dtype=np.float64)
    pts = []
    for v in tri:
        if ix <= v[0] <= ix + 1 and iy <= v[1] <= iy + 1:
            pts.append(v)
    a, b, c = tri
    den = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
    if den == 0:
        return 0.0
    for q in sq:
        l1 = ((b[0] - q[0]) * (c[1] - q[1]) - (b[1] - q[1]) * (c[0] - q[0])) / den
        l2 = ((c[0] - q[0]) * (a[1] - q[1]) - (c[1] - q[1]) * (a[0] - q[0])) / den
        l3 = 1.0 - l1 - l2
        if min(l1, l2, l3) >= -1e-15:
            pts.append(q)
    for k in range(3):
        p0, p1 = tri[k], tri[(k + 1) % 3]
        for m in range(4):
            q0, q1 = sq[m], sq[(m + 1) % 4]
            r = p1 - p0
            s = q1 - q0
            rxs = r[0] * s[1] - r[1] * s[0]
            if rxs == 0:
                continue
            d = q0 - p0
            t = (d[0] * s[1] - d[1] * s[0]) / rxs
            u = (d[0] * r[1] - d[1] * r[0]) / rxs
            if 0 <= t <= 1 and 0 <= u <= 1:
                pts.append(p0 + t * r)
    if len(pts) < 3:
        return 0.0
    try:
        return float(ConvexHull(np.array(pts)).volume)
    except QhullError:
        return 0.0


def sutherland_hodgman_area(tri, ix: int, iy: int) -> float:
    """Classic scalar Sutherland-Hodgman (drops outside vertices), then shoelace."""
    poly = [tuple(map(float, v)) for v in tri]
    clips = [
        (0, float(ix), 1.0),  # x >= ix
        (0, float(ix + 1), -1.0),  # x <= ix + 1
        (1, float(iy), 1.0),
        (1, float(iy + 1), -1.0),
    ]
    for axis, c, sgn in clips:
        out = []
        for k in range(len(poly)):
            p, q = poly[k], poly[(k + 1) % len(poly)]
            sp, sq = sgn * (p[axis] - c), sgn * (q[axis] - c)
            if sp >= 0:
                out.append(p)
            if (sp > 0 > sq) or (sp < 0 < sq):
                t = sp / (sp - sq)
                x = p[0] + t * (q[0] - p[0])
                y = p[1] + t * (q[1] - p[1])
                out.append((c, y) if axis == 0 else (x, c))
        poly = out
        if not poly:
            return 0.0
    a = 0.0
    for k in range(len(poly)):
        (x0, y0), (x1, y1) = poly[k], poly[(k + 1) % len(poly)]
        a += x0 * y1 - x1 * y0
    return abs(a) / 2


def exact_area(tri, ix: int, iy: int) -> Fraction:
    """Sutherland-Hodgman in exact rational arithmetic (the float inputs are exact)."""
    poly = [(Fraction(float(x)), Fraction(float(y))) for x, y in tri]
    for axis, c, sgn in ((0, ix, 1), (0, ix + 1, -1), (1, iy, 1), (1, iy + 1, -1)):
        c = Fraction(int(c))
        out = []
        for k in range(len(poly)):
            p, q = poly[k], poly[(k + 1) % len(poly)]
            sp, sq = sgn * (p[axis] - c), sgn * (q[axis] - c)
            if sp >= 0:
                out.append(p)
            if (sp > 0 > sq) or (sp < 0 < sq):
                t = sp / (sp - sq)
                if axis == 0:
                    out.append((c, p[1] + t * (q[1] - p[1])))
                else:
                    out.append((p[0] + t * (q[0] - p[0]), c))
        poly = out
        if not poly:
            return Fraction(0)
    n = len(poly)
    a = sum(poly[k][0] * poly[(k + 1) % n][1] - poly[(k + 1) % n][0] * poly[k][1] for k in range(n))
    return abs(a) / 2


def supersampled_area(tri: np.ndarray, ix: int, iy: int, n: int = 400) -> float:
    g = (np.arange(n) + 0.5) / n
    X, Y = np.meshgrid(ix + g, iy + g)
    a, b, c = np.asarray(tri, dtype=np.float64)

    def e(p, q):
        return (q[0] - p[0]) * (Y - p[1]) - (q[1] - p[1]) * (X - p[0])

    e1, e2, e3 = e(a, b), e(b, c), e(c, a)
    inside = ((e1 >= 0) & (e2 >= 0) & (e3 >= 0)) | ((e1 <= 0) & (e2 <= 0) & (e3 <= 0))
    return float(inside.mean())


coord = st.one_of(
    st.floats(-1.5, 2.5, allow_nan=False, width=32),
    st.sampled_from([-1.0, 0.0, 0.5, 1.0, 2.0, 1e-7, 1 - 1e-7]),
)
triangle = st.lists(st.tuples(coord, coord), min_size=3, max_size=3)


# ---------------------------------------------------------------------------
# clip_area
# ---------------------------------------------------------------------------


def clip1(tri, ix=0, iy=0) -> float:
    return float(R.clip_area(np.array([tri], dtype=np.float64), [ix], [iy])[0])


@pytest.mark.parametrize("flip", [False, True])
def test_clip_area_known_cases(flip):
    def c(tri, ix=0, iy=0):
        tri = np.array(tri, dtype=np.float64)
        return clip1(tri[::-1] if flip else tri, ix, iy)

    assert c([[-10, -10], [20, -10], [-10, 20]]) == 1.0  # square inside triangle
    assert c([[0.2, 0.2], [0.8, 0.2], [0.2, 0.8]]) == pytest.approx(0.18, abs=1e-15)
    assert c([[1, 0], [0, 1], [-10, -10]]) == pytest.approx(0.5, abs=1e-15)  # diagonal cut
    assert c([[0.5, -10], [0.5, 10], [-20, 0]]) == pytest.approx(0.5, abs=1e-15)  # x = 0.5 cut
    assert c([[0, 0], [1, 0], [0, 1]]) == pytest.approx(0.5, abs=1e-15)
    assert c([[0, 0], [1, 0], [1, 1]]) == pytest.approx(0.5, abs=1e-15)
    assert c([[1, 0], [1, 1], [2, 0.5]]) == 0.0  # touches the right edge
    assert c([[1, 1], [2, 1], [1, 2]]) == 0.0  # touches a corner
    assert c([[0, 1], [1, 1], [0.5, 3]]) == 0.0  # touches the bottom edge
    assert c([[-1, 0.5], [3, 0.5], [1, 0.5]]) == 0.0  # degenerate (collinear)
    assert c([[0.3, 0.3], [0.3, 0.3], [0.3, 0.3]]) == 0.0  # degenerate (point)
    assert c([[5, 5], [6, 5], [5, 6]]) == 0.0  # far away
    # large texel indices: same geometry shifted
    assert c([[1000.2, 2000.2], [1000.8, 2000.2], [1000.2, 2000.8]], 1000, 2000) == pytest.approx(
        0.18, abs=1e-12
    )
    # triangle covering 3/4: cut off one corner
    assert c([[-10, -10.5], [20, 19.5], [-50, 50]]) == pytest.approx(1 - 0.125, abs=1e-15)
    # nan -> 0
    assert c([[np.nan, 0], [1, 0], [0, 1]]) == 0.0


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(triangle, st.integers(-1, 1), st.integers(-1, 1))
def test_clip_area_matches_convex_hull(tri, ix, iy):
    tri = np.array(tri, dtype=np.float64)
    got = clip1(tri, ix, iy)
    assert got == pytest.approx(hull_area(tri, ix, iy), abs=1e-9)
    assert got == pytest.approx(sutherland_hodgman_area(tri, ix, iy), abs=1e-12)
    assert clip1(tri[::-1], ix, iy) == pytest.approx(got, abs=1e-14)
    assert 0.0 <= got <= 1.0


@pytest.mark.parametrize("seed", range(4))
def test_clip_area_matches_supersampling(seed):
    rng = np.random.default_rng(seed)
    for _ in range(5):
        tri = rng.uniform(-0.5, 1.5, (3, 2))
        assert clip1(tri) == pytest.approx(supersampled_area(tri, 0, 0), abs=5e-3)


@pytest.mark.parametrize("kind", ["edge", "corner", "subtexel", "sliver"])
def test_clip_area_matches_hull_on_generated_pairs(kind):
    rng = np.random.default_rng(13)
    tris = random_triangles(rng, 60, 32, 32, kinds=[kind], max_size=4.0).astype(np.float64)
    pairs = R.coverage_pairs(tris, 32, 32)
    sel = rng.choice(pairs.face.size, min(150, pairs.face.size), replace=False)
    for k in sel:
        f, i, j = pairs.face[k], pairs.ix[k], pairs.iy[k]
        assert pairs.area[k] == pytest.approx(hull_area(tris[f], i, j), abs=1e-9)
        assert pairs.area[k] == pytest.approx(sutherland_hodgman_area(tris[f], i, j), abs=1e-12)
    # and texels around each bbox that are not listed have (hull) area 0
    listed = set(zip(pairs.face.tolist(), pairs.ix.tolist(), pairs.iy.tolist()))
    for f in range(20):
        x0, y0 = np.floor(tris[f].min(0)).astype(int) - 1
        x1, y1 = np.ceil(tris[f].max(0)).astype(int) + 1
        for i in range(max(x0, 0), min(x1, 32)):
            for j in range(max(y0, 0), min(y1, 32)):
                if (f, i, j) not in listed:
                    assert hull_area(tris[f], i, j) < 1e-12


def test_coverage_decision_is_exact():
    """area > 0 iff the exact rational area > 0, on snapped float32 triangles
    (vertices on / one ulp off texel lines and corners) also at large coordinates."""
    rng = np.random.default_rng(21)
    w = 4096
    tris = random_triangles(rng, 70, w, w, kinds=["edge", "corner", "sliver"], max_size=3.0)
    far = tris[::2] + np.float32(w - 8) - np.floor(tris[::2].min(1, keepdims=True))
    tris[::2] = np.clip(far, 0, w).astype(np.float32)
    x0 = np.floor(tris.min(1)).astype(int) - 1
    f, i, j = np.meshgrid(np.arange(len(tris)), np.arange(5), np.arange(5), indexing="ij")
    f, i, j = f.ravel(), x0[f.ravel(), 0] + i.ravel(), x0[f.ravel(), 1] + j.ravel()
    a = R.clip_area(tris[f], i, j)
    exact = np.array([exact_area(tris[ff], ii, jj) for ff, ii, jj in zip(f, i, j)])
    np.testing.assert_array_equal(a > 0, exact > 0)
    np.testing.assert_allclose(a, exact.astype(float), atol=1e-14)
    assert (a == 0).sum() > 100 and ((a > 0) & (a < 1)).sum() > 100


def test_classification_consistent_with_plain_clipping():
    """Exact fast paths (area 0 / area 1) agree with clipping every pair."""
    rng = np.random.default_rng(7)
    tris = random_triangles(rng, 3000, 64, 64).astype(np.float64)
    x0 = np.floor(tris[:, :, 0].min(1)).astype(np.int64)
    y0 = np.floor(tris[:, :, 1].min(1)).astype(np.int64)
    ix = x0 + rng.integers(-1, 3, x0.size)
    iy = y0 + rng.integers(-1, 3, y0.size)
    a = R.clip_area(tris, ix, iy)
    raw = R._clip_to_unit_square(tris[:, :, 0] - ix[:, None], tris[:, :, 1] - iy[:, None])
    np.testing.assert_allclose(a, raw, atol=1e-12)


def test_sum_of_texel_areas_equals_triangle_area():
    rng = np.random.default_rng(1)
    w = h = 200
    tris = random_triangles(rng, 2500, w, h, max_size=30.0)
    pairs = R.coverage_pairs(tris, w, h, chunk=50_000)
    tot = np.bincount(pairs.face, weights=pairs.area, minlength=len(tris))
    area = tri_area(tris)
    np.testing.assert_allclose(tot, area, rtol=1e-9, atol=1e-9)
    assert np.all(pairs.area > 0) and np.all(pairs.area <= 1.0)
    # every texel whose square meets a triangle of positive area is listed
    assert np.all((tot > 0) == (area > 0))


@pytest.mark.parametrize("kind", TRIANGLE_KINDS)
def test_random_triangles_kinds(kind):
    rng = np.random.default_rng(3)
    t = random_triangles(rng, 200, 128, 96, kinds=[kind])
    assert t.shape == (200, 3, 2) and t.dtype == np.float32
    assert np.all(t[:, :, 0] >= 0) and np.all(t[:, :, 0] <= 128)
    assert np.all(t[:, :, 1] >= 0) and np.all(t[:, :, 1] <= 96)
    pairs = R.coverage_pairs(t, 128, 96)
    tot = np.bincount(pairs.face, weights=pairs.area, minlength=200)
    np.testing.assert_allclose(tot, tri_area(t), rtol=1e-9, atol=1e-9)


def test_sliver_coverage():
    # 1000 x 1e-3 horizontal sliver at y in [10.2, 10.201]: every texel of row 10 in x range
    t = np.array([[[3.25, 10.2], [803.25, 10.2], [403.25, 10.201]]])
    pairs = R.coverage_pairs(t, 1024, 32)
    assert set(pairs.iy.tolist()) == {10}
    assert pairs.ix.min() == 3 and pairs.ix.max() == 803
    assert pairs.area.sum() == pytest.approx(0.4, rel=1e-9)
    # sliver along a texel boundary line y = 10: rows 9 untouched
    t = np.array([[[3.0, 10.0], [803.0, 10.0], [403.0, 10.000001]]])
    pairs = R.coverage_pairs(t, 1024, 32)
    assert set(pairs.iy.tolist()) == {10}


# ---------------------------------------------------------------------------
# nearest_barycentrics
# ---------------------------------------------------------------------------


def test_nearest_inside_and_on_boundary():
    tri = np.array([[[0.0, 0.0], [4.0, 0.0], [0.0, 4.0]]] * 4)
    p = np.array([[1.0, 1.0], [2.0, 2.0], [0.0, 3.0], [2.0, 0.0]])
    b, d = R.nearest_barycentrics(tri, p)
    assert np.all(d == 0.0)
    np.testing.assert_allclose(np.einsum("nk,nkc->nc", b, tri), p, atol=1e-15)
    assert b[1, 0] == 0.0 and b[2, 2] == 0.75 and b[3, 2] == 0.0
    # outside: nearest is a vertex / an edge point
    b, d = R.nearest_barycentrics(tri[:2], np.array([[-1.0, -1.0], [3.0, 3.0]]))
    np.testing.assert_allclose(b, [[1, 0, 0], [0, 0.5, 0.5]], atol=1e-15)
    np.testing.assert_allclose(d, [math.sqrt(2), math.sqrt(2)], rtol=1e-15)


@settings(max_examples=200, deadline=None)
@given(
    st.lists(
        st.tuples(st.floats(-3, 3, width=32), st.floats(-3, 3, width=32)), min_size=4, max_size=4
    )
)
def test_nearest_matches_brute_force(pts):
    pts = np.array(pts, dtype=np.float64)
    tri, p = pts[:3], pts[3]
    b, d = R.nearest_barycentrics(tri[None], p[None])
    b, d = b[0], float(d[0])
    assert np.all(b >= 0) and b.sum() == pytest.approx(1.0, abs=1e-12)
    q = b @ tri
    assert math.hypot(*(p - q)) == pytest.approx(d, abs=1e-9)
    # brute force: dense samples of the closed triangle (interior grid + edges)
    n = 120
    i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1))
    m = i + j <= n
    l1, l2 = i[m] / n, j[m] / n
    grid = tri[0] + l1[:, None] * (tri[1] - tri[0]) + l2[:, None] * (tri[2] - tri[0])
    s = np.linspace(0, 1, 4001)[:, None]
    edges = np.concatenate([tri[k] + s * (tri[(k + 1) % 3] - tri[k]) for k in range(3)])
    samples = np.concatenate([grid, edges])
    brute = np.hypot(*(samples - p).T).min()
    diam = np.ptp(tri, axis=0).max()
    assert d <= brute + 1e-12
    assert brute - d <= 1.5 * diam / n + 1e-9
    if tri_area(tri)[0] > 0 and d > 0:
        # outside points: the nearest point lies on the boundary, within 1 edge sample
        assert np.hypot(*(edges - p).T).min() - d <= diam / 4000 + 1e-9


def test_nearest_degenerate_triangles():
    tri = np.array([[[0.0, 0.0], [2.0, 0.0], [1.0, 0.0]], [[1.0, 1.0], [1.0, 1.0], [1.0, 1.0]]])
    p = np.array([[1.5, 1.0], [4.0, 5.0]])
    b, d = R.nearest_barycentrics(tri, p)
    np.testing.assert_allclose(d, [1.0, 5.0])
    np.testing.assert_allclose(b.sum(1), 1.0)
    np.testing.assert_allclose(np.einsum("nk,nkc->nc", b, tri), [[1.5, 0.0], [1.0, 1.0]])


def test_orient2d_exact_sign():
    """Nearly collinear triples where the float determinant is unreliable."""
    rng = np.random.default_rng(4)
    a = rng.uniform(0, 1, (400, 2))
    b = rng.uniform(0, 1, (400, 2))
    t = rng.uniform(-2, 3, (400, 1))
    c = a + t * (b - a)  # on the line up to rounding ...
    k = rng.integers(-3, 4, (400, 2))
    c = c + k * np.spacing(c)  # ... then nudged by a few ulps
    c[:50] = a[:50]  # coincident points
    c[50:100] = 2 * b[50:100] - a[50:100]
    _, sgn = R.orient2d(a[:, 0], a[:, 1], b[:, 0], b[:, 1], c[:, 0], c[:, 1])
    F = Fraction
    exact = []
    for (ax, ay), (bx, by), (cx, cy) in zip(a, b, c):
        d = (F(bx) - F(ax)) * (F(cy) - F(ay)) - (F(by) - F(ay)) * (F(cx) - F(ax))
        exact.append((d > 0) - (d < 0))
    np.testing.assert_array_equal(sgn, np.array(exact, dtype=np.int8))
    assert len(set(exact)) == 3


# ---------------------------------------------------------------------------
# rasterize / ownership
# ---------------------------------------------------------------------------


def brute_owner(xy, w, h):
    xy = np.asarray(xy, dtype=np.float64)
    owner = np.full((h, w), -1, dtype=np.int32)
    dist = np.full((h, w), np.inf)
    for f in range(len(xy)):
        for j in range(h):
            for i in range(w):
                a = R.clip_area(xy[f : f + 1], [i], [j])[0]
                if a <= 0:
                    continue
                _, d = R.nearest_barycentrics(xy[f : f + 1], np.array([[i + 0.5, j + 0.5]]))
                if d[0] < dist[j, i]:  # strict: lower index wins ties
                    dist[j, i] = d[0]
                    owner[j, i] = f
    return owner, dist


def test_owner_matches_brute_force():
    rng = np.random.default_rng(5)
    xy = random_triangles(rng, 40, 16, 12, max_size=5.0)
    r = R.rasterize(xy, 16, 12, chunk=97)
    owner, dist = brute_owner(xy, 16, 12)
    np.testing.assert_array_equal(r.owner, owner)
    np.testing.assert_array_equal(r.dist, dist)
    assert np.all(r.area[r.owner >= 0] > 0) and np.all(r.area[r.owner < 0] == 0)
    np.testing.assert_allclose(r.bary.sum(-1)[r.owner >= 0], 1.0)


def test_owner_matches_brute_force_on_integer_grid():
    """Quads with integer corners split along alternating diagonals: edges run
    along texel boundaries and through texel centres (many exact ties)."""
    rng = np.random.default_rng(8)
    tris = []
    for qy in range(0, 12, 3):
        for qx in range(0, 12, 3):
            a, b, c, d = (qx, qy), (qx + 3, qy), (qx + 3, qy + 3), (qx, qy + 3)
            if (qx + qy) % 2:
                tris += [[a, b, c], [a, c, d]]
            else:
                tris += [[a, b, d], [b, c, d]]
    xy = np.array(tris, dtype=np.float32)
    xy = xy[rng.permutation(len(xy))]
    r = R.rasterize(xy, 12, 12)
    owner, dist = brute_owner(xy, 12, 12)
    np.testing.assert_array_equal(r.owner, owner)
    assert np.all(r.owner >= 0)
    pairs = R.coverage_pairs(xy, 12, 12)
    assert np.bincount(pairs.iy * 12 + pairs.ix, weights=pairs.area) == pytest.approx(1.0)


def test_ownership_tie_lower_index_wins():
    # quad [0,8]^2 split along the diagonal y = x, which passes through the
    # centres of the diagonal texels (i + .5, i + .5)
    lower = [[0.0, 0.0], [8.0, 0.0], [8.0, 8.0]]  # y <= x
    upper = [[0.0, 0.0], [8.0, 8.0], [0.0, 8.0]]  # y >= x
    jj, ii = np.mgrid[0:8, 0:8]
    diag = np.arange(8)
    cases = [
        (lower, upper, jj < ii),
        (upper, lower, jj > ii),
        (lower, upper[::-1], jj < ii),
        (upper[::-1], lower, jj > ii),
    ]
    for a, b, first_region in cases:
        r = R.rasterize(np.array([a, b], dtype=np.float32), 8, 8)
        assert np.all(r.owner[diag, diag] == 0)  # exact tie at distance 0 -> face 0
        assert np.all(r.dist[diag, diag] == 0)
        assert np.all(r.owner[first_region] == 0)
        assert np.all(r.owner[~first_region & (jj != ii)] == 1)
        # diagonal texels are covered by both faces with area 0.5 each
        assert np.all(r.area[diag, diag] == 0.5)
        assert np.all(r.area[jj != ii] == 1.0)


def test_ownership_tie_outside_both_faces():
    # two faces sharing vertex V = (0.5, 0.8) and an edge; the texel centre
    # (0.5, 0.5) is outside both and V is the nearest point of both: an exact
    # tie at distance 0.3 -> the lower face index wins, whatever the winding
    f0 = [[0.5, 0.8], [0.2, 1.5], [0.5, 1.5]]
    f1 = [[0.5, 0.8], [0.5, 1.5], [0.8, 1.5]]
    for a, b in ((f0, f1), (f1, f0), (f0[::-1], f1), (f1, f0[::-1])):
        r = R.rasterize(np.array([a, b], dtype=np.float32), 1, 1)
        assert r.owner[0, 0] == 0
        assert r.dist[0, 0] == pytest.approx(0.3, abs=1e-7)
        np.testing.assert_allclose(np.array(a)[np.argmax(r.bary[0, 0])], [0.5, 0.8])
    # duplicates: exact tie everywhere -> always face 0
    rng = np.random.default_rng(0)
    t = random_triangles(rng, 1, 16, 16, kinds=["normal"], max_size=6.0)[0]
    r = R.rasterize(np.array([t, t[::-1], t, t[[1, 2, 0]]]), 16, 16)
    assert set(r.owner[r.owner >= 0].tolist()) == {0}


def test_ownership_prefers_face_containing_centre():
    big_area_outside = [[0.0, 0.0], [1.0, 0.0], [0.0, 0.95]]  # area .475, centre outside
    small_inside = [[0.45, 0.45], [0.55, 0.45], [0.5, 0.55]]  # contains the centre
    r = R.rasterize(np.array([big_area_outside, small_inside]), 1, 1)
    assert r.owner[0, 0] == 1 and r.dist[0, 0] == 0.0
    assert r.area[0, 0] == pytest.approx(0.005, abs=1e-15)


def test_rasterize_chunking_is_deterministic():
    rng = np.random.default_rng(11)
    xy = random_triangles(rng, 600, 96, 80, max_size=10.0)
    ref = R.rasterize(xy, 96, 80)
    for chunk in (997, 20_000, 10**7):
        r = R.rasterize(xy, 96, 80, chunk=chunk)
        np.testing.assert_array_equal(r.owner, ref.owner)
        np.testing.assert_array_equal(r.bary, ref.bary)
        np.testing.assert_array_equal(r.area, ref.area)
        assert r.candidates == ref.candidates and r.pairs == ref.pairs
    small = random_triangles(rng, 6, 12, 12, max_size=4.0)
    np.testing.assert_array_equal(
        R.rasterize(small, 12, 12, chunk=1).owner, R.rasterize(small, 12, 12).owner
    )


def test_rasterize_clips_to_page_and_ignores_degenerate():
    xy = np.array(
        [
            [[-5.0, -5.0], [20.0, -5.0], [-5.0, 20.0]],  # larger than the page
            [[1.0, 1.0], [3.0, 3.0], [2.0, 2.0]],  # zero area
        ]
    )
    r = R.rasterize(xy, 4, 3)
    assert r.owner.shape == (3, 4) and np.all(r.owner == 0) and np.all(r.area == 1.0)
    assert R.coverage_pairs(xy[1:], 4, 3).face.size == 0


def test_rasterize_work_is_bounded():
    """The rasteriser's work is its candidate (face, texel) pairs, ~0.5 us each (the time
    is bench/bench_coverage.py's; counted here, not timed, on a loaded 2-core machine):
    candidates come from per-row spans, not bounding boxes. Two bounds on the count:

    * a theorem: a texel whose closed square meets the closed triangle T has its centre
      in T + [-1/2, 1/2]^2, so the unit squares around those centres are disjoint inside
      T + [-1, 1]^2, of area A + 2 (w + h) + 4 (w, h: T's extents);
    * a regression bound: candidates are the pairs of positive area (the work that has
      to be done) plus zero-area contacts of vertices on texel edges and corners (4.6 %
      of the pairs here, deterministic input); 1.1 x the pairs leaves room for those,
      not for one more column each side of every row span (1.6 x the pairs) nor for the
      bounding boxes (2.5 x, beyond the theorem's bound too).
    """
    rng = np.random.default_rng(2)
    kinds = [k for k in TRIANGLE_KINDS if k != "large"]
    xy = random_triangles(rng, 4000, 512, 512, kinds=kinds, max_size=20.0).astype(np.float64)
    r = R.rasterize(xy, 512, 512)
    covered = int((r.owner >= 0).sum())
    assert 50_000 < r.candidates and covered <= r.pairs <= r.candidates
    e1, e2 = xy[:, 1] - xy[:, 0], xy[:, 2] - xy[:, 0]
    area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    ext = xy.max(axis=1) - xy.min(axis=1)
    assert r.candidates <= (area + 2 * ext.sum(axis=1) + 4).sum()
    assert r.candidates <= 1.1 * r.pairs, (r.candidates, r.pairs)


# ---------------------------------------------------------------------------
# sample_texture
# ---------------------------------------------------------------------------


def gl_wrap(i: int, size: int, mode: int) -> int:
    """Wrap per the GL 4.6 spec, table 8.20 (independent formulation)."""
    if mode == REPEAT:
        return i - size * math.floor(i / size)
    if mode == CLAMP_TO_EDGE:
        return min(max(i, 0), size - 1)

    def mirror(a):
        return a if a >= 0 else -(1 + a)

    m = i - 2 * size * math.floor(i / (2 * size))
    return (size - 1) - mirror(m - size)


def gl_bilinear(pix, ws, wt, u, v):
    h, w = pix.shape[:2]
    us, vs = u * w, v * h
    i0, j0 = math.floor(us - 0.5), math.floor(vs - 0.5)
    al, be = (us - 0.5) - i0, (vs - 0.5) - j0
    i1, j1 = i0 + 1, j0 + 1
    i0, i1 = gl_wrap(i0, w, ws), gl_wrap(i1, w, ws)
    j0, j1 = gl_wrap(j0, h, wt), gl_wrap(j1, h, wt)
    return (
        (1 - al) * (1 - be) * pix[j0, i0]
        + al * (1 - be) * pix[j0, i1]
        + (1 - al) * be * pix[j1, i0]
        + al * be * pix[j1, i1]
    )


def ramp(w=4, h=2):
    col, row = np.meshgrid(np.arange(w), np.arange(h))
    pix = np.stack([col, 10.0 * row, col + 10.0 * row], -1).astype(np.float32)
    return pix


def test_sample_texture_hand_values():
    pix = ramp()  # value channel 0 = column, channel 1 = 10 * row
    s = R.sample_texture

    def u_only(mode, u):
        return s(pix, mode, CLAMP_TO_EDGE, np.array([[u, 0.25]]))[0, 0]

    # texel centres are exact
    assert u_only(REPEAT, 0.125) == 0.0 and u_only(REPEAT, 0.375) == 1.0
    # u = 0: half way between column -1 and 0
    assert u_only(REPEAT, 0.0) == 1.5  # (3 + 0) / 2
    assert u_only(CLAMP_TO_EDGE, 0.0) == 0.0
    assert u_only(MIRRORED_REPEAT, 0.0) == 0.0
    assert u_only(REPEAT, 1.0) == 1.5
    assert u_only(CLAMP_TO_EDGE, 1.0) == 3.0
    assert u_only(MIRRORED_REPEAT, 1.0) == 3.0
    assert u_only(MIRRORED_REPEAT, 1.125) == 3.0  # mirrored copy of the last column
    assert u_only(MIRRORED_REPEAT, 1.375) == 2.0
    assert u_only(MIRRORED_REPEAT, -0.125) == 0.0
    assert u_only(MIRRORED_REPEAT, -0.375) == 1.0
    assert u_only(CLAMP_TO_EDGE, -7.0) == 0.0 and u_only(CLAMP_TO_EDGE, 9.0) == 3.0
    assert u_only(REPEAT, 0.25) == 0.5
    # far outside [0, 1]
    assert u_only(REPEAT, 1e4 + 0.125) == 0.0
    assert u_only(REPEAT, -1e4 + 0.375) == 1.0
    assert u_only(REPEAT, 1e4 + 0.25) == pytest.approx(0.5, abs=1e-9)
    assert u_only(MIRRORED_REPEAT, 2e4 + 0.375) == 1.0  # even number of periods
    assert u_only(MIRRORED_REPEAT, 1e4 + 1.375) == 2.0
    # v: row 0 is the top (v = 0); 2 rows
    v = s(pix, REPEAT, CLAMP_TO_EDGE, np.array([[0.125, 0.25], [0.125, 0.75], [0.125, 0.5]]))
    np.testing.assert_array_equal(v[:, 1], [0.0, 10.0, 5.0])
    v = s(pix, REPEAT, REPEAT, np.array([[0.125, 0.0], [0.125, 1e4]]))
    np.testing.assert_array_equal(v[:, 1], [5.0, 5.0])


@settings(max_examples=200, deadline=None)
@given(
    st.sampled_from([REPEAT, CLAMP_TO_EDGE, MIRRORED_REPEAT]),
    st.sampled_from([REPEAT, CLAMP_TO_EDGE, MIRRORED_REPEAT]),
    st.floats(-30, 30),
    st.floats(-30, 30),
)
def test_sample_texture_matches_spec(ws, wt, u, v):
    rng = np.random.default_rng(0)
    pix = rng.random((3, 5, 3)).astype(np.float32)
    got = R.sample_texture(pix, ws, wt, np.array([[u, v]]))[0]
    np.testing.assert_allclose(got, gl_bilinear(pix.astype(np.float64), ws, wt, u, v), atol=1e-12)


# ---------------------------------------------------------------------------
# luminance and bake
# ---------------------------------------------------------------------------


def test_luminance_formula():
    mats = (
        Material("plain", color=(0.5, 0.25, 1.0), kd=0.8, ktd=0.2, self_luminance=(1.0, 2.0, 3.0)),
        Material("tex", color=(1.0, 1.0, 1.0), kd=1.0, texture=0),
    )
    texs = (Texture("t", np.full((2, 2, 3), [0.5, 0.25, 0.125], dtype=np.float32)),)
    bary = np.array([[1.0, 0.0, 0.0], [0.2, 0.3, 0.5]])
    ef = np.arange(18, dtype=np.float64).reshape(2, 3, 3) * 10
    eb = np.ones((2, 3, 3)) * 7
    uv = np.zeros((2, 3, 2))
    L = R.luminance(bary, ef, eb, uv, np.array([0, 1]), mats, texs)
    col = np.array([0.5, 0.25, 1.0])
    np.testing.assert_allclose(L[0], col * (0.8 * ef[0, 0] + 0.2 * 7) / np.pi + col * [1, 2, 3])
    e = bary[1] @ ef[1]
    np.testing.assert_allclose(L[1], np.array([0.5, 0.25, 0.125]) * e / np.pi)


def linear(x, y, c0, gx, gy):
    return c0 + gx * x + gy * y


def test_analytic_bake_right_triangle():
    w, h = 10, 9
    xy = np.array([[[0.25, 0.25], [7.7, 0.25], [0.25, 6.9]]], dtype=np.float32)
    p = xy[0].astype(np.float64)
    cf = (np.array([100.0, 200.0, 300.0]), np.array([3.0, -2.0, 1.0]), np.array([-4.0, 5.0, 2.0]))
    cb = (np.array([10.0, 20.0, 5.0]), np.array([0.5, 0.0, 1.0]), np.array([1.0, -0.5, 0.0]))
    e_front = np.stack([linear(x, y, *cf) for x, y in p])[None]
    e_back = np.stack([linear(x, y, *cb) for x, y in p])[None]
    uv0 = np.array([[[0.1, 0.1], [5.3, 0.2], [-3.0, 8.0]]])  # constant texture: any uv
    tcol = np.array([0.5, 0.75, 1.0], dtype=np.float32)
    texs = (Texture("c", np.broadcast_to(tcol, (4, 4, 3)).copy(), MIRRORED_REPEAT, REPEAT),)
    mat = Material(
        "m", color=(0.9, 0.6, 0.3), kd=0.7, ktd=0.2, self_luminance=(0.5, 0.0, 1.0), texture=0
    )
    L, covered, owner, area = R.bake_page(
        xy, e_front, e_back, uv0, np.array([0], dtype=np.int32), (mat,), texs, w, h
    )
    color = np.array(mat.color) * tcol
    a, b, c = p
    n = b - c  # hypotenuse direction
    checked_outside = 0
    for j in range(h):
        for i in range(w):
            exp_area = R.clip_area(xy, [i], [j])[0]
            assert covered[j, i] == (exp_area > 0)
            if not covered[j, i]:
                assert np.all(L[j, i] == 0) and owner[j, i] == -1
                continue
            assert area[j, i] == exp_area
            q = np.array([i + 0.5, j + 0.5])
            # nearest point, analytically for this shape: covered centres have
            # x, y >= 0.5 (inside both legs), so outside means beyond the
            # hypotenuse -> clamped projection onto the hypotenuse segment
            side = (q - c)[0] * n[1] - (q - c)[1] * n[0]
            if side * ((a - c)[0] * n[1] - (a - c)[1] * n[0]) < 0:  # beyond hypotenuse
                t = np.clip(np.dot(q - c, n) / np.dot(n, n), 0, 1)
                q = c + t * n
                checked_outside += 1
            ef = linear(q[0], q[1], *cf)
            eb = linear(q[0], q[1], *cb)
            sl = np.array(mat.self_luminance)
            want = color * (mat.kd * ef + mat.ktd * eb) / np.pi + color * sl
            np.testing.assert_allclose(L[j, i], want, rtol=1e-12)
    assert checked_outside > 5


def test_analytic_bake_exact_interior_values():
    # float64-exact corner data: interior texels reproduce the linear function to 1e-12
    w = h = 16
    p = np.array([[0.0, 0.0], [16.0, 0.0], [0.0, 16.0]])
    cf = (np.array([1.0, 2.0, 3.0]), np.array([0.5, 0.25, 2.0]), np.array([0.125, 1.0, 3.0]))
    e = np.stack([linear(x, y, *cf) for x, y in p])[None]
    mat = Material("m", color=(1.0, 1.0, 1.0), kd=1.0)
    L, covered, owner, area = R.bake_page(
        p[None], e, np.zeros_like(e), np.zeros((1, 3, 2)), np.zeros(1, np.int32), (mat,), (), w, h
    )
    jj, ii = np.mgrid[0:h, 0:w]
    assert np.array_equal(covered, ii + jj <= 15)
    want = linear(ii[..., None] + 0.5, jj[..., None] + 0.5, *cf) / np.pi
    inside = ii + jj <= 15
    np.testing.assert_allclose(L[inside], want[inside], rtol=1e-13)
    assert np.all(area[ii + jj == 15] == 0.5) and np.all(area[ii + jj < 15] == 1.0)


# ---------------------------------------------------------------------------
# coverage_audit
# ---------------------------------------------------------------------------


def test_coverage_audit():
    rng = np.random.default_rng(9)
    xy = random_triangles(rng, 300, 64, 64, max_size=8.0)
    r = R.rasterize(xy, 64, 64)
    rep = coverage_audit(xy, 64, 64, r.owner)
    assert coverage_audit(xy, 64, 64, r.owner, ref=r)["ok"]
    assert rep["ok"] and rep["missed"] == 0 and rep["extra"] == 0 and rep["owner_mismatch"] == 0
    assert rep["ref_covered"] == rep["gpu_covered"] == int((r.owner >= 0).sum())

    g = r.owner.copy()
    cov = np.argwhere(g >= 0)
    j, i = cov[np.argmax(r.area[g >= 0])]
    g[j, i] = -1  # drop the texel with the largest area
    jj, ii = np.argwhere(r.owner < 0)[0]
    g[jj, ii] = 0  # an extra texel
    # swap an owner for a texel covered by two faces
    pairs = R.coverage_pairs(xy, 64, 64)
    t = pairs.iy.astype(np.int64) * 64 + pairs.ix
    uniq, cnt = np.unique(t, return_counts=True)
    multi = uniq[cnt > 1]
    multi = multi[multi != j * 64 + i]
    tm = multi[0]
    other = pairs.face[(t == tm) & (pairs.face != r.owner.reshape(-1)[tm])][0]
    g.reshape(-1)[tm] = other
    rep = coverage_audit(xy, 64, 64, g)
    assert rep["missed"] == 1 and rep["missed_over_threshold"] == 1
    assert rep["max_missed_area"] == r.area[j, i]
    assert rep["missed_texels"].tolist() == [[i, j]]
    assert rep["extra"] == 1 and rep["extra_texels"].tolist() == [[ii, jj]]
    assert rep["owner_mismatch"] == 1 and rep["owner_mismatch_noncovering"] == 0
    assert rep["owner_mismatch_max_dist_gap"] >= 0
    assert not rep["ok"]
