"""Reading the bake's pages back in tests: every channel of an image as float64."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def read_pixels(path: str | Path) -> np.ndarray:
    """(H, W, C) float64: every channel of subimage 0 (PNG 8-bit in [0, 1], EXR as
    stored), row 0 at the top."""
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(str(path))
    assert inp is not None, oiio.geterror()
    try:
        spec = inp.spec()
        px = inp.read_image(0, 0, 0, spec.nchannels, oiio.FLOAT)
    finally:
        inp.close()
    return np.asarray(px, np.float64).reshape(spec.height, spec.width, spec.nchannels)
