"""Charts larger than a page are split, not capped (issue 13, "Never cap: split").

A textured floor that needs more than a page at its texture's density is split into
pieces that each fit a page, all at the texture's density: no texel of the chart is
lost, the GPU bake of the pieces matches the float64 reference texel by texel
(``--check``), and a viewer's bilinear lookups across a cut are as exact as at any
chart border. Only a single triangle larger than a page is still capped, with its
warning. The demo room has no capped chart at the default page size."""

from __future__ import annotations

import numpy as np
import pytest

from gpubake import layout as L
from gpubake import reference
from gpubake.exchange.gltf import load_gltf
from gpubake.minimise import MinimiseOptions, _bilinear
from gpubake.pack import max_content_size
from gpubake.pipeline import BakeOptions, bake
from gpubake.post import fill_gutter
from gpubake.synth import MaterialSpec, MeshSpec, SceneSpec, TextureSpec, quad_grid, write_scene
from gpubake.tolerances import TOL

SIZE = (2.0, 1.0)  # metres
TEX_PX, REPEAT_M = 32, 0.125  # a 32 px tile every 12.5 cm: 256 texels/m
DENSITY = TEX_PX / REPEAT_M
ATLAS = 256  # the floor needs 512 x 256 texels: more than a 256 page


def _floor_spec(nx=40, ny=20, tex=None) -> SceneSpec:
    pos, tri = quad_grid(nx, ny, SIZE)
    x, y = pos[:, 0], pos[:, 1]
    e = (200.0 + 40.0 * x + 25.0 * y)[:, None] * np.array([1.0, 0.9, 0.8])  # linear
    uv0 = pos[:, :2] / REPEAT_M
    if tex is None:
        tex = np.full((TEX_PX, TEX_PX, 3), 0.5, np.float32)  # L stays linear in E
    return SceneSpec(
        meshes=[MeshSpec(pos, tri, e, uv0=uv0, uv1=pos[:, :2] / 2.0, material=0,
                         name="floor")],
        materials=[MaterialSpec("tiles", kd=0.7, texture=0, double_sided=False)],
        textures=[TextureSpec(tex, fmt="exr")])


@pytest.fixture(scope="module")
def floor(tmp_path_factory):
    return write_scene(tmp_path_factory.mktemp("split") / "floor.glb", _floor_spec())


def _opts(atlas=ATLAS):
    return L.LayoutOptions(atlas_size=atlas, texel_size=0.05)


def test_large_textured_floor_is_split_at_its_texture_density(floor):
    scene = load_gltf(floor)
    charts = L.make_charts(scene, _opts())
    lay = L.pack_charts(scene, charts, _opts())
    limit = max_content_size(ATLAS, lay.padding, 8)
    assert charts.count > 1 and lay.page_count > 1
    assert (lay.chart_rect[:, 2:] <= limit).all()
    # every piece at the texture's own density: nothing capped
    assert np.allclose(lay.chart_density, DENSITY)
    assert not any("capped" in w for w in lay.warnings), lay.warnings
    split = [w for w in lay.warnings if "split into" in w]
    assert split == [f"1 chart(s) larger than a page split into {charts.count} pieces at "
                     "full density"], lay.warnings
    # every face in exactly one piece, each face's shape kept (a translate of its
    # full-density texel coordinates in the unsplit chart, by whole texels)
    whole = L.make_charts(scene, _opts(1024))
    assert whole.count == 1 and np.allclose(whole.density, DENSITY)
    assert np.array_equal(np.sort(charts.tri), np.sort(whole.tri))
    ref = whole.local[np.argsort(whole.tri)]
    got = charts.local[np.argsort(charts.tri)]
    shift = (ref - got)[:, 0, :]
    assert np.allclose(ref - got, shift[:, None, :], atol=1e-9)
    assert np.allclose(shift, np.round(shift), atol=1e-9)


