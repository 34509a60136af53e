"""The colour fragment shader against its NumPy twins, on llvmpipe."""

from __future__ import annotations

import numpy as np
import pytest

from gpubake import colour, falsecolor
from gpubake.tolerances import TOL

pytestmark = pytest.mark.gl


def _page(rng, h=64, w=96):
    """Luminance spanning 1e-6 .. 1e9 cd/m2 with zeros, coloured."""
    y = 10.0 ** rng.uniform(-6, 9, (h, w))
    rgb = y[..., None] * rng.uniform(0.2, 1.0, (h, w, 3))
    rgb[rng.uniform(size=(h, w)) < 0.05] = 0.0
    return rgb.astype(np.float32)


@pytest.mark.parametrize("op", ["exposure", "reinhard", "drago", "ward-histogram"])
def test_tonemap_shader_equals_twin(gl_session, op):
    from gpubake.gl.colour import GLColour

    rng = np.random.default_rng(4)
    L = _page(rng)
    cov = np.ones(L.shape[:2], bool)
    acc = colour.StatsAccumulator()
    acc.add(L, cov)
    acc.add_histogram(L, cov)
    stats = acc.result()
    setup = colour.shader_setup(op, stats)
    gl = GLColour(gl_session, {setup.define: True}, setup.uniforms, setup.lut)
    got = np.round(gl.apply(L) * 255)
    want = np.round(colour.tonemap_rgb(L, cov, op, stats) * 255)
    assert np.abs(got - want).max() <= TOL.tonemap_lsb
    assert np.isfinite(got).all()
    # 8-bit output dithered in the shader equals post.dither_to_uint8 of the twin to +-1
    from gpubake import post

    gl8 = GLColour(gl_session, {setup.define: True}, setup.uniforms, setup.lut, output="dither")
    got8 = gl8.apply(L).astype(int)
    want8 = post.dither_to_uint8(colour.tonemap_rgb(L, cov, op, stats)).astype(int)
    assert np.abs(got8 - want8).max() <= TOL.tonemap_lsb
    assert (got8 == want8).mean() > 0.99


@pytest.mark.parametrize("smooth", [False, True])
def test_false_colour_shader_equals_twin(gl_session, smooth):
    from gpubake.gl.colour import GLColour

    rng = np.random.default_rng(5)
    L = _page(rng)
    table = falsecolor.generated_table(1e9, 10, log_decades=15, smooth=smooth)
    u = falsecolor.shader_setup(table)
    defs = {"FALSECOLOR": True, **({"FALSECOLOR_SMOOTH": True} if smooth else {})}
    gl = GLColour(gl_session, defs, {**u, "u_y_weights": colour.y_weights("rec709")})
    got = np.round(gl.apply(L) * 255)
    Y = colour.luminance(L.astype(np.float64))
    want = np.round(falsecolor.false_color(Y, None, table) * 255)
    # float32 Y in the shader vs float64 here: only texels within rounding of a band edge
    # may fall into the neighbouring band
    edges = np.asarray(table._edges, np.float64)
    near = np.min(np.abs(Y[..., None] - edges) / np.maximum(edges, 1e-30), axis=-1) < 1e-6
    bad = np.any(np.abs(got - want) > (1 if smooth else 0), axis=-1)
    assert not (bad & ~near).any()
    if smooth:
        return
    gl8 = GLColour(gl_session, defs, {**u, "u_y_weights": colour.y_weights("rec709")},
                   output="round")
    got8 = gl8.apply(L)
    assert got8.dtype == np.uint8
    assert not (np.any(got8 != want.astype(np.uint8), axis=-1) & ~near).any()


def test_two_colourers_share_a_program_not_their_uniforms(gl_session):
    """GLColours of the same defines share the session's program; each writes its own
    uniforms before every page, so interleaved pages keep their own tone mapping."""
    from gpubake.gl.colour import GLColour

    rng = np.random.default_rng(6)
    L = _page(rng, 16, 16)
    cov = np.ones(L.shape[:2], bool)
    gls = []
    for scale in (1.0, 1e4):
        acc = colour.StatsAccumulator()
        acc.add(L * scale, cov)
        acc.add_histogram(L * scale, cov)
        setup = colour.shader_setup("reinhard", acc.result())
        gls.append(GLColour(gl_session, {setup.define: True}, setup.uniforms, setup.lut))
    a, b = gls
    assert a.prog is b.prog
    want_a, want_b = a.apply(L), b.apply(L)
    assert not np.array_equal(want_a, want_b)
    np.testing.assert_array_equal(a.apply(L), want_a)  # after b's page
    np.testing.assert_array_equal(b.apply(L), want_b)
    a.release()
    np.testing.assert_array_equal(b.apply(L), want_b)
    b.release()
