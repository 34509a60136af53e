"""Redraws given the first draw's owner map (``GLBaker.bake_page(owner_hint=...)``, the
``OWNED`` variant of bake.frag, ``PageStore`` with ``redraw``): the same bits as a draw
without it, and the packed owner maps round-trip."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from gpubake.cli import main
from gpubake.gl.bake import GLBaker
from gpubake.pagestore import HINT_FRACTION, Budget, PageStore, pack_owner, unpack_owner
from gpubake.stages import BakedPage, Material, Texture
from tests.helpers.generators import random_triangles
from tests.test_bake_gl import _faces, _tie_pages, smooth_texture
from tests.test_shrink import grid_mesh


def _same(a: BakedPage, b: BakedPage) -> bool:
    return (np.array_equal(a.owner, b.owner)
            and np.array_equal(a.luminance.view(np.uint32), b.luminance.view(np.uint32)))


def _pages():
    """(name, faces, materials, textures, size): random triangles of every kind over four
    material variants (overdraw, slivers, sub-texel faces), jittered grids down to 0.9
    texel (deep faces without bands, centres on shared edges), a tiled texture."""
    rng = np.random.default_rng(21)
    tex = Texture("t", smooth_texture(rng, 8, 8))
    mats = [Material("plain", kd=0.5), Material("trans", kd=0.3, ktd=0.6),
            Material("emit", self_luminance=(100, 50, 10)),
            Material("tex", texture=0, ktd=0.2, self_luminance=(1, 1, 1))]
    xy = random_triangles(rng, 1500, 128, 128)
    mat = np.sort(rng.integers(0, 4, 1500)).astype(np.int32)
    out = [("random, 4 variants", _faces(xy, rng, mat=mat, uv_scale=3.0), mats, [tex],
            (128, 128))]
    for cell, jitter, flip in ((6.0, 0.3, False), (1.7, 0.35, True), (0.9, 0.2, False)):
        n = int(60 / cell)
        g = np.concatenate([grid_mesh(n, cell, origin=(3.0, 3.0), jitter=jitter, seed=1,
                                      diagonal_flip=flip),
                            grid_mesh(n // 2, cell * 1.3, origin=(70.0, 5.5), jitter=jitter)])
        m = np.full(len(g), 3, np.int32)
        out.append((f"grid {cell}", _faces(g, rng, mat=m, uv_scale=5.0), mats, [tex],
                    (128, 96)))
    return out


@pytest.mark.gl
def test_hinted_draw_is_the_same_bits(gl_session):
    for name, faces, mats, texs, size in _pages():
        baker = GLBaker(gl_session, mats, texs)
        try:
            first = baker.bake_page(0, size, faces, 5)
            hint = first.owner.copy()
            lum = first.luminance.copy()
            assert (hint >= 0).sum() > 0.3 * size[0] * size[1], name
            again = baker.bake_page(0, size, faces, 5, owner_hint=hint)
            assert _same(BakedPage(0, lum, hint >= 0, hint), again), name
        finally:
            baker.release()


@pytest.mark.gl
def test_hinted_draw_keeps_exact_ties(gl_session):
    """Texel centres on shared edges and corners, at equal distances: the owner the first
    draw picked (by depth and draw order) keeps the texel, with its own luminance."""
    rng = np.random.default_rng(12)
    mats = [Material("m", kd=0.5, ktd=0.5)]
    baker = GLBaker(gl_session, mats, [])
    try:
        for name, xy, _ in _tie_pages():
            faces = _faces(xy, rng)
            first = baker.bake_page(0, (1, 1), faces)
            hint, lum = first.owner.copy(), first.luminance.copy()
            again = baker.bake_page(0, (1, 1), faces, owner_hint=hint)
            assert _same(BakedPage(0, lum, hint >= 0, hint), again), name
    finally:
        baker.release()


@pytest.mark.gl
def test_the_hint_decides_the_owner(gl_session):
    """The hint is what the draw follows (so a wrong one is seen, below): with another
    face named for a texel both faces cover, that face's luminance lands there, and a
    texel the hint leaves out stays empty."""
    rng = np.random.default_rng(3)
    xy = np.array([[[0, 0], [8, 0], [8, 8]], [[0, 0], [8, 8], [0, 8]]], np.float32)
    faces = _faces(xy, rng)
    e = faces.e_front.copy()
    e[1] *= 2.0  # face 1 twice as bright: the diagonal's luminance tells who owns it
    faces = replace(faces, e_front=e)
    baker = GLBaker(gl_session, [Material("m", kd=0.5)], [])
    try:
        first = baker.bake_page(0, (8, 8), faces)
        hint = first.owner.copy()
        diag = np.eye(8, dtype=bool)  # centres on the shared diagonal: face 0 owns them
        assert (hint[diag] == 0).all()
        hint[diag] = 1
        hint[0, 7] = -1
        swapped = baker.bake_page(0, (8, 8), faces, owner_hint=hint)
        assert np.array_equal(swapped.owner, hint)
        np.testing.assert_allclose(swapped.luminance[diag], 2 * first.luminance[diag],
                                   rtol=1e-6)
        assert (swapped.luminance[0, 7] == 0).all()
    finally:
        baker.release()


def test_pack_owner_round_trips():
    rng = np.random.default_rng(0)
    cases = [np.full((3, 4), -1, np.int32), np.zeros((0, 5), np.int32),
             np.arange(12, dtype=np.int32).reshape(3, 4),
             rng.integers(-1, 5, (50, 70)).astype(np.int32),
             np.array([[2**31 - 1, -2**31, -1, 0, 2**31 - 1]], np.int32)]
    runs = np.repeat(rng.integers(-1, 200000, 3000), rng.integers(1, 40, 3000))
    cases.append(runs[: 64 * (runs.size // 64)].reshape(64, -1).astype(np.int32))
    for o in cases:
        got = unpack_owner(pack_owner(o), o.shape)
        assert got.dtype == np.int32 and np.array_equal(got, o)


def test_page_store_keeps_owner_maps_of_the_pages_it_redraws():
    def draw(i):
        owner = np.repeat(np.arange(8 * 16 // 4, dtype=np.int32) + i, 4).reshape(8, 16)
        rgba = np.full((8, 16, 4), float(i), np.float32)
        return BakedPage(i, rgba[:, :, :3], owner >= 0, owner)

    calls = []

    def redraw(i, owner_hint=None):
        calls.append((i, None if owner_hint is None else owner_hint.copy()))
        return draw(i)

    budget = Budget(8 * 16 * 16)  # room for one page
    store = PageStore(budget, redraw=redraw)
    noisy = np.random.default_rng(1).integers(-1, 2**30, (8, 16)).astype(np.int32)
    store.put(0, draw(0), draw(0).owner)
    store.put(1, draw(1), draw(1).owner)
    store.put(2, draw(2), noisy)  # packs worse than 1/HINT_FRACTION of the page: not kept
    store.put(3, draw(3))  # no owner map given
    assert len(pack_owner(noisy)) > 8 * 16 * 16 // HINT_FRACTION
    assert store.not_kept == 3 and budget.left == 0 and store.hint_bytes > 0
    for i in (0, 1, 2, 3):
        store.get(i)
    assert [c[0] for c in calls] == [1, 2, 3] and store.redrawn == 3 and store.hinted == 1
    np.testing.assert_array_equal(calls[0][1], draw(1).owner)
    assert calls[1][1] is None and calls[2][1] is None
    store.drop(1)
    assert store.hint_bytes == 0
    store.close()
    assert budget.left == 8 * 16 * 16


def test_a_wrong_hint_is_drawn_again_and_counted(monkeypatch):
    """pipeline._Redrawer: a draw whose owners differ from the hint is made again
    without it (and counted), so a baker that did not follow its hint costs time, not
    bytes."""
    from gpubake import pipeline

    seen = []

    def bake_page(p, size, faces, first, owner_hint=None):
        seen.append(owner_hint is not None)
        owner = np.zeros(size[::-1], np.int32) + (7 if owner_hint is not None else 0)
        return BakedPage(p, np.zeros(size[::-1] + (3,), np.float32), owner >= 0, owner)

    class Inp:
        faces, first, ring_owner = None, 0, np.zeros(0, np.int32)

    class Lay:
        page_sizes = np.array([[4, 2]])

    monkeypatch.setattr(pipeline, "page_inputs", lambda scene, layout, p: Inp())
    red = pipeline._Redrawer(None, Lay(), bake_page)
    page = red(0, np.zeros((2, 4), np.int32))
    assert seen == [True, False] and red.misses == 1 and (page.owner == 0).all()
    red(0)
    assert red.misses == 1 and seen[-1] is False


@pytest.mark.gl
def test_redrawn_bake_uses_the_owner_maps(tmp_path, room_path):
    """--page-memory 0 with --page-spill redraw: every redraw is given its owner map, no
    draw misses it, and the bytes are those of a bake keeping every page
    (test_pipeline.test_pages_in_memory_on_disk_or_redrawn_give_the_same_bytes checks
    the bytes)."""
    out = tmp_path / "o"
    assert main(["bake", str(room_path), "-o", str(out), "--atlas-size", "512",
                 "--texel-size", "0.1", "--no-texture-density", "--page-memory", "0",
                 "--page-spill", "redraw", "-q"]) == 0
    at = json.loads((out / "report.json").read_text())["atlases"]
    assert at["float_pages_redrawn"]["full"] >= at["count"]
    assert at["float_pages_redrawn_with_owner_map"] == at["float_pages_redrawn"]
    assert at["owner_map_misses"] == {k: 0 for k in at["float_pages_redrawn"]}
    assert 0 < at["owner_maps_peak_bytes"]["full"] < at["count"] * 512 * 512 * 16 // 64
