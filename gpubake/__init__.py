"""gpubake: bake computed global illumination into tone-mapped texture atlases.

``import gpubake`` needs no OpenGL context; only :mod:`gpubake.gl` imports moderngl.
"""

from __future__ import annotations

__version__ = "0.1.0"

__all__ = ["__version__"]
