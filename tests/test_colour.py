"""Scene statistics and tone-mapping operators (gpubake.colour, shaders/tonemap.glsl).

Independent comparisons: Radiance ``pcond`` (PyPI ``pyradiance`` ships the
binaries) for ward-histogram, Debian ``pfstmo`` (``pfstmo_reinhard02``,
``pfstmo_drago03``) for Reinhard and Drago.  They skip, with the reason, when
the tool is absent.
"""

from __future__ import annotations

import math
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gpubake import colour as C

OPS = C.OPERATORS


def stats_of(L, covered=None, weights=None, primaries="rec709"):
    L = np.asarray(L, np.float32)
    if covered is None:
        covered = np.ones(L.shape[:2], bool)
    return C.accumulate_stats([(L, covered, weights)], primaries=primaries)


def grey(y):
    y = np.asarray(y, np.float32)
    return np.repeat(y[..., None], 3, axis=-1)


# --------------------------------------------------------------------------- basics


def test_luminance_weights():
    rgb = np.eye(3, dtype=np.float32)[None]
    np.testing.assert_allclose(C.luminance(rgb)[0], [0.2126, 0.7152, 0.0722], rtol=1e-6)
    np.testing.assert_allclose(C.luminance(rgb, "radiance")[0], [0.265, 0.670, 0.065], rtol=1e-6)
    with pytest.raises(ValueError):
        C.luminance(rgb, "aces")


def test_srgb_piecewise_not_power():
    x = np.array([0.0, 0.0031308, 0.001, 0.18, 0.5, 1.0, 2.0, -1.0])
    v = C.srgb_encode(x)
    assert v[0] == 0.0 and v[5] == pytest.approx(1.0) and v[6] == pytest.approx(1.0)
    assert v[7] == 0.0
    assert v[2] == pytest.approx(12.92 * 0.001)
    assert v[1] == pytest.approx(0.0031308 * 12.92, rel=1e-4)
    assert v[4] == pytest.approx(1.055 * 0.5 ** (1 / 2.4) - 0.055)
    assert abs(v[2] - 0.001 ** (1 / 2.2)) > 0.03  # not a 2.2 power (differs near black)
    np.testing.assert_allclose(C.srgb_decode(v[:6]), np.clip(x[:6], 0, 1), atol=1e-12)


# --------------------------------------------------------------------------- statistics


def test_stats_exclude_uncovered_and_zeros():
    y = np.array([[1.0, 10.0, 0.0, 1e6], [100.0, 0.0, 5.0, 1e-9]])
    cov = np.array([[1, 1, 1, 0], [1, 1, 0, 0]], bool)  # 1e6, 5, 1e-9: gutter
    s = stats_of(grey(y), cov)
    assert s.texels == 5 and s.zero_texels == 2 and s.area == 5.0 and s.zero_area == 2.0
    assert s.y_min == pytest.approx(1.0) and s.y_max == pytest.approx(100.0)
    assert s.log_average == pytest.approx(1000.0 ** (1 / 3), rel=1e-6)  # zeros not floored
    assert s.hist_total == pytest.approx(3.0)  # zeros counted, not binned
    assert s.hist[0] == 0.0  # duplicated (empty) bottom bin, as pcond
    assert math.exp(s.hist_hi) == pytest.approx(101.0, rel=1e-6)


def test_stats_area_weighted_and_streamed():
    rng = np.random.default_rng(3)
    pages = []
    for _ in range(3):
        y = np.exp(rng.uniform(-3, 8, (16, 20)))
        y[rng.uniform(size=y.shape) < 0.1] = 0.0
        cov = rng.uniform(size=y.shape) < 0.8
        w = rng.uniform(0.1, 2.0, y.shape)
        pages.append((grey(y), cov, w))
    s = C.accumulate_stats(pages)
    s2 = C.accumulate_stats(lambda: iter(pages))
    assert s == s2 and np.array_equal(s.hist, s2.hist)
    ys = np.concatenate([C.luminance(p[0].astype(np.float64))[p[1]] for p in pages])
    ws = np.concatenate([p[2][p[1]] for p in pages])
    pos = ys > 0
    assert s.texels == ys.size and s.zero_texels == int((~pos).sum())
    assert s.area == pytest.approx(ws.sum())
    lm = np.sum(ws[pos] * np.log(ys[pos])) / ws[pos].sum()
    assert s.log_mean == pytest.approx(lm, rel=1e-12)
    assert s.y_min == ys[pos].min() and s.y_max == ys[pos].max()
    assert s.hist_total == pytest.approx(ws[pos].sum(), rel=1e-12)
    # histogram of the concatenation, same edges
    edges = s.bin_edges
    h, _ = np.histogram(np.log(ys[pos]), bins=edges, weights=ws[pos])
    np.testing.assert_allclose(s.hist[1:], h[1:] + np.r_[h[0], np.zeros(98)], rtol=1e-9)


