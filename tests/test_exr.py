"""``--hdr`` pages (atlas_NNN.exr): the same bytes on every rebake, as the PNG pages (no
time, host or software stamp in the header), and the OpenEXR standard ``chromaticities``
and ``whiteLuminance`` so that other tools read absolute luminance (1 unit = 1 cd/m2)."""

from __future__ import annotations

import json
import struct
import time

import numpy as np
import pytest

from gpubake.colour import CHROMATICITIES, Y_WEIGHTS
from gpubake.exchange.images import EXR_WHITE_LUMINANCE, exr_luminance_header, write_image
from gpubake.synth import MeshSpec, SceneSpec, quad_grid, write_scene

# what an atlas page's header holds: OpenEXR's required attributes, the compression,
# and the two that make its RGB absolute -- nothing that changes between runs or hosts
EXR_ATTRIBUTES = {"channels", "compression", "dataWindow", "displayWindow", "lineOrder",
                  "pixelAspectRatio", "screenWindowCenter", "screenWindowWidth",
                  "chromaticities", "whiteLuminance"}


def exr_header(data: bytes) -> dict[str, tuple[str, bytes]]:
    """The attributes of a single-part scan-line OpenEXR header: name -> (type, value
    bytes), parsed from the file (what any reader sees, not OpenImageIO's view)."""
    assert data[:4] == b"v/1\x01", "not an OpenEXR file"
    i, out = 8, {}
    while data[i] != 0:
        name_end = data.index(b"\0", i)
        type_end = data.index(b"\0", name_end + 1)
        (size,) = struct.unpack("<i", data[type_end + 1:type_end + 5])
        value = data[type_end + 5:type_end + 5 + size]
        out[data[i:name_end].decode()] = (data[name_end + 1:type_end].decode(), value)
        i = type_end + 5 + size
    return out


def oiio_attributes(path) -> dict:
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(str(path))
    assert inp is not None, oiio.geterror()
    try:
        return {p.name: p.value for p in inp.spec().extra_attribs}
    finally:
        inp.close()


def test_chromaticities_give_the_y_weights():
    """The Y weights of each primaries choice are the Y row of the RGB -> XYZ matrix of
    its chromaticities (so the EXR header and the luminance statistics agree)."""
    assert set(CHROMATICITIES) == set(Y_WEIGHTS)
    for name, c in CHROMATICITIES.items():
        xy = np.reshape(c, (4, 2))
        xyz = np.c_[xy[:, 0] / xy[:, 1], np.ones(4), (1 - xy.sum(axis=1)) / xy[:, 1]]
        s = np.linalg.solve(xyz[:3].T, xyz[3])  # primaries' Y that sum to white Y = 1
        assert np.allclose(s, Y_WEIGHTS[name], atol=6e-4), (name, s)
        assert sum(Y_WEIGHTS[name]) == pytest.approx(1.0)  # RGB (1,1,1) is 1 cd/m2
    assert CHROMATICITIES["rec709"][6:] == (0.3127, 0.3290)  # D65
    assert CHROMATICITIES["radiance"][6:] == (1 / 3, 1 / 3)  # equal-energy white


def test_write_image_exr_is_reproducible(tmp_path):
    px = np.random.default_rng(0).random((40, 30, 4), dtype=np.float32)
    header = exr_luminance_header(CHROMATICITIES["rec709"])
    write_image(str(tmp_path / "a.exr"), px, attributes=header)
    time.sleep(1.1)  # the stamp OpenImageIO would write has a resolution of 1 s
    write_image(str(tmp_path / "b.exr"), px, attributes=header)
    a, b = (tmp_path / "a.exr").read_bytes(), (tmp_path / "b.exr").read_bytes()
    assert a == b
    assert set(exr_header(a)) == EXR_ATTRIBUTES
    # without attributes: still no time stamp (textures written by gpubake.synth...)
    write_image(str(tmp_path / "c.exr"), px)
    assert "capDate" not in exr_header((tmp_path / "c.exr").read_bytes())
    with pytest.raises(ValueError):
        exr_luminance_header((0.64, 0.33))


def _scene(path):
    pos, tri = quad_grid(3, 3, (1.0, 1.0))
    e = 10.0 ** np.random.default_rng(1).uniform(0, 3, pos.shape)
    return write_scene(path, SceneSpec(meshes=[MeshSpec(pos, tri, e, name="q")]))


def _bake(scene, out, *args) -> dict:
    from gpubake.cli import main

    assert main(["bake", str(scene), "-o", str(out), "--atlas-size", "128",
                 "--texel-size", "0.05", "--hdr", "-q", *args]) == 0
    return json.loads((out / "report.json").read_text())


@pytest.mark.gl
@pytest.mark.parametrize("primaries", ["rec709", "radiance"])
def test_hdr_pages_rebake_to_the_same_bytes(tmp_path, primaries):
    scene = _scene(tmp_path / "s.glb")
    r1 = _bake(scene, tmp_path / "a", "--primaries", primaries)
    time.sleep(1.1)
    r2 = _bake(scene, tmp_path / "b", "--primaries", primaries)
    pages = r1["atlases"]["hdr_files"]
    assert pages and pages == r2["atlases"]["hdr_files"]
    for name in pages + r1["atlases"]["files"]:
        a, b = (tmp_path / "a" / name).read_bytes(), (tmp_path / "b" / name).read_bytes()
        assert a == b, name
    data = (tmp_path / "a" / pages[0]).read_bytes()
    head = exr_header(data)
    assert set(head) == EXR_ATTRIBUTES
    assert head["chromaticities"][0] == "chromaticities"
    assert head["whiteLuminance"][0] == "float"
    # read back by OpenImageIO: the float32 values of the primaries' table
    attrs = oiio_attributes(tmp_path / "a" / pages[0])
    want = np.float32(CHROMATICITIES[primaries])
    assert np.array_equal(np.float32(attrs["chromaticities"]), want)
    assert np.float32(attrs["whiteLuminance"]) == np.float32(EXR_WHITE_LUMINANCE) == 1.0
    assert "DateTime" not in attrs and "Software" not in attrs
    assert np.frombuffer(head["chromaticities"][1], "<f4").tolist() == want.tolist()


@pytest.mark.gl
def test_illuminance_pages_declare_no_white_luminance(tmp_path):
    """With --fc-quantity illuminance the EXR pages hold lux: chromaticities, but no
    whiteLuminance (which would read them as cd/m2)."""
    r = _bake(_scene(tmp_path / "s.glb"), tmp_path / "e", "--fc-max", "1000",
              "--fc-quantity", "illuminance")
    head = exr_header((tmp_path / "e" / r["atlases"]["hdr_files"][0]).read_bytes())
    assert set(head) == EXR_ATTRIBUTES - {"whiteLuminance"}
