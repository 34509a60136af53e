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

# every shape is solid: two-sided surfaces whose sides differ are separate reversed faces
_SOLID = True


def _vrml(folder: Path, stem: str, mesh: ExportMesh, *, gzip: bool = False,
          collision: bool = True) -> list[str]:
    from .vrml import write_vrml

    ext = ".wrz" if gzip else ".wrl"
    return write_vrml(str(folder / f"{stem}{ext}"), mesh, gzip=gzip, collision=collision,
                      solid=_SOLID)


def _x3dv(folder: Path, stem: str, mesh: ExportMesh, **_: object) -> list[str]:
    from .x3d import write_x3d

    return write_x3d(str(folder / f"{stem}.x3dv"), mesh, encoding="classic", solid=_SOLID)


def _x3d(folder: Path, stem: str, mesh: ExportMesh, **kw: object) -> list[str]:
    from .x3d import write_x3d

    return [*_x3dv(folder, stem, mesh, **kw),
            *write_x3d(str(folder / f"{stem}.x3d"), mesh, encoding="xml", solid=_SOLID)]


def _glb(folder: Path, stem: str, mesh: ExportMesh, **_: object) -> list[str]:
    from .gltf_out import write_glb

    return write_glb(str(folder / f"{stem}.glb"), mesh, solid=_SOLID)


Exporter = Callable[..., list[str]]
EXPORTERS: dict[str, Exporter] = {"vrml": _vrml, "x3d": _x3d, "x3dv": _x3dv, "gltf": _glb}
FORMATS: tuple[str, ...] = tuple(EXPORTERS)


def export(formats: tuple[str, ...], folder: Path, stem: str, mesh: ExportMesh, *,
           gzip: bool = False, collision: bool = True) -> list[str]:
    """Write ``mesh`` in every format of ``formats`` into ``folder``; the file names."""
    written: list[str] = []
    for fmt in formats:
        names = EXPORTERS[fmt](Path(folder), stem, mesh, gzip=gzip, collision=collision)
        written += [os.path.basename(str(n)) for n in names]
    return list(dict.fromkeys(written))


__all__ = ["EXPORTERS", "FORMATS", "export"]
