"""Shared fixtures. The OpenGL context is created here, in one place."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
ROOM = ROOT / "gpubake" / "data" / "room.glb"
SHARED_ROOM = ROOT.parent / "shared" / "scenes" / "room.glb"


@pytest.fixture(scope="session")
def gl_ctx():
    """The session's OpenGL 4.5 context (EGL, or OSMesa with GPUBAKE_GL_BACKEND=osmesa)."""
    from gpubake.errors import GLUnavailableError
    from gpubake.gl.context import get_context

    try:
        return get_context()
    except GLUnavailableError as exc:  # pragma: no cover - CI installs Mesa
        pytest.skip(f"no OpenGL context: {exc}")


@pytest.fixture()
def ctx(gl_ctx):
    """Per-test: the context, with ctx.error checked before and after the test."""
    assert gl_ctx.error == "GL_NO_ERROR"
    yield gl_ctx
    assert gl_ctx.error == "GL_NO_ERROR"


@pytest.fixture(scope="session")
def room_path() -> Path:
    return ROOM
