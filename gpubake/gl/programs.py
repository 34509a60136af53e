"""GLSL sources of the shader files shipped in the package.

Programs are compiled and cached per context by
:meth:`gpubake.gl.session.GLSession.program`, which calls :func:`_with_defines`
through this module (bench/bench_error.py patches it).
"""

from __future__ import annotations

import re
from importlib import resources

_INCLUDE = re.compile(r'^\s*#include\s+"([^"]+)"\s*$', re.M)


def shader_source(name: str) -> str:
    """Text of shaders/NAME with ``#include "file"`` lines expanded."""
    return expand_includes(resources.files("gpubake.shaders").joinpath(name).read_text())


def expand_includes(text: str) -> str:
    """``text`` with each ``#include "file"`` line replaced by shaders/file (expanded)."""
    return _INCLUDE.sub(lambda m: shader_source(m.group(1)), text)


def _with_defines(src: str, defines: dict[str, object]) -> str:
    """``#version 450 core``, one ``#define`` per entry (sorted; ``True`` defines the
    bare name), ``#line 1``, then ``src``."""
    head = "#version 450 core\n" + "".join(
        f"#define {k} {'' if v is True else v}\n" for k, v in sorted(defines.items()))
    return head + "#line 1\n" + src
