"""Exceptions with distinct process exit codes (see README, "Exit codes")."""

from __future__ import annotations

import math
from typing import Any

import numpy as np


class GpubakeError(Exception):
    """Base class; ``exit_code`` is what the CLI exits with."""

    exit_code = 1


class SceneFileError(GpubakeError):
    """The scene file is missing, truncated, corrupt or not glTF 2.0."""

    exit_code = 3


class SceneReferenceError(GpubakeError):
    """A buffer/image/texture/material/accessor reference is missing, out of range or
    escapes the scene's folder."""

    exit_code = 4


class SceneDataError(GpubakeError):
    """Attribute data is invalid: NaN/Inf, negative illuminance, count mismatch,
    index out of range, missing required attribute."""

    exit_code = 5


class OptionError(GpubakeError):
    """A command-line option or a user table (false colour) is invalid."""

    exit_code = 2


class GLUnavailableError(GpubakeError):
    """No OpenGL 4.5 context (EGL or OSMesa) could be created."""

    exit_code = 6


class LayoutError(GpubakeError):
    """The lightmap layout could not be made (e.g. a chart larger than a page)."""

    exit_code = 7


class PageLimitError(LayoutError):
    """The layout needs more pages than its ``max_pages``: ``pages`` (text: "at least
    1,989" before the layout, the count after packing) and ``limit``, for a front end
    with a limit of its own to word it (the service's)."""

    def __init__(self, message: str, pages: str = "", limit: int = 0) -> None:
        super().__init__(message)
        self.pages = pages
        self.limit = limit


class OutputWriteError(GpubakeError):
    """Writing the output failed: no space left on the device, permission denied, a
    read-only file system. The previous output is left as it was."""

    exit_code = 8


#: Every exit code of the command line (README, "Exit codes").
EXIT_CODES = {
    0: "ok",
    1: "internal error (a bug: please report it), or some scenes of a batch failed",
    2: "bad option, option combination, false-colour table or output folder",
    3: "unreadable, truncated, corrupt or non-glTF scene file",
    4: "broken reference (index that does not exist, missing file, URI escaping the "
       "scene's folder)",
    5: "invalid data (NaN/Inf, negative illuminance, count mismatch, index out of range, "
       "missing attribute)",
    6: "no OpenGL context",
    7: "layout failure",
    8: "the output could not be written (no space left on the device, permission denied)",
    130: "interrupted (Ctrl-C); the previous output is left as it was",
}


def plain(value: Any) -> str:
    """A number as a message shows it: ``nan``, ``-5``, ``1e+20``, ``0.1`` (never
    NumPy's ``np.float64(...)`` repr); float32 values print with float32's digits."""
    if isinstance(value, (bool, np.bool_)):
        return str(bool(value))
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    try:
        f = float(value)
    except (TypeError, ValueError):
        return repr(value)
    if not math.isfinite(f):
        return str(f)
    single = float(np.float32(f)) == f
    for digits in range(6, 18):
        s = f"{f:.{digits}g}"
        if float(s) == f or (single and np.float32(float(s)) == np.float32(f)):
            return s
    return repr(f)
