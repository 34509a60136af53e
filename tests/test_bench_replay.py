"""bench/bench_replay.py without GL: replayed pages through the pipeline, each
PAGE_THREADS setting, the same bytes."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "bench"))

import bench_replay  # noqa: E402

from gpubake import pipeline  # noqa: E402
from gpubake.synth import MeshSpec, SceneSpec, quad_grid, write_scene  # noqa: E402


def test_replayed_bakes_with_one_and_two_page_threads(tmp_path):
    pos, tri = quad_grid(4, 4, size=(3.0, 3.0))
    ep = np.full((pos.shape[0], 3), 80.0) * (1.0 + pos[:, :1])
    scene = write_scene(tmp_path / "s.gltf", SceneSpec(meshes=[MeshSpec(
        positions=pos, indices=tri, e_pos=ep, uv1=pos[:, :2].copy())]))
    before = pipeline.PAGE_THREADS
    res = bench_replay.run(scene, rounds=2, threads=(1, 2), values={
        "backend": "reference", "atlas_size": 64, "texel_size": 0.05, "max_error": 0})
    assert pipeline.PAGE_THREADS == before  # put back
    assert res["same_bytes"] and res["pages"] >= 2
    assert [r["threads"] for r in res["rows"]] == [1, 2]
    assert all(r["runs"] == 2 and r["wall"] > 0 and r["color"] > 0 for r in res["rows"])
    text = bench_replay.tables(res)
    assert "byte-identical in every run: yes" in text and "| 2 |" in text


def test_replay_returns_fresh_copies():
    calls = []

    def inner(index, size, faces, first_face):
        from gpubake.stages import BakedPage

        calls.append(index)
        lum = np.full((2, 3, 3), index, np.float32)
        cov = np.ones((2, 3), bool)
        return BakedPage(index, lum, cov, np.zeros((2, 3), np.int32))

    rep = bench_replay.Replay(inner)
    a = rep(0, (3, 2), None, 0)
    b = rep(0, (3, 2), None, 0)
    assert calls == [0]  # drawn once
    assert a.luminance is not b.luminance and np.array_equal(a.luminance, b.luminance)
    assert a.luminance.base.shape == (2, 3, 4)  # RGB view of an RGBA buffer, as GLBaker's
    a.luminance[:] = 7
    assert b.luminance.max() == 0
