"""Texture-aligned charts: faces laid out on their source texture's own texel grid.

Where TEXCOORD_0 is one affine map over a connected, planar patch of faces (floors,
walls, table tops, pictures: most of architecture), the patch is laid out in texture
pixel space: chart texel (i, j) *is* source texel (i, j), shifted by whole texture
periods where faces repeat a tiled texture side by side. Every texel centre of the
bake is then a source texel centre: the bake copies the texture (bilinear weights 0
and 1) instead of resampling it, and a viewer's bilinear lookup of the page
interpolates the texture as its own lookup of the source would.

Rules (:func:`aligned_groups`):

* two faces sharing a manifold edge (welded corners) join when they are coplanar
  (normals within :data:`NORMAL_COS`), their shared corners' texture pixel
  coordinates differ by the same whole number of periods (REPEAT: the texture size;
  MIRRORED_REPEAT: twice it; CLAMP_TO_EDGE: none), and each face's affine map
  predicts the other's far corner within the tolerance;
* a group (faces connected by such edges) is kept when one affine map of its plane,
  fitted by least squares, meets every corner within the tolerance; the map gives at
  least ``min_density`` texture pixels per metre in every direction (a chart never
  coarser than the untextured rule); and the group covers at least ``min_texels``
  texture pixels (smaller patches, such as the faces of a curved surface, would cost
  more gutter than they gain);
* faces of different TEXCOORD_1 islands never join: where the scene gives its own
  lightmap charts, a patch stays inside one of them;
* everything else (curved parametrisations, UV islands that do not join, textures
  coarser than ``min_density``, single faces larger than a page) keeps the
  resampling layout.

Tolerance: ``tol_px`` plus 1e-6 of the largest pixel coordinate involved. TEXCOORD_0
is float32 in glTF (relative rounding 2^-24 = 6e-8 of |uv|), and positions are
float32 too; 1e-6 leaves a margin of ~16 over both. Coordinates are first moved by
whole periods to around the mesh's mean, and faces beyond :data:`MAX_PX` pixels are
not aligned, so the tolerance stays within 0.12 px (a real seam of a few pixels far
out is never taken for a rounding error). Every face of a group is within
:data:`GROUP_NORMAL_COS` of its first face's normal.
"""

from __future__ import annotations

import numpy as np

from .graph import components, scatter_reduce
from .stages import WRAP_PERIOD

#: joined faces' unit normals have a dot product of at least this (~0.08 degrees)
NORMAL_COS = 1.0 - 1e-6
#: every face of a group is within this of its first face's normal (0.5 degrees): a
#: gently curved surface, whose neighbours all pass NORMAL_COS, is not one plane (its
#: density would drift and, bent far enough, its projection would fold)
GROUP_NORMAL_COS = float(np.cos(np.radians(0.5)))
#: texture pixel coordinates larger than this (after centring) are not aligned: float32
#: TEXCOORD_0 holds them to ~6e-8 of their size, which the tolerance follows (1e-6 |px|:
#: <= 0.1 px here); 1e5 px is a 180 m floor at 560 texels/m
MAX_PX = 1e5


def wrap_period(mode: int, n: int) -> float:
    """Texture pixels by which a coordinate may shift without changing the lookup
    (inf: none): :data:`gpubake.stages.WRAP_PERIOD` times the texture's size ``n``."""
    return WRAP_PERIOD[mode] * n


def _shift(d: np.ndarray, period: np.ndarray) -> np.ndarray:
    """Whole periods nearest to ``d`` (..., 2); 0 along an axis without a period."""
    fin = np.isfinite(period)
    k = np.zeros_like(d)
    k[..., fin] = np.round(d[..., fin] / period[fin])
    return k


def _face_maps(pos: np.ndarray, px: np.ndarray):
    """Per face: its plane's affine map to texture pixels,
    px(q) = px0 + DG @ (e1 . (q - p0), e2 . (q - p0)); DG (t, 2, 2)."""
    e1 = pos[:, 1] - pos[:, 0]
    e2 = pos[:, 2] - pos[:, 0]
    g11 = np.einsum("ij,ij->i", e1, e1)
    g12 = np.einsum("ij,ij->i", e1, e2)
    g22 = np.einsum("ij,ij->i", e2, e2)
    det = g11 * g22 - g12 * g12
    ok = det > 0
    inv = np.zeros((pos.shape[0], 2, 2))
    d = np.where(ok, det, 1.0)
    inv[:, 0, 0] = g22 / d
    inv[:, 1, 1] = g11 / d
    inv[:, 0, 1] = inv[:, 1, 0] = -g12 / d
    D = np.stack([px[:, 1] - px[:, 0], px[:, 2] - px[:, 0]], axis=-1)  # columns
    return e1, e2, D @ inv, ok


