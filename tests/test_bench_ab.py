"""bench/bench_ab.py: the output comparison, and one alternated round of two commits on
the room (the shaders restored, the worktrees removed)."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "bench"))

import bench_ab  # noqa: E402


def test_same_outputs_ignores_the_report_and_sees_every_byte(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    for d, rep in ((a, "{}"), (b, '{"timings_s": 1}')):
        d.mkdir()
        (d / "atlas_000.png").write_bytes(b"\x89PNG same")
        (d / "report.json").write_text(rep)
    assert bench_ab.same_outputs(a, b)
    (b / "atlas_000.png").write_bytes(b"\x89PNG sane")
    assert not bench_ab.same_outputs(a, b)
    (b / "atlas_000.png").write_bytes(b"\x89PNG same")
    (b / "extra.wrl").write_text("#VRML V2.0 utf8\n")
    assert not bench_ab.same_outputs(a, b)
    assert bench_ab.compare_outputs(a, b).startswith("DIFFER: files extra.wrl")


def test_compare_outputs_sees_pixels_through_png_bytes(tmp_path):
    """Two encodings of the same pixels: identical pixels; one pixel off: DIFFER."""
    import zlib

    import numpy as np

    from gpubake.exchange.png import encode_png

    pix = np.random.default_rng(0).integers(0, 50, (20, 30, 3), dtype=np.uint8)
    a, b = tmp_path / "a", tmp_path / "b"
    for d in (a, b):
        d.mkdir()
        (d / "scene.wrl").write_text("#VRML V2.0 utf8\n")
    (a / "atlas_000.png").write_bytes(encode_png(pix))
    (b / "atlas_000.png").write_bytes(encode_png(pix, deflater=zlib, level=6))
    assert bench_ab.compare_outputs(a, b) == "identical pixels (1 PNG files' bytes differ)"
    assert not bench_ab.same_outputs(a, b)
    pix[3, 4, 1] += 1
    (b / "atlas_000.png").write_bytes(encode_png(pix))
    assert bench_ab.compare_outputs(a, b) == "DIFFER: atlas_000.png"
    (b / "atlas_000.png").write_bytes(encode_png(pix[:, :, :1]))  # another shape
    assert bench_ab.compare_outputs(a, b) == "DIFFER: atlas_000.png"


def _git(*args):
    return subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=True)


@pytest.mark.gl
def test_one_round_of_head_against_itself(tmp_path):
    if shutil.which("git") is None or _git("rev-parse", "HEAD").returncode != 0:
        pytest.skip("not a git checkout")
    if _git("status", "--porcelain", "--", "shaders").stdout.strip():
        pytest.skip("shaders/ has uncommitted changes (bench_ab refuses them)")
    before = _git("worktree", "list").stdout
    out = tmp_path / "ab.json"
    rc = bench_ab.main(["HEAD", "HEAD", "--scene", str(ROOT / "gpubake" / "data" / "room.glb"),
                        "--rounds", "1", "--json", str(out), "--", "--format", "vrml"])
    assert rc == 0
    res = json.loads(out.read_text())
    assert [r["which"] for r in res["bakes"]] == ["old", "new"]
    assert res["bakes"][-1]["identical_to_old"] is True
    assert all(r["wall"] > 0 and set(r["timings"]) == set(bench_ab.STAGES)
               for r in res["bakes"])
    assert _git("worktree", "list").stdout == before  # the worktrees are gone
    assert not _git("status", "--porcelain", "--", "shaders").stdout.strip()


def test_refuses_uncommitted_shaders(monkeypatch, capsys):
    """The bakes set shaders/ to each commit's: local changes there would be lost."""
    calls = []

    def fake_git(*args):
        calls.append(args)
        return " M shaders/bake.frag" if args[0] == "status" else ""

    monkeypatch.setattr(bench_ab, "git", fake_git)
    assert bench_ab.main(["HEAD~1", "HEAD"]) == 2
    assert "uncommitted" in capsys.readouterr().err
    assert [c[0] for c in calls] == ["status"]  # nothing checked out, no worktree made


def test_median_wall_of_two_rounds_is_their_mean():
    rows = [{"which": "old", "wall": 253.5}, {"which": "new", "wall": 238.8},
            {"which": "old", "wall": 214.2}, {"which": "new", "wall": 244.2}]
    assert bench_ab.median_wall(rows, "old") == pytest.approx(233.85)
    assert bench_ab.median_wall(rows, "new") == pytest.approx(241.5)


@pytest.mark.gl
def test_the_index_is_left_alone(tmp_path):
    """The shaders are swapped in the work tree only: a commit made during a run (of other
    files) cannot take the other commit's shaders with it."""
    old = "10f13b5"  # a commit whose bake.geom and bake.vert differ from today's
    if shutil.which("git") is None or _git("rev-parse", "--verify", old + "^{commit}"
                                           ).returncode != 0:
        pytest.skip(f"not a git checkout with {old} in its history")
    if _git("status", "--porcelain", "--", "shaders").stdout.strip():
        pytest.skip("shaders/ has uncommitted changes (bench_ab refuses them)")
    seen = []
    real = bench_ab.bake

    def bake_and_look(tree, scene, out, options):
        seen.append(_git("diff", "--cached", "--name-only").stdout.strip())
        return real(tree, scene, out, options)

    import unittest.mock

    with unittest.mock.patch.object(bench_ab, "bake", bake_and_look):
        rc = bench_ab.main([old, "HEAD", "--scene", str(ROOT / "gpubake" / "data" /
                                                               "room.glb"),
                            "--rounds", "1", "--", "--format", "vrml"])
    assert rc == 0
    assert seen == ["", ""]  # nothing staged while either bake ran
    assert not _git("status", "--porcelain", "--", "shaders").stdout.strip()
