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

With ``redraw``, a page not kept whole keeps its owner map (outside the budget),
compressed (:func:`pack_owner`: run lengths and value steps through zlib, 30 - 40 kB for
a 2048^2 page of the hall building's floor, 170 kB for one of 151k faces), when the baker
can use it: the second draw then skips resolving ownership (a GL baker discards every
fragment but the owner's, with no coverage test, depth test or distance): the same bits
at 0.65 - 0.85x the cost on llvmpipe (BENCHMARKS.md, section 10).
"""

from __future__ import annotations

import shutil
import zlib
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .stages import BakedPage

#: a packed owner map is kept only when it is at most this fraction of its float page
#: (1 MB for a 2048^2 page; the hall building's pages pack into 0.04 - 0.17 MB)
HINT_FRACTION = 64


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
                 redraw: Callable[..., BakedPage] | None = None) -> None:
        """redraw: ``redraw(p)``, or ``redraw(p, owner_hint)`` for a page put with its
        owner map (``put(..., owner=...)``): (H, W) int32, the baker's owner map of its
        first draw."""
        if (folder is None) == (redraw is None):
            raise ValueError("a page store spills to a folder or redraws, one of the two")
        self.budget = budget
        self.folder = folder
        self.redraw = redraw
        self._mem: dict[int, np.ndarray] = {}
        self._hints: dict[int, tuple[bytes, tuple[int, int]]] = {}
        self.spilled = 0  # pages written to disk
        self.not_kept = 0  # pages that did not fit the budget (redraw)
        self.redrawn = 0  # draws made again for ``get``
        self.hinted = 0  # of those, draws given the page's owner map
        self.hint_bytes = 0  # packed owner maps held
        self.hint_peak = 0  # the most held at once

    def put(self, p: int, page: BakedPage, owner: np.ndarray | None = None) -> None:
        """Keep page ``p``. owner: with ``redraw``, the baker's own owner map of this
        draw (before any remapping), kept compressed for the redraw when the page is not
        kept whole, outside the budget: a few tens of kB, at most 1/:data:`HINT_FRACTION`
        of the page (a map that packs worse is not kept)."""
        arr = page_rgba(page)
        if arr.nbytes <= self.budget.left:
            self.budget.left -= arr.nbytes
            self._mem[p] = arr
        elif self.folder is None:
            self.not_kept += 1
            if owner is not None:
                blob = pack_owner(owner)
                if len(blob) <= arr.nbytes // HINT_FRACTION:
                    self._hints[p] = (blob, owner.shape)
                    self.hint_bytes += len(blob)
                    self.hint_peak = max(self.hint_peak, self.hint_bytes)
        else:
            self.folder.mkdir(exist_ok=True)
            _save(self.folder / f"{p}.npy", arr)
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
                hint = self._hints.get(p)
                if hint is None:
                    arr = page_rgba(self.redraw(p))
                else:
                    arr = page_rgba(self.redraw(p, unpack_owner(*hint)))
                    self.hinted += 1
                self.redrawn += 1
        return arr

    def drop(self, p: int) -> None:
        """Forget page ``p`` (its memory goes back to the budget)."""
        arr = self._mem.pop(p, None)
        if arr is not None:
            self.budget.left += arr.nbytes
        hint = self._hints.pop(p, None)
        if hint is not None:
            self.hint_bytes -= len(hint[0])
        if self.folder is not None:
            (self.folder / f"{p}.npy").unlink(missing_ok=True)

    def close(self) -> None:
        for p in list(self._mem):
            self.drop(p)
        if self.folder is not None:
            shutil.rmtree(self.folder, ignore_errors=True)


def pack_owner(owner: np.ndarray) -> bytes:
    """An (H, W) int32 owner map, compressed losslessly: the row-major runs' lengths and
    the steps between their values (int32), through zlib level 1. A page's owner map is
    runs of a face's texels, and neighbouring rows repeat the pattern of steps: a 16 MB
    2048^2 map of 1,568 faces packs into ~40 kB in ~10 ms."""
    o = np.ascontiguousarray(owner, np.int32).ravel()
    if o.size == 0:
        return b""
    starts = np.flatnonzero(o[1:] != o[:-1]) + 1
    lengths = np.diff(starts, prepend=0, append=o.size).astype(np.int32)
    values = o[np.concatenate(([0], starts))]
    steps = np.diff(values, prepend=np.int32(0)).astype(np.int32)
    return zlib.compress(lengths.tobytes() + steps.tobytes(), 1)


def unpack_owner(blob: bytes, shape: tuple[int, int]) -> np.ndarray:
    """The (H, W) int32 owner map :func:`pack_owner` packed."""
    if not blob:
        return np.zeros(shape, np.int32)
    raw = np.frombuffer(zlib.decompress(blob), np.int32)
    n = raw.size // 2
    values = np.cumsum(raw[n:], dtype=np.int32)
    return np.repeat(values, raw[:n]).reshape(shape)


def _save(path: Path, arr: np.ndarray) -> None:
    """``np.save`` of a C-contiguous array through a plain ``write``: a full disk is an
    OSError with its errno (ENOSPC, shown as "no space left on the device writing PATH";
    NumPy's ``tofile`` raises one without it)."""
    from numpy.lib import format as npy

    arr = np.ascontiguousarray(arr)  # the header says C order: the bytes follow it
    try:
        with open(path, "wb") as f:
            npy.write_array_header_1_0(f, npy.header_data_from_array_1_0(arr))
            f.write(memoryview(arr).cast("B"))
    except OSError as exc:
        if exc.filename is None:  # a write's error names no file: this one
            raise OSError(exc.errno, exc.strerror, str(path)) from None
        raise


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


__all__ = ["Budget", "PageStore", "pack_owner", "page_rgba", "unpack_owner"]
