"""Scene luminance statistics and global tone-mapping operators (NumPy twins of
``shaders/tonemap.glsl``).

The bake produces physical luminance ``L`` (cd/m², linear RGB float32, one
value per texel) in lightmap pages.  The point of the method is that the
*non-linear* display mapping is applied to the final luminance, so this
module only ever sees final ``L``:

1. :func:`accumulate_stats` computes :class:`SceneStats` **once per scene**
   over all pages (streamed one page at a time; see "Statistics" below).
2. An operator turns world luminance ``Y`` into display-linear luminance
   ``Yd`` in [0, 1]: :func:`exposure`, :func:`reinhard` (the default),
   :func:`drago`, :func:`ward_histogram`.  :func:`tone_curve` returns the
   same thing as a pure function ``f(Y) -> Yd`` with every scene constant
   already folded in.
3. :func:`tonemap_rgb` keeps the colour (``RGB * Yd / Y``, 0 where ``Y = 0``),
   clips each channel to [0, 1] and applies the piecewise sRGB curve
   (:func:`srgb_encode`, not a 2.2 power).  Quantisation and dither are done
   elsewhere (``gpubake.post``).

Luminance
---------
``Y = w · RGB`` with CIE Y weights of the RGB primaries: ``"rec709"``
(0.2126, 0.7152, 0.0722, the default) or ``"radiance"`` (0.265, 0.670,
0.065, Radiance's standard primaries).  Every texel value is in cd/m², so
there is no 179 lm/W factor anywhere in gpubake.

Statistics
----------
Over *covered* texels only (the ``covered`` mask; gutter and uncovered texels
never enter, they are not floored with an epsilon), weighted by the world
area of each texel (``weights``, m²; ``None`` = 1 per texel), in float64:

* ``texels``/``area``: all covered texels, zero-luminance ones included;
* ``log_mean`` (ln of the log-average ``Lwa``), ``y_min``, ``y_max``: over
  covered texels with ``Y > 0``; zero-luminance texels are *counted*
  (``zero_texels``, ``zero_area``) but excluded from every log statistic;
* a 100-bin histogram of ``ln Y``.

Two-pass design (memory does not grow with the number of pages): pass 1
gathers counts, sums, ``y_min`` and ``y_max``; pass 2 bins ``ln Y`` between
limits fixed by pass 1.  The limits are exactly those of Radiance ``pcond``
(``comphist`` in pcond3.c) so that :func:`ward_histogram` consumes the
histogram unchanged: ``hist_hi = ln(min(1.01 y_max, 1e7))`` and, when
``y_min >= 1e-7``, ``hist_lo = hist_hi - (hist_hi - ln y_min) * 100/99``
(the bottom bin is an empty duplicate, pcond's "duplicate bottom bin"),
else ``hist_lo = ln 1e-7``.  As in pcond a sample enters the histogram only
if ``exp(hist_lo) + 1e-6 <= Y < exp(hist_hi) - 1e-6``.
``accumulate_stats`` therefore needs a re-iterable source of pages (a list,
or a callable returning a fresh iterator, e.g. one that re-reads the pages
from disk); :class:`StatsAccumulator` exposes the two passes directly.

Operators (global, each ``Y_world -> Y_display in [0, 1]``)
-----------------------------------------------------------
``exposure``
    ``Yd = clamp(sf * Y)``; ``sf`` manual (``ExposureParams.scale``,
    1/(cd/m²)) or Ward 1994 contrast-based:
    ``sf = (1/Ldmax) ((1.219 + (Ldmax/2)^0.4) / (1.219 + Lwa^0.4))^2.5``.
``reinhard`` (default)
    Reinhard et al. 2002, global: ``Lm = a/Lwa Y``,
    ``Yd = Lm (1 + Lm/Lwhite²) / (1 + Lm)``, ``a = 0.18``,
    ``Lwhite = a/Lwa * white`` with ``white = y_max`` by default (so the
    scene maximum maps to exactly 1).  Invariant under a global scale of L.
``drago``
    Drago et al. 2003 adaptive logarithmic mapping, bias 0.85, Ldmax 100:
    ``Yw = min(Y/Lwa, Lmax)``, ``Lmax = y_max/Lwa``,
    ``Yd = clamp(Ldmax/100 / log10(Lmax+1) * ln(Yw+1) / ln(2 + 8 (Yw/Lmax)^(ln b / ln 0.5)))``.
    (For ``Lmax > ~1e5`` the published curve overshoots 1 below ``Lmax`` and
    falls back to 1 at ``Lmax``; the clamp, and the ``min`` above for inputs
    beyond the scene maximum, keep it monotonic.)  Scale invariant.
``ward-histogram``
    Ward Larson, Rushmeier & Piatko 1997 histogram adjustment, done as Radiance
    ``pcond`` 3.19 does it (``mkbrmap``/``mkcumf``/``cf``/``BLw``/``clampf``/
    ``htcontrs`` in pcond3.c, ``check2do``/``mapimage`` in pcond.c): 100 bins,
    Ldmax 100 cd/m², Lddyn 100 (note: pcond's own default is ``-d 32``),
    ceiling iteration with tolerance 0.025 of the histogram total, the
    linear ceiling (``pcond``) or human contrast sensitivity
    (``human_contrast=True``, ``pcond -s``), and pcond's linear fallback when
    the scene fits the display or no compression is needed.  The result is a
    1-D lookup table :class:`WardLUT`: display brightness ``ln Ld`` at the 101
    bin edges of ``ln Y``; between edges it is linearly interpolated (which is
    exactly pcond's ``cf``), then ``Yd = (Ld - Ldmin)/(Ldmax - Ldmin)``.
    The GPU fetches the same 101 values from a 101x1 R32F texture with
    ``texelFetch`` and mixes them itself (no hardware filtering, whose 8-bit
    weights would not match).  Differences from pcond, all because a
    lightmap is not a picture seen from a view point: no foveal (1°)
    downsampling and no random point samples -- every covered texel is a
    sample, weighted by its area; no veil, acuity or scotopic colour loss
    (those are pcond ``-h`` extras, not global operators); zero-luminance
    texels do not pull the histogram floor down to 1e-7.

GPU twins
---------
:func:`shader_setup` returns the ``#define`` and the uniform values (and the
Ward LUT) for ``shaders/tonemap.glsl``, computed here in float64 from the
same formulas, so that the shader and :func:`tonemap_rgb` agree to +-1 in
8 bits.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np

# --------------------------------------------------------------------------- luminance

Y_WEIGHTS: dict[str, tuple[float, float, float]] = {
    "rec709": (0.2126, 0.7152, 0.0722),
    "radiance": (0.265, 0.670, 0.065),
}

#: CIE 1931 (x, y) of the red, green and blue primaries and of the white point, in the
#: order of OpenEXR's ``chromaticities`` attribute (what ``--hdr`` pages declare). The
#: Y weights above are the Y row of each space's RGB -> XYZ matrix (tests check it):
#: rec709 is ITU-R BT.709 / sRGB with D65 white; radiance is Radiance's standard
#: primaries (color.h: 0.640 0.330, 0.290 0.600, 0.150 0.060) with the equal-energy
#: white E (1/3, 1/3), so its RGB (1, 1, 1) is achromatic E, not D65.
CHROMATICITIES: dict[str, tuple[float, ...]] = {
    "rec709": (0.640, 0.330, 0.300, 0.600, 0.150, 0.060, 0.3127, 0.3290),
    "radiance": (0.640, 0.330, 0.290, 0.600, 0.150, 0.060, 1 / 3, 1 / 3),
}

HIST_BINS = 100
LMIN = 1e-7  # pcond: minimum visible world luminance
LMAX = 1e7  # pcond.h 3.16 (2025): maximum visible world luminance (older: 1e5)
FTINY = 1e-6  # Radiance's FTINY (used by pcond's histogram limits)
CVRATIO = 0.025  # pcond: fraction of samples allowed above the ceiling


def y_weights(primaries: str = "rec709") -> tuple[float, float, float]:
    try:
        return Y_WEIGHTS[primaries]
    except KeyError:
        raise ValueError(
            f"unknown primaries {primaries!r}; expected one of {sorted(Y_WEIGHTS)}"
        ) from None


def luminance(rgb: np.ndarray, primaries: str = "rec709") -> np.ndarray:
    """CIE Y of linear RGB ``(..., 3)``; float32 in, float32 out (float64 stays float64)."""
    rgb = np.asarray(rgb)
    if rgb.shape[-1] != 3:
        raise ValueError(f"expected (..., 3) RGB, got shape {rgb.shape}")
    dt = np.float64 if rgb.dtype == np.float64 else np.float32
    w = np.asarray(y_weights(primaries), dtype=dt)
    r, g, b = (rgb[..., i].astype(dt, copy=False) for i in range(3))
    return r * w[0] + g * w[1] + b * w[2]


# the piecewise sRGB curve (IEC 61966-2-1) lives in gpubake.post: one implementation
from .post import srgb_decode, srgb_encode  # noqa: E402,F401

# --------------------------------------------------------------------------- statistics


@dataclass(frozen=True)
class SceneStats:
    """Scene luminance statistics (see module docstring for the exact definitions).

    ``hist[i]`` is the area of covered texels with ``ln Y`` in
    ``[hist_lo + i*d, hist_lo + (i+1)*d)``, ``d = (hist_hi - hist_lo)/100``.
    """

    primaries: str
    texels: int
    area: float
    zero_texels: int
    zero_area: float
    log_mean: float
    y_min: float
    y_max: float
    hist: np.ndarray = field(repr=False, compare=False)  # read-only (100,) float64
    hist_lo: float
    hist_hi: float
    hist_log_mean: float
    #: False when the histogram pass was skipped (no operator needed it): ``hist`` is
    #: then all zeros and ``hist_lo == hist_hi == 0``
    has_histogram: bool = True

    @property
    def positive_area(self) -> float:
        return self.area - self.zero_area

    @property
    def log_average(self) -> float:
        """Lwa = exp(area-weighted mean of ln Y over covered texels with Y > 0); 0 if none."""
        return math.exp(self.log_mean) if self.texels > self.zero_texels else 0.0

    @property
    def hist_total(self) -> float:
        return float(self.hist.sum())

    @property
    def bin_edges(self) -> np.ndarray:
        """The 101 ln-luminance edges of the histogram bins."""
        return np.linspace(self.hist_lo, self.hist_hi, HIST_BINS + 1)


def _hist_limits(y_min: float, y_max: float) -> tuple[float, float, float, float]:
    """pcond comphist(): (bwmin, bwmax, lwmin, lwmax)."""
    lwmax = min(1.01 * y_max, LMAX)
    bwmax = math.log(lwmax)
    if y_min < LMIN:
        lwmin, bwmin = LMIN, math.log(LMIN)
    else:  # duplicate bottom bin
        bwmin = bwmax - (bwmax - math.log(y_min)) * HIST_BINS / (HIST_BINS - 1)
        lwmin = math.exp(bwmin)
    return bwmin, bwmax, lwmin, lwmax


#: longest run of texels whose mantissas StatsAccumulator.add_grouped multiplies (each
#: in [1, 2): the product stays below 2^512, and its rounding below 512 ulp)
GROUP_RUN = 512
#: runs shorter than this on average (pages of small faces): add_grouped takes the log
#: of every texel instead (a reduceat per run of a few texels costs more than the logs)
GROUP_SHORT = 8
_MANTISSA = np.int64((1 << 52) - 1)
_ONE_BITS = np.int64(1023 << 52)
_LN2 = math.log(2.0)


def _runs(group: np.ndarray, group_w: np.ndarray, change: np.ndarray | None = None
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(starts, weights, lengths) of the runs of equal ``group`` (cut every
    :data:`GROUP_RUN` texels too), the weights checked. change: ``group[1:] !=
    group[:-1]`` when the caller has it."""
    n = group.size
    cut = np.zeros(n, dtype=bool)
    cut[::GROUP_RUN] = True
    cut[1:] |= group[1:] != group[:-1] if change is None else change
    starts = np.flatnonzero(cut)
    run_w = group_w[group[starts]]
    w_lo, w_hi = float(run_w.min()), float(run_w.max())
    if not (w_lo >= 0.0 and math.isfinite(w_hi)):
        raise ValueError("texel weights must be finite and >= 0")
    lens = np.diff(starts, append=n)
    return starts, run_w, lens


