"""Exceptions with distinct process exit codes (see README, "Exit codes")."""

from __future__ import annotations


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
