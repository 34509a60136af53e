"""The room's outputs are byte-identical to those recorded (tests/data/room_outputs.json,
llvmpipe, Mesa 22.3.6), and every front end -- the command line, the Python API, batch --
writes the same bytes.

The record was made by commit 37142b9 and re-recorded when the output legitimately
changed: the exact ownership rule (66349d4: 60 texels of the formats_1024 pages moved
one 8-bit step), the legend naming its quantity (9160323), and the +Y-up demo room with a
new viewpoint and its viewer page (issue 17: every page differs, as the box-projected
charts follow the axes), and charts larger than a page split instead of capped (issue
13: the floor and the table legs, both sides, are baked at their texture's density in
two pieces each, so the pages are packed anew and there are more of them), and
texture-aligned charts (issue 13: the floor, table, legs and painting are laid out on
their textures' own pixel grids, every page packed anew: 2 pages instead of 8), and the
PNG writer of the 8-bit pages (gpubake.exchange.png, ISA-L's deflate: every atlas PNG's
bytes differ, and room.glb, which embeds them; their decoded pixels, recorded under
"pixels" from d0d9489's files, did not change and are checked too)."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import pytest

GOLDEN = json.loads((Path(__file__).parent / "data" / "room_outputs.json").read_text())


def _digests(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())
            if p.name != "report.json"}


def _pixels(folder: Path) -> dict[str, str]:
    """Digests of the decoded 8-bit pixels (shape and bytes) of the PNG files."""
    from gpubake.exchange.images import read_uint8

    out = {}
    for p in sorted(folder.glob("*.png")):
        a = read_uint8(p)
        out[p.name] = hashlib.sha256(repr(a.shape).encode() + a.tobytes()).hexdigest()
    return out


def _demo(out: Path, args: list[str]) -> dict:
    r = subprocess.run([sys.executable, "-m", "gpubake", "demo", "-o", str(out), "-q", *args],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    return json.loads((out / "report.json").read_text())


@pytest.mark.gl
@pytest.mark.parametrize("case", sorted(GOLDEN))
def test_room_outputs_byte_identical(tmp_path, case):
    want = GOLDEN[case]
    report = _demo(tmp_path / case, want["args"])
    if report["renderer"] != want["renderer"]:
        pytest.skip(f"recorded on {want['renderer']}, this is {report['renderer']}")
    assert _pixels(tmp_path / case) == want["pixels"]
    assert _digests(tmp_path / case) == want["files"]


@pytest.mark.gl
def test_front_ends_write_the_same_bytes(tmp_path, room_path):
    from gpubake.batch import BatchEntry, run_batch
    from gpubake.options import build_options
    from gpubake.pipeline import bake

    args = {"atlas_size": 1024, "format": "vrml,gltf"}
    _demo(tmp_path / "cli", ["--atlas-size", "1024", "--format", "vrml,gltf"])
    bake(room_path, tmp_path / "api", build_options({**args, "quiet": True}))
    run_batch([BatchEntry(room_path, tmp_path / "batch" / "room", {})],
              build_options(args), report_path=tmp_path / "batch" / "batch.json", quiet=True)
    cli = _digests(tmp_path / "cli")
    assert cli and _digests(tmp_path / "api") == cli
    assert _digests(tmp_path / "batch" / "room") == cli
