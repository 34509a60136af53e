"""Textured charts on the source texture's own texel grid (issue 13).

A plane with an analytic checkerboard texture (1-pixel cells, a different colour per
channel) repeated 1, 2.5 and 7 times, and a linear illuminance gradient: every texel
centre of the bake is a source texel centre, so the baked HDR page equals the
texture's texel times the illuminance's L there, to float32 precision, on both sides.
With ``--no-texture-align`` the same test fails by far (the texture is resampled on a
shifted grid). Rotated and mirrored mappings are aligned too; a non-affine mapping
falls back to resampling and the report counts it."""

from __future__ import annotations

import json

import numpy as np
import pytest
from helpers.images import read_pixels

from gpubake import layout as L
from gpubake.align import aligned_groups
from gpubake.exchange.gltf import load_gltf
from gpubake.graph import weld
from gpubake.minimise import MinimiseOptions
from gpubake.pipeline import BakeOptions, bake
from gpubake.stages import CLAMP_TO_EDGE, MIRRORED_REPEAT, REPEAT
from gpubake.synth import MaterialSpec, MeshSpec, SceneSpec, TextureSpec, quad_grid, write_scene
from gpubake.tolerances import TOL

TEX = 64  # texture pixels per side; 1-pixel checker cells
# the texture starts 0.375 pixel off the plane's corner; vertices every 1/8 m: every
# TEXCOORD_0 is a dyadic fraction, exact in float32, so the texel centres are source
# texel centres exactly (in general uv0's float32 rounding, 2^-24 |uv| W pixels, moves
# them by ~1e-5 pixel: a bilinear weight of that size)
OFFSET = 0.375 / TEX
SIZE = (1.0, 0.5)  # metres
KD, KTD = 0.7, 0.2
COLOR = (0.9, 0.8, 0.7)


