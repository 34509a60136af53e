"""One options layer under every front end: :class:`BakeOptions`, validated when built.

Every front end (the command line, ``batch`` manifests, the HTTP service, Dask, the
Python API) names options the same way, by the flat names of :data:`SPECS`
(``atlas_size``, ``tonemap``, ``fc_steps``...), and builds them with one function,
:func:`build_options`. Values may be typed (JSON, Python) or text (CSV cells,
command-line words); each is converted and range-checked, and the combination
rules reject what would otherwise be silently ignored (an operator parameter of
another operator, ``fc_steps`` without a generated scale, ``fc_max`` with a table,
``gzip`` without VRML...).

The operator names come from :mod:`gpubake.colour`, the formats from
:mod:`gpubake.exchange.export`, the palettes from :mod:`gpubake.falsecolor`:
one list each, shared by every front end.
"""

from __future__ import annotations

import contextvars
import math
import os
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

from .colour import DEFAULT_OPERATOR, OPERATORS, Y_WEIGHTS, default_params
from .errors import OptionError, plain
from .exchange.export import FORMATS
from .exchange.images import PNG_COMPRESSION
from .exchange.upaxis import UP_AXES
from .falsecolor import PALETTES, QUANTITY_UNITS
from .layout import LayoutOptions
from .minimise import MinimiseOptions

BACKENDS = ("gl", "reference")
GL_BACKENDS = ("auto", "egl", "osmesa")
PAGE_SPILLS = ("auto", "disk", "redraw")  # float pages beyond --page-memory (pagestore.py)
GENERATED = "generated"  # false_color value of a scale made from fc_max, fc_steps...
FC_QUANTITIES = tuple(QUANTITY_UNITS)  # what false colours can show
# how messages name options while build_options assembles a BakeOptions ("cli": flags)
_STYLE: contextvars.ContextVar[str] = contextvars.ContextVar("gpubake_option_style",
                                                             default="name")


@dataclass(frozen=True)
class Spec:
    """One option as every front end names it.

    name: flat name (manifests, HTTP JSON, Python keywords); kind: "int", "float",
    "bool", "str" or "formats"; lo/hi: inclusive bounds (lo_open: lo itself is not
    allowed); choices: allowed strings; runtime: does not change the output (not part
    of a batch's input hash, not settable per job); cli: the command-line flag
    (None: derived from the name; "" : not on the command line); negate: the flag
    sets the option to False (``--no-collision``); group: the --help section.
    """

    name: str
    kind: str
    default: Any
    help: str
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    choices: tuple[str, ...] | None = None
    optional: bool = False
    runtime: bool = False
    cli: str | None = None
    negate: bool = False
    metavar: str | None = None
    group: str = "bake"

    @property
    def flag(self) -> str:
        if self.cli:
            return self.cli
        return "--" + self.name.replace("_", "-")


# tone-mapping operator parameters (fields of the operators' dataclasses in colour.py)
TONEMAP_PARAMS = ("key", "white", "bias", "ldmax", "lddyn", "human_contrast")
# options of a generated false-colour scale (meaningless without fc_max)
GENERATED_SCALE = ("fc_steps", "fc_log", "fc_palette", "fc_smooth")

