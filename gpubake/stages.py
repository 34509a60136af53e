"""Stage objects: frozen dataclasses of NumPy arrays passed between pipeline stages.

Conventions used everywhere in gpubake:

* Triangles are a *soup*: every per-corner attribute has shape ``(T, 3, k)``.
  Corner order is counter-clockwise seen from the **positive side** (the loader
  flips triangles whose glTF ``NORMAL`` disagrees with their winding).
* Page texel space: ``x`` to the right, ``y`` downwards from the top-left
  corner of the page image, texel ``(i, j)`` covers ``[i, i+1) x [j, j+1)``,
  its centre is ``(i + 0.5, j + 0.5)``. Row ``j`` of every page array is image
  row ``j`` from the top (what OpenImageIO writes first).
* Texture space (TEXCOORD_0) is glTF's: ``u`` right, ``v`` down, ``(0, 0)`` is
  the top-left corner of the image.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from typing import Protocol

import numpy as np

# glTF sampler wrap modes (GL enums)
REPEAT = 10497
CLAMP_TO_EDGE = 33071
MIRRORED_REPEAT = 33648
WRAP_MODES = {REPEAT: "repeat", CLAMP_TO_EDGE: "clamp", MIRRORED_REPEAT: "mirror"}
#: texture periods (in texture coordinates) a coordinate may move by without changing
#: the lookup: any whole number under REPEAT, an even one under MIRRORED_REPEAT, none
#: (inf) under CLAMP_TO_EDGE
WRAP_PERIOD = {REPEAT: 1.0, MIRRORED_REPEAT: 2.0, CLAMP_TO_EDGE: float("inf")}


@dataclass(frozen=True)
class Texture:
    """A decoded source texture.

    pixels: (H, W, 3) float32, *linear* RGB (sRGB 8-bit images are decoded),
    row 0 is the top of the image (glTF v = 0).
    """

    name: str
    pixels: np.ndarray
    wrap_s: int = REPEAT
    wrap_t: int = REPEAT

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        return int(self.pixels.shape[1]), int(self.pixels.shape[0])


@dataclass(frozen=True)
class Material:
    """The method's optical parameters of a surface (SCENE_FORMAT.md)."""

    name: str
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    kd: float = 1.0
    ktd: float = 0.0
    self_luminance: tuple[float, float, float] = (0.0, 0.0, 0.0)
    texture: int | None = None  # index into Scene.textures
    double_sided: bool = False

    @property
    def textured(self) -> bool:
        return self.texture is not None

    @property
    def transmissive(self) -> bool:
        return self.ktd > 0.0

    @property
    def emissive(self) -> bool:
        return max(self.self_luminance) > 0.0

    def features(self) -> tuple[str, ...]:
        """Shader features this material needs (defines of the bake variant)."""
        out = []
        if self.textured:
            out.append("TEXTURED")
        if self.transmissive:
            out.append("TRANSMISSIVE")
        if self.emissive:
            out.append("EMISSIVE")
        return tuple(out)


def draw_groups(materials) -> np.ndarray:
    """(M,) int64 draw group of each material: materials with the same shader variant
    (features) and texture are baked in one draw call, their parameters read from a
    material table; the layout sorts faces by it."""
    keys: dict[tuple, int] = {}
    return np.array([keys.setdefault((m.features(), -1 if m.texture is None else m.texture),
                                     len(keys)) for m in materials], np.int64)


@dataclass(frozen=True)
class MeshInfo:
    """One drawn object: a glTF primitive instanced by a node."""

    name: str
    mesh_index: int
    primitive_index: int
    node_index: int
    material: int
    first_triangle: int
    triangle_count: int
    has_uv0: bool
    has_uv1: bool
    has_e_neg: bool


@dataclass(frozen=True)
class Camera:
    position: tuple[float, float, float]
    target: tuple[float, float, float]
    up: tuple[float, float, float]
    yfov_rad: float
    aspect: float = 4.0 / 3.0
    name: str = "camera"
    up_default: bool = False  # the file named no up vector: up is the file's up axis


#: ``Scene.path`` of a scene built from arrays in memory (``gpubake.Scene.from_arrays``,
#: ``from_meshes``): messages name it where they name a file, report.json says "arrays"
IN_MEMORY = "<arrays>"


