"""Process memory settings for bakes (glibc malloc, NumPy huge pages), for VMs.

A bake allocates and frees arrays of tens of MB for every page (read-back buffers,
luminance, statistics inputs, gutter fills). Two defaults make that expensive on
virtual machines, where fresh memory costs kernel time out of all proportion (on the
development VM a 30 MB statistics array took 0.3 - 1.3 s of system time instead of
50 ms, and a 1M-triangle bake's bake stage doubled):

* NumPy asks for transparent huge pages (``madvise(MADV_HUGEPAGE)``) on every large
  array: each fault then allocates and zeroes 2 MB;
* glibc serves blocks above 32 MB with ``mmap`` and unmaps them on free, and trims
  the heap top: the next page faults the memory in again (and unmapping in a
  process with llvmpipe's threads shoots down their TLBs).

:func:`tune_process_memory` turns NumPy's huge-page advice off and tells malloc to
serve every block from the heap and never trim it, so the pages of one atlas reuse
the memory of the previous one. The process then keeps its peak size until it
exits, which is what a bake process does anyway.

The command line (``gpubake bake|batch|serve`` and their worker processes) calls it;
library users may call it themselves. ``GPUBAKE_TUNE_MEMORY=0`` turns it off.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os

_M_TRIM_THRESHOLD = -1
_M_MMAP_MAX = -4
_done: bool | None = None


def tune_process_memory() -> bool:
    """Once per process: NumPy's huge-page madvise off; glibc ``M_MMAP_MAX = 0`` and
    ``M_TRIM_THRESHOLD`` = 2 GiB - 1. Returns whether malloc took the settings (False:
    not glibc, or turned off by ``GPUBAKE_TUNE_MEMORY=0``)."""
    global _done
    if _done is not None:
        return _done
    _done = False
    if os.environ.get("GPUBAKE_TUNE_MEMORY", "1") == "0":
        return False
    import numpy as np

    try:
        from numpy._core.multiarray import _set_madvise_hugepage
    except ImportError:  # pragma: no cover - NumPy 1.x
        _set_madvise_hugepage = getattr(np.core.multiarray, "_set_madvise_hugepage", None)
    if _set_madvise_hugepage is not None:
        _set_madvise_hugepage(False)
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    mallopt.restype = ctypes.c_int
    _done = bool(mallopt(_M_MMAP_MAX, 0)) and bool(mallopt(_M_TRIM_THRESHOLD, 2**31 - 1))
    return _done
