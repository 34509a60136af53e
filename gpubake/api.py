"""The Python API: bake a scene given as a file or as arrays, without writing a glTF.

A front end like the command line, batch, the service and Dask: options by the same
flat names (``atlas_size=1024``, ``tonemap="drago"``), checked by the one options layer
(:func:`gpubake.options.build_options`), then the same pipeline
(:func:`gpubake.pipeline.bake`) with the same output-folder rules (README, "The output
folder") and the same report. The names are re-exported by ``gpubake`` itself
(``gpubake.bake``, ``gpubake.Scene``...).
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator
from typing import Any

from .options import build_options
from .pipeline import bake as _bake
from .stages import ProgressFn
from .stages import Scene as _Scene


def bake(scene: str | os.PathLike | _Scene, outdir: str | os.PathLike, *,
         overwrite: bool = False, progress: ProgressFn | None = None,
         **options: Any) -> dict:
    """Bake ``scene`` into the folder ``outdir``; returns the report (report.json's
    content).

    scene: a .glb/.gltf path, or a :class:`gpubake.Scene` (``Scene.from_arrays``,
    ``Scene.from_meshes``, ``Scene.from_file``). options: the bake options by name, as
    a batch manifest names them (``format=("vrml", "gltf")``, ``atlas_size=1024``,
    ``texel_size=0.05``, ``tonemap="reinhard"``, ``quiet=True``...; README's option
    table, flags without the dashes). overwrite: replace a folder that holds files
    gpubake did not write (never one holding an input). progress: ``(stage, done,
    total)`` callback (default: progress lines on stderr unless ``quiet``).

    Raises :class:`~gpubake.errors.OptionError` (a bad option, naming it, or an output
    folder that is refused) before any work, and the other
    :class:`~gpubake.errors.GpubakeError` subclasses as the command line would exit
    with them (README, "Exit codes").
    """
    opts = build_options(options, style="name")
    if not isinstance(scene, (str, os.PathLike, _Scene)):
        raise TypeError(f"scene must be a path or a gpubake.Scene, not {type(scene).__name__}")
    with _main_hidden():
        return _bake(scene, outdir, opts, overwrite=overwrite, progress=progress)


@contextlib.contextmanager
def _main_hidden() -> Iterator[None]:
    """The layout's xatlas helpers are spawned processes, and a spawned process first
    re-runs the parent's ``__main__`` (by its file, or its module under ``python -m``):
    a script calling :func:`bake` at its top level, without an
    ``if __name__ == "__main__":`` guard, would bake again in every helper (which
    fails, and the layout falls back to box projection). The helpers need nothing of
    the caller's script: it is hidden from them while the bake runs."""
    main = sys.modules.get("__main__")
    saved = {a: getattr(main, a) for a in ("__file__", "__spec__")
             if main is not None and getattr(main, a, None) is not None}
    for a in saved:
        if a == "__file__":
            del main.__file__
        else:
            main.__spec__ = None
    try:
        yield
    finally:
        for a, v in saved.items():
            setattr(main, a, v)


__all__ = ["bake"]
