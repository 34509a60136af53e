"""GPU bake: draw every face at its page position, one draw call per
(material variant, page), into float32 framebuffers.

Outputs per page: RGBA32F luminance (alpha = coverage), R32I owner face
index + 1, and a depth attachment (24-bit unorm: moderngl's depth_texture)
holding distance / 0.75 of the texel centre from the owner, which decides
ownership: 0 inside a face, GL_LESS, faces drawn in face order, so the nearest
face wins and equal depths go to the lowest face index (shaders/bake.frag).
"""

from __future__ import annotations

from collections.abc import Sequence

import moderngl
import numpy as np

from ..stages import (
    CLAMP_TO_EDGE,
    WRAP_PERIOD,
    BakedPage,
    FaceData,
    Material,
    Texture,
    draw_groups,
)
from .session import GLSession, GLSessionReleasedError, as_session


def texture_pixel_coords(uv0: np.ndarray, size: tuple[int, int], wrap: tuple[int, int]
                         ) -> tuple[np.ndarray, np.ndarray]:
    """Split texture coordinates into local pixel coordinates and an integer base.

    uv0: (F, 3, 2) float64; size: (width, height); wrap: the (s, t) GL wrap modes. The
    continuous pixel coordinate of bilinear filtering, ``x = u W - 0.5`` (``y = v H -
    0.5``), is computed in float64, and each face's whole-pixel floor of its minimum is
    moved into an int32 base: tiled coordinates of 1e4 periods keep full precision (the
    local part is uploaded as double, interpolated with double barycentrics).

    The base is then moved by whole wrap periods, which changes no lookup: into
    ``[0, n)`` under REPEAT, ``[0, 2n)`` under MIRRORED_REPEAT (n the texture's size
    along the axis); under CLAMP_TO_EDGE it is clipped to ``[-(span + 2), n + 1]`` (span:
    the face's extent in pixels), beyond which every index of the face clamps to the
    same edge texel (and never below -(2^31 - 1), int32's range: a face spanning ~2^31
    pixels is beyond any texture lookup's precision anyway). So the shader's indices are
    small and non-negative (``shaders/texture.glsl``) and any finite coordinate fits in
    int32.
    Returns (local (F, 3, 2) float64, base (F, 2) int32).
    """
    x = np.asarray(uv0, np.float64) * np.asarray(size, np.float64) - 0.5
    base = np.floor(x.min(axis=1))
    local = x - base[:, None, :]
    for a in (0, 1):
        n = float(size[a])
        if wrap[a] == CLAMP_TO_EDGE:
            span = np.ceil(local[:, :, a].max(axis=1))
            base[:, a] = np.clip(base[:, a], np.maximum(-(span + 2), -(2.0 ** 31 - 1)), n + 1)
        else:
            base[:, a] = np.mod(base[:, a], n * WRAP_PERIOD[wrap[a]])
    return local, base.astype(np.int32)


#: page sizes whose render targets a GLBaker (and a GLColour) keeps
TARGET_SIZES = 2

_DTYPES = {"f": np.float32, "f8": np.float64, "i": np.int32}


def _interleave(cols: list[np.ndarray], fmt: list[str], rows: int) -> bytes:
    """Interleaved vertex data: column k converted to the type of fmt[k] ("2f", "2f8",
    "1i", ...), rows = vertices."""
    parts = []
    for c, f in zip(cols, fmt):
        dt = _DTYPES[f.lstrip("0123456789")]
        parts.append(np.ascontiguousarray(c, dt).reshape(rows, -1).view(np.uint8))
    return np.ascontiguousarray(np.concatenate(parts, axis=1)).tobytes()