SPECS: tuple[Spec, ...] = (
    Spec("format", "formats", ("vrml",), f"comma-separated outputs: {', '.join(FORMATS)} "
         "(default vrml; x3d writes .x3dv and .x3d)", metavar="LIST"),
    Spec("atlas_size", "int", 2048, "page size in texels (default 2048)", lo=16, hi=16384,
         metavar="N"),
    Spec("texel_size", "float", 0.02, "metres per texel for untextured surfaces "
         "(default 0.02)", lo=1e-6, hi=1e6, metavar="M"),
    Spec("padding", "int", 4, "gutter texels between charts and at page borders "
         "(default 4)", lo=0, hi=256, metavar="N"),
    Spec("align", "int", 8, "chart origins on multiples of N texels (default 8)", lo=1,
         hi=256, metavar="N"),
    Spec("texture_density", "bool", True, "do not raise textured charts to their "
         "texture's density", cli="--no-texture-density", negate=True),
    Spec("texture_align", "bool", True, "do not lay textured planar surfaces out on their "
         "texture's own texel grid (resample the texture instead)",
         cli="--no-texture-align", negate=True),
    Spec("max_pages", "int", 1000, "refuse, before any work, a layout of more than N "
         "atlas pages (default 1000; 0: no limit): a scene in millimetres needs a million "
         "times the texels", lo=0, hi=1 << 24, runtime=True, metavar="N"),
    Spec("up", "str", "y", "the scene's up axis: y (glTF 2.0; default) or z (a +Z up scene "
         "is turned once when loaded, (x, y, z) -> (x, z, -y): every output, the viewpoint "
         "and the report's bounds are +Y up)", choices=UP_AXES),
    Spec("max_error", "float", 0.5, "minimisation: largest error a chart may get from a "
         "lower density, in 8-bit steps of the output (default 0.5); 0 disables "
         "minimisation", lo=0, hi=255, metavar="LSB"),
    Spec("tonemap", "str", DEFAULT_OPERATOR, f"tone-mapping operator: {', '.join(OPERATORS)} "
         f"(default {DEFAULT_OPERATOR})", choices=OPERATORS, group="tonemap"),
    Spec("exposure", "float", None, "exposure: manual scale, 1/(cd/m2) (default: Ward 1994 "
         "automatic)", lo=0, lo_open=True, hi=1e12, optional=True, group="tonemap"),
    Spec("key", "float", None, "reinhard: key value a (default 0.18)", lo=0, lo_open=True,
         hi=10, optional=True, group="tonemap"),
    Spec("white", "float", None, "reinhard: world luminance mapped to white, cd/m2 "
         "(default: the scene maximum)", lo=0, lo_open=True, hi=1e15, optional=True,
         group="tonemap"),
    Spec("bias", "float", None, "drago: bias (default 0.85)", lo=0, lo_open=True, hi=1,
         optional=True, group="tonemap"),
    Spec("ldmax", "float", None, "exposure (automatic), drago, ward-histogram: display "
         "maximum luminance, cd/m2 (default 100)", lo=0, lo_open=True, hi=1e6,
         optional=True, group="tonemap"),
    Spec("lddyn", "float", None, "ward-histogram: display dynamic range (default 100)",
         lo=1, lo_open=True, hi=1e6, optional=True, group="tonemap"),
    Spec("human_contrast", "bool", False, "ward-histogram: human contrast sensitivity "
         "ceiling (pcond -s)", group="tonemap"),
    Spec("primaries", "str", "rec709", "CIE Y weights of the RGB primaries for luminance "
         "statistics and false colours (default rec709: 0.2126 0.7152 0.0722)",
         choices=tuple(sorted(Y_WEIGHTS))),
    Spec("false_color", "str", None, "false colours of the luminance from a band table "
         "(.json or .csv, see README)", optional=True, metavar="TABLE", group="false"),
    Spec("fc_max", "float", None, "generated scale: top of the scale in cd/m2, or lux with "
         "--fc-quantity illuminance (like Radiance falsecolor -s)", lo=0, lo_open=True,
         hi=1e15, optional=True, group="false"),
    Spec("fc_steps", "int", 8, "generated scale: bands (default 8)", lo=1, hi=256,
         group="false"),
    Spec("fc_log", "float", None, "generated scale: logarithmic over DECADES decades below "
         "--fc-max", lo=0, lo_open=True, hi=30, optional=True, metavar="DECADES",
         group="false"),
    Spec("fc_palette", "str", "def", f"generated scale: {' or '.join(PALETTES)} "
         "(falsecolor's default palette, or viridis)", choices=PALETTES, group="false"),
    Spec("fc_smooth", "bool", False, "generated scale: continuous colours instead of steps",
         group="false"),
    Spec("fc_contours", "bool", False, "draw band-edge contour lines (black, one texel wide "
         "per side)", group="false"),
    Spec("fc_quantity", "str", "luminance", "what the false colours show: luminance "
         "(cd/m2, default) or illuminance (lux, the side shown, no material: isolux maps "
         "as Radiance falsecolor -i)", choices=FC_QUANTITIES, group="false"),
    Spec("hdr", "bool", False, "also write atlas_NNN.exr (linear L, float32 RGB + coverage "
         "alpha)"),
    Spec("png", "str", "fast", "atlas PNG encoding: fast (up filter, ISA-L deflate; "
         "default) or small (zlib 6, adaptive filters: ~13 % smaller, ~18x slower to write)",
         choices=tuple(PNG_COMPRESSION)),
    Spec("viewer_assets", "str", None, "html: folder of the npm packages x_ite and three at "
         "the pinned versions (an `npm install` folder or its node_modules); the page's "
         "scripts are copied beside it (offline) instead of loaded from jsDelivr",
         optional=True, metavar="DIR"),
    Spec("gzip", "bool", False, "write .wrz (gzipped VRML) instead of .wrl"),
    Spec("collision", "bool", True, "wrap the VRML and X3D shapes in Collision { collide "
         "FALSE } (faster loading)", cli="--no-collision", negate=True),
    Spec("backend", "str", "gl", "gl: OpenGL bake (default); reference: float64 NumPy "
         "(slow, exact)", choices=BACKENDS),
    Spec("check", "bool", False, "also bake with the reference and add a 'check' block to "
         "report.json"),
    Spec("page_memory", "int", 512, "float pages kept in memory between the passes "
         "(default 512 MB: a 2048^2 page is 64 MB); the rest per --page-spill; 0: none kept",
         lo=0, hi=1 << 24, runtime=True, metavar="MB"),
    Spec("page_spill", "str", "auto", "float pages beyond --page-memory: disk (written to "
         "the output's temporary folder, read back), redraw (drawn again when needed: "
         "nothing on disk, memory follows the pages in flight) or auto (default: redraw "
         "with the GL backend, disk for the reference backend and external page bakers "
         "such as Dask workers, whose draws are dear)", choices=PAGE_SPILLS, runtime=True),
    Spec("gl", "str", "auto", "OpenGL context: auto (EGL, then OSMesa; $GPUBAKE_GL_BACKEND "
         "overrides), egl or osmesa", choices=GL_BACKENDS, runtime=True),
    Spec("device", "int", None, "EGL device index", lo=0, hi=1024, optional=True,
         runtime=True),
    Spec("quiet", "bool", False, "no progress output", cli="-q", runtime=True),
)
SPEC = {s.name: s for s in SPECS}
ALIASES = {"formats": "format", "page_memory_mb": "page_memory", "gl_backend": "gl",
           "no_texture_density": "texture_density", "no_texture_align": "texture_align",
           "no_collision": "collision"}
