"""glTF 2.0 scene loader (.glb and .gltf) with validation before any work.

Reads the glTF JSON and binary buffers directly (trimesh reads neither
TEXCOORD_1 nor material ``extras``), flattens node transforms to world space,
and returns a :class:`gpubake.stages.Scene`. Every problem raises a
:class:`gpubake.errors.GpubakeError` subclass whose message names the file,
the mesh (name and index), the attribute and the first bad element.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import (
    GpubakeError,
    SceneDataError,
    SceneFileError,
    SceneReferenceError,
    plain,
)
from ..stages import (
    CLAMP_TO_EDGE,
    MIRRORED_REPEAT,
    REPEAT,
    Camera,
    Material,
    MeshInfo,
    Scene,
    Texture,
)
from ..threads import ordered_map
from .container import Container, count_paths, read_container, scene_roots
from .images import decode_image

_COMPONENT = {
    5120: (np.int8, 1),
    5121: (np.uint8, 1),
    5122: (np.int16, 2),
    5123: (np.uint16, 2),
    5125: (np.uint32, 4),
    5126: (np.float32, 4),
}
_NCOMP = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_NORM_DIV = {5120: 127.0, 5121: 255.0, 5122: 32767.0, 5123: 65535.0}
MAX_NODE_INSTANCES = 1_000_000  # node visits when flattening (a shared node counts per parent)


_Doc = Container  # the read document (container.py: GLB/JSON, URIs, buffers)

#: glTF extensions the loader reads: a file that requires one of them loads
SUPPORTED_EXTENSIONS = ("KHR_mesh_quantization", "KHR_texture_transform")
#: material extensions whose effect the scene format defines otherwise (SCENE_FORMAT.md:
#: kd, ktd and the self-luminance come from a material's extras; lights are in the
#: illuminance): a file that requires one loads, and the extension's values are not used
SHADING_EXTENSIONS = (
    "KHR_lights_punctual", "KHR_materials_anisotropy", "KHR_materials_clearcoat",
    "KHR_materials_dispersion", "KHR_materials_emissive_strength", "KHR_materials_ior",
    "KHR_materials_iridescence", "KHR_materials_sheen", "KHR_materials_specular",
    "KHR_materials_transmission", "KHR_materials_unlit", "KHR_materials_volume")
#: what to do about an extension the loader refuses
_EXTENSION_HINTS = {
    "KHR_draco_mesh_compression": "compressed meshes: export without mesh compression",
    "EXT_meshopt_compression": "compressed buffers: export without compression (gltfpack "
                               "without -c)",
    "KHR_meshopt_compression": "compressed buffers: export without compression",
    "KHR_texture_basisu": "KTX2 textures: export PNG or JPEG textures",
    "EXT_texture_webp": "WebP textures: export PNG or JPEG textures",
    "EXT_texture_avif": "AVIF textures: export PNG or JPEG textures",
    "EXT_mesh_gpu_instancing": "instanced meshes: one illuminance attribute cannot light "
                               "every instance; export the instances as meshes of their own",
    "KHR_materials_pbrSpecularGlossiness": "specular-glossiness materials: export "
                                           "metallic-roughness materials",
    "KHR_materials_variants": "material variants: export one variant",
}


def check_extensions(doc: _Doc) -> None:
    """A file whose ``extensionsRequired`` names an extension the loader does not read
    cannot be loaded correctly (glTF 2.0: a loader must then refuse it):
    :class:`SceneFileError` naming each such extension and what to export instead. Also
    instanced nodes (EXT_mesh_gpu_instancing, required or not): ignoring the extension
    would drop every instance but one."""
    req = doc.json.get("extensionsRequired", [])
    if not isinstance(req, list) or not all(isinstance(e, str) for e in req):
        raise SceneFileError(f"{doc.path}: extensionsRequired must be a list of names, got "
                             f"{plain(req)} (corrupt glTF)")
    bad = [e for e in dict.fromkeys(req) if e not in SUPPORTED_EXTENSIONS + SHADING_EXTENSIONS]
    if bad:
        named = "; ".join(f"{e} ({_EXTENSION_HINTS[e]})" if e in _EXTENSION_HINTS else e
                          for e in bad)
        raise SceneFileError(f"{doc.path}: the file requires glTF extension(s) gpubake does "
                             f"not read: {named}")
    for ni, node in enumerate(doc.json.get("nodes", [])):
        ext = node.get("extensions") if isinstance(node, dict) else None
        if isinstance(ext, dict) and "EXT_mesh_gpu_instancing" in ext:
            raise SceneFileError(
                f"{doc.path}: node {ni} ({node.get('name', '')!r}) uses "
                f"EXT_mesh_gpu_instancing ({_EXTENSION_HINTS['EXT_mesh_gpu_instancing']})")


def texture_transform(path: str, where: str, info: dict) -> np.ndarray | None:
    """The 2 x 3 matrix of a textureInfo's KHR_texture_transform (glTF: T R S, applied
    to the texture coordinates), or None. Its ``texCoord`` must be 0 like the
    textureInfo's own."""
    ext = info.get("extensions")
    xf = ext.get("KHR_texture_transform") if isinstance(ext, dict) else None
    if xf is None:
        return None
    label = f"{path}: {where}: baseColorTexture KHR_texture_transform"
    if not isinstance(xf, dict):
        raise SceneDataError(f"{label} must be an object")

    def numbers(key: str, default: list[float], n: int) -> list[float]:
        v = xf.get(key, default)
        v = [v] if n == 1 and not isinstance(v, list) else v
        if not (isinstance(v, list) and len(v) == n and all(
                isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
                for x in v)):
            raise SceneDataError(f"{label}: {key} must be {n} finite number(s), got "
                                 f"{plain(xf.get(key))}")
        return [float(x) for x in v]

    (ox, oy), (sx, sy) = numbers("offset", [0, 0], 2), numbers("scale", [1, 1], 2)
    (r,) = numbers("rotation", [0], 1)
    if int(xf.get("texCoord", 0)) != 0:
        raise SceneDataError(f"{label}: texCoord must be 0 (TEXCOORD_0)")
    c, sn = math.cos(r), math.sin(r)
    # T R S as Khronos' glTF-Sample-Viewer applies it, the rotation's rows (cos, sin),
    # (-sin, cos) (three.js turns the same way): u' = c sx u + s sy v + ox,
    # v' = -s sx u + c sy v + oy
    return np.array([[c * sx, sn * sy, ox], [-sn * sx, c * sy, oy]], np.float64)


