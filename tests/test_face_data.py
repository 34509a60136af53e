"""``layout.face_data`` against an independent construction from the scene's own arrays.

The GPU bake and the float64 reference both consume ``face_data`` (the side swap of a
back face, its reversed corner order, the whole-period shift of TEXCOORD_0), so an
error there is invisible to ``--check``. Here every face's inputs are rebuilt from the
glTF vertex arrays and index lists the scene was written from (not from the loaded
scene and not through any layout helper) and compared field by field.
"""

from __future__ import annotations

import numpy as np
import pytest

from gpubake.exchange.gltf import load_gltf
from gpubake.layout import LayoutOptions, face_data, make_charts, pack_charts, page_faces
from gpubake.reference import sample_texture
from gpubake.stages import CLAMP_TO_EDGE, MIRRORED_REPEAT, REPEAT
from gpubake.synth import MaterialSpec, MeshSpec, SceneSpec, TextureSpec, quad_grid, write_scene

PERIODS = 1e4  # TEXCOORD_0 tiled this many texture periods away from the origin


def _spec() -> SceneSpec:
    pos, tri = quad_grid(2, 2, (1.0, 1.0))
    v = np.arange(len(pos), dtype=np.float64)[:, None]
    # every corner and channel distinct, E+ and E- far apart: a swap, a lost reversal or a
    # corner taken from the wrong vertex changes the values
    e_pos = np.array([1000.0, 2000.0, 3000.0]) + 10.0 * v
    e_neg = np.array([1.0, 2.0, 3.0]) + 0.25 * v
    # 1e4 periods out in u, -1e4 in v; multiples of 1/8 (exact in float32 at 1e4), corners
    # straddling whole periods so that the faces need different shifts
    uv0 = np.stack([PERIODS + 0.375 + 1.5 * pos[:, 0], -PERIODS - 0.625 + 1.5 * pos[:, 1]], 1)
    uv1 = pos[:, :2].copy()
    mirror = np.diag([-1.0, 1.0, 1.0, 1.0])
    mirror[0, 3] = 9.0
    meshes = [
        # two-sided, sides differ (kd != ktd): back faces with their own charts
        MeshSpec(pos, tri, e_pos, e_neg=e_neg, uv0=uv0, uv1=uv1, material=0, name="rep_mir"),
        MeshSpec(pos + [2, 0, 0], tri, e_pos, e_neg=e_neg, uv0=uv0, uv1=uv1, material=1,
                 name="clamp_rep"),
        # one-sided: no back faces, E- still the transmitted side's input
        MeshSpec(pos + [4, 0, 0], tri, e_pos, e_neg=e_neg, uv0=uv0, uv1=uv1, material=2,
                 name="onesided"),
        # a mirroring node transform reverses the winding of the positive side
        MeshSpec(pos, tri, e_pos * 3, e_neg=e_neg * 3, uv0=uv0, uv1=uv1, material=0,
                 name="mirrored", matrix=mirror),
        # two-sided, equal sides: back faces share the front's texels
        MeshSpec(pos + [6, 0, 0], tri, e_pos, e_neg=e_pos, uv0=uv0, uv1=uv1, material=0,
                 name="equal"),
    ]
    tex = np.arange(4 * 4 * 3, dtype=np.float32).reshape(4, 4, 3) / 47.0
    return SceneSpec(
        meshes=meshes,
        materials=[MaterialSpec("rm", kd=0.6, ktd=0.3, texture=0, double_sided=True),
                   MaterialSpec("cr", kd=0.6, ktd=0.3, texture=1, double_sided=True),
                   MaterialSpec("one", kd=0.7, ktd=0.2, texture=0, double_sided=False)],
        textures=[TextureSpec(tex, wrap_s=REPEAT, wrap_t=MIRRORED_REPEAT, fmt="exr"),
                  TextureSpec(tex[::-1].copy(), wrap_s=CLAMP_TO_EDGE, wrap_t=REPEAT,
                              fmt="exr")])


@pytest.fixture(scope="module")
def baked_inputs(tmp_path_factory):
    spec = _spec()
    scene = load_gltf(write_scene(tmp_path_factory.mktemp("fd") / "fd.glb", spec))
    opts = LayoutOptions(texel_size=0.05, atlas_size=256)
    layout = pack_charts(scene, make_charts(scene, opts), opts)
    return spec, scene, layout, face_data(scene, layout)


def _expected(spec: SceneSpec, scene, layout):
    """Per face, from the written vertex arrays: (mesh spec, corner vertex ids in the
    face's corner order, material index)."""
    assert [m.name for m in scene.meshes] == [m.name for m in spec.meshes]
    out = []
    for f in range(layout.face_count):
        t = int(layout.face_tri[f])
        mi = int(np.searchsorted([m.first_triangle for m in scene.meshes], t, "right")) - 1
        info, ms = scene.meshes[mi], spec.meshes[mi]
        corners = np.asarray(ms.indices[t - info.first_triangle])
        if ms.matrix is not None and np.linalg.det(ms.matrix[:3, :3]) < 0:
            corners = corners[[0, 2, 1]]  # glTF: a mirroring node reverses the winding
        if layout.face_side[f]:
            corners = corners[[0, 2, 1]]  # the negative side, seen from behind
        out.append((ms, corners, ms.material))
    return out