def test_stats_compact_values_match_pages():
    """The pipeline's compact path (page_values + add_values, per-face texel areas)
    gives exactly the statistics of the page path; the histogram pass can be skipped."""
    from types import SimpleNamespace

    from gpubake.pipeline import face_texel_area, page_values

    rng = np.random.default_rng(4)
    lay = SimpleNamespace(chart_density=rng.uniform(5, 80, 7),
                          face_chart=rng.integers(0, 7, 50))
    fa = face_texel_area(lay)
    pages = []
    for _ in range(3):
        L = np.exp(rng.uniform(-4, 9, (13, 17, 3))).astype(np.float32)
        L[rng.uniform(size=L.shape[:2]) < 0.1] = 0.0
        owner = np.where(rng.uniform(size=L.shape[:2]) < 0.7,
                         rng.integers(0, 50, L.shape[:2]), -1).astype(np.int32)
        w = np.where(owner >= 0, fa[np.maximum(owner, 0)], 0.0)
        pages.append((L, owner, w))
    for primaries in ("rec709", "radiance"):
        ref = C.accumulate_stats([(L, o >= 0, w) for L, o, w in pages], primaries)
        acc = C.StatsAccumulator(primaries)
        acc2 = C.StatsAccumulator(primaries)
        for L, o, _ in pages:
            acc.add_values(*page_values(L, o, fa, primaries))
            acc2.add_values(*page_values(L, o, fa, primaries))
        for L, o, _ in pages:
            acc.add_histogram_values(*page_values(L, o, fa, primaries))
        got = acc.result()
        assert got == ref and np.array_equal(got.hist, ref.hist) and got.has_histogram
        nohist = acc2.result(histogram=False)
        assert not nohist.has_histogram and not nohist.hist.any()
        assert (nohist.log_mean, nohist.y_min, nohist.y_max, nohist.area) == (
            ref.log_mean, ref.y_min, ref.y_max, ref.area)
        assert C.reinhard(np.float32([1.0, 50.0]), nohist).tolist() == \
            C.reinhard(np.float32([1.0, 50.0]), ref).tolist()
        with pytest.raises(ValueError, match="histogram pass"):
            C.ward_lut(nohist)
    with pytest.raises(ValueError, match="non-finite"):
        C.StatsAccumulator().add_values(np.array([1.0, np.nan]), np.ones(2))
    with pytest.raises(ValueError, match="weights"):
        C.StatsAccumulator().add_values(np.ones(2), np.array([1.0, -1.0]))


