"""The Python API (README, "Python API"): ``gpubake.bake(scene, outdir, **options)`` and
scenes from arrays (``gpubake.Scene.from_arrays`` / ``from_meshes``).

A scene from arrays is the scene the loader makes of the same data written to a .glb
(by ``gpubake.synth``): same arrays, same materials and textures, and baked, the same
atlas and output bytes. Bad arrays fail as strictly as the loader (mesh, attribute,
first bad element); options by keyword go through the one options layer.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import gpubake
from gpubake.exchange.gltf import load_gltf
from gpubake.synth import MaterialSpec, MeshSpec, SceneSpec, TextureSpec, quad_grid, write_scene

ROOT = Path(__file__).resolve().parent.parent
FAST = dict(atlas_size=256, texel_size=0.05, quiet=True)


# ---------------------------------------------------------------- a small scene, two ways
def _data():
    """Two meshes, two materials (one textured, one two-sided, transmissive and
    self-luminous); float32-exact values, so that the .glb holds them exactly."""
    rng = np.random.default_rng(7)
    pa, ta = quad_grid(3, 2, size=(1.5, 1.0))  # z = 0, facing +z
    ea = rng.uniform(10, 500, (len(pa), 3)).astype(np.float32).astype(np.float64)
    uva = pa[:, :2] * 2.0  # the texture tiles twice per metre
    pb, tb = quad_grid(2, 2, size=(1.0, 1.0), origin=(0.0, 0.0, 0.5))
    pb = pb[:, [2, 0, 1]]  # a wall at x = 0.5 facing +x
    tb = tb.copy()
    tb[0] = tb[0, [0, 2, 1]]  # one triangle wound the other way: the normals decide
    nb = np.tile([1.0, 0.0, 0.0], (len(pb), 1))
    eb = rng.uniform(0, 200, (len(pb), 3)).astype(np.float32).astype(np.float64)
    enb = rng.uniform(0, 50, (len(pb), 3)).astype(np.float32).astype(np.float64)
    tex = rng.integers(0, 256, (8, 8, 3), dtype=np.uint8)
    return dict(pa=pa, ta=ta, ea=ea, uva=uva, pb=pb, tb=tb, nb=nb, eb=eb, enb=enb, tex=tex)


def _scene(d) -> gpubake.Scene:
    floor = gpubake.Material(name="floor", color=(1.0, 0.75, 0.5), kd=0.75, texture=d["tex"])
    shade = gpubake.Material(name="shade", color=(0.875, 0.75, 0.625), kd=0.5, ktd=0.25,
                             self_luminance=(2.0, 2.0, 1.5))  # double-sided: it has E-
    return gpubake.Scene.from_meshes([
        gpubake.Mesh(positions=d["pa"], indices=d["ta"], illuminance_pos=d["ea"], uv0=d["uva"],
                     material=floor, name="floor"),
        gpubake.Mesh(positions=d["pb"], indices=d["tb"], illuminance_pos=d["eb"],
                     illuminance_neg=d["enb"], normals=d["nb"], material=shade, name="shade"),
    ])


def _glb(d, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    spec = SceneSpec(
        meshes=[MeshSpec(d["pa"], d["ta"], d["ea"], uv0=d["uva"], material=0, name="floor"),
                MeshSpec(d["pb"], d["tb"], d["eb"], e_neg=d["enb"], normals=d["nb"], material=1,
                         name="shade")],
        materials=[MaterialSpec("floor", (1.0, 0.75, 0.5), kd=0.75, texture=0,
                                double_sided=False),
                   MaterialSpec("shade", (0.875, 0.75, 0.625), kd=0.5, ktd=0.25,
                                self_luminance=(2.0, 2.0, 1.5), double_sided=True)],
        textures=[TextureSpec(d["tex"])])
    return write_scene(path, spec)


def test_scene_from_arrays_is_the_loaded_scene(tmp_path):
    d = _data()
    a = _scene(d)
    b = load_gltf(_glb(d, tmp_path / "scene.glb"))
    assert isinstance(a, gpubake.Scene) and a.in_memory and not b.in_memory
    for f in ("positions", "uv0", "uv1", "e_pos", "e_neg", "material", "mesh"):
        x, y = getattr(a, f), getattr(b, f)
        assert x.dtype == y.dtype and np.array_equal(x, y), f
    assert a.materials == b.materials and a.meshes == b.meshes
    assert [t.size for t in a.textures] == [t.size for t in b.textures] == [(8, 8)]
    assert np.array_equal(a.textures[0].pixels, b.textures[0].pixels)  # sRGB decoded alike
    assert (a.degenerate_3d, a.degenerate_uv0) == (b.degenerate_3d, b.degenerate_uv0)
    assert a.source_files == ()
    # the one-mesh form
    one = gpubake.Scene.from_arrays(positions=d["pa"], indices=d["ta"], illuminance_pos=d["ea"])
    assert one.triangle_count == len(d["ta"]) and one.materials[0].name == "default"
    assert gpubake.Scene.from_file(tmp_path / "scene.glb").triangle_count == b.triangle_count


def _shape(o):
    """A report's shape: its keys, nested (lists by their first element)."""
    if isinstance(o, dict):
        return {k: _shape(v) for k, v in o.items()}
    if isinstance(o, list):
        return [_shape(o[0])] if o and isinstance(o[0], (dict, list)) else []
    return None


