"""The hall building of gpubake.scenegen (issue 16), tiny: 1 hall, no subdivision."""

from __future__ import annotations

import numpy as np
import pytest

from gpubake import scenegen
from gpubake.exchange.gltf import load_gltf


@pytest.fixture(scope="module")
def hall(tmp_path_factory):
    path = tmp_path_factory.mktemp("hall") / "hall.glb"
    info = scenegen.generate_halls(path, **scenegen.HALL_PRESETS["tiny"])
    return info, load_gltf(str(path))


def test_counts(hall):
    info, scene = hall
    assert info.triangles == scene.triangle_count == 9_696
    assert info.floor_texels_per_m == pytest.approx(560.0)


def test_y_up_box(hall):
    _, scene = hall
    p = scene.positions.reshape(-1, 3)
    assert p.min(axis=0) == pytest.approx([0.0, 0.0, 0.0], abs=1e-6)
    assert p.max(axis=0) == pytest.approx([10.0, 4.0, 7.0], abs=1e-6)
    names = {m.name: i for i, m in enumerate(scene.materials)}
    floor = scene.positions[scene.material == names["floor_tiles"]]
    ceiling = scene.positions[scene.material == names["ceiling"]]
    assert np.allclose(floor[..., 1], 0.0) and np.allclose(ceiling[..., 1], 4.0)
    # the floor faces up (+Y): counter-clockwise seen from above
    a, b, c = floor[:, 0], floor[:, 1], floor[:, 2]
    assert (np.cross(b - a, c - a)[:, 1] > 0).all()


def test_materials(hall):
    _, scene = hall
    mats = {m.name: m for m in scene.materials}
    for n in ("floor_tiles", "table_wood", "painting"):
        assert mats[n].textured
    shade = mats["lamp_shade"]
    assert shade.transmissive and shade.ktd > 0 and shade.double_sided
    assert mats["light_panel"].emissive
    feats = set().union(*(m.features() for m in scene.materials))
    assert {"TEXTURED", "TRANSMISSIVE", "EMISSIVE"} <= feats


def test_floor_tiles_repeat(hall):
    _, scene = hall
    mi = [m.name for m in scene.materials].index("floor_tiles")
    uv = scene.uv0[scene.material == mi]
    assert uv.max() == pytest.approx(10.0 / 0.5) and uv.min() == pytest.approx(0.0)
    tex = scene.textures[scene.materials[mi].texture]
    assert tex.size == (280, 280) and tex.wrap_s == tex.wrap_t == 10497  # REPEAT
    assert all(m.has_uv1 for m in scene.meshes)


def test_illuminance(hall):
    _, scene = hall
    for e in (scene.e_pos, scene.e_neg):
        assert np.isfinite(e).all() and (e >= 0).all()
    assert scene.e_pos.min() > 0  # the ambient term everywhere
    shade = [m.name for m in scene.materials].index("lamp_shade")
    assert (scene.e_neg[scene.material == shade] > 0).all()  # both sides lit


def test_no_uv1(tmp_path):
    info = scenegen.generate_halls(tmp_path / "h.glb", 1, 1, uv1=False)
    assert not any(m.has_uv1 for m in load_gltf(info.path).meshes)
