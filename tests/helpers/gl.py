"""OpenGL test policy shared by tests/conftest.py and the GL tests."""

from __future__ import annotations

import os


def gl_required() -> bool:
    """Whether a missing OpenGL context fails the tests instead of skipping them:
    in CI (``CI=true``) or with ``GPUBAKE_REQUIRE_GL=1``."""
    return (os.environ.get("CI", "").lower() == "true"
            or os.environ.get("GPUBAKE_REQUIRE_GL", "") == "1")
