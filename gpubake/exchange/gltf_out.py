"""glTF 2.0 binary (``.glb``) writer of baked scenes, unlit (``KHR_materials_unlit``).

* One material per page: ``baseColorTexture`` = the page image, embedded in the
  GLB's binary chunk (its bytes as read from ``page_files``; PNG or JPEG),
  ``KHR_materials_unlit`` (listed in ``extensionsUsed``, not required: a viewer
  without it falls back to a lit white-metal-free material showing the same
  texture), sampler CLAMP_TO_EDGE with LINEAR / LINEAR_MIPMAP_LINEAR filters.
* ``TEXCOORD_0`` = ``page_uv`` as is (glTF's v already runs down the image).
* One mesh per page, one primitive per chunk of at most ``chunk_faces`` faces,
  welded exactly like the VRML/X3D output; indices are uint16 when a primitive
  has at most 65535 vertices (so the index 65535, reserved for primitive restart,
  never occurs), uint32 otherwise.
* A camera node when ``mesh.camera`` is set (glTF cameras look down -Z, +Y up).
* ``doubleSided`` true unless ``solid=True`` (see :mod:`gpubake.exchange.vrml`).
"""

from __future__ import annotations

import json
import os
import struct

import numpy as np

from ..stages import CLAMP_TO_EDGE, ExportMesh
from . import common as C

ARRAY_BUFFER = 34962
ELEMENT_ARRAY_BUFFER = 34963
FLOAT = 5126
UNSIGNED_SHORT = 5123
UNSIGNED_INT = 5125
LINEAR = 9729
LINEAR_MIPMAP_LINEAR = 9987

_MAGIC = {b"\x89PNG\r\n\x1a\n": "image/png", b"\xff\xd8\xff": "image/jpeg"}


def _mime(data: bytes, name: str) -> str:
    for magic, mime in _MAGIC.items():
        if data.startswith(magic):
            return mime
    raise ValueError(f"{name}: page image is neither PNG nor JPEG (glTF allows no other)")


class _Bin:
    """The binary chunk: buffer views appended at 4-byte aligned offsets."""

    def __init__(self) -> None:
        self.parts: list[bytes] = []
        self.size = 0
        self.views: list[dict] = []

    def add(self, data: bytes, target: int | None = None) -> int:
        pad = (-self.size) % 4
        if pad:
            self.parts.append(b"\0" * pad)
            self.size += pad
        view = {"buffer": 0, "byteOffset": self.size, "byteLength": len(data)}
        if target is not None:
            view["target"] = target
        self.parts.append(data)
        self.size += len(data)
        self.views.append(view)
        return len(self.views) - 1


def _f32_list(a: np.ndarray) -> list[float]:
    return [float(x) for x in np.asarray(a, dtype=np.float32)]


