"""bench/bench_write.py: every way on a small synthetic page and on a folder's pages."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def _run(*args):
    r = subprocess.run([sys.executable, str(ROOT / "bench" / "bench_write.py"), *args],
                       capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert r.returncode == 0, r.stderr
    return r.stdout


def test_bench_write_synthetic_and_pages(tmp_path):
    out = _run("--repeat", "1", "--size", "64")
    assert "every way decodes to the page's pixels: True" in out
    for way in ("direct", "memfd", "isal", "zlib", "small"):
        assert f"| {way} |" in out
    from gpubake.exchange.images import write_image

    rng = np.random.default_rng(1)
    for i in range(3):
        write_image(str(tmp_path / f"atlas_{i:03d}.png"),
                    rng.integers(0, 30, (40, 30, 3), dtype=np.uint8))
    out = _run("--pages", str(tmp_path), "--limit", "2", "--repeat", "1")
    assert "2 page(s)" in out and ": True" in out
    empty = tmp_path / "none"
    empty.mkdir()
    r = subprocess.run([sys.executable, str(ROOT / "bench" / "bench_write.py"), "--pages",
                        str(empty)], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode != 0 and "no atlas_" in r.stderr