RUNTIME = tuple(s.name for s in SPECS if s.runtime)
#: names a batch manifest row or a service job may set (the runtime options -- GL
#: context, device, page memory, quiet -- belong to whoever runs the bake)
OUTPUT_OPTIONS = tuple(s.name for s in SPECS if not s.runtime)
# BakeOptions fields whose name differs from the flat option name
_FIELD = {"format": "formats", "page_memory": "page_memory_mb", "gl": "gl_backend"}


@dataclass(frozen=True)
class BakeOptions:
    """Everything a bake needs to know, validated when constructed
    (:class:`~gpubake.errors.OptionError` names the first bad value or combination).

    Build it from flat names with :func:`build_options` (every front end does); the
    fields are grouped the way the stages read them.
    """

    layout: LayoutOptions = field(default_factory=LayoutOptions)
    backend: str = "gl"  # "gl" or "reference"
    gl_backend: str = "auto"  # "auto", "egl", "osmesa"
    device: int | None = None
    formats: tuple[str, ...] = ("vrml",)
    up: str = "y"  # the scene's up axis: "y" (glTF) or "z" (turned +Y up when loaded)
    tonemap: str = DEFAULT_OPERATOR
    exposure: float | None = None
    tonemap_params: dict = field(default_factory=dict)  # operator parameters by name
    primaries: str = "rec709"  # CIE Y weights: "rec709" or "radiance"
    false_color: str | None = None  # table file (JSON/CSV), or "generated" for fc_*
    fc_max: float | None = None
    fc_steps: int = 8
    fc_log: float | None = None
    fc_palette: str = "def"
    fc_smooth: bool = False
    fc_contours: bool = False
    fc_quantity: str = "luminance"  # "luminance" (cd/m2) or "illuminance" (lux)
    hdr: bool = False
    png: str = "fast"  # atlas PNG encoding: "fast" or "small" (images.PNG_COMPRESSION)
    # float pages kept in memory between passes: 512 MB keeps the 1M-triangle hall
    # building (160 pages) under 2 GiB peak RSS (BENCHMARKS.md, section 10)
    page_memory_mb: int = 512
    page_spill: str = "auto"  # beyond page_memory_mb: disk, redraw, auto (pagestore.py)
    check: bool = False
    gzip: bool = False
    collision: bool = True
    viewer_assets: str | None = None  # npm folder of the viewer page's scripts (html)
    quiet: bool = False
    minimise: MinimiseOptions = field(default_factory=MinimiseOptions)

    def __post_init__(self) -> None:
        object.__setattr__(self, "formats", tuple(self.formats))
        object.__setattr__(self, "tonemap_params", dict(self.tonemap_params))
        lay = self.layout
        style = _STYLE.get()
        for name, value in (("atlas_size", lay.atlas_size), ("texel_size", lay.texel_size),
                            ("padding", lay.padding), ("align", lay.align),
                            ("max_error", self.minimise.max_error),
                            ("page_memory", self.page_memory_mb), ("device", self.device),
                            ("exposure", self.exposure), ("fc_max", self.fc_max),
                            ("fc_steps", self.fc_steps), ("fc_log", self.fc_log)):
            _check_value(SPEC[name], value, _label(SPEC[name], style))
        for name, value in (("backend", self.backend), ("gl", self.gl_backend),
                            ("tonemap", self.tonemap), ("primaries", self.primaries),
                            ("fc_palette", self.fc_palette), ("png", self.png),
                            ("fc_quantity", self.fc_quantity), ("up", self.up),
                            ("page_spill", self.page_spill)):
            _check_value(SPEC[name], value, _label(SPEC[name], style))
        for f in self.formats:
            if f not in FORMATS:
                raise OptionError(f"unknown format {f!r}; choose from {', '.join(FORMATS)}")
        if not self.formats:
            raise OptionError(f"no output format; choose from {', '.join(FORMATS)}")
        if 2 * lay.padding + 1 > lay.atlas_size:
            raise OptionError(f"{_label(SPEC['padding'], style)} {lay.padding} leaves no room "
                              f"for a chart on a {lay.atlas_size}-texel page")
        _check_rules(self, set(), style)

    # ------------------------------------------------------------ views
    @property
    def uses_false_color(self) -> bool:
        return self.false_color is not None

    def to_dict(self) -> dict:
        """Every field (nested groups as objects), JSON-able: report.json's "options"."""
        d = asdict(self)
        d["formats"] = list(self.formats)
        return d

    def output_dict(self) -> dict:
        """The options that change the output (what a batch's input hash covers)."""
        d = self.to_dict()
        for k in RUNTIME:
            d.pop(_FIELD.get(k, k), None)
        for k in ("workers", "xatlas_timeout_s", "max_pages"):
            d["layout"].pop(k, None)
        return d

    def flat(self) -> dict[str, Any]:
        """The options that differ from the defaults, by flat names: the inverse of
        :func:`build_options` (``build_options(o.flat()) == o``)."""
        return {k: v for k, v in self._values().items() if v != SPEC[k].default}

    def _values(self) -> dict[str, Any]:
        """Every option by flat name."""
        return {s.name: _get(self, s.name) for s in SPECS}

    def replace(self, **values: Any) -> BakeOptions:
        """A copy with flat-named values changed (validated as :func:`build_options`)."""
        return build_options(values, base=self)


