"""GPU colour pass: a fragment shader over each float page (tone mapping or
false colour), into an RGBA32F framebuffer. NumPy twins: gpubake.colour,
gpubake.falsecolor."""

from __future__ import annotations

import moderngl
import numpy as np

from .programs import program


class GLColour:
    """Holds the program, its uniforms and the float framebuffers across pages.

    defines: {"TONEMAP_REINHARD": True} etc. (from colour.shader_setup) or
    {"FALSECOLOR": True[, "FALSECOLOR_SMOOTH": True]}; uniforms: name -> value;
    lut: optional (N,) float32 table bound as a N x 1 R32F texture to ``tm_ward_lut``.
    """

    def __init__(self, ctx: moderngl.Context, defines: dict[str, object],
                 uniforms: dict[str, object], lut: np.ndarray | None = None,
                 output: str = "float") -> None:
        """output: "float" (display colour), "dither" (8-bit, ordered dither as
        gpubake.post.dither_to_uint8) or "round" (8-bit, nearest: false colours)."""
        self.ctx = ctx
        self.output = output
        defines = dict(defines)
        if output in ("dither", "round"):
            defines["OUTPUT_8BIT"] = True
        if output == "dither":
            from ..post import BAYER8

            defines["DITHER"] = True
            uniforms = {**uniforms, "u_bayer": tuple(
                float((v + 0.5) / 64.0) for v in BAYER8.reshape(-1))}
        self.prog = program(ctx, "fullscreen.vert", "colour.frag", None, defines)
        for name, value in uniforms.items():
            if name not in self.prog:
                continue  # optimised away (e.g. an unused band array tail)
            u = self.prog[name]
            if isinstance(value, tuple) and value and isinstance(value[0], tuple):
                u.write(np.asarray(value, np.float32).tobytes())
            elif isinstance(value, tuple) and getattr(u, "array_length", 1) > 1:
                u.write(np.asarray(value, np.float32).tobytes())
            else:
                u.value = value
        self.lut = None
        if lut is not None:
            self.lut = ctx.texture((int(lut.size), 1), 1, np.asarray(lut, np.float32).tobytes(),
                                   dtype="f4")
            self.lut.filter = (moderngl.NEAREST, moderngl.NEAREST)
        self.vao = ctx.vertex_array(self.prog, [])
        self._size: tuple[int, int] | None = None

    def _targets(self, size: tuple[int, int]) -> None:
        if self._size != size:
            self.src = self.ctx.texture(size, 3, dtype="f4")
            self.src.filter = (moderngl.NEAREST, moderngl.NEAREST)
            self.dst = self.ctx.texture(size, 4, dtype="f4" if self.output == "float" else "f1")
            self.fbo = self.ctx.framebuffer([self.dst])
            self._size = size

    def apply(self, lum: np.ndarray) -> np.ndarray:
        """(H, W, 3) float32 L -> (H, W, 3) display colour: float32 sRGB-encoded [0, 1]
        (output "float") or uint8 (outputs "dither" and "round")."""
        h, w = lum.shape[:2]
        self._targets((w, h))
        self.src.write(np.ascontiguousarray(lum, np.float32))
        self.src.use(0)
        if "u_lum" in self.prog:
            self.prog["u_lum"].value = 0
        if self.lut is not None:
            self.lut.use(1)
            self.prog["tm_ward_lut"].value = 1
        self.fbo.use()
        self.fbo.viewport = (0, 0, w, h)
        self.ctx.disable(moderngl.DEPTH_TEST)
        self.vao.render(moderngl.TRIANGLES, vertices=3)
        if self.output == "float":
            out = np.frombuffer(self.dst.read(), np.float32).reshape(h, w, 4)
        else:
            out = np.frombuffer(self.dst.read(), np.uint8).reshape(h, w, 4)
        return np.ascontiguousarray(out[:, :, :3])