def test_sides_and_corner_order(baked_inputs):
    spec, scene, layout, fd = baked_inputs
    side = layout.face_side.astype(bool)
    names = np.array([m.name for m in scene.meshes])[scene.mesh[layout.face_tri]]
    # back faces exactly for the two-sided meshes, one per front face
    for n in ("rep_mir", "clamp_rep", "mirrored", "equal"):
        assert side[names == n].sum() == (~side[names == n]).sum() == 8, n
    assert not side[names == "onesided"].any()
    for f, (ms, corners, mat) in enumerate(_expected(spec, scene, layout)):
        ep = np.asarray(ms.e_pos, np.float32)[corners]
        en = np.asarray(ms.e_neg, np.float32)[corners]
        shown, other = (en, ep) if side[f] else (ep, en)
        assert fd.e_front.dtype == fd.e_back.dtype == np.float32
        np.testing.assert_array_equal(fd.e_front[f], shown, err_msg=f"face {f} E shown")
        np.testing.assert_array_equal(fd.e_back[f], other, err_msg=f"face {f} E other")
        assert fd.material[f] == mat
    # a back face of a two-sided surface whose sides differ shows E- in reversed order
    f = int(np.flatnonzero(side & (names == "rep_mir"))[0])
    assert fd.e_front[f, :, 0].max() < 100 < fd.e_back[f, :, 0].min()


def test_page_xy_follows_the_corners(baked_inputs):
    """face_xy (the layout's, passed through) and the E/uv corners are the same
    vertices: per chart, page position is one affine map of the corners' TEXCOORD_1
    (the charts are scaled TEXCOORD_1 islands, back charts mirrored)."""
    spec, scene, layout, fd = baked_inputs
    np.testing.assert_array_equal(fd.xy, layout.face_xy)
    exp = _expected(spec, scene, layout)
    uv1 = np.stack([np.asarray(ms.uv1, np.float64)[c] for ms, c, _ in exp])
    for c in np.unique(layout.face_chart):
        sel = layout.face_chart == c
        src = uv1[sel].reshape(-1, 2)
        dst = fd.xy[sel].reshape(-1, 2).astype(np.float64)
        a, *_ = np.linalg.lstsq(np.c_[src, np.ones(len(src))], dst, rcond=None)
        resid = np.abs(np.c_[src, np.ones(len(src))] @ a - dst).max()
        assert resid < 1e-3, (c, resid)  # float32 page coordinates: ~1e-5 texel
        assert abs(np.linalg.det(a[:2])) > 1.0, c  # a real map, not collapsed


def test_uv0_shift_whole_periods(baked_inputs):
    """TEXCOORD_0 at 1e4 periods: shifted per face by whole periods of its own wrap
    mode (REPEAT: any integer, MIRRORED_REPEAT: an even one, CLAMP_TO_EDGE: none), down
    to within a period of the origin, the texture lookup unchanged."""
    spec, scene, layout, fd = baked_inputs
    tex = scene.textures
    checked = {REPEAT: 0, MIRRORED_REPEAT: 0, CLAMP_TO_EDGE: 0}
    w = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [1 / 3, 1 / 3, 1 / 3], [0.7, 0.2, 0.1]])
    for f, (ms, corners, mat) in enumerate(_expected(spec, scene, layout)):
        t = scene.materials[mat].texture
        if t is None:
            continue
        src = np.asarray(ms.uv0, np.float32).astype(np.float64)[corners]
        got = fd.uv0[f]
        assert got.dtype == np.float64
        shift = src - got  # exact: float32 values minus whole numbers, in float64
        assert (shift == shift[0]).all(), (f, shift)
        for k, wrap in enumerate((tex[t].wrap_s, tex[t].wrap_t)):
            s = shift[0, k]
            assert s == np.round(s), (f, k, s)
            lo = got[:, k].min()
            if wrap == REPEAT:
                assert 0 <= lo < 1, (f, k, lo)
            elif wrap == MIRRORED_REPEAT:
                assert s % 2 == 0 and 0 <= lo < 2, (f, k, s, lo)
            else:
                assert s == 0, (f, k, s)
            checked[wrap] += 1
            if wrap != CLAMP_TO_EDGE:
                assert abs(s) > PERIODS / 2  # the shift really moved it
        # what matters: the same texture values at the same points of the face
        a = sample_texture(tex[t].pixels, tex[t].wrap_s, tex[t].wrap_t, w @ src)
        b = sample_texture(tex[t].pixels, tex[t].wrap_s, tex[t].wrap_t, w @ got)
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-9)
    assert min(checked.values()) >= 8, checked


def test_page_slices(baked_inputs):
    """The per-page slices the bakes draw are the same rows as the whole-layout gather."""
    _, scene, layout, fd = baked_inputs
    seen = 0
    for p in range(layout.page_count):
        sl = page_faces(layout, p)
        part = face_data(scene, layout, sl)
        for name in ("xy", "e_front", "e_back", "uv0", "material"):
            np.testing.assert_array_equal(getattr(part, name), getattr(fd, name)[sl])
        assert (layout.face_page[sl] == p).all() and layout.face_baked[sl].all()
        seen += sl.stop - sl.start
    assert seen == int(layout.face_baked.sum())
