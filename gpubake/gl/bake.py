"""GPU bake: draw every face at its page position, one draw call per
(material variant, page), into float32 framebuffers.

Outputs per page: RGBA32F luminance (alpha = coverage), R32I owner face
index + 1, and a depth attachment (24-bit unorm: moderngl's depth_texture)
holding distance / 0.75 of the texel centre from the owner, which decides
ownership: 0 inside a face, GL_LESS, faces drawn in face order, so the nearest
face wins and equal depths go to the lowest face index (shaders/bake.frag).
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence

import moderngl
import numpy as np

from ..stages import (
    CLAMP_TO_EDGE,
    REPEAT,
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
    base = np.floor(np.minimum(np.minimum(x[:, 0], x[:, 1]), x[:, 2]))  # not min(axis=1):
    # a reduction over 3 strided corners is ~10x slower for the same values
    local = x - base[:, None, :]
    for a in (0, 1):
        n = float(size[a])
        if wrap[a] == CLAMP_TO_EDGE:
            span = np.ceil(np.maximum(np.maximum(local[:, 0, a], local[:, 1, a]), local[:, 2, a]))
            base[:, a] = np.clip(base[:, a], np.maximum(-(span + 2), -(2.0 ** 31 - 1)), n + 1)
        else:
            base[:, a] = np.mod(base[:, a], n * WRAP_PERIOD[wrap[a]])
    return local, base.astype(np.int32)


#: texture indices below this in magnitude take shaders/texture.glsl's float quotient
FAR_INDEX = 1 << 22


def far_texcoords(local: np.ndarray, base: np.ndarray) -> bool:
    """Whether a draw of these faces may need texture indices ``|i| >= 2^22`` (the
    ``FAR_TEXCOORDS`` variant of shaders/texture.glsl), from
    :func:`texture_pixel_coords`' (local (F, 3, 2), base (F, 2)).

    A lookup's indices are ``floor(x) + base`` and ``+ 1``, x interpolated between the
    face's local corners (>= 0 by construction, in double, so a rounding may step one
    pixel below 0 or past the largest); a face spanning millions of pixels needs it, the
    tiled and texture-aligned faces of real scenes never do."""
    if not base.size:
        return False
    reach = np.abs(base.astype(np.int64)) + np.ceil(local.max(axis=1)).astype(np.int64) + 2
    return bool(reach.max() >= FAR_INDEX)


#: cell size (texels) of the grid on which shrinkable_edges finds the faces near the border
SHRINK_CELL = 8
#: a face whose every point is farther than this from the border of the drawn faces has
#: no band (> sqrt(2) / 2: a texel square touching the face then has its centre in a face)
SHRINK_CLEARANCE = 0.75


def shrinkable_edges(xy: np.ndarray) -> np.ndarray:
    """Faces that need no conservative band: (F,) uint8, bits 0 - 2 (edge k: corner k ->
    corner k + 1) all set for a face *deep* inside the faces drawn, 0 for the others
    (xy: (F, 3, 2) float32 page coordinates, every face of the page, ring faces
    included).

    The border of the union U of the drawn faces (area clear of float32 rounding to 0,
    see below) lies on their edges that are not *internal* -- shared by exactly two
    drawn faces, in opposite directions, with one orientation: those two lie on either
    side and cover a neighbourhood of the edge's inner points -- and on vertices (points,
    by their float32 coordinates) that are not *interior*: every edge at them internal
    and every face at them drawn with one orientation, a fan of positive winding that
    covers a neighbourhood. A face is deep when the bounding boxes of those edges and
    vertices keep out of its own box grown by SHRINK_CLEARANCE (checked on a grid of
    SHRINK_CELL-texel cells, which only makes fewer faces deep): the grown box then
    holds no border point, so it lies in U.

    Why the band is then not needed: a texel square touching a deep face has its centre
    within sqrt(2)/2 of it, so in U: inside some face, at ownership distance exactly 0.
    Outside the deep face by more than float32 slack, the face's own fragment (distance
    > 0) would lose to that face; on it or within SHRUNK_EPS (``bake.geom``) the fragment
    is still drawn, so the depth test and its ties (a distance below the 24-bit depth's
    step rounds to 0, then the first drawn face wins) see the same fragments as with the
    band. The pages are bit-identical.

    A face counts as drawn when its float64 area exceeds 2^-16 of the sum of the two
    products' magnitudes (the geometry shader's float32 area is then never 0).
    """
    xy = np.asarray(xy, np.float32)
    f = xy.shape[0]
    out = np.zeros(f, np.uint8)
    if f < 2:
        return out
    # vertices by their exact float32 coordinates (-0 made +0)
    pts = np.ascontiguousarray((xy + np.float32(0.0)).reshape(-1, 2)).view(np.uint64).ravel()
    _, vid = np.unique(pts, return_inverse=True)
    vid = vid.reshape(f, 3).astype(np.int64)
    nv = int(vid.max()) + 1
    d1 = (xy[:, 1] - xy[:, 0]).astype(np.float64)
    d2 = (xy[:, 2] - xy[:, 0]).astype(np.float64)
    pa, pb = d1[:, 0] * d2[:, 1], d1[:, 1] * d2[:, 0]
    a2 = pa - pb
    drawn = (np.abs(a2) > 2.0 ** -16 * (np.abs(pa) + np.abs(pb))) & (
        vid[:, 0] != vid[:, 1]) & (vid[:, 1] != vid[:, 2]) & (vid[:, 2] != vid[:, 0])
    a = vid.ravel()
    b = np.roll(vid, -1, axis=1).ravel()  # edge k: corner k -> k + 1
    key = np.minimum(a, b) * nv + np.maximum(a, b)
    order = np.argsort(key, kind="stable")
    ks = key[order]
    start = np.flatnonzero(np.r_[True, ks[1:] != ks[:-1]])
    count = np.diff(np.r_[start, ks.size])
    face = np.arange(3 * f) // 3
    pair = count == 2  # shared by exactly two faces: in opposite directions, both drawn
    i0, i1 = order[start[pair]], order[start[pair] + 1]
    ok = (a[i0] == b[i1]) & drawn[face[i0]] & drawn[face[i1]] & (
        np.sign(a2[face[i0]]) == np.sign(a2[face[i1]]))
    shared = np.zeros(start.size, bool)
    shared[np.flatnonzero(pair)[ok]] = True
    internal = np.empty(3 * f, bool)
    internal[order] = np.repeat(shared, count)
    bad = np.zeros(nv, bool)
    bad[a[~internal]] = True
    bad[b[~internal]] = True
    bad[vid[~drawn].ravel()] = True
    pos = np.zeros(nv, bool)
    neg = np.zeros(nv, bool)
    pos[vid[drawn & (a2 > 0)].ravel()] = True
    neg[vid[drawn & (a2 < 0)].ravel()] = True
    interior = ~(bad | (pos & neg))
    if not (drawn & interior[vid].all(axis=1)).any():
        return out  # every face touches the border
    # the border candidates on a grid (a summed-area table of marked cells): the boxes of
    # the drawn faces' edges that are not internal, and the vertices that are not interior
    p = xy.reshape(-1, 2).astype(np.float64)
    pb_ = np.roll(xy, -1, axis=1).reshape(-1, 2).astype(np.float64)
    border = ~internal & np.repeat(drawn, 3)
    corner = np.zeros(nv, np.int64)
    corner[a] = np.arange(3 * f)  # a corner of each vertex
    vpts = p[corner[~interior]]
    blo = np.concatenate([np.minimum(p, pb_)[border], vpts])
    bhi = np.concatenate([np.maximum(p, pb_)[border], vpts])
    # face boxes (elementwise over the three corners: a reduction along a length-3 axis
    # is slow in NumPy)
    flo = np.minimum(np.minimum(xy[:, 0], xy[:, 1]), xy[:, 2]).astype(np.float64)
    fhi = np.maximum(np.maximum(xy[:, 0], xy[:, 1]), xy[:, 2]).astype(np.float64)
    flo -= SHRINK_CLEARANCE
    fhi += SHRINK_CLEARANCE
    origin = np.array([min(flo[:, k].min(), blo[:, k].min(initial=np.inf))
                       for k in (0, 1)]) - SHRINK_CELL
    top = np.array([max(fhi[:, k].max(), bhi[:, k].max(initial=-np.inf)) for k in (0, 1)])
    nx, ny = (np.floor((top - origin) / SHRINK_CELL).astype(np.int64) + 2)

    def cells(lo_, hi_):
        return (np.floor((lo_ - origin) / SHRINK_CELL).astype(np.int64),
                np.floor((hi_ - origin) / SHRINK_CELL).astype(np.int64))

    c0, c1 = cells(blo, bhi)
    diff = np.zeros((int(ny) + 1, int(nx) + 1), np.int64)
    np.add.at(diff, (c0[:, 1], c0[:, 0]), 1)
    np.add.at(diff, (c0[:, 1], c1[:, 0] + 1), -1)
    np.add.at(diff, (c1[:, 1] + 1, c0[:, 0]), -1)
    np.add.at(diff, (c1[:, 1] + 1, c1[:, 0] + 1), 1)
    marked = diff.cumsum(0).cumsum(1) > 0
    sat = np.zeros((marked.shape[0] + 1, marked.shape[1] + 1), np.int64)
    sat[1:, 1:] = marked.cumsum(0).cumsum(1)
    q0, q1 = cells(flo, fhi)
    hits = (sat[q1[:, 1] + 1, q1[:, 0] + 1] - sat[q0[:, 1], q1[:, 0] + 1]
            - sat[q1[:, 1] + 1, q0[:, 0]] + sat[q0[:, 1], q0[:, 0]])
    deep = np.flatnonzero(drawn & (hits == 0))
    out[deep] = 7
    return out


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
        # shrinkable_edges of the pages drawn, by a digest of their face coordinates (the
        # passes draw a page more than once: computed once)
        self._shrink: dict[bytes, np.ndarray] = {}
        self._hints: dict[tuple[int, int], moderngl.Texture] = {}
        self._released = False
        self.draw_calls = 0

    @property
    def ctx(self) -> moderngl.Context:
        return self.session.ctx

    def _texture(self, index: int) -> moderngl.Texture:
        tex = self._tex.get(index)
        if tex is None:
            t = self.textures[index]
            h, w = t.pixels.shape[:2]
            # RGBA32F, the alpha unused: llvmpipe fetches a 16-byte texel for less than a
            # 12-byte one (-6 to -7 % of a textured draw's instructions, BENCHMARKS.md
            # section 10), for a third more texture memory
            rgba = np.ones((h, w, 4), np.float32)
            rgba[:, :, :3] = t.pixels
            tex = self.ctx.texture((w, h), 4, rgba, dtype="f4")
            tex.filter = (moderngl.NEAREST, moderngl.NEAREST)
            # the sampler's wrap for textureGather's footprint (shaders/texture.glsl's
            # gather_lo): REPEAT as it is, CLAMP_TO_EDGE and MIRRORED_REPEAT clamped (the
            # mirror is applied to the indices in the shader)
            tex.repeat_x, tex.repeat_y = t.wrap_s == REPEAT, t.wrap_t == REPEAT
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
        """Free the textures, owner-hint textures, framebuffers and material table
        (idempotent). Baking with a released baker raises GLSessionReleasedError."""
        if self._released:
            return
        self._released = True
        self._release_targets()
        self.session.release_objects(*self._tex.values(), *self._hints.values(), self._mats)
        self._tex.clear()
        self._hints.clear()
        self._mats = None
        self._fbo = self._lum = self._owner = self._depth = None

    def __enter__(self) -> GLBaker:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()

    def __call__(self, index: int, size: tuple[int, int], faces: FaceData,
                 first_face: int = 0) -> BakedPage:
        return self.bake_page(index, size, faces, first_face)

    accepts_owner_hint = True  # see stages.PageBaker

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

    def _hint_texture(self, size, owner_hint: np.ndarray) -> moderngl.Texture:
        tex = self._hints.get(size)
        if tex is None:
            tex = self._hints[size] = self.ctx.texture(size, 1, dtype="i4")
            tex.filter = (moderngl.NEAREST, moderngl.NEAREST)
        tex.write(np.add(owner_hint, 1, dtype=np.int32))  # the array itself: no bytes copy
        return tex

    def _shrinkable(self, xy: np.ndarray) -> np.ndarray:
        xy = np.ascontiguousarray(xy, np.float32)
        key = hashlib.blake2b(xy.data, digest_size=16).digest() + xy.shape[0].to_bytes(8, "little")
        flags = self._shrink.get(key)
        if flags is None:
            flags = self._shrink[key] = shrinkable_edges(xy)
        return flags

    def bake_page(self, index: int, size: tuple[int, int], faces: FaceData,
                  first_face: int = 0, owner_hint: np.ndarray | None = None) -> BakedPage:
        """Bake one page; face ids written to the owner map are ``first_face + i``.

        owner_hint: (H, W) int32, this baker's owner map of an earlier draw of the same
        faces (-1 = not covered); every fragment but the owner's is then discarded first
        (``OWNED``: no coverage test, ownership distance or depth test), with the same
        bits as a draw without it (tests/test_owner_hint.py).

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
        hint_tex = None
        if owner_hint is not None:
            hint_tex = self._hint_texture(size, owner_hint)
            ctx.enable_only(moderngl.NOTHING)
        else:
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
        # faces deep inside the page's faces: no conservative band
        shrink = self._shrinkable(faces.xy)
        for lo, hi in zip(starts, ends):
            mat = self.materials[int(faces.material[lo])]
            defs = self.variant(mat)
            if hint_tex is not None:
                defs["OWNED"] = True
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
                if far_texcoords(local, base):
                    defs["FAR_TEXCOORDS"] = True
                # the texture's wrap modes compiled in (shaders/texture.glsl)
                defs["WRAP_S"], defs["WRAP_T"] = int(tex.wrap_s), int(tex.wrap_t)
                cols.append(local)
                cols.append(np.repeat(base[:, None, :], 3, axis=1))
                names += ["in_uv", "in_uvbase"]
                fmt += ["2f8", "2i"]
            cols.append(np.repeat(faces.material[lo:hi].astype(np.int32), 3))
            names.append("in_mat")
            fmt.append("1i")
            cols.append(np.repeat(shrink[lo:hi].astype(np.int32), 3))
            names.append("in_shrink")
            fmt.append("1i")
            prog = self.session.program("bake.vert", "bake.frag", "bake.geom", defs)
            vbo = ctx.buffer(_interleave(cols, fmt, n * 3))
            vao = ctx.vertex_array(prog, [(vbo, " ".join(fmt), *names)])
            prog["u_page_size"].value = size
            prog["u_face_base"].value = first_face + int(lo)
            mtab.use(1)
            prog["u_mats"].value = 1
            if hint_tex is not None:
                hint_tex.use(2)
                prog["u_owner"].value = 2
            if "TEXTURED" in defs:
                self._texture(mat.texture).use(0)
                prog["u_tex"].value = 0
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

    # read through the bound method (pipeline.accepts_owner_hint)
    bake_page.accepts_owner_hint = True  # type: ignore[attr-defined]
