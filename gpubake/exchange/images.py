"""Image decoding and encoding through OpenImageIO."""

from __future__ import annotations

import os
import tempfile

import numpy as np

from ..post import srgb_decode

MAX_TEXTURE_PIXELS = 16384 * 16384  # decoded as float32 RGB: 3 GiB


def decode_image(data: bytes, ext: str) -> np.ndarray:
    """Decode image bytes to (H, W, 3) float32 linear RGB, row 0 = top.

    Integer images (8/16-bit PNG, JPEG) are sRGB-encoded and are decoded with
    the piecewise sRGB curve unless the file declares a linear colour space;
    float images (EXR, HDR) are already linear. Alpha is ignored, grey is
    replicated to RGB.
    """
    import OpenImageIO as oiio

    fd, tmp = tempfile.mkstemp(suffix=ext or ".img")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        inp = oiio.ImageInput.open(tmp)
        if inp is None:
            raise ValueError(oiio.geterror() or "unknown image format")
        try:
            spec = inp.spec()
            if spec.width * spec.height > MAX_TEXTURE_PIXELS:
                raise ValueError(f"{spec.width} x {spec.height} pixels is more than the "
                                 f"{MAX_TEXTURE_PIXELS:,} a texture may have")
            fmt = spec.format.basetype
            px = inp.read_image(0, 0, 0, spec.nchannels, oiio.FLOAT)
            if px is None:
                raise ValueError(inp.geterror() or "read failed (truncated image?)")
            cs = spec.get_string_attribute("oiio:ColorSpace", "").lower()
        finally:
            inp.close()
    finally:
        os.unlink(tmp)
    px = np.asarray(px, dtype=np.float32).reshape(spec.height, spec.width, spec.nchannels)
    if spec.nchannels >= 3:
        rgb = px[:, :, :3]
    else:
        rgb = np.repeat(px[:, :, :1], 3, axis=2)
    is_float = fmt in (oiio.FLOAT, oiio.HALF, oiio.DOUBLE)
    linear_declared = "linear" in cs and "srgb" not in cs
    if not is_float and not linear_declared:
        rgb = srgb_decode(rgb)
    if not np.all(np.isfinite(rgb)) or (rgb < 0).any():
        raise ValueError("image has NaN/Inf or negative values")
    return np.ascontiguousarray(rgb, dtype=np.float32)


#: PNG encodings by name: (zlib level, libpng filter bit mask, 0 = libpng's adaptive
#: choice).  On a 2048^2 atlas page (llvmpipe machine, BENCHMARKS.md): "fast" 0.22 s
#: and 4.7 MB, "small" 1.6 s and 3.9 MB (level 3 adaptive: 0.52 s, 4.2 MB).
PNG_COMPRESSION = {"fast": (1, 0x20), "small": (6, 0)}  # 0x20 = PNG_FILTER_UP


def write_image(path: str, pixels: np.ndarray, png: str = "fast") -> None:
    """Write (H, W, C) uint8 or float32 pixels (row 0 = top) atomically (temp name + rename).

    png: the PNG encoding, a key of :data:`PNG_COMPRESSION` (ignored for other formats).
    """
    import OpenImageIO as oiio

    if png not in PNG_COMPRESSION:
        raise ValueError(f"{path}: unknown PNG encoding {png!r}; expected one of "
                         f"{sorted(PNG_COMPRESSION)}")
    pixels = np.ascontiguousarray(pixels)
    h, w = pixels.shape[:2]
    c = 1 if pixels.ndim == 2 else pixels.shape[2]
    fmt = oiio.UINT8 if pixels.dtype == np.uint8 else oiio.FLOAT
    root, ext = os.path.splitext(path)
    tmp = f"{root}.tmp{os.getpid()}{ext}"
    out = oiio.ImageOutput.create(tmp)
    if out is None:
        raise OSError(f"{path}: {oiio.geterror()}")
    spec = oiio.ImageSpec(w, h, c, fmt)
    if ext.lower() == ".exr":
        spec.attribute("compression", "zip")
    if ext.lower() == ".png":
        level, filt = PNG_COMPRESSION[png]
        spec.attribute("png:compressionLevel", level)
        if filt:
            spec.attribute("png:filter", filt)
    if c == 4:
        spec.alpha_channel = 3
    try:
        if not out.open(tmp, spec):
            raise OSError(f"{path}: {out.geterror()}")
        if not out.write_image(pixels):
            raise OSError(f"{path}: {out.geterror()}")
    finally:
        out.close()
    os.replace(tmp, path)
