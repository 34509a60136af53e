"""Scene loading: transforms flattened to world space, the positive side, textures
decoded to linear, TEXCOORD_1 and material extras read from the glTF JSON."""

from __future__ import annotations

import numpy as np
import pytest
from helpers.gltf_edit import add_accessor, triangle_doc, write_glb

from gpubake.errors import SceneDataError, SceneFileError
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


# ---------------------------------------------------------------- what real tools write


def test_required_extensions_the_loader_does_not_read_are_refused(tmp_path):
    """glTF 2.0: a loader must refuse a file that requires an extension it does not
    read. Draco meshes loaded as zeros and KTX2 textures as nothing, silently; each is
    now named with what to export instead. Extensions the loader reads, or whose effect
    the scene format defines otherwise (shading), may be required."""
    doc, blob = triangle_doc()
    doc["extensionsRequired"] = ["KHR_draco_mesh_compression", "EXT_made_up"]
    with pytest.raises(SceneFileError, match=r"requires glTF extension\(s\) gpubake does not "
                       r"read: KHR_draco_mesh_compression \(compressed meshes: export without "
                       r"mesh compression\); EXT_made_up$"):
        load_gltf(write_glb(tmp_path / "a.glb", doc, blob))
    doc["extensionsRequired"] = ["KHR_mesh_quantization", "KHR_materials_emissive_strength"]
    assert load_gltf(write_glb(tmp_path / "b.glb", doc, blob)).triangle_count == 1
    # instanced nodes: one illuminance attribute cannot light every instance
    doc, blob = triangle_doc()
    doc["extensionsUsed"] = ["EXT_mesh_gpu_instancing"]
    doc["nodes"][0]["extensions"] = {"EXT_mesh_gpu_instancing": {"attributes": {}}}
    with pytest.raises(SceneFileError, match=r"node 0 \('mesh'\) uses EXT_mesh_gpu_instancing"):
        load_gltf(write_glb(tmp_path / "c.glb", doc, blob))


def test_texture_transform_places_the_texture(tmp_path):
    """KHR_texture_transform (Blender's Mapping node, three.js offset/repeat/rotation)
    moves TEXCOORD_0 as Khronos' sample viewer does: u' = c sx u + s sy v + ox,
    v' = -s sx u + c sy v + oy. It was ignored: the texture landed elsewhere."""
    doc, blob = triangle_doc(textured=True)
    xf = {"offset": [0.5, 0.25], "scale": [2.0, 0.5], "rotation": 0.3}
    doc["materials"][0]["pbrMetallicRoughness"]["baseColorTexture"]["extensions"] = {
        "KHR_texture_transform": xf}
    uv = load_gltf(write_glb(tmp_path / "t.glb", doc, blob)).uv0.reshape(-1, 2)
    c, s = np.cos(0.3), np.sin(0.3)
    want = [(c * 2 * u + s * 0.5 * v + 0.5, -s * 2 * u + c * 0.5 * v + 0.25)
            for u, v in ([0, 0], [1, 0], [0, 1])]
    assert sorted(map(tuple, np.round(uv, 12))) == sorted(map(tuple, np.round(want, 12)))
    xf["texCoord"] = 1
    with pytest.raises(SceneDataError, match=r"KHR_texture_transform: texCoord must be 0"):
        load_gltf(write_glb(tmp_path / "t1.glb", doc, blob))
    xf.pop("texCoord")
    xf["scale"] = [1, "x"]
    with pytest.raises(SceneDataError, match=r"KHR_texture_transform: scale must be 2 finite"):
        load_gltf(write_glb(tmp_path / "t2.glb", doc, blob))


def test_morph_targets_at_their_default_weights(tmp_path):
    """Blender exports a shape key's value as the mesh's weights: the positions are
    base + sum of weight x displacement (the node's weights win over the mesh's)."""
    doc, blob = triangle_doc()
    disp = add_accessor(doc, blob, np.tile(np.float32([0, 0, 2]), (3, 1)), 5126, "VEC3")
    doc["meshes"][0]["primitives"][0]["targets"] = [{"POSITION": disp}]
    doc["meshes"][0]["weights"] = [1.0]
    z = load_gltf(write_glb(tmp_path / "m.glb", doc, blob)).positions[..., 2]
    assert np.all(z == 2.0)
    doc["nodes"][0]["weights"] = [0.25]
    assert np.all(load_gltf(write_glb(tmp_path / "n.glb", doc, blob)).positions[..., 2] == 0.5)


def test_what_the_loader_cannot_place_is_refused(tmp_path):
    """A skinned mesh (its joints place it, not its node) and illuminance in integers
    (normalized bytes read as 0..1 lux) are refused, naming the node or attribute."""
    doc, blob = triangle_doc()
    doc["nodes"][0]["skin"] = 0
    doc["skins"] = [{"joints": [0]}]
    with pytest.raises(SceneDataError, match=r"node 0 \('mesh'\): a skinned mesh"):
        load_gltf(write_glb(tmp_path / "s.glb", doc, blob))
    doc, blob = triangle_doc()
    e = add_accessor(doc, blob, np.full((3, 3), 255, np.uint8), 5121, "VEC3", normalized=True)
    doc["meshes"][0]["primitives"][0]["attributes"]["_ILLUMINANCE_POS"] = e
    with pytest.raises(SceneDataError, match=r"attribute _ILLUMINANCE_POS must be float "
                                             r"\(componentType 5126\), got 5121"):
        load_gltf(write_glb(tmp_path / "u.glb", doc, blob))