class StatsAccumulator:
    """The two passes of :func:`accumulate_stats`, for callers that stream pages themselves.

    ``for p in pages: acc.add(...)``; then ``for p in pages: acc.add_histogram(...)``;
    then ``acc.result()``.  Both passes must see the same pages.
    """

    def __init__(self, primaries: str = "rec709") -> None:
        y_weights(primaries)
        self.primaries = primaries
        self.texels = 0
        self.area = 0.0
        self.zero_texels = 0
        self.zero_area = 0.0
        self._logsum = 0.0
        self.y_min = math.inf
        self.y_max = 0.0
        self.hist = np.zeros(HIST_BINS, dtype=np.float64)
        self._hist_logsum = 0.0
        self._limits: tuple[float, float, float, float] | None = None
        self._pass2_texels = 0

    def _page(self, L, covered, weights):
        L = np.asarray(L)
        if L.ndim != 3 or L.shape[2] != 3:
            raise ValueError(f"expected an (H, W, 3) luminance page, got shape {L.shape}")
        cov = np.asarray(covered, dtype=bool)
        if cov.shape != L.shape[:2]:
            raise ValueError(f"covered mask {cov.shape} does not match page {L.shape[:2]}")
        y = luminance(L[cov].astype(np.float64), self.primaries)
        if weights is None:
            w = np.ones_like(y)
        else:
            w = np.broadcast_to(np.asarray(weights, dtype=np.float64), cov.shape)[cov]
        return y, w

    @staticmethod
    def _check(y: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, tuple]:
        """(y, w) as float64 arrays, validated, and (min y, max y) (None when empty):
        the extremes stand in for the finiteness checks (a NaN propagates through both,
        an infinity is one of them)."""
        y = np.asarray(y, dtype=np.float64)
        w = np.asarray(w, dtype=np.float64)
        if y.shape != w.shape or y.ndim != 1:
            raise ValueError(f"y {y.shape} and w {w.shape} must be equal-length 1-D arrays")
        if not y.size:
            return y, w, None
        w_lo, w_hi = float(w.min()), float(w.max())
        if not (w_lo >= 0.0 and math.isfinite(w_hi)):
            raise ValueError("texel weights must be finite and >= 0")
        lo, hi = float(y.min()), float(y.max())
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise ValueError(f"{int((~np.isfinite(y)).sum())} covered texels have non-finite L")
        return y, w, (lo, hi)

    def add(self, L: np.ndarray, covered: np.ndarray, weights: np.ndarray | None = None) -> None:
        """Pass 1: counts, area, log sum, min and max of one page."""
        self.add_values(*self._page(L, covered, weights))

    def add_values(self, y: np.ndarray, w: np.ndarray) -> None:
        """Pass 1 over compact arrays: ``y`` (n,) float64 CIE Y of the covered texels
        (:func:`luminance` in float64 of the float32 page), ``w`` (n,) their weights."""
        if self._limits is not None:
            raise RuntimeError("pass 1 is over (add_histogram was called)")
        y, w, ext = self._check(y, w)
        self.texels += int(y.size)
        self.area += float(w.sum())
        if ext is None:
            return
        lo, hi = ext
        if lo <= 0.0:  # texels of zero (or negative) Y: counted apart, not in the log mean
            pos = y > 0.0
            npos = int(pos.sum())
            self.zero_texels += int(y.size - npos)
            self.zero_area += float(w[~pos].sum())
            if not npos:
                return
            y, w = y[pos], w[pos]
            lo = float(y.min())
        self._logsum += float(np.dot(w, np.log(y)))
        self.y_min = min(self.y_min, lo)
        self.y_max = max(self.y_max, hi)

    def add_grouped(self, y: np.ndarray, group: np.ndarray, group_w: np.ndarray) -> None:
        """Pass 1 as ``add_values(y, group_w[group])``, for texels whose weights come in
        groups (the pipeline: a face's texels share its texel area): ``y`` (n,) float64
        CIE Y, ``group`` (n,) integer indices into ``group_w`` (G,) float64.

        The same counts and extremes; the sums are taken per run of at most
        :data:`GROUP_RUN` consecutive texels of one group (a run's log sum is the log
        of the product of its mantissas plus its exponents times ln 2: one ``log`` per
        run instead of per texel, ~2x cheaper where runs are long), so they differ from
        ``add_values``' in float64 rounding only (relative ~1e-13; tests/test_colour.py).
        Where a group's runs are shorter than :data:`GROUP_SHORT` texels on average (a
        page of small faces) this is ``add_values(y, group_w[group])`` itself."""
        if self._limits is not None:
            raise RuntimeError("pass 1 is over (add_histogram was called)")
        y = np.asarray(y, dtype=np.float64)
        group = np.asarray(group)
        group_w = np.asarray(group_w, dtype=np.float64)
        if y.shape != group.shape or y.ndim != 1:
            raise ValueError(f"y {y.shape} and group {group.shape} must be equal-length 1-D "
                             "arrays")
        if not y.size:
            return
        change = group[1:] != group[:-1]
        if (np.count_nonzero(change) + 1) * GROUP_SHORT > y.size:
            self.add_values(y, group_w[group])  # short runs (small faces): a log per texel
            return
        starts, run_w, lens = _runs(group, group_w, change)
        lo, hi = float(y.min()), float(y.max())
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise ValueError(f"{int((~np.isfinite(y)).sum())} covered texels have non-finite L")
        self.texels += int(y.size)
        self.area += float(np.dot(lens, run_w))
        if lo <= 0.0:  # texels of zero (or negative) Y: counted apart, not in the log mean
            pos = y > 0.0
            npos = int(pos.sum())
            self.zero_texels += int(y.size - npos)
            self.zero_area += float(np.dot(np.add.reduceat(~pos, starts, dtype=np.int64),
                                               run_w))
            if not npos:
                return
            y, group = y[pos], group[pos]
            starts, run_w, lens = _runs(group, group_w)
            lo = float(y.min())
        self.y_min = min(self.y_min, lo)
        self.y_max = max(self.y_max, hi)
        # y > 0 here, and a normal float64 (the products of float32 channels and weights)
        bits = y.view(np.int64)
        exps = np.add.reduceat(bits >> 52, starts) - 1023 * lens  # unbiased, summed per run
        mant = np.bitwise_and(bits, _MANTISSA)
        np.bitwise_or(mant, _ONE_BITS, out=mant)  # each texel's mantissa in [1, 2)
        prod = np.multiply.reduceat(mant.view(np.float64), starts)  # < 2^GROUP_RUN: finite
        self._logsum += float(np.dot(run_w, np.log(prod))) + _LN2 * float(np.dot(run_w, exps))

    def add_histogram(
        self, L: np.ndarray, covered: np.ndarray, weights: np.ndarray | None = None
    ) -> None:
        """Pass 2: bin ln Y of one page between the limits fixed by pass 1."""
        self.add_histogram_values(*self._page(L, covered, weights))

    def add_histogram_values(self, y: np.ndarray, w: np.ndarray) -> None:
        """Pass 2 over compact arrays (as :meth:`add_values`)."""
        if self._limits is None:
            self._limits = (
                _hist_limits(self.y_min, self.y_max) if self.y_max > 0 else (0.0, 0.0, 0.0, 0.0)
            )
        y, w, _ = self._check(y, w)
        self._pass2_texels += int(y.size)
        bwmin, bwmax, lwmin, lwmax = self._limits
        if bwmax <= bwmin:
            return
        sel = (y >= lwmin + FTINY) & (y < lwmax - FTINY)
        if not sel.any():
            return
        b = np.log(y[sel])
        ws = w[sel]
        idx = (HIST_BINS * (b - bwmin) / (bwmax - bwmin)).astype(np.int64)
        # With a duplicated bottom bin every sample is >= y_min = exp(edge 1): bin 0 is
        # empty by construction.  (pcond leaves the texel at exactly y_min to float
        # rounding, which puts it in bin 0 or 1; this bounds the pcond comparison.)
        np.clip(idx, 1 if self.y_min >= LMIN else 0, HIST_BINS - 1, out=idx)
        self.hist += np.bincount(idx, weights=ws, minlength=HIST_BINS)
        self._hist_logsum += float(np.dot(ws, b))

    def result(self, histogram: bool = True) -> SceneStats:
        """The statistics; ``histogram=False``: pass 2 was skipped on purpose (no
        operator needs the histogram), see :attr:`SceneStats.has_histogram`."""
        if not histogram:
            if self._limits is not None:
                raise RuntimeError("pass 2 ran: ask for the histogram")
            self._limits = (0.0, 0.0, 0.0, 0.0)
            self._pass2_texels = self.texels
        if self._limits is None and self.y_max > 0:
            raise RuntimeError("pass 2 (add_histogram) was not run")
        if self._limits is not None and self._pass2_texels != self.texels:
            raise RuntimeError(
                f"pass 2 saw {self._pass2_texels} covered texels, pass 1 saw {self.texels}"
            )
        pos_area = self.area - self.zero_area
        has_pos = self.texels > self.zero_texels
        if has_pos and pos_area > 0:
            log_mean = self._logsum / pos_area
        elif has_pos:  # positive texels but all with zero weight
            log_mean = 0.0
        else:
            log_mean = -math.inf
        bwmin, bwmax = (self._limits or (0.0, 0.0, 0.0, 0.0))[:2]
        htot = float(self.hist.sum())
        hist = self.hist.copy()
        hist.flags.writeable = False
        return SceneStats(
            primaries=self.primaries,
            texels=self.texels,
            area=self.area,
            zero_texels=self.zero_texels,
            zero_area=self.zero_area,
            log_mean=log_mean,
            y_min=self.y_min if has_pos else 0.0,
            y_max=self.y_max,
            hist=hist,
            hist_lo=bwmin,
            hist_hi=bwmax,
            hist_log_mean=self._hist_logsum / htot if htot > 0 else log_mean,
            has_histogram=histogram,
        )