def test_report_of_arrays_has_the_shape_of_a_file_bake(tmp_path):
    """The float64 reference backend (no GL): same report keys; the input says arrays."""
    d = _data()
    glb = _glb(d, tmp_path / "in" / "scene.glb")
    ra = gpubake.bake(_scene(d), tmp_path / "a", backend="reference", **FAST)
    rb = gpubake.bake(glb, tmp_path / "b", backend="reference", **FAST)
    assert _shape(ra) == _shape(rb)
    assert (ra["input"]["source"], ra["input"]["file"]) == ("arrays", None)
    assert (rb["input"]["source"], rb["input"]["file"]) == ("file", str(glb))
    assert json.loads((tmp_path / "a" / "report.json").read_text())["input"]["source"] == "arrays"
    assert ra["outputs"] == ["scene.wrl"] == rb["outputs"]
    for f in ra["atlases"]["files"]:
        assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes(), f


@pytest.mark.gl
def test_arrays_bake_the_same_bytes_as_the_glb(tmp_path, gl_ctx):
    d = _data()
    glb = _glb(d, tmp_path / "in" / "scene.glb")
    opts = dict(FAST, format=("vrml", "gltf", "x3d"), hdr=True)
    ra = gpubake.bake(_scene(d), tmp_path / "a", **opts)
    rb = gpubake.bake(glb, tmp_path / "b", **opts)
    assert ra["atlases"]["files"] and ra["atlases"]["files"] == rb["atlases"]["files"]
    assert ra["layout"]["back_faces"] > 0  # the shade's negative side is baked
    names = ra["atlases"]["files"] + ra["outputs"]
    assert names == rb["atlases"]["files"] + rb["outputs"]
    for f in names:
        assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes(), f
    # the float pages: the same pixels (an EXR header may hold the time it was written)
    import OpenImageIO as oiio

    assert ra["atlases"]["hdr_files"] == rb["atlases"]["hdr_files"] != []
    for f in ra["atlases"]["hdr_files"]:
        pa, pb = (oiio.ImageBuf(str(tmp_path / o / f)).get_pixels(oiio.FLOAT) for o in "ab")
        assert pa.shape == pb.shape and np.array_equal(pa, pb), f


# ---------------------------------------------------------------- bad arrays
def _base():
    pos, tri = quad_grid(2, 1)
    return dict(positions=pos, indices=tri, illuminance_pos=np.full((len(pos), 3), 100.0))


def _fails(exc, match, **changes):
    kw = {**_base(), **changes}
    with pytest.raises(exc, match=match):
        gpubake.Scene.from_arrays(**kw, name="wall")


