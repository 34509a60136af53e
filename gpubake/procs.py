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


_hiding = threading.local()  # per thread: how deep in main_not_reimported blocks
_patch_lock = threading.Lock()
_patched = False


def _install_preparation_filter() -> None:
    """Wrap ``multiprocessing.spawn.get_preparation_data`` (what a spawning parent sends
    its child before the target: paths, and how to import ``__main__`` again) so that,
    for processes started by a thread inside :func:`main_not_reimported`, it leaves out
    the two entries that make the child import the parent's main script. Other threads'
    processes get the data unchanged. Installed once."""
    global _patched
    import multiprocessing.spawn as spawn

    with _patch_lock:
        if _patched:
            return
        original = spawn.get_preparation_data

        def get_preparation_data(name, _original=original):
            data = _original(name)
            if getattr(_hiding, "depth", 0):
                data.pop("init_main_from_path", None)
                data.pop("init_main_from_name", None)
            return data

        spawn.get_preparation_data = get_preparation_data
        _patched = True


@contextlib.contextmanager
def main_not_reimported() -> Iterator[None]:
    """Processes spawned by this thread inside the block do not import the parent's
    ``__main__`` again.

    Spawn runs the main script's top level once more in every helper (as
    ``__mp_main__``). A user's script that calls gpubake without an
    ``if __name__ == "__main__":`` guard ran its own statements again in each helper,
    its side effects included, and the helpers then died ("An attempt has been made to
    start a new process before the current process has finished its bootstrapping
    phase"), so every mesh fell back to box projection. gpubake's helpers need nothing
    from ``__main__``: their functions live in gpubake's modules. Nothing of
    ``__main__`` itself changes, and processes other threads start meanwhile (the
    application's own spawn pools, whose functions may live in ``__main__``) import it
    as usual. Blocks nest.
    """
    _install_preparation_filter()
    _hiding.depth = getattr(_hiding, "depth", 0) + 1
    try:
        yield
    finally:
        _hiding.depth -= 1
