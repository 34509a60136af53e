"""Coverage audit: another rasteriser's owner map against gpubake.reference's exact
coverage and ownership (tests/test_reference.py, tests/test_bake_gl.py)."""

from __future__ import annotations

import numpy as np

from gpubake.reference import (
    DEFAULT_CHUNK,
    Raster,
    clip_area,
    coverage_pairs,
    nearest_barycentrics,
    rasterize,
)

__all__ = ["coverage_audit"]

def coverage_audit(
    xy: np.ndarray,
    width: int,
    height: int,
    gpu_owner: np.ndarray,
    chunk: int = DEFAULT_CHUNK,
    missed_threshold: float = 1e-6,
    ref: Raster | None = None,
    owner_gap: float | None = None,
    tie_area: float = 0.0,
) -> dict:
    """Compare another rasteriser's owner map with exact coverage and ownership.

    Args:
        xy: (F, 3, 2) page texel coordinates the other rasteriser drew.
        gpu_owner: (H, W) int owner map of the other rasteriser (-1 uncovered).
        ref: this module's :func:`rasterize` of the same page, if already at hand.
        owner_gap: if given, owner mismatches are tolerated only where the two
            faces' distances from the texel centre differ, by at most this (texel;
            near-ties the other rasteriser may resolve either way; an exact tie has
            one answer, the lowest face index), and ``ok`` also requires
            ``owner_mismatch_over_gap == 0``.
        tie_area: with owner_gap, also tolerate coverage ties: where the reference
            owner covers the texel with area < tie_area (the other rasteriser may
            not see it there) or the other's owner does with no greater distance,
            its owner must be the nearest (lowest index on exact ties; near-ties as
            above) of itself and the faces covering the texel with area >= tie_area.

    Returns a dict with
      ``texels``: W*H; ``ref_covered`` / ``gpu_covered``: covered-texel counts;
      ``missed``: covered exactly but -1 in gpu_owner; ``max_missed_area``:
      largest single-face intersection area among missed texels (0 if none),
      ``max_missed_area_sum``: largest summed area; ``missed_over_threshold``:
      missed texels whose max area > ``missed_threshold``;
      ``missed_texels``: (K, 2) int (ix, iy) of up to 100 worst misses;
      ``extra``: owned by gpu_owner but no face has positive area there;
      ``extra_texels``: up to 100 of them;
      ``owner_mismatch``: texels covered by both with a different owner;
      ``owner_mismatch_noncovering``: of those, where the gpu owner has area 0;
      ``owner_mismatch_max_dist_gap``: max over mismatches of
      dist(gpu owner) - dist(reference owner) (>= 0; small values mean near-ties);
      ``owner_mismatch_texels``: (K, 2) int (ix, iy) of all of them;
      ``owner_mismatch_gaps``: (K,) that gap per mismatch (inf for an owner id out
      of range); ``owner_mismatch_area``: (K,) exact area of the gpu owner on the
      texel; ``owner_mismatch_bary``: (K, 3) barycentrics of the gpu owner's nearest
      point to the centre (the reference's sample point had it been the owner);
      ``owner_mismatch_coverage_tie``: mismatches tolerated as coverage ties;
      ``owner_mismatch_over_gap``: the others with gap == 0 (an exact tie lost by
      the lowest face index), gap > owner_gap or a gpu owner of area 0 (0 when
      owner_gap is None);
      ``ok``: missed_over_threshold == 0 and extra == 0 (and, with owner_gap,
      owner_mismatch_over_gap == 0).
    """
    xy64 = np.asarray(xy, dtype=np.float64).reshape(-1, 3, 2)
    gpu_owner = np.asarray(gpu_owner).reshape(height, width)
    pairs = coverage_pairs(xy64, width, height, chunk)
    t = pairs.iy.astype(np.int64) * width + pairs.ix
    npx = width * height
    amax = np.zeros(npx)
    np.maximum.at(amax, t, pairs.area)
    asum = np.bincount(t, weights=pairs.area, minlength=npx)
    ref_cov = amax > 0.0
    g = gpu_owner.reshape(-1)
    gpu_cov = g >= 0
    missed = ref_cov & ~gpu_cov
    extra = gpu_cov & ~ref_cov
    mi = np.flatnonzero(missed)
    worst = mi[np.argsort(-amax[mi], kind="stable")][:100]
    ei = np.flatnonzero(extra)[:100]

    if ref is None:
        ref = rasterize(xy64, width, height, chunk)
    ro = ref.owner.reshape(-1)
    both = ref_cov & gpu_cov
    mm = np.flatnonzero(both & (ro != g))
    noncov = 0
    gap = 0.0
    gaps = np.zeros(0)
    area = np.zeros(0)
    bary = np.zeros((0, 3))
    if mm.size:
        f = g[mm].astype(np.int64)
        valid = (f >= 0) & (f < xy64.shape[0])
        ix, iy = mm % width, mm // width
        a = np.zeros(mm.size)
        a[valid] = clip_area(xy64[f[valid]], ix[valid], iy[valid])
        noncov = int((a <= 0.0).sum())
        area = a
        cen = np.stack([ix + 0.5, iy + 0.5], 1)
        bary, d = nearest_barycentrics(xy64[np.clip(f, 0, max(xy64.shape[0] - 1, 0))], cen)
        d = np.where(valid, d, np.inf)
        gaps = d - ref.dist.reshape(-1)[mm]
        gap = float(np.max(gaps))
    over = cover_tie = 0
    if owner_gap is not None and mm.size:
        near = (gaps > 0.0) & (gaps <= owner_gap) & (area > 0.0)
        tie = ~near & ((ref.area.reshape(-1)[mm] < tie_area) | ((area < tie_area) & (gaps <= 0)))
        for k in np.flatnonzero(tie):
            # the owner among itself and the faces that cover the texel for sure
            sel = np.flatnonzero((t == mm[k]) & (pairs.area >= tie_area) & (pairs.face != f[k]))
            if sel.size:
                _, dk = nearest_barycentrics(xy64[pairs.face[sel]], cen[[k] * sel.size])
                best = pairs.face[sel][dk == dk.min()].min()
                dg = d[k] - dk.min()
                tie[k] = dg < 0.0 or (dg == 0.0 and f[k] < best) or 0.0 < dg <= owner_gap
        cover_tie = int(tie.sum())
        over = int((~near & ~tie).sum())
    missed_over = int((amax[mi] > missed_threshold).sum())
    return {
        "texels": npx,
        "ref_covered": int(ref_cov.sum()),
        "gpu_covered": int(gpu_cov.sum()),
        "missed": int(mi.size),
        "max_missed_area": float(amax[mi].max()) if mi.size else 0.0,
        "max_missed_area_sum": float(asum[mi].max()) if mi.size else 0.0,
        "missed_over_threshold": missed_over,
        "missed_texels": np.stack([worst % width, worst // width], 1).astype(np.int64),
        "extra": int(extra.sum()),
        "extra_texels": np.stack([ei % width, ei // width], 1).astype(np.int64),
        "owner_mismatch": int(mm.size),
        "owner_mismatch_noncovering": noncov,
        "owner_mismatch_max_dist_gap": gap,
        "owner_mismatch_texels": np.stack([mm % width, mm // width], 1).astype(np.int64),
        "owner_mismatch_gaps": gaps,
        "owner_mismatch_area": area,
        "owner_mismatch_bary": bary,
        "owner_mismatch_coverage_tie": cover_tie,
        "owner_mismatch_over_gap": over,
        "ok": missed_over == 0 and int(extra.sum()) == 0 and over == 0,
    }