def normal_matrix(m: np.ndarray) -> np.ndarray:
    """3 x 3 matrix taking a node's local normals to world directions (inverse
    transpose of its linear part); for a singular one (a node scaled to 0, how some
    tools hide objects) the cofactor matrix, which has the same directions where it
    has any."""
    a = m[:3, :3]
    if np.linalg.det(a) != 0:
        return np.linalg.inv(a).T
    return np.array([np.cross(a[1], a[2]), np.cross(a[2], a[0]), np.cross(a[0], a[1])])



def node_primitives(doc, walked):
    """Every primitive the walked nodes draw, in walk order: (node index, world matrix,
    mesh index, mesh name, primitive index, primitive, "mesh 'NAME' (index I), primitive
    P" for messages). The one loop over placed primitives (the loader's and the
    Radiance lighting's)."""
    for ni, m in walked:
        node = doc.json["nodes"][ni]
        if "mesh" not in node:
            continue
        mesh_i = node["mesh"]
        mesh = doc.get("meshes", mesh_i, f"node {ni}")
        if "skin" in node:
            raise SceneDataError(
                f"{doc.path}: node {ni} ({node.get('name', '')!r}): a skinned mesh (its "
                "joints place it, not its node): apply the armature's pose in the exporting "
                "tool and export the mesh without its skin")
        mname = str(mesh.get("name", f"mesh{mesh_i}"))
        for pi, prim in enumerate(mesh.get("primitives", [])):
            yield ni, m, mesh_i, mname, pi, prim, f"mesh {mname!r} (index {mesh_i}), primitive {pi}"


def read_indices(doc, prim: dict, where: str) -> np.ndarray | None:
    """A primitive's indices as int64 (None when it has none: non-indexed)."""
    if "indices" not in prim:
        return None
    idx = _accessor(doc, prim["indices"], f"{where}, indices")
    if idx.shape[1] != 1 or idx.dtype.kind not in "ui":
        raise SceneDataError(f"{doc.path}: {where}: indices must be unsigned SCALAR")
    return idx[:, 0].astype(np.int64)