def test_bad_arrays_name_mesh_attribute_and_element():
    b = _base()
    nv = len(b["positions"])
    p = b["positions"].copy()
    p[4, 2] = np.nan
    _fails(gpubake.SceneDataError, r"^<arrays>: mesh 'wall' \(index 0\): attribute positions: "
           r"NaN/Inf at element 4 \(component 2, value nan\)$", positions=p)
    e = b["illuminance_pos"].copy()
    e[3, 1] = -2
    _fails(gpubake.SceneDataError, r"mesh 'wall' \(index 0\): attribute illuminance_pos: "
           r"negative illuminance at element 3 \(component 1, value -2\)", illuminance_pos=e)
    _fails(gpubake.SceneDataError, r"attribute illuminance_neg: illuminance above 1e\+18 lux",
           illuminance_neg=np.full((nv, 3), 1e20))
    t = b["indices"].copy()
    t[1, 2] = nv
    _fails(gpubake.SceneDataError, rf"indices: index out of range at element 5 \(value {nv}, "
           rf"{nv} vertices\)", indices=t)
    t[1, 2] = -1
    _fails(gpubake.SceneDataError, r"index out of range at element 5 \(value -1", indices=t)
    _fails(gpubake.SceneDataError, r"attribute count mismatch: illuminance_pos has 5 elements, "
           rf"positions has {nv}", illuminance_pos=b["illuminance_pos"][:5])
    _fails(gpubake.SceneDataError, r"attribute normals has 2 components, expected 3",
           normals=np.zeros((nv, 2)))
    _fails(gpubake.SceneDataError, r"attribute uv0 must be a \(V, 2\) array, got shape \(12,\)",
           uv0=np.zeros(2 * nv))
    _fails(gpubake.SceneDataError, r"indices must be integers, got an array of float64",
           indices=b["indices"].astype(float))
    _fails(gpubake.SceneDataError, r"indices count 5 is not a multiple of 3",
           indices=b["indices"].reshape(-1)[:5])
    _fails(gpubake.SceneDataError, r"attribute positions: expected numbers",
           positions=np.array([["a", "b", "c"]] * nv))
    _fails(gpubake.SceneDataError, r"missing attribute illuminance_pos", illuminance_pos=None)


def test_bad_materials_and_textures(tmp_path):
    uv = np.zeros((len(_base()["positions"]), 2))

    def mat(**kw):
        return gpubake.Material(name="m", **kw)

    _fails(gpubake.SceneDataError, r"^<arrays>: material 0 \('m'\): kd is negative \(-0.5\)$",
           material=mat(kd=-0.5))
    _fails(gpubake.SceneDataError, r"self_luminance must be a finite number, got nan",
           material=mat(self_luminance=(1, float("nan"), 0)))
    _fails(gpubake.SceneDataError, r"color must be \[r, g, b\]", material=mat(color=(1, 1)))
    _fails(gpubake.SceneDataError, r"wrap 'tile' is not one of repeat, clamp, mirror",
           material=mat(wrap="tile"))
    _fails(gpubake.SceneDataError, r"mesh 'wall' \(index 0\): material 0 \('m'\) is textured "
           "but the mesh has no uv0", material=mat(texture=np.zeros((2, 2, 3), np.uint8)))
    _fails(gpubake.SceneDataError, r"texture must be an \(H, W, 3\) array of pixels, got shape "
           r"\(2, 2, 2\)", uv0=uv, material=mat(texture=np.zeros((2, 2, 2))))
    bad = np.ones((2, 3, 3), np.float32)
    bad[1, 2, 0] = -1
    _fails(gpubake.SceneDataError, r"texture has a NaN/Inf or negative value at row 1, column 2",
           uv0=uv, material=mat(texture=bad))
    _fails(gpubake.SceneDataError, r"pixels must be uint8 or uint16 \(sRGB\) or float", uv0=uv,
           material=mat(texture=np.zeros((2, 2, 3), np.int64)))
    _fails(gpubake.SceneReferenceError, r"texture .*missing.png: No such file", uv0=uv,
           material=mat(texture=tmp_path / "missing.png"))
    (tmp_path / "notimage.png").write_bytes(b"hello")
    _fails(gpubake.SceneFileError, r"notimage.png: cannot decode image", uv0=uv,
           material=mat(texture=tmp_path / "notimage.png"))
    with pytest.raises(TypeError, match="not a gpubake.Mesh"):
        gpubake.Scene.from_meshes([_base()])
    with pytest.raises(gpubake.SceneDataError, match="no meshes"):
        gpubake.Scene.from_meshes([])


