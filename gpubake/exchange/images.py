"""Image decoding and encoding through OpenImageIO."""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator, Mapping
from typing import Any

import numpy as np

from ..post import srgb_decode

MAX_TEXTURE_PIXELS = 16384 * 16384  # decoded as float32 RGB: 3 GiB


@contextlib.contextmanager
def image_file(data: bytes, ext: str = "") -> Iterator[str]:
    """A name OpenImageIO can open holding ``data``: an anonymous in-memory file (Linux
    ``memfd``, ``/proc/self/fd/N``; the Python binding has no IOProxy), so that no copy
    of an input's texture is ever left on disk by a process killed while decoding.
    Elsewhere a temporary file in :func:`tempfile.gettempdir` (the service points it
    into the job's folder)."""
    if hasattr(os, "memfd_create"):
        fd = os.memfd_create("gpubake-image", os.MFD_CLOEXEC)
        try:
            view = memoryview(data)
            while view:
                view = view[os.write(fd, view):]
            yield f"/proc/self/fd/{fd}"
        finally:
            os.close(fd)
        return
    fd, tmp = tempfile.mkstemp(suffix=ext or ".img")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        yield tmp
    finally:
        os.unlink(tmp)


def decode_image(data: bytes, ext: str) -> np.ndarray:
    """Decode image bytes to (H, W, 3) float32 linear RGB, row 0 = top.

    Integer images (8/16-bit PNG, JPEG) are sRGB-encoded and are decoded with
    the piecewise sRGB curve unless the file declares a linear colour space;
    float images (EXR, HDR) are already linear. Alpha is ignored (the colour channels
    are read as stored, not multiplied by it), grey is replicated to RGB.
    """
    import OpenImageIO as oiio

    # alpha unassociated: glTF's (and PNG's) colour channels are not multiplied by alpha,
    # and OpenImageIO would multiply them on read (a half-transparent texel half as bright)
    config = oiio.ImageSpec()
    config.attribute("oiio:UnassociatedAlpha", 1)
    with image_file(data, ext) as tmp:
        inp = oiio.ImageInput.open(tmp, config)
        if inp is None:  # OpenImageIO names the temporary file: the caller names the image
            raise ValueError((oiio.geterror() or "unknown image format").replace(
                f'"{tmp}"', "it").replace(tmp, "it"))
        try:
            spec = inp.spec()
            if spec.width * spec.height > MAX_TEXTURE_PIXELS:
                raise ValueError(f"{spec.width} x {spec.height} pixels is more than the "
                                 f"{MAX_TEXTURE_PIXELS:,} a texture may have")
            fmt = spec.format.basetype
            px = inp.read_image(0, 0, 0, spec.nchannels, oiio.FLOAT)
            if px is None:
                raise ValueError((inp.geterror() or "read failed (truncated image?)").replace(
                    tmp, "it"))
            cs = spec.get_string_attribute("oiio:ColorSpace", "").lower()
        finally:
            inp.close()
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
#: choice) for OpenImageIO.  8-bit "fast" pages go through :mod:`gpubake.exchange.png`
#: instead (the same up filter, ISA-L's deflate: 0.09 - 0.13 s a 2048^2 page against
#: libpng's 0.27 - 0.43 s, sizes +1.5 %); "small": ~18x "fast"'s time for files ~13 %
#: smaller (bench/bench_write.py on the 1M building's pages, BENCHMARKS.md section 10).
PNG_COMPRESSION = {"fast": (1, 0x20), "small": (6, 0)}  # 0x20 = PNG_FILTER_UP


def read_uint8(path: str | os.PathLike) -> np.ndarray | None:
    """The 8-bit pixels of an image file as written: (H, W, C) uint8, alpha unassociated
    (not premultiplied), or None when the file cannot be decoded (the error is read, so
    OpenImageIO does not print it at exit). What a written page decodes to: the tests
    and benchmarks compare pages by these pixels when encoders' bytes differ."""
    import OpenImageIO as oiio

    config = oiio.ImageSpec()
    config.attribute("oiio:UnassociatedAlpha", 1)
    inp = oiio.ImageInput.open(os.fspath(path), config)
    if inp is None:
        oiio.geterror()
        return None
    try:
        return inp.read_image(format="uint8")
    finally:
        inp.close()