PageSource = Iterable | Callable[[], Iterable]


def accumulate_stats(pages: PageSource, primaries: str = "rec709") -> SceneStats:
    """Scene statistics over all pages, streamed (two passes over ``pages``).

    ``pages``: a re-iterable (list, tuple, ...) or a zero-argument callable returning
    a fresh iterable, of ``(L, covered)`` or ``(L, covered, weights)``:
    ``L`` (H, W, 3) float32 cd/m², ``covered`` (H, W) bool, ``weights`` (H, W)
    world area per texel (or a scalar, or None for 1).  Only one page is held at a
    time by this function.
    """

    def fresh() -> Iterable:
        if callable(pages):
            return pages()  # a fresh iterable on every call
        src = pages
        if iter(src) is src:
            raise TypeError(
                "accumulate_stats makes two passes: pass a list or a callable returning "
                "a fresh iterator of pages, not a one-shot iterator"
            )
        return src

    def unpack(item):
        if len(item) == 2:
            return item[0], item[1], None
        if len(item) == 3:
            return item
        raise ValueError("each page must be (L, covered) or (L, covered, weights)")

    acc = StatsAccumulator(primaries)
    for item in fresh():
        acc.add(*unpack(item))
    for item in fresh():
        acc.add_histogram(*unpack(item))
    return acc.result()


