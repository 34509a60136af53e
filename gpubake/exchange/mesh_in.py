"""Meshes users have -- OBJ, PLY, OFF, STL, read by trimesh -- to a gpubake scene (.glb).

``gpubake convert MESH -o scene.glb [--illuminance FILE] [--materials JSON]``
(README, "Converting a mesh"):

* **Illuminance** per vertex, in lux: from PLY vertex properties
  ``illuminance_pos_r/_g/_b`` (required) and ``illuminance_neg_r/_g/_b`` (optional),
  or from ``--illuminance FILE``: CSV (comma-separated, an optional header line) or
  NPY, one row per vertex of the file, 3 columns (E+ r g b) or 6 (E+ r g b, E- r g b).
  A vertex is one of the file's vertex list, in its order: OBJ ``v`` lines, PLY
  ``vertex`` elements, OFF vertex lines, STL three per facet.
* **Materials** from a small JSON (:data:`MATERIAL_KEYS`)::

      {"default": {"color": [0.8, 0.8, 0.8], "kd": 0.8},
       "materials": {"wood": {"texture": "wood.png", "kd": 0.7},
                     "lamp": {"ktd": 0.3, "self_luminance": [500, 480, 450]}}}

  keyed by the mesh's material names (OBJ ``usemtl`` names, read from its .mtl file;
  PLY, OFF and STL have none: the default applies). A texture path is relative to the
  JSON's folder; its image is embedded as it is. Unnamed materials take ``default``,
  and without it SCENE_FORMAT.md's defaults (color 1, kd 1, ktd 0, no self-luminance).
  ``double_sided`` defaults to true when the mesh has negative-side illuminance.
* The mesh's normals (PLY ``nx ny nz``, OBJ ``vn``) define the positive side, as
  glTF's NORMAL does; texture coordinates (OBJ ``vt``, PLY ``s t``/``u v``, v up as
  those formats have it) become TEXCOORD_0 (v down, glTF's).

The scene is written by the project's one glTF writer (:func:`gpubake.synth.build_gltf`),
through :func:`gpubake.outdir.atomic_path` (never over an input), and loaded back with
the regular loader before it takes the output's name. Every problem raises a
:class:`~gpubake.errors.GpubakeError` naming the file, the attribute or property and
the first bad row or vertex.
"""

from __future__ import annotations

import csv
import json
import math
import os
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import (
    GpubakeError,
    OptionError,
    SceneDataError,
    SceneFileError,
    SceneReferenceError,
    plain,
)
from ..outdir import atomic_path
from ..synth import MaterialSpec, MeshSpec, SceneSpec, TextureSpec, build_gltf, glb_bytes
from .arrays import texture_file
from .gltf import MAX_PHOTOMETRIC, load_gltf

#: mesh formats ``convert`` reads (by suffix), trimesh's names
FORMATS = {".obj": "obj", ".ply": "ply", ".off": "off", ".stl": "stl"}
#: what a material entry of the materials JSON may say
MATERIAL_KEYS = ("color", "kd", "ktd", "self_luminance", "texture", "double_sided")
PLY_POS = ("illuminance_pos_r", "illuminance_pos_g", "illuminance_pos_b")
PLY_NEG = ("illuminance_neg_r", "illuminance_neg_g", "illuminance_neg_b")
_VERTEX_ORDER = ("one row per vertex of the mesh file, in its order: OBJ v lines, PLY vertex "
                 "elements, OFF vertex lines, STL three per facet")


@dataclass
class _Piece:
    """One trimesh geometry with its vertices mapped to the file's vertex list."""

    name: str
    material: str | None
    positions: np.ndarray  # (n, 3) float64
    faces: np.ndarray  # (t, 3) int64 into positions
    file_vertex: np.ndarray  # (n,) int64: the file's vertex of each vertex
    normals: np.ndarray | None = None
    uv: np.ndarray | None = None  # (n, 2), glTF's (v down)


