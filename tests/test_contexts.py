"""OpenGL contexts and GLSession.

Both context backends on llvmpipe (EGL and OSMesa through ctypes) give the same bake,
and a clear error when neither can be made. GLSession: its program cache, release
(idempotent; later use raises), many create / bake / release cycles per backend,
several sessions at once (EGL and OSMesa mixed), the one-thread-at-a-time rule, the
shared sessions, and GLBaker / GLColour releasing their objects.
"""

from __future__ import annotations

import gc
import json
import subprocess
import sys
import threading

import numpy as np
import pytest

from gpubake.stages import FaceData, Material
from gpubake.synth import MaterialSpec, MeshSpec, SceneSpec, quad_grid, write_scene
from tests.helpers.generators import random_triangles
from tests.helpers.gl import gl_required

gl = pytest.mark.gl


def _scene(tmp_path):
    pos, tri = quad_grid(6, 6, (1.0, 1.0))
    e = np.stack([100 * pos[:, 0], 100 * pos[:, 1], np.full(len(pos), 30.0)], 1)
    return write_scene(tmp_path / "q.glb", SceneSpec(
        meshes=[MeshSpec(pos, tri, e, e_neg=e[::-1].copy(), name="q")],
        materials=[MaterialSpec("m", kd=0.6, ktd=0.3)]))


@gl
def test_egl_and_osmesa_bake_the_same_bytes(tmp_path):
    scene = _scene(tmp_path)
    outs = {}
    for backend in ("egl", "osmesa"):
        out = tmp_path / backend
        r = subprocess.run([sys.executable, "-m", "gpubake.cli", "bake", str(scene), "-o",
                            str(out), "--gl", backend, "--texel-size", "0.02", "-q"],
                           capture_output=True, text=True, timeout=300)
        if backend == "osmesa" and r.returncode == 6 and not gl_required():
            pytest.skip(f"OSMesa unavailable (apt-get install libosmesa6): {r.stderr}")
        assert r.returncode == 0, r.stderr  # in CI, a missing OSMesa fails (exit 6)
        rep = json.loads((out / "report.json").read_text())
        # the renderer the bake ran on is named: the one a session of that backend names
        # in this process (GL_RENDERER and GL_VERSION; on a GPU machine EGL names the GPU)
        s = _session(backend)
        try:
            assert rep["renderer"] == s.renderer and s.renderer.strip(), (rep, s.renderer)
        finally:
            s.release()
        outs[backend] = out
    for f in ("atlas_000.png", "q.wrl"):
        assert (outs["egl"] / f).read_bytes() == (outs["osmesa"] / f).read_bytes()


def test_no_context_is_a_clear_error(monkeypatch):
    from gpubake.errors import GLUnavailableError
    from gpubake.gl import context
    from gpubake.gl.session import GLSession

    def fail(*a, **k):
        raise RuntimeError("not here")

    monkeypatch.setattr(context, "_egl", fail)
    monkeypatch.setattr(context, "_osmesa", fail)
    monkeypatch.delenv("GPUBAKE_GL_BACKEND", raising=False)
    for make in (lambda: GLSession("auto", device=12345),
                 lambda: context.shared_session("auto", device=12345)):
        with pytest.raises(GLUnavailableError) as ei:
            make()
        msg = str(ei.value)
        assert "egl: not here" in msg and "osmesa: not here" in msg and "apt-get install" in msg
        assert ei.value.exit_code == 6


def test_unknown_backend_is_an_option_error(monkeypatch):
    from gpubake.errors import OptionError
    from gpubake.gl.session import GLSession

    monkeypatch.setenv("GPUBAKE_GL_BACKEND", "vulkan")
    with pytest.raises(OptionError, match="vulkan"):
        GLSession()


# ---------------------------------------------------------------- GLSession
def _faces(n=300, size=64, seed=1):
    rng = np.random.default_rng(seed)
    xy = random_triangles(rng, n, size, size, kinds=("normal", "sliver"))
    e = (rng.uniform(1, 100, (n, 3, 3))).astype(np.float32)
    return FaceData(xy, e, e[:, ::-1].copy(), np.zeros((n, 3, 2)), np.zeros(n, np.int32))


MATS = [Material("m", kd=0.5, ktd=0.25)]


def _bake(session, faces, size=64):
    from gpubake.gl.bake import GLBaker

    with GLBaker(session, MATS, []) as baker:
        page = baker.bake_page(0, (size, size), faces)
    return page.luminance.copy(), page.owner.copy()


