"""PNG encoding of 8-bit pages: the rows' up filter in NumPy, deflate by ISA-L.

The atlas pages' ``--png fast`` encoding. An 8-bit page is filtered with PNG's *up*
filter (each row minus the one above, modulo 256; what ``fast`` has always used) and the
filtered rows are deflated by Intel's ISA-L (the ``isal`` wheel, level 2: sizes within
~3 % of zlib level 1, 4 - 6x faster on a 2048^2 page: BENCHMARKS.md section 10). Without
``isal`` (a platform with no wheel) the standard library's zlib at level 1 stands in:
the same pixels, other bytes. Both release the GIL while they compress.

Chunks: IHDR, sRGB (with the gAMA and cHRM that the PNG specification recommends beside
it for decoders that ignore sRGB), IDAT in 1 MiB pieces, IEND. Nothing that varies from
run to run: the same pixels give the same bytes with the same compressor.
"""

from __future__ import annotations

import struct
import zlib

import numpy as np

try:  # ISA-L's deflate: a dependency, but a missing wheel must not break an install
    from isal import isal_zlib as _deflater

    DEFLATE = "isal"
    _LEVEL = 2
except ImportError:  # pragma: no cover - tests pass deflater=zlib to encode_png
    _deflater = zlib
    DEFLATE = "zlib"
    _LEVEL = 1

SIGNATURE = b"\x89PNG\r\n\x1a\n"
_COLOUR_TYPE = {1: 0, 2: 4, 3: 2, 4: 6}  # channels -> grey, grey+alpha, RGB, RGBA
IDAT_BYTES = 1 << 20
# sRGB, rendering intent 0 (perceptual); gAMA 1/2.2; cHRM: the sRGB white point and
# primaries (x, y) x 100000 -- the values the PNG specification gives with sRGB
_SRGB_CHUNKS = (
    (b"sRGB", b"\x00"),
    (b"gAMA", struct.pack(">I", 45455)),
    (b"cHRM", struct.pack(">8I", 31270, 32900, 64000, 33000, 30000, 60000, 15000, 6000)),
)


def _chunk(kind: bytes, data) -> list:
    """A chunk's pieces: length + type, the data (bytes or a memoryview), CRC-32 of type
    and data (ISA-L's where it is: the same value, 4x zlib's speed)."""
    crc = _deflater.crc32(data, _deflater.crc32(kind))
    return [struct.pack(">I", len(data)) + kind, data, struct.pack(">I", crc)]


def up_filtered(pixels: np.ndarray) -> np.ndarray:
    """(H, 1 + W*C) uint8: each row's filter-type byte (2, up) and the row minus the row
    above (mod 256; the first row as it is). pixels: (H, W, C) or (H, W) uint8."""
    h = pixels.shape[0]
    rows = pixels.reshape(h, -1)
    out = np.empty((h, 1 + rows.shape[1]), np.uint8)
    out[:, 0] = 2
    if h:
        out[0, 1:] = rows[0]
        np.subtract(rows[1:], rows[:-1], out=out[1:, 1:])
    return out


def encode_png(pixels: np.ndarray, *, deflater=None, level: int | None = None) -> bytes:
    """The PNG file of ``pixels``: (H, W) or (H, W, C) uint8, C in 1..4 (grey, grey +
    alpha, RGB, RGBA), row 0 at the top, colour values sRGB-encoded.

    deflater / level: a ``zlib``-like module (``compress(data, level)``) and its level;
    default ISA-L level 2 (zlib level 1 without it)."""
    pixels = np.asarray(pixels)
    if pixels.dtype != np.uint8:
        raise ValueError(f"encode_png takes uint8 pixels, got {pixels.dtype}")
    if pixels.ndim == 2:
        pixels = pixels[:, :, None]
    if pixels.ndim != 3 or pixels.shape[2] not in _COLOUR_TYPE:
        raise ValueError(f"expected (H, W) or (H, W, 1..4) pixels, got shape {pixels.shape}")
    h, w, c = pixels.shape
    if not (0 < h < 2**31 and 0 < w < 2**31):
        raise ValueError(f"a PNG is 1 .. 2^31 - 1 pixels a side, got {w} x {h}")
    if deflater is None:
        deflater, level = _deflater, (_LEVEL if level is None else level)
    elif level is None:
        level = 1
    data = deflater.compress(memoryview(up_filtered(np.ascontiguousarray(pixels))).cast("B"),
                             level)
    parts = [SIGNATURE,
             *_chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, _COLOUR_TYPE[c], 0, 0, 0))]
    for k, v in _SRGB_CHUNKS:
        parts += _chunk(k, v)
    view = memoryview(data)
    for i in range(0, len(view), IDAT_BYTES):
        parts += _chunk(b"IDAT", view[i:i + IDAT_BYTES])
    parts += _chunk(b"IEND", b"")
    return b"".join(parts)


__all__ = ["DEFLATE", "encode_png", "up_filtered"]