def test_stats_add_values_exact_sums():
    """add_values keeps bit for bit the direct sums of each page: a page of positive Y
    only (its extremes stand in for the zero mask and the finiteness checks), one with
    zeros and negative Y (counted apart), an empty and an all-zero one."""
    rng = np.random.default_rng(11)
    pos_only = np.exp(rng.uniform(-5, 9, 5000))
    mixed = np.exp(rng.uniform(-5, 9, 4000))
    mixed[rng.uniform(size=mixed.size) < 0.2] = 0.0
    mixed[:7] = -np.abs(mixed[:7]) - 1.0  # negative Y (negative illuminance in)
    pages = [pos_only, mixed, np.zeros(0), np.zeros(30), pos_only[::-1].copy()]
    acc = C.StatsAccumulator()
    texels = zero_texels = 0
    area = zero_area = logsum = 0.0
    y_min, y_max = math.inf, 0.0
    for y in pages:
        w = rng.uniform(0.01, 3.0, y.size)
        acc.add_values(y, w)
        pos = y > 0.0
        texels += y.size
        area += float(w.sum())
        zero_texels += int((~pos).sum())
        if (~pos).any():
            zero_area += float(w[~pos].sum())
        if pos.any():
            logsum += float(np.dot(w[pos], np.log(y[pos])))
            y_min = min(y_min, float(y[pos].min()))
            y_max = max(y_max, float(y[pos].max()))
    assert (acc.texels, acc.zero_texels) == (texels, zero_texels)
    assert (acc.area, acc.zero_area, acc._logsum) == (area, zero_area, logsum)
    assert (acc.y_min, acc.y_max) == (y_min, y_max)
    for y, w, what in (([1.0, np.inf], [1.0, 1.0], "non-finite"),
                       ([-np.inf, 1.0], [1.0, 1.0], "non-finite"),
                       ([1.0, 2.0], [np.nan, 1.0], "weights"),
                       ([1.0, 2.0], [1.0, np.inf], "weights")):
        with pytest.raises(ValueError, match=what):
            C.StatsAccumulator().add_values(np.array(y), np.array(w))
        with pytest.raises(ValueError, match=what):
            acc2 = C.StatsAccumulator()
            acc2.add_values(np.ones(2), np.ones(2))
            acc2.add_histogram_values(np.array(y), np.array(w))


@pytest.mark.parametrize("runs", ["long", "short"])
def test_stats_add_grouped_matches_add_values(runs):
    """add_grouped (the pipeline's pass 1: texel weights per face) gives add_values'
    statistics: the same counts and extremes, the sums to float64 rounding (the log sum
    from per-run products of mantissas), over runs longer than GROUP_RUN and of one
    texel, Y from 1e-40 to 1e38, zeros and negative Y, an empty and an all-zero page;
    and the same errors."""
    rng = np.random.default_rng(12)
    acc, ref = C.StatsAccumulator(), C.StatsAccumulator()
    group_w = rng.uniform(0.01, 3.0, 400)
    group_w[7] = 0.0  # a zero weight is allowed
    for k in range(6):
        n = [20000, 3000, 0, 50, 1, 7000][k]
        if runs == "long":  # runs of 1 .. 2000 texels
            lens = rng.integers(1, 2000, n + 1)
        else:
            lens = rng.integers(1, 4, n + 1)
        group = np.repeat(rng.integers(0, 400, lens.size), lens)[:n]
        y = np.exp(rng.uniform(-92, 87, n)) if k == 0 else np.exp(rng.uniform(-5, 9, n))
        if k == 1:
            y[rng.uniform(size=n) < 0.2] = 0.0
            y[:7] = -np.abs(y[:7]) - 1.0
        if k == 3:
            y[:] = 0.0
        acc.add_grouped(y, group, group_w)
        ref.add_values(y, group_w[group])
    assert (acc.texels, acc.zero_texels, acc.y_min, acc.y_max) == (
        ref.texels, ref.zero_texels, ref.y_min, ref.y_max)
    for name in ("area", "zero_area", "_logsum"):
        assert getattr(acc, name) == pytest.approx(getattr(ref, name), rel=1e-12, abs=1e-300)
    if runs == "long":  # the run products were taken (not the per-texel fallback)
        assert acc._logsum != ref._logsum or acc.area != ref.area
    got, want = acc.result(histogram=False), ref.result(histogram=False)
    assert got.log_mean == pytest.approx(want.log_mean, rel=1e-12)
    for y, w, what in (([1.0, np.inf], [1.0, 1.0], "non-finite"),
                       ([np.nan, 1.0], [1.0, 1.0], "non-finite"),
                       ([1.0, 2.0], [np.nan, np.nan], "weights"),
                       ([1.0, 2.0], [-1.0, -1.0], "weights")):
        two = np.arange(2, dtype=np.int32)
        for yy, g in ((np.repeat(y, 40), np.repeat(two, 40)),  # long runs
                      (np.tile(y, 40), np.tile(two, 40))):  # runs of one texel
            with pytest.raises(ValueError, match=what):
                C.StatsAccumulator().add_grouped(yy, g, np.array(w))