# ---------------------------------------------------------------- reading the mesh
def _load(path: Path, fmt: str, **kwargs):
    import trimesh

    try:
        # trimesh's own warnings (NumPy's, on the order-keeping reading of a textured OBJ)
        # are not the user's: the vertices are checked below
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore", RuntimeWarning)
            scene = trimesh.load(str(path), file_type=fmt, force="scene", process=False,
                                 **kwargs)
    except Exception as exc:  # noqa: BLE001 - trimesh raises anything for a bad file
        raise SceneFileError(f"{path}: cannot read as {fmt.upper()} (trimesh): "
                             f"{type(exc).__name__}: {exc}") from None
    return scene


def _triangles(scene) -> dict[str, Any]:
    import trimesh

    return {name: g for name, g in scene.geometry.items()
            if isinstance(g, trimesh.Trimesh) and len(g.faces)}


def _obj_text(path: Path) -> str:
    """The OBJ's text as trimesh reads it (line ends, continuations)."""
    text = path.read_bytes().decode("utf-8", errors="replace")
    return "\n{}\n".format(text.strip().replace("\r\n", "\n")).replace("\\\n", "")


def read_mesh(path: Path) -> tuple[list[_Piece], int, dict]:
    """The mesh's triangle geometries, the length of its vertex list, and the PLY
    vertex properties by name (empty for other formats)."""
    fmt = FORMATS[path.suffix.lower()]
    # A: trimesh's usual reading (vertices split where texture coordinates or normals
    # differ); B: the file's own vertex order, for the per-vertex rows
    a = _load(path, fmt)
    if fmt == "obj":
        b = _load(path, fmt, maintain_order=True)
    elif fmt == "ply":
        b = _load(path, fmt, fix_texture=False)
    else:
        b = a
    ga, gb = _triangles(a), _triangles(b)
    if not ga:
        raise SceneDataError(f"{path}: the mesh has no triangles")
    if list(ga) != list(gb):
        raise SceneDataError(f"{path}: trimesh reads the meshes differently in file order "
                             f"({list(ga)} and {list(gb)}); cannot match its vertices")
    props: dict[str, np.ndarray] = {}
    text = _obj_text(path) if fmt == "obj" else ""
    pieces, offset = [], 0
    for name in ga:
        A, B = ga[name], gb[name]
        fa, fb = np.asarray(A.faces, np.int64), np.asarray(B.faces, np.int64)
        if fa.shape != fb.shape:
            raise SceneDataError(f"{path}: mesh {name!r}: trimesh reads {fa.shape[0]} and "
                                 f"{fb.shape[0]} triangles; cannot match its vertices")
        if (fb < 0).any():
            raise SceneDataError(f"{path}: mesh {name!r}: relative (negative) vertex indices "
                                 "are not supported; write absolute ones")
        vb = np.asarray(B.vertices, np.float64)
        fb_file = fb + (0 if fmt == "obj" else offset)  # OBJ indices are global already
        file_vertex = np.full(len(A.vertices), -1, np.int64)
        file_vertex[fa] = fb_file
        va = np.asarray(A.vertices, np.float64)
        same = (file_vertex[fa] == fb_file).all() and np.array_equal(
            va[fa], vb[fb], equal_nan=True)
        if not same:
            raise SceneDataError(f"{path}: mesh {name!r}: trimesh's vertices cannot be matched "
                                 "to the file's vertex list")
        used = np.unique(fa)
        remap = np.full(len(va), -1, np.int64)
        remap[used] = np.arange(used.size)
        # material names: OBJ usemtl (trimesh names the material of other formats' texture
        # coordinates "material_0": those have one material, "default")
        material = getattr(getattr(A.visual, "material", None), "name", None) \
            if fmt == "obj" else None
        uv = getattr(A.visual, "uv", None) if A.visual.kind == "texture" else None
        piece = _Piece(name=str(name), material=str(material) if material else None,
                       positions=va[used], faces=remap[fa], file_vertex=file_vertex[used])
        if uv is not None and len(uv) == len(va):
            uv = np.asarray(uv, np.float64)[used]
            piece.uv = np.stack([uv[:, 0], 1.0 - uv[:, 1]], axis=1)  # v up -> glTF's v down
        if fmt == "obj" and "\nvn " in text:
            piece.normals = np.asarray(A.vertex_normals, np.float64)[used]
        if fmt == "ply":
            props = _ply_properties(B)
            if {"nx", "ny", "nz"} <= set(props):
                nrm = np.stack([props[k] for k in ("nx", "ny", "nz")], axis=1)
                piece.normals = nrm[piece.file_vertex]
        pieces.append(piece)
        if fmt != "obj":
            offset += len(vb)
    if fmt == "obj":
        nverts = text.count("\nv ")
    elif fmt == "ply":
        nverts = len(next(iter(props.values()))) if props else offset
    else:
        nverts = offset
    top = max(int(p.file_vertex.max()) for p in pieces)
    if top >= nverts:
        raise SceneDataError(f"{path}: a face uses vertex {top}, but the file lists {nverts} "
                             "vertices")
    return pieces, nverts, props


