"""bench/bench_fill.py without GL: versions of post.py loaded side by side and timed on
pages given as arrays."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "bench"))

import bench_fill  # noqa: E402


def _page(seed: int, shape=(96, 128)):
    rng = np.random.default_rng(seed)
    covered = np.zeros(shape, bool)
    for _ in range(5):
        y, x = rng.integers(0, shape[0] - 10), rng.integers(0, shape[1] // 2)
        covered[y : y + 10, x : x + 14] = True
    rgba = rng.random(shape + (4,)).astype(np.float32)
    rgba[:, :, 3] = np.where(covered, 3, -1).astype(np.int32).view(np.float32)
    return rgba, covered


def test_versions_timed_and_compared():
    work = bench_fill.load_version("work")
    again = bench_fill.load_version("work")
    assert work is not again and work.fill_gutter is not again.fill_gutter
    pages = [(p, *_page(p)) for p in range(2)]
    before = [rgba.copy() for _, rgba, _ in pages]
    rows = bench_fill.time_versions(pages, {"a": work, "b": again}, repeat=2)
    assert [r["page"] for r in rows] == [0, 1]
    for r, (_, rgba, covered), b in zip(rows, pages, before):
        assert r["same"] == {"a": True, "b": True}
        assert all(len(v) == 2 and min(v) > 0 for v in r["times"].values())
        t, _, far = work.ring_sources(covered, 16)
        assert (r["ring"], r["far"]) == (t.size, int(far.sum()))
        assert r["size"] == [covered.shape[1], covered.shape[0]]
        assert rgba.tobytes() == b.tobytes()  # the pages themselves are not filled

    class Broken:  # a version that fills differently is reported
        @staticmethod
        def fill_gutter(img, covered, **kw):
            img[~covered] = 7.0

        ring_sources = staticmethod(work.ring_sources)

    rows = bench_fill.time_versions(pages[:1], {"a": work, "x": Broken}, repeat=1)
    assert rows[0]["same"] == {"a": True, "x": False}
    res = {"machine": {"cpus": 2, "renderer": "test", "date": "now"}, "scene": "s.glb",
           "versions": ["a", "x"], "repeat": 1, "rows": rows}
    text = bench_fill.tables(res)
    assert "| NO |" in text and "`x` / `a`" in text


def test_a_revision_of_post_loads():
    mod = bench_fill.load_version("HEAD")
    rgba, covered = _page(3)
    a = rgba.copy()
    mod.fill_gutter(a, covered, inplace=True, channels=3)
    assert np.isfinite(a[:, :, :3]).all()
