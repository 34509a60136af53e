"""Small glTF files for loader tests: a valid one from gpubake.synth, then edited as JSON
(extensions, node properties, extra accessors) and written as .glb."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gpubake.synth import MaterialSpec, MeshSpec, SceneSpec, TextureSpec, build_gltf, glb_bytes


def triangle_doc(textured: bool = False, normals: bool = False) -> tuple[dict, bytearray]:
    """One triangle in z = 0 facing +z, E+ 100 lux, E- 7 lux (JSON, BIN bytes)."""
    pos = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float64)
    kw = dict(uv0=np.array([[0, 0], [1, 0], [0, 1]], float))
    if normals:
        kw["normals"] = np.tile([0.0, 0.0, 1.0], (3, 1))
    spec = SceneSpec(
        meshes=[MeshSpec(pos, np.array([[0, 1, 2]]), np.full((3, 3), 100.0),
                         e_neg=np.full((3, 3), 7.0), **kw)],
        materials=[MaterialSpec("mat", texture=0 if textured else None)],
        textures=[TextureSpec(np.full((4, 4, 3), 128, np.uint8))] if textured else [])
    doc, blob = build_gltf(spec)
    return doc, bytearray(blob)


def add_accessor(doc: dict, blob: bytearray, arr: np.ndarray, ctype: int, typ: str,
                 normalized: bool = False) -> int:
    """Append ``arr``'s bytes (already of the wanted dtype) as a new bufferView and
    accessor; returns the accessor's index."""
    while len(blob) % 4:
        blob.append(0)
    raw = np.ascontiguousarray(arr).tobytes()
    doc["bufferViews"].append({"buffer": 0, "byteOffset": len(blob), "byteLength": len(raw)})
    blob.extend(raw)
    acc = {"bufferView": len(doc["bufferViews"]) - 1, "componentType": ctype,
           "count": int(arr.shape[0]), "type": typ}
    if normalized:
        acc["normalized"] = True
    doc["accessors"].append(acc)
    return len(doc["accessors"]) - 1


def write_glb(path: Path, doc: dict, blob: bytearray) -> Path:
    while len(blob) % 4:
        blob.append(0)
    doc["buffers"][0] = {**doc["buffers"][0], "byteLength": len(blob)}
    doc["buffers"][0].pop("uri", None)
    path.write_bytes(glb_bytes(doc, bytes(blob)))
    return path
