"""What a cheap read of a glTF scene tells without decoding its data.

:func:`preflight` (batch input hashing, the HTTP service's submit limits):
the files a scene reads, its triangle and node-instance counts and the pixel
sizes of its images. :func:`inspect_gltf` (``gpubake info`` on scenes the
loader refuses): counts, attributes, and what is missing or wrong, listed
rather than raised. Both read the file with the loader's own container code
(:mod:`.container`): the same GLB/JSON checks, URI rules and node-graph walk.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import GpubakeError, SceneReferenceError
from .container import (
    Container,
    count_paths,
    decode_data_uri,
    mesh_triangles,
    read_container,
    resolve_file,
    scene_roots,
)
from .images import image_size


@dataclass
class Preflight:
    """What a cheap parse of the glTF JSON tells, without decoding any data."""

    files: list[Path]  # the scene file, then referenced buffers/images (resolved)
    triangles: int  # TRIANGLES-mode triangles over all node instances
    node_instances: int = 0  # nodes the scene graph walk visits (instances counted)
    image_sizes: list[tuple[int, int] | None] = field(default_factory=list)  # header sizes
    problems: list[str] = field(default_factory=list)  # bad references (strict=False)

    @property
    def largest_image_pixels(self) -> int:
        return max((w * h for wh in self.image_sizes if wh for w, h in [wh]), default=0)


def _items(c: Container, key: str) -> list:
    items = c.json.get(key)
    return items if isinstance(items, list) else []


def _image_source(c: Container, base: Path, img: Any) -> bytes | Path | None:
    """The image's bytes (data URI, bufferView) or its file; None if unreachable."""
    if not isinstance(img, dict):
        return None
    uri = img.get("uri")
    try:
        if isinstance(uri, str):
            return decode_data_uri(uri) if uri.startswith("data:") else resolve_file(base, uri)
        if "bufferView" in img:
            # an external buffer file: only the view's bytes are read
            data, off, length, _ = c.buffer_view(img["bufferView"], "image", whole=False)
            return data[off:off + length]
    except (GpubakeError, OSError, ValueError, TypeError, OverflowError):
        return None
    return None


def _image_sizes(c: Container) -> list[tuple[int, int] | None]:
    base = c.path.parent.resolve()
    out: list[tuple[int, int] | None] = []
    for img in _items(c, "images"):
        src = _image_source(c, base, img)
        try:
            out.append(image_size(src) if src is not None else None)
        except Exception:  # noqa: BLE001 - a malformed image is the loader's to report
            out.append(None)
    return out


def _preflight(c: Container, strict: bool) -> Preflight:
    base = c.path.parent.resolve()
    files = [c.path.resolve()]
    problems: list[str] = []
    for kind in ("buffers", "images"):
        for i, item in enumerate(_items(c, kind)):
            uri = item.get("uri") if isinstance(item, dict) else None
            if not isinstance(uri, str) or uri.startswith("data:"):
                continue
            try:
                f = resolve_file(base, uri)
            except SceneReferenceError as exc:
                msg = f"{c.path}: {kind[:-1]} {i}: {exc}"
                if strict:
                    raise SceneReferenceError(msg) from None
                problems.append(msg)
                continue
            if f not in files:
                files.append(f)
    counts = count_paths(c, scene_roots(c, strict=False),
                         lambda n: mesh_triangles(c, n["mesh"]) if "mesh" in n else 0)
    return Preflight(files=files, triangles=counts.weight, node_instances=counts.instances,
                     image_sizes=_image_sizes(c), problems=problems)


def preflight(path: str | os.PathLike, strict: bool = True) -> Preflight:
    """Parse a scene's JSON cheaply: referenced files, triangle and node-instance
    counts, the pixel sizes of its images (headers only, any format OpenImageIO
    opens).

    Raises :class:`SceneFileError` for a file the loader cannot read as glTF 2.0.
    strict: raise :class:`SceneReferenceError` for a URI that is absolute,
    escapes the scene's folder or names a missing file (the loader's rules);
    otherwise list it in ``problems`` (the bake then reports it).
    """
    return _preflight(read_container(path), strict)


# ---------------------------------------------------------------- gpubake info
_REQUIRED = {
    "POSITION": "vertex positions",
    "_ILLUMINANCE_POS": "per-vertex illuminance in lux, see docs/SCENE_FORMAT.md",
}