def _get(opts: BakeOptions, name: str) -> Any:
    if name in ("atlas_size", "texel_size", "padding", "align", "texture_density",
                "texture_align", "max_pages"):
        return getattr(opts.layout, name)
    if name == "max_error":
        return opts.minimise.max_error
    if name in TONEMAP_PARAMS:
        return opts.tonemap_params.get(name, SPEC[name].default)
    return getattr(opts, _FIELD.get(name, name))


# ---------------------------------------------------------------- values
def _label(spec: Spec, style: str) -> str:
    if style == "cli":
        return spec.flag if spec.cli != "-q" else "-q/--quiet"
    return spec.name


_TRUE = {"1", "true", "yes", "on"}
_FALSE = {"0", "false", "no", "off"}


def _plain(value: Any) -> str:
    """A value as a user wrote it: numbers by :func:`gpubake.errors.plain` (no NumPy or
    Python reprs), strings quoted and cut, booleans and null as in JSON."""
    if isinstance(value, str):
        return repr(value) if len(value) <= 60 else repr(value[:57] + "...")
    if isinstance(value, bool) or value is None:
        return str(value).lower() if value is not None else "null"
    if isinstance(value, int) and len(str(value)) > 30:
        return f"an integer of {len(str(value))} digits"
    try:
        float(value)
    except (TypeError, ValueError, OverflowError):
        text = str(value)
        return text if len(text) <= 60 else text[:57] + "..."
    return plain(value)


