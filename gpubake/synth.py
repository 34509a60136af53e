"""Writing synthetic input scenes (for tests, benchmarks and generated large scenes).

``SceneSpec`` is a plain description; :func:`write_scene` turns it into a
``.glb`` or a ``.gltf`` (external or data-URI buffers) that follows
SCENE_FORMAT.md exactly.
"""

from __future__ import annotations

import base64
import json
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


@dataclass
class MeshSpec:
    positions: np.ndarray  # (V, 3) float
    indices: np.ndarray | None  # (T, 3) int or None (non-indexed)
    e_pos: np.ndarray  # (V, 3)
    e_neg: np.ndarray | None = None
    uv0: np.ndarray | None = None
    uv1: np.ndarray | None = None
    normals: np.ndarray | None = None
    material: int | None = 0
    name: str = "mesh"
    matrix: np.ndarray | None = None  # node transform, (4, 4) row-major (applied as M @ p)
    translation: tuple[float, float, float] | None = None


@dataclass
class MaterialSpec:
    name: str = "mat"
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    kd: float | None = 0.8
    ktd: float | None = None
    self_luminance: tuple[float, float, float] | None = None
    texture: int | None = None
    double_sided: bool = True


@dataclass
class TextureSpec:
    pixels: np.ndarray | None = None  # (H, W, 3) uint8 sRGB or float32 linear
    wrap_s: int = 10497
    wrap_t: int = 10497
    fmt: str = "png"  # png / jpg / exr / hdr
    data: bytes | None = None  # an encoded image (format ``fmt``), embedded as it is


@dataclass
class SceneSpec:
    meshes: list[MeshSpec]
    materials: list[MaterialSpec] = field(default_factory=lambda: [MaterialSpec()])
    textures: list[TextureSpec] = field(default_factory=list)
    camera: dict | None = None  # {"position","target","up","yfov"} -> glTF camera node
    generator: str = "gpubake.synth"  # asset.generator


_MIME = {"png": "image/png", "jpg": "image/jpeg", "jpeg": "image/jpeg", "exr": "image/x-exr",
         "hdr": "image/vnd.radiance"}


def encode_image(tex: TextureSpec) -> bytes:
    import os
    import tempfile

    from .exchange.images import write_image

    if tex.data is not None:
        return tex.data

    fd, tmp = tempfile.mkstemp(suffix="." + tex.fmt)
    os.close(fd)
    try:
        write_image(tmp, tex.pixels)
        return Path(tmp).read_bytes()
    finally:
        os.unlink(tmp)


def _look_rotation(position, target, up) -> list[float]:
    f = np.asarray(target, float) - np.asarray(position, float)
    f /= np.linalg.norm(f)
    r = np.cross(f, np.asarray(up, float))
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    m = np.stack([r, u, -f], axis=1)  # camera looks down -Z, +Y up
    t = np.trace(m)
    if t > 0:
        s = 0.5 / np.sqrt(t + 1)
        q = [(m[2, 1] - m[1, 2]) * s, (m[0, 2] - m[2, 0]) * s, (m[1, 0] - m[0, 1]) * s, 0.25 / s]
    else:
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2 * np.sqrt(1 + m[i, i] - m[j, j] - m[k, k])
        q = [0.0, 0.0, 0.0, (m[k, j] - m[j, k]) / s]
        q[i] = 0.25 * s
        q[j] = (m[j, i] + m[i, j]) / s
        q[k] = (m[k, i] + m[i, k]) / s
    return [float(v) for v in q]


