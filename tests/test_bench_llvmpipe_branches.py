"""bench/bench_llvmpipe_branches.py on a small target: every version compiles, runs and
is timed (the figures themselves are the benchmark's, not the test's)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "bench"))

import bench_llvmpipe_branches  # noqa: E402


def test_fragment_versions():
    assert "if (" not in bench_llvmpipe_branches.fragment(None, "if")
    src = bench_llvmpipe_branches.fragment("c.x < -1.0", "discard")
    assert "if (!(c.x < -1.0)) discard;" in src and src.count("sqrt") == 40
    assert "for (int k = 0; k < ((c.x < -1.0) ? 1 : 0); ++k)" in \
        bench_llvmpipe_branches.fragment("c.x < -1.0", "loop")


@pytest.mark.gl
def test_every_version_runs(capsys):
    rows = bench_llvmpipe_branches.run(64, 1)
    assert len(rows) == 13 and all(ms > 0 for _, ms in rows)
    assert bench_llvmpipe_branches.main(["--size", "32", "--repeat", "1"]) == 0
    assert "| no block |" in capsys.readouterr().out