def _number(spec: Spec, value: Any, label: str) -> float:
    if isinstance(value, bool):
        raise OptionError(f"{label}: expected a number, got {_plain(value)}")
    if isinstance(value, str):
        text = value.strip()
        if len(text) > 64:
            raise OptionError(f"{label}: expected a number, got {_plain(value)}")
        try:
            v = float(text)
        except ValueError:
            raise OptionError(f"{label}: expected a number, got {_plain(value)}") from None
    elif isinstance(value, int):
        if abs(value) > 10**30:
            raise OptionError(f"{label}: {_plain(value)} is out of range")
        v = float(value)
    else:
        try:
            v = float(value)
        except (TypeError, ValueError, OverflowError):
            raise OptionError(f"{label}: expected a number, got {_plain(value)}") from None
    if not math.isfinite(v):
        raise OptionError(f"{label}: expected a finite number, got {_plain(v)}")
    return v


def _in_range(spec: Spec, v: float | int, label: str) -> None:
    lo, hi = spec.lo, spec.hi
    bad_lo = lo is not None and (v <= lo if spec.lo_open else v < lo)
    bad_hi = hi is not None and v > hi
    if bad_lo or bad_hi:
        if lo is not None and hi is not None:
            want = f"{'>' if spec.lo_open else '>='} {_plain(lo)} and <= {_plain(hi)}"
        elif lo is not None:
            want = f"{'>' if spec.lo_open else '>='} {_plain(lo)}"
        else:
            want = f"<= {_plain(hi)}"
        raise OptionError(f"{label} must be {want}, got {_plain(v)}")


def _numpy_bool(value: Any) -> bool:
    """Whether ``value`` is a NumPy boolean scalar (without importing NumPy)."""
    dtype = getattr(value, "dtype", None)
    return getattr(dtype, "kind", None) == "b" and getattr(value, "shape", None) == ()


def convert(spec: Spec, value: Any, label: str) -> Any:
    """``value`` (typed, or text from a CSV cell / command line) as the option's kind."""
    if spec.optional and (value is None or (isinstance(value, str) and value.strip().lower()
                                            in ("", "none", "null"))):
        return None
    kind = spec.kind
    if kind == "bool":
        if isinstance(value, bool):
            return value
        if _numpy_bool(value):  # numpy.True_ (a comparison's result), as numbers take int64
            return bool(value)
        if isinstance(value, str) and value.strip().lower() in _TRUE | _FALSE:
            return value.strip().lower() in _TRUE
        if isinstance(value, int) and value in (0, 1):
            return bool(value)
        raise OptionError(f"{label}: expected true or false, got {_plain(value)}")
    if kind in ("int", "float"):
        v = _number(spec, value, label)
        if kind == "int":
            if not v.is_integer():
                raise OptionError(f"{label}: expected an integer, got {_plain(value)}")
            _in_range(spec, int(v), label)
            return int(v)
        _in_range(spec, v, label)
        return v
    if kind == "formats":
        if isinstance(value, str):
            items = [f.strip().lower() for f in value.split(",") if f.strip()]
        elif isinstance(value, (list, tuple)) and all(isinstance(v, str) for v in value):
            items = [v.strip().lower() for v in value]
        else:
            raise OptionError(f"{label}: expected a comma-separated string or a list of "
                              f"strings, got {_plain(value)}")
        bad = [f for f in items if f not in FORMATS]
        if bad or not items:
            shown = ", ".join(map(repr, bad)) or _plain(value)
            raise OptionError(f"{label}: unknown format {shown}; choose from "
                              f"{', '.join(FORMATS)}")
        return tuple(dict.fromkeys(items))
    if spec.choices is None and isinstance(value, os.PathLike):
        value = os.fspath(value)  # a file or folder option given as a pathlib.Path
    if not isinstance(value, str):
        raise OptionError(f"{label}: expected a string, got {_plain(value)}")
    if spec.choices is not None:
        v = value.strip().lower()
        if v not in spec.choices:
            raise OptionError(f"{label}: unknown value {_plain(value)}; choose from "
                              f"{', '.join(spec.choices)}")
        return v
    if len(value) > 4096 or "\0" in value:
        raise OptionError(f"{label}: not a usable value")
    return value


