"""GLSL programs compiled from the shader files shipped in the package,
cached by (context, shader names, defines)."""

from __future__ import annotations

import re
from importlib import resources

import moderngl

_CACHE: dict[tuple, moderngl.Program] = {}
_INCLUDE = re.compile(r'^\s*#include\s+"([^"]+)"\s*$', re.M)


def shader_source(name: str) -> str:
    """Text of shaders/NAME with ``#include "file"`` lines expanded."""
    text = resources.files("gpubake.shaders").joinpath(name).read_text()
    return _INCLUDE.sub(lambda m: shader_source(m.group(1)), text)


def _with_defines(src: str, defines: dict[str, object]) -> str:
    head = "#version 450 core\n" + "".join(
        f"#define {k} {'' if v is True else v}\n" for k, v in sorted(defines.items()))
    return head + "#line 1\n" + src


def program(ctx: moderngl.Context, vertex: str, fragment: str, geometry: str | None = None,
            defines: dict[str, object] | None = None) -> moderngl.Program:
    """Compile (once) and return the program for these files and defines."""
    defines = dict(defines or {})
    key = (id(ctx), vertex, geometry, fragment, tuple(sorted(defines.items())))
    prog = _CACHE.get(key)
    if prog is None:
        prog = ctx.program(
            vertex_shader=_with_defines(shader_source(vertex), defines),
            geometry_shader=_with_defines(shader_source(geometry), defines) if geometry else None,
            fragment_shader=_with_defines(shader_source(fragment), defines),
        )
        _CACHE[key] = prog
    return prog


def cache_size() -> int:
    return len(_CACHE)
