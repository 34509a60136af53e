"""The cheap scene read (gpubake.exchange.preflight) and the container code it shares
with the loader: counts without decoding, image sizes from headers (any format,
wherever the image lives), the URI rules, ``inspect_gltf`` on scenes the loader
refuses, and the messages for files that are not glTF at all."""

from __future__ import annotations

import base64
import json
import os
import time
from pathlib import Path

import numpy as np
import pytest

from gpubake.errors import SceneDataError, SceneFileError, SceneReferenceError
from gpubake.exchange.gltf import load_gltf
from gpubake.exchange.preflight import Preflight, inspect_gltf, preflight
from gpubake.synth import (
    MaterialSpec,
    MeshSpec,
    SceneSpec,
    TextureSpec,
    build_gltf,
    glb_bytes,
    quad_grid,
)


def _spec(texture: bool = False) -> SceneSpec:
    pos, tri = quad_grid(3, 3)  # 18 triangles
    e = np.full((pos.shape[0], 3), 100.0)
    mats = [MaterialSpec("floor", texture=0 if texture else None)]
    texs = [TextureSpec(pixels=np.full((4, 4, 3), 200, np.uint8))] if texture else []
    return SceneSpec(meshes=[MeshSpec(pos, tri, e, uv0=pos[:, :2].copy(), name="floor")],
                     materials=mats, textures=texs)


def _write_gltf(path: Path, doc: dict, blob: bytes) -> Path:
    (path.parent / "scene.bin").write_bytes(blob)
    doc["buffers"][0]["uri"] = "scene.bin"
    path.write_text(json.dumps(doc))
    return path


def _image(path: Path, w: int, h: int, channels: int = 3) -> bytes:
    """A constant w x h image, format by suffix (float for EXR/HDR), written by OIIO."""
    import OpenImageIO as oiio

    ext = path.suffix.lower()
    is_float = ext in (".exr", ".hdr")
    out = oiio.ImageOutput.create(str(path))
    spec = oiio.ImageSpec(w, h, channels, oiio.HALF if ext == ".exr" else
                          oiio.FLOAT if is_float else oiio.UINT8)
    if ext in (".exr", ".tif"):
        spec.attribute("compression", "zip")
    if ext == ".exr" or (ext == ".tif" and w >= 1024):
        spec.tile_width = spec.tile_height = 64
    assert out.open(str(path), spec), out.geterror()
    px = np.full((h, w, channels), 0.5 if is_float else 128,
                 np.float16 if ext == ".exr" else np.float32 if is_float else np.uint8)
    assert out.write_image(px), out.geterror()
    out.close()
    return path.read_bytes()


# ---------------------------------------------------------------- counts
def test_room_counts(room_path):
    pf = preflight(room_path)
    assert isinstance(pf, Preflight)
    assert (pf.triangles, pf.node_instances) == (9324, 21) == (
        load_gltf(room_path).triangle_count, 21)
    assert pf.files == [Path(room_path).resolve()] and pf.problems == []
    assert pf.image_sizes == [(512, 512), (256, 256), (256, 256)]
    assert pf.largest_image_pixels == 512 * 512
    info = inspect_gltf(room_path)
    assert info["missing"] == [] and info["problems"] == []
    assert (info["meshes"], info["materials"], info["triangles"]) == (21, 7, 9324)
    assert "_ILLUMINANCE_POS" in info["attributes"] and "POSITION" in info["attributes"]
    assert [im["size"] for im in info["images"]] == [[512, 512], [256, 256], [256, 256]]
    json.dumps(info)  # JSON-able


def test_gltf_with_external_buffer_and_image(tmp_path):
    doc, blob = build_gltf(_spec(texture=True))
    _image(tmp_path / "tex.png", 64, 32)
    doc["images"] = [{"uri": "tex.png", "mimeType": "image/png"}]
    p = _write_gltf(tmp_path / "scene.gltf", doc, blob)
    pf = preflight(p)
    assert pf.files == [p.resolve(), (tmp_path / "scene.bin").resolve(),
                        (tmp_path / "tex.png").resolve()]
    assert (pf.triangles, pf.node_instances, pf.image_sizes) == (18, 1, [(64, 32)])
    s = load_gltf(p)
    assert s.triangle_count == 18 and s.textures[0].pixels.shape == (32, 64, 3)
    assert [Path(f).name for f in s.source_files] == ["scene.gltf", "scene.bin", "tex.png"]