def _ply_properties(mesh) -> dict[str, np.ndarray]:
    raw = (mesh.metadata.get("_ply_raw") or {}).get("vertex") or {}
    data = raw.get("data")
    if data is None:
        return {}
    names = data.dtype.names if isinstance(data, np.ndarray) else list(data)
    return {str(n): np.asarray(data[n]).reshape(-1) for n in (names or ())}


# ---------------------------------------------------------------- the illuminance
def _check_rows(what: str, arr: np.ndarray, row_name, columns: tuple[str, ...]) -> None:
    """NaN/Inf, negative or overflowing illuminance in a (V, k) table: the first bad
    cell, named by ``row_name(i)`` and its column."""
    for bad, why in ((~np.isfinite(arr), "NaN/Inf"), (arr < 0, "negative illuminance"),
                     (arr > MAX_PHOTOMETRIC,
                      f"illuminance above {MAX_PHOTOMETRIC:g} lux (float32 would overflow)")):
        if bad.any():
            r, c = (int(v) for v in np.argwhere(bad)[0])
            raise SceneDataError(f"{what}: {row_name(r)}, {columns[c]}: {why} "
                                 f"(value {plain(arr[r, c])})")


def _columns(k: int) -> tuple[str, ...]:
    names = ("E+ r", "E+ g", "E+ b", "E- r", "E- g", "E- b")
    return tuple(f"column {i + 1} ({names[i]})" for i in range(k))


