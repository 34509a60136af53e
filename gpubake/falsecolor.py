"""False-colour maps of baked luminance (NumPy twin of ``shaders/falsecolor.glsl``).

A :class:`FalseColorTable` is a list of half-open bands ``[min, max)`` of a
quantity (luminance in cd/m² by default), each with one colour, plus the
colours for values below the first band (``under``), at or above the last
band (``over``) and for invalid values (``invalid``: NaN or negative).
Colours are 8-bit sRGB-encoded (``"#rrggbb"``); :func:`false_color` returns
them as float32 ``c/255``, so a covered texel's colour is *exactly* its
band's colour (stepped tables; no dithering, no interpolation), and an
8-bit writer (``round(255 v)``) gives back the table's bytes.

Sources
-------
* JSON: ``{"quantity": "luminance", "unit": "cd/m2", "bands": [{"min": 0,
  "max": 10, "color": "#2b83ba"}, ...], "under": "#000000", "over":
  "#ffffff", "invalid": "#ff00ff"}`` (:func:`load_table`).
* CSV with a header ``min,max,color`` and one band per row; optional rows
  whose first field is ``under``, ``over``, ``invalid``, ``quantity`` or
  ``unit`` carry that value in the third column (``under,,#000000``);
  blank lines and lines starting with ``#`` are ignored.
* Generated like Radiance ``falsecolor`` (:func:`generated_table`): ``steps``
  equal bands from 0 to ``max`` (linear) or over ``log_decades`` decades
  below ``max`` (logarithmic, falsecolor ``-log``), coloured with
  falsecolor's default ``def`` palette or viridis.  Stepped colours are the
  palette at the band centre (falsecolor ``-cp``); ``smooth=True`` colours each
  texel by its own position on the scale.

Bands must be sorted, each ``min < max``, and contiguous (``band[i].min ==
band[i-1].max``): a gap or an overlap raises
:class:`gpubake.errors.OptionError` naming the file and the (0-based) band index.

Viewing false-colour textures
-----------------------------
The colours are per texel of the lightmap page.  A viewer that samples the
texture with bilinear filtering (the default of VRML/X3D/glTF viewers)
blends the colours of neighbouring texels: at a band edge the two band
colours are mixed over one texel width, so the rendered image shows
intermediate colours that are in no band (a 1-texel-wide ramp).  Under
minification (mipmaps) whole groups of texels are averaged and small
regions take the average colour.  Only nearest-neighbour sampling at
magnification shows the exact table colours.  Contour lines
(:func:`contour_mask`) are drawn in the page's texel grid: a contour is a set
of whole texels (one texel on each side of a band edge, or only the lower
side with ``one_sided=True``), so it is 1-2 texels wide on the surface,
its width in metres varies with the chart's texel density, and bilinear
filtering softens it over a further texel.  Gutter/uncovered texels never
produce contours.
"""

from __future__ import annotations

import csv
import json
import math
import os
from dataclasses import dataclass, field

import numpy as np

from .colour import luminance, srgb_encode  # noqa: F401  (luminance: convenience re-export)
from .errors import OptionError

RGB8 = tuple[int, int, int]


def parse_color(text, where: str = "") -> RGB8:
    s = str(text).strip()
    if len(s) == 7 and s[0] == "#":
        try:
            return (int(s[1:3], 16), int(s[3:5], 16), int(s[5:7], 16))
        except ValueError:
            pass
    raise OptionError(f"{where}invalid colour {text!r} (expected '#rrggbb')")


def format_color(c: RGB8) -> str:
    return "#{:02x}{:02x}{:02x}".format(*c)


@dataclass(frozen=True)
class Band:
    min: float
    max: float
    color: RGB8


