"""Scene loading: transforms flattened to world space, the positive side, textures
decoded to linear, TEXCOORD_1 and material extras read from the glTF JSON."""

from __future__ import annotations

import numpy as np
import pytest

from gpubake.exchange.gltf import load_gltf
from gpubake.post import srgb_decode
from gpubake.stages import CLAMP_TO_EDGE, MIRRORED_REPEAT
from gpubake.synth import MaterialSpec, MeshSpec, SceneSpec, TextureSpec, write_scene

TRI = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
E = np.array([[10, 0, 0], [0, 20, 0], [0, 0, 30]], float)


def _cross(p):
    return np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])


def test_room_counts(room_path):
    s = load_gltf(room_path)
    assert (s.triangle_count, len(s.meshes), len(s.materials)) == (9324, 21, 7)
    names = {m.name: m for m in s.materials}
    assert names["shade"].ktd == pytest.approx(0.35) and names["shade"].transmissive
    assert names["panel"].emissive and names["panel"].self_luminance == (700.0, 740.0, 840.0)
    assert names["floor"].textured and not names["wall"].textured
    # +Y up, in the middle of the x = 6 wall at eye height, looking along the room
    assert s.camera is not None and s.camera.position == pytest.approx((5.75, 1.6, -2.0))
    assert s.camera.up == (0.0, 1.0, 0.0)


def test_transform_mirroring_and_normals(tmp_path):
    m = np.diag([-2.0, 1.0, 1.0, 1.0])  # mirror x, scale 2
    m[:3, 3] = [5, 6, 7]
    spec = SceneSpec(meshes=[
        MeshSpec(TRI, np.array([[0, 1, 2]]), E, name="mirrored", matrix=m),
        # normals pointing to -z: the positive side is the back of the CCW winding
        MeshSpec(TRI, np.array([[0, 1, 2]]), E, name="flipped",
                 normals=np.tile([0, 0, -1.0], (3, 1))),
        MeshSpec(TRI, np.array([[0, 1, 2]]), E, name="plain", normals=np.tile([0, 0, 1.0],
                                                                             (3, 1))),
    ])
    s = load_gltf(write_scene(tmp_path / "t.glb", spec))
    mir, flp, pln = (s.positions[i] for i in range(3))
    # world positions: x -> -2x + 5
    assert set(map(tuple, np.round(mir, 6))) == {(5, 6, 7), (3, 6, 7), (5, 7, 7)}
    # the mirrored triangle keeps facing +z after its winding is reversed
    assert _cross(mir[None])[0, 2] > 0
    assert _cross(flp[None])[0, 2] < 0 and _cross(pln[None])[0, 2] > 0
    # attributes follow their corners: input vertex k carries E only in channel k
    world = {0: (5, 6, 7), 1: (3, 6, 7), 2: (5, 7, 7)}
    for c in range(3):
        k = int(np.argmax(s.e_pos[0][c]))
        assert tuple(np.round(mir[c], 6)) == world[k]
    for t, p in ((1, flp), (2, pln)):
        for c in range(3):
            k = int(np.argmax(s.e_pos[t][c]))
            np.testing.assert_allclose(p[c], TRI[k])


def test_textures_decoded_to_linear(tmp_path):
    px8 = np.array([[[0, 128, 255], [64, 32, 16]]], np.uint8)
    pxf = np.array([[[0.25, 1.5, 3.0], [0.0, 0.125, 7.0]]], np.float32)
    uv = np.array([[0, 0], [1, 0], [0, 1]], float)
    spec = SceneSpec(
        meshes=[MeshSpec(TRI, None, E, uv0=uv, material=0, name="a"),
                MeshSpec(TRI, None, E, uv0=uv, uv1=uv * 0.5, material=1, name="b")],
        materials=[MaterialSpec("png", texture=0, kd=0.3, ktd=0.6,
                                self_luminance=(1.0, 2.0, 3.0)),
                   MaterialSpec("exr", texture=1, color=(0.5, 0.25, 1.0))],
        textures=[TextureSpec(px8, wrap_s=CLAMP_TO_EDGE, wrap_t=MIRRORED_REPEAT),
                  TextureSpec(pxf, fmt="exr")])
    s = load_gltf(write_scene(tmp_path / "t.gltf", spec))
    np.testing.assert_allclose(s.textures[0].pixels, srgb_decode(px8 / 255.0), rtol=1e-6)
    np.testing.assert_array_equal(s.textures[1].pixels, pxf)
    assert (s.textures[0].wrap_s, s.textures[0].wrap_t) == (CLAMP_TO_EDGE, MIRRORED_REPEAT)
    a, b = s.materials
    assert (a.kd, a.ktd, a.self_luminance) == (0.3, 0.6, (1.0, 2.0, 3.0))
    assert b.color == (0.5, 0.25, 1.0) and (b.kd, b.ktd) == (0.8, 0.0)
    assert s.meshes[1].has_uv1 and not s.meshes[0].has_uv1
    np.testing.assert_allclose(s.uv1[1], uv * 0.5)


def test_primitive_without_material_and_non_triangles(tmp_path):
    from gpubake.synth import build_gltf, glb_bytes

    spec = SceneSpec(meshes=[MeshSpec(TRI, None, E, material=None, name="nomat"),
                             MeshSpec(TRI, None, E, name="lines")])
    doc, blob = build_gltf(spec)
    doc["meshes"][1]["primitives"][0]["mode"] = 1
    p = tmp_path / "t.glb"
    p.write_bytes(glb_bytes(doc, blob))
    s = load_gltf(p)
    assert s.triangle_count == 1
    m = s.materials[s.material[0]]
    assert (m.color, m.kd, m.ktd, m.self_luminance) == ((1, 1, 1), 1.0, 0.0, (0, 0, 0))
    assert any("mode 1" in w for w in s.skipped_primitives)