def _accessor(doc: _Doc, index: Any, where: str) -> np.ndarray:
    acc = doc.get("accessors", index, where)
    ctype = acc.get("componentType")
    if ctype not in _COMPONENT:
        raise SceneDataError(f"{doc.path}: {where}: accessor {index} componentType {ctype!r}")
    dtype, csize = _COMPONENT[ctype]
    ncomp = _NCOMP.get(acc.get("type"), 0)
    if ncomp == 0:
        raise SceneDataError(f"{doc.path}: {where}: accessor {index} type {acc.get('type')!r}")
    count = acc.get("count", 0)
    aoff = acc.get("byteOffset", 0)
    for key, v in (("count", count), ("byteOffset", aoff)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise SceneFileError(f"{doc.path}: {where}: accessor {index}: {key} must be a "
                                 f"whole number >= 0, got {plain(v)} (corrupt glTF)")
    if "sparse" in acc:
        raise SceneDataError(f"{doc.path}: {where}: accessor {index}: sparse accessors are "
                             "not supported")
    if "bufferView" not in acc:
        out = np.zeros((count, ncomp), dtype=dtype)
    else:
        data, off, length, stride = doc.buffer_view(acc["bufferView"], where)
        elem = csize * ncomp
        stride = int(stride) if stride else elem
        if stride < elem:
            raise SceneFileError(f"{doc.path}: {where}: accessor {index}: byteStride {stride} "
                                 f"is smaller than its element ({elem} bytes; corrupt glTF)")
        need = (count - 1) * stride + elem if count else 0
        if aoff + need > length:
            raise SceneFileError(
                f"{doc.path}: {where}: accessor {index} ({count} x {acc.get('type')}) runs past "
                "the end of its bufferView (truncated or corrupt file)")
        off += aoff
        if stride == elem:
            out = np.frombuffer(data, dtype=dtype, count=count * ncomp, offset=off)
            out = out.reshape(count, ncomp)
        else:
            raw = np.frombuffer(data, dtype=np.uint8, count=need, offset=off)
            rows = np.lib.stride_tricks.as_strided(raw, shape=(count, elem), strides=(stride, 1))
            out = np.ascontiguousarray(rows).view(dtype).reshape(count, ncomp)
    if acc.get("normalized") and ctype in _NORM_DIV:
        out = np.maximum(out.astype(np.float64) / _NORM_DIV[ctype], -1.0)
    return out


def _morph(doc: _Doc, node: dict, prim: dict, data: dict[str, np.ndarray], where: str) -> None:
    """Morph targets at their default weights (the node's ``weights``, else the mesh's):
    each attribute the targets displace becomes base + sum of weight x displacement, in
    place in ``data`` (glTF 2.0, as a viewer shows the file)."""
    targets = prim.get("targets")
    if not targets:
        return
    mesh = doc.json["meshes"][node["mesh"]]
    weights = node.get("weights", mesh.get("weights", []))
    if not isinstance(weights, list) or not isinstance(targets, list):
        raise SceneDataError(f"{doc.path}: {where}: morph targets and weights must be lists")
    for k, target in enumerate(targets):
        w = weights[k] if k < len(weights) else 0.0
        if isinstance(w, bool) or not isinstance(w, (int, float)) or not math.isfinite(w):
            raise SceneDataError(f"{doc.path}: {where}: morph weight {k} must be a finite "
                                 f"number, got {plain(w)}")
        if w == 0 or not isinstance(target, dict):
            continue
        for name, acc in target.items():
            if name not in data:
                continue
            d = _accessor(doc, acc, f"{where}, morph target {k}, {name}").astype(np.float64)
            if d.shape != data[name].shape:
                raise SceneDataError(f"{doc.path}: {where}: morph target {k}: {name} has "
                                     f"shape {d.shape}, the attribute {data[name].shape}")
            check_finite(str(doc.path), where, f"morph target {k} {name}", d)
            data[name] = data[name] + w * d
    for name in ("_ILLUMINANCE_POS", "_ILLUMINANCE_NEG"):
        if name in data:
            check_illuminance(str(doc.path), where, name, data[name])


def _node_numbers(node: dict, key: str, default: list[float], n: int, label: str
                  ) -> np.ndarray:
    """A node's ``matrix`` / ``translation`` / ``rotation`` / ``scale``: n numbers."""
    v = node.get(key, default)
    if not (isinstance(v, list) and len(v) == n and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)):
        raise SceneDataError(f"{label}: {key} must be {n} numbers, got {plain(v)}")
    return np.array(v, dtype=np.float64)


def _node_matrix(node: dict, label: str = "node") -> np.ndarray:
    if "matrix" in node:
        return _node_numbers(node, "matrix", [], 16, label).reshape(4, 4).T
    t = _node_numbers(node, "translation", [0, 0, 0], 3, label)
    x, y, z, w = _node_numbers(node, "rotation", [0, 0, 0, 1], 4, label)
    q = math.sqrt(x * x + y * y + z * z + w * w)
    if not 0 < q < math.inf:
        raise SceneDataError(f"{label}: rotation must be a unit quaternion, got "
                             f"{plain(node.get('rotation'))}")
    if abs(q - 1.0) > 1e-6:  # glTF requires unit quaternions: the rotation it means
        x, y, z, w = x / q, y / q, z / q, w / q  # (one of length 2 would also scale by 4)
    s = _node_numbers(node, "scale", [1, 1, 1], 3, label)
    r = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])
    m = np.eye(4)
    m[:3, :3] = r * s[None, :]
    m[:3, 3] = t
    return m


def _walk_nodes(doc: _Doc) -> list[tuple[int, np.ndarray]]:
    """(node index, world matrix) of every node instance, depth first in file order.

    The instances are counted first (container.count_paths, the preflight's walk):
    a cycle or more than MAX_NODE_INSTANCES instances fails before any is walked.
    """
    roots = scene_roots(doc, strict=True)
    counts = count_paths(doc, roots)
    if counts.cycle is not None:
        raise SceneDataError(f"{doc.path}: node {counts.cycle[0]} is its own ancestor (cycle)")
    if counts.instances > MAX_NODE_INSTANCES:
        raise SceneDataError(
            f"{doc.path}: the node graph instances {counts.instances:,} nodes, more than "
            f"{MAX_NODE_INSTANCES:,} (nodes shared by many parents multiply); flatten the "
            "scene first")
    out: list[tuple[int, np.ndarray]] = []
    stack = [(r, np.eye(4)) for r in reversed(roots)]
    while stack:
        ni, parent = stack.pop()
        node = doc.get("nodes", ni, "scene graph")
        m = parent @ _node_matrix(node, f"{doc.path}: node {ni} ({node.get('name', '')!r})")
        if not np.all(np.isfinite(m)):
            raise SceneDataError(f"{doc.path}: node {ni} ({node.get('name', '')!r}): "
                                 "transform has NaN/Inf")
        out.append((ni, m))
        children = node.get("children", [])
        if not isinstance(children, list):
            raise SceneDataError(f"{doc.path}: node {ni}: children must be a list of node "
                                 f"indices, got {plain(children)}")
        for c in reversed(children):
            stack.append((c, m))
    return out


