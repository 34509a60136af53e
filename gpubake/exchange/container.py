"""The glTF 2.0 container, shared by the loader (:mod:`.gltf`) and the cheap
preflight (:mod:`.preflight`): reading ``.glb``/``.gltf`` files (GLB chunks,
JSON), recognising files that are not glTF at all, the URI rules (data URIs;
no absolute URIs, no escaping the scene's folder, no missing files), buffer
and bufferView access, and the scene-graph walk that counts node instances
by paths (a DAG that references one node 2^40 times is counted, not walked).
"""

from __future__ import annotations

import base64
import json
import os
import re
import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import unquote, unquote_to_bytes

from ..errors import SceneFileError, SceneReferenceError

GLB_MAGIC = b"glTF"
CHUNK_JSON = 0x4E4F534A
CHUNK_BIN = 0x004E4942

CONVERT_HINT = (
    "gpubake reads .glb and .gltf files (glTF 2.0 with per-vertex illuminance, see "
    "docs/SCENE_FORMAT.md); an OBJ, PLY, OFF or STL mesh converts with `gpubake convert "
    "MESH -o scene.glb --illuminance FILE` (a CSV or NPY row of lux per vertex, or PLY "
    "vertex properties illuminance_pos_r/_g/_b; README, \"Converting a mesh\"); other "
    "formats through Blender's glTF 2.0 exporter first, then add the illuminance "
    "attributes (_ILLUMINANCE_POS, _ILLUMINANCE_NEG)")

# what a file that is not glTF looks like: leading bytes, then suffixes
_MAGIC = (
    (b"\x89PNG\r\n\x1a\n", "a PNG image"), (b"\xff\xd8\xff", "a JPEG image"),
    (b"v/1\x01", "an OpenEXR image"), (b"II*\x00", "a TIFF image"), (b"MM\x00*", "a TIFF image"),
    (b"#?", "a Radiance HDR image"), (b"GIF8", "a GIF image"), (b"BM", "a BMP image"),
    (b"ply\n", "a PLY file"), (b"ply\r\n", "a PLY file"), (b"OFF", "an OFF file"),
    (b"solid ", "an STL file"), (b"#VRML", "a VRML file"), (b"PK\x03\x04", "a zip archive"),
    (b"Kaydara FBX Binary", "an FBX file"), (b"BLENDER", "a Blender file"),
    (b"<?xml", "an XML file"), (b"%PDF", "a PDF file"), (b"\x7fELF", "a program"),
)
_SUFFIX = {
    ".obj": "a Wavefront OBJ file", ".ply": "a PLY file", ".stl": "an STL file",
    ".off": "an OFF file", ".fbx": "an FBX file", ".dae": "a COLLADA file",
    ".3ds": "a 3DS file", ".blend": "a Blender file", ".usd": "a USD file",
    ".usda": "a USD file", ".usdc": "a USD file", ".usdz": "a USD file",
    ".wrl": "a VRML file", ".x3d": "an X3D file", ".x3dv": "an X3D file",
    ".zip": "a zip archive",
}
_JSON_START = re.compile(rb"[ \t\r\n]*(?:\xef\xbb\xbf)?[ \t\r\n]*\{")  # BOM: corrupt JSON
_OBJ_LINE = re.compile(rb"^(v|vt|vn|f|o|g|mtllib|usemtl) ", re.M)


def not_gltf_message(path: Path, data: bytes) -> str:
    """The message for a file that is neither GLB nor glTF JSON."""
    what = ""
    if not data:
        what = " (the file is empty)"
    else:
        for magic, kind in _MAGIC:
            if data.startswith(magic):
                what = f" (it looks like {kind})"
                break
        else:
            kind = _SUFFIX.get(path.suffix.lower())
            if kind is None and _OBJ_LINE.search(data[:4096]):
                kind = "a Wavefront OBJ file"
            if kind:
                what = f" (it looks like {kind})"
    return f"{path}: not a glTF 2.0 file{what}. {CONVERT_HINT}"


def folder_message(path: Path) -> str:
    return (f"{path} is a folder; `gpubake bake` takes one .glb/.gltf file (use "
            "`gpubake batch FOLDER -o OUTROOT` for a folder of scenes)")


def decode_data_uri(uri: str) -> bytes:
    """The bytes of a ``data:`` URI (base64 or percent-encoded); ValueError if corrupt."""
    header, payload = uri.split(",", 1)
    if ";base64" in header:
        return base64.b64decode(payload, validate=True)
    return unquote_to_bytes(payload)