def test_dag_counted_without_walking(tmp_path):
    doc, blob = build_gltf(_spec())
    # node i has two children i+1: 2^40 instances of the mesh at the leaf
    doc["nodes"] = [{"children": [i + 1, i + 1]} for i in range(40)] + [{"mesh": 0}]
    doc["scenes"] = [{"nodes": [0]}]
    p = _write_gltf(tmp_path / "dag.gltf", doc, blob)
    t = time.perf_counter()
    pf = preflight(p)
    assert (pf.triangles, pf.node_instances) == (18 * 2 ** 40, 2 ** 41 - 1)
    info = inspect_gltf(p)
    assert info["node_instances"] == 2 ** 41 - 1
    # the loader counts with the same walk and refuses before flattening anything
    with pytest.raises(SceneDataError, match="2,199,023,255,551 nodes, more than"):
        load_gltf(p)
    # 2^41 instances: a walk would never end; counting takes milliseconds (a hang guard)
    assert time.perf_counter() - t < 60


def test_deep_chain_and_cycle(tmp_path):
    doc, blob = build_gltf(_spec())
    n = 20_000
    doc["nodes"] = [{"children": [i + 1]} for i in range(n)] + [{"mesh": 0}]
    doc["scenes"] = [{"nodes": [0]}]
    p = _write_gltf(tmp_path / "deep.gltf", doc, blob)
    assert (preflight(p).triangles, preflight(p).node_instances) == (18, n + 1)
    t = time.perf_counter()
    assert load_gltf(p).triangle_count == 18  # linear in the depth
    assert time.perf_counter() - t < 60  # a hang guard: quadratic would be 4e8 steps
    doc["nodes"] = [{"children": [1]}, {"children": [2], "mesh": 0}, {"children": [1]}]
    p = _write_gltf(tmp_path / "cycle.gltf", doc, blob)
    with pytest.raises(SceneDataError, match="node 1 is its own ancestor"):
        load_gltf(p)
    assert preflight(p).triangles == 18
    assert "node 1 is its own ancestor (cycle)" in inspect_gltf(p)["problems"]


# ---------------------------------------------------------------- image sizes
FORMATS = {".png": "image/png", ".jpg": "image/jpeg", ".exr": "image/x-exr",
           ".tif": "image/tiff", ".hdr": "image/vnd.radiance"}


@pytest.mark.parametrize("where", ["glb", "datauri", "file", "external_bin", "datauri_buffer"])
@pytest.mark.parametrize("ext", sorted(FORMATS))
def test_image_header_sizes(tmp_path, ext, where):
    data = _image(tmp_path / f"tex{ext}", 64, 32)
    doc, blob = build_gltf(_spec())
    blob = bytearray(blob)
    view = {"buffer": 0, "byteOffset": len(blob), "byteLength": len(data)}
    blob += data + bytes(-len(data) % 4)
    doc["bufferViews"].append(view)
    doc["buffers"][0]["byteLength"] = len(blob)
    if where == "datauri":
        img = {"uri": f"data:{FORMATS[ext]};base64," + base64.b64encode(data).decode()}
    elif where == "file":
        img = {"uri": f"tex{ext}"}
    else:
        img = {"bufferView": len(doc["bufferViews"]) - 1, "mimeType": FORMATS[ext]}
    doc["images"] = [img]
    if where == "glb":
        p = tmp_path / "scene.glb"
        p.write_bytes(glb_bytes(doc, bytes(blob)))
    elif where == "datauri_buffer":
        doc["buffers"][0]["uri"] = ("data:application/octet-stream;base64,"
                                    + base64.b64encode(bytes(blob)).decode())
        p = tmp_path / "scene.gltf"
        p.write_text(json.dumps(doc))
    else:
        p = _write_gltf(tmp_path / "scene.gltf", doc, bytes(blob))
    assert preflight(p).image_sizes == [(64, 32)]
    assert inspect_gltf(p)["images"][0]["size"] == [64, 32]


@pytest.mark.parametrize("ext", [".exr", ".tif"])
def test_large_texture_mislabelled_png(tmp_path, ext, monkeypatch):
    data = _image(tmp_path / f"big{ext}", 4096, 4096, channels=1)
    assert len(data) < 4 << 20  # constant: small on disk
    doc, blob = build_gltf(_spec())
    doc["images"] = [{"uri": "data:image/png;base64," + base64.b64encode(data).decode()},
                     {"uri": f"big{ext}", "mimeType": "image/png"}]
    p = _write_gltf(tmp_path / "scene.gltf", doc, blob)
    import gpubake.exchange.images as images

    def no_pixels(*a, **k):
        raise AssertionError("preflight decoded pixels")

    monkeypatch.setattr(images, "decode_image", no_pixels)  # headers only
    pf = preflight(p)
    assert pf.image_sizes == [(4096, 4096), (4096, 4096)]
    assert pf.largest_image_pixels == 4096 ** 2


