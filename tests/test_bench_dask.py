"""bench/bench_dask.py without a cluster: output digests and the table."""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "bench"))

import bench_dask  # noqa: E402


def test_digests_ignore_the_report_and_see_every_byte(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    for d, rep in ((a, "{}"), (b, '{"timings_s": 1}')):
        d.mkdir()
        (d / "atlas_000.png").write_bytes(b"\x89PNG same")
        (d / "scene.wrl").write_text("#VRML V2.0 utf8\n")
        (d / "report.json").write_text(rep)
    assert bench_dask.digests(a) == bench_dask.digests(b)
    assert "report.json" not in bench_dask.digests(a)
    (b / "scene.wrl").write_text("#VRML V2.0 utf8\n ")
    assert bench_dask.digests(a) != bench_dask.digests(b)


def test_table_marks_outputs_that_differ():
    t = {s: 1.0 for s in bench_dask.STAGES}
    res = {"machine": {"cpus": 2, "renderer": "llvmpipe", "LP_NUM_THREADS": "2",
                       "date": "today"},
           "scene": "1M", "triangles": 993168,
           "rows": [{"config": "local", "wall": 50.0, "timings": t, "identical": True},
                    {"config": "Dask, 1 worker", "wall": 60.0, "timings": t,
                     "identical": False},
                    {"config": "Dask, 2 workers", "error": "exit code 1"}]}
    text = bench_dask.tables(res)
    lines = [ln for ln in text.splitlines() if ln.startswith("| ")]
    assert len(lines) == 4  # header + 3 rows
    assert lines[1].rstrip().endswith("| yes |") and lines[2].rstrip().endswith("| NO |")
    assert "exit code 1" in lines[3] and "993,168 triangles" in text
