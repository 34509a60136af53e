"""bench/bench_floor.py on one small hall: the bake, the floor's parts (the bake's own PNG
writer and libpng's, both ratios) and the tables."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "bench"))

import bench_floor  # noqa: E402


@pytest.mark.gl
def test_floor_of_one_hall(tmp_path):
    res = bench_floor.run(halls=1, subdiv=1, repeat=1, timeout=600, cache=tmp_path / "c",
                          keep=None)
    assert "error" not in res, res.get("error")
    fl = res["floor"]
    assert res["pages"] >= 1 and fl["encode_pages"] == res["pages"]
    assert fl["total_s"] == pytest.approx(fl["fill_s"] + fl["read_float_s"] + fl["encode_s"])
    assert fl["total_libpng_s"] == pytest.approx(
        fl["fill_s"] + fl["read_float_s"] + fl["encode_libpng_s"])
    assert 0 < res["ratio"] < 1 and 0 < res["ratio_libpng"] < 1
    # (a) and (b): the mean of the probes before and after the bake
    assert fl["fill_s"] == pytest.approx((fl["fill_before_s"] + fl["fill_after_s"]) / 2)
    assert fl["read_float_s"] == pytest.approx(
        (fl["read_float_before_s"] + fl["read_float_after_s"]) / 2)
    assert res["ratio"] == pytest.approx((res["ratio_before"] + res["ratio_after"]) / 2)
    text = bench_floor.tables(res)
    assert "measured before and after the bakes" in text
    assert "(c') the same pages through libpng" in text
    assert f"floor / wall {res['ratio_libpng']:.2f}" in text