def _session(backend):
    from gpubake.errors import GLUnavailableError
    from gpubake.gl.session import GLSession

    try:
        return GLSession(backend)
    except GLUnavailableError as exc:
        if backend == "osmesa" and not gl_required():
            pytest.skip(f"OSMesa unavailable: {exc}")
        raise


@gl
def test_program_cache(gl_session):
    """One compile per (shader names, defines) in a session; sessions don't share."""
    s = _session(gl_session.backend)
    try:
        assert s.program_count == 0
        names = ("bake.vert", "bake.frag", "bake.geom")
        a = s.program(*names, {"TEXTURED": True})
        assert s.program(*names, {"TEXTURED": True}) is a
        b = s.program(*names, {"TEXTURED": True, "TRANSMISSIVE": True})
        assert b is not a
        assert s.program(*names, {"TRANSMISSIVE": True, "TEXTURED": True}) is b  # order
        c = s.program(*names, None)
        assert c is not a and c is not b and s.program(*names, {}) is c
        d = s.program("fullscreen.vert", "colour.frag", None, {"TONEMAP_REINHARD": True})
        assert d not in (a, b, c)
        assert s.program_count == 4
        assert gl_session.program(*names, {"TEXTURED": True}) is not a
        progs = [a, b, c, d]
    finally:
        s.release()
    assert s.program_count == 0
    assert all(type(p.mglo).__name__ == "InvalidObject" for p in progs)


@gl
def test_release_then_use_raises(gl_session):
    from gpubake.gl.bake import GLBaker
    from gpubake.gl.colour import GLColour
    from gpubake.gl.session import GLSessionReleasedError

    faces = _faces(50)
    with _session(gl_session.backend) as s:
        assert s.backend in ("egl", "osmesa") and s.renderer
        old_ctx = s.ctx
        baker = GLBaker(s, MATS, [])
        baker.bake_page(0, (32, 32), faces)
        colour = GLColour(s, {"TONEMAP_REINHARD": True}, {})
    assert s.released
    s.release()  # idempotent
    for use in (lambda: s.ctx, s.make_current, lambda: s.program("bake.vert", "bake.frag"),
                lambda: baker.bake_page(0, (32, 32), faces),
                lambda: colour.apply(np.ones((4, 4, 3), np.float32)),
                lambda: GLBaker(old_ctx, MATS, [])):
        with pytest.raises(GLSessionReleasedError, match="released"):
            use()
    baker.release()  # after the session: nothing left to free, no error
    colour.release()
    # the test session is untouched
    assert _bake(gl_session, faces, 32)[1].max() >= 0


@gl
@pytest.mark.parametrize("backend", ["egl", "osmesa"])
def test_create_bake_release_cycles(gl_session, backend):
    """Five create / bake / release cycles in this process give the same page, and the
    test session still bakes the same page afterwards."""
    faces = _faces()
    want = _bake(gl_session, faces)
    for _ in range(5):
        s = _session(backend)
        assert s.backend == backend
        got = _bake(s, faces)
        np.testing.assert_array_equal(got[1], want[1])
        np.testing.assert_array_equal(got[0], want[0])
        assert s.ctx.error == "GL_NO_ERROR"
        s.release()
    np.testing.assert_array_equal(_bake(gl_session, faces)[0], want[0])


@gl
@gl
@pytest.mark.parametrize("backend", ["egl", "osmesa"])
def test_finish_without_the_gil_and_its_fallback(gl_session, backend, monkeypatch):
    """GLSession.finish calls the backend's own glFinish through ctypes (the GIL released
    while the draw completes); a backend whose entry point cannot be found falls back to
    moderngl's finish instead of failing the bake."""
    import ctypes

    from gpubake.errors import GLUnavailableError
    from gpubake.gl import context

    faces = _faces()
    want = _bake(gl_session, faces)
    s = _session(backend)
    try:
        got = _bake(s, faces)  # bake_page calls finish() before its read-back
        assert isinstance(s._finish, ctypes._CFuncPtr)
        np.testing.assert_array_equal(got[0], want[0])
        s._finish = None

        def missing(*_a):
            raise GLUnavailableError(f"{backend}: no glFinish entry point")

        monkeypatch.setattr(context, "_gl_function", missing)
        got = _bake(s, faces)
        assert s._finish == s.ctx.finish
        np.testing.assert_array_equal(got[0], want[0])
        assert s.ctx.error == "GL_NO_ERROR"
    finally:
        s.release()