def read_illuminance(path: Path) -> np.ndarray:
    """(V, 3) or (V, 6) float64 lux of an --illuminance file (CSV or NPY), checked."""
    suffix = path.suffix.lower()
    if suffix == ".npy":
        try:
            arr = np.load(path, allow_pickle=False)
        except FileNotFoundError:
            raise SceneReferenceError(f"{path}: no such file") from None
        except (OSError, ValueError, EOFError) as exc:
            raise SceneFileError(f"{path}: not a NumPy .npy array: {exc}") from None
        if arr.dtype.kind not in "iuf":
            raise SceneDataError(f"{path}: expected numbers, got an array of {arr.dtype}")
        if arr.ndim != 2 or arr.shape[1] not in (3, 6):
            raise SceneDataError(f"{path}: shape {tuple(arr.shape)}; expected (vertices, 3) "
                                 "(E+ r g b) or (vertices, 6) (E+ r g b, E- r g b), "
                                 + _VERTEX_ORDER)
        arr = arr.astype(np.float64)
        _check_rows(str(path), arr, lambda r: f"row {r}", _columns(arr.shape[1]))
        return arr
    if suffix != ".csv":
        raise OptionError(f"--illuminance {path}: expected a .csv or .npy file")
    rows, lines = [], []
    try:
        with open(path, newline="", encoding="utf-8-sig") as f:
            reader = csv.reader(f)
            header = False
            for cells in reader:
                cells = [c.strip() for c in cells]
                if not any(cells):
                    continue
                line = reader.line_num
                try:
                    values = [float(c) for c in cells]
                except ValueError:
                    if not rows and not header:  # a header line
                        header = True
                        continue
                    bad = next(i for i, c in enumerate(cells) if not _is_number(c))
                    raise SceneDataError(f"{path}: line {line}, column {bad + 1}: "
                                         f"{cells[bad]!r} is not a number") from None
                if len(values) not in (3, 6):
                    raise SceneDataError(
                        f"{path}: line {line}: {len(values)} columns; expected 3 (E+ r, g, b) "
                        "or 6 (E+ r, g, b, E- r, g, b), in lux")
                if rows and len(values) != len(rows[0]):
                    raise SceneDataError(f"{path}: line {line}: {len(values)} columns, but line "
                                         f"{lines[0]} has {len(rows[0])}")
                rows.append(values)
                lines.append(line)
    except FileNotFoundError:
        raise SceneReferenceError(f"{path}: no such file") from None
    except UnicodeDecodeError as exc:
        raise SceneFileError(f"{path}: not a text CSV file: {exc}") from None
    except csv.Error as exc:
        raise SceneFileError(f"{path}: corrupt CSV: {exc}") from None
    if not rows:
        raise SceneDataError(f"{path}: no rows; expected " + _VERTEX_ORDER)
    arr = np.asarray(rows, np.float64)
    _check_rows(str(path), arr, lambda r: f"line {lines[r]} (vertex {r})", _columns(arr.shape[1]))
    return arr


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def ply_illuminance(path: Path, props: dict[str, np.ndarray]) -> np.ndarray | None:
    """(V, 3) or (V, 6) lux from the PLY's vertex properties, or None without them."""
    cols = []
    for names, required in ((PLY_POS, True), (PLY_NEG, False)):
        have = [n for n in names if n in props]
        if not have:
            if required and any(n in props for n in PLY_NEG):
                raise SceneDataError(f"{path}: vertex properties {', '.join(PLY_NEG)} without "
                                     f"{', '.join(PLY_POS)}")
            continue
        if len(have) != 3:
            missing = [n for n in names if n not in props]
            raise SceneDataError(f"{path}: vertex property {missing[0]} is missing (the file "
                                 f"has {', '.join(have)})")
        cols.extend(props[n] for n in names)
    if not cols:
        return None
    arr = np.stack(cols, axis=1).astype(np.float64)
    _check_rows(str(path), arr, lambda r: f"vertex {r}",
                tuple(f"property {n}" for n in (*PLY_POS, *PLY_NEG)[:arr.shape[1]]))
    return arr


# ---------------------------------------------------------------- the materials
def read_materials(path: Path) -> tuple[dict, dict[str, dict]]:
    """(default entry, entries by material name) of a materials JSON, checked."""
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise SceneReferenceError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise SceneFileError(f"{path}: not a JSON materials file: {exc}") from None
    if not isinstance(doc, dict) or set(doc) - {"default", "materials"}:
        extra = sorted(set(doc) - {"default", "materials"}) if isinstance(doc, dict) else []
        why = f"unknown key {extra[0]!r}" if extra else "not an object"
        raise SceneDataError(f"{path}: {why}; expected {{\"default\": {{...}}, \"materials\": "
                             "{\"NAME\": {...}}}")
    base = path.parent
    default = _entry(path, "default", doc.get("default", {}), base)
    named = doc.get("materials", {})
    if not isinstance(named, dict):
        raise SceneDataError(f"{path}: materials must be an object of name: entry")
    return default, {str(k): _entry(path, f"materials.{k}", v, base) for k, v in named.items()}


def _entry(path: Path, where: str, e: Any, base: Path) -> dict:
    if not isinstance(e, dict):
        raise SceneDataError(f"{path}: {where} must be an object, got {e!r}")
    unknown = sorted(set(e) - set(MATERIAL_KEYS))
    if unknown:
        raise SceneDataError(f"{path}: {where}: unknown key {unknown[0]!r}; known: "
                             f"{', '.join(MATERIAL_KEYS)}")
    out: dict[str, Any] = {}
    for key in ("color", "self_luminance"):
        if key in e:
            v = e[key]
            if not isinstance(v, list) or len(v) != 3:
                raise SceneDataError(f"{path}: {where}.{key} must be [r, g, b], got {v!r}")
            out[key] = tuple(_nonneg(path, f"{where}.{key}", x) for x in v)
    if max(out.get("self_luminance", (0.0,))) > MAX_PHOTOMETRIC:
        raise SceneDataError(f"{path}: {where}.self_luminance is above {MAX_PHOTOMETRIC:g} "
                             "cd/m2 (float32 would overflow)")
    for key in ("kd", "ktd"):
        if key in e:
            out[key] = _nonneg(path, f"{where}.{key}", e[key])
    if "double_sided" in e:
        if not isinstance(e["double_sided"], bool):
            raise SceneDataError(f"{path}: {where}.double_sided must be true or false")
        out["double_sided"] = e["double_sided"]
    if "texture" in e:
        if not isinstance(e["texture"], str) or not e["texture"]:
            raise SceneDataError(f"{path}: {where}.texture must be an image path")
        out["texture"] = base / e["texture"]
    return out


