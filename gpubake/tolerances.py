"""Accuracy tolerances, in one place, each justified by the arithmetic."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Tolerances:
    # GPU (float32) vs reference (float64) luminance, relative, 99.9th percentile.
    # L = color*tex*(kd*E+ + ktd*E-)/pi + ...: about 10 float32 roundings
    # (barycentrics, 3-term sums, bilinear weights, products), each <= 2^-24
    # = 6e-8 relative; plus the barycentrics of a clamped sample point, whose
    # error is relative to the triangle's extent (~1e-7 of the page coordinate
    # 2048 -> 1.2e-4 texel, over a triangle of >= 1 texel). 1e-5 leaves a
    # margin of ~10x over the typical worst case.
    rel_p999: float = 1e-5
    # Maximum relative error: the clamped-point case on slivers and texels
    # where the illuminance varies by orders of magnitude across a triangle.
    rel_max: float = 1e-4
    # Relative errors are max_c |L_gpu - L_ref| / max(max_c L_ref, rel_floor * L_page):
    # relative to the texel's largest channel (a channel 1e-5 of the others carries
    # the absolute error of the bilinear weights, not its own 24 bits) and floored
    # at rel_floor of the page's largest value.
    rel_floor: float = 1e-6
    # Texels below that floor are also bounded absolutely (the floored relative error
    # alone lets a texel 1e-10 of a 15-decade page be off by many times its value):
    # |L_gpu - L_ref| <= below_floor_abs * M + 2^-126, M the largest value any point
    # of the owning face can take (max over channels of color * max tex * (kd max E+
    # + ktd max E-) / pi + color * max tex * SelfLum). Every term of L is >= 0, so each
    # of the ~12 float32 roundings is <= 2^-24 of a partial result <= M, and the
    # barycentrics (double, rounded to float32; they sum to 1) move L by a few 2^-24
    # of the corners' spread <= M: < 1e-6 M in all; 1e-4 (rel_max) keeps the margin
    # of the clamped-point case on slivers. 2^-126: float32 flushes subnormals to 0.
    below_floor_abs: float = 1e-4
    # Coverage: texels that the GPU and the exact clipping disagree on may
    # only be ties, i.e. exact intersection area below this (texel^2)...
    tie_area: float = 1e-6
    # ...and at most this fraction of the covered texels.
    coverage_mismatch_fraction: float = 1e-4
    # Texels a sliver only grazes (owner's intersection area < tie_area): the
    # nearest point is then a near-tie between two almost parallel edges, which
    # float32 cannot resolve; the two candidates differ by the attribute's chord
    # error over the edges, a few 1e-3 on adversarial slivers. Bounded, not exact.
    tie_rel_max: float = 1e-2
    # Ownership: GPU and reference owners may differ only where the two faces' exact
    # distances from the texel centre differ, by at most this (texel; exact ties go
    # to the lowest face index in both, no mismatch allowed). The shader's distance
    # is exact 0 inside and otherwise double from exact inputs (error ~1e-16 x page
    # size), but goes through float32 gl_FragDepth = d / 0.75 (< 1 as
    # d <= 0.71 on a covered texel: rounding <= 2^-25) and a 24-bit unorm depth
    # buffer (step 2^-24): depths tie, and the first drawn face wins, only if d1, d2
    # differ by < 0.75 (2^-24 + 2 * 2^-25) = 0.75 * 2^-23 = 8.9e-8; the depth test is
    # monotone, so it never reverses a larger gap. (float32 length(), used before:
    # noise up to 3.4e-7, and 0 inside was not exact.)
    owner_dist_gap: float = 1e-7
    # Shader tone mapping vs its NumPy twin, in 8-bit steps: float32 vs
    # float64 before rounding can flip a value that lands on x.5 by one step.
    tonemap_lsb: int = 1


TOL = Tolerances()