def resolve_file(base: Path, uri: str, detail: bool = False) -> Path:
    """The file a relative URI names inside the folder ``base``.

    Raises :class:`SceneReferenceError` (message without the scene's name) for a
    URI that is absolute, escapes ``base`` or names no file; ``detail`` adds the
    folder and the resolved path to the message.
    """
    rel = unquote(uri)
    if "://" in rel or rel.startswith(("/", "\\")) or os.path.isabs(rel) or (
            len(rel) > 1 and rel[1] == ":"):
        raise SceneReferenceError(f"URI {uri!r} is absolute; only files inside the scene's "
                                  "folder may be referenced")
    base = base.resolve()
    try:
        target = (base / rel).resolve()
    except (OSError, ValueError, RuntimeError):
        raise SceneReferenceError(f"URI {uri!r} is not a valid file name") from None
    if target != base and base not in target.parents:
        raise SceneReferenceError(f"URI {uri!r} escapes the scene's folder"
                                  + (f" {base}" if detail else ""))
    if not target.is_file():
        raise SceneReferenceError(f"file {uri!r} not found" + (f" ({target})" if detail else ""))
    return target


def _glb_chunks(path: Path, data: bytes) -> tuple[bytes, bytes | None]:
    """(JSON chunk, first BIN chunk or None) of GLB bytes."""
    if len(data) < 12:
        raise SceneFileError(f"{path}: truncated GLB header ({len(data)} bytes)")
    _magic, version, length = struct.unpack_from("<4sII", data, 0)
    if version != 2:
        raise SceneFileError(f"{path}: GLB version {version}, only glTF 2.0 is supported")
    if length > len(data):
        raise SceneFileError(
            f"{path}: truncated GLB: header says {length} bytes, file has {len(data)}")
    off = 12
    chunks = []
    while off < length:
        if off + 8 > length:
            raise SceneFileError(f"{path}: truncated GLB chunk header at byte {off}")
        clen, ctype = struct.unpack_from("<II", data, off)
        if off + 8 + clen > length:
            raise SceneFileError(
                f"{path}: truncated GLB chunk at byte {off}: needs {clen} bytes, "
                f"{length - off - 8} left")
        chunks.append((ctype, data[off + 8: off + 8 + clen]))
        off += 8 + clen
    if not chunks or chunks[0][0] != CHUNK_JSON:
        raise SceneFileError(f"{path}: GLB has no JSON chunk first")
    binchunk = next((c for t, c in chunks[1:] if t == CHUNK_BIN), None)
    return chunks[0][1], binchunk


def _valid_index(items: Any, index: Any) -> bool:
    return (isinstance(items, list) and isinstance(index, int) and not isinstance(index, bool)
            and 0 <= index < len(items))


#: the glTF arrays' items, as messages name one
_SINGULAR = {"meshes": "mesh", "accessors": "accessor", "bufferViews": "bufferView",
             "buffers": "buffer", "materials": "material", "textures": "texture",
             "images": "image", "samplers": "sampler", "nodes": "node", "scenes": "scene",
             "cameras": "camera", "skins": "skin"}