def write_image(path: str, pixels: np.ndarray, png: str = "fast",
                attributes: Mapping[str, Any] | None = None) -> None:
    """Write (H, W, C) uint8 or float32 pixels (row 0 = top) atomically (temp name + rename).

    png: the PNG encoding, a key of :data:`PNG_COMPRESSION` (ignored for other formats).
    attributes: header attributes by OpenImageIO name (e.g. :func:`exr_luminance_header`):
    a str, int or float, or a tuple of floats (an array, ``float[n]``).

    The same pixels give the same bytes: no time, host or software version is written
    (OpenImageIO stamps an EXR with the time of writing unless told otherwise).
    """
    import OpenImageIO as oiio

    if png not in PNG_COMPRESSION:
        raise ValueError(f"{path}: unknown PNG encoding {png!r}; expected one of "
                         f"{sorted(PNG_COMPRESSION)}")
    pixels = np.ascontiguousarray(pixels)
    ext = os.path.splitext(path)[1]
    from ..outdir import atomic_file, atomic_path

    if (ext.lower() == ".png" and png == "fast" and pixels.dtype == np.uint8
            and not attributes):
        from .png import encode_png  # up filter + ISA-L: 4 - 6x libpng's zlib level 1

        data = encode_png(pixels)
        with atomic_file(path) as f:
            f.write(data)
        return
    h, w = pixels.shape[:2]
    c = 1 if pixels.ndim == 2 else pixels.shape[2]
    fmt = oiio.UINT8 if pixels.dtype == np.uint8 else oiio.FLOAT
    spec = oiio.ImageSpec(w, h, c, fmt)
    if ext.lower() == ".exr":
        spec.attribute("compression", "zip")
        spec.attribute("DateTime", "")  # none given: OpenImageIO writes capDate = now
    for name, value in (attributes or {}).items():
        if isinstance(value, (tuple, list)):
            spec.attribute(name, oiio.TypeDesc(f"float[{len(value)}]"),
                           tuple(float(v) for v in value))
        else:
            spec.attribute(name, value)
    if ext.lower() == ".png":
        level, filt = PNG_COMPRESSION[png]
        spec.attribute("png:compressionLevel", level)
        if filt:
            spec.attribute("png:filter", filt)
    if c == 4:
        spec.alpha_channel = 3
    data = _encode(oiio, path, spec, pixels)
    if data is not None:
        # the bytes reach the file through Python, whose write() reports a full disk
        # (libpng/OpenEXR may not: a PNG truncated by ENOSPC was once seen to "succeed")
        with atomic_file(path) as f:
            f.write(data)
        return
    with atomic_path(path) as tmp:  # no memfd (not Linux): OpenImageIO writes the file
        _write_oiio(oiio, path, tmp, tmp, spec, pixels)


#: OpenEXR's ``whiteLuminance``: the luminance (cd/m2) of RGB (1, 1, 1). gpubake's float
#: pages hold luminance in cd/m2 with Y = w . RGB and w summing to 1 (both primaries of
#: :data:`gpubake.colour.Y_WEIGHTS`), so 1 unit is 1 cd/m2.
EXR_WHITE_LUMINANCE = 1.0


def exr_luminance_header(chromaticities: tuple[float, ...],
                         white_luminance: float | None = EXR_WHITE_LUMINANCE
                         ) -> dict[str, Any]:
    """The OpenEXR standard attributes that make an image's RGB absolute: its
    ``chromaticities`` (CIE x, y of red, green, blue and white: 8 floats) and
    ``whiteLuminance`` (default :data:`EXR_WHITE_LUMINANCE`); with both, a reader
    converts the pixels to CIE XYZ in cd/m2 (OpenEXR's RGBtoXYZ). white_luminance None:
    not written (pages that hold something else than luminance, e.g. lux)."""
    if len(chromaticities) != 8:
        raise ValueError(f"chromaticities: 8 numbers (red, green, blue, white x y), got "
                         f"{len(chromaticities)}")
    head: dict[str, Any] = {"chromaticities": tuple(float(c) for c in chromaticities)}
    if white_luminance is not None:
        head["whiteLuminance"] = float(white_luminance)
    return head