def test_stats_need_reiterable():
    page = (grey(np.ones((2, 2))), np.ones((2, 2), bool))
    with pytest.raises(TypeError, match="two passes"):
        C.accumulate_stats(iter([page]))


def test_stats_black_scene():
    s = stats_of(grey(np.zeros((3, 3))))
    assert s.texels == 9 and s.zero_texels == 9 and s.log_average == 0.0
    for op in OPS:
        out = C.tonemap_rgb(grey(np.zeros((3, 3))), None, op, s)
        assert np.all(out == 0)


# --------------------------------------------------------------------------- operators

lum = st.one_of(
    st.just(0.0),
    st.floats(min_value=1e-6, max_value=1e9, allow_nan=False, allow_infinity=False),
)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scene=st.lists(lum, min_size=1, max_size=60), probe=st.lists(lum, max_size=30))
def test_operators_monotonic_bounded_finite(scene, probe):
    s = stats_of(grey(np.array(scene, np.float64)[None]))
    y = np.sort(np.array(scene + probe + [0.0, 1e9, 1e-6], np.float64))
    for op in OPS:
        f = C.tone_curve(op, s)
        d = np.asarray(f(y), np.float64)
        assert np.all(np.isfinite(d)), op
        assert np.all((d >= 0) & (d <= 1)), op
        assert np.all(np.diff(d) >= 0), (op, y[np.argmin(np.diff(d))])
        assert d[0] == 0.0  # Y = 0 -> black
        out = C.tonemap_rgb(grey(y[None]), None, op, s)
        assert np.all(np.isfinite(out)) and out.min() >= 0 and out.max() <= 1


@settings(max_examples=40, deadline=None)
@given(
    scene=st.lists(st.floats(1e-3, 1e6), min_size=2, max_size=40),
    k=st.floats(1e-3, 1e3),
)
def test_reinhard_drago_scale_invariant(scene, k):
    y = np.array(scene, np.float64)

    def g64(v):
        return np.repeat(v[None, :, None], 3, axis=2)  # float64 all the way

    s1 = C.accumulate_stats([(g64(y), np.ones((1, y.size), bool))])
    s2 = C.accumulate_stats([(g64(k * y), np.ones((1, y.size), bool))])
    for op in ("reinhard", "drago"):
        a = C.tone_curve(op, s1)(y)
        b = C.tone_curve(op, s2)(k * y)
        np.testing.assert_allclose(a, b, rtol=1e-8, atol=1e-12, err_msg=op)


def test_ward_auto_exposure_formula():
    y = np.array([[0.5, 2.0, 8.0, 32.0]])
    s = stats_of(grey(y))
    lwa = s.log_average
    assert lwa == pytest.approx(4.0, rel=1e-6)
    sf = (1 / 100) * ((1.219 + 50**0.4) / (1.219 + 4.0**0.4)) ** 2.5
    assert C.exposure_scale(s) == pytest.approx(sf, rel=1e-12)
    assert C.ward_auto_scale(4.0, 100.0) == pytest.approx(sf, rel=1e-12)
    assert C.exposure(np.array([10.0]), s)[0] == pytest.approx(min(1.0, 10 * sf))
    manual = C.ExposureParams(scale=0.01)
    assert C.exposure(np.array([50.0, 500.0]), s, manual).tolist() == [0.5, 1.0]


def test_reinhard_values():
    y = np.array([[1.0, 10.0, 100.0]])
    s = stats_of(grey(y))
    a, lwa, lmax = 0.18, 10.0, 100.0
    f = C.tone_curve("reinhard", s)
    assert f(np.array([lmax]))[0] == pytest.approx(1.0)
    lm = a
    lw = a / lwa * lmax
    assert f(np.array([lwa]))[0] == pytest.approx(lm * (1 + lm / lw**2) / (1 + lm))
    g = C.tone_curve("reinhard", s, C.ReinhardParams(key=0.36, white=1000.0))
    lm, lw = 0.36 / lwa * 10, 0.36 / lwa * 1000
    assert g(np.array([10.0]))[0] == pytest.approx(lm * (1 + lm / lw**2) / (1 + lm))