# --------------------------------------------------------------------------- operators


@dataclass(frozen=True)
class ExposureParams:
    """``scale`` (1/(cd/m²)): manual ``Yd = scale*Y``; None: Ward 1994 automatic scale."""

    scale: float | None = None
    ldmax: float = 100.0


@dataclass(frozen=True)
class ReinhardParams:
    """``key`` a; ``white`` world luminance (cd/m²) mapped to 1 (None: the scene maximum)."""

    key: float = 0.18
    white: float | None = None


@dataclass(frozen=True)
class DragoParams:
    bias: float = 0.85
    ldmax: float = 100.0


@dataclass(frozen=True)
class WardHistogramParams:
    """pcond's ``-u`` (ldmax), ``-d`` (lddyn) and ``-s`` (human_contrast)."""

    ldmax: float = 100.0
    lddyn: float = 100.0
    human_contrast: bool = False


OPERATORS = ("exposure", "reinhard", "drago", "ward-histogram")
DEFAULT_OPERATOR = "reinhard"
_PARAMS = {
    "exposure": ExposureParams,
    "reinhard": ReinhardParams,
    "drago": DragoParams,
    "ward-histogram": WardHistogramParams,
}


def default_params(op: str):
    try:
        return _PARAMS[op]()
    except KeyError:
        raise ValueError(
            f"unknown tone-mapping operator {op!r}; expected one of {OPERATORS}"
        ) from None


