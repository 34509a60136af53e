"""Scenes built from arrays in memory: what a GI solver written in Python hands gpubake
instead of writing a glTF file (the Python API, README "Python API").

:class:`Mesh` and :class:`Material` describe the input the way SCENE_FORMAT.md does
(one mesh is one glTF primitive in world space; a material carries the method's
``color``, ``kd``, ``ktd``, ``self_luminance`` and an ordinary texture);
:meth:`Scene.from_meshes` / :meth:`Scene.from_arrays` check them with the glTF
loader's own checks (:mod:`gpubake.exchange.gltf`: component counts, NaN/Inf,
negative or overflowing illuminance, count mismatches, indices out of range) and build
the same :class:`gpubake.stages.Scene` the loader builds, so a scene from arrays and
the same scene written to a ``.glb`` bake to the same bytes. Messages name
``<arrays>`` where the loader names the file, then the mesh (name and index), the
argument (``positions``, ``illuminance_pos``...) and the first bad element.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import SceneDataError, SceneFileError, SceneReferenceError
from ..post import srgb_decode
from ..stages import (
    CLAMP_TO_EDGE,
    IN_MEMORY,
    MIRRORED_REPEAT,
    REPEAT,
    Camera,
    MeshInfo,
    Texture,
)
from ..stages import Material as _Material
from ..stages import Scene as _Scene
from .gltf import (
    assemble_scene,
    check_attribute,
    check_number,
    check_primitive,
    check_self_luminance,
    load_gltf,
    place_primitive,
)
from .images import MAX_TEXTURE_PIXELS, decode_image

#: the arguments' names of the glTF attributes (what messages call them)
LABELS = {"POSITION": "positions", "NORMAL": "normals", "TEXCOORD_0": "uv0",
          "TEXCOORD_1": "uv1", "_ILLUMINANCE_POS": "illuminance_pos",
          "_ILLUMINANCE_NEG": "illuminance_neg"}
WRAPS = {"repeat": REPEAT, "clamp": CLAMP_TO_EDGE, "mirror": MIRRORED_REPEAT}


@dataclass(frozen=True, eq=False)
class Material:
    """A surface's optical parameters (SCENE_FORMAT.md), as a glTF material holds them.

    color: common factor of reflection, transmission and self-luminance (RGB, default 1;
    glTF's ``baseColorFactor``). kd, ktd: diffuse reflection and transmission
    coefficients (default 1 and 0). self_luminance: cd/m^2 RGB (default 0). texture:
    the ordinary texture modulating ``color``: an (H, W, 3) array (uint8 or uint16:
    sRGB-encoded, as an 8/16-bit PNG; float: linear, as an EXR; (H, W) grey and an
    (H, W, 4) alpha channel are accepted, alpha ignored; row 0 is the top of the image,
    where ``uv0`` v = 0), or the path of an image file (PNG, JPEG, EXR, HDR); a textured
    material's meshes need ``uv0``. wrap: how ``uv0`` outside [0, 1] repeats: "repeat"
    (default), "clamp" or "mirror", or a pair (s, t). double_sided: bake the negative
    side too (a second face per triangle, shown from behind); None (default): when a
    mesh using the material has ``illuminance_neg``.

    Materials are compared by identity: meshes that share one Material object share
    the material (and its texture).
    """

    name: str = "material"
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    kd: float = 1.0
    ktd: float = 0.0
    self_luminance: tuple[float, float, float] = (0.0, 0.0, 0.0)
    texture: Any = None  # np.ndarray | str | os.PathLike | None
    wrap: str | tuple[str, str] = "repeat"
    double_sided: bool | None = None


@dataclass(frozen=True, eq=False)
class Mesh:
    """One mesh in world space (metres, +Y up), glTF's primitive as arrays.

    positions: (V, 3). indices: (T, 3) (or flat (3T,)) integer vertex indices, or None
    for a triangle soup (V a multiple of 3). illuminance_pos: (V, 3) lux, linear RGB,
    the positive side (required). normals: (V, 3), define the positive side (without
    them, counter-clockwise winding does). illuminance_neg: (V, 3) lux of the negative
    side (default 0). uv0: (V, 2) texture coordinates (glTF's: u right, v down from the
    image's top-left corner; may be tiled far outside [0, 1]). uv1: (V, 2) lightmap
    layout in [0, 1] (default: xatlas makes one). material: a :class:`Material`
    (default: color 1, kd 1, ktd 0). name: shown in messages and report.json.
    """

    positions: Any
    indices: Any
    illuminance_pos: Any
    normals: Any = None
    illuminance_neg: Any = None
    uv0: Any = None
    uv1: Any = None
    material: Material | None = None
    name: str = "mesh"


class Scene(_Scene):
    """A validated scene, ready to bake (:func:`gpubake.bake`): the
    :class:`gpubake.stages.Scene` the pipeline's stages take, with constructors from
    arrays (:meth:`from_arrays`, :meth:`from_meshes`) and from a file
    (:meth:`from_file`)."""

    @classmethod
    def from_arrays(cls, *, positions: Any, indices: Any, illuminance_pos: Any,
                    normals: Any = None, illuminance_neg: Any = None, uv0: Any = None,
                    uv1: Any = None, material: Material | None = None, name: str = "mesh",
                    camera: Camera | None = None) -> Scene:
        """A scene of one mesh (the arguments of :class:`Mesh`)."""
        return cls.from_meshes([Mesh(positions=positions, indices=indices,
                                     illuminance_pos=illuminance_pos, normals=normals,
                                     illuminance_neg=illuminance_neg, uv0=uv0, uv1=uv1,
                                     material=material, name=name)], camera=camera)

    @classmethod
    def from_meshes(cls, meshes: Iterable[Mesh], *, camera: Camera | None = None) -> Scene:
        """A scene of several meshes and their materials. camera: the outputs'
        viewpoint (:class:`gpubake.Camera`). Raises :class:`~gpubake.errors.SceneDataError`
        (bad arrays or material values), :class:`~gpubake.errors.SceneReferenceError` or
        :class:`~gpubake.errors.SceneFileError` (a texture file missing or undecodable)."""
        return _as(cls, build_scene(list(meshes), camera=camera))

    @classmethod
    def from_file(cls, path: str | os.PathLike) -> Scene:
        """A .glb/.gltf scene, loaded and validated (:func:`gpubake.exchange.gltf.load_gltf`)."""
        return _as(cls, load_gltf(path))


def _as(cls: type, scene: _Scene) -> Any:
    return cls(**{f.name: getattr(scene, f.name) for f in fields(scene)})


# ---------------------------------------------------------------- checks
def _array(where: str, name: str, value: Any, ncomp: int) -> np.ndarray:
    """A (V, ncomp) numeric array of a mesh's attribute ``name`` (glTF name), checked
    as the loader checks an accessor (float64)."""
    label = LABELS[name]
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError) as exc:
        raise SceneDataError(f"{IN_MEMORY}: {where}: attribute {label}: not an array of "
                             f"numbers ({exc})") from None
    if arr.dtype.kind not in "iuf":
        raise SceneDataError(f"{IN_MEMORY}: {where}: attribute {label}: expected numbers, "
                             f"got an array of {arr.dtype}")
    if arr.ndim != 2:
        raise SceneDataError(f"{IN_MEMORY}: {where}: attribute {label} must be a (V, {ncomp}) "
                             f"array, got shape {tuple(arr.shape)}")
    return check_attribute(IN_MEMORY, where, name, arr, LABELS)


def _indices(where: str, value: Any) -> np.ndarray | None:
    if value is None:
        return None
    idx = np.asarray(value)
    if idx.size == 0 and idx.dtype.kind == "f":  # [] is float64 to NumPy: no triangles
        idx = idx.astype(np.int64)
    if idx.dtype.kind not in "iu":
        raise SceneDataError(f"{IN_MEMORY}: {where}: indices must be integers, got an array of "
                             f"{idx.dtype}")
    if not (idx.ndim == 1 or (idx.ndim == 2 and idx.shape[1] == 3)):
        raise SceneDataError(f"{IN_MEMORY}: {where}: indices must be a (T, 3) array (or flat), "
                             f"got shape {tuple(idx.shape)}")
    if idx.dtype == np.uint64 and idx.size and int(idx.max()) > np.iinfo(np.int64).max:
        k = int(np.argmax(idx.reshape(-1) > np.iinfo(np.int64).max))
        raise SceneDataError(f"{IN_MEMORY}: {where}: indices: index out of range at element "
                             f"{k} (value {int(idx.reshape(-1)[k])})")
    return idx.reshape(-1).astype(np.int64)


def _triple(where: str, value: Any, name: str) -> tuple[float, float, float]:
    try:
        items = list(value)
    except TypeError:
        items = []
    if len(items) != 3:
        raise SceneDataError(f"{IN_MEMORY}: {where}: {name} must be [r, g, b], got {value!r}")
    return tuple(check_number(IN_MEMORY, where, v, name) for v in items)  # type: ignore


def _wrap(where: str, value: Any) -> tuple[int, int]:
    try:
        pair = (value, value) if isinstance(value, (str, int)) else tuple(value)
    except TypeError:
        pair = ()
    if len(pair) != 2:
        raise SceneDataError(f"{IN_MEMORY}: {where}: wrap must be one mode or (s, t), got "
                             f"{value!r}")
    out = []
    for w in pair:
        if isinstance(w, str) and w.strip().lower() in WRAPS:
            out.append(WRAPS[w.strip().lower()])
        elif isinstance(w, int) and not isinstance(w, bool) and w in WRAPS.values():
            out.append(int(w))
        else:
            raise SceneDataError(f"{IN_MEMORY}: {where}: wrap {w!r} is not one of "
                                 f"{', '.join(WRAPS)}")
    return out[0], out[1]


def texture_pixels(what: str, value: Any) -> np.ndarray:
    """(H, W, 3) float32 linear RGB of a texture given as pixels (uint8/uint16: sRGB
    decoded as the loader decodes an 8/16-bit PNG; float: linear). what: the message's
    prefix."""
    if isinstance(value, (bytes, bytearray, memoryview)):
        raise SceneDataError(f"{what}: texture must be an image path (str or pathlib.Path) "
                             f"or an (H, W, 3) array of pixels, got {type(value).__name__}")
    a = np.asarray(value)
    if a.ndim == 2:
        a = a[:, :, None]
    if a.ndim != 3 or a.shape[2] not in (1, 3, 4):
        raise SceneDataError(f"{what}: texture must be an (H, W, 3) array of pixels, got "
                             f"shape {tuple(np.shape(value))}")
    h, w = a.shape[:2]
    if h * w == 0:
        raise SceneDataError(f"{what}: texture has no pixels (shape {tuple(a.shape)})")
    if h * w > MAX_TEXTURE_PIXELS:
        raise SceneDataError(f"{what}: texture of {w} x {h} pixels is more than the "
                             f"{MAX_TEXTURE_PIXELS:,} a texture may have")
    rgb = a[:, :, :3] if a.shape[2] >= 3 else np.repeat(a[:, :, :1], 3, axis=2)
    if rgb.dtype == np.uint8 or rgb.dtype == np.uint16:
        # integer pixels to [0, 1] as OpenImageIO reads a PNG (x * float32(1/max)), then sRGB
        scale = np.float32(1 / np.iinfo(rgb.dtype).max)
        return np.ascontiguousarray(srgb_decode(rgb.astype(np.float32) * scale), np.float32)
    if rgb.dtype.kind != "f":
        raise SceneDataError(f"{what}: texture pixels must be uint8 or uint16 (sRGB) or float "
                             f"(linear), got {rgb.dtype}")
    px = rgb.astype(np.float32)
    bad = ~np.isfinite(px) | (px < 0)
    if bad.any():
        r, c, ch = (int(v) for v in np.argwhere(bad)[0])
        raise SceneDataError(f"{what}: texture has a NaN/Inf or negative value at row {r}, "
                             f"column {c} (channel {ch})")
    return np.ascontiguousarray(px)


def texture_file(what: str, path: str | os.PathLike) -> np.ndarray:
    """(H, W, 3) float32 linear RGB of an image file, decoded as the loader decodes an
    image (SceneReferenceError: missing; SceneFileError: not an image)."""
    p = Path(os.fspath(path))
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise SceneReferenceError(f"{what}: texture {p}: {exc.strerror or exc}") from None
    try:
        return decode_image(data, p.suffix)
    except Exception as exc:  # noqa: BLE001
        raise SceneFileError(f"{what}: texture {p}: cannot decode image: {exc}") from None


# ---------------------------------------------------------------- the scene
def build_scene(meshes: list[Mesh], *, camera: Camera | None = None) -> _Scene:
    """The :class:`gpubake.stages.Scene` of ``meshes`` (see :meth:`Scene.from_meshes`)."""
    if not meshes:
        raise SceneDataError(f"{IN_MEMORY}: the scene has no meshes")
    if camera is not None and not isinstance(camera, Camera):
        raise TypeError(f"camera must be a gpubake.Camera, not {type(camera).__name__}")
    default = Material(name="default")
    order: dict[int, int] = {}  # id(Material) -> material index, in order of first use
    given: list[Material] = []
    users: list[list[int]] = []  # meshes of each material
    pieces, material_of, infos = [], [], []
    first = 0
    for i, m in enumerate(meshes):
        if not isinstance(m, Mesh):
            raise TypeError(f"meshes[{i}] is a {type(m).__name__}, not a gpubake.Mesh")
        where = f"mesh {str(m.name)!r} (index {i})"
        data = {}
        for name, arg, ncomp in (("POSITION", m.positions, 3), ("NORMAL", m.normals, 3),
                                 ("TEXCOORD_0", m.uv0, 2), ("TEXCOORD_1", m.uv1, 2),
                                 ("_ILLUMINANCE_POS", m.illuminance_pos, 3),
                                 ("_ILLUMINANCE_NEG", m.illuminance_neg, 3)):
            if arg is None:
                if name in ("POSITION", "_ILLUMINANCE_POS"):
                    raise SceneDataError(f"{IN_MEMORY}: {where}: missing attribute "
                                         f"{LABELS[name]}")
                continue
            data[name] = _array(where, name, arg, ncomp)
        tri = check_primitive(IN_MEMORY, where, data, _indices(where, m.indices), LABELS)
        mat = m.material if m.material is not None else default
        if not isinstance(mat, Material):
            raise TypeError(f"{where}: material is a {type(mat).__name__}, not a "
                            "gpubake.Material")
        if id(mat) not in order:
            order[id(mat)] = len(given)
            given.append(mat)
            users.append([])
        mi = order[id(mat)]
        users[mi].append(i)
        if mat.texture is not None and "TEXCOORD_0" not in data:
            raise SceneDataError(f"{IN_MEMORY}: {where}: material {mi} ({mat.name!r}) is "
                                 "textured but the mesh has no uv0")
        piece = place_primitive(data, tri, np.eye(4))
        t = piece["positions"].shape[0]
        pieces.append(piece)
        material_of.append(mi)
        infos.append(MeshInfo(
            name=str(m.name), mesh_index=i, primitive_index=0, node_index=i, material=mi,
            first_triangle=first, triangle_count=t, has_uv0="TEXCOORD_0" in data,
            has_uv1="TEXCOORD_1" in data, has_e_neg="_ILLUMINANCE_NEG" in data))
        first += t
    materials, textures, files = _materials(given, users, infos)
    return assemble_scene(IN_MEMORY, pieces, list(range(len(infos))), material_of, infos,
                          materials, textures, camera=camera, source_files=tuple(files))


def _materials(given: list[Material], users: list[list[int]], infos: list[MeshInfo]):
    """The stages' materials and the decoded textures (one per texture object or file),
    in order of first use; the texture files (inputs of the bake)."""
    materials, textures, files = [], [], []
    tex_index: dict[Any, int] = {}
    for mi, mat in enumerate(given):
        where = f"material {mi} ({str(mat.name)!r})"
        what = f"{IN_MEMORY}: {where}"
        color = _triple(where, mat.color, "color")
        kd = check_number(IN_MEMORY, where, mat.kd, "kd")
        ktd = check_number(IN_MEMORY, where, mat.ktd, "ktd")
        sl = _triple(where, mat.self_luminance, "self_luminance")
        check_self_luminance(IN_MEMORY, where, sl, "self_luminance")
        wrap_s, wrap_t = _wrap(where, mat.wrap)
        tex = None
        if mat.texture is not None:
            if isinstance(mat.texture, (str, os.PathLike)):
                key: Any = ("file", os.path.realpath(os.fspath(mat.texture)), wrap_s, wrap_t)
            else:
                key = ("array", id(mat.texture), wrap_s, wrap_t)
            if key not in tex_index:
                if key[0] == "file":
                    pixels = texture_file(what, mat.texture)
                    name = os.path.basename(os.fspath(mat.texture))
                    # absolute (the working directory may change before the bake)
                    files.append(os.path.abspath(os.fspath(mat.texture)))
                else:
                    pixels = texture_pixels(what, mat.texture)
                    name = f"{mat.name}.texture"
                tex_index[key] = len(textures)
                textures.append(Texture(name=name, pixels=pixels, wrap_s=wrap_s,
                                        wrap_t=wrap_t))
            tex = tex_index[key]
        two = mat.double_sided
        if two is None:
            two = any(infos[i].has_e_neg for i in users[mi])
        elif not isinstance(two, (bool, np.bool_)):
            raise SceneDataError(f"{what}: double_sided must be True, False or "
                                 f"None (from the illuminance given), got {two!r}")
        materials.append(_Material(name=str(mat.name), color=color, kd=kd, ktd=ktd,
                                   self_luminance=sl, texture=tex, double_sided=bool(two)))
    return materials, textures, files


__all__ = ["LABELS", "Material", "Mesh", "Scene", "build_scene", "texture_file",
           "texture_pixels"]
