"""Float pages between the bake's passes: in memory up to a byte budget, on disk beyond.

A page is one (H, W, 4) float32 array: the luminance L (RGB) and the owning face's
int32 bits in alpha. ``--page-memory`` sets the budget shared by the page stores of
one bake.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from .stages import BakedPage


class Budget:
    """Bytes of float pages the page stores of one bake may still keep in memory."""

    def __init__(self, total: int) -> None:
        self.left = total


class PageStore:
    """Float pages between passes: kept in memory while a shared byte budget lasts
    (``--page-memory``), spilled to ``folder`` beyond it, so memory does not grow
    with the page count and fast disks are not needed for scenes that fit.

    A page is one (H, W, 4) float32 array: L and the owner's int32 bits. ``put`` is
    called from the bake's worker thread, ``get`` after the pages are baked.
    """

    def __init__(self, folder: Path, budget: Budget) -> None:
        self.folder = folder
        self.budget = budget
        self._mem: dict[int, np.ndarray] = {}
        self.spilled = 0

    def put(self, p: int, page: BakedPage) -> None:
        lum = page.luminance
        base = lum.base
        if (isinstance(base, np.ndarray) and base.dtype == np.float32
                and base.shape == lum.shape[:2] + (4,) and base.flags.c_contiguous
                and base.flags.writeable and lum.ctypes.data == base.ctypes.data
                and lum.strides == base.strides):
            arr = base  # lum is the RGB of the bake's RGBA read-back buffer: its alpha is free
        else:
            arr = np.empty(lum.shape[:2] + (4,), np.float32)
            arr[:, :, :3] = lum
        arr[:, :, 3] = page.owner.view(np.float32)
        if arr.nbytes <= self.budget.left:
            self.budget.left -= arr.nbytes
            self._mem[p] = arr
            return
        self.folder.mkdir(exist_ok=True)
        np.save(self.folder / f"{p}.npy", arr)
        self.spilled += 1

    def get(self, p: int) -> tuple[np.ndarray, np.ndarray]:
        """(L (H, W, 3) float32, owner (H, W) int32): views of the stored array."""
        arr = self._mem.get(p)
        if arr is None:
            arr = np.load(self.folder / f"{p}.npy")
        return arr[:, :, :3], arr[:, :, 3].view(np.int32)

    def drop(self, p: int) -> None:
        """Forget page ``p`` (its memory goes back to the budget)."""
        arr = self._mem.pop(p, None)
        if arr is not None:
            self.budget.left += arr.nbytes
        (self.folder / f"{p}.npy").unlink(missing_ok=True)

    def close(self) -> None:
        for p in list(self._mem):
            self.drop(p)
        shutil.rmtree(self.folder, ignore_errors=True)


__all__ = ["Budget", "PageStore"]