def test_unknown_image_has_no_size(tmp_path):
    doc, blob = build_gltf(_spec())
    doc["images"] = [{"uri": "data:image/png;base64," + base64.b64encode(b"junk").decode()},
                     {"uri": "missing.png"}]
    p = _write_gltf(tmp_path / "scene.gltf", doc, blob)
    assert preflight(p, strict=False).image_sizes == [None, None]


# ---------------------------------------------------------------- URI rules
@pytest.mark.parametrize("kind", ["buffer", "image"])
@pytest.mark.parametrize("uri, word", [("../secret.bin", "escapes"), ("/etc/passwd", "absolute"),
                                       ("file:///etc/passwd", "absolute"),
                                       ("..%2Fsecret.bin", "escapes"),
                                       ("nothere.bin", "not found")])
def test_uri_rules_strict_and_not(tmp_path, kind, uri, word):
    (tmp_path / "secret.bin").write_bytes(b"x" * 16)
    d = tmp_path / "scene"
    d.mkdir()
    doc, blob = build_gltf(_spec())
    p = _write_gltf(d / "scene.gltf", doc, blob)
    if kind == "buffer":
        doc["buffers"][0]["uri"] = uri
    else:
        doc["images"] = [{"uri": uri}]
    p.write_text(json.dumps(doc))
    with pytest.raises(SceneReferenceError, match=word) as exc:
        preflight(p)
    assert f"{kind} 0" in str(exc.value) and "scene.gltf" in str(exc.value)
    pf = preflight(p, strict=False)
    assert len(pf.problems) == 1 and word in pf.problems[0]
    assert pf.files[0] == p.resolve() and len(pf.files) == (1 if kind == "buffer" else 2)
    info = inspect_gltf(p)
    assert any(word in q for q in info["problems"])
    if kind == "buffer":  # the loader applies the same rules (image 0 is not used)
        with pytest.raises(SceneReferenceError, match=word):
            load_gltf(p)


# ---------------------------------------------------------------- inspect_gltf
def test_inspect_lists_what_the_loader_refuses(tmp_path):
    spec = _spec()
    spec.meshes.append(MeshSpec(*quad_grid(1, 1), e_pos=np.ones((4, 3)), name="wall"))
    doc, blob = build_gltf(spec)
    doc["meshes"][0]["primitives"][0]["attributes"].pop("_ILLUMINANCE_POS")
    p = _write_gltf(tmp_path / "scene.gltf", doc, blob)
    with pytest.raises(SceneDataError, match="missing attribute _ILLUMINANCE_POS"):
        load_gltf(p)
    info = inspect_gltf(p)
    assert info["missing"] == [
        "mesh 'floor' (0) primitive 0: no _ILLUMINANCE_POS (required: per-vertex "
        "illuminance in lux, see docs/SCENE_FORMAT.md)"]
    assert info["problems"] == []
    assert (info["meshes"], info["primitives"], info["triangles"]) == (2, 2, 20)
    assert "_ILLUMINANCE_POS" in info["attributes"]  # the wall has it
    # more: no POSITION, a bad accessor, a bad material, a missing buffer file
    attrs = doc["meshes"][1]["primitives"][0]["attributes"]
    attrs.pop("POSITION")
    attrs["NORMAL"] = 99
    doc["meshes"][1]["primitives"][0]["material"] = 7
    doc["buffers"][0]["uri"] = "gone.bin"
    p.write_text(json.dumps(doc))
    info = inspect_gltf(p)
    assert "mesh 'wall' (1) primitive 0: no POSITION (required: vertex positions)" in \
        info["missing"]
    probs = "\n".join(info["problems"])
    assert "accessor index 99 does not exist" in probs and "NORMAL" in probs
    assert "material index 7 does not exist" in probs
    assert "buffer 0: file 'gone.bin' not found" in probs
    json.dumps(info)