def _check_value(spec: Spec, value: Any, label: str) -> None:
    """Range / choice check of an already typed field value (BakeOptions(...) directly)."""
    if value is None:
        if not spec.optional:
            raise OptionError(f"{label} must be set")
        return
    if spec.kind in ("int", "float"):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            try:
                value = float(value)
            except (TypeError, ValueError):
                raise OptionError(f"{label}: expected a number, got {_plain(value)}") from None
        if not math.isfinite(float(value)):
            raise OptionError(f"{label}: expected a finite number, got {_plain(value)}")
        if spec.kind == "int" and not float(value).is_integer():
            raise OptionError(f"{label}: expected an integer, got {_plain(value)}")
        _in_range(spec, float(value), label)
    elif spec.choices is not None and value not in spec.choices:
        raise OptionError(f"{label}: unknown value {_plain(value)}; choose from "
                          f"{', '.join(spec.choices)}")


# ---------------------------------------------------------------- combination rules
def _check_rules(o: BakeOptions, given: set[str], style: str = "name") -> None:
    """What would be silently ignored is an error. ``given``: flat names the user set
    (the builder knows; a BakeOptions built directly is checked by its values)."""

    def lab(name: str) -> str:
        return _label(SPEC[name], style)

    def set_(name: str) -> bool:
        # given, or not the default; a switch given at its default asks for nothing
        # (``"gzip": false`` with glTF output: accepted, as leaving it out)
        spec = SPEC[name]
        at_default = _get(o, name) == spec.default
        return not at_default or (name in given and spec.kind != "bool")

    fc = o.false_color is not None
    generated = o.false_color == GENERATED
    if generated and o.fc_max is None:
        raise OptionError(f"a generated false-colour scale needs {lab('fc_max')} (the top of "
                          "the scale, cd/m2)")
    if o.fc_max is not None and fc and not generated:
        raise OptionError(f"{lab('fc_max')} makes a generated scale; it cannot be combined "
                          f"with the band table {lab('false_color')} {o.false_color}")
    for name in GENERATED_SCALE:
        if set_(name) and not generated:
            why = "a band table is given instead" if fc else "no false colours are asked for"
            raise OptionError(f"{lab(name)} applies to a generated false-colour scale "
                              f"({lab('fc_max')}), but {why}")
    if set_("fc_contours") and not fc:
        raise OptionError(f"{lab('fc_contours')} needs false colours ({lab('false_color')} "
                          f"or {lab('fc_max')})")
    if set_("fc_quantity") and not fc:
        raise OptionError(f"{lab('fc_quantity')} needs false colours ({lab('false_color')} "
                          f"or {lab('fc_max')})")
    params = set(o.tonemap_params)
    unknown = sorted(params - set(TONEMAP_PARAMS))
    if unknown:
        raise OptionError(f"unknown tone-mapping parameter {unknown[0]!r}; known: "
                          f"{', '.join(TONEMAP_PARAMS)}")
    if fc:
        tm = sorted(n for n in ("tonemap", "exposure", *TONEMAP_PARAMS) if set_(n))
        if tm:
            raise OptionError(f"{', '.join(lab(n) for n in tm)}: tone mapping does not apply "
                              "with false colours (the bands map luminance directly)")
    else:
        allowed = {f.name for f in fields(default_params(o.tonemap))}
        wrong = sorted(n for n in TONEMAP_PARAMS if set_(n) and n not in allowed)
        if wrong:
            raise OptionError(f"{', '.join(lab(n) for n in wrong)}: not a parameter of "
                              f"{lab('tonemap')} {o.tonemap} (its parameters: "
                              f"{', '.join(_params_of(o.tonemap, style)) or 'none'})")
        if o.exposure is not None and o.tonemap != "exposure":
            raise OptionError(f"{lab('exposure')} applies to {lab('tonemap')} exposure, not "
                              f"{o.tonemap}")
        if o.exposure is not None and set_("ldmax"):
            raise OptionError(f"{lab('ldmax')} sets the automatic exposure (Ward's scale for "
                              f"a display of that luminance); it does not apply with a manual "
                              f"{lab('exposure')}")
    for name, v in o.tonemap_params.items():
        _check_value(SPEC[name], v, lab(name))
    # VRML is written for vrml, and for html alone (the page's scene then)
    vrml = "vrml" in o.formats or set(o.formats) == {"html"}
    if set_("gzip") and not vrml:
        raise OptionError(f"{lab('gzip')} applies to VRML output; add vrml to "
                          f"{lab('format')}")
    if set_("collision") and not (vrml or {"x3d", "x3dv"} & set(o.formats)):
        raise OptionError(f"{lab('collision')} applies to VRML and X3D output; add vrml or "
                          f"x3d to {lab('format')}")
    if set_("viewer_assets") and "html" not in o.formats:
        raise OptionError(f"{lab('viewer_assets')} applies to the viewer page; add html to "
                          f"{lab('format')}")
    if o.backend == "reference":
        for name in ("gl", "device", "check"):
            if set_(name):
                what = ("compares the OpenGL bake with the reference"
                        if name == "check" else "chooses the OpenGL context")
                raise OptionError(f"{lab(name)} {what}; it does not apply to "
                                  f"{lab('backend')} reference")
    if o.device is not None and o.gl_backend == "osmesa":
        raise OptionError(f"{lab('device')} picks an EGL device; it does not apply to "
                          f"{lab('gl')} osmesa")