class GLBaker:
    """Holds GL objects reused across pages (textures, framebuffers) in one GLSession.

    session: the :class:`~gpubake.gl.session.GLSession` to draw with (programs come
    from ``session.program``). :meth:`release` frees the baker's objects; the session
    (context, programs) stays until ``session.release()``. A page baker in the sense
    of :class:`gpubake.stages.PageBaker` (``baker(index, size, faces, first_face)``).
    """

    def __init__(self, session: GLSession | moderngl.Context, materials: Sequence[Material],
                 textures: Sequence[Texture]) -> None:
        # a moderngl.Context made by a GLSession maps to that session; others are refused
        self.session = as_session(session)
        self.renderer = self.session.renderer
        self.materials = materials
        self.textures = textures
        self._tex: dict[int, moderngl.Texture] = {}
        self._fbo_size: tuple[int, int] | None = None
        self._fbo = self._lum = self._owner = self._depth = None
        # render targets of the last TARGET_SIZES page sizes (a layout's last page is often
        # smaller: pages alternating between two sizes keep both instead of reallocating
        # 96 MB of attachments per page), the current ones in the attributes above
        self._targets: dict[tuple[int, int], tuple] = {}
        self._mats: moderngl.Texture | None = None
        self._released = False
        self.draw_calls = 0

    @property
    def ctx(self) -> moderngl.Context:
        return self.session.ctx

    def _texture(self, index: int) -> moderngl.Texture:
        tex = self._tex.get(index)
        if tex is None:
            px = self.textures[index].pixels
            h, w = px.shape[:2]
            tex = self.ctx.texture((w, h), 3, np.ascontiguousarray(px, np.float32).tobytes(),
                                   dtype="f4")
            tex.filter = (moderngl.NEAREST, moderngl.NEAREST)
            self._tex[index] = tex
        return tex

    def reserve(self, sizes) -> None:
        """Allocate ahead of the first page what baking allocates on first use: the
        render targets of (up to :data:`TARGET_SIZES` of) the page ``sizes`` given, each
        cleared once so its memory is mapped, and every texture uploaded (a benchmark
        times this apart as setup, as a peer's scene build is)."""
        if self._released:
            raise GLSessionReleasedError("this GLBaker was released")
        self.session.make_current()
        for size in list(dict.fromkeys(tuple(int(v) for v in sz) for sz in sizes))[
                :TARGET_SIZES]:
            self._framebuffer(size).clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        for i in range(len(self.textures)):
            self._texture(i)
        self._material_table()
        self.session.finish()

    def _release_targets(self) -> None:
        for objs in self._targets.values():
            self.session.release_objects(*objs)
        self._targets.clear()
        self._fbo = self._lum = self._owner = self._depth = None
        self._fbo_size = None

    def _framebuffer(self, size: tuple[int, int]) -> moderngl.Framebuffer:
        objs = self._targets.pop(size, None)
        if objs is None:
            while len(self._targets) >= TARGET_SIZES:  # the least recently used size goes
                self.session.release_objects(*self._targets.pop(next(iter(self._targets))))
            lum = self.ctx.texture(size, 4, dtype="f4")
            owner = self.ctx.texture(size, 1, dtype="i4")
            depth = self.ctx.depth_texture(size)
            objs = (self.ctx.framebuffer([lum, owner], depth), lum, owner, depth)
        self._targets[size] = objs  # most recently used last
        self._fbo, self._lum, self._owner, self._depth = objs
        self._fbo_size = size
        return self._fbo

    def release(self) -> None:
        """Free the textures, framebuffer and material table (idempotent). Baking with a
        released baker raises GLSessionReleasedError."""
        if self._released:
            return
        self._released = True
        self._release_targets()
        self.session.release_objects(*self._tex.values(), self._mats)
        self._tex.clear()
        self._mats = None
        self._fbo = self._lum = self._owner = self._depth = None

    def __enter__(self) -> GLBaker:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()

    def __call__(self, index: int, size: tuple[int, int], faces: FaceData,
                 first_face: int = 0) -> BakedPage:
        return self.bake_page(index, size, faces, first_face)

    def variant(self, mat: Material) -> dict[str, object]:
        return {f: True for f in mat.features()}

    def _material_table(self) -> moderngl.Texture:
        """2 x M RGBA32F: (color.rgb, kd) and (self_luminance.rgb, ktd) per material."""
        if self._mats is None:
            rows = np.array([[*m.color, m.kd, *m.self_luminance, m.ktd]
                             for m in self.materials], np.float32).reshape(-1, 2, 4)
            self._mats = self.ctx.texture((2, len(self.materials)), 4, rows.tobytes(),
                                          dtype="f4")
            self._mats.filter = (moderngl.NEAREST, moderngl.NEAREST)
        return self._mats

    def bake_page(self, index: int, size: tuple[int, int], faces: FaceData,
                  first_face: int = 0) -> BakedPage:
        """Bake one page; face ids written to the owner map are ``first_face + i``.

        One draw call per run of faces with the same draw group (shader variant
        and texture, see :func:`draw_groups`); faces should be sorted by it
        (the layout does), so that a page takes one draw per variant and texture.
        """
        if self._released:
            raise GLSessionReleasedError("this GLBaker was released")
        ctx = self.session.make_current()
        fbo = self._framebuffer(size)
        fbo.use()
        fbo.viewport = (0, 0, *size)
        fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        ctx.enable_only(moderngl.DEPTH_TEST)
        # strictly less: at equal depth (0 for every face containing the texel
        # centre) the first drawn face keeps the texel; draws go in face order
        ctx.depth_func = "<"
        group = draw_groups(self.materials)[faces.material] if faces.material.size else \
            np.zeros(0, int)
        if group.size:
            bounds = np.flatnonzero(np.diff(group)) + 1
            starts = np.concatenate([[0], bounds])
            ends = np.concatenate([bounds, [group.size]])
        else:
            starts = ends = np.zeros(0, int)
        mtab = self._material_table()
        for lo, hi in zip(starts, ends):
            mat = self.materials[int(faces.material[lo])]
            defs = self.variant(mat)
            prog = self.session.program("bake.vert", "bake.frag", "bake.geom", defs)
            n = hi - lo
            cols = [faces.xy[lo:hi], faces.e_front[lo:hi]]
            names = ["in_xy", "in_ep"]
            fmt = ["2f", "3f"]
            if "TRANSMISSIVE" in defs:
                cols.append(faces.e_back[lo:hi])
                names.append("in_en")
                fmt.append("3f")
            if "TEXTURED" in defs:
                tex = self.textures[mat.texture]
                local, base = texture_pixel_coords(faces.uv0[lo:hi], tex.size,
                                                   (tex.wrap_s, tex.wrap_t))
                cols.append(local)
                cols.append(np.repeat(base[:, None, :], 3, axis=1))
                names += ["in_uv", "in_uvbase"]
                fmt += ["2f8", "2i"]
            cols.append(np.repeat(faces.material[lo:hi].astype(np.int32), 3))
            names.append("in_mat")
            fmt.append("1i")
            vbo = ctx.buffer(_interleave(cols, fmt, n * 3))
            vao = ctx.vertex_array(prog, [(vbo, " ".join(fmt), *names)])
            prog["u_page_size"].value = size
            prog["u_face_base"].value = first_face + int(lo)
            mtab.use(1)
            prog["u_mats"].value = 1
            if "TEXTURED" in defs:
                tex = self.textures[mat.texture]
                self._texture(mat.texture).use(0)
                prog["u_tex"].value = 0
                prog["u_wrap"].value = (tex.wrap_s, tex.wrap_t)
            vao.render(moderngl.TRIANGLES)
            self.draw_calls += 1
            vao.release()
            vbo.release()
        w, h = size
        self.session.finish()  # the draw, without the GIL: worker threads run meanwhile
        rgba = np.empty((h, w, 4), np.float32)  # writable: the pipeline reuses its alpha
        self._lum.read_into(rgba)
        owner = np.empty((h, w), np.int32)
        self._owner.read_into(owner)
        owner -= 1  # the attachment holds face index + 1 (0 = not covered)
        covered = owner >= 0
        return BakedPage(index=index, luminance=rgba[:, :, :3], covered=covered, owner=owner)
