"""GPU colour pass: a fragment shader over each float page (tone mapping or
false colour), into an RGBA32F framebuffer. NumPy twins: gpubake.colour,
gpubake.falsecolor."""

from __future__ import annotations

import moderngl
import numpy as np

from .bake import TARGET_SIZES
from .session import GLSession, GLSessionReleasedError, as_session


class GLColour:
    """Holds the program, its uniforms and the float framebuffers across pages.

    session: the :class:`~gpubake.gl.session.GLSession` to draw with.
    defines: {"TONEMAP_REINHARD": True} etc. (from colour.shader_setup) or
    {"FALSECOLOR": True[, "FALSECOLOR_SMOOTH": True]}; uniforms: name -> value;
    lut: optional (N,) float32 table bound as a N x 1 R32F texture to ``tm_ward_lut``.
    The program is the session's (cached, shared with other GLColours of the same
    defines), so the uniforms are written before each page. :meth:`release` frees the
    textures, framebuffer and vertex array.
    """

    def __init__(self, session: GLSession | moderngl.Context, defines: dict[str, object],
                 uniforms: dict[str, object], lut: np.ndarray | None = None,
                 output: str = "float") -> None:
        """output: "float" (display colour), "dither" (8-bit, ordered dither as
        gpubake.post.dither_to_uint8) or "round" (8-bit, nearest: false colours)."""
        # a moderngl.Context made by a GLSession maps to that session; others are refused
        self.session = as_session(session)
        self.output = output
        defines = dict(defines)
        if output in ("dither", "round"):
            defines["OUTPUT_8BIT"] = True
        if output == "dither":
            from ..post import BAYER8

            defines["DITHER"] = True
            uniforms = {**uniforms, "u_bayer": tuple(
                float((v + 0.5) / 64.0) for v in BAYER8.reshape(-1))}
        ctx = self.session.make_current()
        self.prog = self.session.program("fullscreen.vert", "colour.frag", None, defines)
        self._uniforms: list[tuple[str, object]] = []
        for name, value in uniforms.items():
            if name not in self.prog:
                continue  # optimised away (e.g. an unused band array tail)
            u = self.prog[name]
            if isinstance(value, tuple) and value and isinstance(value[0], tuple):
                value = np.asarray(value, np.float32).tobytes()
            elif isinstance(value, tuple) and getattr(u, "array_length", 1) > 1:
                value = np.asarray(value, np.float32).tobytes()
            self._uniforms.append((name, value))
        self._write_uniforms()  # errors (a wrong value type) show here, not per page
        self.lut = None
        if lut is not None:
            self.lut = ctx.texture((int(lut.size), 1), 1, np.asarray(lut, np.float32).tobytes(),
                                   dtype="f4")
            self.lut.filter = (moderngl.NEAREST, moderngl.NEAREST)
        self.vao = ctx.vertex_array(self.prog, [])
        self.src = self.dst = self.fbo = None
        self._size: tuple[tuple[int, int], int] | None = None
        # targets per (size, components), the last TARGET_SIZES kept (as GLBaker's)
        self._targets: dict[tuple[tuple[int, int], int], tuple] = {}
        self._released = False

    @property
    def ctx(self) -> moderngl.Context:
        return self.session.ctx

    def _write_uniforms(self) -> None:
        for name, value in self._uniforms:
            if isinstance(value, bytes):
                self.prog[name].write(value)
            else:
                self.prog[name].value = value

    def _release_targets(self) -> None:
        for objs in self._targets.values():
            self.session.release_objects(*objs)
        self._targets.clear()
        self.src = self.dst = self.fbo = None
        self._size = None

    def _use_targets(self, size: tuple[int, int], components: int) -> None:
        key = (size, components)
        objs = self._targets.pop(key, None)
        if objs is None:
            while len(self._targets) >= TARGET_SIZES:  # the least recently used goes
                self.session.release_objects(*self._targets.pop(next(iter(self._targets))))
            src = self.ctx.texture(size, components, dtype="f4")
            src.filter = (moderngl.NEAREST, moderngl.NEAREST)
            dst = self.ctx.texture(size, 4, dtype="f4" if self.output == "float" else "f1")
            objs = (self.ctx.framebuffer([dst]), src, dst)
        self._targets[key] = objs
        self.fbo, self.src, self.dst = objs
        self._size = key

    def apply(self, lum: np.ndarray) -> np.ndarray:
        """(H, W, 3) float32 L -> (H, W, 3) display colour: float32 sRGB-encoded [0, 1]
        (output "float") or uint8 (outputs "dither" and "round"). An (H, W, 4) input is
        uploaded as it is (RGBA32F; the shader reads RGB): a page store's array needs no
        copy."""
        if self._released:
            raise GLSessionReleasedError("this GLColour was released")
        ctx = self.session.make_current()
        h, w = lum.shape[:2]
        if lum.ndim != 3 or lum.shape[2] not in (3, 4):
            raise ValueError(f"expected an (H, W, 3) or (H, W, 4) page, got {lum.shape}")
        self._use_targets((w, h), int(lum.shape[2]))
        self._write_uniforms()
        self.src.write(np.ascontiguousarray(lum, np.float32))
        self.src.use(0)
        if "u_lum" in self.prog:
            self.prog["u_lum"].value = 0
        if self.lut is not None:
            self.lut.use(1)
            self.prog["tm_ward_lut"].value = 1
        self.fbo.use()
        self.fbo.viewport = (0, 0, w, h)
        ctx.disable(moderngl.DEPTH_TEST)
        self.vao.render(moderngl.TRIANGLES, vertices=3)
        self.session.finish()  # without the GIL (see GLSession.finish)
        # RGB read back by GL (glReadPixels GL_RGB): the same bytes as slicing the RGBA
        # attachment, without NumPy's strided 3-of-4 copy (~70 ms per 2048^2 page)
        if self.output == "float":
            return np.frombuffer(self.fbo.read(components=3, dtype="f4"),
                                 np.float32).reshape(h, w, 3)
        return np.frombuffer(self.fbo.read(components=3, dtype="f1"), np.uint8).reshape(h, w, 3)

    def release(self) -> None:
        """Free the textures, framebuffer and vertex array (idempotent; the program is
        the session's). Applying a released GLColour raises GLSessionReleasedError."""
        if self._released:
            return
        self._released = True
        self._release_targets()
        self.session.release_objects(self.vao, self.lut)
        self.vao = self.lut = None
        self.src = self.dst = self.fbo = None

    def __enter__(self) -> GLColour:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()
