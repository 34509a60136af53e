"""Job functions for layout._run_pools tests (importable by spawned helpers)."""

from __future__ import annotations

import time


def hang_on_negative(job):
    """Box-unwrap ``(positions, density)``; hang (as xatlas can, in its own threads)
    when the density is negative."""
    from gpubake.layout import box_unwrap

    pos, density = job
    if density < 0:
        time.sleep(3600)
    return box_unwrap(pos, density)