def ward_auto_scale(lwa: float, ldmax: float = 100.0) -> float:
    """Ward 1994 contrast-based scale factor, world cd/m² -> display [0, 1]."""
    return (1.0 / ldmax) * ((1.219 + (ldmax / 2.0) ** 0.4) / (1.219 + lwa**0.4)) ** 2.5


def _y64(y) -> np.ndarray:
    return np.asarray(y, dtype=np.float64)


def _out(yd: np.ndarray, like) -> np.ndarray:
    yd = np.clip(np.nan_to_num(yd, nan=0.0), 0.0, 1.0)
    return yd.astype(np.float32) if np.asarray(like).dtype == np.float32 else yd


def exposure_scale(stats: SceneStats, params: ExposureParams = ExposureParams()) -> float:
    if params.scale is not None:
        return float(params.scale)
    lwa = stats.log_average
    return ward_auto_scale(lwa, params.ldmax) if lwa > 0 else 0.0


def exposure(Y, stats: SceneStats, params: ExposureParams = ExposureParams()) -> np.ndarray:
    return _out(_y64(Y) * exposure_scale(stats, params), Y)


def _reinhard_consts(stats: SceneStats, params: ReinhardParams) -> tuple[float, float]:
    lwa = stats.log_average
    if lwa <= 0:
        return 0.0, 1.0
    scale = params.key / lwa
    white = stats.y_max if params.white is None else float(params.white)
    lwhite = scale * white
    return scale, (1.0 / (lwhite * lwhite) if lwhite > 0 else 0.0)