def _first_bad(arr: np.ndarray, bad: np.ndarray, row: str = "element") -> str:
    idx = np.argwhere(bad)[0]
    r = int(idx[0])
    comp = int(idx[1]) if idx.size > 1 else 0
    return f"{row} {r} (component {comp}, value {plain(arr[tuple(idx)])})"


def check_finite(path: str, where: str, attr: str, arr: np.ndarray, row: str = "element") -> None:
    """NaN/Inf in a float attribute: :class:`SceneDataError` naming the first bad element."""
    if arr.dtype.kind == "f":
        bad = ~np.isfinite(arr)
        if bad.any():
            raise SceneDataError(f"{path}: {where}: attribute {attr}: NaN/Inf at "
                                 + _first_bad(arr, bad, row))


#: Largest illuminance (lux) and self-luminance (cd/m^2) accepted: 1e9 beyond the sun's
#: disc, and luminance sums of such values stay far below float32's 3.4e38.
MAX_PHOTOMETRIC = 1e18


def check_illuminance(path: str, where: str, attr: str, arr: np.ndarray,
                      row: str = "element") -> None:
    """Negative or overflowing illuminance: :class:`SceneDataError` naming the first."""
    bad = arr < 0
    if bad.any():
        raise SceneDataError(f"{path}: {where}: attribute {attr}: negative illuminance at "
                             + _first_bad(arr, bad, row))
    big = arr > MAX_PHOTOMETRIC
    if big.any():
        raise SceneDataError(f"{path}: {where}: attribute {attr}: illuminance above "
                             f"{MAX_PHOTOMETRIC:g} lux (float32 luminance would overflow) at "
                             + _first_bad(arr, big, row))


def check_number(path: str, where: str, value: Any, name: str) -> float:
    """A finite, non-negative material number (kd, ktd, a colour or self-luminance
    component)."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) \
            or not math.isfinite(value):
        raise SceneDataError(f"{path}: {where}: {name} must be a finite number, got {value!r}")
    if value < 0:
        raise SceneDataError(f"{path}: {where}: {name} is negative ({plain(value)})")
    return float(value)


def check_self_luminance(path: str, where: str, sl: tuple[float, ...], name: str) -> None:
    if max(sl) > MAX_PHOTOMETRIC:
        raise SceneDataError(f"{path}: {where}: {name} {list(sl)} is above "
                             f"{MAX_PHOTOMETRIC:g} cd/m2 (float32 would overflow)")


def _number(doc: _Doc, where: str, value: Any, name: str) -> float:
    return check_number(str(doc.path), where, value, name)


def _materials(doc: _Doc) -> tuple[list[Material], list[int], list[np.ndarray | None]]:
    """Parse materials; returns materials and, per material, the glTF texture index or -1
    and its base colour texture's KHR_texture_transform (:func:`texture_transform`)."""
    mats = []
    tex_of = []
    uv_xf: list[np.ndarray | None] = []
    for mi, m in enumerate(doc.json.get("materials", [])):
        where = f"material {mi} ({m.get('name', '')!r})"
        pbr = m.get("pbrMetallicRoughness", {})
        cf = pbr.get("baseColorFactor", [1, 1, 1, 1])
        if not isinstance(cf, list) or len(cf) < 3:
            raise SceneDataError(f"{doc.path}: {where}: baseColorFactor must have 4 numbers")
        color = tuple(_number(doc, where, v, "baseColorFactor") for v in cf[:3])
        extras = m.get("extras") or {}
        kd = _number(doc, where, extras.get("kd", 1.0), "extras.kd")
        ktd = _number(doc, where, extras.get("ktd", 0.0), "extras.ktd")
        sl = extras.get("self_luminance", [0.0, 0.0, 0.0])
        if not isinstance(sl, list) or len(sl) != 3:
            raise SceneDataError(f"{doc.path}: {where}: extras.self_luminance must be [r, g, b]")
        sl = tuple(_number(doc, where, v, "extras.self_luminance (negative self-luminance)")
                   for v in sl)
        check_self_luminance(str(doc.path), where, sl, "extras.self_luminance")
        tex = -1
        xf = None
        bct = pbr.get("baseColorTexture")
        if bct is not None:
            tex = bct.get("index")
            t = doc.get("textures", tex, f"{where} baseColorTexture")
            if "source" not in t:
                exts = sorted(t.get("extensions") or {}) if isinstance(t.get("extensions"),
                                                                       dict) else []
                raise SceneReferenceError(
                    f"{doc.path}: {where}: texture {tex} has no image source"
                    + (f" gpubake can read (only {', '.join(exts)}: export PNG or JPEG "
                       "textures)" if exts else ""))
            doc.get("images", t["source"], f"{where} texture {tex}")
            if "sampler" in t:
                doc.get("samplers", t["sampler"], f"{where} texture {tex}")
            if int(bct.get("texCoord", 0)) != 0:
                raise SceneDataError(f"{doc.path}: {where}: baseColorTexture.texCoord must be 0")
            xf = texture_transform(str(doc.path), where, bct)  # applied per primitive
        mats.append(Material(
            name=str(m.get("name", f"material{mi}")), color=color, kd=kd, ktd=ktd,
            self_luminance=sl, texture=None, double_sided=bool(m.get("doubleSided", False))))
        tex_of.append(tex)
        uv_xf.append(xf)
    return mats, tex_of, uv_xf