@dataclass(frozen=True)
class FalseColorTable:
    """Bands ``[min, max)`` with exact colours; see the module docstring.

    ``smooth``: colour from ``ramp`` (sRGB-encoded float colours, evaluated by
    linear interpolation at the texel's position ``v`` in [0, 1] over
    ``[bands[0].min, bands[-1].max)``, logarithmic when ``log_decades`` is
    set) instead of the band colour.  ``under``/``over``/``invalid`` are the same
    in both modes.
    """

    bands: tuple[Band, ...]
    under: RGB8 = (0, 0, 0)
    over: RGB8 = (255, 255, 255)
    invalid: RGB8 = (255, 0, 255)
    quantity: str = "luminance"
    unit: str = "cd/m2"
    log_decades: float | None = None
    smooth: bool = False
    ramp: tuple[tuple[float, float, float], ...] | None = None
    source: str = "<table>"
    _edges: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        validate_bands(self.bands, self.source)
        if self.smooth and not self.ramp:
            raise OptionError(f"{self.source}: a smooth table needs a colour ramp")
        edges = np.array([b.min for b in self.bands] + [self.bands[-1].max], dtype=np.float64)
        object.__setattr__(self, "_edges", edges)

    @property
    def edges(self) -> np.ndarray:
        """The n+1 band edges (float64)."""
        return self._edges.copy()

    @property
    def colors(self) -> np.ndarray:
        """(n, 3) uint8 band colours."""
        return np.array([b.color for b in self.bands], dtype=np.uint8)

    def band_index(self, Y) -> np.ndarray:
        """Band of each value: 0..n-1; -1 under, n over, -2 invalid (NaN or < 0)."""
        y = np.asarray(Y)
        y32 = y.astype(np.float32)  # the GPU compares in float32
        e32 = self._edges.astype(np.float32)
        idx = np.searchsorted(e32, y32, side="right").astype(np.int64) - 1
        n = len(self.bands)
        idx = np.where(idx >= n, n, idx)  # y >= last edge: over
        idx = np.where(np.isnan(y32) | (y32 < 0), -2, idx)
        return idx

    def to_dict(self) -> dict:
        return {
            "quantity": self.quantity,
            "unit": self.unit,
            "bands": [
                {"min": b.min, "max": b.max, "color": format_color(b.color)} for b in self.bands
            ],
            "under": format_color(self.under),
            "over": format_color(self.over),
            "invalid": format_color(self.invalid),
        }


def validate_bands(bands, source: str = "<table>") -> None:
    if not bands:
        raise OptionError(f"{source}: the table has no bands")
    for i, b in enumerate(bands):
        if not (math.isfinite(b.min) and math.isfinite(b.max)):
            raise OptionError(f"{source}: band {i}: min and max must be finite numbers")
        if not b.min < b.max:
            raise OptionError(f"{source}: band {i}: min ({b.min:g}) must be < max ({b.max:g})")
        if i:
            prev = bands[i - 1]
            if b.min > prev.max:
                raise OptionError(
                    f"{source}: band {i}: gap between band {i - 1} (max {prev.max:g}) "
                    f"and band {i} (min {b.min:g}); bands must be contiguous"
                )
            if b.min < prev.max:
                raise OptionError(
                    f"{source}: band {i}: overlaps band {i - 1} (band {i} min {b.min:g} < "
                    f"band {i - 1} max {prev.max:g}); bands must be sorted and non-overlapping"
                )


def _number(v, where: str) -> float:
    if isinstance(v, bool):
        raise OptionError(f"{where}expected a number, got {v!r}")
    try:
        x = float(v)
    except (TypeError, ValueError):
        raise OptionError(f"{where}expected a number, got {v!r}") from None
    return x


def table_from_dict(d: dict, source: str = "<table>") -> FalseColorTable:
    if not isinstance(d, dict):
        raise OptionError(f"{source}: expected a JSON object")
    raw = d.get("bands")
    if not isinstance(raw, list):
        raise OptionError(f"{source}: missing 'bands' list")
    bands = []
    for i, b in enumerate(raw):
        where = f"{source}: band {i}: "
        if not isinstance(b, dict) or not {"min", "max", "color"} <= set(b):
            raise OptionError(f"{where}needs 'min', 'max' and 'color'")
        bands.append(
            Band(_number(b["min"], where), _number(b["max"], where), parse_color(b["color"], where))
        )
    kw = {}
    for key in ("under", "over", "invalid"):
        if key in d:
            kw[key] = parse_color(d[key], f"{source}: '{key}': ")
    for key in ("quantity", "unit"):
        if key in d:
            kw[key] = str(d[key]).strip()
    if "quantity" in kw:
        kw["quantity"] = kw["quantity"].lower()
        if kw["quantity"] not in QUANTITY_UNITS:
            raise OptionError(f"{source}: 'quantity' is {kw['quantity']!r}; expected one of "
                              f"{', '.join(QUANTITY_UNITS)}")
        kw.setdefault("unit", QUANTITY_UNITS[kw["quantity"]])
    return FalseColorTable(bands=tuple(bands), source=source, **kw)