def test_texture_files_and_arrays_decode_alike(tmp_path):
    """A texture path is decoded as the loader decodes an image; an 8-bit array as
    the same PNG would be; the file is an input the output folder may not hold."""
    from gpubake.exchange.images import write_image

    px = np.random.default_rng(3).integers(0, 256, (5, 7, 3), dtype=np.uint8)
    write_image(str(tmp_path / "t.png"), px)
    b = _base()
    uv = np.zeros((len(b["positions"]), 2))
    s1 = gpubake.Scene.from_arrays(**b, uv0=uv, material=gpubake.Material(texture=px))
    m2 = gpubake.Material(texture=tmp_path / "t.png", wrap=("clamp", "mirror"))
    s2 = gpubake.Scene.from_arrays(**b, uv0=uv, material=m2)
    assert np.array_equal(s1.textures[0].pixels, s2.textures[0].pixels)
    assert (s2.textures[0].wrap_s, s2.textures[0].wrap_t) == (33071, 33648)
    assert s2.source_files == (str(tmp_path / "t.png"),)
    with pytest.raises(gpubake.OptionError, match="an input of this bake"):
        gpubake.bake(s2, tmp_path, quiet=True)


# ---------------------------------------------------------------- options by keyword
def test_options_by_keyword_are_checked_before_any_work(tmp_path):
    scene = gpubake.Scene.from_arrays(**_base())
    out = tmp_path / "out"
    with pytest.raises(gpubake.OptionError, match=r"^unknown option 'atlas_sise'; known: "):
        gpubake.bake(scene, out, atlas_sise=512)
    with pytest.raises(gpubake.OptionError, match=r"^atlas_size must be >= 16 and <= 16384, "
                                                  "got 3$"):
        gpubake.bake(scene, out, atlas_size=3)
    with pytest.raises(gpubake.OptionError, match=r"^key: not a parameter of tonemap drago"):
        gpubake.bake(scene, out, tonemap="drago", key=0.3)
    with pytest.raises(gpubake.OptionError, match=r"^format: unknown format 'obj'"):
        gpubake.bake(scene, out, format="vrml,obj")
    with pytest.raises(gpubake.OptionError, match=r"^gzip applies to VRML output"):
        gpubake.bake(scene, out, format=["gltf"], gzip=True)
    with pytest.raises(TypeError, match="scene must be a path or a gpubake.Scene"):
        gpubake.bake(np.zeros(3), out)
    assert not out.exists()


