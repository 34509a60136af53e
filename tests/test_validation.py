"""Every validation error: a crafted bad file, the message names the right place,
the exit code is the documented one, and no output is left behind."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest

from gpubake.cli import main
from gpubake.exchange.gltf import load_gltf
from gpubake.synth import MaterialSpec, MeshSpec, SceneSpec, TextureSpec, build_gltf, glb_bytes


def _spec() -> SceneSpec:
    pos = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    idx = np.array([[0, 1, 2], [0, 2, 3]])
    e = np.full((4, 3), 100.0)
    tex = TextureSpec(pixels=np.full((4, 4, 3), 128, np.uint8))
    return SceneSpec(
        meshes=[
            MeshSpec(pos, idx, e, name="plain", material=0),
            MeshSpec(pos + [0, 0, 1], idx, e, uv0=pos[:, :2], name="tiled", material=1),
        ],
        materials=[MaterialSpec("white"), MaterialSpec("textured", texture=0)],
        textures=[tex])


def _write(tmp: Path, doc: dict, blob: bytes) -> Path:
    (tmp / "scene.bin").write_bytes(blob)
    doc["buffers"][0]["uri"] = "scene.bin"
    p = tmp / "scene.gltf"
    p.write_text(json.dumps(doc))
    return p


def _accessor_bytes(doc: dict, blob: bytearray, acc: int) -> tuple[int, int]:
    a = doc["accessors"][acc]
    v = doc["bufferViews"][a["bufferView"]]
    return v["byteOffset"] + a.get("byteOffset", 0), v["byteLength"]


def _attr(doc: dict, mesh: int, name: str) -> int:
    return doc["meshes"][mesh]["primitives"][0]["attributes"][name]


def _set_float(doc, blob, acc, elem, comp, value):
    off, _ = _accessor_bytes(doc, blob, acc)
    ncomp = {"VEC3": 3, "VEC2": 2, "SCALAR": 1}[doc["accessors"][acc]["type"]]
    struct.pack_into("<f", blob, off + 4 * (elem * ncomp + comp), value)


def _run_bad(tmp_path: Path, path: Path, code: int, needles: list[str], capsys) -> str:
    out = tmp_path / "out"
    rc = main(["bake", str(path), "-o", str(out), "-q"])
    err = capsys.readouterr().err
    assert rc == code, err
    for n in needles:
        assert n in err, f"{n!r} not in {err!r}"
    assert str(path.name) in err
    assert not out.exists()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".out")] == []
    return err


def test_valid_scene_loads(tmp_path):
    doc, blob = build_gltf(_spec())
    s = load_gltf(_write(tmp_path, doc, blob))
    assert s.triangle_count == 4 and len(s.meshes) == 2 and len(s.textures) == 1


CASES = {
    # name: (mutator(doc, blob) , exit code, needles)
    "nan_position": (lambda d, b: _set_float(d, b, _attr(d, 1, "POSITION"), 2, 1, float("nan")),
                     5, ["mesh 'tiled' (index 1)", "POSITION", "NaN/Inf", "element 2"]),
    "inf_illuminance": (lambda d, b: _set_float(d, b, _attr(d, 0, "_ILLUMINANCE_POS"), 3, 0,
                                                float("inf")),
                        5, ["mesh 'plain' (index 0)", "_ILLUMINANCE_POS", "element 3"]),
    "nan_uv": (lambda d, b: _set_float(d, b, _attr(d, 1, "TEXCOORD_0"), 1, 0, float("nan")),
               5, ["TEXCOORD_0", "element 1"]),
    "negative_illuminance": (lambda d, b: _set_float(d, b, _attr(d, 1, "_ILLUMINANCE_POS"), 1, 2,
                                                     -1.0),
                             5, ["mesh 'tiled'", "_ILLUMINANCE_POS", "negative", "element 1"]),
    "negative_self_luminance": (
        lambda d, b: d["materials"][0].setdefault("extras", {}).update(
            self_luminance=[1.0, -2.0, 0.0]),
        5, ["material 0 ('white')", "self_luminance", "negative"]),
    "index_out_of_range": (
        lambda d, b: struct.pack_into("<I", b, _accessor_bytes(
            d, b, d["meshes"][0]["primitives"][0]["indices"])[0] + 4 * 4, 99),
        5, ["mesh 'plain' (index 0)", "indices", "out of range", "element 4", "99"]),
    "count_mismatch": (
        lambda d, b: d["accessors"][_attr(d, 0, "_ILLUMINANCE_POS")].update(count=3),
        5, ["mesh 'plain' (index 0)", "count mismatch", "_ILLUMINANCE_POS", "3"]),
    "missing_position": (
        lambda d, b: d["meshes"][1]["primitives"][0]["attributes"].pop("POSITION"),
        5, ["mesh 'tiled' (index 1)", "missing attribute POSITION"]),
    "missing_illuminance": (
        lambda d, b: d["meshes"][0]["primitives"][0]["attributes"].pop("_ILLUMINANCE_POS"),
        5, ["mesh 'plain' (index 0)", "missing attribute _ILLUMINANCE_POS"]),
    "textured_without_uv0": (
        lambda d, b: d["meshes"][1]["primitives"][0]["attributes"].pop("TEXCOORD_0"),
        5, ["mesh 'tiled' (index 1)", "textured", "TEXCOORD_0"]),
    "bad_texture_index": (
        lambda d, b: d["materials"][1]["pbrMetallicRoughness"]["baseColorTexture"].update(
            index=7),
        4, ["material 1 ('textured')", "texture index 7 does not exist"]),
    "bad_image_index": (lambda d, b: d["textures"][0].update(source=3),
                        4, ["texture 0", "image index 3 does not exist"]),
    "bad_material_index": (lambda d, b: d["meshes"][0]["primitives"][0].update(material=9),
                           4, ["mesh 'plain' (index 0)", "material index 9 does not exist"]),
    "bad_accessor_index": (
        lambda d, b: d["meshes"][0]["primitives"][0]["attributes"].update(NORMAL=99),
        4, ["mesh 'plain' (index 0)", "NORMAL", "accessor index 99 does not exist"]),
    "uri_escapes": (lambda d, b: d["buffers"][0].update(uri="../secret.bin"),
                    4, ["buffer 0", "escapes"]),
    "uri_absolute": (lambda d, b: d["buffers"][0].update(uri="/etc/passwd"),
                     4, ["buffer 0", "absolute"]),
    "uri_missing": (lambda d, b: d["buffers"][0].update(uri="nothere.bin"),
                    4, ["buffer 0", "nothere.bin", "not found"]),
    "image_uri_escapes": (lambda d, b: d["images"][0].update(uri="../../x.png") or d[
        "images"][0].pop("bufferView"), 4, ["image 0", "escapes"]),
    "accessor_past_view": (
        lambda d, b: d["accessors"][_attr(d, 0, "POSITION")].update(byteOffset=40),
        3, ["mesh 'plain' (index 0)", "POSITION", "runs past the end"]),
    "negative_kd": (lambda d, b: d["materials"][1]["extras"].update(kd=-0.5),
                    5, ["material 1 ('textured')", "extras.kd", "negative"]),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_input(case, tmp_path, capsys):
    mutate, code, needles = CASES[case]
    doc, blob = build_gltf(_spec())
    blob = bytearray(blob)
    mutate(doc, blob)
    keep = doc["buffers"][0].get("uri")
    path = tmp_path / "scene.gltf"
    (tmp_path / "scene.bin").write_bytes(bytes(blob))
    if keep is None:
        doc["buffers"][0]["uri"] = "scene.bin"
    path.write_text(json.dumps(doc))
    _run_bad(tmp_path, path, code, needles, capsys)


def test_truncated_glb(tmp_path, capsys):
    doc, blob = build_gltf(_spec())
    data = glb_bytes(doc, blob)
    p = tmp_path / "scene.glb"
    p.write_bytes(data[: len(data) // 2])
    _run_bad(tmp_path, p, 3, ["truncated"], capsys)


def test_corrupt_json(tmp_path, capsys):
    p = tmp_path / "scene.gltf"
    p.write_text('{"asset": {"version": "2.0"}, "meshes": [')
    _run_bad(tmp_path, p, 3, ["corrupt glTF JSON"], capsys)


def test_not_gltf(tmp_path, capsys):
    p = tmp_path / "scene.glb"
    p.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(100))
    _run_bad(tmp_path, p, 3, ["not a glTF 2.0 file", ".glb"], capsys)


def test_missing_file(tmp_path, capsys):
    _run_bad(tmp_path, tmp_path / "nope.glb", 3, ["no such file"], capsys)


def test_corrupt_image(tmp_path, capsys):
    doc, blob = build_gltf(_spec())
    blob = bytearray(blob)
    v = doc["bufferViews"][doc["images"][0]["bufferView"]]
    blob[v["byteOffset"] + 20: v["byteOffset"] + v["byteLength"]] = bytes(
        v["byteLength"] - 20)
    _run_bad(tmp_path, _write(tmp_path, doc, bytes(blob)), 3,
             ["image 0 (texture 0)", "cannot decode"], capsys)


def test_degenerate_triangles_are_counted_not_errors(tmp_path):
    spec = _spec()
    pos = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0]], float)  # first tri collinear
    spec.meshes[0] = MeshSpec(pos, np.array([[0, 1, 2], [0, 1, 3]]), np.ones((4, 3)),
                              name="plain")
    uv = np.array([[0, 0], [0, 0], [0, 0], [1, 1]], float)  # first tri zero area in UV
    spec.meshes[1] = MeshSpec(pos + [0, 0, 1], np.array([[0, 1, 3], [0, 1, 3]]),
                              np.ones((4, 3)), uv0=uv, name="tiled", material=1)
    doc, blob = build_gltf(spec)
    s = load_gltf(_write(tmp_path, doc, blob))
    assert s.degenerate_3d == 1
    assert s.degenerate_uv0 == 2


def test_data_uri_and_glb_equivalent(tmp_path):
    from gpubake.synth import write_scene

    a = load_gltf(write_scene(tmp_path / "a.glb", _spec()))
    b = load_gltf(write_scene(tmp_path / "b.gltf", _spec(), buffers="datauri"))
    c = load_gltf(write_scene(tmp_path / "c.gltf", _spec(), buffers="external"))
    for s in (b, c):
        np.testing.assert_array_equal(a.positions, s.positions)
        np.testing.assert_array_equal(a.textures[0].pixels, s.textures[0].pixels)


def test_node_instance_explosion_is_refused(tmp_path, capsys):
    """A tiny file whose node graph shares children (2^40 instances) fails fast."""
    doc, blob = build_gltf(_spec())
    nodes = doc["nodes"]
    base = len(nodes)
    # node base+k has two references to node base+k+1; the last one holds mesh 0
    for k in range(40):
        nodes.append({"children": [base + k + 1, base + k + 1]})
    nodes.append({"mesh": 0})
    doc["scenes"][0]["nodes"] = [base]
    _run_bad(tmp_path, _write(tmp_path, doc, blob), 5, ["node graph", "instances"], capsys)
