"""VRML97 (ISO/IEC 14772) writer of baked scenes: textured, *unlit* shapes.

Structure of the file::

    #VRML V2.0 utf8
    WorldInfo { title "..." info [...] }
    NavigationInfo { type [ "WALK", "ANY" ] headlight FALSE speed .. avatarSize [..] }
    Viewpoint { position .. orientation .. fieldOfView .. description ".." }
    Background { skyColor [ 0 0 0 ] }
    Collision { collide FALSE children [          # only with collision=False
      Shape {
        appearance DEF page_000 Appearance {
          texture ImageTexture { url "atlas_000.png" repeatS FALSE repeatT FALSE } }
        geometry IndexedFaceSet { solid FALSE
          coord Coordinate { point [ ... ] }
          texCoord TextureCoordinate { point [ ... ] }
          coordIndex [ 0 1 2 -1 ... ] } }
      Shape { appearance USE page_000 geometry IndexedFaceSet { ... } }
      ...
    ] }

* An ``Appearance`` without ``Material`` switches lighting off (VRML97 §6.3,
  "Appearance": unlit colour = texel colour); no ``Color`` node is written.
* One ``DEF`` Appearance per page, ``USE``\\ d by every other shape of that page;
  shapes are split per page and per chunk of at most ``chunk_faces`` faces.
* Texture coordinates use VRML's origin: ``s = u``, ``t = 1 - v``.
* Corners whose rounded position and texture coordinate agree are shared (per
  shape); coordinates and texture coordinates then have the same indices, so
  ``texCoordIndex`` is left empty and ``coordIndex`` indexes both (§6.23).
* ``solid FALSE`` by default: a face whose other side was not baked stays
  visible from behind. Pass ``solid=True`` when every visible side is a face of
  its own (back-face culling then hides the wrong side of two-sided surfaces).
* ``collision=False`` wraps the shapes in ``Collision { collide FALSE }`` (the
  browser builds no collision structures: faster load) and switches the
  navigation type to ``FLY`` (WALK's gravity would fall through the floor).

The same generator writes X3D's classic encoding (:mod:`gpubake.exchange.x3d`).
"""

from __future__ import annotations

import os
from collections.abc import Iterator

import numpy as np

from ..stages import ExportMesh
from ..threads import ordered_map
from . import common as C


def write_vrml(
    path: str,
    mesh: ExportMesh,
    *,
    gzip: bool = False,
    collision: bool = True,
    chunk_faces: int = 20000,
    scene_name: str | None = None,
    solid: bool = False,
) -> list[str]:
    """Write ``mesh`` as VRML97 to ``path`` (``.wrl``; ``.wrz`` gzip-compressed
    with ``gzip=True``: a ``.wrl`` suffix is then changed to ``.wrz``).

    Page images are referenced by ``mesh.page_files``, relative to the folder
    of ``path``. Returns the list of files written (``[path]``).
    """
    if gzip and path.lower().endswith(".wrl"):
        path = path[:-4] + ".wrz"
    C.check_mesh(mesh)
    shapes = C.welded_shapes(mesh, chunk_faces)
    with C.atomic_output(path, gzip=gzip) as f:
        for part in classic_text(
            mesh,
            shapes,
            x3d=False,
            collision=collision,
            solid=solid,
            scene_name=scene_name or _default_name(path),
        ):
            f.write(part.encode("utf-8"))
    return [path]


def _default_name(path: str) -> str:
    base = os.path.basename(path)
    for ext in (".wrl", ".wrz", ".x3dv", ".x3dvz", ".x3d", ".x3dz", ".gz"):
        if base.lower().endswith(ext):
            base = base[: -len(ext)]
    return base


def _true(b: bool) -> str:
    return "TRUE" if b else "FALSE"