# ---------------------------------------------------------------- the package surface
def test_import_gpubake_is_light_and_gl_free():
    """``import gpubake`` loads nothing heavy; every API name resolves where moderngl
    cannot even be imported (the GL backend opens a context only when a bake runs)."""
    code = ("import sys, gpubake; "
            "heavy = sorted(m for m in ('numpy', 'moderngl', 'OpenImageIO', 'trimesh', "
            "'xatlas', 'scipy', 'gpubake.pipeline', 'gpubake.exchange') if m in sys.modules); "
            "assert not heavy, heavy")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    code = ("import sys; sys.modules['moderngl'] = None; import gpubake; "
            "names = {n: getattr(gpubake, n) for n in gpubake.__all__}; "
            "assert not [m for m in sys.modules if m.startswith('gpubake.gl')]; "
            "print(len(names))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert int(r.stdout) == len(gpubake.__all__)


def test_all_and_typed_marker():
    assert {"bake", "Scene", "Mesh", "Material", "Camera", "BakeOptions", "build_options",
            "GpubakeError", "OptionError", "SceneDataError", "__version__"} <= set(gpubake.__all__)
    assert set(gpubake.__all__) <= set(dir(gpubake))
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        gpubake.nope  # noqa: B018
    assert (ROOT / "gpubake" / "py.typed").is_file()
    data = (ROOT / "pyproject.toml").read_text().split("[tool.setuptools.package-data]")[1]
    assert re.search(r'^"gpubake" = \["py.typed", "\*.pyi"\]', data.split("\n[")[0], re.M)
    # the stub that gives type checkers the lazy names' types names every one of them
    stub = (ROOT / "gpubake" / "__init__.pyi").read_text()
    assert set(re.findall(r" as (\w+)$", stub, re.M)) == set(gpubake.__all__)
    r = subprocess.run([sys.executable, "-m", "gpubake", "--version"], capture_output=True,
                       text=True, timeout=60, cwd=ROOT)
    assert r.returncode == 0 and r.stdout.strip() == f"gpubake {gpubake.__version__}"


# ---------------------------------------------------------------- README's example
def readme_example() -> str:
    text = (ROOT / "README.md").read_text()
    section = text.split("\n## Python API\n", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", section, flags=re.S)
    assert blocks, "README's Python API section has no ```python block"
    return blocks[0]


@pytest.mark.gl
def test_readme_example_runs(tmp_path, gl_ctx):
    code = readme_example()
    assert 10 <= len(code.strip().splitlines()) <= 25
    # run as a script file without a __main__ guard, as a user would copy it (its one
    # planar mesh needs no xatlas helper; a script whose meshes do is run by
    # tests/test_layout.py's test_spawned_helpers_do_not_run_the_callers_script_again)
    (tmp_path / "example.py").write_text(code)
    r = subprocess.run([sys.executable, "example.py"], capture_output=True, text=True,
                       timeout=300, cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "Traceback" not in r.stderr, r.stderr
    rep = json.loads((tmp_path / "out" / "report.json").read_text())
    assert rep["input"]["source"] == "arrays" and rep["atlases"]["count"] >= 1
    assert rep["layout"]["warnings"] == []
    for f in rep["outputs"] + rep["atlases"]["files"]:
        assert (tmp_path / "out" / f).is_file(), f


# ---------------------------------------------------------------- inputs and the output folder
def test_inputs_stay_protected_after_a_chdir(tmp_path, monkeypatch, room_path):
    """A scene loaded, or a texture named, by a relative path keeps its file protected
    when the caller changes directory before baking (the paths are made absolute when
    the scene is built): even with overwrite the folder holding them is refused."""
    from gpubake.exchange.images import write_image

    data, work = tmp_path / "data", tmp_path / "work"
    data.mkdir()
    work.mkdir()
    (data / "room.glb").write_bytes(room_path.read_bytes())
    write_image(str(data / "t.png"), np.full((2, 2, 3), 200, np.uint8))
    monkeypatch.chdir(data)
    room = gpubake.Scene.from_file("room.glb")
    b = _base()
    tex = gpubake.Scene.from_arrays(**b, uv0=np.zeros((len(b["positions"]), 2)),
                                    material=gpubake.Material(texture="t.png"))
    assert room.source_files == (str(data / "room.glb"),)
    assert tex.source_files == (str(data / "t.png"),)
    monkeypatch.chdir(work)
    for scene, name in ((room, "room.glb"), (tex, "t.png")):
        with pytest.raises(gpubake.OptionError, match=rf"^outdir {re.escape(str(data))}: the "
                           rf"output folder would contain .*{name}, an input of this bake; .*"
                           r"\(overwrite=True does not change this\)$"):
            gpubake.bake(scene, data, overwrite=True, quiet=True)
    assert sorted(os.listdir(data)) == ["room.glb", "t.png"]


def test_overwrite_is_a_checked_switch(tmp_path):
    """overwrite is read as the options' switches are ("no" is false, not a truthy
    string), and the refusal names the API's own words."""
    out = tmp_path / "mine"
    out.mkdir()
    (out / "thesis.tex").write_text("years of work")
    scene = gpubake.Scene.from_arrays(**_base())
    with pytest.raises(gpubake.OptionError, match=r"^overwrite: expected true or false, "
                                                  r"got 'maybe'$"):
        gpubake.bake(scene, out, overwrite="maybe", quiet=True)
    with pytest.raises(gpubake.OptionError, match=r"^outdir .*mine: the folder holds files "
                       r"gpubake did not write \(first: thesis.tex\).* pass overwrite=True to "
                       r"replace it$"):
        gpubake.bake(scene, out, overwrite="no", quiet=True)
    with pytest.raises(TypeError, match="outdir must be a path, not int"):
        gpubake.bake(scene, 5, quiet=True)
    assert (out / "thesis.tex").read_text() == "years of work"


def test_every_bake_stages_in_a_folder_of_its_own(tmp_path):
    """Two bakes of one process into one output (two threads) each write into their own
    staging folder (it was named by the process id alone: the second bake emptied the
    first one's); each output that lands is complete, as its report lists it."""
    import threading

    from gpubake.outdir import stage_dir

    a, b = stage_dir(tmp_path / "o"), stage_dir(tmp_path / "o")
    assert a != b and a.is_dir() and b.is_dir()
    assert a.name.startswith(f".o.partial-{os.getpid()}-")
    scene = gpubake.Scene.from_arrays(**_base())
    out = tmp_path / "same"
    got = {}

    def run(i, fmt):
        try:
            got[i] = gpubake.bake(scene, out, format=fmt, backend="reference", quiet=True,
                                  overwrite=True)
        except Exception as exc:  # noqa: BLE001 - recorded, asserted below
            got[i] = exc

    threads = [threading.Thread(target=run, args=(i, f)) for i, f in
               enumerate(["vrml", "gltf,x3d", "vrml,gltf"])]
    for t in threads:
        t.start()
    for t in threads:
        t.join(300)
    assert all(isinstance(r, dict) for r in got.values()), got
    rep = json.loads((out / "report.json").read_text())
    listed = {*rep["outputs"], *rep["atlases"]["files"], "report.json"}
    assert set(os.listdir(out)) == listed
    assert not [n for n in os.listdir(tmp_path) if n.startswith((".same.partial-",
                                                                 ".same.old-"))]


def test_texture_files_are_read_without_their_alpha(tmp_path):
    """An RGBA PNG's colour is what the file stores, whatever its alpha (OpenImageIO
    multiplied it by alpha on read: a half-transparent texel came out half as bright, a
    transparent one black), as the same pixels given as an array."""
    from gpubake.exchange.images import write_image

    px = np.zeros((1, 3, 4), np.uint8)
    px[..., :3] = 200
    px[0, :, 3] = (255, 128, 0)
    write_image(str(tmp_path / "rgba.png"), px)
    b = _base()
    uv = np.zeros((len(b["positions"]), 2))
    from_file = gpubake.Scene.from_arrays(**b, uv0=uv, material=gpubake.Material(
        texture=tmp_path / "rgba.png")).textures[0].pixels
    from_array = gpubake.Scene.from_arrays(**b, uv0=uv, material=gpubake.Material(
        texture=px)).textures[0].pixels
    assert np.array_equal(from_file, from_array)
    assert np.all(from_file == from_file[0, 0, 0]) and from_file[0, 0, 0] > 0.5


# ---------------------------------------------------------------- cameras and materials
def test_a_bad_camera_is_a_scene_error_before_any_work(tmp_path):
    """A viewpoint the outputs cannot hold (NaN, no view direction, up along it, a field
    of view in degrees or 0, a zero aspect) is refused when the scene is built, naming
    the camera, in arrays as in a file's extras.camera; a good one is kept."""
    from gpubake.synth import build_gltf, glb_bytes

    good = dict(position=(0, 1, 3), target=(0, 1, 0), up=(0, 1, 0), yfov_rad=0.8)
    bad = [(dict(position=(np.nan, 1, 3)), r"position must be three finite numbers"),
           (dict(target=(0, 1, 3)), r"the target is the position"),
           (dict(up=(0, 0, 2)), r"the up vector is zero or along the view direction"),
           (dict(up=(0, 0, 0)), r"the up vector is zero"),
           (dict(yfov_rad=60), r"yfov_rad must be in \(0, pi\) radians, got 60$"),
           (dict(yfov_rad=0.0), r"yfov_rad must be in \(0, pi\) radians"),
           (dict(aspect=0.0), r"aspect must be finite and > 0"),
           (dict(position="abc"), r"position must be three finite numbers")]
    b = _base()
    assert gpubake.Scene.from_arrays(**b, camera=gpubake.Camera(**good)).camera.yfov_rad == 0.8
    for change, match in bad:
        with pytest.raises(gpubake.SceneDataError, match=r"^<arrays>: camera 'camera': " + match):
            gpubake.Scene.from_arrays(**b, camera=gpubake.Camera(**{**good, **change}))
    pos, tri = quad_grid(2, 2)
    doc, blob = build_gltf(SceneSpec(meshes=[MeshSpec(pos, tri, np.full((len(pos), 3), 9.0))]))
    for extra, match in (({"position": [0, 1, 3], "target": [0, 1, 3]}, "the target is the "
                          "position"),
                         ({"position": [0, 1, 3], "target": "x"}, "extras.camera: position, "
                          "target and up must be three numbers"),
                         ({"position": [0, 1, 3], "target": [0, 0, 0],
                           "horizontal_fov_deg": 0}, "horizontal_fov_deg in \\(0, 180\\)")):
        f = tmp_path / "cam.glb"
        f.write_bytes(glb_bytes({**doc, "extras": {"camera": extra}}, blob))
        with pytest.raises(gpubake.SceneDataError, match=match):
            gpubake.Scene.from_file(f)


def test_material_switches_and_wraps_are_checked():
    """double_sided takes True, False or None (not the truthy "no"); wrap=None and a
    texture given as bytes are scene errors naming the material, not Python's."""
    b = _base()
    with pytest.raises(gpubake.SceneDataError, match=r"material 0 \('m'\): double_sided must "
                                                     r"be True, False or None .*got 'no'$"):
        gpubake.Scene.from_arrays(**b, material=gpubake.Material("m", double_sided="no"))
    s = gpubake.Scene.from_arrays(**b, material=gpubake.Material("m", double_sided=np.True_))
    assert s.materials[0].double_sided is True
    uv = np.zeros((len(b["positions"]), 2))
    with pytest.raises(gpubake.SceneDataError, match=r"material 0 \('m'\): wrap must be one "
                                                     r"mode or \(s, t\), got None$"):
        gpubake.Scene.from_arrays(**b, uv0=uv, material=gpubake.Material(
            "m", texture=np.zeros((2, 2, 3), np.uint8), wrap=None))
    with pytest.raises(gpubake.SceneDataError, match=r"material 0 \('m'\): texture must be "
                                                     r"an image path .*got bytes$"):
        gpubake.Scene.from_arrays(**b, uv0=uv, material=gpubake.Material("m", texture=b"t.png"))


def test_names_near_the_file_system_limit_stage_and_sweep(tmp_path):
    """An output folder or file whose name is near 255 bytes: its staging folder and
    temporary files have bounded names (they were the name plus ~25 bytes: "File name too
    long"), and a dead bake's leftovers under such a name are still swept."""
    from gpubake.outdir import stage_dir, sweep, write_bytes_atomic

    out = tmp_path / ("y" * 250)
    stage = stage_dir(out)
    assert stage.is_dir() and len(stage.name) < 120
    write_bytes_atomic(stage / ("z" * 250 + ".x3d"), b"x")
    assert (stage / ("z" * 250 + ".x3d")).read_bytes() == b"x"
    dead = stage.with_name(stage.name.replace(f"-{os.getpid()}-", "-999999999-"))
    stage.rename(dead)
    assert sweep(out) == [dead] and not dead.exists()


def test_two_commits_of_one_missing_output_do_not_collide(tmp_path, monkeypatch):
    """Two bakes of one process finishing together into an output that does not exist
    yet: both may find it missing before either renames (the second rename failed,
    "Directory not empty"); commits are taken one at a time."""
    import threading
    import time
    from pathlib import Path

    from gpubake.outdir import commit_dir, stage_dir

    out = tmp_path / "new"
    stages = [stage_dir(out), stage_dir(out)]
    for i, st in enumerate(stages):
        (st / "report.json").write_text(str(i))
    real = Path.exists

    def slow_exists(self, *a, **k):
        got = real(self, *a, **k)
        if self == out:
            time.sleep(0.2)  # the window between the test and the rename, widened
        return got

    monkeypatch.setattr(Path, "exists", slow_exists)
    errors = []

    def commit(st):
        try:
            commit_dir(st, out)
        except Exception as exc:  # noqa: BLE001 - asserted below
            errors.append(exc)

    threads = [threading.Thread(target=commit, args=(st,)) for st in stages]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    assert errors == [] and (out / "report.json").read_text() in ("0", "1")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["new"]


def test_a_camera_edited_into_a_built_scene_is_checked_before_any_work(tmp_path):
    import dataclasses

    scene = gpubake.Scene.from_arrays(**_base())
    bad = dataclasses.replace(scene, camera=gpubake.Camera(
        position=(0, 1, 0), target=(0, 0, 0), up=(0, 1, 0), yfov_rad=0.8))
    with pytest.raises(gpubake.SceneDataError, match="the up vector is zero or along"):
        gpubake.bake(bad, tmp_path / "o", quiet=True, backend="reference")
    assert not (tmp_path / "o").exists()