def build_gltf(spec: SceneSpec) -> tuple[dict, bytes]:
    """The glTF JSON and its single binary buffer."""
    blob = bytearray()
    views, accessors = [], []

    def add(arr: np.ndarray, kind: str, target: int | None = None) -> int:
        arr = np.ascontiguousarray(arr)
        while len(blob) % 4:
            blob.append(0)
        off = len(blob)
        blob.extend(arr.tobytes())
        view = {"buffer": 0, "byteOffset": off, "byteLength": arr.nbytes}
        if target:
            view["target"] = target
        views.append(view)
        ctype = {np.dtype(np.float32): 5126, np.dtype(np.uint32): 5125,
                 np.dtype(np.uint16): 5123}[arr.dtype]
        acc = {"bufferView": len(views) - 1, "componentType": ctype,
               "count": int(arr.shape[0]), "type": kind}
        if kind == "VEC3" and ctype == 5126:
            acc["min"] = arr.min(axis=0).tolist() if arr.size else [0, 0, 0]
            acc["max"] = arr.max(axis=0).tolist() if arr.size else [0, 0, 0]
        accessors.append(acc)
        return len(accessors) - 1

    meshes, nodes = [], []
    for m in spec.meshes:
        attrs = {"POSITION": add(np.asarray(m.positions, np.float32), "VEC3", 34962),
                 "_ILLUMINANCE_POS": add(np.asarray(m.e_pos, np.float32), "VEC3", 34962)}
        if m.e_neg is not None:
            attrs["_ILLUMINANCE_NEG"] = add(np.asarray(m.e_neg, np.float32), "VEC3", 34962)
        if m.normals is not None:
            attrs["NORMAL"] = add(np.asarray(m.normals, np.float32), "VEC3", 34962)
        if m.uv0 is not None:
            attrs["TEXCOORD_0"] = add(np.asarray(m.uv0, np.float32), "VEC2", 34962)
        if m.uv1 is not None:
            attrs["TEXCOORD_1"] = add(np.asarray(m.uv1, np.float32), "VEC2", 34962)
        prim: dict = {"attributes": attrs, "mode": 4}
        if m.indices is not None:
            prim["indices"] = add(np.asarray(m.indices, np.uint32).reshape(-1), "SCALAR", 34963)
        if m.material is not None:
            prim["material"] = m.material
        meshes.append({"name": m.name, "primitives": [prim]})
        node: dict = {"name": m.name, "mesh": len(meshes) - 1}
        if m.matrix is not None:
            node["matrix"] = np.asarray(m.matrix, float).T.reshape(-1).tolist()
        if m.translation is not None:
            node["translation"] = list(m.translation)
        nodes.append(node)
    mats = []
    for mt in spec.materials:
        pbr: dict = {"baseColorFactor": [*mt.color, 1.0], "metallicFactor": 0.0}
        if mt.texture is not None:
            pbr["baseColorTexture"] = {"index": mt.texture, "texCoord": 0}
        extras = {}
        if mt.kd is not None:
            extras["kd"] = mt.kd
        if mt.ktd is not None:
            extras["ktd"] = mt.ktd
        if mt.self_luminance is not None:
            extras["self_luminance"] = list(mt.self_luminance)
        mats.append({"name": mt.name, "pbrMetallicRoughness": pbr,
                     "doubleSided": mt.double_sided, "extras": extras})
    doc: dict = {"asset": {"version": "2.0", "generator": spec.generator},
                 "scene": 0, "scenes": [{"nodes": list(range(len(nodes)))}],
                 "nodes": nodes, "meshes": meshes, "materials": mats}
    if spec.textures:
        images, samplers, textures = [], [], []
        for i, t in enumerate(spec.textures):
            data = np.frombuffer(encode_image(t), np.uint8)
            while len(blob) % 4:
                blob.append(0)
            off = len(blob)
            blob.extend(data.tobytes())
            views.append({"buffer": 0, "byteOffset": off, "byteLength": int(data.size)})
            images.append({"bufferView": len(views) - 1,
                           "mimeType": _MIME.get(t.fmt.lower(), "image/x-exr")})
            samplers.append({"wrapS": t.wrap_s, "wrapT": t.wrap_t})
            textures.append({"source": i, "sampler": i})
        doc.update(images=images, samplers=samplers, textures=textures)
    if spec.camera:
        c = spec.camera
        doc["cameras"] = [{"type": "perspective", "perspective": {
            "yfov": c.get("yfov", 0.9), "aspectRatio": c.get("aspect", 4 / 3),
            "znear": 0.05, "zfar": 1000.0}}]
        nodes.append({"name": "camera", "camera": 0, "translation": list(c["position"]),
                      "rotation": _look_rotation(c["position"], c["target"],
                                                 c.get("up", (0, 0, 1)))})
        doc["scenes"][0]["nodes"].append(len(nodes) - 1)
    while len(blob) % 4:
        blob.append(0)
    doc["bufferViews"] = views
    doc["accessors"] = accessors
    doc["buffers"] = [{"byteLength": len(blob)}]
    return doc, bytes(blob)


def glb_bytes(doc: dict, blob: bytes) -> bytes:
    j = json.dumps(doc, separators=(",", ":")).encode()
    j += b" " * ((4 - len(j) % 4) % 4)
    total = 12 + 8 + len(j) + 8 + len(blob)
    return (struct.pack("<4sII", b"glTF", 2, total) + struct.pack("<II", len(j), 0x4E4F534A) + j
            + struct.pack("<II", len(blob), 0x004E4942) + blob)


def write_scene(path: str | Path, spec: SceneSpec, buffers: str = "external") -> Path:
    """Write ``spec`` as .glb (by suffix) or .gltf with ``buffers`` 'external' or 'datauri'."""
    path = Path(path)
    doc, blob = build_gltf(spec)
    if path.suffix == ".glb":
        path.write_bytes(glb_bytes(doc, blob))
        return path
    if buffers == "datauri":
        doc["buffers"][0]["uri"] = ("data:application/octet-stream;base64,"
                                    + base64.b64encode(blob).decode())
    else:
        bin_name = path.with_suffix(".bin").name
        (path.parent / bin_name).write_bytes(blob)
        doc["buffers"][0]["uri"] = bin_name
    path.write_text(json.dumps(doc, indent=1))
    return path


def quad_grid(nx: int, ny: int, size=(1.0, 1.0), origin=(0.0, 0.0, 0.0)) -> tuple[np.ndarray,
                                                                                  np.ndarray]:
    """A flat grid in the z = origin plane facing +z: (positions (V,3), indices (T,3))."""
    xs = np.linspace(0, size[0], nx + 1)
    ys = np.linspace(0, size[1], ny + 1)
    X, Y = np.meshgrid(xs, ys)
    pos = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], axis=1) + np.asarray(origin, float)
    i = np.arange((nx + 1) * (ny + 1)).reshape(ny + 1, nx + 1)
    a, b, c, d = i[:-1, :-1].ravel(), i[:-1, 1:].ravel(), i[1:, 1:].ravel(), i[1:, :-1].ravel()
    tri = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return pos, tri