def test_drago_values():
    y = np.array([[1.0, 10.0, 100.0]])
    s = stats_of(grey(y))
    f = C.tone_curve("drago", s)
    assert f(np.array([100.0]))[0] == pytest.approx(1.0)
    lmax = 10.0
    p = math.log(0.85) / math.log(0.5)
    yw = 0.5
    ref = 1 / math.log10(lmax + 1) * math.log(yw + 1) / math.log(2 + 8 * (yw / lmax) ** p)
    assert f(np.array([5.0]))[0] == pytest.approx(ref)
    assert f(np.array([1e9]))[0] == pytest.approx(1.0, abs=1e-12)


def test_tonemap_rgb_preserves_colour_and_coverage():
    L = np.array([[[10.0, 5.0, 2.0], [0.0, 0.0, 0.0], [50.0, 50.0, 50.0], [1.0, 2.0, 3.0]]])
    cov = np.array([[True, True, True, False]])
    s = stats_of(L, cov)
    for op in OPS:
        out = C.tonemap_rgb(L.astype(np.float32), cov, op, s)
        assert out.dtype == np.float32 and out.shape == L.shape
        assert np.all(out[0, 1] == 0) and np.all(out[0, 3] == 0)
        lin = C.srgb_decode(out[0, 0])
        yd = C.tone_curve(op, s)(np.array([C.luminance(L[0, 0])]))[0]
        np.testing.assert_allclose(lin, L[0, 0] * yd / C.luminance(L[0, 0]), rtol=1e-5, atol=1e-7)
    with pytest.raises(TypeError):
        C.tonemap_rgb(L, cov, "drago", s, C.ReinhardParams())
    with pytest.raises(ValueError):
        C.tonemap_rgb(L, cov, "filmic", s)


def test_ward_linear_fallback_and_histogram_mode():
    narrow = stats_of(grey(np.array([[10.0, 20.0, 40.0, 50.0]])))  # ln 5 < ln 100
    lut = C.ward_lut(narrow)
    assert lut.linear
    # pcond: display = Y * sqrt(ldmax*ldmin) / exp(bwavg) / ldmax
    assert lut.linear_scale == pytest.approx(10.0 / math.exp(narrow.hist_log_mean) / 100.0)
    rng = np.random.default_rng(0)
    wide = stats_of(grey(np.exp(rng.normal(3, 3, (30, 30)))))
    lut = C.ward_lut(wide)
    assert not lut.linear and lut.table.shape == (101,)
    assert np.all(np.diff(lut.table) >= 0)
    assert lut.table[0] == pytest.approx(0.0) and lut.table[-1] == pytest.approx(math.log(100))
    hs = C.ward_lut(wide, C.WardHistogramParams(human_contrast=True))
    assert np.all(np.diff(hs.table) >= 0)


# --------------------------------------------------------------------------- vs pcond


def _pyradiance_bin():
    try:
        import pyradiance
    except ImportError:
        return None
    d = Path(pyradiance.__file__).parent / "bin"
    return d if (d / "pcond").exists() and (d / "pfilt").exists() else None


def _write(path, img):
    import OpenImageIO as oiio

    img = np.ascontiguousarray(img, np.float32)
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), oiio.ImageSpec(img.shape[1], img.shape[0], 3, oiio.FLOAT))
    assert out.write_image(img)
    out.close()


def _read(path):
    import OpenImageIO as oiio

    return np.asarray(oiio.ImageBuf(str(path)).get_pixels(oiio.FLOAT), np.float64)


@pytest.fixture
def radiance_env():
    d = _pyradiance_bin()
    if d is None:
        pytest.skip("Radiance pcond not available (pip install pyradiance)")
    env = dict(os.environ)
    env["PATH"] = f"{d}{os.pathsep}{env.get('PATH', '')}"  # pcond runs pfilt
    return env


