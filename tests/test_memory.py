"""gpubake.memory: malloc keeps freed memory, NumPy asks for no huge pages."""

from __future__ import annotations

import os
import subprocess
import sys

CODE = ("from gpubake.memory import tune_process_memory as k; a, b = k(), k(); "
        "from numpy._core.multiarray import _set_madvise_hugepage as h; "
        "print(a, b, h(False))")


def _run(env_extra: dict) -> str:
    env = {**os.environ, **env_extra}
    return subprocess.run([sys.executable, "-c", CODE], env=env, capture_output=True,
                          text=True, check=True, timeout=60).stdout.strip()


def test_tune_process_memory_on_glibc_and_opt_out():
    import platform

    on = _run({"GPUBAKE_TUNE_MEMORY": "1"})
    if platform.libc_ver()[0] == "glibc":
        assert on == "True True False"  # set, idempotent, NumPy's huge pages off
    else:  # pragma: no cover - other C libraries: only NumPy's setting
        assert on == "False False False"
    assert _run({"GPUBAKE_TUNE_MEMORY": "0"}) == "False False True"  # untouched
