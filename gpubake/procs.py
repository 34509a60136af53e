"""Helper processes: they die with the process that started them, and they do not run
the caller's script again."""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import sys
import threading
from collections.abc import Iterator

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


_MISSING = object()
_main_lock = threading.Lock()
_main_users = 0
_main_saved: tuple = ()


@contextlib.contextmanager
def main_not_reimported() -> Iterator[None]:
    """While helpers are spawned in this block, the parent's ``__main__`` shows neither
    ``__file__`` nor ``__spec__``, so ``multiprocessing``'s spawn does not import it
    again in them.

    Spawn runs the main script's top level once more in every helper (as
    ``__mp_main__``). A user's script that calls gpubake without an
    ``if __name__ == "__main__":`` guard ran its own statements again in each helper,
    its side effects included, and the helpers then died ("An attempt has been made to
    start a new process before the current process has finished its bootstrapping
    phase"), so every mesh fell back to box projection. gpubake's helpers need nothing
    from ``__main__``: their functions live in gpubake's modules. A script read from
    stdin (no file to import) is covered the same way. Nested and concurrent blocks
    (bakes on several threads) share one hiding: the attributes come back when the last
    block ends.
    """
    global _main_users, _main_saved
    with _main_lock:
        if _main_users == 0:
            main = sys.modules.get("__main__")
            saved = ()
            if main is not None:
                saved = (main, getattr(main, "__file__", _MISSING),
                         getattr(main, "__spec__", _MISSING))
                if saved[1] is not _MISSING:
                    del main.__file__
                if saved[2] is not _MISSING:
                    main.__spec__ = None
            _main_saved = saved
        _main_users += 1
    try:
        yield
    finally:
        with _main_lock:
            _main_users -= 1
            if _main_users == 0 and _main_saved:
                main, path, spec = _main_saved
                if path is not _MISSING:
                    main.__file__ = path
                if spec is not _MISSING:
                    main.__spec__ = spec
                _main_saved = ()