def write_glb(
    path: str,
    mesh: ExportMesh,
    *,
    chunk_faces: int = 20000,
    scene_name: str | None = None,
    solid: bool = False,
) -> list[str]:
    """Write ``mesh`` as a self-contained ``.glb`` (page images embedded).

    Page files are read from ``mesh.page_files`` relative to the folder of
    ``path``. Returns ``[path]``.
    """
    C.check_mesh(mesh)
    folder = os.path.dirname(os.path.abspath(path))
    shapes = C.welded_shapes(mesh, chunk_faces)
    name = scene_name or os.path.splitext(os.path.basename(path))[0]
    b = _Bin()
    accessors: list[dict] = []

    images, textures, materials = [], [], []
    for p, fname in enumerate(mesh.page_files):
        with open(os.path.join(folder, fname), "rb") as fh:
            data = fh.read()
        view = b.add(data)
        images.append(
            {"name": os.path.basename(fname), "bufferView": view, "mimeType": _mime(data, fname)}
        )
        textures.append({"sampler": 0, "source": p})
        materials.append(
            {
                "name": f"page_{p:03d}",
                "pbrMetallicRoughness": {
                    "baseColorTexture": {"index": p},
                    "metallicFactor": 0.0,
                    "roughnessFactor": 1.0,
                },
                "doubleSided": not solid,
                "extensions": {"KHR_materials_unlit": {}},
            }
        )

    origin = C.float32_origin(np.asarray(mesh.positions))
    prims_per_page: dict[int, list[dict]] = {}
    for s in shapes:
        pos = (s.positions() - origin).astype(np.float32)
        uv = s.uv().astype(np.float32)
        n = s.vertex_count
        a_pos = len(accessors)
        accessors.append(
            {
                "bufferView": b.add(pos.tobytes(), ARRAY_BUFFER),
                "componentType": FLOAT,
                "count": n,
                "type": "VEC3",
                "min": _f32_list(pos.min(axis=0)),
                "max": _f32_list(pos.max(axis=0)),
            }
        )
        a_uv = len(accessors)
        accessors.append(
            {
                "bufferView": b.add(uv.tobytes(), ARRAY_BUFFER),
                "componentType": FLOAT,
                "count": n,
                "type": "VEC2",
            }
        )
        small = n <= 65535
        idx = s.tris.astype(np.uint16 if small else np.uint32).reshape(-1)
        a_idx = len(accessors)
        accessors.append(
            {
                "bufferView": b.add(idx.tobytes(), ELEMENT_ARRAY_BUFFER),
                "componentType": UNSIGNED_SHORT if small else UNSIGNED_INT,
                "count": int(idx.size),
                "type": "SCALAR",
            }
        )
        prims_per_page.setdefault(s.page, []).append(
            {
                "attributes": {"POSITION": a_pos, "TEXCOORD_0": a_uv},
                "indices": a_idx,
                "material": s.page,
                "mode": 4,
            }
        )

    meshes, nodes = [], []
    for p in sorted(prims_per_page):
        node = {"name": f"page_{p:03d}", "mesh": len(meshes)}
        if origin.any():
            node["translation"] = [float(v) for v in origin]
        nodes.append(node)
        meshes.append({"name": f"page_{p:03d}", "primitives": prims_per_page[p]})
    doc: dict = {
        "asset": {"version": "2.0", "generator": "gpubake"},
        "extensionsUsed": ["KHR_materials_unlit"],
        "scene": 0,
        "scenes": [{"name": name, "nodes": []}],
        "nodes": nodes,
    }
    if mesh.camera is not None:
        cam = mesh.camera
        q = C.rotation_to_quaternion(C.camera_rotation(cam))
        extent = C.scene_extent(np.asarray(mesh.positions))
        znear = min(0.05, max(extent * 1e-4, 1e-4))
        # zfar is optional in glTF 2.0, but the viewer of Castle Game Engine
        # 7.0-alpha.2 (view3dscene 4.2) rejects a perspective camera without it
        pts = np.asarray(mesh.positions, np.float64).reshape(-1, 3)
        far = (
            float(np.max(np.linalg.norm(pts - np.asarray(cam.position), axis=1)))
            if len(pts)
            else extent
        )
        zfar = float(f"{max(2.0 * far, 10.0 * extent, 100.0 * znear):.3g}")
        doc["cameras"] = [
            {
                "name": cam.name,
                "type": "perspective",
                "perspective": {
                    "yfov": float(cam.yfov_rad),
                    "aspectRatio": float(cam.aspect),
                    "znear": znear,
                    "zfar": zfar,
                },
            }
        ]
        nodes.insert(
            0,
            {
                "name": cam.name,
                "camera": 0,
                "translation": [float(x) for x in cam.position],
                "rotation": [float(x) for x in q],
            },
        )
    if nodes:
        doc["scenes"][0]["nodes"] = list(range(len(nodes)))
    else:  # glTF arrays may not be empty
        del doc["nodes"], doc["scenes"][0]["nodes"]
    if meshes:
        doc["meshes"] = meshes
    if accessors:
        doc["accessors"] = accessors
    doc["materials"] = materials
    doc["textures"] = textures
    doc["images"] = images
    doc["samplers"] = [
        {
            "magFilter": LINEAR,
            "minFilter": LINEAR_MIPMAP_LINEAR,
            "wrapS": CLAMP_TO_EDGE,
            "wrapT": CLAMP_TO_EDGE,
        }
    ]
    if not materials:
        for k in ("materials", "textures", "images", "samplers"):
            del doc[k]
    if b.size:
        doc["buffers"] = [{"byteLength": b.size + (-b.size) % 4}]
        doc["bufferViews"] = b.views
    js = json.dumps(doc, separators=(",", ":"), allow_nan=False).encode("utf-8")
    js += b" " * ((-len(js)) % 4)
    bin_data = b"".join(b.parts)
    bin_data += b"\0" * ((-len(bin_data)) % 4)
    total = 12 + 8 + len(js) + (8 + len(bin_data) if bin_data else 0)
    with C.atomic_output(path) as f:
        f.write(struct.pack("<4sII", b"glTF", 2, total))
        f.write(struct.pack("<I4s", len(js), b"JSON"))
        f.write(js)
        if bin_data:
            f.write(struct.pack("<I4s", len(bin_data), b"BIN\0"))
            f.write(bin_data)
    return [path]
