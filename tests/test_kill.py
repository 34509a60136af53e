"""Outputs are never half-written: a real ``gpubake bake`` killed with SIGKILL at
random moments leaves the previous complete output or none, never a mix.

Two option sets with different page sizes alternate (A: atlas 256, B: atlas 200
with glTF output too), so a folder mixing two bakes shows: every file
report.json lists must be there, nothing else, and every page's PNG header must
have the size report.json gives.
"""

from __future__ import annotations

import hashlib
import json
import os
import random
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest

from gpubake.outdir import report_files

ROOM = Path(__file__).resolve().parent.parent / "gpubake" / "data" / "room.glb"
OPTS = {"A": ["--atlas-size", "256", "--texel-size", "0.08"],
        "B": ["--atlas-size", "200", "--texel-size", "0.08", "--format", "vrml,gltf"]}
RUNS = 6
SEED = int(os.environ.get("GPUBAKE_KILL_SEED", "20261213"))


def _start(out: Path, which: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "gpubake.cli", "bake", str(ROOM), "-o", str(out), "-q",
         *OPTS[which]], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
        start_new_session=True)  # its own group: xatlas helpers die with it


def _png_size(path: Path) -> tuple[int, int]:
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n", f"{path} is not a complete PNG"
    return struct.unpack(">II", head[16:24])


def _state(out: Path) -> tuple[str, str | None]:
    """('none', None) or (option set, sha256 of report.json) of a complete output;
    fails on anything else."""
    if not out.exists():
        return "none", None
    present = set(os.listdir(out))
    assert "report.json" in present, f"output without report.json: {sorted(present)}"
    raw = (out / "report.json").read_bytes()
    report = json.loads(raw)
    listed = set(report_files(report)) | {"report.json"}
    assert present == listed, f"mixed output: present {sorted(present)}, listed {sorted(listed)}"
    at = report["atlases"]
    for name, size in zip(at["files"], at["sizes"]):
        assert list(_png_size(out / name)) == list(size), f"{name}: not this bake's page"
    which = "A" if report["options"]["layout"]["atlas_size"] == 256 else "B"
    assert sorted(report["outputs"]) == (["room.wrl"] if which == "A" else
                                         ["room.glb", "room.wrl"])
    return which, hashlib.sha256(raw).hexdigest()


@pytest.mark.gl
def test_sigkill_at_random_points_leaves_previous_or_none(tmp_path, gl_ctx):
    out = tmp_path / "out"
    # a complete previous output, timing the bake's phases as we go
    t0 = time.perf_counter()
    p = _start(out, "A")
    t_stage = None
    while p.poll() is None and time.perf_counter() - t0 < 120:
        if t_stage is None and any(n.startswith(".out.partial") for n in os.listdir(tmp_path)):
            t_stage = time.perf_counter() - t0
        time.sleep(0.005)
    t_full = time.perf_counter() - t0
    assert p.wait(5) == 0, p.stderr.read().decode()
    assert _state(out)[0] == "A"
    t_stage = t_stage or 0.5 * t_full

    rng = random.Random(SEED)
    lo, hi = 0.7 * t_stage, 1.05 * t_full  # mostly while the folder is being written
    seen = []
    for k in range(RUNS):
        before = _state(out)
        which = "B" if before[0] == "A" else "A"
        delay = lo + (k + rng.random()) * (hi - lo) / RUNS  # stratified over the bake
        p = _start(out, which)
        time.sleep(delay)
        try:
            os.killpg(p.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        code = p.wait(30)
        after = _state(out)  # asserts complete-or-absent
        if after != before:
            # only the new bake, complete, may have replaced the previous one (or, killed
            # between the two renames, no folder at all)
            assert after[0] in (which, "none"), (before, after, which)
        seen.append((round(delay, 2), code, before[0], after[0]))
        if after[0] == "none":  # start the next run from a complete output again
            p = _start(out, "A")
            assert p.wait(120) == 0
    print("kills (delay s, exit code, before, after):", seen)
    assert any(code == -signal.SIGKILL for _, code, _, _ in seen)