def test_inspect_textured_without_uv(tmp_path):
    doc, blob = build_gltf(_spec(texture=True))
    doc["meshes"][0]["primitives"][0]["attributes"].pop("TEXCOORD_0")
    doc["textures"][0]["sampler"] = 5
    p = tmp_path / "t.glb"
    p.write_bytes(glb_bytes(doc, blob))
    info = inspect_gltf(p)
    assert info["missing"] == ["mesh 'floor' (0) primitive 0: no TEXCOORD_0 (required: "
                               "material 0 ('floor') has a baseColorTexture)"]
    assert any("sampler index 5 does not exist" in q for q in info["problems"])
    assert info["images"] == [{"index": 0, "size": [4, 4]}]


# ---------------------------------------------------------------- not glTF
NOT_GLTF = {
    "mesh.obj": (b"# exported\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "Wavefront OBJ"),
    "noise.glb": (bytes(np.random.default_rng(1).integers(0, 256, 4096, dtype=np.uint8)), ""),
    "image.glb": (b"\x89PNG\r\n\x1a\n" + bytes(100), "PNG image"),
    "mesh.ply": (b"ply\nformat ascii 1.0\nelement vertex 0\nend_header\n", "PLY"),
    "empty.gltf": (b"", "empty"),
}


@pytest.mark.parametrize("name", sorted(NOT_GLTF))
def test_not_gltf_message(tmp_path, name):
    data, kind = NOT_GLTF[name]
    p = tmp_path / name
    p.write_bytes(data)
    for fn in (load_gltf, preflight, inspect_gltf):
        with pytest.raises(SceneFileError) as exc:
            fn(p)
        msg = str(exc.value)
        assert msg.startswith(f"{p}: not a glTF 2.0 file"), msg
        assert kind in msg and ".glb and .gltf" in msg and "docs/SCENE_FORMAT.md" in msg
        assert "Blender's glTF 2.0 exporter" in msg and "gpubake convert MESH -o scene.glb" in msg


def test_corrupt_json_and_truncated_glb(tmp_path):
    p = tmp_path / "bad.gltf"
    p.write_text('  {"asset": {"version": "2.0"}, "meshes": [')
    for fn in (load_gltf, preflight, inspect_gltf):
        with pytest.raises(SceneFileError, match="corrupt glTF JSON"):
            fn(p)
    data = glb_bytes(*build_gltf(_spec()))
    p = tmp_path / "t.glb"
    p.write_bytes(data[:len(data) // 2])
    for fn in (load_gltf, preflight, inspect_gltf):
        with pytest.raises(SceneFileError, match="truncated"):
            fn(p)
    p = tmp_path / "v1.gltf"
    p.write_text('{"asset": {"version": "1.0"}}')
    with pytest.raises(SceneFileError, match="only 2.0"):
        preflight(p)


def test_folder_message(tmp_path):
    for fn in (load_gltf, preflight, inspect_gltf):
        with pytest.raises(SceneFileError) as exc:
            fn(tmp_path)
        assert str(exc.value) == (
            f"{tmp_path} is a folder; `gpubake bake` takes one .glb/.gltf file (use "
            "`gpubake batch FOLDER -o OUTROOT` for a folder of scenes)")


# ---------------------------------------------------------------- messages
AT = "at element 0 (component 1, value"


@pytest.mark.parametrize("value, text", [(float("nan"), f"NaN/Inf {AT} nan)"),
                                         (-5.0, f"negative illuminance {AT} -5)"),
                                         (1e20, f"{AT} 1e+20)"), (-0.1, f"{AT} -0.1)")])
def test_numbers_in_messages_print_plainly(tmp_path, value, text):
    doc, blob = build_gltf(_spec())
    blob = bytearray(blob)
    acc = doc["accessors"][doc["meshes"][0]["primitives"][0]["attributes"]["_ILLUMINANCE_POS"]]
    off = doc["bufferViews"][acc["bufferView"]]["byteOffset"]
    blob[off + 4:off + 8] = np.float32(value).tobytes()
    p = _write_gltf(tmp_path / "s.gltf", doc, bytes(blob))
    with pytest.raises(SceneDataError) as exc:
        load_gltf(p)
    assert text in str(exc.value) and "np." not in str(exc.value), str(exc.value)


def test_no_temporary_files_for_embedded_images(tmp_path, monkeypatch):
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    os.mkdir(tmp_path / "tmp")
    data = _image(tmp_path / "tex.exr", 64, 32)
    doc, blob = build_gltf(_spec())
    doc["images"] = [{"uri": "data:image/x-exr;base64," + base64.b64encode(data).decode()}]
    p = _write_gltf(tmp_path / "scene.gltf", doc, blob)
    assert preflight(p).image_sizes == [(64, 32)]
    assert os.listdir(tmp_path / "tmp") == []