@pytest.mark.gl
def test_split_floor_keeps_every_texel_and_matches_the_reference(floor, tmp_path):
    """--check bakes every page with the GPU and the float64 reference: the texels along
    the cuts are within the usual tolerances like every other texel; and the covered
    texels are the floor's area x density^2 plus its border and the duplicated seams."""
    rep = bake(floor, tmp_path / "out", BakeOptions(layout=_opts(), check=True, quiet=True,
                                                    minimise=MinimiseOptions(max_error=0)))
    c = rep["check"]
    assert c["coverage_mismatch"] == 0
    assert c["rel_error_p999"] <= TOL.rel_p999 and c["rel_error_max"] <= TOL.rel_max
    area_texels = SIZE[0] * SIZE[1] * DENSITY**2
    covered = rep["atlases"]["covered_texels"]
    assert area_texels <= covered <= 1.05 * area_texels, (covered, area_texels)
    assert rep["atlases"]["count"] > 1
    assert rep["layout"]["density_texels_per_m"]["min"] == pytest.approx(DENSITY)
    assert not any("capped" in w for w in rep["layout"]["warnings"])
    # what the split costs against a cap, in the report
    sp = rep["layout"]["split"]
    assert sp["charts"] == rep["layout"]["split_charts"] == 1 and sp["pieces"] > 1
    assert rep["layout"]["capped_charts"] == 0
    assert covered <= sp["texels"] and sp["texels_if_capped"] < 0.5 * sp["texels"], sp


def _bake_ref(scene, lay):
    """Every page of ``lay`` baked by the reference, gutters filled like the output's."""
    out = []
    for p in range(lay.page_count):
        f = L.page_inputs(scene, lay, p).faces  # the page's faces, then its ring
        w, h = (int(v) for v in lay.page_sizes[p])
        lum, cov, _, _ = reference.bake_page(f.xy, f.e_front, f.e_back, f.uv0, f.material,
                                             scene.materials, scene.textures, w, h)
        out.append(fill_gutter(lum.astype(np.float32), cov).astype(np.float64))
    return out


def _lookup(scene, lay, pages, tri, bary):
    """A viewer's bilinear lookup (clamp to edge) of each point (triangle, barycentrics)."""
    face = np.full(scene.triangle_count, -1)
    front = lay.face_side == 0
    face[lay.face_tri[front]] = np.nonzero(front)[0]
    fi = face[tri]
    xy = np.einsum("nk,nkd->nd", bary, lay.face_xy[fi].astype(np.float64))
    out = np.zeros((tri.size, 3))
    for p in range(lay.page_count):
        on = lay.face_page[fi] == p
        out[on] = _bilinear(pages[p], xy[on, 0] - 0.5, xy[on, 1] - 0.5)
    return out


def test_bilinear_lookups_across_a_cut_are_exact(floor):
    """Random points of the floor looked up bilinearly, as a viewer does, in the split
    bake (256 pages) and in the unsplit one (1024 page), against the exact L (linear
    here). Both are exact to float32 everywhere but near the chart's outer border (a
    texel whose centre lies outside its faces holds the nearest point's value, a gutter
    texel its nearest covered texel: never more than 1.5 texels of the gradient); the
    cuts add no inexact point, and where both are exact they agree."""
    scene = load_gltf(floor)
    split = L.make_layout(scene, _opts())
    whole = L.make_layout(scene, _opts(1024))
    assert split.chart_rect.shape[0] > 1 and whole.chart_rect.shape[0] == 1
    rng = np.random.default_rng(13)
    n = 20000
    tri = rng.integers(0, scene.triangle_count, n)
    b = rng.random((n, 2))
    b = np.where(b.sum(axis=1, keepdims=True) > 1, 1 - b, b)
    bary = np.c_[1 - b.sum(axis=1), b]
    e = np.einsum("nk,nkc->nc", bary, scene.e_pos[tri].astype(np.float64))
    exact = 0.5 * 0.7 * e / np.pi
    got_s = _lookup(scene, split, _bake_ref(scene, split), tri, bary)
    got_w = _lookup(scene, whole, _bake_ref(scene, whole), tri, bary)
    err_s = np.abs(got_s - exact).max(axis=1)
    err_w = np.abs(got_w - exact).max(axis=1)
    # L changes by at most g per texel
    g = 0.5 * 0.7 * (40.0 + 25.0) / np.pi / DENSITY
    assert err_s.max() <= 1.5 * g and err_w.max() <= 1.5 * g
    assert err_s.max() <= err_w.max() * (1 + 1e-6)
    rel = TOL.rel_p999 * exact.max()
    # the cuts move no point off exactness: each piece's box has a texel more on every
    # side, filled by its ring (the neighbouring pieces' faces clipped to the box)
    assert split.ring_tri is not None and split.ring_tri.size > 0
    assert not ((err_s > rel) & (err_w <= rel)).any(), int(((err_s > rel) & (err_w <= rel)).sum())
    both = (err_w <= rel) & (err_s <= rel)
    assert both.mean() > 0.9
    assert np.abs(got_s - got_w)[both].max() <= 2 * rel