def _write_oiio(oiio, path: str, name: str, target: str, spec, pixels) -> None:
    out = oiio.ImageOutput.create(name)  # the format by the name's extension
    if out is None:
        raise _write_failed(path, oiio.geterror())
    ok = False
    try:
        if not out.open(target, spec):
            raise _write_failed(path, out.geterror())
        if not out.write_image(pixels):
            raise _write_failed(path, out.geterror())
        ok = True
    finally:
        closed = out.close()
    if ok and not closed:
        raise _write_failed(path, out.geterror())


def _encode(oiio, path: str, spec, pixels) -> bytes | None:
    """The encoded file in memory (an anonymous memfd); None where there is none."""
    if not hasattr(os, "memfd_create"):
        return None
    fd = os.memfd_create("gpubake-image", os.MFD_CLOEXEC)
    try:
        _write_oiio(oiio, path, path, f"/proc/self/fd/{fd}", spec, pixels)
        size = os.fstat(fd).st_size
        return os.pread(fd, size, 0) if size else b""
    finally:
        os.close(fd)


def _write_failed(path: str, message: str) -> OSError:
    """OpenImageIO's error text as an OSError (ENOSPC when the disk is full)."""
    import errno

    text = message or "could not write the image"
    low = text.lower()
    if "no space" in low:
        return OSError(errno.ENOSPC, "No space left on device", path)
    if "permission denied" in low:
        return OSError(errno.EACCES, "Permission denied", path)
    return OSError(errno.EIO, text, path)


# ---------------------------------------------------------------- header sizes
_HEAD = 1 << 18  # header bytes the hand parsers look at


def _header_dims(head: bytes) -> tuple[int, int] | None:
    """(width, height) from a PNG, JPEG or Radiance HDR header; None if unknown.

    The fallback for what OpenImageIO cannot open: truncated or forged headers
    (a PNG whose IHDR claims 100,000^2 pixels, with no image data behind it).
    """
    import re
    import struct

    if head[:8] == b"\x89PNG\r\n\x1a\n" and len(head) >= 24:
        return struct.unpack(">II", head[16:24])
    if head[:2] == b"\xff\xd8":
        i = 2
        while i + 9 < len(head):
            if head[i] != 0xFF:
                i += 1
                continue
            marker = head[i + 1]
            if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7 or marker == 0xFF:
                i += 1 if marker == 0xFF else 2
                continue
            seg = struct.unpack(">H", head[i + 2:i + 4])[0]
            if marker in (0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD,
                          0xCE, 0xCF):
                h, w = struct.unpack(">HH", head[i + 5:i + 9])
                return w, h
            i += 2 + seg
        return None
    if head[:2] == b"#?":
        m = re.search(rb"\n[-+]Y (\d+) [-+]X (\d+)\n", head[:8192])
        if m:
            return int(m.group(2)), int(m.group(1))
    return None


def _oiio_dims(name: str) -> tuple[int, int] | None:
    """(width, height) of subimage 0 from OpenImageIO's header read (no pixels read)."""
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(name)
    if inp is None:
        oiio.geterror()  # clear the thread's error
        return None
    try:
        spec = inp.spec()
        return int(spec.width), int(spec.height)
    finally:
        inp.close()


def image_size(source: bytes | str | os.PathLike) -> tuple[int, int] | None:
    """(width, height) of an image file or of image bytes, from its header only.

    Every format OpenImageIO opens (PNG, JPEG, EXR, TIFF, HDR, ...), whatever name or
    MIME type it came with. Bytes are handed to OpenImageIO as an anonymous in-memory
    file (Linux ``memfd``; the Python binding has no IOProxy), never a file on disk.
    What OpenImageIO cannot open falls back to PNG/JPEG/HDR header parsing; None if
    neither knows the size.
    """
    if isinstance(source, (bytes, bytearray, memoryview)):
        data = bytes(source)
        dims = None
        if data:
            try:
                with image_file(data) as name:
                    dims = _oiio_dims(name)
            except OSError:
                dims = None
        return dims or _header_dims(data[:_HEAD])
    path = os.fspath(source)
    dims = _oiio_dims(path)
    if dims is None:
        try:
            with open(path, "rb") as f:
                dims = _header_dims(f.read(_HEAD))
        except OSError:
            return None
    return dims