def checker() -> np.ndarray:
    """(TEX, TEX, 3) float32 linear: 1-pixel cells, channels with different patterns."""
    j, i = np.mgrid[0:TEX, 0:TEX]
    c = np.stack([0.1 + 0.8 * ((i + j) % 2), 0.2 + 0.6 * ((i // 2 + j) % 2),
                  0.05 + 0.9 * (i % 3 == j % 2)], axis=-1)
    return c.astype(np.float32)


def e_front(x, y):
    return (100.0 + 50.0 * x + 30.0 * y)[..., None] * np.array([1.0, 0.8, 0.6])


def e_back(x, y):
    return (20.0 + 10.0 * x - 6.0 * y)[..., None] * np.array([0.7, 1.0, 0.9])


MAPPINGS = {  # uv0 from (x, y) in metres, per repeat of the texture over the width
    "plain": lambda x, y: np.stack([x, y], -1),
    "rot90": lambda x, y: np.stack([y, -x], -1),
    "mirror": lambda x, y: np.stack([-x, y], -1),
    "nonaffine": lambda x, y: np.stack([x + 0.3 * x * y, y], -1),
}


def spec(repeats: float, mapping: str = "plain", nx=8, ny=4, wrap=REPEAT) -> SceneSpec:
    pos, tri = quad_grid(nx, ny, SIZE)
    x, y = pos[:, 0], pos[:, 1]
    uv0 = MAPPINGS[mapping](x, y) * (repeats / SIZE[0]) + OFFSET
    return SceneSpec(
        meshes=[MeshSpec(pos, tri, e_front(x, y), e_neg=e_back(x, y), uv0=uv0, material=0,
                         name="plane")],
        materials=[MaterialSpec("checker", color=COLOR, kd=KD, ktd=KTD, texture=0,
                                double_sided=True)],
        textures=[TextureSpec(checker(), fmt="exr", wrap_s=wrap, wrap_t=wrap)])


def _opts(align=True, max_error=0.0, **kw):
    return BakeOptions(layout=L.LayoutOptions(atlas_size=1024, texel_size=0.1,
                                              texture_align=align),
                       hdr=True, quiet=True, minimise=MinimiseOptions(max_error=max_error),
                       **kw)


def _errors(path, out, opts, mapping="plain", repeats=1.0):
    """Per chart side: max relative error of the baked HDR page against the analytic
    texture x L at every texel centre inside the plane."""
    rep = bake(path, out, opts)
    scene = load_gltf(path)
    lay = L.make_layout(scene, opts.layout)
    page = read_pixels(out / rep["atlases"]["hdr_files"][0])[:, :, :3]
    tex = checker().astype(np.float64)
    errs = {}
    for c in range(lay.chart_rect.shape[0]):
        faces = np.nonzero(lay.face_chart == c)[0]
        side = int(lay.face_side[faces[0]])
        # the chart's map (x, y) -> page texel coordinates: affine, fitted exactly
        p = scene.positions[lay.face_tri[faces]][:, :, :2]
        if side:
            p = p[:, [0, 2, 1]]
        a = np.c_[p.reshape(-1, 2), np.ones(p.size // 2)]
        m, *_ = np.linalg.lstsq(a, lay.face_xy[faces].reshape(-1, 2).astype(np.float64),
                                rcond=None)
        x0, y0, w, h = lay.chart_rect[c]
        yy, xx = np.mgrid[y0:y0 + h, x0:x0 + w] + 0.5
        cen = np.c_[xx.ravel(), yy.ravel()]
        lin = np.linalg.solve(m[:2].T, (cen - m[2]).T).T  # (x, y) of each centre
        inside = ((lin > 1e-9) & (lin < np.array(SIZE) - 1e-9)).all(axis=1)
        lin, cen = lin[inside], cen[inside].astype(np.int64)
        uv = MAPPINGS[mapping](lin[:, 0], lin[:, 1]) * (repeats / SIZE[0]) + OFFSET
        px = np.floor(uv * TEX).astype(np.int64) % TEX
        t = tex[px[:, 1], px[:, 0]]
        ef, eb = e_front(lin[:, 0], lin[:, 1]), e_back(lin[:, 0], lin[:, 1])
        if side:
            ef, eb = eb, ef
        want = np.array(COLOR) * t * (KD * ef + KTD * eb) / np.pi
        got = page[cen[:, 1] - 0, cen[:, 0]]
        errs[side] = float((np.abs(got - want).max(axis=1) / want.max(axis=1)).max())
    return errs, rep


@pytest.mark.gl
@pytest.mark.parametrize("repeats", [1.0, 2.5, 7.0])
def test_checkerboard_is_copied_at_texel_centres(tmp_path, repeats):
    path = write_scene(tmp_path / "plane.glb", spec(repeats))
    errs, rep = _errors(path, tmp_path / "out", _opts(check=True), repeats=repeats)
    assert set(errs) == {0, 1}  # both sides
    assert max(errs.values()) <= TOL.rel_p999, errs
    # --check: the reference follows the same layout; every covered texel is aligned
    c = rep["check"]
    assert c["aligned_texels"] == sum(c["covered_texels_gpu"].values()) > 0
    assert c["aligned_rel_error_max"] <= TOL.rel_p999 and c["coverage_mismatch"] == 0
    al = rep["layout"]["texture_alignment"]
    assert al["aligned_charts"] == 2 and al["resampled_charts"] == 0, al
    # the chart is the texture's pixels the plane covers, (repeats x 64) x (repeats x 32)
    # plus the partial pixels at the offset edges, a side
    assert al["aligned_texels"] == 2 * (int(repeats * TEX) + 1) * (int(repeats * TEX / 2) + 1)
    assert rep["layout"]["capped_charts"] == 0


@pytest.mark.gl
def test_resampling_blurs_the_checkerboard(tmp_path):
    """The same bake with --no-texture-align: the texture is sampled between its texels
    (the test above would fail by far)."""
    path = write_scene(tmp_path / "plane.glb", spec(2.5))
    errs, rep = _errors(path, tmp_path / "out", _opts(align=False), repeats=2.5)
    assert min(errs.values()) > 0.1, errs
    al = rep["layout"]["texture_alignment"]
    assert al["aligned_charts"] == 0 and al["resampled_charts"] == 2, al


@pytest.mark.gl
@pytest.mark.parametrize("mapping", ["rot90", "mirror"])
def test_rotated_and_mirrored_mappings_are_aligned(tmp_path, mapping):
    """With minimisation on (the default 0.5 LSB): it never rescales a textured chart, so
    the aligned charts stay on the texture's grid."""
    path = write_scene(tmp_path / "plane.glb", spec(2.5, mapping))
    errs, rep = _errors(path, tmp_path / "out", _opts(max_error=0.5), mapping=mapping,
                        repeats=2.5)
    assert max(errs.values()) <= TOL.rel_p999, errs
    assert rep["layout"]["texture_alignment"]["aligned_charts"] == 2
    assert rep["minimisation"]["scaled_charts"] == 0


@pytest.mark.gl
def test_non_affine_mapping_falls_back_and_is_counted(tmp_path):
    path = write_scene(tmp_path / "plane.glb", spec(2.5, "nonaffine"))
    rep = bake(path, tmp_path / "out", _opts(check=True))
    al = rep["layout"]["texture_alignment"]
    assert al["aligned_charts"] == 0 and al["resampled_charts"] >= 2, al
    assert al["resampled_texels"] > 0
    on_disk = json.loads((tmp_path / "out" / "report.json").read_text())
    assert on_disk["layout"]["texture_alignment"] == al
    assert rep["check"]["rel_error_p999"] <= TOL.rel_p999


def _groups(uv0, wrap=(REPEAT, REPEAT), nx=8, ny=4, min_density=10.0, min_texels=1.0):
    pos, tri = quad_grid(nx, ny, SIZE)
    p = pos[tri].astype(np.float64)
    _, inv = weld(p.reshape(-1, 3))
    uv = uv0(p[..., 0], p[..., 1]).astype(np.float32).astype(np.float64)
    return aligned_groups(p, uv, inv.reshape(-1, 3), (TEX, TEX), wrap, min_density,
                          min_texels)


def test_tiles_repeated_side_by_side_join_by_whole_periods():
    """Every quad its own copy of the texture (uv0 in [0, 1) per quad): one group under
    REPEAT, the faces shifted by whole periods; MIRRORED_REPEAT joins only even
    shifts (every other column of tiles is the mirror image), CLAMP_TO_EDGE none."""
    def per_quad(x, y):
        u, v = x * 8, y * 8  # one tile per 0.125 m quad
        return np.stack([u - np.floor(u.min(axis=-1, keepdims=True)),
                         v - np.floor(v.min(axis=-1, keepdims=True))], -1)

    lab, px, dens = _groups(per_quad)
    assert (lab == 0).all() and dens == pytest.approx([8 * TEX])
    # one consistent map: px is (x, y) x 512 plus one constant offset
    pos, tri = quad_grid(8, 4, SIZE)
    off = px - pos[tri][..., :2] * 8 * TEX
    assert np.allclose(off, off[0, 0], atol=1e-3)
    lab, _, _ = _groups(per_quad, (MIRRORED_REPEAT, MIRRORED_REPEAT))
    assert lab.max() + 1 == 32  # no two adjacent tiles (quads) join: odd shifts
    lab, _, _ = _groups(per_quad, (CLAMP_TO_EDGE, REPEAT))
    assert lab.max() + 1 == 8  # columns join along v (REPEAT), never along u


def test_alignment_rules():
    plain = MAPPINGS["plain"]
    lab, _, dens = _groups(lambda x, y: plain(x, y) * 4.0)  # 256 px/m
    assert (lab == 0).all() and dens == pytest.approx([4 * TEX])
    # a texture coarser than the untextured density along one axis is not aligned
    lab, _, _ = _groups(lambda x, y: np.stack([x * 4.0, y * 0.1], -1), min_density=10.0)
    assert (lab == -1).all()
    # too small a patch (min_texels)
    lab, _, _ = _groups(plain, min_texels=1e6)
    assert (lab == -1).all()
    # a non-affine mapping: no two faces join; single faces (512 px) fall under the
    # default min_texels
    nonaffine = MAPPINGS["nonaffine"]
    lab, _, _ = _groups(lambda x, y: nonaffine(x, y) * 4.0, min_texels=64.0)
    assert (np.bincount(lab) == 1).all()
    lab, _, _ = _groups(lambda x, y: nonaffine(x, y) * 4.0, min_texels=1024.0)
    assert (lab == -1).all()
    # a fold: two planes meeting at a right angle with one continuous texture do not join
    pos = np.array([[[0, 0, 0], [1, 0, 0], [1, 1, 0]], [[0, 0, 0], [1, 1, 0], [0, 1, 0]],
                    [[0, 1, 0], [1, 1, 0], [1, 1, 1]], [[0, 1, 0], [1, 1, 1], [0, 1, 1]]],
                   np.float64)
    uv = np.stack([pos[..., 0], pos[..., 1] + pos[..., 2]], -1)
    _, inv = weld(pos.reshape(-1, 3))
    lab, _, _ = aligned_groups(pos, uv, inv.reshape(-1, 3), (TEX, TEX), (REPEAT, REPEAT),
                               10.0, 1.0)
    assert lab.tolist() == [0, 0, 1, 1]


def test_aligned_chart_just_over_the_page_is_split_not_capped(tmp_path):
    """An aligned chart's box starts on a whole texel: the split decision counts that
    texel (a chart 1.25 texels short of the limit but starting at half a texel used to
    be capped instead of split)."""
    from gpubake.pack import max_content_size

    limit = max_content_size(256, 4, 8)
    w = limit - 1.25
    pos, tri = quad_grid(4, 2, (1.0, 0.5))
    uv0 = np.stack([(0.5 + pos[:, 0] * w) / TEX, (0.5 + pos[:, 1] * w) / TEX], -1)
    spec = SceneSpec(meshes=[MeshSpec(pos, tri, np.full((len(pos), 3), 100.0), uv0=uv0,
                                      material=0, name="p")],
                     materials=[MaterialSpec("m", kd=0.7, texture=0, double_sided=False)],
                     textures=[TextureSpec(checker(), fmt="exr")])
    scene = load_gltf(write_scene(tmp_path / "p.glb", spec))
    ch = L.make_charts(scene, L.LayoutOptions(atlas_size=256, texel_size=0.05))
    assert ch.capped == 0 and ch.split == 1 and ch.aligned.all(), ch.warnings


def test_far_uv_offsets_do_not_merge_seams():
    """Two triangles of a quad whose texture coordinates jump by 5 pixels along their
    shared edge: not joined, 1e4 periods from the origin as at it (the tolerance follows
    the coordinates' float32 precision, after centring them by whole periods)."""
    pos = np.array([[[0, 0, 0], [1, 0, 0], [1, 1, 0]], [[0, 0, 0], [1, 1, 0], [0, 1, 0]]],
                   np.float64)
    _, inv = weld(pos.reshape(-1, 3))
    big = 1024  # 1e4 periods of a 1024-pixel texture: ~1e7 pixels from the origin
    for base in (0.0, 1e4):
        uv = pos[..., :2] * 0.25 + base
        uv[1] += 5.0 / big  # the second triangle 5 pixels off
        uv = uv.astype(np.float32).astype(np.float64)
        lab, _, _ = aligned_groups(pos, uv, inv.reshape(-1, 3), (big, big), (REPEAT, REPEAT),
                                   10.0, 1.0)
        assert lab.tolist() == [0, 1], base
        uv = (pos[..., :2] * 0.25 + base).astype(np.float32).astype(np.float64)
        lab, _, _ = aligned_groups(pos, uv, inv.reshape(-1, 3), (big, big), (REPEAT, REPEAT),
                                   10.0, 1.0)
        assert lab.tolist() == [0, 0], base  # no seam: one group, far out too


def test_gently_curved_strip_is_not_one_plane():
    """An 84-degree arc of 1 cm segments, 0.06 degrees between neighbours (each pair
    passes the edge test), with a planar projection along its first face's normal as
    TEXCOORD_0 (one affine map of that plane: the least-squares fit alone passes): not one
    group (its density would fall to ~27 px/m at the far end, below the 100 asked for);
    no group spans more than the 0.5 degrees every face keeps of its first face's
    normal."""
    n = 1400
    dth = np.radians(0.06)
    th = np.arange(n + 1) * dth
    radius = 0.01 / dth
    x, z = radius * np.sin(th), radius * (1 - np.cos(th))
    bot = np.stack([x, np.zeros_like(x), z], 1)
    top = np.stack([x, np.ones_like(x), z], 1)
    m = n + 1
    i = np.arange(n)
    tri = np.concatenate([np.stack([i, i + 1, i + 1 + m], 1), np.stack([i, i + 1 + m, i + m], 1)])
    pos = np.concatenate([bot, top])[tri]
    # projected onto the first face's plane (its edge and the in-plane normal to it)
    e1, e2 = pos[0, 1] - pos[0, 0], pos[0, 2] - pos[0, 0]
    nrm = np.cross(e1, e2)
    a1 = e1 / np.linalg.norm(e1)
    a2 = np.cross(nrm / np.linalg.norm(nrm), a1)
    rel = pos - pos[0, 0]
    uv = np.stack([rel @ a1, rel @ a2], -1) + 0.1
    lab, _, _ = aligned_groups(pos, uv, tri, (256, 256), (REPEAT, REPEAT), 100.0, 1.0)
    sizes = np.bincount(lab[lab >= 0]) if (lab >= 0).any() else np.zeros(1, int)
    assert sizes.max() <= 2 * (int(0.5 / 0.06) + 2), sizes.max()
