"""gpubake.threads.ordered_map: results in order, bounded, errors raised in turn."""

from __future__ import annotations

import threading
import time

import pytest

from gpubake.threads import MAX_THREADS, ordered_map, thread_count


@pytest.mark.parametrize("threads", [1, 2, 4])
def test_results_come_in_order(threads):
    def slow_square(i):
        time.sleep(0.002 * ((7 * i) % 5))  # later items often finish first
        return i * i

    assert list(ordered_map(slow_square, range(40), threads)) == [i * i for i in range(40)]


def test_at_most_twice_the_threads_in_flight():
    running, peak, lock = 0, 0, threading.Lock()
    started = []

    def work(i):
        nonlocal running, peak
        with lock:
            running += 1
            peak = max(peak, running)
            started.append(i)
        time.sleep(0.005)
        with lock:
            running -= 1
        return i

    it = ordered_map(work, range(30), 2)
    assert next(it) == 0
    assert len(started) <= 4  # submitted ahead: 2 x threads
    assert list(it) == list(range(1, 30)) and peak <= 2


def test_an_error_is_raised_when_its_turn_comes():
    def fail_on_3(i):
        if i == 3:
            raise ValueError("item 3")
        return i

    got = []
    with pytest.raises(ValueError, match="item 3"):
        for r in ordered_map(fail_on_3, range(10), 2):
            got.append(r)
    assert got == [0, 1, 2]


def test_thread_count():
    assert thread_count(3) == 3
    assert 1 <= thread_count(None) <= MAX_THREADS
    assert thread_count(0) == thread_count(None)