def _load_texture(doc: _Doc, ti: int) -> Texture:
    t = doc.json["textures"][ti]
    img = doc.json["images"][t["source"]]
    what = f"image {t['source']} (texture {ti})"
    if "uri" in img:
        data = doc.uri_bytes(img["uri"], what)
        hint = os.path.splitext(img["uri"].split("?")[0])[1] if not img["uri"].startswith(
            "data:") else ""
    elif "bufferView" in img:
        buf, off, length, _ = doc.buffer_view(img["bufferView"], what)
        data = buf[off:off + length]
        hint = ""
    else:
        raise SceneReferenceError(f"{doc.path}: {what}: neither uri nor bufferView")
    mime = img.get("mimeType", "")
    ext = {"image/png": ".png", "image/jpeg": ".jpg"}.get(mime, hint or ".png")
    try:
        pixels = decode_image(data, ext)
    except Exception as exc:  # noqa: BLE001
        raise SceneFileError(f"{doc.path}: {what}: cannot decode image: {exc}") from None
    sampler = doc.json.get("samplers", [])[t["sampler"]] if "sampler" in t else {}
    wraps = []
    for key in ("wrapS", "wrapT"):
        w = int(sampler.get(key, REPEAT))
        if w not in (REPEAT, CLAMP_TO_EDGE, MIRRORED_REPEAT):
            raise SceneDataError(f"{doc.path}: texture {ti}: sampler {key} {w} is not a glTF "
                                 "wrap mode")
        wraps.append(w)
    name = img.get("name") or img.get("uri", f"image{t['source']}")
    if str(name).startswith("data:"):
        name = f"image{t['source']}"
    return Texture(name=str(name), pixels=pixels, wrap_s=wraps[0], wrap_t=wraps[1])


def _camera(doc: _Doc, walked: list[tuple[int, np.ndarray]]) -> Camera | None:
    nodes = doc.json.get("nodes", [])
    for ni, m in walked:
        node = nodes[ni]
        if "camera" in node:
            cam = doc.get("cameras", node["camera"], f"node {ni}")
            p = cam.get("perspective")
            if not p:
                continue
            pos = m[:3, 3]
            fwd = -m[:3, 2] / max(np.linalg.norm(m[:3, 2]), 1e-30)
            up = m[:3, 1] / max(np.linalg.norm(m[:3, 1]), 1e-30)
            return Camera(position=tuple(map(float, pos)), target=tuple(map(float, pos + fwd)),
                          up=tuple(map(float, up)),
                          yfov_rad=float(p.get("yfov", 0.8)),
                          aspect=float(p.get("aspectRatio", 4 / 3)),
                          name=str(node.get("name", cam.get("name", "camera"))))
    extra = (doc.json.get("extras") or {}).get("camera")
    if isinstance(extra, dict) and "position" in extra and "target" in extra:
        try:
            w, h = float(extra.get("width", 640)), float(extra.get("height", 480))
            hfov = math.radians(float(extra.get("horizontal_fov_deg",
                                                extra.get("fov_deg", 60))))
            if not (0 < hfov < math.pi and 0 < w < math.inf and 0 < h < math.inf):
                raise ValueError
            yfov = 2 * math.atan(math.tan(hfov / 2) * h / w)
            return Camera(position=tuple(map(float, extra["position"])),
                          target=tuple(map(float, extra["target"])),
                          up=tuple(map(float, extra.get("up", [0, 1, 0]))),  # glTF: +Y up
                          yfov_rad=yfov, aspect=w / h, name="extras.camera",
                          up_default="up" not in extra)
        except (TypeError, ValueError, OverflowError):
            raise SceneDataError(
                f"{doc.path}: extras.camera: position, target and up must be three numbers "
                "each, horizontal_fov_deg in (0, 180), width and height > 0; got "
                f"{plain(extra)}") from None
    return None


#: the vertex attributes a primitive may carry, by their glTF names (the keys of the
#: ``data`` of :func:`check_primitive`)
ATTRIBUTES = ("POSITION", "NORMAL", "TEXCOORD_0", "TEXCOORD_1", "_ILLUMINANCE_POS",
              "_ILLUMINANCE_NEG")
_GLTF_LABELS = {n: n for n in ATTRIBUTES}


