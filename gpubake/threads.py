"""Threads for the per-object work of the stages (the layout's meshes, the export's
shapes): NumPy's sorts, gathers and arithmetic release the GIL, so a few threads use the
machine's cores where one Python thread would leave them idle; the results come back in
order, so the outputs are the same bytes as one thread's."""

from __future__ import annotations

import os
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor

#: threads of :func:`ordered_map`, at most (beyond ~4 the GIL-holding parts dominate)
MAX_THREADS = 4


def thread_count(threads: int | None = None) -> int:
    """``threads``, or by default the CPUs (``os.cpu_count()``) up to :data:`MAX_THREADS`."""
    if threads is None or threads <= 0:
        return min(MAX_THREADS, os.cpu_count() or 1)
    return int(threads)


def ordered_map(fn: Callable, items: Iterable, threads: int | None = None) -> Iterator:
    """``map(fn, items)`` on :func:`thread_count` threads, the results yielded in the
    items' order, at most twice the threads' count in flight (memory follows the items
    being worked on). One thread: plain ``map``. An exception from ``fn`` is raised here
    when its result's turn comes."""
    n = thread_count(threads)
    if n <= 1:
        yield from map(fn, items)
        return
    with ThreadPoolExecutor(max_workers=n, thread_name_prefix="gpubake-work") as ex:
        pending: deque = deque()
        for item in items:
            pending.append(ex.submit(fn, item))
            if len(pending) >= 2 * n:
                yield pending.popleft().result()
        while pending:
            yield pending.popleft().result()
