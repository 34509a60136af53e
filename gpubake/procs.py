"""Process lifetime: helper processes die with the process that started them."""

from __future__ import annotations

import ctypes
import os
import signal
import sys

_PR_SET_PDEATHSIG = 1


def die_with_parent(parent_pid: int) -> None:
    """Ask the kernel to SIGKILL this process when its parent dies (Linux
    ``PR_SET_PDEATHSIG``), and exit now if the parent is already gone.

    For spawned helpers (xatlas unwrapping, the service's bake workers): a parent killed
    with SIGKILL cannot stop them itself, and an orphan would hold memory (and the
    multiprocessing resource tracker's pipe) for ever. The signal follows the parent
    *thread* that started the process, so start helpers from a thread that outlives them.
    """
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent_pid:
        os._exit(0)