def check_attribute(path: str, where: str, name: str, arr: np.ndarray,
                    labels: dict[str, str] = _GLTF_LABELS) -> np.ndarray:
    """One vertex attribute, (V, k), as float64: its component count, NaN/Inf, and for
    the illuminance negative or overflowing values. labels: how messages name it."""
    want = 2 if name.startswith("TEXCOORD") else 3
    if arr.shape[1] != want:
        raise SceneDataError(f"{path}: {where}: attribute {labels[name]} has "
                             f"{arr.shape[1]} components, expected {want}")
    arr = arr.astype(np.float64)
    check_finite(path, where, labels[name], arr)
    if name.startswith("_ILLUMINANCE"):
        check_illuminance(path, where, labels[name], arr)
    return arr


def check_primitive(path: str, where: str, data: dict[str, np.ndarray],
                    idx: np.ndarray | None, labels: dict[str, str] = _GLTF_LABELS
                    ) -> np.ndarray:
    """The triangles (T, 3) int64 of a primitive whose attributes ``data`` (glTF names,
    already through :func:`check_attribute`) all have one element per vertex; ``idx``:
    its flat indices (None: not indexed)."""
    nv = data["POSITION"].shape[0]
    for name, arr in data.items():
        if arr.shape[0] != nv:
            raise SceneDataError(
                f"{path}: {where}: attribute count mismatch: {labels[name]} has "
                f"{arr.shape[0]} elements, {labels['POSITION']} has {nv}")
    if idx is not None:
        bad = (idx < 0) | (idx >= nv)
        if bad.any():
            k = int(np.argmax(bad))
            raise SceneDataError(f"{path}: {where}: indices: index out of range at "
                                 f"element {k} (value {int(idx[k])}, {nv} vertices)")
    else:
        idx = np.arange(nv, dtype=np.int64)
    if idx.size % 3:
        raise SceneDataError(f"{path}: {where}: indices count {idx.size} is not a "
                             "multiple of 3")
    return idx.reshape(-1, 3)


def place_primitive(data: dict[str, np.ndarray], tri: np.ndarray, m: np.ndarray
                    ) -> dict[str, np.ndarray]:
    """A checked primitive in world space (node matrix ``m``) as a triangle soup:
    ``positions``, ``uv0``, ``uv1`` (T, 3, k) float64, ``e_pos``, ``e_neg`` (T, 3, 3)
    float32; corners reordered so that NORMAL (when given) is the positive side."""
    p = data["POSITION"]
    pw = p @ m[:3, :3].T + m[:3, 3]
    flip = np.zeros(tri.shape[0], dtype=bool)
    if np.linalg.det(m[:3, :3]) < 0:
        flip[:] = True  # a mirroring transform reverses the winding
    if "NORMAL" in data:
        nw = data["NORMAL"] @ normal_matrix(m).T
        # corner gathers with np.take (~2-3x faster than fancy indexing); the sums and
        # the cross product written out are np.sum's and np.cross's own arithmetic
        c0, c1, c2 = (np.take(pw, tri[:, k], axis=0) for k in range(3))
        vn = np.take(nw, tri[:, 0], axis=0) + np.take(nw, tri[:, 1], axis=0)
        vn += np.take(nw, tri[:, 2], axis=0)
        gn = _cross(c1 - c0, c2 - c0)
        if flip.any():
            gn = -gn
        # faces whose winding disagrees with the normals are flipped:
        # NORMAL defines the positive side
        flip ^= np.einsum("ij,ij->i", gn, vn) < 0
    tri_o = tri.copy()
    tri_o[flip] = tri[flip][:, [0, 2, 1]]
    t = tri_o.shape[0]
    zeros2 = np.zeros((t, 3, 2))

    def corners(a: np.ndarray) -> np.ndarray:
        return np.take(a, tri_o, axis=0)

    return {
        "positions": corners(pw),
        "uv0": corners(data["TEXCOORD_0"]) if "TEXCOORD_0" in data else zeros2,
        "uv1": corners(data["TEXCOORD_1"]) if "TEXCOORD_1" in data else zeros2,
        "e_pos": corners(data["_ILLUMINANCE_POS"].astype(np.float32, copy=False)),
        "e_neg": (corners(data["_ILLUMINANCE_NEG"].astype(np.float32, copy=False))
                  if "_ILLUMINANCE_NEG" in data else np.zeros((t, 3, 3), np.float32)),
    }


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """np.cross of (N, 3) arrays, written out (the same products and differences)."""
    out = np.empty_like(a)
    np.multiply(a[:, 1], b[:, 2], out=out[:, 0])
    out[:, 0] -= a[:, 2] * b[:, 1]
    np.multiply(a[:, 2], b[:, 0], out=out[:, 1])
    out[:, 1] -= a[:, 0] * b[:, 2]
    np.multiply(a[:, 0], b[:, 1], out=out[:, 2])
    out[:, 2] -= a[:, 1] * b[:, 0]
    return out