def _ward_scene(kind, n, rng):
    if kind == "uniform":
        return np.exp(rng.uniform(np.log(0.5), np.log(5e4), (n, n)))
    if kind == "peaky":  # most texels in two narrow modes: the ceiling iteration works
        u = rng.uniform(size=(n, n))
        wide = np.exp(rng.uniform(np.log(1e-2), np.log(1e5), (n, n)))
        a = np.exp(rng.normal(np.log(100), 0.1, (n, n)))
        b = np.exp(rng.normal(0.0, 0.2, (n, n)))
        return np.where(u < 0.6, a, np.where(u < 0.85, b, wide))
    return np.exp(rng.uniform(np.log(5.0), np.log(40.0), (n, n)))  # fits: linear


@pytest.mark.parametrize("kind", ["uniform", "peaky", "narrow"])
@pytest.mark.parametrize("hsens", [False, True])
def test_ward_histogram_matches_pcond(tmp_path, radiance_env, kind, hsens):
    """Our LUT and image against ``pcond [-s] -d 100 -x map`` on the same picture.

    A 42x42 picture without a view gets pcond's default 40x40 degree view, i.e.
    a 42x42 foveal image (pfilt box filter at the same size: the picture itself)
    and 42*42*16 > 1764 point samples, capped at all pixels: pcond's histogram is
    then exactly every pixel twice, which is our histogram with unit weights.
    Pixels are read back through Radiance's own decoder (pvalue -df, raw values: pcond
    records its linear scale in EXPOSURE, which pvalue -o would undo), so both see
    the same values.  Tolerances: pcond prints the map with %e (7 digits, rel 1e-6);
    its output picture is RGBE (8-bit mantissa: rel error <= 1/256); the texel at
    exactly y_min falls into bin 0 or 1 in pcond by float rounding (we put it in
    bin 1, see colour.py), which moves cumf[1] by one sample: bins 0-1 are allowed
    rel 2 (Bldmax-Bldmin)/N_samples in Ld, and pixels 1e-4 absolute.
    """
    n = 42
    rng = np.random.default_rng({"uniform": 1, "peaky": 4, "narrow": 2}[kind])
    y = _ward_scene(kind, n, rng)
    src = tmp_path / "in.hdr"
    _write(src, grey(y / 179.0))  # Radiance pictures hold W/sr/m2: 179 lm/W

    def rad_read(p):
        out = subprocess.run(
            ["pvalue", "-h", "-H", "-df", str(p)],
            check=True, capture_output=True, env=radiance_env,
        ).stdout  # fmt: skip
        return np.frombuffer(out, np.float32).astype(np.float64).reshape(n, n, 3)

    L = rad_read(src) * 179.0
    s = C.accumulate_stats([(L, np.ones((n, n), bool))], primaries="radiance")
    params = C.WardHistogramParams(human_contrast=hsens)
    lut = C.ward_lut(s, params)
    flags = ["-s"] if hsens else []
    mapf, outp = tmp_path / "map.txt", tmp_path / "out.hdr"
    subprocess.run(
        ["pcond", *flags, "-u", "100", "-d", "100", "-x", str(mapf), str(src), str(outp)],
        check=True, env=radiance_env, capture_output=True,
    )  # fmt: skip
    pc = rad_read(outp)[..., 1]  # display-linear, 1 = Ldmax
    ours = np.asarray(lut(C.luminance(L, "radiance")), np.float64)
    assert lut.linear == (kind == "narrow")
    if not lut.linear:
        m = np.loadtxt(mapf)
        centres = np.exp(s.hist_lo + (np.arange(100) + 0.5) * (s.hist_hi - s.hist_lo) / 100)
        np.testing.assert_allclose(m[:, 0], centres, rtol=2e-6)  # same bins
        ld = lut.world_to_display_luminance(m[:, 0])
        rel = np.abs(ld / m[:, 1] - 1)
        assert rel[2:].max() < 2e-6, rel[2:].max()
        assert rel[:2].max() <= 2 * math.log(100) * 2 / (2 * n * n) + 2e-6
        print(f"pcond {flags} {kind}: map rel diff bins 2..99 {rel[2:].max():.2e}, "
              f"bins 0-1 {rel[:2].max():.2e}, iterations {lut.iterations}")  # fmt: skip
    diff = np.abs(ours - pc)
    assert np.all(diff <= pc / 256 + 1e-4), diff.max()
    enc = np.abs(np.round(C.srgb_encode(ours) * 255) - np.round(C.srgb_encode(pc) * 255))
    assert enc.max() <= 1
    print(f"pcond {flags} {kind}: image max abs {diff.max():.2e}, 8-bit max {enc.max():.0f}")