def _nonneg(path: Path, where: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise SceneDataError(f"{path}: {where} must be a finite number, got {v!r}")
    if v < 0:
        raise SceneDataError(f"{path}: {where} is negative ({plain(v)})")
    return float(v)


# ---------------------------------------------------------------- convert
def _same(a: Path, b: Path) -> bool:
    try:
        return a.exists() and b.exists() and os.path.samefile(a, b)
    except OSError:
        return False


def convert_mesh(mesh: str | os.PathLike, output: str | os.PathLike, *,
                 illuminance: str | os.PathLike | None = None,
                 materials: str | os.PathLike | None = None,
                 overwrite: bool = False) -> dict:
    """Convert ``mesh`` to the gpubake scene ``output`` (.glb); returns a summary
    (counts, where the illuminance came from, the materials)."""
    mesh, output = Path(mesh), Path(output)
    ill_path = Path(illuminance) if illuminance is not None else None
    mat_path = Path(materials) if materials is not None else None
    if mesh.suffix.lower() not in FORMATS:
        raise SceneFileError(f"{mesh}: not a mesh convert reads (by its suffix: "
                             f"{', '.join(FORMATS)})")
    if not mesh.is_file():
        raise SceneFileError(f"{mesh}: no such file" if not mesh.exists() else
                             f"{mesh}: not a file")
    if output.suffix.lower() != ".glb":
        raise OptionError(f"-o {output}: convert writes a .glb file (name it scene.glb)")
    if output.is_dir():
        raise OptionError(f"-o {output}: is a folder; give the .glb file to write")
    inputs = [p for p in (mesh, ill_path, mat_path) if p is not None]
    if mesh.suffix.lower() == ".obj":
        inputs += sorted(mesh.parent.glob("*.mtl"))
    for p in inputs:
        if _same(p, output):
            raise OptionError(f"-o {output}: is an input of this conversion ({p}); choose "
                              "another name (--overwrite does not change this)")
    if output.exists() and not overwrite:
        raise OptionError(f"-o {output}: exists; pass --overwrite to replace it")

    mat_default, mat_named = read_materials(mat_path) if mat_path else ({}, {})
    for e in (mat_default, *mat_named.values()):
        t = e.get("texture")
        if t is not None and _same(t, output):
            raise OptionError(f"-o {output}: is an input of this conversion ({t})")
    pieces, nverts, props = read_mesh(mesh)
    from_ply = ply_illuminance(mesh, props) if props else None
    if ill_path is not None and from_ply is not None:
        raise OptionError(f"--illuminance {ill_path}: {mesh} has illuminance vertex properties "
                          "already; give one or the other")
    if ill_path is not None:
        table, source = read_illuminance(ill_path), str(ill_path)
    elif from_ply is not None:
        table, source = from_ply, f"{mesh} vertex properties"
    else:
        raise SceneDataError(
            f"{mesh}: no per-vertex illuminance: give --illuminance FILE (CSV or NPY, "
            f"{_VERTEX_ORDER}: E+ r g b, optionally E- r g b, lux), or a PLY with vertex "
            f"properties {', '.join(PLY_POS)} (and {', '.join(PLY_NEG)})")
    if table.shape[0] != nverts:
        raise SceneDataError(f"{source}: {table.shape[0]} rows, but {mesh} has {nverts} "
                             f"vertices ({_VERTEX_ORDER})")
    two_sided = table.shape[1] == 6

    names = sorted({p.material for p in pieces if p.material})
    unknown = sorted(set(mat_named) - set(names))
    if unknown:
        raise SceneReferenceError(
            f"{mat_path}: materials.{unknown[0]}: {mesh} has no material of that name (its "
            f"materials: {', '.join(names) or 'none'}"
            + ("; an OBJ's material names come from its .mtl file" if not names else "") + ")")

    mat_index: dict[str, int] = {}
    mat_specs: list[MaterialSpec] = []
    tex_specs: list[TextureSpec] = []
    tex_index: dict[str, int] = {}
    mesh_specs: list[MeshSpec] = []
    summary_mats = []
    for p in pieces:
        key = p.material or "default"
        entry = mat_named.get(p.material or "", mat_default)
        where = f"{mesh}: mesh {p.name!r}"
        _check_vertices(where, p)
        if key not in mat_index:
            tex = None
            if "texture" in entry:
                tpath = entry["texture"]
                tkey = os.path.realpath(tpath)
                if tkey not in tex_index:
                    texture_file(f"{mat_path}: material {key!r}", tpath)  # decodes: checked
                    tex_index[tkey] = len(tex_specs)
                    tex_specs.append(TextureSpec(data=Path(tpath).read_bytes(),
                                                 fmt=Path(tpath).suffix.lstrip(".").lower()))
                tex = tex_index[tkey]
            mat_index[key] = len(mat_specs)
            mat_specs.append(MaterialSpec(
                name=key, color=entry.get("color", (1.0, 1.0, 1.0)), kd=entry.get("kd", 1.0),
                ktd=entry.get("ktd", 0.0),
                self_luminance=entry.get("self_luminance", (0.0, 0.0, 0.0)), texture=tex,
                double_sided=entry.get("double_sided", two_sided)))
            summary_mats.append(key)
        spec = mat_specs[mat_index[key]]
        if spec.texture is not None and p.uv is None:
            raise SceneDataError(f"{where}: material {key!r} has a texture ({mat_path}) but the "
                                 "mesh has no texture coordinates")
        rows = table[p.file_vertex]
        mesh_specs.append(MeshSpec(
            positions=p.positions, indices=p.faces, e_pos=rows[:, :3],
            e_neg=rows[:, 3:] if two_sided else None, uv0=p.uv, normals=p.normals,
            material=mat_index[key], name=p.name))
    spec = SceneSpec(meshes=mesh_specs, materials=mat_specs, textures=tex_specs,
                     generator="gpubake convert")
    data = glb_bytes(*build_gltf(spec))
    with atomic_path(output) as tmp:
        Path(tmp).write_bytes(data)
        try:
            scene = load_gltf(tmp)  # what `gpubake bake` will read
        except GpubakeError as exc:
            raise type(exc)(f"{output}: the converted scene does not load (a bug of "
                            f"convert): {str(exc).replace(tmp, str(output))}") from None
    return {"output": str(output), "meshes": len(scene.meshes),
            "triangles": scene.triangle_count, "vertices": nverts,
            "materials": summary_mats, "illuminance": source,
            "illuminance_neg": two_sided, "textures": len(tex_specs)}


def _check_vertices(where: str, p: _Piece) -> None:
    """NaN/Inf (or float32 overflow: glTF stores float32) in positions, normals and
    texture coordinates, named by the file's vertex."""
    for what, arr in (("position", p.positions), ("normal", p.normals),
                      ("texture coordinate", p.uv)):
        if arr is None:
            continue
        with np.errstate(over="ignore"):
            bad = ~np.isfinite(arr.astype(np.float32))
        if bad.any():
            r, c = (int(v) for v in np.argwhere(bad)[0])
            raise SceneDataError(f"{where}: vertex {int(p.file_vertex[r])}: {what} component "
                                 f"{c} is NaN/Inf or beyond float32 (value {plain(arr[r, c])})")


__all__ = ["FORMATS", "MATERIAL_KEYS", "convert_mesh", "read_illuminance", "read_materials",
           "read_mesh"]