def inspect_gltf(path: str | os.PathLike) -> dict:
    """A JSON-able description of a glTF scene, also of one the loader refuses.

    Only a file that cannot be read as glTF 2.0 raises (:class:`SceneFileError`);
    missing attributes are listed in ``missing``, bad references and URIs in
    ``problems`` (both empty for a bakeable scene). No vertex data is read.
    """
    c = read_container(path)
    pf = _preflight(c, strict=False)
    prefix = f"{c.path}: "
    problems = [p.removeprefix(prefix) for p in pf.problems]
    missing: list[str] = []
    attributes: set[str] = set()

    def ref(key: str, index: Any, where: str) -> Any:
        """json[key][index], or None with a problem noted."""
        try:
            return c.get(key, index, where)
        except GpubakeError as exc:
            problems.append(str(exc).removeprefix(prefix))
            return None

    try:
        roots = scene_roots(c, strict=True)
    except GpubakeError as exc:
        problems.append(str(exc).removeprefix(prefix))
        roots = []
    for r in roots:
        ref("nodes", r, "scene")
    counts = count_paths(c, roots)
    if counts.cycle is not None:
        problems.append(f"node {counts.cycle[0]} is its own ancestor (cycle)")
    nodes = _items(c, "nodes")
    used_meshes: set[int] = set()
    for ni in sorted(counts.reachable):
        node = nodes[ni]
        children = node.get("children", [])
        for ch in children if isinstance(children, list) else []:
            ref("nodes", ch, f"node {ni} children")
        if "mesh" in node and ref("meshes", node["mesh"], f"node {ni}") is not None:
            used_meshes.add(node["mesh"])

    textured = {}  # material index -> whether it has a (valid) baseColorTexture
    for mi, mat in enumerate(_items(c, "materials")):
        name = mat.get("name", "") if isinstance(mat, dict) else ""
        where = f"material {mi} ({name!r})"
        pbr = mat.get("pbrMetallicRoughness") if isinstance(mat, dict) else None
        bct = pbr.get("baseColorTexture") if isinstance(pbr, dict) else None
        textured[mi] = isinstance(bct, dict)
        if isinstance(bct, dict):
            tex = ref("textures", bct.get("index"), f"{where} baseColorTexture")
            if isinstance(tex, dict):
                if "source" not in tex:
                    problems.append(f"{where}: texture {bct.get('index')} has no image source")
                else:
                    ref("images", tex["source"], f"{where} texture {bct.get('index')}")
                if "sampler" in tex:
                    ref("samplers", tex["sampler"], f"{where} texture {bct.get('index')}")
    for ii, img in enumerate(_items(c, "images")):
        if isinstance(img, dict) and "uri" not in img:
            if "bufferView" not in img:
                problems.append(f"image {ii}: neither uri nor bufferView")
            else:
                ref("bufferViews", img["bufferView"], f"image {ii}")

    meshes = _items(c, "meshes")
    n_prims = 0
    for mi, mesh in enumerate(meshes):
        prims = mesh.get("primitives", []) if isinstance(mesh, dict) else []
        prims = prims if isinstance(prims, list) else []
        n_prims += len(prims)
        if mi not in used_meshes or not isinstance(mesh, dict):
            continue  # not in the scene: the loader does not read it
        mname = mesh.get("name", f"mesh{mi}")
        for pi, prim in enumerate(prims):
            here = f"mesh {mname!r} ({mi}) primitive {pi}"
            if not isinstance(prim, dict) or prim.get("mode", 4) != 4:
                continue  # skipped by the loader (not TRIANGLES)
            attrs = prim.get("attributes")
            attrs = attrs if isinstance(attrs, dict) else {}
            attributes.update(map(str, attrs))
            for req, what in _REQUIRED.items():
                if req not in attrs:
                    missing.append(f"{here}: no {req} (required: {what})")
            for name, acc in attrs.items():
                a = ref("accessors", acc, f"{here}, attribute {name}")
                if isinstance(a, dict) and "bufferView" in a:
                    ref("bufferViews", a["bufferView"], f"{here}, attribute {name}")
            if "indices" in prim:
                ref("accessors", prim["indices"], f"{here}, indices")
            mat = prim.get("material")
            if mat is not None and ref("materials", mat, here) is not None:
                if textured.get(mat) and "TEXCOORD_0" not in attrs:
                    mname_ = c.json["materials"][mat].get("name", "")
                    missing.append(f"{here}: no TEXCOORD_0 (required: material {mat} "
                                   f"({mname_!r}) has a baseColorTexture)")

    images = []
    for ii, img in enumerate(_items(c, "images")):
        entry: dict[str, Any] = {"index": ii}
        if isinstance(img, dict):
            name = img.get("name") or img.get("uri")
            if isinstance(name, str) and not name.startswith("data:"):
                entry["name"] = name
        wh = pf.image_sizes[ii] if ii < len(pf.image_sizes) else None
        entry["size"] = list(wh) if wh else None
        images.append(entry)
    return {
        "file": str(c.path), "meshes": len(meshes), "primitives": n_prims,
        "triangles": pf.triangles, "node_instances": pf.node_instances,
        "materials": len(_items(c, "materials")), "textures": len(_items(c, "textures")),
        "images": images, "attributes": sorted(attributes),
        "missing": missing, "problems": list(dict.fromkeys(problems)),
    }


__all__ = ["Preflight", "inspect_gltf", "preflight"]
