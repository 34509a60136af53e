"""X3D 3.2 writer of baked scenes: classic (``.x3dv``) and XML (``.x3d``) encodings.

Same scene as :mod:`gpubake.exchange.vrml` (same shapes, welding, numbers):
``Appearance`` without ``Material`` is unlit in X3D too (ISO/IEC 19775-1 §12.2.2,
lighting model: with no Material the colour is the texture's), ImageTexture
with ``repeatS``/``repeatT`` FALSE, ``t = 1 - v``. Profile ``Interchange``
(plus ``Navigation`` level 2 for the ``Collision`` node when
``collision=False``; X3D calls its field ``enabled``).
"""

from __future__ import annotations

from collections.abc import Iterator
from xml.sax.saxutils import quoteattr

import numpy as np

from ..stages import ExportMesh
from ..threads import ordered_map
from . import common as C
from .vrml import _default_name, appearance_name, classic_text, vrml_st

_GZ_SUFFIX = {".x3dv": ".x3dvz", ".x3d": ".x3dz"}


def write_x3d(
    path: str,
    mesh: ExportMesh,
    *,
    encoding: str = "classic",
    gzip: bool = False,
    collision: bool = True,
    chunk_faces: int = 20000,
    scene_name: str | None = None,
    solid: bool = False,
) -> list[str]:
    """Write ``mesh`` as X3D: ``encoding='classic'`` (``.x3dv``) or ``'xml'`` (``.x3d``).

    ``gzip=True`` compresses (``.x3dv`` -> ``.x3dvz``, ``.x3d`` -> ``.x3dz``).
    Other keywords as :func:`gpubake.exchange.vrml.write_vrml`. Returns ``[path]``.
    """
    if encoding not in ("classic", "xml"):
        raise ValueError(f"encoding must be 'classic' or 'xml', got {encoding!r}")
    if gzip:
        for ext, gz in _GZ_SUFFIX.items():
            if path.lower().endswith(ext):
                path = path[: -len(ext)] + gz
                break
    C.check_mesh(mesh)
    shapes = C.welded_shapes(mesh, chunk_faces)
    name = scene_name or _default_name(path)
    if encoding == "classic":
        parts = classic_text(
            mesh, shapes, x3d=True, collision=collision, solid=solid, scene_name=name
        )
    else:
        parts = xml_text(mesh, shapes, collision=collision, solid=solid, scene_name=name)
    with C.atomic_output(path, gzip=gzip) as f:
        for part in parts:
            f.write(part.encode("utf-8"))
    return [path]


def _b(x: bool) -> str:
    return "true" if x else "false"


def _mfstring(*items: str) -> str:
    """MFString attribute content: each item in double quotes, escaped."""
    return " ".join('"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"' for s in items)


def xml_text(
    mesh: ExportMesh,
    shapes: list[C.WeldedShape],
    *,
    collision: bool,
    solid: bool,
    scene_name: str,
) -> Iterator[str]:
    """The X3D XML document, in pieces."""
    extent = C.scene_extent(np.asarray(mesh.positions))
    yield '<?xml version="1.0" encoding="UTF-8"?>\n'
    yield (
        '<!DOCTYPE X3D PUBLIC "ISO//Web3D//DTD X3D 3.2//EN" '
        '"http://www.web3d.org/specifications/x3d-3.2.dtd">\n'
    )
    yield (
        "<X3D profile='Interchange' version='3.2' "
        "xmlns:xsd='http://www.w3.org/2001/XMLSchema-instance' "
        "xsd:noNamespaceSchemaLocation='http://www.web3d.org/specifications/x3d-3.2.xsd'>\n"
    )
    yield "<head>\n"
    if not collision:
        yield "<component name='Navigation' level='2'/>\n"
    yield "<meta name='generator' content='gpubake'/>\n</head>\n<Scene>\n"
    n_faces = int(sum(s.tris.shape[0] for s in shapes))
    n_verts = int(sum(s.vertex_count for s in shapes))
    info = _mfstring(
        f"faces {n_faces}",
        f"vertices {n_verts}",
        f"shapes {len(shapes)}",
        f"pages {len(mesh.page_files)}",
    )
    yield f"<WorldInfo title={quoteattr(C.xml_safe(scene_name))} info={quoteattr(info)}/>\n"
    nav = C.nav_params(extent)
    kind = "WALK" if collision else "FLY"
    yield (
        f"<NavigationInfo type='\"{kind}\" \"ANY\"' headlight='false' "
        f"speed='{C.fmt_float(nav.speed, 4)}' "
        f"avatarSize='{' '.join(C.fmt_float(x, 4) for x in nav.avatar_size)}'/>\n"
    )
    if mesh.camera is not None:
        v = C.view_params(mesh.camera)
        yield (
            f"<Viewpoint position='{C.fmt_vec(v.position, 9)}' "
            f"orientation='{C.fmt_vec(v.axis, 9)} {C.fmt_float(v.angle, 9)}' "
            f"fieldOfView='{C.fmt_float(v.field_of_view, 9)}' "
            f"description={quoteattr(C.xml_safe(v.description))}/>\n"
        )
    yield "<Background skyColor='0 0 0'/>\n"
    if not collision:
        yield "<Collision enabled='false'>\n"
    origin = C.float32_origin(np.asarray(mesh.positions))  # as classic_text
    if origin.any():
        yield f"<Transform translation='{C.origin_text(origin)}'>\n"
    yield from ordered_map(lambda a: _shape_xml(mesh, a[0], a[1], solid, origin),
                           zip(shapes, C.defines_appearance(shapes)))
    if origin.any():
        yield "</Transform>\n"
    if not collision:
        yield "</Collision>\n"
    yield "</Scene>\n</X3D>\n"


def _shape_xml(mesh: ExportMesh, s: C.WeldedShape, define: bool, solid: bool,
               origin: np.ndarray) -> str:
    name = appearance_name(s.page)
    if not define:
        app = f"<Appearance USE='{name}'/>"
    else:
        url = quoteattr(_mfstring(C.url_of(mesh.page_files[s.page])))
        app = (
            f"<Appearance DEF='{name}'>"
            f"<ImageTexture url={url} repeatS='false' repeatT='false'/></Appearance>"
        )
    pts = C.shape_points(s, origin)
    tcs = C.encode_rows(vrml_st(s), s.uv_decimals)
    idx = C.face_index_text(s.tris)
    solid_attr = "" if solid else " solid='false'"
    return (
        f"<Shape>\n{app}\n<IndexedFaceSet{solid_attr} coordIndex='\n{idx}'>\n"
        f"<Coordinate point='\n{pts}'/>\n"
        f"<TextureCoordinate point='\n{tcs}'/>\n"
        "</IndexedFaceSet>\n</Shape>\n"
    )
