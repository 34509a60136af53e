"""The options layer (gpubake.options): one builder and one set of rules under every
front end. No OpenGL, no bakes."""

from __future__ import annotations

import json

import pytest

from gpubake import colour, falsecolor
from gpubake.errors import OptionError
from gpubake.exchange import export
from gpubake.layout import LayoutOptions
from gpubake.minimise import MinimiseOptions
from gpubake.options import GENERATED, RUNTIME, SPEC, SPECS, BakeOptions, build_options


def _help(capsys, *command) -> str:
    from gpubake.cli.main import build_parser

    with pytest.raises(SystemExit) as info:
        build_parser().parse_args([*command, "--help"])
    assert info.value.code == 0
    return capsys.readouterr().out


# ---------------------------------------------------------------- three ways of writing values
def test_from_cli_strings_via_argparse():
    from gpubake.cli.common import bake_options
    from gpubake.cli.main import build_parser

    a = build_parser().parse_args(
        ["bake", "s.glb", "-o", "out", "--atlas-size", "512", "--texel-size", "0.05",
         "--format", "vrml,gltf", "--fc-max", "100", "--fc-steps", "4", "--fc-log", "2",
         "--no-collision", "--hdr", "--page-memory", "0", "-q"])
    o = bake_options(a)
    assert o.layout.atlas_size == 512 and isinstance(o.layout.atlas_size, int)
    assert o.layout.texel_size == 0.05
    assert o.formats == ("vrml", "gltf")
    assert o.false_color == GENERATED and o.fc_max == 100.0
    assert o.fc_steps == 4 and o.fc_log == 2.0
    assert o.collision is False and o.hdr is True and o.quiet is True
    assert o.page_memory_mb == 0


def test_from_cli_strings_messages_name_flags():
    with pytest.raises(OptionError) as info:
        build_options({"fc_steps": "4"}, style="cli")
    assert "--fc-steps" in str(info.value) and "--fc-max" in str(info.value)
    with pytest.raises(OptionError) as info:
        build_options({"atlas_size": "big"}, style="cli")
    assert "--atlas-size" in str(info.value) and "'big'" in str(info.value)
    with pytest.raises(OptionError) as info:
        build_options({"fc_steps": "4"})  # the flat names elsewhere
    assert "fc_steps" in str(info.value) and "--" not in str(info.value)


def test_from_typed_json():
    values = json.loads('{"atlas_size": 512, "texel_size": 0.05, "hdr": true, '
                        '"format": ["vrml", "x3d"], "max_error": 0, "tonemap": "drago", '
                        '"bias": 0.7, "padding": 2.0}')
    o = build_options(values)
    assert o.layout.atlas_size == 512 and o.layout.padding == 2
    assert isinstance(o.layout.padding, int)
    assert o.layout.texel_size == 0.05 and o.hdr is True
    assert o.formats == ("vrml", "x3d") and o.minimise.max_error == 0
    assert o.tonemap == "drago" and o.tonemap_params == {"bias": 0.7}


@pytest.mark.parametrize("values, name", [
    ({"atlas_size": 512.5}, "atlas_size"),
    ({"atlas_size": True}, "atlas_size"),
    ({"hdr": 2}, "hdr"),
    ({"format": 3}, "format"),
    ({"tonemap": 1}, "tonemap"),
    ({"texel_size": [1]}, "texel_size"),
], ids=["float-for-int", "bool-for-int", "int-for-bool", "int-for-formats", "int-for-str",
        "list-for-float"])
def test_typed_json_wrong_type(values, name):
    with pytest.raises(OptionError) as info:
        build_options(values)
    assert name in str(info.value)


def test_from_csv_strings():
    o = build_options({"atlas_size": "512", "hdr": "yes", "collision": "no", "gzip": "off",
                       "texel_size": " 0.05 ", "format": "VRML, gltf", "exposure": "",
                       "check": "0", "png": "small"})
    assert o.layout.atlas_size == 512 and o.hdr is True and o.collision is False
    assert o.gzip is False and o.layout.texel_size == 0.05 and o.check is False
    assert o.formats == ("vrml", "gltf") and o.exposure is None and o.png == "small"


