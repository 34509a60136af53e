"""Independent CPU reference of the bake (pure NumPy, float64).

This module is the *oracle* the GPU bake is tested against. It deliberately
shares no logic with the shaders: coverage is decided by exact polygon
clipping (Sutherland-Hodgman of the triangle against the texel square, with
exact-sign fast paths for "disjoint" and "square fully inside") instead of a
separating-axis test, and the nearest point of a triangle is found with exact
orientation predicates plus clamped projections onto the three edge segments
instead of Ericson's Voronoi-region routine.

Candidates are generated per face and texel row from conservative row spans
(the row walk of METHOD.txt 2.1), processed in bounded chunks; about 1 us of
CPU per candidate pair (a fully covered 2048^2 page of 10k faces: ~5 s).

Conventions (see :mod:`gpubake.stages`): page texel space has ``x`` to the
right and ``y`` downwards, texel ``(i, j)`` covers ``[i, i+1) x [j, j+1)`` and
its centre is ``(i + 0.5, j + 0.5)``; page arrays are indexed ``[j, i]``.
Texture space has ``u`` right and ``v`` down, ``(0, 0)`` is the top-left
corner, ``pixels[row, col]`` with row 0 at ``v = 0``.

Rules implemented (METHOD.txt section 2, as specified for gpubake):

* **Coverage.** Texel ``(i, j)`` is covered by face ``f`` iff the area of the
  intersection of the closed triangle with the closed texel square is > 0,
  i.e. iff their interiors intersect. Zero-area (degenerate) triangles cover
  nothing; touching an edge or a corner does not cover.
* **Ownership.** Among the faces covering a texel, the owner is the one whose
  closed triangle is nearest to the texel centre (distance exactly 0 if the
  centre is inside or on the boundary, by exact orientation signs); exact ties
  go to the lowest face index (the face index is the draw order). Every face
  containing the centre thus ties at 0 and the lowest index wins; the shader
  does the same (exact 0 inside, GL_LESS in face order), and differs only where
  its 24-bit depth cannot separate two distances (TOL.owner_dist_gap).
* **Sample point.** The texel is evaluated at the nearest point of the owner
  (the centre itself when inside), with barycentrics ``(a, b, c)``.
* **Luminance.** ``E+ = a E1 + b E2 + c E3`` (same for ``E-`` and ``uv0``),
  ``color = baseColor * tex(uv0)`` (``tex = 1`` when untextured), and
  ``L = color * (kd E+ + ktd E-) / pi + color * self_luminance``.

Orientation signs are exact (floating-point filter, error-free-transformation
certificate, then a :class:`fractions.Fraction` fallback), so inside/outside,
touching and "fully covered" decisions are exact for any float64 input, in
particular for float32 page coordinates. Areas are exact up to float64
rounding (~1e-16 texel^2 relative).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from gpubake.stages import CLAMP_TO_EDGE, MIRRORED_REPEAT, REPEAT, Material, Texture

__all__ = [
    "Raster",
    "CoveragePairs",
    "orient2d",
    "clip_area",
    "nearest_barycentrics",
    "coverage_pairs",
    "rasterize",
    "sample_texture",
    "luminance",
    "bake_page",
    "DEFAULT_CHUNK",
]

DEFAULT_CHUNK = 1 << 18
"""Candidate (face, texel) pairs processed per vectorised batch."""

_EPS = 2.0**-53  # unit roundoff of float64
_ORIENT_ERRBOUND = (3.0 + 16.0 * _EPS) * _EPS  # Shewchuk's ccwerrboundA
_SPLITTER = 134217729.0  # 2**27 + 1, Dekker split
_TINY = np.nextafter(0.0, 1.0)  # smallest positive float64


# ---------------------------------------------------------------------------
# exact orientation predicate
# ---------------------------------------------------------------------------


def _two_diff_exact(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """True where ``a - b`` is exactly representable (Knuth's TwoSum error == 0)."""
    x = a - b
    bv = a - x
    av = x + bv
    err = (a - av) + (bv - b)
    return err == 0.0


def _two_prod_exact(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """True where ``a * b`` is exactly representable (Dekker's TwoProduct error == 0)."""
    p = a * b
    c = _SPLITTER * a
    ah = c - (c - a)
    al = a - ah
    c = _SPLITTER * b
    bh = c - (c - b)
    bl = b - bh
    err = al * bl - (((p - ah * bh) - al * bh) - ah * bl)
    return err == 0.0


def orient2d(
    ax: np.ndarray,
    ay: np.ndarray,
    bx: np.ndarray,
    by: np.ndarray,
    cx: np.ndarray,
    cy: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Orientation of ``c`` relative to the directed line ``a -> b``.

    All arguments are broadcastable float64 arrays. Returns ``(det, sign)``:
    ``det`` (float64) is the floating-point value of ``(b - a) x (c - a)`` and
    ``sign`` (int8, -1/0/+1) is the **exact** sign of that determinant.
    Positive means ``c`` is counter-clockwise of ``a -> b`` in a y-up frame
    (clockwise on the y-down page; only relative signs matter here).
    """
    ax, ay, bx, by, cx, cy = np.broadcast_arrays(
        *(np.asarray(v, dtype=np.float64) for v in (ax, ay, bx, by, cx, cy))
    )
    dx1 = bx - ax
    dy2 = cy - ay
    dy1 = by - ay
    dx2 = cx - ax
    left = dx1 * dy2
    right = dy1 * dx2
    det = left - right
    sign = (det > 0).astype(np.int8) - (det < 0)  # NaN -> 0
    with np.errstate(invalid="ignore"):
        amb = (np.abs(det) <= _ORIENT_ERRBOUND * (np.abs(left) + np.abs(right))) & (
            (left != 0.0) | (right != 0.0)
        )
    if not amb.any():
        return det, sign
    where = np.nonzero(amb)
    idx = np.ravel_multi_index(where, amb.shape)
    fl = [v[where] for v in (ax, ay, bx, by, cx, cy)]
    # Certificate: all four differences and both products exact -> det is the
    # correctly rounded exact value, whose sign is exact.
    ok = (
        _two_diff_exact(fl[2], fl[0])
        & _two_diff_exact(fl[5], fl[1])
        & _two_diff_exact(fl[3], fl[1])
        & _two_diff_exact(fl[4], fl[0])
    )
    d1, d2, d3, d4 = fl[2] - fl[0], fl[5] - fl[1], fl[3] - fl[1], fl[4] - fl[0]
    ok &= _two_prod_exact(d1, d2) & _two_prod_exact(d3, d4)
    ok &= np.isfinite(d1 * d2) & np.isfinite(d3 * d4)
    sflat = sign.reshape(-1)  # view: np.sign(...).astype(...) is a fresh contiguous array
    for k in np.flatnonzero(~ok):
        vals = [float(v[k]) for v in fl]
        if not all(np.isfinite(vals)):
            continue
        fa_x, fa_y, fb_x, fb_y, fc_x, fc_y = (Fraction(v) for v in vals)
        exact = (fb_x - fa_x) * (fc_y - fa_y) - (fb_y - fa_y) * (fc_x - fa_x)
        sflat[idx[k]] = (exact > 0) - (exact < 0)
    return det, sflat.reshape(det.shape)


# ---------------------------------------------------------------------------
# exact coverage: clipping
# ---------------------------------------------------------------------------

_CLIP_BATCH = 8192  # rows per clipping batch (keeps the (rows, 27) arrays in cache)


def _clamp_to_slab(x: np.ndarray, y: np.ndarray, axis: int) -> tuple[np.ndarray, np.ndarray]:
    """Clip the closed polygon (rows of x, y: (M, K)) to the slab 0 <= coord <= 1.

    Sutherland-Hodgman against the slab's two lines at once, in its
    boundary-following form: instead of dropping the parts of an edge that lie
    outside, they are projected onto the clip line they left through. Each edge
    ``a -> b`` emits ``Q(0), Q(ta), Q(tb)`` with ``Q(t) = clamp(a + t (b - a))``
    and ``ta <= tb`` its crossing parameters with the two lines (clamped to
    [0, 1]), so the output is exactly the clamped boundary with all its
    breakpoints: (M, 3K) vertices, no data-dependent sizes. Parts projected
    onto a clip line enclose no area, so the polygon's (winding-number) area
    is that of the input restricted to the slab.
    """
    if axis == 1:
        x, y = y, x
    xb = np.roll(x, -1, axis=1)
    yb = np.roll(y, -1, axis=1)
    d = xb - x
    e = yb - y
    flat = d == 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        t0 = np.where(flat, 1.0, np.clip(-x * inv, 0.0, 1.0))
        t1 = np.where(flat, 1.0, np.clip((1.0 - x) * inv, 0.0, 1.0))
    ta = np.minimum(t0, t1)
    tb = np.maximum(t0, t1)
    m, k = x.shape
    ox = np.empty((m, k, 3))
    oy = np.empty((m, k, 3))
    ox[:, :, 0] = np.clip(x, 0.0, 1.0)
    oy[:, :, 0] = y
    ox[:, :, 1] = np.clip(x + ta * d, 0.0, 1.0)
    oy[:, :, 1] = y + ta * e
    ox[:, :, 2] = np.clip(x + tb * d, 0.0, 1.0)
    oy[:, :, 2] = y + tb * e
    ox = ox.reshape(m, 3 * k)
    oy = oy.reshape(m, 3 * k)
    return (ox, oy) if axis == 0 else (oy, ox)


def _clip_to_unit_square(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Area of each triangle (rows of x, y: (M, 3), coordinates relative to the
    texel's top-left corner) clipped to the unit square [0, 1]^2.

    Clipped against x in [0, 1] then y in [0, 1] (:func:`_clamp_to_slab`,
    3 -> 9 -> 27 padded vertices), area by the shoelace fan around vertex 0.
    """
    out = np.empty(x.shape[0])
    for s in range(0, x.shape[0], _CLIP_BATCH):
        px, py = _clamp_to_slab(x[s : s + _CLIP_BATCH], y[s : s + _CLIP_BATCH], 0)
        px, py = _clamp_to_slab(px, py, 1)
        ex = px[:, 1:] - px[:, :1]
        ey = py[:, 1:] - py[:, :1]
        out[s : s + _CLIP_BATCH] = 0.5 * np.abs(
            (ex[:, :-1] * ey[:, 1:] - ey[:, :-1] * ex[:, 1:]).sum(axis=1)
        )
    return out


def _tri_sign(tri: np.ndarray) -> np.ndarray:
    """(N,) int8 exact orientation sign of each triangle (0 = degenerate)."""
    xs, ys = tri[:, :, 0], tri[:, :, 1]
    return orient2d(xs[:, 0], ys[:, 0], xs[:, 1], ys[:, 1], xs[:, 2], ys[:, 2])[1]


def _edge_lines(tri: np.ndarray, sd: np.ndarray) -> np.ndarray:
    """(N, 3, 3) normalised inward edge lines (A, B, C): A x + B y + C is the
    signed distance to the line of the edge opposite corner k, > 0 inside.
    Used only by the float pre-filter (absolute error ~1e-16 * |coordinates|)."""
    xs, ys = tri[:, :, 0], tri[:, :, 1]
    out = np.empty(tri.shape[:1] + (3, 3))
    sdf = sd.astype(np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        for k in range(3):
            p, q = (k + 1) % 3, (k + 2) % 3
            ex, ey = xs[:, q] - xs[:, p], ys[:, q] - ys[:, p]
            s = sdf / np.hypot(ex, ey)
            a, b = -ey * s, ex * s
            out[:, k, 0] = a
            out[:, k, 1] = b
            out[:, k, 2] = -(a * xs[:, p] + b * ys[:, p])
    return out


def _classify(
    tri: np.ndarray,
    ix: np.ndarray,
    iy: np.ndarray,
    sd: np.ndarray | None = None,
    lines: np.ndarray | None = None,
) -> np.ndarray:
    """Exact classification of triangle vs closed texel square.

    Returns int8 (N,): 0 = interiors disjoint (area 0), 1 = square inside the
    closed triangle (area 1), 2 = partial overlap (0 < area < 1). ``sd`` is the
    exact orientation sign of each triangle and ``lines`` its
    :func:`_edge_lines` (computed when None).

    A float pre-filter on the signed distance of the texel centre to the three
    edge lines settles the clear cases (margin 0.7072 > sqrt(2)/2 plus any
    rounding); the rest are decided by exact orientation signs of the four
    square corners against the three edges (separating axes of two convex
    polygons: the square's two axes and the triangle's three edge normals).
    """
    n = tri.shape[0]
    out = np.full(n, 2, dtype=np.int8)
    if n == 0:
        return out
    xs, ys = tri[:, :, 0], tri[:, :, 1]
    fx, fy = ix.astype(np.float64), iy.astype(np.float64)
    x0, x1, x2 = xs[:, 0], xs[:, 1], xs[:, 2]
    y0, y1, y2 = ys[:, 0], ys[:, 1], ys[:, 2]
    with np.errstate(invalid="ignore"):
        sep = (
            (np.minimum(np.minimum(x0, x1), x2) >= fx + 1.0)
            | (np.maximum(np.maximum(x0, x1), x2) <= fx)
            | (np.minimum(np.minimum(y0, y1), y2) >= fy + 1.0)
            | (np.maximum(np.maximum(y0, y1), y2) <= fy)
            | ~np.isfinite(x0 + x1 + x2 + y0 + y1 + y2)
        )
    if sd is None:
        sd = _tri_sign(tri)
    sep |= sd == 0

    # float pre-filter (decisions taken here are certain, not approximate)
    if lines is None:
        lines = _edge_lines(tri, sd)
    cx, cy = fx + 0.5, fy + 0.5
    deep_in = ~sep
    far_out = np.zeros(n, dtype=bool)
    with np.errstate(invalid="ignore"):
        for k in range(3):
            e = lines[:, k, 0] * cx + lines[:, k, 1] * cy + lines[:, k, 2]
            deep_in &= e > 0.7072
            far_out |= e < -0.7072
    sep |= far_out
    out[deep_in] = 1
    out[sep] = 0

    near = np.flatnonzero(~sep & ~deep_in)
    if near.size == 0:
        return out
    xs, ys, sd = xs[near], ys[near], sd[near]
    cxs = fx[near, None] + np.array([0.0, 1.0, 1.0, 0.0])[None, :]  # (M,4)
    cys = fy[near, None] + np.array([0.0, 0.0, 1.0, 1.0])[None, :]
    inside_all = np.ones(near.size, dtype=bool)
    nsep = np.zeros(near.size, dtype=bool)
    for k in range(3):
        p, q = (k + 1) % 3, (k + 2) % 3
        _, s = orient2d(xs[:, p, None], ys[:, p, None], xs[:, q, None], ys[:, q, None], cxs, cys)
        s = s * sd[:, None]  # > 0: corner on the interior side of edge k
        nsep |= (s[:, 0] <= 0) & (s[:, 1] <= 0) & (s[:, 2] <= 0) & (s[:, 3] <= 0)
        inside_all &= (s[:, 0] >= 0) & (s[:, 1] >= 0) & (s[:, 2] >= 0) & (s[:, 3] >= 0)
    out[near] = np.where(nsep, 0, np.where(inside_all, 1, 2)).astype(np.int8)
    return out


def _area(
    tri: np.ndarray,
    ix: np.ndarray,
    iy: np.ndarray,
    sd: np.ndarray | None = None,
    lines: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(area, class) of float64 triangles (N,3,2) vs int64 texels; see clip_area."""
    area = np.zeros(tri.shape[0], dtype=np.float64)
    cls = _classify(tri, ix, iy, sd, lines)
    area[cls == 1] = 1.0
    part = np.flatnonzero(cls == 2)
    if part.size:
        lx = tri[part, :, 0] - ix[part, None].astype(np.float64)
        ly = tri[part, :, 1] - iy[part, None].astype(np.float64)
        area[part] = np.clip(_clip_to_unit_square(lx, ly), _TINY, 1.0)
    return area, cls


def clip_area(tri: np.ndarray, ix: np.ndarray, iy: np.ndarray) -> np.ndarray:
    """Exact area of triangle ∩ texel square.

    Args:
        tri: (N, 3, 2) float (cast to float64), triangle corners in page texel
            space, either winding.
        ix, iy: (N,) integer texel indices; the square is ``[ix, ix+1] x [iy, iy+1]``.

    Returns:
        (N,) float64 area in texel^2. It is ``> 0`` iff the interiors of the
        triangle and the square intersect (decided exactly), ``== 1.0`` exactly
        when the square lies in the closed triangle, and ``0.0`` for touching
        contacts and degenerate (zero-area or non-finite) triangles. Partial
        overlaps are clipped against the four square edges (Sutherland-Hodgman,
        boundary-following form, see :func:`_clamp_to_slab`) in coordinates
        relative to the square; the result is clamped to the smallest positive
        float64 in the (theoretical) case where the true area underflows.
    """
    tri = np.asarray(tri, dtype=np.float64).reshape(-1, 3, 2)
    ix = np.asarray(ix).reshape(-1).astype(np.int64)
    iy = np.asarray(iy).reshape(-1).astype(np.int64)
    return _area(tri, ix, iy)[0]


# ---------------------------------------------------------------------------
# nearest point
# ---------------------------------------------------------------------------


def _inside_bary(
    xs: np.ndarray, ys: np.ndarray, px: np.ndarray, py: np.ndarray, sd: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Barycentrics of points known or tested to be inside; returns (bary, signs)."""
    n = xs.shape[0]
    w = np.empty((n, 3))
    ws = np.empty((n, 3), dtype=np.int8)
    for k in range(3):
        a, b = (k + 1) % 3, (k + 2) % 3
        w[:, k], ws[:, k] = orient2d(xs[:, a], ys[:, a], xs[:, b], ys[:, b], px, py)
    w = np.maximum(w * sd[:, None], 0.0)
    w[ws == 0] = 0.0
    tot = w.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        w /= tot[:, None]
    return w, ws * sd[:, None]


def _segments_nearest(
    tx: np.ndarray, ty: np.ndarray, qx: np.ndarray, qy: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Nearest point over the three closed edge segments: (bary (M,3), dist (M,))."""
    m = tx.shape[0]
    best_d = np.full(m, np.inf)
    best_b = np.zeros((m, 3))
    best_b[:, 0] = 1.0
    cols = np.arange(m)
    for i0, i1 in ((0, 1), (1, 2), (2, 0)):
        # canonical endpoint order (lexicographic on (x, y)): a shared edge gives
        # bit-identical results in both faces
        swap = (tx[:, i1] < tx[:, i0]) | ((tx[:, i1] == tx[:, i0]) & (ty[:, i1] < ty[:, i0]))
        ia = np.where(swap, i1, i0)
        ib = np.where(swap, i0, i1)
        ax, ay = tx[cols, ia], ty[cols, ia]
        bx, by = tx[cols, ib], ty[cols, ib]
        dx, dy = bx - ax, by - ay
        rx, ry = qx - ax, qy - ay
        l2 = dx * dx + dy * dy
        dot = rx * dx + ry * dy
        with np.errstate(invalid="ignore", divide="ignore"):
            t = np.where(l2 > 0.0, dot / l2, 0.0)
            at_a = ~(t > 0.0)
            at_b = t >= 1.0
            t = np.where(at_a, 0.0, np.where(at_b, 1.0, t))
            d_mid = np.abs(dx * ry - dy * rx) / np.sqrt(l2)
        d = np.where(at_a, np.hypot(rx, ry), np.where(at_b, np.hypot(qx - bx, qy - by), d_mid))
        better = d < best_d
        if better.any():
            bb = np.zeros((m, 3))
            bb[cols, ia] = 1.0 - t
            bb[cols, ib] += t
            best_d = np.where(better, d, best_d)
            best_b[better] = bb[better]
    return best_b, best_d


def _nearest(
    tri: np.ndarray, p: np.ndarray, sd: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    n = tri.shape[0]
    xs, ys = tri[:, :, 0], tri[:, :, 1]
    px, py = p[:, 0], p[:, 1]
    if sd is None:
        sd = _tri_sign(tri)
    bary, sgn = _inside_bary(xs, ys, px, py, sd)
    inside = (sd != 0) & (sgn >= 0).all(axis=1) & (bary.sum(axis=1) > 0.5)
    dist = np.zeros(n)
    bary[~inside] = 0.0
    out = np.flatnonzero(~inside)
    if out.size:
        b, d = _segments_nearest(xs[out], ys[out], px[out], py[out])
        bary[out] = b
        dist[out] = np.maximum(d, _TINY)  # outside is strictly farther than inside
    return bary, dist


def nearest_barycentrics(tri: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nearest point of the closed triangle to ``p``.

    Args:
        tri: (N, 3, 2) float (cast to float64) triangle corners, either winding.
        p: (N, 2) float query points.

    Returns:
        ``(bary, dist)``: bary (N, 3) float64 barycentrics ``(a, b, c)`` of the
        nearest point (all >= 0, sum 1) and dist (N,) float64 its distance.
        If ``p`` is inside or on the boundary (exact orientation signs) bary is
        that of ``p`` and dist is exactly 0; otherwise the nearest point is the
        best clamped projection onto the three edge segments and dist > 0.
        Degenerate triangles are treated as their three segments.

    Each segment is evaluated with its endpoints in a canonical
    (lexicographic) order, so two faces sharing an edge obtain bit-identical
    distances from it and exact ties are resolved by face index, not by
    rounding.
    """
    tri = np.asarray(tri, dtype=np.float64).reshape(-1, 3, 2)
    p = np.asarray(p, dtype=np.float64).reshape(-1, 2)
    return _nearest(tri, p)


# ---------------------------------------------------------------------------
# rasterisation
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class CoveragePairs:
    """All (face, texel) pairs with positive intersection area.

    face: (K,) int32; ix, iy: (K,) int32 texel column / row; area: (K,) float64.
    Sorted by face, then row, then column.
    """

    face: np.ndarray
    ix: np.ndarray
    iy: np.ndarray
    area: np.ndarray


@dataclass(frozen=True)
class Raster:
    """Reference rasterisation of one page.

    owner:      (H, W) int32 owning face, -1 where uncovered.
    bary:       (H, W, 3) float64 barycentrics (in the owner) of the sample
                point (nearest point of the owner to the texel centre); 0 where
                uncovered.
    area:       (H, W) float64 intersection area of the owner with the texel.
    dist:       (H, W) float64 distance from the texel centre to the owner
                (0 inside), +inf where uncovered.
    candidates: number of candidate (face, texel) pairs examined (texels of
                each face's conservative per-row column spans).
    pairs:      number of pairs with positive area.
    """

    owner: np.ndarray
    bary: np.ndarray
    area: np.ndarray
    dist: np.ndarray
    candidates: int
    pairs: int

    @property
    def covered(self) -> np.ndarray:
        """(H, W) bool, texels that some face owns."""
        return self.owner >= 0


def _bboxes(xy: np.ndarray, width: int, height: int) -> tuple[np.ndarray, ...]:
    """Integer texel ranges [x0, x1) x [y0, y1) per face, clipped to the page."""
    with np.errstate(invalid="ignore"):
        finite = np.isfinite(xy).all(axis=(1, 2))
        safe = np.where(finite[:, None, None], xy, 0.0)
        x0 = np.clip(np.floor(safe[:, :, 0].min(1)), 0, width).astype(np.int64)
        x1 = np.clip(np.ceil(safe[:, :, 0].max(1)), 0, width).astype(np.int64)
        y0 = np.clip(np.floor(safe[:, :, 1].min(1)), 0, height).astype(np.int64)
        y1 = np.clip(np.ceil(safe[:, :, 1].max(1)), 0, height).astype(np.int64)
    nx = np.where(finite, np.maximum(x1 - x0, 0), 0)
    ny = np.where(finite, np.maximum(y1 - y0, 0), 0)
    return x0, y0, nx, ny


def _row_spans(
    xy: np.ndarray, faces: np.ndarray, x0: np.ndarray, y0: np.ndarray, ny: np.ndarray, width: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per (face, texel row) the conservative texel column range of the triangle.

    For row ``j`` the triangle is cut to the band ``j <= y <= j + 1``; its x
    extent there is the min/max over the corners inside the band and the edge
    crossings of the band lines (METHOD.txt 2.1 walks rows the same way).
    The range is widened by 1e-7 texel, so rounding can only add candidates
    (which the exact classifier rejects), never drop one.
    Returns (face, row, first column, column count), int64.
    """
    cnt = ny[faces]
    f = np.repeat(faces, cnt)
    ends = np.cumsum(cnt)
    k = np.arange(f.size, dtype=np.int64) - np.repeat(ends - cnt, cnt)
    j = y0[f] + k
    t = xy[f]
    xs, ys = t[:, :, 0], t[:, :, 1]
    ymin = np.minimum(np.minimum(ys[:, 0], ys[:, 1]), ys[:, 2])
    ymax = np.maximum(np.maximum(ys[:, 0], ys[:, 1]), ys[:, 2])
    yl = np.maximum(j.astype(np.float64), ymin)
    yh = np.minimum(j + 1.0, ymax)
    lo = np.full(f.size, np.inf)
    hi = np.full(f.size, -np.inf)
    for v in range(3):
        inb = (ys[:, v] >= yl) & (ys[:, v] <= yh)
        lo = np.where(inb, np.minimum(lo, xs[:, v]), lo)
        hi = np.where(inb, np.maximum(hi, xs[:, v]), hi)
        a, b = v, (v + 1) % 3
        xa, ya, xb, yb = xs[:, a], ys[:, a], xs[:, b], ys[:, b]
        e_lo, e_hi = np.minimum(ya, yb), np.maximum(ya, yb)
        with np.errstate(invalid="ignore", divide="ignore"):
            slope = (xb - xa) / (yb - ya)
            for yline in (yl, yh):
                ok = (ya != yb) & (yline >= e_lo) & (yline <= e_hi)
                x = xa + (yline - ya) * slope
                lo = np.where(ok, np.minimum(lo, x), lo)
                hi = np.where(ok, np.maximum(hi, x), hi)
    c0 = np.clip(np.floor(lo - 1e-7), 0, width)
    c1 = np.clip(np.ceil(hi + 1e-7), 0, width)
    good = np.isfinite(c0) & np.isfinite(c1) & (c1 > c0)
    c0 = np.where(good, c0, 0).astype(np.int64)
    nx = np.where(good, c1 - c0, 0).astype(np.int64)
    return f, j, c0, nx


def _candidate_chunks(
    xy: np.ndarray, width: int, height: int, chunk: int
) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Candidate (face, ix, iy) int64 batches of <= ``chunk`` pairs, in face order.

    Faces are taken in blocks whose bounding boxes hold <= chunk texels; each
    block is expanded into per-row spans (:func:`_row_spans`) and then into
    texel candidates. A single face larger than chunk is split into pieces.
    """
    x0, y0, nx, ny = _bboxes(xy, width, height)
    bbox = nx * ny
    faces_all = np.flatnonzero(bbox > 0)
    if faces_all.size == 0:
        return
    chunk = max(int(chunk), 1)
    ends = np.cumsum(bbox[faces_all])
    s = 0
    done = 0
    while s < faces_all.size:
        e = int(np.searchsorted(ends, done + chunk, side="right"))
        e = max(e, s + 1)
        faces = faces_all[s:e]
        done = int(ends[e - 1])
        s = e
        f_r, j_r, c0, cnt = _row_spans(xy, faces, x0, y0, ny, width)
        rend = np.cumsum(cnt)
        total = int(rend[-1]) if rend.size else 0
        for g0 in range(0, total, chunk):
            g = np.arange(g0, min(g0 + chunk, total), dtype=np.int64)
            r = np.searchsorted(rend, g, side="right")
            k = g - (rend[r] - cnt[r])
            yield f_r[r], c0[r] + k, j_r[r]


def coverage_pairs(
    xy: np.ndarray, width: int, height: int, chunk: int = DEFAULT_CHUNK
) -> CoveragePairs:
    """List every (face, texel, area) with area > 0 (exact coverage), for tests/audits.

    xy: (F, 3, 2) float32/float64 page texel coordinates.
    """
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 3, 2)
    it = _candidate_chunks(xy, width, height, chunk)
    fs, xs, ys, ar = [], [], [], []
    sd_face = _tri_sign(xy) if xy.shape[0] else np.zeros(0, dtype=np.int8)
    lines = _edge_lines(xy, sd_face)
    for f, i, j in it:
        a = _area(xy[f], i, j, sd_face[f], lines[f])[0]
        keep = a > 0.0
        fs.append(f[keep])
        xs.append(i[keep])
        ys.append(j[keep])
        ar.append(a[keep])
    if not fs:
        e = np.zeros(0, dtype=np.int32)
        return CoveragePairs(e, e, e, np.zeros(0))
    return CoveragePairs(
        np.concatenate(fs).astype(np.int32),
        np.concatenate(xs).astype(np.int32),
        np.concatenate(ys).astype(np.int32),
        np.concatenate(ar),
    )


def rasterize(xy: np.ndarray, width: int, height: int, chunk: int = DEFAULT_CHUNK) -> Raster:
    """Exact reference rasterisation of one page.

    Args:
        xy: (F, 3, 2) float32/float64 page texel coordinates of the faces (cast
            to float64); the face index is the draw order.
        width, height: page size in texels.
        chunk: candidate pairs per batch (bounds memory to O(chunk + W*H)).

    Coverage: clip_area > 0. Owner: minimal distance from the texel centre to
    the closed triangle, exact ties -> lowest face index.
    """
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 3, 2)
    npx = width * height
    best_f = np.full(npx, np.iinfo(np.int64).max, dtype=np.int64)
    best_d = np.full(npx, np.inf)
    best_a = np.zeros(npx)
    best_b = np.zeros((3, npx))  # component-major: 1-D scatters are much faster
    total = 0
    npairs = 0
    sd_face = _tri_sign(xy) if xy.shape[0] else np.zeros(0, dtype=np.int8)
    lines = _edge_lines(xy, sd_face)
    for f, i, j in _candidate_chunks(xy, width, height, chunk):
        total += f.size
        tri = xy[f]
        a, cls = _area(tri, i, j, sd_face[f], lines[f])
        keep = np.flatnonzero(a > 0.0)
        if keep.size == 0:
            continue
        npairs += keep.size
        f, i, j, a, cls, tri = f[keep], i[keep], j[keep], a[keep], cls[keep], tri[keep]
        cx, cy = i + 0.5, j + 0.5
        b = np.empty((f.size, 3))
        d = np.zeros(f.size)
        full = cls == 1  # square inside the triangle: its centre is inside too
        if full.any():
            # centre >= 0.5 texel inside every edge: plain float edge functions
            tx, ty, px, py = tri[full, :, 0], tri[full, :, 1], cx[full], cy[full]
            w = np.empty((px.size, 3))
            for k in range(3):
                p, q = (k + 1) % 3, (k + 2) % 3
                w[:, k] = (tx[:, q] - tx[:, p]) * (py - ty[:, p]) - (ty[:, q] - ty[:, p]) * (
                    px - tx[:, p]
                )
            b[full] = w / w.sum(axis=1, keepdims=True)
        part = ~full
        if part.any():
            b[part], d[part] = _nearest(
                tri[part], np.stack([cx[part], cy[part]], axis=1), sd_face[f[part]]
            )
        # resolve: minimal distance, ties -> lowest face index. (face, texel)
        # pairs are unique, so exactly one candidate per texel can match both
        # the best distance and the best face.
        t = j * width + i
        old = best_d[t]
        np.minimum.at(best_d, t, d)
        new = best_d[t]
        best_f[t[new < old]] = np.iinfo(np.int64).max  # earlier winner beaten
        eq = d == new
        np.minimum.at(best_f, t[eq], f[eq])
        win = np.flatnonzero(eq & (f == best_f[t]))
        tw = t[win]
        best_a[tw] = a[win]
        for k in range(3):
            best_b[k, tw] = b[win, k]
    owner = np.where(np.isfinite(best_d), best_f, -1).astype(np.int32)
    return Raster(
        owner=owner.reshape(height, width),
        bary=np.ascontiguousarray(best_b.T).reshape(height, width, 3),
        area=best_a.reshape(height, width),
        dist=best_d.reshape(height, width),
        candidates=total,
        pairs=npairs,
    )


# ---------------------------------------------------------------------------
# texture sampling and luminance
# ---------------------------------------------------------------------------


def _wrap(i: np.ndarray, size: int, mode: int) -> np.ndarray:
    if mode == REPEAT:
        return np.mod(i, size)
    if mode == CLAMP_TO_EDGE:
        return np.clip(i, 0, size - 1)
    if mode == MIRRORED_REPEAT:
        m = np.mod(i, 2 * size)
        return np.where(m < size, m, 2 * size - 1 - m)
    raise ValueError(f"unknown wrap mode {mode}")


def sample_texture(pixels: np.ndarray, wrap_s: int, wrap_t: int, uv: np.ndarray) -> np.ndarray:
    """Bilinear texture lookup in float64, as OpenGL defines it without mipmaps.

    Args:
        pixels: (H, W, C) float32/float64, row 0 is the top (v = 0).
        wrap_s, wrap_t: GL wrap enums (REPEAT, CLAMP_TO_EDGE, MIRRORED_REPEAT)
            for u (columns) and v (rows).
        uv: (N, 2) float64 texture coordinates.

    Returns:
        (N, C) float64. ``x = u W - 0.5``, ``i0 = floor(x)``, ``fx = x - i0``,
        texels ``i0`` and ``i0 + 1`` wrapped independently (likewise rows).
    """
    pix = np.asarray(pixels, dtype=np.float64)
    if pix.ndim == 2:
        pix = pix[:, :, None]
    h, w = pix.shape[:2]
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    x = uv[:, 0] * w - 0.5
    y = uv[:, 1] * h - 0.5
    x0 = np.floor(x)
    y0 = np.floor(y)
    fx = (x - x0)[:, None]
    fy = (y - y0)[:, None]
    x0 = x0.astype(np.int64)
    y0 = y0.astype(np.int64)
    c0, c1 = _wrap(x0, w, wrap_s), _wrap(x0 + 1, w, wrap_s)
    r0, r1 = _wrap(y0, h, wrap_t), _wrap(y0 + 1, h, wrap_t)
    return (1.0 - fy) * ((1.0 - fx) * pix[r0, c0] + fx * pix[r0, c1]) + fy * (
        (1.0 - fx) * pix[r1, c0] + fx * pix[r1, c1]
    )


def luminance(
    bary: np.ndarray,
    e_front: np.ndarray,
    e_back: np.ndarray,
    uv0: np.ndarray,
    material: np.ndarray,
    materials: Sequence[Material],
    textures: Sequence[Texture] = (),
) -> np.ndarray:
    """Luminance at sample points (METHOD.txt 2.2).

    Args:
        bary: (N, 3) barycentrics of the sample points.
        e_front, e_back: (N, 3, 3) corner illuminance (lux) of the shown side
            and of the other side.
        uv0: (N, 3, 2) corner TEXCOORD_0.
        material: (N,) int material index into ``materials``.
        materials: gpubake.stages.Material records; textures: Texture records.

    Returns:
        (N, 3) float64 ``L = color (kd E+ + ktd E-) / pi + color * self_luminance``
        with ``color = baseColor * tex(uv0)`` (tex = 1 when untextured).
    """
    b = np.asarray(bary, dtype=np.float64).reshape(-1, 3)
    ef = np.einsum("nk,nkc->nc", b, np.asarray(e_front, dtype=np.float64).reshape(-1, 3, 3))
    eb = np.einsum("nk,nkc->nc", b, np.asarray(e_back, dtype=np.float64).reshape(-1, 3, 3))
    uv = np.einsum("nk,nkc->nc", b, np.asarray(uv0, dtype=np.float64).reshape(-1, 3, 2))
    mat = np.asarray(material).reshape(-1)
    out = np.zeros((b.shape[0], 3))
    for mi in np.unique(mat):
        sel = np.flatnonzero(mat == mi)
        m = materials[int(mi)]
        color = np.broadcast_to(np.asarray(m.color, dtype=np.float64), (sel.size, 3))
        if m.texture is not None:
            tex = textures[m.texture]
            color = color * sample_texture(tex.pixels, tex.wrap_s, tex.wrap_t, uv[sel])[:, :3]
        sl = np.asarray(m.self_luminance, dtype=np.float64)
        out[sel] = color * (m.kd * ef[sel] + m.ktd * eb[sel]) / np.pi + color * sl
    return out


def bake_page(
    xy: np.ndarray,
    e_front: np.ndarray,
    e_back: np.ndarray,
    uv0: np.ndarray,
    material: np.ndarray,
    materials: Sequence[Material],
    textures: Sequence[Texture],
    width: int,
    height: int,
    chunk: int = DEFAULT_CHUNK,
    raster: Raster | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Reference bake of one page.

    Args:
        xy: (F, 3, 2) page texel coordinates; e_front, e_back: (F, 3, 3);
            uv0: (F, 3, 2); material: (F,) int32 — as in stages.FaceData
            (float32 there, cast to float64 here).
        raster: :func:`rasterize` of ``xy`` at this size, if already at hand
            (the tests reuse its distances); computed otherwise.

    Returns:
        ``(L, covered, owner, area)``: L (H, W, 3) float64 (0 where uncovered),
        covered (H, W) bool, owner (H, W) int32 (-1 uncovered), area (H, W)
        float64 intersection area of the owner.
    """
    r = rasterize(xy, width, height, chunk) if raster is None else raster
    lum = np.zeros((height, width, 3))
    jj, ii = np.nonzero(r.owner >= 0)
    if jj.size:
        f = r.owner[jj, ii]
        lum[jj, ii] = luminance(
            r.bary[jj, ii],
            np.asarray(e_front)[f],
            np.asarray(e_back)[f],
            np.asarray(uv0)[f],
            np.asarray(material)[f],
            materials,
            textures,
        )
    return lum, r.owner >= 0, r.owner, r.area