def _reinhard_white(stats: SceneStats, params: ReinhardParams) -> float:
    """The world luminance mapped to white (0: none, a black scene)."""
    if stats.log_average <= 0:
        return 0.0
    return stats.y_max if params.white is None else float(params.white)


def reinhard(Y, stats: SceneStats, params: ReinhardParams = ReinhardParams()) -> np.ndarray:
    scale, inv_w2 = _reinhard_consts(stats, params)
    lm = np.maximum(_y64(Y), 0.0) * scale
    with np.errstate(over="ignore", invalid="ignore"):
        yd = (lm / (1.0 + lm)) * (1.0 + lm * inv_w2)  # same order as tonemap.glsl
    # at and above the white luminance the curve is >= 1 (clipped to 1): exactly 1 there,
    # so that rounding just above it (1 - 2^-53) cannot dip below its value at white (the
    # GL twin's float32 result there is 255 in 8 bits either way)
    white = _reinhard_white(stats, params)
    top = np.isinf(lm) | ((_y64(Y) >= white) if white > 0 else False)
    yd = np.where(top, 1.0, yd)
    return _out(yd, Y)


def _drago_consts(stats: SceneStats, params: DragoParams) -> tuple[float, float, float, float]:
    """(1/Lwa, Lmax/Lwa, bias exponent, normalisation); zeros when the scene is black."""
    lwa = stats.log_average
    if lwa <= 0 or stats.y_max <= 0:
        return 0.0, 1.0, 1.0, 0.0
    lmax = stats.y_max / lwa
    p = math.log(params.bias) / math.log(0.5)
    norm = params.ldmax * 0.01 / math.log10(lmax + 1.0)
    return 1.0 / lwa, lmax, p, norm


def drago(Y, stats: SceneStats, params: DragoParams = DragoParams()) -> np.ndarray:
    inv_lwa, lmax, p, norm = _drago_consts(stats, params)
    yw = np.minimum(np.maximum(_y64(Y), 0.0) * inv_lwa, lmax)
    yd = norm * np.log1p(yw) / np.log(2.0 + 8.0 * np.power(yw / lmax, p))
    # the curve's value at Lmax is exactly Ldmax/100; capping there (and returning it
    # from Lmax on) keeps the output monotonic where rounding or the published curve's
    # overshoot below Lmax would not
    top = params.ldmax * 0.01 if norm > 0 else 0.0
    yd = np.where(yw >= lmax, top, np.minimum(yd, top))
    return _out(yd, Y)


# ---- Ward Larson 1997 histogram adjustment, as Radiance pcond 3.19