@pytest.mark.parametrize("cell", ["maybe", "2", "y e s"])
def test_csv_bad_bool(cell):
    with pytest.raises(OptionError) as info:
        build_options({"hdr": cell})
    assert "hdr" in str(info.value)


# ---------------------------------------------------------------- names
def test_aliases():
    o = build_options({"formats": "x3d,vrml", "no_collision": False, "layout.atlas_size": 256,
                       "no_texture_density": "yes", "page_memory_mb": 16,
                       "gl_backend": "osmesa", "fc-max": 10})
    assert o.formats == ("x3d", "vrml")
    assert o.collision is True  # no_collision false
    assert o.layout.atlas_size == 256
    assert o.layout.texture_density is False
    assert o.page_memory_mb == 16 and o.gl_backend == "osmesa"
    assert o.fc_max == 10.0
    assert build_options({"no_collision": "yes"}).collision is False


def test_unknown_name_lists_the_known_ones():
    with pytest.raises(OptionError) as info:
        build_options({"atlas_sise": 512})
    msg = str(info.value)
    assert "atlas_sise" in msg and "known" in msg
    for s in SPECS:
        assert s.name in msg, s.name


def test_unknown_name_lists_only_the_allowed_ones():
    allowed = [n for n in SPEC if n not in RUNTIME]
    for n in RUNTIME:  # a run-wide option where a scene's are given: said so
        with pytest.raises(OptionError, match=f"^'{n}' is not settable here"):
            build_options({n: SPEC[n].default}, allow=allowed)
    with pytest.raises(OptionError) as info:
        build_options({"quiett": True}, allow=allowed)
    msg = str(info.value)
    assert "quiett" in msg.split(";")[0]
    known = msg.split("known:")[1]
    for n in RUNTIME:
        assert n not in [k.strip() for k in known.split(",")], n
    for n in allowed:
        assert n in known, n


# ---------------------------------------------------------------- round trip
ROUND_TRIP = [
    ("defaults", {}),
    ("generated-scale", {"fc_max": 100, "fc_steps": 4, "fc_log": 2, "fc_palette": "viridis",
                         "fc_contours": True}),
    ("drago-bias", {"tonemap": "drago", "bias": 0.7, "ldmax": 200}),
    ("reference", {"backend": "reference", "atlas_size": 512, "max_error": 0}),
    ("formats-gzip", {"format": "vrml,gltf", "gzip": True, "collision": False, "hdr": True}),
    ("exposure", {"tonemap": "exposure", "exposure": 0.01}),
]


@pytest.mark.parametrize("values", [v for _, v in ROUND_TRIP], ids=[i for i, _ in ROUND_TRIP])
def test_flat_round_trips_through_build_options(values):
    o = build_options(values)
    flat = o.flat()
    assert set(flat) <= set(SPEC)  # only what differs from the defaults
    assert all(v != SPEC[k].default for k, v in flat.items())
    again = build_options(flat)
    assert again == o
    assert again.flat() == flat


def test_flat_through_json_round_trips():
    """flat() of a manifest's options, written and read back as JSON."""
    for _id, values in ROUND_TRIP:
        o = build_options(values)
        assert build_options(json.loads(json.dumps(o.flat()))) == o, _id