@dataclass
class Container:
    """A read glTF document: its JSON, the GLB BIN chunk, the buffers read so far and
    the files read (the scene first)."""

    path: Path
    json: dict
    bin: bytes | None
    buffers: list[bytes | None] = field(default_factory=list)
    files: list[str] = field(default_factory=list)

    def get(self, key: str, index: Any, where: str) -> dict:
        """``json[key][index]``; SceneReferenceError naming ``where`` if it does not exist."""
        items = self.json.get(key, [])
        if not _valid_index(items, index):
            n = len(items) if isinstance(items, list) else 0
            raise SceneReferenceError(
                f"{self.path}: {where}: {_SINGULAR.get(key, key)} index {index!r} does not exist "
                f"({n} {key} in the file)")
        item = items[index]
        if not isinstance(item, dict):
            raise SceneFileError(f"{self.path}: {where}: {_SINGULAR.get(key, key)} {index} is "
                                 f"{type(item).__name__}, not a JSON object (corrupt glTF)")
        return item

    def resolve(self, uri: str, what: str) -> Path:
        """The file of a relative URI under :func:`resolve_file`'s rules."""
        try:
            return resolve_file(self.path.parent, uri, detail=True)
        except SceneReferenceError as exc:
            raise SceneReferenceError(f"{self.path}: {what}: {exc}") from None

    def uri_bytes(self, uri: str, what: str) -> bytes:
        """The content of a data URI or of a referenced file (recorded in ``files``)."""
        if uri.startswith("data:"):
            try:
                return decode_data_uri(uri)
            except ValueError as exc:
                raise SceneFileError(f"{self.path}: {what}: corrupt data URI: {exc}") from None
        target = self.resolve(uri, what)
        self.files.append(str(target))
        return target.read_bytes()

    def _check_buffer_size(self, index: int, size: int, buf: dict) -> None:
        need = int(buf.get("byteLength", 0))
        if size < need:
            raise SceneFileError(
                f"{self.path}: buffer {index} is truncated: {size} bytes, byteLength {need}")

    def buffer(self, index: Any, where: str) -> bytes:
        buf = self.get("buffers", index, where)
        while len(self.buffers) <= index:
            self.buffers.append(None)
        if self.buffers[index] is None:
            if "uri" in buf:
                data = self.uri_bytes(buf["uri"], f"buffer {index}")
            else:
                if self.bin is None or index != 0:
                    # glTF 2.0: only a .glb's first buffer may be its BIN chunk
                    ext = sorted(buf.get("extensions") or {}) if isinstance(
                        buf.get("extensions"), dict) else []
                    raise SceneFileError(
                        f"{self.path}: buffer {index} has no URI"
                        + (" and the file has no GLB BIN chunk" if index == 0 else
                           " (only buffer 0 of a .glb is its BIN chunk)")
                        + (f"; it is a buffer of {', '.join(ext)}, which gpubake does not "
                           "read" if ext else ""))
                data = self.bin
            self._check_buffer_size(index, len(data), buf)
            self.buffers[index] = data
        return self.buffers[index]  # type: ignore[return-value]

    def buffer_view(self, index: Any, where: str, whole: bool = True
                    ) -> tuple[bytes, int, int, int | None]:
        """(data, offset, length, byteStride) of a bufferView.

        whole=False: a view of an external buffer file not read yet is read alone
        (data is then just the view's bytes, offset 0), not the whole buffer.
        """
        bv = self.get("bufferViews", index, where)
        bi = bv.get("buffer", -1)
        off = int(bv.get("byteOffset", 0))
        length = int(bv.get("byteLength", 0))
        buf = self.get("buffers", bi, f"bufferView {index}")
        uri = buf.get("uri")
        cached = bi < len(self.buffers) and self.buffers[bi] is not None
        if not whole and not cached and isinstance(uri, str) and not uri.startswith("data:"):
            target = self.resolve(uri, f"buffer {bi}")
            size = target.stat().st_size
            self._check_buffer_size(bi, size, buf)
            self._check_view(index, where, off, length, size)
            with open(target, "rb") as f:
                f.seek(off)
                return f.read(length), 0, length, bv.get("byteStride")
        data = self.buffer(bi, f"bufferView {index}")
        self._check_view(index, where, off, length, len(data))
        return data, off, length, bv.get("byteStride")

    def _check_view(self, index: int, where: str, off: int, length: int, size: int) -> None:
        if off < 0 or length < 0 or off + length > size:
            raise SceneFileError(
                f"{self.path}: bufferView {index} ({where}) reaches byte {off + length} "
                f"of a {size}-byte buffer (truncated file?)")


