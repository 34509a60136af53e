"""gpubake: bake computed global illumination into tone-mapped texture atlases.

``import gpubake`` needs no OpenGL context and imports nothing heavy (not even NumPy);
only :mod:`gpubake.gl` imports moderngl. The Python API (README, "Python API") is
imported on first use::

    import gpubake
    scene = gpubake.Scene.from_arrays(positions=P, indices=T, illuminance_pos=E)
    report = gpubake.bake(scene, "out", format=("vrml", "gltf"), quiet=True)

:func:`bake` (options by name, checked like every front end's), :class:`Scene`
(``from_arrays``, ``from_meshes``, ``from_file``), :class:`Mesh`, :class:`Material`,
:class:`Camera`, :class:`BakeOptions` / :func:`build_options`, and the errors (each a
:class:`GpubakeError` with the command line's exit code).

The names are resolved by :func:`__getattr__` (PEP 562) through
:func:`importlib.import_module`, so that this package depends on nothing at import
time: a module anywhere in gpubake may read ``gpubake.__version__`` without depending
on the API above it (the layering of pyproject.toml); type checkers read the names'
types from ``__init__.pyi``.
"""

from __future__ import annotations

import importlib
from typing import Any

from ._version import __version__

#: each lazy name and the module that defines it
_LAZY = {
    "bake": "api",
    "Scene": "exchange.arrays", "Mesh": "exchange.arrays", "Material": "exchange.arrays",
    "Camera": "stages",
    "BakeOptions": "options", "build_options": "options",
    **{name: "errors" for name in (
        "GLUnavailableError", "GpubakeError", "LayoutError", "OptionError",
        "OutputWriteError", "SceneDataError", "SceneFileError", "SceneReferenceError")},
}

__all__ = ["__version__", *sorted(_LAZY)]


def __getattr__(name: str) -> Any:
    """The API's names, imported when first used."""
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'gpubake' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})
