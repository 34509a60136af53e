"""bench/bench_texel_cost.py: the probe runs, the table reports the ratio of the medians."""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "bench"))

import bench_texel_cost  # noqa: E402


def _bake(wall, covered):
    return {"triangles": 10, "pages": 2, "covered": covered, "wall": wall, "cpu_s": 2 * wall,
            "s_per_g_texels": wall / (covered / 1e9), "probe_before_s": 0.2,
            "probe_after_s": 0.3, "rss_mb": 100.0, "timings": {"bake": 1.0}}


def test_probe_and_table():
    assert 0 < bench_texel_cost.probe() < 60
    bakes = {1: [_bake(10.0, 10**9), _bake(14.0, 10**9)], 4: [_bake(15.0, 10**9)]}
    res = {"subdivs": [1, 4], "bakes": bakes,
           "median_s_per_g_texels": {1: 12.0, 4: 15.0}, "ratio": 1.25}
    text = bench_texel_cost.table(res)
    assert text.count("\n| ") == 3 and "**1.25x**" in text and "0.200 / 0.300" in text