def read_container(path: str | os.PathLike) -> Container:
    """Read a .glb/.gltf file's JSON (and GLB BIN chunk), checking it is glTF 2.0.

    Raises :class:`SceneFileError` for a folder, a missing or unreadable file, a
    file that is not glTF at all, a truncated GLB, corrupt JSON or another version.
    """
    path = Path(path)
    if path.is_dir():
        raise SceneFileError(folder_message(path))
    if not path.exists():
        raise SceneFileError(f"{path}: no such file")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise SceneFileError(f"{path}: cannot read: {exc.strerror or exc}") from None
    binchunk = None
    if data[:4] == GLB_MAGIC:
        jbytes, binchunk = _glb_chunks(path, data)
    elif _JSON_START.match(data):
        jbytes = data
    else:
        raise SceneFileError(not_gltf_message(path, data))
    try:
        doc = json.loads(jbytes.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise SceneFileError(f"{path}: corrupt glTF JSON: {exc}") from None
    if not isinstance(doc, dict) or "asset" not in doc:
        raise SceneFileError(f"{path}: not a glTF document (no 'asset')")
    asset = doc["asset"]
    ver = str(asset.get("version", "")) if isinstance(asset, dict) else ""
    if not ver.startswith("2."):
        raise SceneFileError(f"{path}: glTF version {ver!r}, only 2.0 is supported")
    # absolute: the bake's check that its output holds no input must not depend on the
    # working directory of the moment (a caller may chdir between loading and baking)
    return Container(path=path, json=doc, bin=binchunk, files=[os.path.abspath(path)])


# ---------------------------------------------------------------- the node graph
def scene_roots(c: Container, strict: bool) -> list:
    """The root node indices: the default scene's nodes, or (no scenes) every node
    that is no node's child. strict: a missing default scene raises."""
    doc = c.json
    nodes = doc.get("nodes") or []
    scenes = doc.get("scenes")
    if isinstance(scenes, list) and scenes:
        si = doc.get("scene", 0)
        if strict:
            scene = c.get("scenes", si, "scene")
        elif _valid_index(scenes, si) and isinstance(scenes[si], dict):
            scene = scenes[si]
        else:
            return []
        roots = scene.get("nodes", []) if isinstance(scene, dict) else []
        return roots if isinstance(roots, list) else []
    if not isinstance(nodes, list):
        return []
    children = {ch for n in nodes if isinstance(n, dict)
                for ch in (n.get("children") or []) if isinstance(ch, int)}
    return [i for i in range(len(nodes)) if i not in children]


@dataclass
class GraphCounts:
    weight: int  # sum of weight(node) over all node instances
    instances: int  # node instances (a node shared by k paths counts k times)
    reachable: set[int]  # node indices reached from the roots
    cycle: tuple[int, int] | None  # (ancestor, node whose child it is), the first found


def count_paths(c: Container, roots: list, weight: Callable[[dict], int] | None = None
                ) -> GraphCounts:
    """Count node instances (and a per-node weight, e.g. triangles) over all paths
    from ``roots`` with an iterative, memoised depth-first walk: a DAG that references
    one node 2^40 times, or a chain 10^6 deep, is counted, not walked. Invalid child
    references are skipped; edges back to an ancestor (cycles) count nothing and the
    first is reported."""
    nodes = c.json.get("nodes") or []
    if not isinstance(nodes, list):
        nodes = []

    def valid(ni: Any) -> bool:
        return _valid_index(nodes, ni) and isinstance(nodes[ni], dict)

    def kids(ni: int) -> list:
        k = nodes[ni].get("children", [])
        return [ch for ch in k if valid(ch)] if isinstance(k, list) else []

    memo: dict[int, tuple[int, int]] = {}
    open_: set[int] = set()  # the current path (an iterative DFS keeps only ancestors open)
    cycle = None
    for root in roots if isinstance(roots, list) else []:
        if not valid(root):
            continue
        stack = [(root, False)]
        while stack:
            ni, done = stack.pop()
            if ni in memo:
                continue
            if done:
                w = weight(nodes[ni]) if weight else 0
                count = 1
                for ch in kids(ni):
                    cw, cn = memo.get(ch, (0, 0))
                    w, count = w + cw, count + cn
                memo[ni] = (w, count)
                open_.discard(ni)
                continue
            open_.add(ni)
            stack.append((ni, True))
            for ch in kids(ni):
                if ch in open_:
                    cycle = cycle or (ch, ni)
                elif ch not in memo:
                    stack.append((ch, False))
    total_w = total_n = 0
    for root in roots if isinstance(roots, list) else []:
        w, n = memo.get(root, (0, 0)) if valid(root) else (0, 0)
        total_w, total_n = total_w + w, total_n + n
    return GraphCounts(total_w, total_n, set(memo), cycle)


def accessor_count(c: Container, index: Any) -> int:
    """An accessor's ``count`` (0 if it does not exist or is not a number)."""
    accessors = c.json.get("accessors")
    if not _valid_index(accessors, index) or not isinstance(accessors[index], dict):
        return 0
    try:
        return max(int(accessors[index].get("count", 0)), 0)
    except (TypeError, ValueError, OverflowError):
        return 0


def mesh_triangles(c: Container, mesh_index: Any) -> int:
    """TRIANGLES-mode triangles of one mesh, from accessor counts (no data read)."""
    meshes = c.json.get("meshes")
    if not _valid_index(meshes, mesh_index) or not isinstance(meshes[mesh_index], dict):
        return 0
    prims = meshes[mesh_index].get("primitives", [])
    n = 0
    for p in prims if isinstance(prims, list) else []:
        if not isinstance(p, dict) or p.get("mode", 4) != 4:
            continue
        if "indices" in p:
            n += accessor_count(c, p["indices"]) // 3
        else:
            attrs = p.get("attributes")
            n += accessor_count(c, attrs.get("POSITION") if isinstance(attrs, dict) else None) // 3
    return n