def _params_of(op: str, style: str) -> list[str]:
    names = [f.name for f in fields(default_params(op)) if f.name in TONEMAP_PARAMS]
    if op == "exposure":
        names = ["exposure", *names]
    return [_label(SPEC[n], style) for n in names]


# ---------------------------------------------------------------- the builder
def normalise_name(raw: Any) -> str:
    name = str(raw).strip().replace("-", "_").lstrip("_")
    if "." in name:  # "layout.atlas_size": the group prefix of the nested fields
        name = name.rpartition(".")[2]
    return ALIASES.get(name, name)


def merge_values(*layers: Mapping[str, Any]) -> dict[str, Any]:
    """Layers of flat option values (a manifest's defaults, then a row's), merged by
    option: a later layer's value wins whichever name it uses (``formats`` over
    ``format``), each option kept once under the name its winning layer gave; one layer
    naming an option twice is an :class:`OptionError` (as in :func:`build_options`)."""
    merged: dict[str, tuple[Any, Any]] = {}
    for layer in layers:
        seen: dict[str, Any] = {}
        for raw, value in layer.items():
            name = normalise_name(raw)
            if name in seen:
                raise OptionError(f"{_plain(str(seen[name]))} and {_plain(str(raw))} name the "
                                  "same option; give it once")
            seen[name] = raw
            merged[name] = (raw, value)
    return {raw: value for raw, value in merged.values()}


def build_options(values: Mapping[str, Any] | None = None, *, base: BakeOptions | None = None,
                  style: str = "name", allow: Iterable[str] | None = None) -> BakeOptions:
    """BakeOptions from flat option names (see :data:`SPECS`), on top of ``base``.

    values: name -> value, typed or text; ``no_collision``/``no_texture_density``
    take the negated flag. style: "cli" names options by their flags in messages
    (``--fc-steps``), "name" by their names (``fc_steps``). allow: the names this
    front end accepts (e.g. the service refuses runtime options per job); others are
    an error. Raises :class:`OptionError` for an unknown name, a bad value or a
    combination that would be ignored.
    """
    base = base or BakeOptions()
    if values is None:
        values = {}
    if not isinstance(values, Mapping):
        raise OptionError(f"options must be an object of name: value, got {_plain(values)}")
    allowed = set(SPEC) if allow is None else set(allow)
    flat = base._values()
    given: set[str] = set()
    for raw, value in merge_values(values).items():  # (one option named twice: refused)
        key = str(raw).strip().replace("-", "_").lstrip("_")
        name = normalise_name(raw)
        spec = SPEC.get(name)
        if spec is not None and name not in allowed and spec.runtime:
            raise OptionError(f"{_plain(str(raw))} is not settable here: it belongs to whoever "
                              "runs the bake (the command line's or the service's own "
                              "option), not to one scene or job")
        if spec is None or name not in allowed:
            known = ", ".join(sorted(allowed))
            raise OptionError(f"unknown option {_plain(str(raw))}; known: {known}")
        label = _label(spec, style)
        v = convert(spec, value, label)
        if key in ("no_collision", "no_texture_density", "no_texture_align"):
            if not isinstance(v, bool):
                raise OptionError(f"{label}: expected true or false")
            v = not v
        flat[name] = v
        given.add(name)
    # a scale from fc_max: false_color says "generated" unless a table is named
    if "fc_max" in given and flat["fc_max"] is not None and flat["false_color"] is None:
        flat["false_color"] = GENERATED
    if "false_color" in given and flat["false_color"] is None and base.false_color == GENERATED:
        flat["fc_max"] = None
    opts = _assemble(base, flat, style)
    _check_rules(opts, given, style)
    return opts


