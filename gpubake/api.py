"""The Python API: bake a scene given as a file or as arrays, without writing a glTF.

A front end like the command line, batch, the service and Dask: options by the same
flat names (``atlas_size=1024``, ``tonemap="drago"``), checked by the one options layer
(:func:`gpubake.options.build_options`), then the same pipeline
(:func:`gpubake.pipeline.bake`) with the same output-folder rules (README, "The output
folder") and the same report. The names are re-exported by ``gpubake`` itself
(``gpubake.bake``, ``gpubake.Scene``...).
"""

from __future__ import annotations

import os
from typing import Any

from .options import Spec, build_options, convert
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
    # a switch like the options' (overwrite="no" is False, not a truthy string), checked
    # before any work: it decides whether a folder of the user's files may be replaced
    overwrite = False if overwrite is None else convert(_OVERWRITE, overwrite, "overwrite")
    if not isinstance(scene, (str, os.PathLike, _Scene)):
        raise TypeError(f"scene must be a path or a gpubake.Scene, not {type(scene).__name__}")
    if not isinstance(outdir, (str, os.PathLike)):
        raise TypeError(f"outdir must be a path, not {type(outdir).__name__}")
    return _bake(scene, outdir, opts, overwrite=overwrite, progress=progress,
                 flags=("outdir", "overwrite=True"))


_OVERWRITE = Spec("overwrite", "bool", False, "replace a folder of files gpubake did not write")


__all__ = ["bake"]