def _predict(f, q, pos, px, e1, e2, dg):
    r = q - pos[f, 0]
    c = np.stack([np.einsum("ij,ij->i", e1[f], r), np.einsum("ij,ij->i", e2[f], r)], axis=1)
    return px[f, 0] + np.einsum("ijk,ik->ij", dg[f], c)


def _pairs(vid: np.ndarray):
    """Manifold edges: (face a, corner of a, face b, corner of b) for the two corners of
    each edge shared by exactly two faces, the corners matched by vertex id."""
    a = vid.reshape(-1)
    b = vid[:, [1, 2, 0]].reshape(-1)
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    order = np.lexsort((hi, lo))
    lo_s, hi_s = lo[order], hi[order]
    same = (lo_s[1:] == lo_s[:-1]) & (hi_s[1:] == hi_s[:-1])
    start = np.concatenate([[True], ~same])
    run = np.cumsum(start) - 1
    count = np.bincount(run)
    first = np.nonzero(same & (count[run[1:]] == 2))[0]
    oa, ob = order[first], order[first + 1]  # edge occurrences f * 3 + e
    fa, ea = oa // 3, oa % 3
    fb, eb = ob // 3, ob % 3
    # corner of b holding a's corner ea (edges run between corners e and e + 1)
    cb0 = np.where(vid[fb, eb] == vid[fa, ea], eb, (eb + 1) % 3)
    cb1 = np.where(cb0 == eb, (eb + 1) % 3, eb)
    return oa, ob, fa, ea, (ea + 1) % 3, fb, cb0, cb1


