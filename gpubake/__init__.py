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
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from ._version import __version__

if TYPE_CHECKING:
    from .api import bake
    from .errors import (
        GLUnavailableError,
        GpubakeError,
        LayoutError,
        OptionError,
        OutputWriteError,
        SceneDataError,
        SceneFileError,
        SceneReferenceError,
    )
    from .exchange.arrays import Material, Mesh, Scene
    from .options import BakeOptions, build_options
    from .stages import Camera

__all__ = ["BakeOptions", "Camera", "GLUnavailableError", "GpubakeError", "LayoutError",
           "Material", "Mesh", "OptionError", "OutputWriteError", "Scene", "SceneDataError",
           "SceneFileError", "SceneReferenceError", "__version__", "bake", "build_options"]

_ERRORS = ("GLUnavailableError", "GpubakeError", "LayoutError", "OptionError",
           "OutputWriteError", "SceneDataError", "SceneFileError", "SceneReferenceError")


def __getattr__(name: str) -> Any:
    """The API's names, imported when first used (PEP 562)."""
    if name == "bake":
        from .api import bake as value
    elif name in ("Scene", "Mesh", "Material"):
        from .exchange import arrays

        value = getattr(arrays, name)
    elif name == "Camera":
        from .stages import Camera as value
    elif name in ("BakeOptions", "build_options"):
        from . import options

        value = getattr(options, name)
    elif name in _ERRORS:
        from . import errors

        value = getattr(errors, name)
    else:
        raise AttributeError(f"module 'gpubake' has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})
