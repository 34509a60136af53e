"""The one place where gpubake creates OpenGL contexts.

EGL first (surfaceless / device platform: llvmpipe, or a GPU when EGL finds
one), OSMesa through ctypes as a fallback. Every context is OpenGL 4.5 core.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os

import moderngl

from ..errors import GLUnavailableError

_CONTEXTS: dict[tuple[str, int | None], moderngl.Context] = {}


def _egl(device: int | None) -> moderngl.Context:
    kwargs = {}
    if device is not None:
        kwargs["device_index"] = device
    return moderngl.create_context(standalone=True, backend="egl", require=450, **kwargs)


class _OSMesaLoader:
    """Resolves GL entry points through OSMesaGetProcAddress (for moderngl.init_context)."""

    def __init__(self) -> None:
        name = ctypes.util.find_library("OSMesa") or "libOSMesa.so.8"
        self.lib = ctypes.CDLL(name)
        lib = self.lib
        lib.OSMesaCreateContextAttribs.restype = ctypes.c_void_p
        lib.OSMesaCreateContextAttribs.argtypes = [ctypes.POINTER(ctypes.c_int), ctypes.c_void_p]
        lib.OSMesaMakeCurrent.restype = ctypes.c_int
        lib.OSMesaMakeCurrent.argtypes = [
            ctypes.c_void_p, ctypes.c_void_p, ctypes.c_uint, ctypes.c_int, ctypes.c_int]
        lib.OSMesaGetProcAddress.restype = ctypes.c_void_p
        lib.OSMesaGetProcAddress.argtypes = [ctypes.c_char_p]
        # OSMESA_FORMAT, OSMESA_RGBA, OSMESA_PROFILE, OSMESA_CORE_PROFILE,
        # OSMESA_CONTEXT_MAJOR_VERSION 4, MINOR 5
        attribs = (ctypes.c_int * 11)(0x22, 0x1908, 0x33, 0x34, 0x36, 4, 0x37, 5, 0, 0, 0)
        self.ctx = lib.OSMesaCreateContextAttribs(attribs, None)
        if not self.ctx:
            raise GLUnavailableError("OSMesaCreateContextAttribs failed (no GL 4.5 core)")
        self.buf = (ctypes.c_ubyte * (4 * 4 * 4))()
        if not lib.OSMesaMakeCurrent(self.ctx, self.buf, 0x1401, 4, 4):  # GL_UNSIGNED_BYTE
            raise GLUnavailableError("OSMesaMakeCurrent failed")

    def load_opengl_function(self, name: str) -> int:
        return self.lib.OSMesaGetProcAddress(name.encode()) or 0

    def release(self) -> None:
        pass


def _osmesa() -> moderngl.Context:
    loader = _OSMesaLoader()
    ctx = moderngl.init_context(loader=loader) or moderngl.get_context()
    ctx._gpubake_osmesa = loader  # keep the ctypes objects alive with the context
    return ctx


def get_context(backend: str = "auto", device: int | None = None) -> moderngl.Context:
    """Return a cached OpenGL 4.5 core context.

    backend: "auto" (EGL, then OSMesa), "egl" or "osmesa"; the environment
    variable GPUBAKE_GL_BACKEND overrides "auto". device: EGL device index.
    """
    if backend == "auto":
        backend = os.environ.get("GPUBAKE_GL_BACKEND", "auto")
    key = (backend, device)
    if key in _CONTEXTS:
        return _CONTEXTS[key]
    errors = []
    order = ["egl", "osmesa"] if backend == "auto" else [backend]
    ctx = None
    for b in order:
        try:
            ctx = _egl(device) if b == "egl" else _osmesa()
            break
        except Exception as exc:  # noqa: BLE001 - report every backend's reason
            errors.append(f"{b}: {exc}")
    if ctx is None:
        raise GLUnavailableError(
            "no OpenGL 4.5 context could be created (" + "; ".join(errors) + "). "
            "Install Mesa's EGL (apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri) "
            "or OSMesa (apt-get install libosmesa6)."
        )
    _CONTEXTS[key] = ctx
    return ctx


def renderer_string(ctx: moderngl.Context) -> str:
    return f"{ctx.info['GL_RENDERER']} ({ctx.info['GL_VERSION']})"
