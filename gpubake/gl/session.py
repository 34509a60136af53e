"""GLSession: one OpenGL context, its compiled programs, and their release.

A short-lived bake creates its own session and releases it::

    with GLSession(opts.gl_backend, opts.device) as gl:
        baker = GLBaker(gl, scene.materials, scene.textures)
        ...

Long-lived processes (service workers, Dask workers) keep one per backend and
device: :func:`shared_session`, released by :func:`release_shared`.

The rules (current context, threads, garbage collection, release) are in
:mod:`gpubake.gl.context`, where these are defined, beside the context creation.
"""

from __future__ import annotations

from .context import (
    GLSession,
    GLSessionReleasedError,
    as_session,
    release_shared,
    shared_session,
)

__all__ = ["GLSession", "GLSessionReleasedError", "as_session", "release_shared",
           "shared_session"]