@pytest.mark.parametrize("first,second", [("egl", "egl"), ("osmesa", "osmesa"),
                                          ("egl", "osmesa"), ("osmesa", "egl")])
def test_two_sessions_at_once(gl_session, first, second):
    """Interleaved use of two live sessions (bakers kept across the switches); releasing
    one leaves the other working. GL objects of the same names exist in both (each
    session's first texture is texture 1...), so drawing into the wrong context would
    show."""
    from gpubake.gl.bake import GLBaker

    fa, fb = _faces(300, 64, seed=2), _faces(200, 48, seed=3)
    want_a, want_b = _bake(gl_session, fa), _bake(gl_session, fb, 48)
    a, b = _session(first), _session(second)
    try:
        ba, bb = GLBaker(a, MATS, []), GLBaker(b, MATS, [])
        for _ in range(2):
            for baker, faces, size, want in ((ba, fa, 64, want_a), (bb, fb, 48, want_b)):
                page = baker.bake_page(0, (size, size), faces)
                np.testing.assert_array_equal(page.owner, want[1])
                np.testing.assert_array_equal(page.luminance, want[0])
        b.release()
        page = ba.bake_page(0, (64, 64), fa)
        np.testing.assert_array_equal(page.luminance, want_a[0])
        assert a.make_current().error == "GL_NO_ERROR"
    finally:
        a.release()
        b.release()


@gl
def test_one_thread_at_a_time(gl_session):
    faces = _faces(100, 32)
    want = _bake(gl_session, faces, 32)
    s = _session(gl_session.backend)
    out = {}

    def work():
        try:
            out["page"] = _bake(s, faces, 32)
        except RuntimeError as exc:
            out["error"] = str(exc)
        finally:
            s.detach()

    try:
        t = threading.Thread(target=work)
        t.start()
        t.join()
        assert "detach()" in out.pop("error")  # current on this (the main) thread
        s.detach()
        t = threading.Thread(target=work)
        t.start()
        t.join()
        np.testing.assert_array_equal(out["page"][0], want[0])
        np.testing.assert_array_equal(_bake(s, faces, 32)[0], want[0])  # back here
    finally:
        s.release()


@gl
def test_baker_and_colour_release_their_objects(gl_session):
    from gpubake.gl.bake import GLBaker
    from gpubake.gl.colour import GLColour
    from gpubake.gl.session import GLSessionReleasedError

    ctx = gl_session.make_current()
    faces = _faces(100, 32)
    tex_faces = FaceData(faces.xy, faces.e_front, faces.e_back,
                         np.random.default_rng(0).uniform(0, 1, (100, 3, 2)), faces.material)
    from gpubake.stages import Texture

    mats = [Material("t", kd=0.5, texture=0)]
    baker = GLBaker(gl_session, mats, [Texture("t", np.full((4, 4, 3), 0.5, np.float32))])
    baker.bake_page(0, (32, 32), tex_faces)
    lum32 = baker._lum
    baker.bake_page(1, (16, 16), tex_faces)  # new targets; the 32 x 32 ones are kept
    first16 = [baker._fbo, baker._lum, baker._owner, baker._depth]
    baker.bake_page(2, (32, 32), tex_faces)  # pages alternating sizes reuse their targets
    assert baker._lum is lum32 and baker.draw_calls == 3
    hinted = baker.bake_page(3, (8, 8), tex_faces)  # a third size: the least recently used goes
    baker.bake_page(3, (8, 8), tex_faces, owner_hint=hinted.owner)  # a redraw's hint texture
    assert len(baker._hints) == 1
    for obj in first16:
        assert type(obj.mglo).__name__ == "InvalidObject", obj
    assert type(lum32.mglo).__name__ != "InvalidObject"
    held = [*baker._tex.values(), *baker._hints.values(), baker._mats, baker._fbo,
            baker._lum, baker._owner, baker._depth, lum32]
    assert len(held) == 8 and all(o is not None for o in held)
    from gpubake import colour as C

    L = np.random.default_rng(1).uniform(0, 100, (8, 8, 3)).astype(np.float32)
    acc = C.StatsAccumulator()
    acc.add(L, np.ones((8, 8), bool))
    acc.add_histogram(L, np.ones((8, 8), bool))
    setup = C.shader_setup("ward-histogram", acc.result())
    assert setup.lut is not None
    colour = GLColour(gl_session, {setup.define: True}, setup.uniforms, setup.lut)
    colour.apply(L)
    src8 = colour.src
    colour.apply(L[:4])
    colour.apply(L)  # the 8 x 8 targets again, not new ones
    assert colour.src is src8
    held_c = [colour.src, colour.dst, colour.fbo, colour.vao, colour.lut]
    colour.apply(L[:4])
    held_c += [colour.src, colour.dst, colour.fbo]
    prog = colour.prog
    baker.release()
    colour.release()
    baker.release()  # idempotent
    for obj in held + held_c:
        assert type(obj.mglo).__name__ == "InvalidObject", obj
    assert type(prog.mglo).__name__ != "InvalidObject"  # the program is the session's
    assert ctx.error == "GL_NO_ERROR"
    with pytest.raises(GLSessionReleasedError):
        baker.bake_page(0, (32, 32), tex_faces)
    # released objects collected later are skipped; a baker dropped unreleased is freed
    # the next time its session is made current (ctx.gc_mode "context_gc")
    del baker, colour, held, held_c
    gc.collect()
    gl_session.make_current()
    assert len(ctx.objects) == 0
    dropped = GLBaker(gl_session, MATS, [])
    dropped.bake_page(0, (16, 16), faces)
    del dropped  # its material table is queued; its framebuffer is still bound (ctx.fbo)
    other = GLBaker(gl_session, MATS, [])
    other.bake_page(0, (8, 8), faces)  # binds another framebuffer: the dropped one goes
    gc.collect()
    live = [o for o in ctx.objects if type(o).__name__ != "InvalidObject"]
    assert len(live) >= 4  # the dropped framebuffer and its 3 textures
    gl_session.make_current()
    assert len(ctx.objects) == 0
    other.release()
    assert ctx.error == "GL_NO_ERROR"