def test_single_triangle_larger_than_a_page_is_still_capped(tmp_path):
    """Two triangles of 1 m at 256 texels/m on a 128 page: nothing to split, each face
    alone is larger than a page, so its piece is capped and the report warns."""
    spec = _floor_spec(nx=1, ny=1)
    scene = load_gltf(write_scene(tmp_path / "big.glb", spec))
    opts = _opts(128)
    lay = L.make_layout(scene, opts)
    limit = max_content_size(128, lay.padding, 8)
    assert (lay.chart_rect[:, 2:] <= limit).all()
    capped = [w for w in lay.warnings if "density capped" in w]
    assert capped and all(f"texels > page {limit - 1}" in w for w in capped), lay.warnings
    assert (lay.chart_density < DENSITY).all()


def test_demo_room_has_no_capped_chart(room_path):
    """The demo room at the default 2048 page: no capped chart, the charts larger than a
    page are split and counted (report.json's layout warnings: test_frontdoor checks the
    demo's own report and stderr)."""
    scene = load_gltf(room_path)
    lay = L.make_layout(scene, L.LayoutOptions())
    assert not any("capped" in w for w in lay.warnings), lay.warnings
    assert [w for w in lay.warnings if "split into" in w], lay.warnings
    assert (lay.chart_rect[:, 2:] <= max_content_size(2048, lay.padding, 8)).all()


@pytest.mark.parametrize("align", [True, False])
def test_split_two_sided_chart_keeps_one_frame_per_side(tmp_path, align):
    """A two-sided floor split into pieces whose sides are equal on part of it only: the
    negative side shares the positive side's texels in every piece or in none (here
    none), so its pieces stay in one (mirrored) frame; every ring face comes from a
    sibling piece of the same side and lies where the piece's own faces are (within a
    face of them), and the rings mirror the positive side's."""
    pos, tri = quad_grid(40, 20, SIZE)
    x, y = pos[:, 0], pos[:, 1]
    ep = (200.0 + 40.0 * x + 25.0 * y)[:, None] * np.array([1.0, 0.9, 0.8])
    en = np.where((x <= 1.0)[:, None], ep, 0.3 * ep)  # equal sides on one part only
    uv0 = pos[:, :2] / REPEAT_M + 0.3 / TEX_PX - np.array([8.0, 0.0])
    spec = SceneSpec(
        meshes=[MeshSpec(pos, tri, ep, e_neg=en, uv0=uv0, uv1=pos[:, :2] / 2.0 + 0.0137,
                         material=0, name="floor")],
        materials=[MaterialSpec("tiles", kd=0.7, ktd=0.2, texture=0, double_sided=True)],
        textures=[TextureSpec(np.full((TEX_PX, TEX_PX, 3), 0.5, np.float32), fmt="exr")])
    scene = load_gltf(write_scene(tmp_path / "floor2.glb", spec))
    opts = L.LayoutOptions(atlas_size=ATLAS, texel_size=0.05, texture_align=align)
    ch = L.make_charts(scene, opts)
    side = np.zeros(ch.count, int)
    side[ch.chart] = ch.side
    assert (side == 1).sum() == (side == 0).sum() > 2  # split, both sides
    assert (ch.share[side == 1] == -1).all()  # no back piece shares: none is half-mirrored
    rings = {}
    for c in range(ch.count):
        rf = ch.ring_face[ch.ring_chart == c]
        assert (ch.side[rf] == side[c]).all() and (ch.chart[rf] != c).all()
        own = scene.positions[ch.tri[ch.chart == c]][..., 0]
        rx = scene.positions[ch.tri[rf]][..., 0]
        assert rx.min() >= own.min() - 0.06 and rx.max() <= own.max() + 0.06, c
        rings[c] = (side[c], round(float(own.min()), 6), len(rf))
    front = sorted((v[1], v[2]) for v in rings.values() if v[0] == 0)
    back = sorted((v[1], v[2]) for v in rings.values() if v[0] == 1)
    # the same pieces, rings of (nearly) the same faces: a mirrored box may round a
    # boundary face the other way
    assert [f[0] for f in front] == [b[0] for b in back]
    assert all(abs(f[1] - b[1]) <= max(2, 0.05 * f[1]) for f, b in zip(front, back))