def check_camera(path: str, cam: Camera | None) -> None:
    """The scene's viewpoint as the outputs need it, or a :class:`SceneDataError`
    naming it: position, target and up three finite numbers each, the target away from
    the position and the up vector not along the view, a vertical field of view in
    (0, pi) radians and a finite, positive aspect ratio."""
    if cam is None:
        return
    where = f"{path}: camera {str(cam.name)!r}"
    vec = {}
    for name in ("position", "target", "up"):
        try:
            v = np.array(getattr(cam, name), dtype=np.float64)
        except (TypeError, ValueError):
            v = np.zeros(0)
        if v.shape != (3,) or not np.isfinite(v).all():
            raise SceneDataError(f"{where}: {name} must be three finite numbers, got "
                                 f"{plain(getattr(cam, name))}")
        vec[name] = v
    view = vec["target"] - vec["position"]
    if not np.linalg.norm(view) > 0:
        raise SceneDataError(f"{where}: the target is the position (no view direction)")
    across = np.linalg.norm(np.cross(view / np.linalg.norm(view), vec["up"]))
    # an up the file did not give (the scene's up axis, turned with --up z) may lie along
    # the view, as in a plan view: the writers then choose one (camera_frame)
    if not cam.up_default and not across > 1e-9 * max(float(np.linalg.norm(vec["up"])),
                                                       1e-300):
        raise SceneDataError(f"{where}: the up vector is zero or along the view direction")
    for name, ok, want in (("yfov_rad", lambda x: 0 < x < math.pi, "in (0, pi) radians"),
                           ("aspect", lambda x: 0 < x < math.inf, "finite and > 0")):
        value = getattr(cam, name)
        try:
            good = not isinstance(value, bool) and ok(float(value))
        except (TypeError, ValueError):
            good = False
        if not good:
            raise SceneDataError(f"{where}: {name} must be {want}, got {plain(value)}")


def assemble_scene(path: str, pieces: list[dict[str, np.ndarray]], mesh_of: list[int],
                   material_of: list[int], infos: list[MeshInfo] | tuple[MeshInfo, ...],
                   materials: list[Material] | tuple[Material, ...],
                   textures: list[Texture] | tuple[Texture, ...], *,
                   camera: Camera | None = None, skipped: tuple[str, ...] = (),
                   source_files: tuple[str, ...] = (), notes: tuple[str, ...] = ()) -> Scene:
    """The Scene of placed primitives (:func:`place_primitive`): ``pieces[i]`` is drawn
    by mesh ``mesh_of[i]`` with material ``material_of[i]``; counts the degenerate
    triangles."""
    if not pieces:
        raise SceneDataError(f"{path}: the scene has no triangle primitives")
    check_camera(path, camera)
    textured = [materials[mi].textured for mi in material_of]

    def degenerate(k: int) -> tuple[int, int]:
        # piece k's triangles of zero 3-D area (relative to their size) and, when
        # textured, of zero TEXCOORD_0 area
        pos = pieces[k]["positions"]
        e1 = pos[:, 1] - pos[:, 0]
        e2 = pos[:, 2] - pos[:, 0]
        a3 = np.linalg.norm(_cross(e1, e2), axis=1)
        scale = np.maximum(np.linalg.norm(e1, axis=1), np.linalg.norm(e2, axis=1))
        deg3 = int(np.count_nonzero(a3 <= 1e-12 * scale * scale))
        if not textured[k]:
            return deg3, 0
        uv = pieces[k]["uv0"]
        d1 = uv[:, 1] - uv[:, 0]
        d2 = uv[:, 2] - uv[:, 0]
        return deg3, int(np.count_nonzero(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0] == 0))

    counts_deg = list(ordered_map(degenerate, range(len(pieces))))
    deg3 = sum(d for d, _ in counts_deg)
    deg_uv0 = sum(u for _, u in counts_deg)
    positions = np.concatenate([p["positions"] for p in pieces])
    uv0 = np.concatenate([p["uv0"] for p in pieces])
    uv1 = np.concatenate([p["uv1"] for p in pieces])
    counts = [p["positions"].shape[0] for p in pieces]
    mat_arr = np.concatenate([np.full(n, mi, np.int32) for n, mi in zip(counts, material_of)])
    mesh_arr = np.concatenate([np.full(n, k, np.int32) for n, k in zip(counts, mesh_of)])
    return Scene(
        path=str(path), positions=positions, uv0=uv0, uv1=uv1,
        e_pos=np.concatenate([p["e_pos"] for p in pieces]),
        e_neg=np.concatenate([p["e_neg"] for p in pieces]), material=mat_arr,
        mesh=mesh_arr, meshes=tuple(infos), materials=tuple(materials),
        textures=tuple(textures), camera=camera, degenerate_3d=deg3,
        degenerate_uv0=deg_uv0, skipped_primitives=tuple(skipped),
        source_files=tuple(source_files), notes=tuple(notes))


def load_gltf(path: str | os.PathLike) -> Scene:
    """Load and validate a .glb/.gltf scene. See module docstring and SCENE_FORMAT.md.

    Raises a :class:`~gpubake.errors.GpubakeError` for every problem of the file: the
    checks name file, mesh, attribute and element; JSON whose values have the wrong
    types where no check looks (a list where an object belongs...) is a
    :class:`SceneFileError` too, not Python's error."""
    try:
        return _load_gltf(Path(path))
    except (TypeError, ValueError, AttributeError, KeyError, IndexError) as exc:
        if isinstance(exc, GpubakeError):
            raise
        raise SceneFileError(
            f"{path}: malformed glTF ({type(exc).__name__}: {exc}); the Khronos glTF "
            "validator (npx gltf-validator FILE) names the broken property") from None