# ---------------------------------------------------------------- direct construction
@pytest.mark.parametrize("make, name", [
    (lambda: BakeOptions(layout=LayoutOptions(atlas_size=0)), "atlas_size"),
    (lambda: BakeOptions(layout=LayoutOptions(padding=-1)), "padding"),
    (lambda: BakeOptions(layout=LayoutOptions(texel_size=float("nan"))), "texel_size"),
    (lambda: BakeOptions(minimise=MinimiseOptions(max_error=-1)), "max_error"),
    (lambda: BakeOptions(fc_steps=0), "fc_steps"),
    (lambda: BakeOptions(tonemap="bogus"), "tonemap"),
    (lambda: BakeOptions(backend="vulkan"), "backend"),
    (lambda: BakeOptions(formats=("obj",)), "obj"),
    (lambda: BakeOptions(formats=()), "format"),
    (lambda: BakeOptions(fc_palette="jet"), "fc_palette"),
    (lambda: BakeOptions(device=-1), "device"),
    (lambda: BakeOptions(fc_steps=4), "fc_steps"),  # without a generated scale
    (lambda: BakeOptions(tonemap="drago", tonemap_params={"key": 0.2}), "key"),
    (lambda: BakeOptions(gzip=True, formats=("x3d",)), "gzip"),
], ids=["atlas_size", "padding", "texel_size-nan", "max_error", "fc_steps", "tonemap",
        "backend", "format", "no-format", "palette", "device", "fc_steps-alone",
        "key-drago", "gzip-x3d"])
def test_direct_construction_bad_value(make, name):
    with pytest.raises(OptionError) as info:
        make()
    msg = str(info.value)
    assert name in msg
    assert "np." not in msg and "float64" not in msg


def test_replace_validates():
    o = BakeOptions()
    assert o.replace(atlas_size=512).layout.atlas_size == 512
    with pytest.raises(OptionError):
        o.replace(atlas_size=0)
    with pytest.raises(OptionError):
        o.replace(bias=0.8)  # reinhard has no bias


# ---------------------------------------------------------------- output_dict
def test_output_dict_excludes_runtime_fields():
    o = build_options({"quiet": True, "gl": "egl", "device": 1, "page_memory": 0,
                       "page_spill": "redraw", "max_pages": 5})
    d = o.output_dict()
    for k in ("quiet", "gl_backend", "device", "page_memory_mb", "gl", "page_memory",
              "page_spill"):
        assert k not in d, k
    for k in ("workers", "xatlas_timeout_s", "max_pages"):
        assert k not in d["layout"], k
    json.dumps(d)  # JSON-able
    assert d == BakeOptions().output_dict()  # runtime fields only: the same output
    assert build_options({"atlas_size": 512}).output_dict() != d
    assert build_options({"hdr": True}).output_dict() != d


def test_runtime_specs_are_those_excluded():
    assert set(RUNTIME) == {"page_memory", "page_spill", "gl", "device", "quiet", "max_pages"}


# ---------------------------------------------------------------- front ends and choices
def test_every_spec_has_a_flag_in_bake_help(capsys):
    text = _help(capsys, "bake")
    for s in SPECS:
        assert s.flag.startswith("-"), s
        assert s.flag in text, s.flag
    assert "--quiet" in text


@pytest.mark.parametrize("command", ["demo", "batch"])
def test_every_spec_has_a_flag_in_other_help(capsys, command):
    text = _help(capsys, command)
    for s in SPECS:
        assert s.flag in text, (command, s.flag)


def test_operator_choices_come_from_colour(capsys):
    assert SPEC["tonemap"].choices == tuple(colour.OPERATORS)
    assert SPEC["tonemap"].default == colour.DEFAULT_OPERATOR
    for op in colour.OPERATORS:
        assert build_options({"tonemap": op}).tonemap == op
    with pytest.raises(OptionError) as info:
        build_options({"tonemap": "filmic"})
    for op in colour.OPERATORS:
        assert op in str(info.value)
    text = _help(capsys, "bake")
    for op in colour.OPERATORS:
        assert op in text, op


def test_format_choices_come_from_export(capsys):
    for f in export.FORMATS:
        assert build_options({"format": f}).formats == (f,)
    assert build_options({"format": ",".join(export.FORMATS)}).formats == tuple(export.FORMATS)
    with pytest.raises(OptionError) as info:
        build_options({"format": "vrml,obj"})
    assert "'obj'" in str(info.value)
    for f in export.FORMATS:
        assert f in str(info.value)
    text = _help(capsys, "bake")
    for f in export.FORMATS:
        assert f in text, f