def _load_csv(path: str) -> FalseColorTable:
    with open(path, newline="", encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    rows = [r for r in rows if any(c.strip() for c in r) and not r[0].lstrip().startswith("#")]
    if not rows or [c.strip().lower() for c in rows[0][:3]] != ["min", "max", "color"]:
        raise OptionError(f"{path}: the first row must be the header 'min,max,color'")
    bands, extra = [], {}
    for r in rows[1:]:
        r = [c.strip() for c in r] + ["", "", ""]
        key = r[0].lower()
        if key in ("under", "over", "invalid", "quantity", "unit"):
            extra[key] = r[2]
            continue
        where = f"{path}: band {len(bands)}: "
        bands.append({"min": _number(r[0], where), "max": _number(r[1], where), "color": r[2]})
    return table_from_dict({"bands": bands, **extra}, source=path)


def load_table(path: str | os.PathLike) -> FalseColorTable:
    """Load a user table from ``.json`` or ``.csv`` (by extension; other names: JSON)."""
    path = os.fspath(path)
    try:
        if path.lower().endswith(".csv"):
            return _load_csv(path)
        with open(path, encoding="utf-8") as fh:
            try:
                d = json.load(fh)
            except json.JSONDecodeError as e:
                raise OptionError(f"{path}: invalid JSON: {e}") from None
        return table_from_dict(d, source=path)
    except OSError as e:
        raise OptionError(f"{path}: cannot read false-colour table: {e.strerror}") from None


# --------------------------------------------------------------------------- palettes

# Radiance falsecolor's default palette ('def_redp/grnp/blup' in falsecolor.pl):
# 23 control points, linear RGB (Radiance pictures are linear), evenly spaced on [0, 1].
_DEF_R = (0.18848, 0.05468174, 0.00103547, 8.311144e-08, 7.449763e-06, 0.0004390987,
          0.001367254, 0.003076, 0.01376382, 0.06170773, 0.1739422, 0.2881156, 0.3299725,
          0.3552663, 0.372552, 0.3921184, 0.4363976, 0.6102754, 0.7757267, 0.9087369, 1.0,
          1.0, 0.9863)  # fmt: skip
_DEF_G = (0.0009766, 2.35501e-05, 0.0008966244, 0.0264977, 0.1256843, 0.2865799, 0.4247083,
          0.4739468, 0.4402732, 0.3671876, 0.2629843, 0.1725325, 0.1206819, 0.07316644,
          0.03761026, 0.01612362, 0.004773749, 6.830967e-06, 0.00803605, 0.1008085, 0.3106831,
          0.6447838, 0.9707)  # fmt: skip
_DEF_B = (0.2666, 0.3638662, 0.4770437, 0.5131397, 0.5363797, 0.5193677, 0.4085123, 0.1702815,
          0.05314236, 0.05194055, 0.08564082, 0.09881395, 0.08324373, 0.06072902, 0.0391076,
          0.02315354, 0.01284458, 0.005184709, 0.001691774, 2.432735e-05, 1.212949e-05,
          0.006659406, 0.02539)  # fmt: skip

# viridis (van der Walt & Smith, CC0), 17 samples at every 1/16 of the ramp,
# sRGB-encoded (interpolated in the encoded space, as matplotlib does).
_VIRIDIS = (
    (0.267004, 0.004874, 0.329415), (0.282327, 0.094955, 0.417331),
    (0.278826, 0.175490, 0.483397), (0.258965, 0.251537, 0.524736),
    (0.229739, 0.322361, 0.545706), (0.199430, 0.387607, 0.554642),
    (0.172719, 0.448791, 0.557885), (0.149039, 0.508051, 0.557250),
    (0.127568, 0.566949, 0.550556), (0.120081, 0.622161, 0.534946),
    (0.153894, 0.680203, 0.504172), (0.239374, 0.735588, 0.455688),
    (0.360741, 0.785964, 0.387814), (0.506271, 0.828786, 0.300362),
    (0.668054, 0.861999, 0.196293), (0.835270, 0.886029, 0.102646),
    (0.993248, 0.906157, 0.143936),
)  # fmt: skip

PALETTES = ("def", "viridis")


def palette_rgb(name: str, v) -> np.ndarray:
    """sRGB-encoded float colours (..., 3) of palette ``name`` at ``v`` in [0, 1] (clamped)."""
    v = np.clip(np.asarray(v, dtype=np.float64), 0.0, 1.0)
    if name == "def":
        ctrl = np.array([_DEF_R, _DEF_G, _DEF_B]).T
        x = np.linspace(0.0, 1.0, len(ctrl))
        lin = np.stack([np.interp(v, x, ctrl[:, c]) for c in range(3)], axis=-1)
        return srgb_encode(np.clip(lin, 0.0, 1.0))
    if name == "viridis":
        ctrl = np.array(_VIRIDIS)
        x = np.linspace(0.0, 1.0, len(ctrl))
        return np.stack([np.interp(v, x, ctrl[:, c]) for c in range(3)], axis=-1)
    raise OptionError(f"unknown palette {name!r}; expected one of {PALETTES}")


def _to8(c) -> RGB8:
    return tuple(int(x) for x in np.clip(np.round(np.asarray(c) * 255.0), 0, 255))


RAMP_SIZE = 64


def generated_table(
    max: float,
    steps: int = 8,
    log_decades: float | None = None,
    palette: str = "def",
    smooth: bool = False,
    *,
    quantity: str = "luminance",
    unit: str = "cd/m2",
    under: str = "#000000",
    over: str = "#ffffff",
    invalid: str = "#ff00ff",
) -> FalseColorTable:
    """A falsecolor-like scale: ``steps`` bands up to ``max``.

    Linear (``log_decades=None``): edges ``max*i/steps`` from 0.  Logarithmic:
    edges ``max * 10**(decades*(i/steps - 1))`` (falsecolor ``-log``).  Band ``i`` has
    the palette colour at ``(i + 0.5)/steps``; ``smooth=True`` keeps the bands (for
    the legend and contours) but colours by the continuous palette.
    ``under``/``over``/``invalid`` default to black/white/magenta (falsecolor itself
    clamps to the end colours instead).
    """
    pal = palette
    if pal not in PALETTES:
        raise OptionError(f"unknown palette {pal!r}; expected one of {PALETTES}")
    if not (isinstance(steps, int) and steps >= 1):
        raise OptionError(f"steps must be a positive integer, got {steps!r}")
    if not (math.isfinite(max) and max > 0):
        raise OptionError(f"the scale maximum must be a positive number, got {max!r}")
    if log_decades is not None and not (math.isfinite(log_decades) and log_decades > 0):
        raise OptionError(f"log_decades must be positive, got {log_decades!r}")
    i = np.arange(steps + 1) / steps
    if log_decades is None:
        edges = max * i
    else:
        edges = max * np.power(10.0, log_decades * (i - 1.0))
    edges[-1] = max
    cols = palette_rgb(pal, (np.arange(steps) + 0.5) / steps)
    bands = tuple(Band(float(edges[k]), float(edges[k + 1]), _to8(cols[k])) for k in range(steps))
    ramp = None
    if smooth:
        ramp = tuple(
            tuple(float(x) for x in c) for c in palette_rgb(pal, np.linspace(0, 1, RAMP_SIZE))
        )
    return FalseColorTable(
        bands=bands,
        under=parse_color(under),
        over=parse_color(over),
        invalid=parse_color(invalid),
        quantity=quantity,
        unit=unit,
        log_decades=log_decades,
        smooth=smooth,
        ramp=ramp,
        source=f"<generated {pal} {steps} steps>",
    )


# --------------------------------------------------------------------------- quantity
#: the quantities a table may map, with their default units
QUANTITY_UNITS = {"luminance": "cd/m2", "illuminance": "lux"}


def illuminance_scene(scene):
    """The scene whose baked "luminance" is the illuminance of the side shown, in lux
    (``--fc-quantity illuminance``, isolux maps as Radiance ``falsecolor -i``).

    Every material becomes neutral -- colour 1, kd = pi, ktd 0, no self-luminance, no
    texture -- so the method's rule L = color (kd E+ + ktd E-)/pi + color SelfLum gives
    L = E of the side shown: E+ on a face, E- on the reversed copy of a two-sided face
    (``double_sided`` is kept, so the layout makes the same sides). The texture plays no
    part, so charts take the plain ``texel_size`` density. kd = pi in float32 scales E by
    1 + 3e-8: far below the float32 interpolation's own rounding.
    """
    from dataclasses import replace

    materials = tuple(replace(m, color=(1.0, 1.0, 1.0), kd=math.pi, ktd=0.0,
                              self_luminance=(0.0, 0.0, 0.0), texture=None)
                      for m in scene.materials)
    return replace(scene, materials=materials)


# --------------------------------------------------------------------------- mapping


def scale_position(Y, table: FalseColorTable) -> np.ndarray:
    """Position v in [0, 1] of each value on the table's scale (smooth colouring)."""
    y = np.asarray(Y, dtype=np.float64)
    lo, hi = table._edges[0], table._edges[-1]
    if table.log_decades is not None and lo > 0:
        with np.errstate(divide="ignore", invalid="ignore"):
            v = (np.log10(np.maximum(y, lo)) - math.log10(lo)) / (math.log10(hi) - math.log10(lo))
    else:
        v = (y - lo) / (hi - lo)
    return np.clip(np.nan_to_num(v, nan=0.0), 0.0, 1.0)


def _ramp_eval(v: np.ndarray, ramp) -> np.ndarray:
    r = np.asarray(ramp, dtype=np.float64)
    t = v * (len(r) - 1)
    i = np.minimum(t.astype(np.int64), len(r) - 2)
    f = (t - i)[..., None]
    return r[i] * (1.0 - f) + r[i + 1] * f


def false_color(
    Y: np.ndarray,
    covered: np.ndarray | None,
    table: FalseColorTable,
    contours: bool = False,
    contour_color: str = "#000000",
) -> np.ndarray:
    """Map a page of values (H, W) to (H, W, 3) float32 sRGB-encoded colours.

    Stepped tables: each covered texel gets exactly its band colour / 255
    (``under``/``over``/``invalid`` outside the bands).  Uncovered texels are 0.
    ``contours``: paint :func:`contour_mask` texels with ``contour_color``.
    """
    y = np.asarray(Y)
    idx = table.band_index(y)
    n = len(table.bands)
    lut = np.concatenate(
        [table.colors, np.array([table.over, table.under, table.invalid], dtype=np.uint8)]
    ).astype(np.float32)
    # idx n -> over (row n), -1 -> under (row n+1), -2 -> invalid (row n+2)
    rows = np.where(idx >= 0, idx, n - idx)
    out = lut[rows] / np.float32(255.0)
    if table.smooth:
        inside = (idx >= 0) & (idx < n)
        if inside.any():
            sm = _ramp_eval(scale_position(y[inside], table), table.ramp)
            out[inside] = sm.astype(np.float32)
    if contours:
        m = contour_mask(y, covered, table)
        out[m] = np.asarray(parse_color(contour_color), dtype=np.float32) / np.float32(255.0)
    if covered is not None:
        out[~np.asarray(covered, dtype=bool)] = 0.0
    return out.astype(np.float32)


def contour_mask(
    Y: np.ndarray, covered: np.ndarray | None, table: FalseColorTable, one_sided: bool = False
) -> np.ndarray:
    """Texels whose band index differs from a covered 4-neighbour's (in the page's texel grid).

    Under/over/invalid count as bands of their own.  ``one_sided``: mark only the
    texel with the lower index, which makes the line one texel wide.
    """
    idx = table.band_index(np.asarray(Y))
    cov = np.ones(idx.shape, bool) if covered is None else np.asarray(covered, dtype=bool)
    key = np.where(idx == -2, -(10**9), idx)  # invalid sorts below everything
    mask = np.zeros(idx.shape, bool)
    for axis in (0, 1):
        a = [slice(None)] * 2
        b = [slice(None)] * 2
        a[axis] = slice(0, -1)
        b[axis] = slice(1, None)
        a, b = tuple(a), tuple(b)
        both = cov[a] & cov[b]
        diff = both & (key[a] != key[b])
        if one_sided:
            mask[a] |= diff & (key[a] < key[b])
            mask[b] |= diff & (key[b] < key[a])
        else:
            mask[a] |= diff
            mask[b] |= diff
    return mask


# --------------------------------------------------------------------------- GPU setup


def shader_setup(table: FalseColorTable, max_bands: int = 64) -> dict:
    """Uniform values for ``shaders/falsecolor.glsl`` (define ``FALSECOLOR_SMOOTH`` if
    ``table.smooth``; ``FC_MAX_BANDS``/``FC_RAMP_SIZE`` default to 64)."""
    n = len(table.bands)
    if n > max_bands:
        raise OptionError(f"{table.source}: {n} bands; the shader takes at most {max_bands}")
    edges = np.zeros(max_bands + 1, np.float32)
    edges[: n + 1] = table._edges.astype(np.float32)
    cols = np.zeros((max_bands, 3), np.float32)
    cols[:n] = table.colors / np.float32(255.0)
    u = {
        "fc_nbands": n,
        "fc_edges": tuple(float(x) for x in edges),
        "fc_colors": tuple(tuple(float(x) for x in c) for c in cols),
        "fc_under": tuple(c / 255.0 for c in table.under),
        "fc_over": tuple(c / 255.0 for c in table.over),
        "fc_invalid": tuple(c / 255.0 for c in table.invalid),
    }
    if table.smooth:
        lo, hi = float(table._edges[0]), float(table._edges[-1])
        log = table.log_decades is not None and lo > 0
        u.update(
            fc_ramp=tuple(table.ramp),
            fc_ramp_n=len(table.ramp),
            fc_log=1 if log else 0,
            fc_lo=math.log10(lo) if log else lo,
            fc_hi=math.log10(hi) if log else hi,
        )
    return u


# --------------------------------------------------------------------------- legend

# A 5x7 bitmap font (rows top to bottom, '#' = ink) for legends that must not depend
# on installed fonts.  Upper-case letters are drawn with the lower-case glyphs.
_GLYPHS = {
    "0": ".###.|#...#|#..##|#.#.#|##..#|#...#|.###.",
    "1": "..#..|.##..|..#..|..#..|..#..|..#..|.###.",
    "2": ".###.|#...#|....#|...#.|..#..|.#...|#####",
    "3": "#####|...#.|..#..|...#.|....#|#...#|.###.",
    "4": "...#.|..##.|.#.#.|#..#.|#####|...#.|...#.",
    "5": "#####|#....|####.|....#|....#|#...#|.###.",
    "6": "..##.|.#...|#....|####.|#...#|#...#|.###.",
    "7": "#####|....#|...#.|..#..|.#...|.#...|.#...",
    "8": ".###.|#...#|#...#|.###.|#...#|#...#|.###.",
    "9": ".###.|#...#|#...#|.####|....#|...#.|.##..",
    ".": ".....|.....|.....|.....|.....|.##..|.##..",
    ",": ".....|.....|.....|.....|.##..|..#..|.#...",
    "-": ".....|.....|.....|#####|.....|.....|.....",
    "+": ".....|..#..|..#..|#####|..#..|..#..|.....",
    "/": ".....|....#|...#.|..#..|.#...|#....|.....",
    ":": ".....|.##..|.##..|.....|.##..|.##..|.....",
    "=": ".....|.....|#####|.....|#####|.....|.....",
    "<": "...#.|..#..|.#...|#....|.#...|..#..|...#.",
    ">": ".#...|..#..|...#.|....#|...#.|..#..|.#...",
    "(": "..#..|.#...|#....|#....|#....|.#...|..#..",
    ")": "..#..|...#.|....#|....#|....#|...#.|..#..",
    "%": "##...|##..#|...#.|..#..|.#...|#..##|...##",
    "^": "..#..|.#.#.|#...#|.....|.....|.....|.....",
    "_": ".....|.....|.....|.....|.....|.....|#####",
    " ": ".....|.....|.....|.....|.....|.....|.....",
    "a": ".....|.....|.###.|....#|.####|#...#|.####",
    "b": "#....|#....|#.##.|##..#|#...#|#...#|####.",
    "c": ".....|.....|.###.|#....|#....|#...#|.###.",
    "d": "....#|....#|.##.#|#..##|#...#|#...#|.####",
    "e": ".....|.....|.###.|#...#|#####|#....|.###.",
    "f": "..##.|.#..#|.#...|###..|.#...|.#...|.#...",
    "g": ".....|.####|#...#|#...#|.####|....#|.###.",
    "h": "#....|#....|#.##.|##..#|#...#|#...#|#...#",
    "i": "..#..|.....|.##..|..#..|..#..|..#..|.###.",
    "j": "...#.|.....|..##.|...#.|...#.|#..#.|.##..",
    "k": "#....|#....|#..#.|#.#..|##...|#.#..|#..#.",
    "l": ".##..|..#..|..#..|..#..|..#..|..#..|.###.",
    "m": ".....|.....|##.#.|#.#.#|#.#.#|#...#|#...#",
    "n": ".....|.....|#.##.|##..#|#...#|#...#|#...#",
    "o": ".....|.....|.###.|#...#|#...#|#...#|.###.",
    "p": ".....|.....|####.|#...#|####.|#....|#....",
    "q": ".....|.....|.##.#|#..##|.####|....#|....#",
    "r": ".....|.....|#.##.|##..#|#....|#....|#....",
    "s": ".....|.....|.###.|#....|.###.|....#|####.",
    "t": ".#...|.#...|###..|.#...|.#...|.#..#|..##.",
    "u": ".....|.....|#...#|#...#|#...#|#..##|.##.#",
    "v": ".....|.....|#...#|#...#|#...#|.#.#.|..#..",
    "w": ".....|.....|#...#|#...#|#.#.#|#.#.#|.#.#.",
    "x": ".....|.....|#...#|.#.#.|..#..|.#.#.|#...#",
    "y": ".....|.....|#...#|#...#|.####|....#|.###.",
    "z": ".....|.....|#####|...#.|..#..|.#...|#####",
    "?": ".###.|#...#|....#|...#.|..#..|.....|..#..",
}
_GLYPHS["²"] = ".##..|...#.|..#..|.###.|.....|.....|....."
_FONT = {
    ch: np.array([[c == "#" for c in row] for row in g.split("|")], dtype=bool)
    for ch, g in _GLYPHS.items()
}


def text_width(text: str, scale: int = 1) -> int:
    return 6 * scale * len(text) - scale if text else 0


def draw_text(img: np.ndarray, x: int, y: int, text: str, color, scale: int = 1) -> None:
    """Draw ``text`` with the built-in 5x7 font; (x, y) is the top-left corner."""
    col = np.asarray(color, dtype=img.dtype)
    H, W = img.shape[:2]
    for k, ch in enumerate(text):
        g = _FONT.get(ch, _FONT.get(ch.lower(), _FONT["?"]))
        if scale > 1:
            g = np.kron(g, np.ones((scale, scale), dtype=bool))
        x0 = x + 6 * scale * k
        gy0, gx0 = max(0, -y), max(0, -x0)
        y1, x1 = min(H, y + g.shape[0]), min(W, x0 + g.shape[1])
        if y1 <= y + gy0 or x1 <= x0 + gx0:
            continue
        sub = g[gy0 : y1 - y, gx0 : x1 - x0]
        img[y + gy0 : y1, x0 + gx0 : x1][sub] = col


def _fmt(x: float) -> str:
    if x == 0:
        return "0"
    s = f"{x:.4g}"
    if "e" in s:
        m, e = s.split("e")
        s = f"{m}e{int(e)}"
    return s


def _oiio_text(img: np.ndarray, items) -> bool:
    """Draw (x, y_top, text, size) items with OpenImageIO's render_text; False if it fails."""
    import OpenImageIO as oiio

    H, W = img.shape[:2]
    buf = oiio.ImageBuf(oiio.ImageSpec(W, H, 3, oiio.FLOAT))
    buf.set_pixels(oiio.ROI(0, W, 0, H, 0, 1, 0, 3), np.ascontiguousarray(img, np.float32))
    for x, y, text, size in items:
        ok = oiio.ImageBufAlgo.render_text(buf, int(x), int(y + size * 0.8), text, int(size))
        if not ok:
            return False
    img[...] = np.asarray(buf.get_pixels(oiio.FLOAT)).reshape(H, W, 3)
    return True


def render_legend(
    table: FalseColorTable, width: int = 160, height: int = 256, font: str = "builtin"
) -> np.ndarray:
    """The legend as an (height, width, 3) float32 sRGB-encoded image.

    Colour bar on the left (lowest band at the bottom, equal height per band, or
    the continuous ramp for smooth tables), band edges labelled on the right, the
    unit (and 'log scale' for logarithmic tables) at the top, the under/over colours
    as small swatches below/above the bar.  ``font``: ``"builtin"`` (5x7 bitmap
    font, identical on every machine) or ``"oiio"`` (OpenImageIO ``render_text``
    with its default font; falls back to the built-in font when no font is found).
    """
    if width < 40 or height < 48:
        raise OptionError(f"legend too small ({width}x{height}); at least 40x48")
    img = np.full((height, width, 3), 0.15, np.float32)  # dark grey: black swatches show
    white = (1.0, 1.0, 1.0)
    sc = max(1, min(width // 120, height // 200))
    line = 9 * sc
    title = f"{table.quantity}, {table.unit}"
    title = title if table.log_decades is None else f"{title} (log)"
    top = line + 2 * sc + 6 * sc  # title line, then the 'over' swatch
    bottom = height - 6 * sc - 2 * sc
    bar_x0, bar_x1 = 2 * sc, 2 * sc + max(12, width // 6)
    n = len(table.bands)
    h = bottom - top
    ys = top + np.round(np.arange(n + 1)[::-1] * h / n).astype(int)  # edge k at ys[k]
    if table.smooth:
        for r in range(top, bottom):
            v = (bottom - r - 0.5) / h
            img[r, bar_x0:bar_x1] = _ramp_eval(np.array(v), table.ramp)
    else:
        for k, b in enumerate(table.bands):
            img[ys[k + 1] : ys[k], bar_x0:bar_x1] = np.asarray(b.color, np.float32) / 255.0
    img[top - 5 * sc : top - sc, bar_x0:bar_x1] = np.asarray(table.over, np.float32) / 255.0
    img[bottom + sc : bottom + 5 * sc, bar_x0:bar_x1] = np.asarray(table.under, np.float32) / 255.0
    items = [(bar_x0, 1, title, 7 * sc)]
    step = max(1, math.ceil((n + 1) * line / max(h, 1)))
    label_x = bar_x1 + 3 * sc
    for k in range(0, n + 1, step):
        y = int(ys[k])
        img[y - (1 if k == n else 0), bar_x1 : bar_x1 + 2 * sc] = white  # tick
        ty = min(max(y - 3 * sc, line), height - 7 * sc)
        items.append((label_x, ty, _fmt(table._edges[k]), 7 * sc))
    if font == "oiio" and _oiio_text(img, items):
        return img
    if font not in ("builtin", "oiio"):
        raise OptionError(f"unknown legend font {font!r}; expected 'builtin' or 'oiio'")
    for x, y, text, _size in items:
        draw_text(img, x, y, text, white, sc)
    return img


def write_legend(
    path: str | os.PathLike,
    table: FalseColorTable,
    width: int = 160,
    height: int = 256,
    font: str = "builtin",
) -> None:
    """Write :func:`render_legend` as an 8-bit sRGB PNG (OpenImageIO)."""
    import OpenImageIO as oiio

    img = render_legend(table, width, height, font)
    px = np.clip(np.round(img * 255.0), 0, 255).astype(np.uint8)
    path = os.fspath(path)
    out = oiio.ImageOutput.create(path)
    if out is None:
        raise OptionError(f"{path}: cannot write legend: {oiio.geterror()}")
    spec = oiio.ImageSpec(width, height, 3, oiio.UINT8)
    spec.attribute("oiio:ColorSpace", "sRGB")
    spec.attribute("ImageDescription", f"{table.quantity} false-colour legend ({table.unit})")
    if not out.open(path, spec) or not out.write_image(px):
        err = out.geterror()
        out.close()
        raise OptionError(f"{path}: cannot write legend: {err}")
    out.close()
