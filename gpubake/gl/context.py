"""OpenGL contexts: the one place where gpubake creates them, and GLSession, which
owns one (its context, its compiled programs, their release).

EGL first (surfaceless / device platform: llvmpipe, or a GPU when EGL finds
one), OSMesa through ctypes as a fallback. Every context is OpenGL 4.5 core.

The public home of the session API is :mod:`gpubake.gl.session` (it re-exports
:class:`GLSession`, :func:`shared_session`, :func:`release_shared`); it is defined here,
beside the one code that creates contexts.

GLSession rules (tested in tests/test_contexts.py):

* Any number of sessions may exist in a process, EGL and OSMesa mixed. GL calls go
  to whichever context is current on the thread, so everything gpubake does with a
  session starts with :meth:`GLSession.make_current` (GLBaker, GLColour and
  :meth:`GLSession.program` do it themselves); code that uses ``session.ctx``
  directly calls ``make_current()`` first. Switching costs microseconds and is
  skipped when the session is already current.
* A session is current on one thread at a time. Using it on a second thread while it
  is current on another one raises RuntimeError: call :meth:`GLSession.detach` on
  the first thread to hand it over (also before that thread ends: an EGL context
  left current on a finished thread cannot be made current anywhere else). Release
  from another thread destroys the context without deleting its objects one by one.
* Sessions set ``ctx.gc_mode = "context_gc"``: a moderngl object dropped without
  ``release()`` is queued on its own context and freed the next time that session
  is made current (never in whatever context happens to be current when Python
  collects it). Release explicitly where you can (``GLBaker.release()``,
  ``GLColour.release()``).
* :meth:`GLSession.release` frees the programs and destroys the context (EGL:
  eglDestroyContext; OSMesa: OSMesaDestroyContext). It is idempotent; afterwards
  every use of the session (``ctx``, ``program``, ``make_current``, and bakers
  made with it) raises :class:`GLSessionReleasedError`.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import threading
import weakref

import moderngl

from ..errors import GLUnavailableError, OptionError
from . import programs

BACKENDS = ("auto", "egl", "osmesa")


def _egl(device: int | None) -> moderngl.Context:
    kwargs = {}
    if device is not None:
        kwargs["device_index"] = device
    return moderngl.create_context(standalone=True, backend="egl", require=450, **kwargs)


_GL_UNSIGNED_BYTE = 0x1401


class _OSMesaLoader:
    """One OSMesa context; moderngl.init_context's loader.

    moderngl calls ``load_opengl_function`` for the GL entry points (resolved through
    OSMesaGetProcAddress), ``__enter__`` / ``__exit__`` from ``Context.__enter__`` /
    ``__exit__`` (make current / none current), and ``release`` from
    ``Context.release`` (OSMesaDestroyContext).
    """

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
        lib.OSMesaDestroyContext.restype = None
        lib.OSMesaDestroyContext.argtypes = [ctypes.c_void_p]
        # OSMESA_FORMAT, OSMESA_RGBA, OSMESA_PROFILE, OSMESA_CORE_PROFILE,
        # OSMESA_CONTEXT_MAJOR_VERSION 4, MINOR 5
        attribs = (ctypes.c_int * 11)(0x22, 0x1908, 0x33, 0x34, 0x36, 4, 0x37, 5, 0, 0, 0)
        self.ctx = lib.OSMesaCreateContextAttribs(attribs, None)
        if not self.ctx:
            raise GLUnavailableError("OSMesaCreateContextAttribs failed (no GL 4.5 core)")
        # a 4 x 4 colour buffer to be current with; gpubake only draws into framebuffers
        self.buf = (ctypes.c_ubyte * (4 * 4 * 4))()
        self.__enter__()

    def load_opengl_function(self, name: str) -> int:
        return self.lib.OSMesaGetProcAddress(name.encode()) or 0

    def __enter__(self) -> None:
        if not self.ctx:
            raise GLUnavailableError("the OSMesa context was destroyed")
        if not self.lib.OSMesaMakeCurrent(self.ctx, self.buf, _GL_UNSIGNED_BYTE, 4, 4):
            raise GLUnavailableError("OSMesaMakeCurrent failed")

    def __exit__(self, *exc: object) -> None:
        self.lib.OSMesaMakeCurrent(None, None, _GL_UNSIGNED_BYTE, 0, 0)

    def release(self) -> None:
        """OSMesaDestroyContext, once."""
        if self.ctx:
            ctx, self.ctx = self.ctx, None
            self.lib.OSMesaDestroyContext(ctx)


def _gl_function(ctx: moderngl.Context, backend: str, name: str):
    """A GL entry point of ``ctx``'s backend as a ctypes function taking and returning
    nothing (OSMesaGetProcAddress, or eglGetProcAddress: libglvnd's dispatch stub, which
    calls the current context's)."""
    if backend == "osmesa":
        addr = ctx._gpubake_osmesa.load_opengl_function(name)
    else:
        egl = ctypes.CDLL(ctypes.util.find_library("EGL") or "libEGL.so.1")
        egl.eglGetProcAddress.restype = ctypes.c_void_p
        egl.eglGetProcAddress.argtypes = [ctypes.c_char_p]
        addr = egl.eglGetProcAddress(name.encode())
        # an EGL without libglvnd and EGL_KHR_get_all_proc_addresses returns NULL for core
        # functions: the symbol of the GL library itself then
        for lib in ("libOpenGL.so.0", "libGL.so.1") if not addr else ():
            try:
                addr = ctypes.cast(getattr(ctypes.CDLL(lib), name), ctypes.c_void_p).value
            except (OSError, AttributeError):
                continue
            if addr:
                break
    if not addr:
        raise GLUnavailableError(f"{backend}: no {name} entry point")
    return ctypes.CFUNCTYPE(None)(addr)


def _osmesa() -> moderngl.Context:
    loader = _OSMesaLoader()
    ctx = moderngl.init_context(loader=loader) or moderngl.get_context()
    ctx._gpubake_osmesa = loader  # keep the ctypes objects alive with the context
    return ctx


def resolve_backend(backend: str = "auto") -> str:
    """The backend request after the GPUBAKE_GL_BACKEND override of "auto"."""
    if backend == "auto":
        backend = os.environ.get("GPUBAKE_GL_BACKEND", "auto") or "auto"
    return backend


def create_context(backend: str = "auto",
                   device: int | None = None) -> tuple[moderngl.Context, str]:
    """A new OpenGL 4.5 core context, current on this thread, and the backend that made
    it ("egl" or "osmesa").

    backend: "auto" (EGL, then OSMesa), "egl" or "osmesa"; the environment
    variable GPUBAKE_GL_BACKEND overrides "auto". device: EGL device index.
    Raises GLUnavailableError (listing every backend's reason) when none works.
    """
    backend = resolve_backend(backend)
    if backend not in BACKENDS:
        raise OptionError(
            f"unknown OpenGL backend {backend!r} (one of {', '.join(BACKENDS)}; "
            "GPUBAKE_GL_BACKEND overrides 'auto')")
    errors = []
    order = ["egl", "osmesa"] if backend == "auto" else [backend]
    for b in order:
        try:
            ctx = _egl(device) if b == "egl" else _osmesa()
        except Exception as exc:  # noqa: BLE001 - report every backend's reason
            errors.append(f"{b}: {exc}")
            continue
        return ctx, b
    raise GLUnavailableError(
        "no OpenGL 4.5 context could be created (" + "; ".join(errors) + "). "
        "Install Mesa's EGL (apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri) "
        "or OSMesa (apt-get install libosmesa6)."
    )


def renderer_string(ctx: moderngl.Context) -> str:
    return f"{ctx.info['GL_RENDERER']} ({ctx.info['GL_VERSION']})"


# ---------------------------------------------------------------- GLSession
_INVALID = getattr(moderngl, "InvalidObject", ())


class GLSessionReleasedError(RuntimeError):
    """A released GLSession (or a GLBaker / GLColour made with one) was used."""


_TLS = threading.local()  # .session: weakref to the session last made current here


def _current_on_this_thread() -> GLSession | None:
    ref = getattr(_TLS, "session", None)
    return ref() if ref is not None else None


def _leave_current(session: GLSession) -> None:
    """Unbind the other session current on this thread, if any (an EGL context left
    bound in libglvnd while an OSMesa one is used would not be re-bound later)."""
    prev = _current_on_this_thread()
    if prev is not None and prev is not session:
        if prev._ctx is not None:
            prev._ctx.__exit__(None, None, None)
        prev._thread = None
        _TLS.session = None


class GLSession:
    """An OpenGL 4.5 core context with a program cache.

    backend: "auto" (EGL, then OSMesa; GPUBAKE_GL_BACKEND overrides it), "egl" or
    "osmesa"; device: EGL device index. Raises GLUnavailableError when no context
    can be made.

    Attributes: ``ctx`` (moderngl.Context), ``renderer`` (GL_RENDERER and
    GL_VERSION), ``backend`` (the one used: "egl" or "osmesa"), ``device``,
    ``shared`` (True for :func:`shared_session`'s).
    """

    def __init__(self, backend: str = "auto", device: int | None = None) -> None:
        self.device = device
        self.shared = False
        self._released = False
        self._programs: dict[tuple, moderngl.Program] = {}
        self._thread: threading.Thread | None = None
        self._finish = None
        _leave_current(self)
        ctx, used = create_context(backend, device)  # current on this thread now
        self._ctx: moderngl.Context | None = ctx
        self.backend = used
        ctx.gc_mode = "context_gc"
        ctx._gpubake_session = weakref.ref(self)  # see as_session
        self._became_current()
        self.renderer = renderer_string(ctx)
        # framebuffer 0, bound before a bound framebuffer is released: moderngl re-binds
        # the bound framebuffer after creating another (a deleted name: an error)
        self._default_fbo = ctx.detect_framebuffer(0)

    # ------------------------------------------------------------ state
    @property
    def released(self) -> bool:
        return self._released

    @property
    def ctx(self) -> moderngl.Context:
        if self._ctx is None:
            raise GLSessionReleasedError(
                f"this GLSession ({self.backend}) was released; create a new GLSession")
        return self._ctx

    def __repr__(self) -> str:
        state = "released" if self._released else "live"
        return f"<GLSession {self.backend} device={self.device} {state}: {self.renderer}>"

    def finish(self) -> None:
        """glFinish with the GIL released (moderngl holds it through every call, a read
        back waiting for the draw included): called before reading a page back, so that
        the bake's worker threads (statistics, gutter fill, PNG encoding) run while the
        GL draws. Through ctypes, which releases the GIL around a foreign call. For the
        thread the session is current on, right after drawing (it does not make the
        context current, so queued objects are collected where they were before)."""
        if self._finish is None:
            try:
                self._finish = _gl_function(self._ctx, self.backend, "glFinish")
            except (GLUnavailableError, OSError):
                self._finish = self._ctx.finish  # moderngl's (holds the GIL), never none
        self._finish()

    def _became_current(self) -> None:
        _TLS.session = weakref.ref(self)
        self._thread = threading.current_thread()

    # ------------------------------------------------------------ use
    def make_current(self) -> moderngl.Context:
        """Make the context current on this thread (if it is not already), free the
        objects queued by garbage collection, and return it."""
        ctx = self.ctx
        if _current_on_this_thread() is not self:
            owner = self._thread
            if owner is not None and owner is not threading.current_thread():
                state = "" if owner.is_alive() else ", which ended without detach()"
                raise RuntimeError(
                    f"this GLSession is current on thread {owner.name!r}{state}; call "
                    "detach() there before using the session on another thread")
            self._bind(ctx)
        if ctx.objects:
            self._collect(ctx)
        return ctx

    def _bind(self, ctx: moderngl.Context) -> None:
        _leave_current(self)
        if self.backend == "egl":
            # unbind first: after an OSMesa context was current on this thread,
            # libglvnd still takes this EGL context for current and skips the
            # rebind, leaving Mesa's shared dispatch on the OSMesa context
            ctx.__exit__(None, None, None)
        ctx.__enter__()
        self._became_current()

    def detach(self) -> None:
        """Make no context current on this thread (if this session is), so that
        another thread may use the session."""
        if self._ctx is not None and _current_on_this_thread() is self:
            self._ctx.__exit__(None, None, None)
            _TLS.session = None
            self._thread = None

    @staticmethod
    def _collect(ctx: moderngl.Context) -> None:
        """Release what moderngl queued for this context (objects collected unreleased;
        entries of objects already released are skipped)."""
        while ctx.objects:
            obj = ctx.objects.popleft()
            if not isinstance(obj, _INVALID) and hasattr(obj, "release"):
                obj.release()

    def release_objects(self, *objects: object) -> None:
        """Release moderngl objects made in this session (None entries are skipped),
        with the context current; a no-op once the session is released (they went with
        the context)."""
        if self._released:
            return
        ctx = self.make_current()
        bound = ctx.fbo
        if bound is not None and any(o is bound for o in objects):
            self._default_fbo.use()
        for obj in objects:
            if obj is not None:
                obj.release()

    def program(self, vertex: str, fragment: str, geometry: str | None = None,
                defines: dict[str, object] | None = None) -> moderngl.Program:
        """The program of these shader files (names under gpubake/shaders) and defines,
        compiled on first use and cached for the session's life (cache key: the three
        names and the sorted defines)."""
        defines = dict(defines or {})
        key = (vertex, geometry, fragment, tuple(sorted(defines.items())))
        prog = self._programs.get(key)
        if prog is None:
            ctx = self.make_current()
            src = programs.shader_source
            prog = ctx.program(
                vertex_shader=programs._with_defines(src(vertex), defines),
                geometry_shader=programs._with_defines(src(geometry), defines)
                if geometry else None,
                fragment_shader=programs._with_defines(src(fragment), defines),
            )
            self._programs[key] = prog
        return prog

    @property
    def program_count(self) -> int:
        """How many programs this session has compiled (and holds)."""
        return len(self._programs)

    # ------------------------------------------------------------ release
    def release(self) -> None:
        """Release the cached programs and destroy the context. Idempotent."""
        if self._released:
            return
        ctx = self._ctx
        self._released = True
        owner = self._thread
        elsewhere = owner is not None and owner is not threading.current_thread()
        try:
            try:
                if not elsewhere:  # else the objects just die with the context
                    if _current_on_this_thread() is not self:
                        self._bind(ctx)  # objects are deleted in the current context
                    for prog in self._programs.values():
                        prog.release()
                    self._collect(ctx)
            finally:
                self._programs.clear()
                self._default_fbo = None
                ctx.gc_mode = None  # objects still referenced elsewhere die with ctx
                if not elsewhere:
                    ctx.__exit__(None, None, None)  # none current: destroyed right away
                if _current_on_this_thread() is self:
                    _TLS.session = None
                self._thread = None
                ctx.release()
        finally:
            self._ctx = None
            _forget_shared(self)

    def __enter__(self) -> GLSession:
        self.make_current()
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


# ---------------------------------------------------------------- shared sessions
_SHARED: dict[tuple[str, int | None], GLSession] = {}
_SHARED_LOCK = threading.Lock()


def shared_session(backend: str = "auto", device: int | None = None) -> GLSession:
    """The process-wide session for (backend, device), created on first use (for
    long-lived workers; a released one is replaced). "auto" is resolved through
    GPUBAKE_GL_BACKEND first, as :class:`GLSession` does."""
    key = (resolve_backend(backend), device)
    with _SHARED_LOCK:
        s = _SHARED.get(key)
        if s is None or s.released:
            s = GLSession(backend, device)
            s.shared = True
            _SHARED[key] = s
        return s


def release_shared() -> None:
    """Release every shared session (they are re-created on the next use)."""
    with _SHARED_LOCK:
        sessions = list(_SHARED.values())
        _SHARED.clear()
    for s in sessions:
        s.release()


def _forget_shared(session: GLSession) -> None:
    if not session.shared:
        return
    with _SHARED_LOCK:
        for k, v in list(_SHARED.items()):
            if v is session:
                del _SHARED[k]


def as_session(obj: GLSession | moderngl.Context) -> GLSession:
    """``obj`` if it is a GLSession; for a moderngl.Context, the live session that owns
    it (a context made by a session knows it; any other is refused)."""
    if isinstance(obj, GLSession):
        return obj
    if obj is None:
        raise TypeError("a GLSession is required (got None): GLSession(backend, device), "
                        "or shared_session() in a long-lived worker")
    ref = getattr(obj, "_gpubake_session", None)
    session = ref() if ref is not None else None
    if session is None:
        raise TypeError(f"expected a GLSession, got {type(obj).__name__} not made by one "
                        "(contexts come from gpubake.gl.session.GLSession)")
    if session.released:
        raise GLSessionReleasedError("the GLSession of this context was released")
    return session