@dataclass(frozen=True)
class Scene:
    """A loaded, validated scene flattened to world space.

    path: the scene file, or :data:`IN_MEMORY` for a scene built from arrays.

    positions: (T, 3, 3) float64, metres, world space.
    uv0:       (T, 3, 2) float64, TEXCOORD_0 (zeros where the mesh has none).
    uv1:       (T, 3, 2) float64, TEXCOORD_1 (zeros where the mesh has none).
    e_pos:     (T, 3, 3) float32, illuminance of the positive side, lux.
    e_neg:     (T, 3, 3) float32, illuminance of the negative side, lux.
    material:  (T,) int32, index into ``materials``.
    mesh:      (T,) int32, index into ``meshes``.
    """

    path: str
    positions: np.ndarray
    uv0: np.ndarray
    uv1: np.ndarray
    e_pos: np.ndarray
    e_neg: np.ndarray
    material: np.ndarray
    mesh: np.ndarray
    meshes: tuple[MeshInfo, ...]
    materials: tuple[Material, ...]
    textures: tuple[Texture, ...]
    camera: Camera | None = None
    degenerate_3d: int = 0
    degenerate_uv0: int = 0
    skipped_primitives: tuple[str, ...] = ()
    notes: tuple[str, ...] = ()  # what of the file was read and is not used (COLOR_0...)
    source_files: tuple[str, ...] = ()

    @property
    def triangle_count(self) -> int:
        return int(self.positions.shape[0])

    @property
    def in_memory(self) -> bool:
        """Built from arrays (no scene file)."""
        return self.path == IN_MEMORY


@dataclass(frozen=True)
class Layout:
    """Where every baked face lands in the lightmap pages.

    A *face* is one side of a source triangle: side 0 shows the positive side,
    side 1 (only for two-sided surfaces whose sides differ) the negative side,
    with its corner order reversed so that it is counter-clockwise seen from
    the negative side.

    face_tri:   (F,) int32, source triangle of each face.
    face_side:  (F,) int8, 0 = positive side, 1 = negative side.
    face_page:  (F,) int32, page index.
    face_xy:    (F, 3, 2) float32, page texel coordinates of the face corners
                (x right, y down; corner order already reversed for side 1).
    face_chart: (F,) int32, chart index.
    chart_page: (C,) int32; chart_rect: (C, 4) int32 (x, y, w, h) in texels;
    chart_density: (C,) float64, texels per metre chosen for each chart.
    page_sizes: (P, 2) int32, (width, height) of each page.

    Faces are sorted by (page, draw group, material): the face index is the draw order,
    which decides ownership ties identically on the GPU and in the reference.
    """

    face_tri: np.ndarray
    face_side: np.ndarray
    face_page: np.ndarray
    face_xy: np.ndarray
    face_chart: np.ndarray
    chart_page: np.ndarray
    chart_rect: np.ndarray
    chart_density: np.ndarray
    page_sizes: np.ndarray
    padding: int
    warnings: tuple[str, ...] = ()
    face_baked: np.ndarray | None = None  # (F,) bool: drawn (False: shares a duplicate's texels)
    chart_scale: np.ndarray | None = None  # (C,) density factor chosen by minimisation
    chart_constant: np.ndarray | None = None  # (C,) bool: baked as a 4x4 constant block
    chart_rep: np.ndarray | None = None  # (C,) int: chart whose texels this chart shares
    # (C,) bool: texel centres are the source texture's texel centres (gpubake.align)
    chart_aligned: np.ndarray | None = None
    # the rings of split pieces (gpubake.layout._ring_faces): parts of the neighbouring
    # pieces' faces drawn with a piece, not exported; sorted by page. (R,) source
    # triangle, side, page, owner (the face whose texels they fill); (R, 3, 3) float64
    # barycentrics of each corner in its face; (R, 3, 2) float32 page coordinates
    ring_tri: np.ndarray | None = None
    ring_side: np.ndarray | None = None
    ring_bary: np.ndarray | None = None
    ring_xy: np.ndarray | None = None
    ring_page: np.ndarray | None = None
    ring_owner: np.ndarray | None = None

    @property
    def page_count(self) -> int:
        return int(self.page_sizes.shape[0])

    @property
    def face_count(self) -> int:
        return int(self.face_tri.shape[0])

    @cached_property
    def page_face_bounds(self) -> np.ndarray:
        """(P, 2) int64: each page's baked faces are ``bounds[p, 0] .. bounds[p, 1] - 1``
        (faces sorted by page, baked faces first). Computed once per layout: a search over
        every face per page draw cost seconds at 4M faces."""
        baked = np.ones(self.face_count, bool) if self.face_baked is None else self.face_baked
        key = self.face_page.astype(np.int64) * 2 + (~baked)
        pages = np.arange(self.page_count, dtype=np.int64) * 2
        return np.stack([np.searchsorted(key, pages), np.searchsorted(key, pages + 1)], axis=1)


