"""Faces without a conservative band (gpubake.gl.bake.shrinkable_edges, bake.geom): which
faces are deep, and that the pages drawn with the narrow edges are bit-identical to the
pages drawn with every band (and to the reference's owners)."""

from __future__ import annotations

import numpy as np
import pytest

from gpubake.gl import bake as glbake
from gpubake.stages import FaceData, Material
from tests.test_bake_gl import _assert_close, _reference, field


def grid_mesh(n: int, cell: float, origin=(4.0, 4.0), jitter: float = 0.0, seed: int = 0,
              diagonal_flip: bool = False) -> np.ndarray:
    """(2 n^2, 3, 2) float32: an n x n grid of quads, each split in two triangles (same
    orientation), the inner vertices moved by up to ``jitter`` cells."""
    rng = np.random.default_rng(seed)
    g = np.stack(np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="xy"), -1)
    g = g.astype(np.float64) * cell
    inner = np.zeros((n + 1, n + 1), bool)
    inner[1:-1, 1:-1] = True
    g[inner] += rng.uniform(-jitter, jitter, (int(inner.sum()), 2)) * cell
    g += np.asarray(origin)
    v = g.astype(np.float32)
    tris = []
    for j in range(n):
        for i in range(n):
            a, b, c, d = v[j, i], v[j, i + 1], v[j + 1, i + 1], v[j + 1, i]
            if diagonal_flip and (i + j) % 2:
                tris += [(a, b, d), (b, c, d)]
            else:
                tris += [(a, b, c), (a, c, d)]
    return np.asarray(tris, np.float32)


def _deep(xy):
    flags = glbake.shrinkable_edges(xy)
    assert set(np.unique(flags)) <= {0, 7}
    return flags == 7


def _box_distance_to_border(xy, lo, hi):
    """Distance of each face's box from the grid's outer border [lo, hi]^2."""
    fl, fh = xy.min(axis=1), xy.max(axis=1)
    return np.minimum(np.minimum(fl - lo, hi - fh).min(axis=1), np.inf)


def test_grid_inner_faces_are_deep_and_the_border_ones_not():
    xy = grid_mesh(12, 6.0)
    deep = _deep(xy)
    dist = _box_distance_to_border(xy, 4.0, 4.0 + 72.0)
    assert not deep[dist < 1.0].any()  # faces on the border (and their neighbours' boxes)
    assert deep[dist > 2 * glbake.SHRINK_CELL + 6.0].all()
    assert deep.sum() > len(xy) // 3


def test_what_breaks_depth():
    base = grid_mesh(12, 6.0)
    face = 12 * 6 * 2 + 12  # a face in the middle
    near = np.abs(base.mean(axis=1) - base[face].mean(axis=0)).max(axis=1) < 7.0
    assert _deep(base)[near].all()
    # a face turned over (its edges run the same way as its neighbours'): a fold
    flipped = base.copy()
    flipped[face] = flipped[face, ::-1]
    assert not _deep(flipped)[near].any()
    # a hole: its border is the union's
    holed = np.delete(base, face, axis=0)
    assert not _deep(holed)[np.delete(near, face)].any()
    # a face drawn twice: its edges are shared by three faces
    doubled = np.concatenate([base, base[face:face + 1]])
    assert not _deep(doubled)[np.r_[near, True]].any()
    # a face of zero area in float32: not drawn, so a hole too
    flat = base.copy()
    flat[face, 2] = flat[face, 0] + 0.5 * (flat[face, 1] - flat[face, 0])
    assert not _deep(flat)[near].any()
    # a triangle soup (no edge shared): nothing is deep
    soup = base + np.arange(len(base), dtype=np.float32)[:, None, None] * np.float32(1e-3)
    assert not _deep(soup).any()


def _faces(xy, seed=3):
    rng = np.random.default_rng(seed)
    f = xy.shape[0]
    return FaceData(xy=xy.astype(np.float32),
                    e_front=(field(xy, 0.0) * 100.0).astype(np.float32),
                    e_back=(field(xy, 1.3) * 100.0).astype(np.float32),
                    uv0=rng.uniform(0, 1, (f, 3, 2)), material=np.zeros(f, np.int32))


def _bake(gl_session, faces, size, monkeypatch, flags=None):
    if flags is not None:
        monkeypatch.setattr(glbake, "shrinkable_edges",
                            lambda xy: flags(np.asarray(xy, np.float32)))
    else:
        monkeypatch.undo()
    baker = glbake.GLBaker(gl_session, [Material("m", kd=0.8)], [])
    try:
        return baker.bake_page(0, size, faces)
    finally:
        baker.release()


@pytest.mark.gl
@pytest.mark.parametrize("cell, jitter, flip", [(6.0, 0.3, False), (1.7, 0.35, True),
                                                (0.9, 0.2, False)])
def test_pages_bit_identical_with_and_without_bands(gl_session, monkeypatch, cell, jitter,
                                                    flip):
    """Grids of small jittered faces (down to under a texel: slivers, texel centres on
    shared edges and corners), next to a second grid and a triangle soup: the page with
    the deep faces' bands cut is the page with every band, bit for bit, and matches the
    reference owner for owner."""
    n = int(60 / cell)
    xy = np.concatenate([
        grid_mesh(n, cell, origin=(3.0, 3.0), jitter=jitter, seed=1, diagonal_flip=flip),
        grid_mesh(n // 2, cell * 1.3, origin=(70.0, 5.5), jitter=jitter, seed=2),
        (np.random.default_rng(4).uniform(0, 20, (40, 3, 2)) + [70.0, 70.0]).astype(np.float32),
    ])
    faces = _faces(xy)
    size = (128, 128)
    deep = glbake.shrinkable_edges(faces.xy) == 7
    assert deep.sum() > len(xy) // 4  # the cut is exercised
    narrow = _bake(gl_session, faces, size, monkeypatch)
    full = _bake(gl_session, faces, size, monkeypatch,
                 flags=lambda xy: np.zeros(xy.shape[0], np.uint8))
    assert np.array_equal(narrow.owner, full.owner)
    assert np.array_equal(narrow.luminance.view(np.uint32), full.luminance.view(np.uint32))
    _assert_close(narrow, _reference(faces, [Material("m", kd=0.8)], [], size))


@pytest.mark.gl
def test_every_band_cut_is_seen(gl_session, monkeypatch):
    """Cutting the bands of faces on the border loses texels: the comparison above would
    see a wrong shrinkable_edges."""
    xy = grid_mesh(20, 3.1, origin=(3.3, 3.7), jitter=0.3, seed=1)  # borders off the grid
    faces = _faces(xy)
    size = (96, 96)
    full = _bake(gl_session, faces, size, monkeypatch,
                 flags=lambda xy: np.zeros(xy.shape[0], np.uint8))
    allcut = _bake(gl_session, faces, size, monkeypatch,
                   flags=lambda xy: np.full(xy.shape[0], 7, np.uint8))
    assert allcut.covered.sum() < full.covered.sum()
