"""shaders/texture.glsl's integer wrap arithmetic, run on the GL and compared with
Python's: ``pmod`` (float quotient for |i| < 2^22, double quotient beyond in the
``FAR_TEXCOORDS`` variant, one correction step) and ``gather_lo`` (the indices of i
and i + 1 under each glTF wrap mode, as a textureGather footprint under the sampler's
REPEAT or CLAMP_TO_EDGE, possibly reversed)."""

from __future__ import annotations

import numpy as np
import pytest

from gpubake.gl.programs import _with_defines, shader_source
from gpubake.stages import CLAMP_TO_EDGE, MIRRORED_REPEAT, REPEAT

pytestmark = pytest.mark.gl

# texture.glsl refers to the bake's texture inputs (sample_bilinear); declared here
_FRAG = """
uniform sampler2D u_tex;
ivec2 g_uvbase;
uniform isampler2D u_cases;  // (i, n, mode) per texel of one row
layout(location = 0) out ivec2 o_pair;
#include "texture.glsl"
void main() {
    g_uvbase = ivec2(0);
    ivec3 c = texelFetch(u_cases, ivec2(gl_FragCoord.xy), 0).xyz;
    o_pair = gather_lo(c.x, c.y, MODE);
}
"""


def _expected(i: int, n: int, mode: int) -> tuple[int, int]:
    if mode == CLAMP_TO_EDGE:
        return min(max(i, 0), n - 1), min(max(i + 1, 0), n - 1)
    if mode == MIRRORED_REPEAT:
        def mirror(j: int) -> int:
            m = j % (2 * n)
            return m if m < n else 2 * n - 1 - m
        return mirror(i), mirror(i + 1)
    return i % n, (i + 1) % n


def _cases() -> list[tuple[int, int, int]]:
    rng = np.random.default_rng(5)
    # 41, 61, 109: fl(1/n) < 1/n and n * fl(1/n) rounds below 1 (the step is needed)
    sizes = [1, 2, 3, 5, 7, 10, 41, 61, 109, 255, 256, 280, 384, 1000, 4095, 4096, 16384]
    out = []
    for n in sizes:
        ii = {0, 1, 2, n - 1, n, n + 1, 2 * n - 1, 2 * n, 2 * n + 1,
              2 ** 22 - 1, 2 ** 22, 2 ** 22 + 1, 2 ** 24 - 1, 2 ** 24 + 1, 2 ** 31 - 2,
              -1, -n, -n - 1, -(2 ** 31) + 1}
        # multiples of n and their neighbours near the float path's end: where the float
        # quotient k (1 - eps) truncates to k - 1 (fl(1/n) < 1/n) and the step corrects it
        # (and of their mirror images: the float path takes negative indices too)
        for k in (2 ** 22 // n - 1, 2 ** 22 // n, 2 ** 21 // n, 12345 % (2 ** 22 // n + 1)):
            ii |= {k * n - 1, k * n, k * n + 1, -k * n - 1, -k * n, -k * n + 1}
        ii |= {-(2 ** 22) + 1, -(2 ** 22), -(2 ** 22) - 1}
        ii |= set(int(v) for v in rng.integers(-(2 ** 22), 2 ** 22, 40))
        ii |= set(int(v) for v in rng.integers(-(2 ** 31) + 1, 2 ** 31 - 2, 20))
        for i in sorted(ii):
            if -(2 ** 31) < i < 2 ** 31 - 1:
                out.extend((i, n, m) for m in (REPEAT, MIRRORED_REPEAT, CLAMP_TO_EDGE))
    return out


def _from_gather(lo: int, swap: int, n: int, mode: int) -> tuple[int, int]:
    """The pair a textureGather footprint (lo, lo + 1) gives under the sampler wrap
    gpubake.gl.bake sets (REPEAT for REPEAT, else CLAMP_TO_EDGE), reversed by swap."""
    if mode == REPEAT:
        a, b = lo % n, (lo + 1) % n
    else:
        a, b = min(max(lo, 0), n - 1), min(max(lo + 1, 0), n - 1)
    return (b, a) if swap else (a, b)


@pytest.mark.parametrize("mode", [None, REPEAT, MIRRORED_REPEAT, CLAMP_TO_EDGE])
@pytest.mark.parametrize("far", [False, True])
def test_wrap_pairs_match_python(ctx, gl_session, far, mode):
    """Every case with FAR_TEXCOORDS; without it, those the CPU lets through
    (|i| < 2^22: gpubake.gl.bake.far_texcoords). mode None: the mode read per texel (a
    uniform's path); else that mode's cases with the mode a compile-time constant, as
    the bake compiles it (WRAP_S, WRAP_T): its branches folded away."""
    import moderngl

    cases = np.array([c for c in _cases() if (far or abs(c[0]) < 2 ** 22)
                      and (mode is None or c[2] == mode)], np.int32)
    defs = {"FAR_TEXCOORDS": True} if far else {}
    defs["MODE"] = "c.z" if mode is None else mode
    width = 1024
    rows = -(-len(cases) // width)
    data = np.zeros((rows * width, 3), np.int32)
    data[: len(cases)] = cases
    data[len(cases):] = (0, 1, REPEAT)
    prog = ctx.program(
        vertex_shader=_with_defines(shader_source("fullscreen.vert"), defs),
        fragment_shader=_with_defines(_FRAG.replace('#include "texture.glsl"',
                                                    shader_source("texture.glsl")), defs))
    tex = ctx.texture((width, rows), 3, data.tobytes(), dtype="i4")
    tex.filter = (moderngl.NEAREST, moderngl.NEAREST)
    out = ctx.texture((width, rows), 2, dtype="i4")
    fbo = ctx.framebuffer([out])
    vao = ctx.vertex_array(prog, [])
    try:
        fbo.use()
        fbo.viewport = (0, 0, width, rows)
        ctx.disable(moderngl.DEPTH_TEST)
        tex.use(0)
        prog["u_cases"].value = 0
        vao.render(moderngl.TRIANGLES, vertices=3)
        got = np.frombuffer(out.read(), np.int32).reshape(-1, 2)[: len(cases)]
    finally:
        # through the session: framebuffer 0 is bound before the bound fbo goes (moderngl
        # re-binds its bound framebuffer after creating the next one: a deleted name)
        gl_session.release_objects(vao, fbo, out, tex, prog)
    want = np.array([_expected(int(i), int(n), int(m)) for i, n, m in cases], np.int32)
    assert (np.abs(got[:, 0]) < 2 ** 22).all()  # within the footprint's float margin
    assert set(np.unique(got[:, 1])) <= {0, 1}
    got = np.array([_from_gather(int(lo), int(sw), int(n), int(m))
                    for (lo, sw), (_, n, m) in zip(got, cases)], np.int32)
    bad = np.flatnonzero((got != want).any(axis=1))
    assert bad.size == 0, [(tuple(cases[k]), tuple(got[k]), tuple(want[k])) for k in bad[:10]]