# --------------------------------------------------------------------------- vs pfstmo

PFS = ("pfsin", "pfsout", "pfstmo_reinhard02", "pfstmo_drago03")


@pytest.mark.parametrize(
    "op,tool,delta",
    [("reinhard", "pfstmo_reinhard02", 1e-5), ("drago", "pfstmo_drago03", 1e-4)],
)
def test_reinhard_drago_match_pfstmo(tmp_path, op, tool, delta):
    """pfstmo (Debian pfstmo 2.2) on the same PFM picture.

    Differences we know of: pfstmo's log-average is exp(mean(ln(Y + delta)))
    (delta 1e-5 reinhard02, 1e-4 drago03) over all pixels; its RGB->Y weights are
    0.212656/0.715158/0.072186 (ours 0.2126/0.7152/0.0722); it computes in float32.
    Tolerance: 2x the log-average bias exp(mean(ln(1 + delta/Y))) - 1 (d ln Ld /
    d ln Lwa <= 1 for both), plus 3e-4 for the Y weights on these chromas and
    float32 arithmetic.
    """
    missing = [t for t in PFS if shutil.which(t) is None]
    if missing:
        pytest.skip(f"pfstools/pfstmo not installed ({', '.join(missing)}): "
                    "apt-get install pfstools pfstmo")  # fmt: skip
    rng = np.random.default_rng(5)
    H, W = 24, 40
    y = np.exp(rng.uniform(np.log(0.1), np.log(2e4), (H, W)))
    chroma = rng.uniform(0.6, 1.4, (H, W, 3))
    rgb = chroma / C.luminance(chroma)[..., None] * y[..., None]
    src = tmp_path / "in.pfm"
    _write(src, rgb)
    rgb = _read(src)  # what pfsin reads too
    s = stats_of(rgb)
    out = tmp_path / "out.pfm"
    subprocess.run(f"pfsin '{src}' | {tool} | pfsout '{out}'", shell=True, check=True,
                   capture_output=True)  # fmt: skip
    ref = _read(out)
    yy = C.luminance(rgb)
    ours = rgb * (C.tone_curve(op, s)(yy) / yy)[..., None]  # before channel clipping
    bias = math.expm1(np.mean(np.log1p(delta / yy)))
    tol = 2 * bias + 3e-4
    rel = np.abs(ref / ours - 1)
    print(f"{tool}: max rel diff {rel.max():.2e} (tolerance {tol:.2e}), "
          f"Y rel {np.abs(C.luminance(ref) / C.luminance(ours) - 1).max():.2e}")  # fmt: skip
    assert rel.max() <= tol
    enc = np.abs(np.round(C.srgb_encode(ours) * 255) - np.round(C.srgb_encode(ref) * 255))
    assert enc.max() <= 1


# --------------------------------------------------------------------------- GLSL twin



def test_reinhard_is_exactly_one_from_the_white_point_on():
    """Y at and above the white point (the scene's brightest Y) maps to exactly 1, never
    to 1 - 2^-53 just past a Y below it that rounded to 1: the scene hypothesis found
    (test_operators_monotonic_bounded_finite), probed at its top and one ulp apart."""
    scene = [36942678.0, 660456225.0, 730394785.0, 730394848.0, 869326304.0,
             999999999.9999999]
    s = stats_of(grey(np.array(scene, np.float64)[None]))
    curve = C.tone_curve("reinhard", s)
    white = s.y_max
    y = np.array([white, np.nextafter(white, np.inf), 1e9, 2e9, np.inf])
    assert (np.asarray(curve(y), np.float64) == 1.0).all()
    probe = np.sort(np.array(scene + [0.0, 1e9, np.nextafter(white, 0), 2e9]))
    d = np.asarray(curve(probe), np.float64)
    assert (np.diff(d) >= 0).all() and d[0] == 0.0 and d[-1] == 1.0