def _assemble(base: BakeOptions, flat: dict[str, Any], style: str) -> BakeOptions:
    layout = replace(base.layout, atlas_size=flat["atlas_size"], texel_size=flat["texel_size"],
                     padding=flat["padding"], align=flat["align"],
                     texture_density=flat["texture_density"],
                     texture_align=flat["texture_align"], max_pages=flat["max_pages"])
    minimise = replace(base.minimise, max_error=flat["max_error"])
    params = {n: flat[n] for n in TONEMAP_PARAMS if flat[n] != SPEC[n].default}
    token = _STYLE.set(style)
    try:
        return BakeOptions(
            layout=layout, minimise=minimise, backend=flat["backend"], gl_backend=flat["gl"],
            device=flat["device"], formats=flat["format"], tonemap=flat["tonemap"],
            exposure=flat["exposure"], tonemap_params=params, primaries=flat["primaries"],
            false_color=flat["false_color"], fc_max=flat["fc_max"], fc_steps=flat["fc_steps"],
            fc_log=flat["fc_log"], fc_palette=flat["fc_palette"], fc_smooth=flat["fc_smooth"],
            fc_contours=flat["fc_contours"], fc_quantity=flat["fc_quantity"],
            hdr=flat["hdr"], png=flat["png"], up=flat["up"],
            page_memory_mb=flat["page_memory"], page_spill=flat["page_spill"],
            check=flat["check"], gzip=flat["gzip"],
            collision=flat["collision"], viewer_assets=flat["viewer_assets"],
            quiet=flat["quiet"])
    finally:
        _STYLE.reset(token)


def input_paths(opts: BakeOptions) -> list[str]:
    """The files and folders besides the scene that a bake with ``opts`` reads: the
    false-colour table, the viewer-assets folder. An output folder must never contain
    one of them (:func:`gpubake.outdir.check_target`'s ``protect``)."""
    out = []
    if opts.false_color not in (None, GENERATED):
        out.append(opts.false_color)
    if opts.viewer_assets is not None:
        out.append(opts.viewer_assets)
    return out


def false_color_table(opts: BakeOptions):
    """The false-colour table of the options (loaded or generated), or None."""
    from . import falsecolor

    if opts.false_color is None:
        return None
    table = (falsecolor.load_table(opts.false_color) if opts.false_color != GENERATED else
             falsecolor.generated_table(opts.fc_max, opts.fc_steps, opts.fc_log,
                                        opts.fc_palette, opts.fc_smooth,
                                        quantity=opts.fc_quantity,
                                        unit=QUANTITY_UNITS[opts.fc_quantity]))
    if table.quantity != opts.fc_quantity:
        flag = "fc_quantity" if _STYLE.get() == "name" else "--fc-quantity"
        raise OptionError(f"{opts.false_color}: the table's quantity is {table.quantity!r}, but "
                          f"the bake maps {opts.fc_quantity} ({flag} {opts.fc_quantity}); "
                          f"set {flag} {table.quantity} or change the table's \"quantity\"")
    return table


__all__ = ["BakeOptions", "GENERATED", "OUTPUT_OPTIONS", "RUNTIME", "SPECS", "Spec",
           "build_options", "false_color_table", "input_paths", "merge_values"]
