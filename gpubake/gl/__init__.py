"""The OpenGL subpackage: the only part of gpubake that imports moderngl.

* :mod:`.session`: :class:`~.session.GLSession` (a context, its program cache, its
  release) and the process-wide :func:`~.session.shared_session` of long-lived workers;
* :mod:`.context`: the one place that creates contexts (EGL, then OSMesa);
* :mod:`.bake`: :class:`~.bake.GLBaker`; :mod:`.colour`: :class:`~.colour.GLColour`;
* :mod:`.programs`: the shader sources.
"""
