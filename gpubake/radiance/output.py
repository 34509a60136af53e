"""Writing the lit scene: the input's glTF JSON with the new ``_ILLUMINANCE_POS`` /
``_ILLUMINANCE_NEG`` accessors, and its binary chunk extended with their data.

Everything else stays as it was wherever it can: the JSON is the input's (re-serialised:
the same values), and the input's binary chunk comes first, byte for byte, so every
existing bufferView keeps its offset. What has to change, changes only where needed:

* a ``.gltf`` input (or a GLB with further buffers) has its buffers packed into the one
  GLB binary chunk, bufferViews moved by their buffer's new offset; images in external
  files are embedded (a .glb elsewhere could not reach them);
* a primitive whose vertices were split (faces of different orientation sharing a
  vertex) gets new accessors for all its attributes and indices, the duplicated rows
  copied byte for byte (the old accessors stay, unused);
* a mesh drawn by several nodes is copied per extra node (one illuminance per
  instance), the node pointing to its copy;
* a stale ``_ILLUMINANCE_NEG`` of a one-sided, non-transmissive material is dropped.

The GLB container is :func:`gpubake.synth.glb_bytes`, the project's one GLB writer of
input scenes.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np

from ..synth import glb_bytes
from .scene import LightScene, Samples, raw_rows

ARRAY_BUFFER = 34962
ELEMENT_ARRAY_BUFFER = 34963
_IMAGE_MAGIC = {b"\x89PNG\r\n\x1a\n": "image/png", b"\xff\xd8\xff": "image/jpeg"}


@dataclass
class PrimResult:
    samples: Samples
    e_pos: np.ndarray  # (V', 3) float32, lux
    e_neg: np.ndarray | None  # (V', 3) float32 or None (one-sided)


class _Blob:
    def __init__(self, start: bytes) -> None:
        self.data = bytearray(start)

    def align(self, n: int = 4) -> None:
        while len(self.data) % n:
            self.data.append(0)

    def add(self, raw: bytes, views: list, target: int | None) -> int:
        self.align(4)
        view = {"buffer": 0, "byteOffset": len(self.data), "byteLength": len(raw)}
        if target is not None:
            view["target"] = target
        self.data.extend(raw)
        views.append(view)
        return len(views) - 1


def _mime(data: bytes, uri: str) -> str:
    for magic, mime in _IMAGE_MAGIC.items():
        if data.startswith(magic):
            return mime
    ext = uri.rsplit(".", 1)[-1].lower() if "." in uri else ""
    return {"exr": "image/x-exr", "hdr": "image/vnd.radiance"}.get(ext, "application/octet-stream")


def lit_document(scene: LightScene, results: dict[int, PrimResult]) -> tuple[dict, bytes, dict]:
    """(JSON, binary chunk, notes) of the lit scene; ``results`` by index into
    ``scene.prims``."""
    c = scene.doc
    doc = copy.deepcopy(c.json)
    views = doc.setdefault("bufferViews", [])
    accessors = doc.setdefault("accessors", [])
    buffers = doc.get("buffers") or []
    notes = {"buffers_packed": 0, "images_embedded": 0, "meshes_copied": 0,
             "primitives_rewritten": 0}
    # the binary chunk: the GLB's own first, then every other buffer
    glb_bin = c.bin is not None and buffers and "uri" not in buffers[0]
    blob = _Blob(c.bin if glb_bin else b"")
    base: dict[int, int] = {0: 0} if glb_bin else {}
    for bi in range(len(buffers)):
        if bi in base:
            continue
        blob.align(8)
        base[bi] = len(blob.data)
        blob.data.extend(c.buffer(bi, f"buffer {bi}"))
        notes["buffers_packed"] += 1
    if notes["buffers_packed"]:
        for v in views:
            if isinstance(v, dict) and v.get("buffer", 0) in base:
                v["byteOffset"] = int(v.get("byteOffset", 0)) + base[v.get("buffer", 0)]
                v["buffer"] = 0
    for ii, img in enumerate(doc.get("images") or []):
        uri = img.get("uri") if isinstance(img, dict) else None
        if isinstance(uri, str) and not uri.startswith("data:"):
            data = c.uri_bytes(uri, f"image {ii}")
            img.pop("uri")
            img["bufferView"] = blob.add(data, views, None)
            img["mimeType"] = img.get("mimeType") or _mime(data, uri)
            img.setdefault("name", uri.rsplit("/", 1)[-1])
            notes["images_embedded"] += 1

    def add_accessor(arr: np.ndarray, kind: str, ctype: int, target: int) -> int:
        views_i = blob.add(np.ascontiguousarray(arr).tobytes(), views, target)
        accessors.append({"bufferView": views_i, "componentType": ctype,
                          "count": int(arr.shape[0]), "type": kind})
        return len(accessors) - 1

    def copy_rows(acc_index: int, src: np.ndarray, where: str) -> int:
        rows, acc = raw_rows(c, acc_index, where)
        new = {k: v for k, v in acc.items() if k in ("componentType", "type", "normalized",
                                                    "min", "max", "name")}
        new["bufferView"] = blob.add(rows[src].tobytes(), views, ARRAY_BUFFER)
        new["count"] = int(src.size)
        accessors.append(new)
        return len(accessors) - 1

    # one mesh per node instance: a mesh drawn by several nodes is copied
    nodes = doc.get("nodes") or []
    meshes = doc.get("meshes") or []
    mesh_of_node: dict[int, int] = {}
    owner: dict[int, int] = {}
    for k, p in enumerate(scene.prims):
        if k not in results or p.node in mesh_of_node:
            continue
        if p.mesh not in owner:
            owner[p.mesh] = p.node
            mesh_of_node[p.node] = p.mesh
        else:
            meshes.append(copy.deepcopy(c.json["meshes"][p.mesh]))
            mesh_of_node[p.node] = len(meshes) - 1
            nodes[p.node]["mesh"] = len(meshes) - 1
            notes["meshes_copied"] += 1
    for k, p in enumerate(scene.prims):
        if k not in results:
            continue
        r = results[k]
        pj = meshes[mesh_of_node[p.node]]["primitives"][p.prim]
        attrs = pj["attributes"]
        where = f"mesh {p.mesh}, primitive {p.prim}"
        s = r.samples
        if s.split:
            for name in [n for n in attrs if not n.startswith("_ILLUMINANCE")]:
                attrs[name] = copy_rows(attrs[name], s.src, f"{where}, attribute {name}")
            for ti, target in enumerate(pj.get("targets") or []):
                for name in list(target):
                    target[name] = copy_rows(target[name], s.src,
                                             f"{where}, target {ti} {name}")
            idx = s.tri.reshape(-1)
            if s.src.size < 65535:
                pj["indices"] = add_accessor(idx.astype(np.uint16), "SCALAR", 5123,
                                             ELEMENT_ARRAY_BUFFER)
            else:
                pj["indices"] = add_accessor(idx.astype(np.uint32), "SCALAR", 5125,
                                             ELEMENT_ARRAY_BUFFER)
            notes["primitives_rewritten"] += 1
        attrs["_ILLUMINANCE_POS"] = add_accessor(r.e_pos.astype(np.float32), "VEC3", 5126,
                                                 ARRAY_BUFFER)
        if r.e_neg is not None:
            attrs["_ILLUMINANCE_NEG"] = add_accessor(r.e_neg.astype(np.float32), "VEC3", 5126,
                                                     ARRAY_BUFFER)
        else:
            attrs.pop("_ILLUMINANCE_NEG", None)
    blob.align(4)
    if buffers:
        first = {k: v for k, v in buffers[0].items() if k not in ("uri", "byteLength")}
        doc["buffers"] = [{**first, "byteLength": len(blob.data)}]
    else:
        doc["buffers"] = [{"byteLength": len(blob.data)}]
    return doc, bytes(blob.data), notes


def lit_glb(scene: LightScene, results: dict[int, PrimResult]) -> tuple[bytes, dict]:
    doc, blob, notes = lit_document(scene, results)
    return glb_bytes(doc, blob), notes


def with_point_lights(scene: LightScene, lights: list[tuple[str, np.ndarray, float]]) -> bytes:
    """The scene as a GLB with KHR_lights_punctual point lights added (name, world
    position, intensity in cd): new root nodes, the rest as it was (buffers packed
    like :func:`lit_document` packs them)."""
    doc, blob, _ = lit_document(scene, {})
    ext = doc.setdefault("extensions", {}).setdefault("KHR_lights_punctual", {})
    defs = ext.setdefault("lights", [])
    used = doc.setdefault("extensionsUsed", [])
    if "KHR_lights_punctual" not in used:
        used.append("KHR_lights_punctual")
    nodes = doc.setdefault("nodes", [])
    sc = doc["scenes"][doc.get("scene", 0)] if doc.get("scenes") else None
    for name, pos, intensity in lights:
        defs.append({"name": name, "type": "point", "intensity": float(intensity),
                     "color": [1.0, 1.0, 1.0]})
        nodes.append({"name": name, "translation": [float(v) for v in pos],
                      "extensions": {"KHR_lights_punctual": {"light": len(defs) - 1}}})
        if sc is not None:
            sc.setdefault("nodes", []).append(len(nodes) - 1)
    return glb_bytes(doc, blob)
