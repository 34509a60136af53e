"""``--up y|z``: a +Z up scene is turned once at load, (x, y, z) -> (x, z, -y), so every
output, the viewpoint and the report's bounds are +Y up. The shared room written +Z up
(../shared/scenes/room_zup.glb) bakes to the same atlas bytes as the room written +Y up."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from gpubake.cli import main
from gpubake.exchange.gltf import load_gltf
from gpubake.exchange.upaxis import UP_AXES, turn_camera, turn_points, turn_scene
from gpubake.options import SPEC, build_options
from gpubake.stages import Camera
from tests.conftest import SHARED_ROOM

SHARED_ZUP = SHARED_ROOM.parent / "room_zup.glb"
needs_shared = pytest.mark.skipif(not (SHARED_ROOM.is_file() and SHARED_ZUP.is_file()),
                                  reason="../shared/scenes/room.glb, room_zup.glb not here")
# small and fast: a few 512^2 pages of the room
FAST = ["--atlas-size", "512", "--texel-size", "0.08", "-q"]


# ---------------------------------------------------------------- the turn
def test_turn_is_exact_and_keeps_handedness():
    rng = np.random.default_rng(3)
    p = rng.normal(size=(50, 3, 3)) * 10.0 ** rng.integers(-20, 20, (50, 3, 3))
    p[0, 0] = (1.0, 0.0, -0.0)
    q = turn_points(p, "z")
    assert np.array_equal(q[..., 0], p[..., 0])
    assert np.array_equal(q[..., 1], p[..., 2])
    assert np.array_equal(q[..., 2], -p[..., 1])
    assert not np.signbit(q[0, 0, 2])  # +0.0 where y = 0, never -0.0
    assert turn_points(p, "y") is p
    # a proper rotation: +Z -> +Y, +Y -> -Z; triangle normals turn with the points
    assert turn_points(np.array([0.0, 0.0, 1.0]), "z").tolist() == [0.0, 1.0, 0.0]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    nq = np.cross(q[:, 1] - q[:, 0], q[:, 2] - q[:, 0])
    assert np.allclose(nq, turn_points(n, "z"), rtol=1e-12, atol=0)
    with pytest.raises(ValueError):
        turn_points(p, "x")


def test_camera_turns_with_the_scene():
    cam = Camera(position=(1.0, 2.0, 3.0), target=(1.0, 5.0, 3.0), up=(0.0, 0.0, 1.0),
                 yfov_rad=0.8, aspect=1.5, name="c")
    t = turn_camera(cam, "z")
    assert (t.position, t.target, t.up) == ((1.0, 3.0, -2.0), (1.0, 3.0, -5.0),
                                            (0.0, 1.0, 0.0))
    assert (t.yfov_rad, t.aspect, t.name) == (0.8, 1.5, "c")
    assert turn_camera(cam, "y") is cam and turn_camera(None, "z") is None


@needs_shared
def test_zup_room_turned_is_the_yup_room_bit_for_bit():
    y = load_gltf(SHARED_ROOM)
    z = turn_scene(load_gltf(SHARED_ZUP), "z")
    assert z.positions.tobytes() == y.positions.tobytes()  # -0.0 included
    for name in ("uv0", "uv1", "e_pos", "e_neg", "material", "mesh"):
        assert getattr(z, name).tobytes() == getattr(y, name).tobytes(), name
    # the viewpoint: the same within the float32 rounding of the +Z up file's extras
    for a, b in ((z.camera.position, y.camera.position), (z.camera.target, y.camera.target),
                 (z.camera.up, y.camera.up)):
        assert np.allclose(a, b, rtol=1e-7, atol=1e-7), (a, b)


# ---------------------------------------------------------------- the option
def test_up_option():
    assert SPEC["up"].choices == UP_AXES and SPEC["up"].default == "y"
    assert not SPEC["up"].runtime  # it changes the output (a batch's input hash)
    assert build_options({}).up == "y"
    o = build_options({"up": "Z"})
    assert o.up == "z" and o.flat() == {"up": "z"} and o.to_dict()["up"] == "z"
    assert o.output_dict()["up"] == "z"
    assert build_options(o.flat()) == o
    from gpubake.errors import OptionError

    with pytest.raises(OptionError, match="choose from y, z"):
        build_options({"up": "x"})


def test_info_up(capsys):
    if not SHARED_ZUP.is_file():
        pytest.skip("../shared/scenes/room_zup.glb not here")
    assert main(["info", str(SHARED_ZUP), "--up", "z", "--json"]) == 0
    z = json.loads(capsys.readouterr().out)["bounds_m"]
    assert main(["info", str(SHARED_ZUP), "--json"]) == 0
    raw = json.loads(capsys.readouterr().out)["bounds_m"]
    assert raw != z and z[0][2] < 0 <= raw[0][1]
    assert main(["info", str(SHARED_ZUP), "--up", "w"]) == 2


# ---------------------------------------------------------------- bakes
_NUM = re.compile(r"-?\d+(?:\.\d*)?(?:[eE][-+]?\d+)?")


def _close_texts(a: str, b: str, rel: float = 1e-7) -> int:
    """Two scene files equal but for their title and numbers within ``rel`` (the
    viewpoint: float32 1.6 in the +Z up file's extras is 1.60000002); returns how many
    numbers differ at all."""
    a = re.sub(r'title "[^"]*"', "title", a)
    b = re.sub(r'title "[^"]*"', "title", b)
    assert _NUM.sub("#", a) == _NUM.sub("#", b)
    x = np.array([float(v) for v in _NUM.findall(a)])
    y = np.array([float(v) for v in _NUM.findall(b)])
    assert x.shape == y.shape
    assert np.allclose(x, y, rtol=rel, atol=rel)
    return int(np.count_nonzero(x != y))


def _bake(scene, out, *args) -> dict:
    assert main(["bake", str(scene), "-o", str(out), *FAST, *args]) == 0
    return json.loads((out / "report.json").read_text())


@pytest.mark.gl
@needs_shared
def test_zup_room_bakes_to_the_same_atlases(tmp_path):
    args = ["--hdr", "--format", "vrml,x3d"]
    ry = _bake(SHARED_ROOM, tmp_path / "y", *args)
    rz = _bake(SHARED_ZUP, tmp_path / "z", "--up", "z", *args)
    assert rz["options"]["up"] == "z" and ry["options"]["up"] == "y"
    pages = ry["atlases"]["files"] + ry["atlases"]["hdr_files"]
    assert pages == rz["atlases"]["files"] + rz["atlases"]["hdr_files"]
    assert any(p.endswith(".exr") for p in pages) and any(p.endswith(".png") for p in pages)
    for p in pages:
        assert (tmp_path / "y" / p).read_bytes() == (tmp_path / "z" / p).read_bytes(), p
    assert rz["input"]["bounds_m"] == ry["input"]["bounds_m"]
    assert ry["layout"] == rz["layout"]
    # the scene files: the same coordinates; only the viewpoint's digits differ
    differ = _close_texts((tmp_path / "y" / "room.wrl").read_text(),
                          (tmp_path / "z" / "room_zup.wrl").read_text())
    assert differ <= 8  # position and orientation of the Viewpoint
    _close_texts((tmp_path / "y" / "room.x3dv").read_text(),
                 (tmp_path / "z" / "room_zup.x3dv").read_text())


@pytest.mark.gl
@needs_shared
def test_up_z_is_not_ignored(tmp_path):
    ry = _bake(SHARED_ROOM, tmp_path / "y")
    rz = _bake(SHARED_ROOM, tmp_path / "z", "--up", "z")
    (lo_y, hi_y), (lo_z, hi_z) = ry["input"]["bounds_m"], rz["input"]["bounds_m"]
    assert (lo_z[0], hi_z[0]) == (lo_y[0], hi_y[0])
    assert (lo_z[1], hi_z[1]) == (lo_y[2], hi_y[2])  # y' = z
    assert (lo_z[2], hi_z[2]) == (0.0 - hi_y[1], 0.0 - lo_y[1])  # z' = -y
    assert rz["options"]["up"] == "z"
    wy = (tmp_path / "y" / "room.wrl").read_text()
    wz = (tmp_path / "z" / "room.wrl").read_text()
    assert wy != wz
    assert "position 5.5 1.6 -0.5" in wy  # the file's extras.camera, +Y up
    assert "position 5.5 -0.5 -1.6" in wz  # turned as if it were +Z up