def classic_text(
    mesh: ExportMesh,
    shapes: list[C.WeldedShape],
    *,
    x3d: bool,
    collision: bool,
    solid: bool,
    scene_name: str,
) -> Iterator[str]:
    """The VRML97 (``x3d=False``) or X3D classic (``x3d=True``) text, in pieces."""
    extent = C.scene_extent(np.asarray(mesh.positions))
    if x3d:
        yield "#X3D V3.2 utf8\nPROFILE Interchange\n"
        if not collision:
            yield "COMPONENT Navigation:2\n"  # Collision is Navigation level 2
        yield 'META "generator" "gpubake"\n\n'
    else:
        yield "#VRML V2.0 utf8\n# generator: gpubake\n\n"
    n_faces = int(sum(s.tris.shape[0] for s in shapes))
    n_verts = int(sum(s.vertex_count for s in shapes))
    yield (
        f"WorldInfo {{\n  title {C.vrml_string(scene_name)}\n  info [ "
        f'"faces {n_faces}", "vertices {n_verts}", "shapes {len(shapes)}", '
        f'"pages {len(mesh.page_files)}" ]\n}}\n'
    )
    nav = C.nav_params(extent)
    kind = "WALK" if collision else "FLY"
    yield (
        f'NavigationInfo {{\n  type [ "{kind}", "ANY" ]\n  headlight FALSE\n'
        f"  speed {C.fmt_float(nav.speed, 4)}\n"
        f"  avatarSize [ {', '.join(C.fmt_float(x, 4) for x in nav.avatar_size)} ]\n}}\n"
    )
    if mesh.camera is not None:
        v = C.view_params(mesh.camera)
        yield (
            f"Viewpoint {{\n  position {C.fmt_vec(v.position, 9)}\n"
            f"  orientation {C.fmt_vec(v.axis, 9)} {C.fmt_float(v.angle, 9)}\n"
            f"  fieldOfView {C.fmt_float(v.field_of_view, 9)}\n"
            f"  description {C.vrml_string(v.description)}\n}}\n"
        )
    # the specified default background (black); view3dscene's own is dark grey
    yield "Background { skyColor [ 0 0 0 ] }\n\n"
    indent = ""
    if not collision:
        field = "enabled" if x3d else "collide"
        yield f"Collision {{\n  {field} FALSE\n  children [\n"
        indent = "  "
    # far from the origin the shapes' points are relative to a Transform's translation
    # (the same decimals, exactly): viewers hold coordinates in float32
    origin = C.float32_origin(np.asarray(mesh.positions))
    moved = bool(origin.any())
    if moved:
        yield f"{indent}Transform {{\n{indent}  translation {C.origin_text(origin)}\n" \
              f"{indent}  children [\n"
        indent += "  "
    yield from ordered_map(lambda a: _shape_text(mesh, a[0], a[1], solid, indent, origin),
                           zip(shapes, C.defines_appearance(shapes)))
    if moved:
        yield f"{indent[:-2]}  ]\n{indent[:-2]}}}\n"
    if not collision:
        yield "  ]\n}\n"


def vrml_st(s: C.WeldedShape) -> np.ndarray:
    """Quantised VRML/X3D texture coordinates (s, t) = (u, 1 - v) of a shape."""
    return np.stack([s.uv_q[:, 0], 10**s.uv_decimals - s.uv_q[:, 1]], axis=1)


def appearance_name(page: int) -> str:
    return f"page_{page:03d}"


def _shape_text(
    mesh: ExportMesh, s: C.WeldedShape, define: bool, solid: bool, ind: str,
    origin: np.ndarray,
) -> str:
    name = appearance_name(s.page)
    if not define:
        app = f"USE {name}"
    else:
        url = C.vrml_string(C.url_of(mesh.page_files[s.page]))
        app = (
            f"DEF {name} Appearance {{\n{ind}    texture ImageTexture {{ url {url} "
            f"repeatS FALSE repeatT FALSE }}\n{ind}  }}"
        )
    pts = C.shape_points(s, origin)
    tcs = C.encode_rows(vrml_st(s), s.uv_decimals)
    idx = C.face_index_text(s.tris)
    solid_line = "" if solid else f"{ind}    solid FALSE\n"
    return (
        f"{ind}Shape {{\n{ind}  appearance {app}\n"
        f"{ind}  geometry IndexedFaceSet {{\n{solid_line}"
        f"{ind}    coord Coordinate {{ point [\n{pts}{ind}    ] }}\n"
        f"{ind}    texCoord TextureCoordinate {{ point [\n{tcs}{ind}    ] }}\n"
        f"{ind}    coordIndex [\n{idx}{ind}    ]\n"
        f"{ind}  }}\n{ind}}}\n"
    )
