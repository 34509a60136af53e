"""The PNG writer of 8-bit pages (gpubake.exchange.png, ``--png fast``): decoded by
OpenImageIO (libpng) and checked by ``pngcheck`` to the same pixels, valid chunks and
CRCs, split IDAT, the zlib stand-in, and write_image's routing."""

from __future__ import annotations

import os
import shutil
import struct
import subprocess
import zlib

import numpy as np
import pytest

from gpubake.exchange import png
from gpubake.exchange.images import write_image

PNGCHECK = shutil.which("pngcheck")
IN_CI = os.environ.get("CI", "").lower() in ("1", "true")


def _chunks(data: bytes) -> list[tuple[bytes, bytes]]:
    assert data[:8] == png.SIGNATURE
    out, i = [], 8
    while i < len(data):
        (n,) = struct.unpack(">I", data[i:i + 4])
        kind, body = data[i + 4:i + 8], data[i + 8:i + 8 + n]
        (crc,) = struct.unpack(">I", data[i + 8 + n:i + 12 + n])
        assert crc == zlib.crc32(kind + body), kind
        out.append((kind, body))
        i += 12 + n
    assert i == len(data)
    return out


def _decode(path: str) -> np.ndarray:
    import OpenImageIO as oiio

    from gpubake.exchange.images import read_uint8

    inp = oiio.ImageInput.open(path)
    assert inp is not None, oiio.geterror()
    try:
        assert inp.spec().get_string_attribute("oiio:ColorSpace").lower().startswith("srgb")
    finally:
        inp.close()
    px = read_uint8(path)  # alpha as written, not premultiplied
    assert px is not None
    return px


def _pngcheck(path: str) -> None:
    if PNGCHECK is None:
        if IN_CI:
            pytest.fail("pngcheck missing in CI (.ci/run installs it)", pytrace=False)
        pytest.skip("pngcheck missing (apt-get install pngcheck)")
    r = subprocess.run([PNGCHECK, "-q", path], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


@pytest.mark.parametrize("shape", [(1, 1), (5, 3, 1), (7, 1000, 2), (33, 17, 3), (64, 48, 4)])
def test_png_round_trip(tmp_path, shape):
    rng = np.random.default_rng(len(shape) * 100 + shape[0])
    pix = rng.integers(0, 256, shape, dtype=np.uint8)
    pix[: shape[0] // 2] = 7  # flat rows: the up filter's zeros
    path = str(tmp_path / "a.png")
    write_image(path, pix)
    data = open(path, "rb").read()
    kinds = [k for k, _ in _chunks(data)]
    assert kinds[0] == b"IHDR" and kinds[-1] == b"IEND" and b"sRGB" in kinds
    w, h, depth, ctype = struct.unpack(">IIBB", _chunks(data)[0][1][:10])
    c = 1 if len(shape) == 2 else shape[2]
    assert (w, h, depth, ctype) == (shape[1], shape[0], 8, {1: 0, 2: 4, 3: 2, 4: 6}[c])
    back = _decode(path)
    assert np.array_equal(back.reshape(pix.shape), pix)
    _pngcheck(path)
    assert png.encode_png(pix) == data  # the same pixels, the same bytes


def test_png_idat_split_and_stream(tmp_path):
    """Noise compresses to more than one IDAT piece; the pieces joined are one zlib
    stream of the up-filtered rows."""
    pix = np.random.default_rng(0).integers(0, 256, (700, 600, 3), dtype=np.uint8)
    data = png.encode_png(pix)
    idat = [b for k, b in _chunks(data) if k == b"IDAT"]
    assert len(idat) >= 2 and all(len(b) == png.IDAT_BYTES for b in idat[:-1])
    raw = zlib.decompress(b"".join(idat))
    assert raw == png.up_filtered(pix).tobytes()
    rows = np.frombuffer(raw, np.uint8).reshape(700, 1 + 1800)
    assert (rows[:, 0] == 2).all()
    assert np.array_equal(np.cumsum(rows[:, 1:], axis=0, dtype=np.uint8), pix.reshape(700, -1))
    path = tmp_path / "n.png"
    path.write_bytes(data)
    assert np.array_equal(_decode(str(path)), pix)
    _pngcheck(str(path))


def test_png_zlib_stand_in(tmp_path):
    """Without ISA-L the standard zlib deflates: other bytes, the same pixels."""
    pix = np.random.default_rng(2).integers(0, 9, (90, 70, 3), dtype=np.uint8)
    data = png.encode_png(pix, deflater=zlib)
    path = tmp_path / "z.png"
    path.write_bytes(data)
    assert np.array_equal(_decode(str(path)), pix)
    _pngcheck(str(path))
    idat = b"".join(b for k, b in _chunks(data) if k == b"IDAT")
    assert idat == zlib.compress(png.up_filtered(pix).tobytes(), 1)


def test_png_refuses_what_it_cannot_write():
    with pytest.raises(ValueError, match="uint8"):
        png.encode_png(np.zeros((2, 2, 3), np.float32))
    with pytest.raises(ValueError, match="shape"):
        png.encode_png(np.zeros((2, 2, 5), np.uint8))
    with pytest.raises(ValueError, match="a side"):
        png.encode_png(np.zeros((0, 4, 3), np.uint8))


def test_write_image_routes_png(tmp_path):
    """8-bit ``fast`` pages go through the NumPy + ISA-L writer; ``small`` and float
    pixels through OpenImageIO (libpng); all decode to the same pixels."""
    pix = np.random.default_rng(3).integers(0, 40, (40, 50, 3), dtype=np.uint8)
    fast, small = str(tmp_path / "f.png"), str(tmp_path / "s.png")
    write_image(fast, pix, "fast")
    write_image(small, pix, "small")
    assert open(fast, "rb").read() == png.encode_png(pix)
    assert open(small, "rb").read() != open(fast, "rb").read()
    assert np.array_equal(_decode(fast), pix) and np.array_equal(_decode(small), pix)
    assert png.DEFLATE == "isal"  # a dependency (pyproject): the test install has it