def test_palette_choices_come_from_falsecolor():
    assert SPEC["fc_palette"].choices == tuple(falsecolor.PALETTES)
    for p in falsecolor.PALETTES:
        assert build_options({"fc_max": 100, "fc_palette": p}).fc_palette == p
    with pytest.raises(OptionError) as info:
        build_options({"fc_max": 100, "fc_palette": "jet"})
    for p in falsecolor.PALETTES:
        assert p in str(info.value)


@pytest.mark.parametrize("name", [s.name for s in SPECS if s.kind in ("int", "float")
                                  and s.lo is not None])
def test_range_messages_are_plain_numbers(name):
    s = SPEC[name]
    bad = s.lo - 1 if not s.lo_open else s.lo
    values = {name: bad}
    if name.startswith("fc_"):
        values.setdefault("fc_max", 100)
    with pytest.raises(OptionError) as info:
        build_options(values)
    msg = str(info.value)
    assert name in msg
    assert "np." not in msg and "float64" not in msg, msg
    shown = str(int(bad)) if float(bad).is_integer() else repr(float(bad))
    assert f"got {shown}" in msg or f"got {float(bad)!r}" in msg, msg


@pytest.mark.parametrize("values", [{"formats": "gltf", "format": "vrml"},
                                    {"no_collision": True, "collision": True},
                                    {"atlas-size": 512, "atlas_size": 1024}])
def test_one_option_named_twice_is_refused(values):
    with pytest.raises(OptionError, match="name the same option; give it once"):
        build_options(values)


@pytest.mark.parametrize("values", [{"format": "gltf", "gzip": False},
                                    {"format": "gltf", "collision": True},
                                    {"format": "gltf", "no_collision": False},
                                    {"fc_contours": False, "fc_smooth": False},
                                    {"tonemap": "drago", "human_contrast": False}])
def test_a_switch_at_its_default_is_accepted_anywhere(values):
    """A full options object from an API client or a manifest may name every switch:
    one left at its default asks for nothing, so nothing is ignored."""
    assert build_options(values) == build_options({k: v for k, v in values.items()
                                                   if k in ("format", "tonemap")})


@pytest.mark.parametrize("values", [{"format": "gltf", "gzip": True},
                                    {"format": "gltf", "no_collision": True},
                                    {"tonemap": "drago", "key": 0.18}])
def test_a_value_that_would_be_ignored_is_refused_even_at_its_default(values):
    with pytest.raises(OptionError):
        build_options(values)


def test_numpy_booleans_and_paths_are_taken_as_python_code_gives_them():
    """A switch given a NumPy boolean (what a comparison returns) is read as the bool, as
    number options take NumPy integers; a file or folder option takes a pathlib.Path.
    An array of booleans, or a Path where the value is a choice, stays refused."""
    from pathlib import Path

    import numpy as np

    o = build_options({"hdr": np.True_, "check": np.bool_(False), "atlas_size": np.int64(512),
                       "false_color": Path("/tmp/bands.json")}, style="name")
    assert (o.hdr, o.check, o.layout.atlas_size) == (True, False, 512)
    assert o.false_color == "/tmp/bands.json"
    with pytest.raises(OptionError, match=r"^hdr: expected true or false"):
        build_options({"hdr": np.array([True, False])}, style="name")
    with pytest.raises(OptionError, match=r"^tonemap: expected a string"):
        build_options({"tonemap": Path("reinhard")}, style="name")


def test_max_pages_is_a_layout_guard_outside_the_output():
    o = build_options({"max_pages": 0}, style="name")
    assert o.layout.max_pages == 0 and o.output_dict() == BakeOptions().output_dict()
    with pytest.raises(OptionError, match=r"^max_pages must be >= 0"):
        build_options({"max_pages": -1}, style="name")


def test_no_collision_applies_to_vrml_and_x3d_not_gltf_alone():
    assert build_options({"format": "x3d", "collision": False}).collision is False
    assert build_options({"format": "x3dv,gltf", "collision": False}).collision is False
    with pytest.raises(OptionError, match=r"^collision applies to VRML and X3D output; add "
                                          r"vrml or x3d to format$"):
        build_options({"format": "gltf", "collision": False}, style="name")