def htcontrs(La) -> np.ndarray:
    """Human threshold contrast sensitivity dL(La) (Ferwerda et al. 1996; pcond3.c)."""
    La = np.asarray(La, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        l10 = np.log10(La)
        rod = np.power(np.maximum(0.405 * l10 + 1.6, 0.0), 2.18) - 2.86
        cone = np.power(np.maximum(0.249 * l10 + 0.65, 0.0), 2.7) - 0.72
        l10dL = np.where(
            l10 < -1.44,
            rod,
            np.where(l10 < -0.0184, l10 - 0.395, np.where(l10 < 1.9, cone, l10 - 1.255)),
        )
        out = np.exp(math.log(10.0) * l10dL)
    return np.where(La < 1.148e-4, 1.38e-3, out)


@dataclass(frozen=True)
class WardLUT:
    """A Ward/pcond brightness map.

    Histogram mode (``linear_scale == 0``): ``Yd = 0`` for ``Y <= 1e-7``, else
    ``b = clamp(ln Y, bmin, bmax)``, ``t = 100 (b - bmin)/(bmax - bmin)``,
    ``i = min(floor t, 99)``, ``Bd = mix(table[i], table[i+1], t - i)``,
    ``Yd = clamp((exp(Bd) - ldmin)/(ldmax - ldmin))``.
    Linear mode (``linear``, pcond's fallback): ``Yd = clamp(linear_scale * Y)``.
    """

    table: np.ndarray = field(repr=False)  # (101,) display brightness ln(Ld) at bin edges
    bmin: float
    bmax: float
    ldmin: float
    ldmax: float
    linear: bool = False
    linear_scale: float = 0.0
    iterations: int = 0

    def __call__(self, Y) -> np.ndarray:
        y = np.maximum(_y64(Y), 0.0)
        if self.linear:
            return _out(y * self.linear_scale, Y)
        with np.errstate(divide="ignore"):
            b = np.clip(np.log(np.maximum(y, LMIN)), self.bmin, self.bmax)
        t = HIST_BINS * (b - self.bmin) / (self.bmax - self.bmin)
        i = np.minimum(t.astype(np.int64), HIST_BINS - 1)
        x = t - i
        bd = self.table[i] * (1.0 - x) + self.table[i + 1] * x
        yd = (np.exp(bd) - self.ldmin) / (self.ldmax - self.ldmin)
        return _out(np.where(y <= LMIN, 0.0, yd), Y)

    def world_to_display_luminance(self, Lw) -> np.ndarray:
        """pcond's ``Lb(BLw(Lw))`` (what ``pcond -x`` prints), display cd/m²."""
        return self.ldmin + np.asarray(self(np.asarray(Lw, dtype=np.float64))) * (
            self.ldmax - self.ldmin
        )


def ward_lut(
    stats: SceneStats, params: WardHistogramParams = WardHistogramParams(), max_iter: int = 10000
) -> WardLUT:
    """Build the histogram-adjustment brightness map (pcond3.c ``mkbrmap``)."""
    if not stats.has_histogram:
        raise ValueError("ward-histogram needs the histogram pass (StatsAccumulator.result"
                         "(histogram=True))")
    ldmax, lddyn = float(params.ldmax), float(params.lddyn)
    ldmin = ldmax / lddyn
    Bldmin, Bldmax = math.log(ldmin), math.log(ldmax)
    bwmin, bwmax = stats.hist_lo, stats.hist_hi
    hsens = params.human_contrast

    def linear_lut(iterations: int = 0) -> WardLUT:
        if stats.hist_total <= 0:
            scale = 0.0
        else:
            bwavg = stats.hist_log_mean
            mid = math.exp(0.5 * (Bldmax + Bldmin))
            if hsens:
                ratio = float(htcontrs(mid) / htcontrs(math.exp(bwavg)))
            else:
                ratio = mid / math.exp(bwavg)
            scale = ratio / ldmax
        return WardLUT(
            table=np.linspace(Bldmin, Bldmax, HIST_BINS + 1),
            bmin=bwmin,
            bmax=bwmax,
            ldmin=ldmin,
            ldmax=ldmax,
            linear=True,
            linear_scale=scale,
            iterations=iterations,
        )

    histot = stats.hist_total
    if histot <= 0 or bwmax <= bwmin or bwmax - bwmin <= Bldmax - Bldmin:  # check2do()
        return linear_lut()
    bwhist = stats.hist.astype(np.float64).copy()
    if math.exp(bwmin) > LMIN + FTINY:  # pcond: add false samples at bottom
        bwhist[1] *= 0.5
        bwhist[0] += bwhist[1]
    s = (bwmax - bwmin) / HIST_BINS
    centres = bwmin + (np.arange(HIST_BINS) + 0.5) * s
    lw_c = np.exp(centres)

    def mkcumf(modhist):
        mhistot = float(modhist.sum())
        cumf = np.empty(HIST_BINS + 1)
        cumf[0] = 0.0
        cumf[1:HIST_BINS] = np.cumsum(modhist)[:-1] / mhistot
        cumf[HIST_BINS] = 1.0
        return cumf, mhistot

    def blw(b, cumf):  # BLw() at interior points (the bin centres)
        t = HIST_BINS * (b - bwmin) / (bwmax - bwmin)
        i = t.astype(np.int64)
        x = t - i
        return Bldmin + (cumf[i] * (1.0 - x) + cumf[i + 1] * x) * (Bldmax - Bldmin)

    modhist = bwhist.copy()
    it = 0
    while True:
        it += 1
        cumf, mhistot = mkcumf(modhist)
        if mhistot <= histot * CVRATIO or it > max_iter:
            return linear_lut(it)  # no compression needed: pcond goes linear
        Tdb = mhistot * s
        bl = blw(centres, cumf)
        if hsens:
            ratio = htcontrs(np.exp(bl)) / htcontrs(lw_c)
        else:
            ratio = np.exp(bl) / lw_c
        clampf = ratio / (np.exp(bl) * (Bldmax - Bldmin) / lw_c)
        ceiling = Tdb * clampf
        over = modhist > ceiling
        trimmings = float((modhist - ceiling)[over].sum())
        modhist = np.where(over, ceiling, modhist)
        if not trimmings > mhistot * CVRATIO:
            break
    # pcond maps with the cumf made at the start of the last iteration
    table = Bldmin + cumf * (Bldmax - Bldmin)
    return WardLUT(table=table, bmin=bwmin, bmax=bwmax, ldmin=ldmin, ldmax=ldmax, iterations=it)


def ward_histogram(
    Y, stats: SceneStats, params: WardHistogramParams = WardHistogramParams()
) -> np.ndarray:
    return ward_lut(stats, params)(Y)


# --------------------------------------------------------------------------- dispatch


def _check_params(op: str, params):
    if params is None:
        return default_params(op)
    expected = _PARAMS.get(op)
    if expected is None:
        default_params(op)  # raises
    if not isinstance(params, expected):
        raise TypeError(f"operator {op!r} takes {expected.__name__}, got {type(params).__name__}")
    return params


def tone_curve(op: str, stats: SceneStats, params=None) -> Callable[[np.ndarray], np.ndarray]:
    """The operator as a pure function ``f(Y_world) -> Y_display in [0, 1]``."""
    params = _check_params(op, params)
    if op == "exposure":
        sf = exposure_scale(stats, params)
        return lambda Y: _out(_y64(Y) * sf, Y)
    if op == "reinhard":
        return lambda Y: reinhard(Y, stats, params)
    if op == "drago":
        return lambda Y: drago(Y, stats, params)
    return ward_lut(stats, params)


def tonemap_rgb(
    L: np.ndarray,
    covered: np.ndarray | None,
    op: str = DEFAULT_OPERATOR,
    stats: SceneStats | None = None,
    params=None,
) -> np.ndarray:
    """Tone-map a page: (H, W, 3) float32 cd/m² -> (H, W, 3) float32 sRGB-encoded [0, 1].

    ``RGB * Yd/Y`` (0 where ``Y <= 0``), each channel clipped to [0, 1], then the
    piecewise sRGB curve.  Uncovered texels are 0.  ``stats`` are the *scene*
    statistics (:func:`accumulate_stats`); Y uses ``stats.primaries``.
    """
    if stats is None:
        raise ValueError("tonemap_rgb needs the scene statistics (accumulate_stats)")
    L = np.asarray(L)
    if L.ndim != 3 or L.shape[2] != 3:
        raise ValueError(f"expected (H, W, 3), got {L.shape}")
    f = tone_curve(op, stats, params)
    rgb = np.maximum(L.astype(np.float64), 0.0)
    y = luminance(rgb, stats.primaries)
    yd = np.asarray(f(y), dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(y > 0.0, yd / y, 0.0)
    disp = np.clip(rgb * ratio[..., None], 0.0, 1.0)
    out = srgb_encode(disp)
    if covered is not None:
        out[~np.asarray(covered, dtype=bool)] = 0.0
    return out.astype(np.float32)


# --------------------------------------------------------------------------- GPU setup


@dataclass(frozen=True)
class ShaderSetup:
    """What ``shaders/tonemap.glsl`` needs: one define, uniform values, optional LUT.

    ``lut`` (101,) float32 goes into a 101x1 R32F 2-D texture (NEAREST, no mipmaps)
    bound to ``uniform sampler2D tm_ward_lut``.
    """

    define: str
    uniforms: dict[str, float | tuple[float, ...]]
    lut: np.ndarray | None = None


def shader_setup(op: str, stats: SceneStats, params=None) -> ShaderSetup:
    params = _check_params(op, params)
    u: dict[str, float | tuple[float, ...]] = {"tm_y_weights": y_weights(stats.primaries)}
    if op == "exposure":
        u["tm_exposure_scale"] = exposure_scale(stats, params)
        return ShaderSetup("TONEMAP_EXPOSURE", u)
    if op == "reinhard":
        scale, inv_w2 = _reinhard_consts(stats, params)
        u.update(tm_reinhard_scale=scale, tm_reinhard_inv_white2=inv_w2)
        return ShaderSetup("TONEMAP_REINHARD", u)
    if op == "drago":
        inv_lwa, lmax, p, norm = _drago_consts(stats, params)
        u.update(tm_drago_inv_lwa=inv_lwa, tm_drago_lmax=lmax, tm_drago_p=p, tm_drago_norm=norm,
                 tm_drago_top=params.ldmax * 0.01 if norm > 0 else 0.0)
        return ShaderSetup("TONEMAP_DRAGO", u)
    lut = ward_lut(stats, params)
    u.update(
        tm_ward_bmin=lut.bmin,
        tm_ward_bmax=lut.bmax,
        tm_ward_ldmin=lut.ldmin,
        tm_ward_ldmax=lut.ldmax,
        tm_ward_linear=1 if lut.linear else 0,
        tm_ward_linear_scale=lut.linear_scale,
    )
    return ShaderSetup("TONEMAP_WARD_HISTOGRAM", u, lut.table.astype(np.float32))