def test_missing_context_skips_or_fails_in_ci(tmp_path):
    """conftest: without a context the GL tests are skipped with the reason, but fail
    where GL is required (CI=true or GPUBAKE_REQUIRE_GL=1)."""
    import os
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    test = "tests/test_bake_gl.py::test_analytic_triangle"
    env = {k: v for k, v in os.environ.items() if k not in ("CI", "GPUBAKE_REQUIRE_GL")}
    runs = {}
    for name, extra in (("local", {}), ("ci", {"CI": "true"}),
                        ("required", {"GPUBAKE_REQUIRE_GL": "1"})):
        runs[name] = subprocess.run(
            [sys.executable, "-m", "pytest", "-q", "-rs", "-p", "tests.helpers.nogl",
             "-p", "no:cacheprovider", test], cwd=root, env={**env, **extra},
            capture_output=True, text=True, timeout=300)
    local = runs["local"]
    assert local.returncode == 0, local.stdout + local.stderr
    assert "1 skipped" in local.stdout and "simulated: no OpenGL here" in local.stdout
    for name in ("ci", "required"):
        r = runs[name]
        assert r.returncode != 0 and "1 error" in r.stdout, (name, r.stdout + r.stderr)
        assert "simulated: no OpenGL here" in r.stdout


@gl
def test_reserve_allocates_what_the_first_page_would(gl_session):
    """GLBaker.reserve: the render targets of the page sizes given (two at most) and
    every texture exist before the first page; baking then reuses them and gives the
    same page as a baker that did not reserve."""
    from gpubake.gl.bake import GLBaker
    from gpubake.stages import FaceData, Texture

    faces = _faces(100, 32)
    tex_faces = FaceData(faces.xy, faces.e_front, faces.e_back,
                         np.random.default_rng(0).uniform(0, 1, (100, 3, 2)), faces.material)
    mats = [Material("t", kd=0.5, texture=0)]
    texs = [Texture("t", np.random.default_rng(1).uniform(0, 1, (4, 4, 3)).astype(np.float32))]
    with GLBaker(gl_session, mats, texs) as plain:
        want = plain.bake_page(0, (32, 32), tex_faces)
        want_lum, want_owner = want.luminance.copy(), want.owner.copy()
    with GLBaker(gl_session, mats, texs) as baker:
        baker.reserve([(32, 32), (32, 32), (16, 32), (8, 8)])
        assert list(baker._targets) == [(32, 32), (16, 32)] and set(baker._tex) == {0}
        lum32, tex0 = baker._targets[(32, 32)][1], baker._tex[0]
        got = baker.bake_page(0, (32, 32), tex_faces)
        assert baker._lum is lum32 and baker._tex[0] is tex0
        np.testing.assert_array_equal(got.luminance, want_lum)
        np.testing.assert_array_equal(got.owner, want_owner)
    assert gl_session.ctx.error == "GL_NO_ERROR"