def _load_gltf(path: Path) -> Scene:
    doc = read_container(path)
    where_file = str(doc.path)
    check_extensions(doc)
    mats, tex_of, uv_xf = _materials(doc)
    default_mat = None
    walked = _walk_nodes(doc)

    pieces: list[dict[str, np.ndarray]] = []
    material_of: list[int] = []
    infos: list[MeshInfo] = []
    skipped: list[str] = []
    notes: list[str] = []  # read and not used: warnings, not skipped geometry
    for mi, m in enumerate(doc.json.get("materials", [])):
        ef = m.get("emissiveFactor")
        if (isinstance(ef, list) and any(isinstance(v, (int, float)) and v > 0 for v in ef)
                and "self_luminance" not in (m.get("extras") or {})):
            notes.append(f"material {mi} ({m.get('name', '')!r}): emissiveFactor ignored: "
                         "self-luminance comes from extras.self_luminance (cd/m2)")
    colour_prims: list[str] = []
    first = 0
    used_tex: dict[int, int] = {}
    for ni, m, mesh_i, mname, pi, prim, where in node_primitives(doc, walked):
        node = doc.json["nodes"][ni]
        mode = prim.get("mode", 4)
        if mode != 4:
            skipped.append(f"{where}: mode {mode} is not TRIANGLES, skipped")
            continue
        attrs = prim.get("attributes", {})
        for req in ("POSITION", "_ILLUMINANCE_POS"):
            if req not in attrs:
                raise SceneDataError(f"{doc.path}: {where}: missing attribute {req}")
        data = {}
        for name in ATTRIBUTES:
            if name in attrs:
                label = f"{where}, attribute {name}"
                if name.startswith("_ILLUMINANCE"):
                    ctype = doc.get("accessors", attrs[name], label).get("componentType")
                    if ctype != 5126:
                        raise SceneDataError(f"{doc.path}: {where}: attribute {name} must be "
                                             f"float (componentType 5126), got {ctype!r}")
                arr = _accessor(doc, attrs[name], label)
                data[name] = check_attribute(where_file, where, name, arr)
        _morph(doc, node, prim, data, where)
        tri = check_primitive(where_file, where, data, read_indices(doc, prim, where))
        if "COLOR_0" in attrs:
            colour_prims.append(where)
        if "material" in prim:
            mi = prim["material"]
            doc.get("materials", mi, where)
            if uv_xf[mi] is not None and "TEXCOORD_0" in data:
                uv = data["TEXCOORD_0"]  # KHR_texture_transform: the texture's placement
                data["TEXCOORD_0"] = uv @ uv_xf[mi][:, :2].T + uv_xf[mi][:, 2]
        else:
            if default_mat is None:
                default_mat = len(mats)
                mats.append(Material(name="default"))
                tex_of.append(-1)
            mi = default_mat
        if tex_of[mi] >= 0 and "TEXCOORD_0" not in data:
            raise SceneDataError(f"{doc.path}: {where}: material {mi} ({mats[mi].name!r}) is "
                                 "textured but the primitive has no TEXCOORD_0")
        if tex_of[mi] >= 0:
            used_tex.setdefault(tex_of[mi], len(used_tex))
        t = tri.shape[0]
        pieces.append((data, tri, m))  # placed below, on a few threads
        material_of.append(mi)
        nname = node.get("name")
        infos.append(MeshInfo(
            name=str(nname or mname), mesh_index=mesh_i, primitive_index=pi, node_index=ni,
            material=mi, first_triangle=first, triangle_count=t,
            has_uv0="TEXCOORD_0" in data, has_uv1="TEXCOORD_1" in data,
            has_e_neg="_ILLUMINANCE_NEG" in data))
        first += t
    if colour_prims:
        notes.append(f"vertex colours (COLOR_0) ignored on {len(colour_prims)} primitive(s) "
                     f"(first: {colour_prims[0]}): colours come from the material "
                     "(baseColorFactor and texture)")
    if not infos:
        why = f" ({'; '.join(skipped[:3])}{'; ...' if len(skipped) > 3 else ''})" \
            if skipped else ""
        raise SceneDataError(f"{doc.path}: the scene has no triangle primitives{why}")
    # textures: decode only those used by some material
    textures = []
    remap: dict[int, int] = {}
    for gi in sorted(used_tex, key=used_tex.get):
        remap[gi] = len(textures)
        textures.append(_load_texture(doc, gi))
    mats = [Material(name=mm.name, color=mm.color, kd=mm.kd, ktd=mm.ktd,
                     self_luminance=mm.self_luminance,
                     texture=remap.get(tex_of[i]) if tex_of[i] >= 0 else None,
                     double_sided=mm.double_sided) for i, mm in enumerate(mats)]
    # to world space, the primitives on a few threads (NumPy's gathers release the GIL)
    placed = list(ordered_map(lambda a: place_primitive(*a), pieces))
    del pieces
    return assemble_scene(where_file, placed, list(range(len(infos))), material_of, infos,
                          mats, textures, camera=_camera(doc, walked), skipped=tuple(skipped),
                          notes=tuple(notes),
                          source_files=tuple(dict.fromkeys(doc.files)))
