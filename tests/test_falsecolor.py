"""False-colour tables, mapping, contours, legend (gpubake.falsecolor, shaders/falsecolor.glsl)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from gpubake import falsecolor as F
from gpubake.errors import OptionError

TABLE = {
    "quantity": "luminance",
    "unit": "cd/m2",
    "bands": [
        {"min": 0, "max": 10, "color": "#2b83ba"},
        {"min": 10, "max": 100, "color": "#abdda4"},
        {"min": 100, "max": 1000, "color": "#fdae61"},
    ],
    "under": "#000000",
    "over": "#ffffff",
    "invalid": "#ff00ff",
}

CSV = """min,max,color
0,10,#2b83ba
10,100,#abdda4
100,1000,#fdae61
under,,#000000
over,,#ffffff
invalid,,#ff00ff
quantity,,luminance
unit,,cd/m2
"""


def rgb8(s):
    return np.array(F.parse_color(s), np.float32) / 255


@pytest.fixture
def table(tmp_path):
    p = tmp_path / "t.json"
    p.write_text(json.dumps(TABLE))
    return F.load_table(p)


def test_exact_band_colours_under_over_invalid(table):
    y = np.array([[0.0, 9.999, 10.0, 99.0, 100.0, 999.9, 1000.0, 1e9, -1.0, np.nan, np.inf]])
    out = F.false_color(y, None, table)
    assert out.dtype == np.float32 and out.shape == (1, 11, 3)
    want = ["#2b83ba", "#2b83ba", "#abdda4", "#abdda4", "#fdae61", "#fdae61",
            "#ffffff", "#ffffff", "#ff00ff", "#ff00ff", "#ffffff"]  # fmt: skip
    for k, w in enumerate(want):
        assert np.array_equal(out[0, k], rgb8(w)), (k, y[0, k])
    assert np.array_equal(np.round(out * 255).astype(int)[0, 0], [0x2B, 0x83, 0xBA])
    under = F.FalseColorTable(bands=(F.Band(1.0, 2.0, (1, 2, 3)),), under=(9, 9, 9), source="x")
    assert np.array_equal(F.false_color(np.array([[0.5]]), None, under)[0, 0], rgb8("#090909"))


def test_uncovered_is_black(table):
    y = np.array([[5.0, 50.0]])
    out = F.false_color(y, np.array([[True, False]]), table)
    assert np.array_equal(out[0, 0], rgb8("#2b83ba")) and np.all(out[0, 1] == 0)


def test_csv_equals_json(tmp_path, table):
    p = tmp_path / "t.csv"
    p.write_text(CSV)
    t2 = F.load_table(p)
    assert t2.bands == table.bands
    assert (t2.under, t2.over, t2.invalid, t2.quantity, t2.unit) == (
        table.under, table.over, table.invalid, table.quantity, table.unit
    )  # fmt: skip
    y = np.linspace(-5, 1200, 97).reshape(1, -1)
    assert np.array_equal(F.false_color(y, None, t2), F.false_color(y, None, table))
    assert t2.to_dict() == table.to_dict()


def _write_bad(tmp_path, bands, name="bad.json"):
    p = tmp_path / name
    p.write_text(json.dumps({**TABLE, "bands": bands}))
    return p


def test_gap_and_overlap_errors_name_file_and_band(tmp_path):
    gap = _write_bad(tmp_path, [{"min": 0, "max": 10, "color": "#000000"},
                                {"min": 12, "max": 20, "color": "#111111"}])  # fmt: skip
    with pytest.raises(OptionError, match=r"bad\.json: band 1: gap between band 0"):
        F.load_table(gap)
    ov = _write_bad(tmp_path, [{"min": 0, "max": 10, "color": "#000000"},
                               {"min": 10, "max": 20, "color": "#111111"},
                               {"min": 15, "max": 30, "color": "#222222"}])  # fmt: skip
    with pytest.raises(OptionError, match=r"bad\.json: band 2: overlaps band 1"):
        F.load_table(ov)
    unsorted = _write_bad(tmp_path, [{"min": 10, "max": 20, "color": "#000000"},
                                     {"min": 0, "max": 10, "color": "#111111"}])  # fmt: skip
    with pytest.raises(OptionError, match="band 1: overlaps band 0"):
        F.load_table(unsorted)
    empty = _write_bad(tmp_path, [{"min": 5, "max": 5, "color": "#000000"}])
    with pytest.raises(OptionError, match=r"band 0: min \(5\) must be < max \(5\)"):
        F.load_table(empty)
    badcol = _write_bad(tmp_path, [{"min": 0, "max": 5, "color": "red"}])
    with pytest.raises(OptionError, match="band 0: invalid colour 'red'"):
        F.load_table(badcol)
    p = tmp_path / "gap.csv"
    p.write_text("min,max,color\n0,1,#000000\n2,3,#ffffff\n")
    with pytest.raises(OptionError, match=r"gap\.csv: band 1: gap"):
        F.load_table(p)
    p = tmp_path / "nohdr.csv"
    p.write_text("0,1,#000000\n")
    with pytest.raises(OptionError, match="header"):
        F.load_table(p)
    with pytest.raises(OptionError, match="cannot read"):
        F.load_table(tmp_path / "missing.json")
    assert OptionError.exit_code == 2


def test_generated_linear_and_log():
    t = F.generated_table(1000, 8)
    np.testing.assert_allclose(t.edges, np.linspace(0, 1000, 9))
    assert len({b.color for b in t.bands}) == 8
    tl = F.generated_table(1e4, 4, log_decades=4, palette="viridis")
    np.testing.assert_allclose(tl.edges, [1, 10, 100, 1000, 1e4])
    # stepped colour = palette at the band centre, 8-bit
    c = np.round(F.palette_rgb("viridis", 0.125) * 255).astype(int)
    assert tl.bands[0].color == tuple(c)
    # falsecolor's def palette: endpoints are its first and last control points
    d0 = np.round(F.srgb_encode(np.array([0.18848, 0.0009766, 0.2666])) * 255)
    assert np.array_equal(np.round(F.palette_rgb("def", 0.0) * 255), d0)
    d1 = np.round(F.srgb_encode(np.array([0.9863, 0.9707, 0.02539])) * 255)
    assert np.array_equal(np.round(F.palette_rgb("def", 1.0) * 255), d1)
    with pytest.raises(OptionError):
        F.generated_table(100, 5, palette="jet")
    with pytest.raises(OptionError):
        F.generated_table(-1, 5)


def test_generated_smooth():
    t = F.generated_table(100, 4, smooth=True, palette="viridis")
    y = np.array([[0.0, 25.0, 50.0, 99.99, 150.0]])
    out = F.false_color(y, None, t)
    np.testing.assert_allclose(out[0, 0], F.palette_rgb("viridis", 0.0), atol=1e-6)
    np.testing.assert_allclose(out[0, 2], F.palette_rgb("viridis", 0.5), atol=2e-3)
    assert np.array_equal(out[0, 4], rgb8("#ffffff"))  # over is still over
    v = np.linspace(0, 100, 400)[None]
    lum = F.luminance(np.repeat(F.false_color(v, None, t)[..., None], 1, -1)[..., 0])
    assert np.all(np.diff(lum[0]) > -1e-6)  # viridis is monotonic in lightness


def test_contour_mask(table):
    y = np.array([[5, 5, 50, 50], [5, 5, 50, 50], [5, 5, 5, 5]], float)
    cov = np.ones(y.shape, bool)
    m = F.contour_mask(y, cov, table)
    want = np.array([[0, 1, 1, 0], [0, 1, 1, 1], [0, 0, 1, 1]], bool)
    assert np.array_equal(m, want)
    one = F.contour_mask(y, cov, table, one_sided=True)
    assert np.array_equal(one, np.array([[0, 1, 0, 0], [0, 1, 0, 0], [0, 0, 1, 1]], bool))
    cov[:, 2:] = False  # uncovered neighbours never make contours
    assert not F.contour_mask(y, cov, table).any()
    out = F.false_color(y, None, table, contours=True, contour_color="#010203")
    assert np.array_equal(out[0, 1], rgb8("#010203")) and np.array_equal(out[0, 0], rgb8("#2b83ba"))


@pytest.mark.parametrize("font", ["builtin", "oiio"])
def test_write_legend(tmp_path, table, font):
    import OpenImageIO as oiio

    p = tmp_path / "legend.png"
    F.write_legend(p, table, width=150, height=240, font=font)
    img = np.asarray(oiio.ImageBuf(str(p)).get_pixels(oiio.UINT8))
    assert img.shape == (240, 150, 3)
    flat = {tuple(c) for c in img.reshape(-1, 3)}
    for b in table.bands:
        assert b.color in flat  # exact band colours in the bar
    assert (255, 255, 255) in flat  # text
    log = F.generated_table(1e4, 4, log_decades=4, smooth=True)
    F.write_legend(tmp_path / "log.png", log, font=font)
    with pytest.raises(OptionError):
        F.write_legend(tmp_path / "x.png", table, width=10, height=10)


def test_builtin_font_draws_digits():
    img = np.zeros((9, 40, 3), np.float32)
    F.draw_text(img, 1, 1, "1.5e3", (1, 1, 1))
    assert img.any() and F.text_width("1.5e3") == 29
    assert img[:, 30:].max() == 0


# --------------------------------------------------------------------------- GLSL twin
