"""Shared fixtures. The tests' OpenGL context is created here, in one place.

* ``gl_session`` (session scope): a :class:`gpubake.gl.session.GLSession` (EGL, or
  OSMesa with GPUBAKE_GL_BACKEND=osmesa). Without a context, the tests that need it
  are skipped with the reason, except in CI (``CI=true``) or with
  ``GPUBAKE_REQUIRE_GL=1``, where that is a failure.
* ``gl_ctx`` (session scope): its moderngl context (for tests that only need GL to
  exist); ``ctx`` (per test): the context, made current.
* Every test marked ``gl`` or using these fixtures gets the session (so it is skipped
  without GL) and a check that ``ctx.error`` is ``GL_NO_ERROR`` before and after it.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
ROOM = ROOT / "gpubake" / "data" / "room.glb"
SHARED_ROOM = ROOT.parent / "shared" / "scenes" / "room.glb"

if str(ROOT) not in sys.path:  # tests.helpers, also under a bare ``pytest``
    sys.path.insert(0, str(ROOT))

from tests.helpers.gl import gl_required  # noqa: E402

_GL_FIXTURES = {"gl_session", "gl_ctx", "ctx"}


@pytest.fixture(scope="session")
def gl_session():
    """The test session's GLSession, released at the end."""
    from gpubake.errors import GLUnavailableError
    from gpubake.gl.session import GLSession

    try:
        session = GLSession()
    except GLUnavailableError as exc:
        if gl_required():
            pytest.fail(f"no OpenGL context (required: CI=true or GPUBAKE_REQUIRE_GL=1): "
                        f"{exc}", pytrace=False)
        pytest.skip(f"no OpenGL context: {exc}")
    yield session
    session.release()


@pytest.fixture(scope="session")
def gl_ctx(gl_session):
    """The session's moderngl context (call ``gl_session.make_current()`` before using
    it directly after other sessions were used)."""
    return gl_session.ctx


@pytest.fixture()
def ctx(gl_session):
    """Per test: the session's context, current."""
    return gl_session.make_current()


@pytest.fixture(autouse=True)
def _gl_error_check(request):
    """For GL tests: ctx.error is GL_NO_ERROR before and after the test."""
    uses_gl = (request.node.get_closest_marker("gl") is not None
               or _GL_FIXTURES.intersection(request.fixturenames))
    if not uses_gl:
        yield
        return
    session = request.getfixturevalue("gl_session")
    err = session.make_current().error
    assert err == "GL_NO_ERROR", f"GL error before the test: {err}"
    yield
    if not session.released:
        err = session.make_current().error
        assert err == "GL_NO_ERROR", f"GL error after the test: {err}"


def pytest_sessionfinish(session, exitstatus):
    mod = sys.modules.get("gpubake.gl.context")  # the shared sessions live there
    if mod is not None:
        mod.release_shared()


@pytest.fixture(scope="session")
def room_path() -> Path:
    return ROOM