def aligned_groups(pos: np.ndarray, uv0: np.ndarray, vid: np.ndarray,
                   size: tuple[int, int], wrap: tuple[int, int], min_density: float,
                   min_texels: float = 1024.0, tol_px: float = 0.02,
                   part: np.ndarray | None = None):
    """Faces whose TEXCOORD_0 is one affine map of their common plane (module doc).

    pos: (t, 3, 3) float64 metres; uv0: (t, 3, 2) float64; vid: (t, 3) int, welded
    vertex ids of the corners; size: the texture's (width, height); wrap: its (s, t)
    GL wrap modes; min_density: texture pixels per metre required along every
    direction; part: (t,) int or None, faces of different parts never join (the
    islands of a given TEXCOORD_1: the scene's own lightmap charts).

    Returns (label (t,) int64, -1 for faces left to the resampling layout, groups
    numbered 0..G-1 in order of their first face; px (t, 3, 2) float64 texture pixel
    coordinates (u W, v H) shifted per face by whole periods so that each group's
    faces meet; density (G,) float64 texels per metre, the geometric mean of the
    map's two singular values).
    """
    t = pos.shape[0]
    dim = np.array(size, np.float64)
    period = np.array([wrap_period(wrap[0], size[0]), wrap_period(wrap[1], size[1])])
    if t == 0:
        return np.full(0, -1, np.int64), uv0 * dim, np.zeros(0)
    # whole periods off the mesh's coordinates, around its mean (the lookups are the same):
    # tiles far from the origin keep float precision
    uvp = period / dim  # in texture coordinates: 1 (REPEAT), 2 (MIRRORED), inf (CLAMP)
    fin = np.isfinite(uvp)
    shift = np.zeros(2)
    shift[fin] = np.round(uv0.reshape(-1, 2).mean(axis=0)[fin] / uvp[fin]) * uvp[fin]
    px = (uv0 - shift) * dim
    e1, e2, dg, ok = _face_maps(pos, px)
    n = np.cross(e1, e2)
    nn = np.linalg.norm(n, axis=1)
    d1, d2 = px[:, 1] - px[:, 0], px[:, 2] - px[:, 0]
    area_px = 0.5 * np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])
    ok &= (nn > 0) & (area_px > 0) & np.isfinite(px).all(axis=(1, 2))
    nhat = n / np.where(nn > 0, nn, 1.0)[:, None]
    mag = np.abs(px).max(axis=(1, 2))
    ok &= mag <= MAX_PX

    # edges that join two faces
    oa, ob, fa, ca0, ca1, fb, cb0, cb1 = _pairs(vid)
    tol = tol_px + 1e-6 * np.maximum(mag[fa], mag[fb])
    good = ok[fa] & ok[fb] & (np.einsum("ij,ij->i", nhat[fa], nhat[fb]) >= NORMAL_COS)
    if part is not None:
        good &= part[fa] == part[fb]
    s0 = px[fa, ca0] - px[fb, cb0]
    s1 = px[fa, ca1] - px[fb, cb1]
    pfin = np.where(np.isfinite(period), period, 0.0)  # 0 where no shift is allowed
    k = _shift(s0, period)
    shift = k * pfin
    good &= (k == _shift(s1, period)).all(axis=1)
    good &= (np.abs(s0 - shift).max(axis=1) <= tol) & (np.abs(s1 - shift).max(axis=1) <= tol)
    oppa = 3 - ca0 - ca1
    oppb = 3 - cb0 - cb1
    pa = _predict(fa, pos[fb, oppb], pos, px, e1, e2, dg)
    pb = _predict(fb, pos[fa, oppa], pos, px, e1, e2, dg)
    good &= np.abs(pa - (px[fb, oppb] + shift)).max(axis=1) <= tol
    good &= np.abs(pb - (px[fa, oppa] - shift)).max(axis=1) <= tol
    slot = np.arange(3 * t, dtype=np.int64)
    slot[ob[good]] = oa[good]
    lab = components(slot.reshape(t, 3), 3 * t)
    ng = int(lab.max()) + 1
    _, ref = np.unique(lab, return_index=True)  # first face of each group

    # one affine map per group in its reference face's plane frame, least squares;
    # the periods each face is shifted by come from the map (twice: first the
    # reference face's own, then the fitted one)
    o = pos[ref, 0]
    a1 = e1[ref] / np.maximum(np.linalg.norm(e1[ref], axis=1), 1e-300)[:, None]
    a2 = np.cross(nhat[ref], a1)
    rel = pos - o[lab][:, None, :]
    st = np.stack([np.einsum("ijk,ik->ij", rel, a1[lab]),
                   np.einsum("ijk,ik->ij", rel, a2[lab])], axis=-1)  # (t, 3, 2)
    basis = np.concatenate([np.ones((t, 3, 1)), st], axis=-1)  # (t, 3, 3)
    ata = np.zeros((ng, 3, 3))
    for i in range(3):
        for j in range(i, 3):
            ata[:, i, j] = ata[:, j, i] = np.bincount(
                lab, (basis[:, :, i] * basis[:, :, j]).sum(axis=1), minlength=ng)
    solvable = np.abs(np.linalg.det(ata)) > 0
    ata[~solvable] = np.eye(3)
    pred0 = _predict(ref[lab], pos[:, 0], pos, px, e1, e2, dg)
    for _ in range(2):
        kf = _shift(px[:, 0] - pred0, period)  # (t, 2)
        sh = px - (kf * pfin)[:, None, :]
        atb = np.stack([np.stack([np.bincount(lab, (basis[:, :, i] * sh[:, :, c]).sum(axis=1),
                                              minlength=ng) for i in range(3)], axis=1)
                        for c in range(2)], axis=2)  # (ng, 3, 2)
        coef = np.linalg.solve(ata, atb)  # (ng, 3, 2): rows 1, s, t
        pred0 = np.einsum("ik,ikc->ic", basis[:, 0], coef[lab])
    fit = np.einsum("ijk,ikc->ijc", basis, coef[lab])
    res = np.zeros(ng)
    scatter_reduce(np.maximum, res, lab, np.abs(sh - fit).max(axis=(1, 2)))
    gmag = np.zeros(ng)
    scatter_reduce(np.maximum, gmag, lab, np.abs(sh).max(axis=(1, 2)))
    allok = np.ones(ng, bool)
    scatter_reduce(np.logical_and, allok, lab, ok)
    scatter_reduce(np.logical_and, allok, lab,
                   np.einsum("ij,ij->i", nhat, nhat[ref][lab]) >= GROUP_NORMAL_COS)
    m = np.transpose(coef[:, 1:, :], (0, 2, 1))  # (ng, 2, 2): px per metre along (s, t)
    sv = np.linalg.svd(m, compute_uv=False)
    area = np.bincount(lab, area_px, minlength=ng)
    keep = (allok & solvable & (res <= tol_px + 1e-6 * gmag)
            & (sv[:, 1] >= min_density * (1.0 - 1e-9)) & (area >= min_texels))
    new = np.cumsum(keep) - 1
    label = np.where(keep[lab], new[lab], -1)
    density = np.sqrt(sv[keep, 0] * sv[keep, 1])
    return label, sh, density