def test_nodes_as_tools_write_them(tmp_path):
    """A node scaled to 0 (how tools hide objects) with NORMALs loads (its faces are
    degenerate; the normals' inverse transpose did not exist: LinAlgError); a quaternion
    that is not of unit length means its rotation; COLOR_0 is named as ignored."""
    doc, blob = triangle_doc(normals=True)
    doc["nodes"][0]["scale"] = [0, 0, 0]
    s = load_gltf(write_glb(tmp_path / "z.glb", doc, blob))
    assert s.triangle_count == 1 and s.degenerate_3d == 1
    doc, blob = triangle_doc()
    doc["nodes"][0]["rotation"] = [0, 0, 1, 1]  # 90 degrees about z, length sqrt(2)
    p = load_gltf(write_glb(tmp_path / "q.glb", doc, blob)).positions.reshape(-1, 3)
    assert np.allclose(np.sort(np.abs(p), axis=0), [[0, 0, 0], [0, 0, 0], [1, 1, 0]])
    doc, blob = triangle_doc()
    c0 = add_accessor(doc, blob, np.full((3, 3), 0.5, np.float32), 5126, "VEC3")
    doc["meshes"][0]["primitives"][0]["attributes"]["COLOR_0"] = c0
    s = load_gltf(write_glb(tmp_path / "c.glb", doc, blob))
    assert [w for w in s.notes if "COLOR_0" in w and "ignored on 1 primitive" in w]
    assert not s.skipped_primitives


@pytest.mark.parametrize("change, error, match", [
    (lambda d: d["nodes"][0].update(rotation=[0, 0, 1]), SceneDataError,
     r"node 0 \('mesh'\): rotation must be 4 numbers, got \[0, 0, 1\]"),
    (lambda d: d["nodes"][0].update(matrix=[1] * 12), SceneDataError,
     r"node 0 \('mesh'\): matrix must be 16 numbers"),
    (lambda d: d["nodes"][0].update(children=3), SceneDataError,
     r"node 0: children must be a list"),
    (lambda d: d["accessors"][0].update(count=-3), SceneFileError,
     r"accessor 0: count must be a whole number >= 0, got -3"),
    (lambda d: d["bufferViews"][0].update(byteStride=4), SceneFileError,
     r"byteStride 4 is smaller than its element \(12 bytes"),
    (lambda d: d.update(materials=[{"extras": [1, 2]}]), SceneFileError,
     r"malformed glTF \(AttributeError: .*gltf-validator"),
    (lambda d: d["meshes"][0]["primitives"][0].update(mode=5), SceneDataError,
     r"the scene has no triangle primitives \(mesh 'mesh' \(index 0\), primitive 0: mode 5"),
    (lambda d: d["nodes"][0].update(mesh=7), Exception, r"mesh index 7 does not exist"),
])
def test_malformed_json_names_what_is_wrong(tmp_path, change, error, match):
    doc, blob = triangle_doc()
    change(doc)
    with pytest.raises(error, match=match):
        load_gltf(write_glb(tmp_path / "x.glb", doc, blob))


def test_only_the_first_buffer_of_a_glb_is_its_bin_chunk(tmp_path):
    doc, blob = triangle_doc()
    doc["buffers"].append({"byteLength": 8})
    doc["bufferViews"][0]["buffer"] = 1
    with pytest.raises(SceneFileError, match=r"buffer 1 has no URI \(only buffer 0 of a \.glb"):
        load_gltf(write_glb(tmp_path / "b.glb", doc, blob))


def test_an_undecodable_image_is_named_not_its_temporary_file(tmp_path):
    doc, blob = triangle_doc(textured=True)
    view = doc["bufferViews"][doc["images"][0]["bufferView"]]
    blob[view["byteOffset"]:view["byteOffset"] + view["byteLength"]] = b"\0" * view["byteLength"]
    with pytest.raises(SceneFileError, match=r"image 0 \(texture 0\): cannot decode image") as e:
        load_gltf(write_glb(tmp_path / "i.glb", doc, blob))
    assert "/proc/self/fd" not in str(e.value) and "/tmp/" not in str(e.value).split(":", 1)[1]


def test_an_emissive_material_without_self_luminance_is_named(tmp_path):
    """Blender writes a lamp's emission as emissiveFactor; the scene format takes the
    self-luminance from extras.self_luminance: the unused emission is named."""
    doc, blob = triangle_doc()
    doc["materials"][0]["emissiveFactor"] = [1.0, 0.9, 0.8]
    s = load_gltf(write_glb(tmp_path / "e.glb", doc, blob))
    assert s.materials[0].self_luminance == (0.0, 0.0, 0.0)
    assert [w for w in s.notes if "emissiveFactor ignored" in w] and not s.skipped_primitives
    doc["materials"][0]["extras"]["self_luminance"] = [5, 5, 5]
    s = load_gltf(write_glb(tmp_path / "f.glb", doc, blob))
    assert not [w for w in s.notes if "emissiveFactor" in w]
