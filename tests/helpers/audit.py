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
) -> dict:
    """Compare another rasteriser's owner map with exact coverage and ownership.

    Args:
        xy: (F, 3, 2) page texel coordinates the other rasteriser drew.
        gpu_owner: (H, W) int owner map of the other rasteriser (-1 uncovered).
        ref: this module's :func:`rasterize` of the same page, if already at hand.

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
      ``ok``: missed_over_threshold == 0 and extra == 0.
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
    if mm.size:
        f = g[mm].astype(np.int64)
        valid = (f >= 0) & (f < xy64.shape[0])
        ix, iy = mm % width, mm // width
        a = np.zeros(mm.size)
        a[valid] = clip_area(xy64[f[valid]], ix[valid], iy[valid])
        noncov = int((a <= 0.0).sum())
        cen = np.stack([ix + 0.5, iy + 0.5], 1)
        _, d = nearest_barycentrics(xy64[np.clip(f, 0, max(xy64.shape[0] - 1, 0))], cen)
        d = np.where(valid, d, np.inf)
        gap = float(np.max(d - ref.dist.reshape(-1)[mm]))
    over = int((amax[mi] > missed_threshold).sum())
    return {
        "texels": npx,
        "ref_covered": int(ref_cov.sum()),
        "gpu_covered": int(gpu_cov.sum()),
        "missed": int(mi.size),
        "max_missed_area": float(amax[mi].max()) if mi.size else 0.0,
        "max_missed_area_sum": float(asum[mi].max()) if mi.size else 0.0,
        "missed_over_threshold": over,
        "missed_texels": np.stack([worst % width, worst // width], 1).astype(np.int64),
        "extra": int(extra.sum()),
        "extra_texels": np.stack([ei % width, ei // width], 1).astype(np.int64),
        "owner_mismatch": int(mm.size),
        "owner_mismatch_noncovering": noncov,
        "owner_mismatch_max_dist_gap": gap,
        "ok": over == 0 and int(extra.sum()) == 0,
    }
