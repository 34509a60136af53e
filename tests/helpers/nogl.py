"""pytest plugin (``-p tests.helpers.nogl``) simulating a machine without OpenGL: both
context backends fail. Used by tests/test_contexts.py to check conftest's policy."""

from __future__ import annotations


def _fail(*args, **kwargs):
    raise RuntimeError("simulated: no OpenGL here")


def pytest_configure(config):
    from gpubake.gl import context

    context._egl = _fail
    context._osmesa = _fail
