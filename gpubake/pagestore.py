"""Float pages between the bake's passes: in memory up to a byte budget; beyond it
either written to disk and read back, or drawn again when a later pass asks for them.

A page is one (H, W, 4) float32 array: the luminance L (RGB) and the owning face's
int32 bits in alpha. ``--page-memory`` sets the budget shared by the page stores of
one bake; ``--page-spill`` what happens beyond it: ``disk``, or ``redraw`` (nothing
kept: the bake is deterministic, a second draw gives the same bits; memory follows
the pages in flight and nothing goes to disk; the default with the GL backend). A GPU
draws a page in milliseconds, llvmpipe a 2048^2 page of the 1M-triangle scenes in
~0.2 s (BENCHMARKS.md, section 10). Minimisation's candidate charts are kept apart and
first (:class:`gpubake.minimise.ChartStore`).
"""

from __future__ import annotations

import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .stages import BakedPage


class Budget:
    """Bytes of float pages the page stores of one bake may still keep in memory."""

    def __init__(self, total: int) -> None:
        self.left = total


class PageStore:
    """Float pages between passes: kept in memory while a shared byte budget lasts
    (``--page-memory``); beyond it spilled to ``folder`` or, without a folder, drawn
    again by ``redraw(p)`` when asked for.

    A page is one (H, W, 4) float32 array: L and the owner's int32 bits. ``put`` is
    called from the bake's worker thread, ``get`` after the pages are baked (on the
    thread that owns the GL context: ``redraw`` draws).
    """

    def __init__(self, budget: Budget, folder: Path | None = None,
                 redraw: Callable[[int], BakedPage] | None = None) -> None:
        if (folder is None) == (redraw is None):
            raise ValueError("a page store spills to a folder or redraws, one of the two")
        self.budget = budget
        self.folder = folder
        self.redraw = redraw
        self._mem: dict[int, np.ndarray] = {}
        self.spilled = 0  # pages written to disk
        self.not_kept = 0  # pages that did not fit the budget (redraw)
        self.redrawn = 0  # draws made again for ``get``

    def put(self, p: int, page: BakedPage) -> None:
        arr = page_rgba(page)
        if arr.nbytes <= self.budget.left:
            self.budget.left -= arr.nbytes
            self._mem[p] = arr
        elif self.folder is None:
            self.not_kept += 1
        else:
            self.folder.mkdir(exist_ok=True)
            np.save(self.folder / f"{p}.npy", arr)
            self.spilled += 1

    def get(self, p: int) -> tuple[np.ndarray, np.ndarray]:
        """(L (H, W, 3) float32, owner (H, W) int32): views of the kept array, of the
        spilled one, or of a new draw of the page."""
        arr = self.get_rgba(p)
        return arr[:, :, :3], arr[:, :, 3].view(np.int32)

    def get_rgba(self, p: int) -> np.ndarray:
        """The page's (H, W, 4) float32 array itself (L, owner bits in alpha): the kept
        one (the caller may write to it only once it is done with the store's copy, as
        the write pass is after ``drop``), the spilled one read back, or a new draw."""
        arr = self._mem.get(p)
        if arr is None:
            if self.folder is not None:
                arr = np.load(self.folder / f"{p}.npy")
            else:
                arr = page_rgba(self.redraw(p))
                self.redrawn += 1
        return arr

    def drop(self, p: int) -> None:
        """Forget page ``p`` (its memory goes back to the budget)."""
        arr = self._mem.pop(p, None)
        if arr is not None:
            self.budget.left += arr.nbytes
        if self.folder is not None:
            (self.folder / f"{p}.npy").unlink(missing_ok=True)

    def close(self) -> None:
        for p in list(self._mem):
            self.drop(p)
        if self.folder is not None:
            shutil.rmtree(self.folder, ignore_errors=True)


def page_rgba(page: BakedPage) -> np.ndarray:
    """The page as one (H, W, 4) float32 array, L and the owner's bits; the GL baker's
    RGBA read-back buffer itself when L is its RGB view (its alpha is free)."""
    lum = page.luminance
    base = lum.base
    if (isinstance(base, np.ndarray) and base.dtype == np.float32
            and base.shape == lum.shape[:2] + (4,) and base.flags.c_contiguous
            and base.flags.writeable and lum.ctypes.data == base.ctypes.data
            and lum.strides == base.strides):
        arr = base
    else:
        arr = np.empty(lum.shape[:2] + (4,), np.float32)
        arr[:, :, :3] = lum
    arr[:, :, 3] = page.owner.view(np.float32)
    return arr


__all__ = ["Budget", "PageStore", "page_rgba"]