@dataclass(frozen=True)
class FaceData:
    """Per-face inputs of the bake, derived from a Scene and a Layout.

    xy:    (F, 3, 2) float32 page texel coordinates.
    e_front/e_back: (F, 3, 3) float32 illuminance of the shown side / the other side.
    uv0:   (F, 3, 2) float64, TEXCOORD_0 shifted per face by a whole number of
           texture periods (the GL bake further splits it into whole texture
           pixels and a float32 remainder, see gl.bake.texture_pixel_coords).
    material: (F,) int32.
    """

    xy: np.ndarray
    e_front: np.ndarray
    e_back: np.ndarray
    uv0: np.ndarray
    material: np.ndarray


@dataclass(frozen=True)
class BakedPage:
    """One baked page.

    luminance: (H, W, 3) float32, L in cd/m^2 (0 where not covered); the GL baker
               hands out the RGB view of its RGBA read-back buffer (not C-contiguous).
    covered:   (H, W) bool, texels that some face owns.
    owner:     (H, W) int32, owning face index, -1 where not covered.
    """

    index: int
    luminance: np.ndarray
    covered: np.ndarray
    owner: np.ndarray


class PageBaker(Protocol):
    """What the pipeline bakes pages with: ``baker(index, size, faces, first_face)``.

    ``index``: page index; ``size``: (width, height) in texels; ``faces``: the page's
    faces (sorted by draw group, see :func:`draw_groups`); ``first_face``: global index
    of ``faces``' first face: the returned owner map holds ``first_face + i`` (-1 where
    nothing is covered).

    Optional, looked up with ``getattr`` (not part of the protocol's type check):

    * ``renderer: str``: what report.json names as the renderer;
    * ``prepare(scene, layout) -> None``: called once per layout, before the pages
      of that layout are baked (e.g. to check limits or upload the scene's textures);
    * ``accepts_owner_hint: bool``: the baker takes ``owner_hint=`` (H, W) int32, its own
      owner map of an earlier draw of the same page, and returns the same bits using it
      (a redraw that skips resolving ownership).

    :class:`gpubake.gl.bake.GLBaker` is one (its ``__call__`` is ``bake_page``).
    """

    def __call__(self, index: int, size: tuple[int, int], faces: FaceData,
                 first_face: int) -> BakedPage: ...


ProgressFn = Callable[[str, int, int], None]
"""Progress callback: ``progress(stage, done, total)``, e.g. ("bake", 3, 12)."""


@dataclass(frozen=True)
class ExportMesh:
    """What the exporters write: baked faces in world space with page coordinates.

    positions: (F, 3, 3) float64 world-space corners, counter-clockwise seen
               from the side the face shows.
    page_uv:   (F, 3, 2) float64 page coordinates normalised to [0, 1],
               glTF/image convention (u right, v down from the top-left);
               VRML/X3D use t = 1 - v.
    page:      (F,) int32 page index of each face.
    object_id: (F,) int32 index into ``object_names`` (source mesh instance).
    page_files: file name (relative to the output folder) of each page image.
    page_sizes: (P, 2) int32 (width, height) in texels.
    camera: optional viewpoint.
    """

    positions: np.ndarray
    page_uv: np.ndarray
    page: np.ndarray
    object_id: np.ndarray
    object_names: tuple[str, ...]
    page_files: tuple[str, ...]
    page_sizes: np.ndarray
    camera: Camera | None = None
