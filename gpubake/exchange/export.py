"""The exporters, by format name: the one list every front end validates against.

Each exporter writes the scene's files into a folder and returns their names:
``exporter(folder, stem, mesh, gzip=..., collision=...) -> list[str]``. A new format
is one function and one line in :data:`EXPORTERS` (as trimesh's ``exchange/export.py``).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

from ..stages import ExportMesh
from .common import xml_safe

# every shape is solid: two-sided surfaces whose sides differ are separate reversed faces
_SOLID = True


def title(stem: str) -> str:
    """The scene's name inside its files (every format the same): the output stem, bytes
    of a file name that are not UTF-8 shown as U+FFFD (the files themselves keep their
    name), and no character XML 1.0 forbids (control characters become spaces)."""
    return xml_safe(stem)


def _vrml(folder: Path, stem: str, mesh: ExportMesh, *, gzip: bool = False,
          collision: bool = True) -> list[str]:
    from .vrml import write_vrml

    ext = ".wrz" if gzip else ".wrl"
    return write_vrml(str(folder / f"{stem}{ext}"), mesh, gzip=gzip, collision=collision,
                      solid=_SOLID, scene_name=title(stem))


def _x3dv(folder: Path, stem: str, mesh: ExportMesh, *, collision: bool = True,
          **_: object) -> list[str]:
    from .x3d import write_x3d

    return write_x3d(str(folder / f"{stem}.x3dv"), mesh, encoding="classic", solid=_SOLID,
                     collision=collision, scene_name=title(stem))


def _x3d(folder: Path, stem: str, mesh: ExportMesh, *, collision: bool = True,
         **kw: object) -> list[str]:
    from .x3d import write_x3d

    return [*_x3dv(folder, stem, mesh, collision=collision, **kw),
            *write_x3d(str(folder / f"{stem}.x3d"), mesh, encoding="xml", solid=_SOLID,
                       collision=collision, scene_name=title(stem))]


def _glb(folder: Path, stem: str, mesh: ExportMesh, **_: object) -> list[str]:
    from .gltf_out import write_glb

    return write_glb(str(folder / f"{stem}.glb"), mesh, solid=_SOLID, scene_name=title(stem))


def _html(folder: Path, stem: str, mesh: ExportMesh, *, written: tuple[str, ...] = (),
          viewer_assets: str | None = None, **kw) -> list[str]:
    """The viewer page of the scene files ``written`` before it (html alone: VRML too)."""
    from .html import page_scene, write_viewer

    scene = [] if page_scene(written) else [os.path.basename(n)
                                            for n in _vrml(folder, stem, mesh, **kw)]
    return [*scene, *write_viewer(folder, stem, [*written, *scene], assets=viewer_assets,
                                  title=title(stem))]


Exporter = Callable[..., list[str]]
EXPORTERS: dict[str, Exporter] = {"vrml": _vrml, "x3d": _x3d, "x3dv": _x3dv, "gltf": _glb,
                                  "html": _html}
FORMATS: tuple[str, ...] = tuple(EXPORTERS)


def export(formats: tuple[str, ...], folder: Path, stem: str, mesh: ExportMesh, *,
           gzip: bool = False, collision: bool = True,
           viewer_assets: str | None = None) -> list[str]:
    """Write ``mesh`` in every format of ``formats`` into ``folder``; the file names.
    viewer_assets: npm folder of the viewer page's scripts (html; None: from the CDN)."""
    written: list[str] = []
    for fmt in sorted(formats, key=lambda f: f == "html"):  # the page shows the others
        page = {"written": tuple(written), "viewer_assets": viewer_assets} if fmt == "html" else {}
        names = EXPORTERS[fmt](Path(folder), stem, mesh, gzip=gzip, collision=collision, **page)
        written += [os.path.basename(str(n)) for n in names]
    return list(dict.fromkeys(written))


__all__ = ["EXPORTERS", "FORMATS", "export", "title"]
