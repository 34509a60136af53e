"""The GPU bake (GLSL on llvmpipe, float32) against the float64 NumPy reference."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from gpubake import reference
from gpubake.check import relative_error
from gpubake.gl.bake import GLBaker
from gpubake.stages import (
    CLAMP_TO_EDGE,
    MIRRORED_REPEAT,
    REPEAT,
    FaceData,
    Material,
    Texture,
    draw_groups,
)
from gpubake.tolerances import TOL
from tests.helpers.audit import coverage_audit
from tests.helpers.generators import random_triangles

pytestmark = pytest.mark.gl


def field(xy, phase):
    """A smooth illuminance field sampled at the corners, as a lighting simulator gives:
    a sliver's corners carry nearly equal values, as they do in real scenes."""
    x, y = xy[..., 0].astype(np.float64), xy[..., 1].astype(np.float64)
    ch = [1.0 + 0.6 * np.sin(x / 7.0 + phase + k) * np.cos(y / 5.0 - k) for k in range(3)]
    return np.stack(ch, axis=-1)


def smooth_texture(rng, h, w):
    """A texture like a photograph: smooth content plus 5 % pixel noise."""
    yy, xx = np.mgrid[0:h, 0:w]
    base = [0.5 + 0.3 * np.sin(xx / 3.0 + k) * np.cos(yy / 4.0 + 2 * k) for k in range(3)]
    px = np.stack(base, axis=-1) + rng.uniform(-0.05, 0.05, (h, w, 3))
    return np.clip(px, 0, 1).astype(np.float32)


def _faces(xy, rng, e_scale=100.0, mat=None, uv_scale=1.0, uv_offset=0.0):
    f = xy.shape[0]
    return FaceData(
        xy=xy.astype(np.float32),
        e_front=(field(xy, 0.0) * e_scale).astype(np.float32),
        e_back=(field(xy, 1.3) * e_scale).astype(np.float32),
        uv0=rng.uniform(0, 1, (f, 3, 2)) * uv_scale + uv_offset,
        material=np.zeros(f, np.int32) if mat is None else mat)


@dataclass(frozen=True)
class Ref:
    """The reference bake of a page, with what the owner check needs."""

    faces: FaceData
    materials: list
    textures: list
    raster: reference.Raster
    L: np.ndarray
    covered: np.ndarray
    owner: np.ndarray
    area: np.ndarray


def _reference(faces, materials, textures, size):
    raster = reference.rasterize(faces.xy, *size)
    L, covered, owner, area = reference.bake_page(
        faces.xy, faces.e_front, faces.e_back, faces.uv0, faces.material, materials, textures,
        *size, raster=raster)
    return Ref(faces, materials, textures, raster, L, covered, owner, area)


def _compare(gl_session, faces, materials, textures, size):
    baker = GLBaker(gl_session, materials, textures)
    page = baker.bake_page(0, size, faces)
    return page, _reference(faces, materials, textures, size)


def _rel(gpu, ref, mask):
    return relative_error(gpu, ref)[mask]


def _owner_check(page, ref):
    """Assert that the GPU's owner is the reference's on every texel both cover, but
    for near-ties (the two faces' distances differ, by at most TOL.owner_dist_gap) and
    coverage ties (the reference's owner grazes the texel, area < TOL.tie_area: then
    the GPU's must be the nearest of the faces that surely cover it), which are
    counted. Returns the reference luminance and owner area *of the GPU's owner* (the
    reference's values but on those texels) and the mask of texels both cover."""
    h, w = ref.owner.shape
    audit = coverage_audit(ref.faces.xy, w, h, page.owner, ref=ref.raster,
                           owner_gap=TOL.owner_dist_gap, tie_area=TOL.tie_area)
    both = page.covered & ref.covered
    n_mm = audit["owner_mismatch"]
    print(f"owners: {int(both.sum())} texels compared, {n_mm} mismatches "
          f"({audit['owner_mismatch_coverage_tie']} coverage ties, max distance gap "
          f"{audit['owner_mismatch_max_dist_gap']:.3g})")
    gaps = audit["owner_mismatch_gaps"]
    assert audit["owner_mismatch_over_gap"] == 0, (
        f"{audit['owner_mismatch_over_gap']} of {int(both.sum())} texels owned by another "
        f"face than the reference's: {n_mm} mismatches, {int((gaps == 0).sum())} exact ties "
        f"not won by the lowest face index, {int((np.abs(gaps) > TOL.owner_dist_gap).sum())} "
        f"with a distance gap > {TOL.owner_dist_gap} (max {gaps.max():.3g}), "
        f"{audit['owner_mismatch_noncovering']} by a face of area 0; e.g. (ix, iy) "
        f"{audit['owner_mismatch_texels'][:5].tolist()}")
    L, area = ref.L, ref.area
    if n_mm:
        ix, iy = audit["owner_mismatch_texels"].T
        f = page.owner[iy, ix]
        fd = ref.faces
        L, area = L.copy(), area.copy()
        L[iy, ix] = reference.luminance(audit["owner_mismatch_bary"], fd.e_front[f],
                                        fd.e_back[f], fd.uv0[f], fd.material[f],
                                        ref.materials, ref.textures)
        area[iy, ix] = audit["owner_mismatch_area"]
    return L, area, both


def _assert_close(page, ref):
    covered = ref.covered
    mism = page.covered != covered
    n = max(int(covered.sum()), 1)
    assert mism.sum() <= TOL.coverage_mismatch_fraction * n + 0, (
        f"{mism.sum()} coverage mismatches of {n}")
    if mism.any():
        # only ties: texels whose exact intersection area is below tie_area
        assert np.all(ref.area[mism & covered] < TOL.tie_area)
    # every texel both cover is compared, with the GPU's owner (checked first)
    L, area, both = _owner_check(page, ref)
    # texels whose square the owner touches with area < tie_area are ties of the
    # coverage rule (a sliver grazing the square): where the nearest point is
    # ambiguous to float32, two edges' candidates differ by the field's chord error
    ties = area < TOL.tie_area
    tie_rel = _rel(page.luminance, L, both & ties)
    assert tie_rel.size == 0 or tie_rel.max() <= TOL.tie_rel_max, tie_rel.max()
    rel = _rel(page.luminance, L, both & ~ties)
    if rel.size:
        assert np.percentile(rel, 99.9) <= TOL.rel_p999, np.percentile(rel, 99.9)
        assert rel.max() <= TOL.rel_max, rel.max()


def test_random_triangles_all_kinds(gl_session):
    rng = np.random.default_rng(7)
    xy = random_triangles(rng, 3000, 256, 256)
    faces = _faces(xy, rng)
    mats = [Material("m", color=(0.9, 0.7, 0.5), kd=0.8, ktd=0.3, self_luminance=(1, 2, 3))]
    page, ref = _compare(gl_session, faces, mats, [], (256, 256))
    _assert_close(page, ref)
    audit = coverage_audit(faces.xy, 256, 256, page.owner, ref=ref.raster)
    assert audit["missed_over_threshold"] == 0, audit
    assert audit["extra"] == 0, audit


def test_random_vertex_values_on_well_shaped_triangles(gl_session):
    """Independent random values at every corner (no smooth field) on non-sliver triangles."""
    rng = np.random.default_rng(8)
    xy = random_triangles(rng, 1500, 128, 128, kinds=("normal", "large", "edge"))
    f = xy.shape[0]
    faces = FaceData(xy.astype(np.float32),
                     rng.uniform(0, 100, (f, 3, 3)).astype(np.float32),
                     rng.uniform(0, 100, (f, 3, 3)).astype(np.float32),
                     np.zeros((f, 3, 2)), np.zeros(f, np.int32))
    mats = [Material("m", kd=0.6, ktd=0.4)]
    _assert_close(*_compare(gl_session, faces, mats, [], (128, 128)))


@pytest.mark.parametrize("wrap", [REPEAT, CLAMP_TO_EDGE, MIRRORED_REPEAT,
                                  (REPEAT, MIRRORED_REPEAT), (CLAMP_TO_EDGE, REPEAT)])
def test_textured_tiled_uv(gl_session, wrap):
    """uv0 up to 1e4 (tiled textures): the per-face integer shift keeps float32 exact.
    Mixed (s, t) modes: each axis gets its own mode compiled in (WRAP_S, WRAP_T)."""
    from gpubake.layout import uv0_offset

    rng = np.random.default_rng(3)
    xy = random_triangles(rng, 800, 128, 128, kinds=("normal", "sliver", "subtexel"))
    # uv0 an affine image of the page position, as on real surfaces (a sliver in the
    # lightmap is a sliver in uv0 too), tiled up to 1e4 periods away from the origin
    rot = rng.normal(size=(800, 2, 2)) * 0.05
    raw = np.einsum("fij,fkj->fki", rot, xy.astype(np.float64))
    raw = raw + rng.integers(0, 10_000, (800, 1, 2))
    wrap_s, wrap_t = wrap if isinstance(wrap, tuple) else (wrap, wrap)
    uv = raw - uv0_offset(raw, np.full(800, wrap_s), np.full(800, wrap_t))
    tex = Texture("t", smooth_texture(rng, 17, 23), wrap_s, wrap_t)
    faces = _faces(xy, rng)
    faces = FaceData(faces.xy, faces.e_front, faces.e_back, uv, faces.material)
    mats = [Material("m", kd=0.7, texture=0, self_luminance=(5, 5, 5))]
    _assert_close(*_compare(gl_session, faces, mats, [tex], (128, 128)))


@pytest.mark.parametrize("wrap", [REPEAT, CLAMP_TO_EDGE, MIRRORED_REPEAT])
def test_textured_far_uv_no_int_overflow(gl_session, wrap):
    """Texture coordinates ~1e6 periods out (not recentred, as GLBaker may be called
    directly): 1e6 x 4096 pixels is past int32; the base moved by whole periods (or
    clipped under CLAMP) keeps every index right."""
    rng = np.random.default_rng(13)
    xy = random_triangles(rng, 300, 64, 64, kinds=("normal", "large"))
    rot = rng.normal(size=(300, 2, 2)) * 0.01
    raw = np.einsum("fij,fkj->fki", rot, xy.astype(np.float64))
    # whole periods far out on both sides (even ones, so MIRRORED_REPEAT keeps its lookups)
    raw = raw + 2.0 * rng.integers(-600_000, 600_000, (300, 1, 2))
    tex = Texture("t", smooth_texture(rng, 4096, 3), wrap, wrap)
    faces = _faces(xy, rng)
    faces = FaceData(faces.xy, faces.e_front, faces.e_back, raw, faces.material)
    mats = [Material("m", kd=0.7, texture=0)]
    _assert_close(*_compare(gl_session, faces, mats, [tex], (64, 64)))


@pytest.mark.parametrize("wrap", [REPEAT, CLAMP_TO_EDGE, MIRRORED_REPEAT])
def test_textured_faces_spanning_millions_of_pixels(gl_session, wrap, monkeypatch):
    """Faces spanning ~6e6 pixels of a 16-pixel texture (indices past 2^22 within a face):
    the draw takes the FAR_TEXCOORDS variant (the double quotient) and matches the
    reference; a draw of ordinary faces does not compile it."""
    from gpubake.gl.bake import far_texcoords, texture_pixel_coords

    rng = np.random.default_rng(21)
    xy = random_triangles(rng, 200, 64, 64, kinds=("normal", "large"))
    faces = _faces(xy, rng)
    uv = faces.uv0 * 4e5 - 2e5  # +-3.2e6 pixels around 0: negative indices under CLAMP
    tex = Texture("t", smooth_texture(rng, 16, 3), wrap, wrap)
    assert far_texcoords(*texture_pixel_coords(uv, (16, 16), (wrap, wrap)))
    assert not far_texcoords(*texture_pixel_coords(faces.uv0, (16, 16), (wrap, wrap)))
    faces = FaceData(faces.xy, faces.e_front, faces.e_back, uv, faces.material)
    mats = [Material("m", kd=0.7, texture=0)]
    asked = []
    program = type(gl_session).program

    def spy(self, vertex, fragment, geometry=None, defines=None):
        asked.append(dict(defines or {}))
        return program(self, vertex, fragment, geometry, defines)

    monkeypatch.setattr(type(gl_session), "program", spy)
    _assert_close(*_compare(gl_session, faces, mats, [tex], (64, 64)))
    assert [d.get("FAR_TEXCOORDS") for d in asked] == [True]


def test_far_texcoords_bound():
    """far_texcoords: false while every index floor(x) + base (+ 1, and a rounding step
    either way) stays below 2^22 in magnitude, true from there on."""
    from gpubake.gl.bake import FAR_INDEX, far_texcoords

    local = np.zeros((2, 3, 2))
    local[0, 1, 0] = 100.0
    base = np.array([[FAR_INDEX - 103, 0], [-5, 7]], np.int32)
    assert not far_texcoords(local, base)  # 2^22 - 103 + 100 + 2 < 2^22
    assert far_texcoords(local, base + np.array([[1, 0], [0, 0]], np.int32))
    assert far_texcoords(local, np.array([[0, 0], [-(FAR_INDEX - 2), 0]], np.int32))
    assert not far_texcoords(local[:0], base[:0])


def test_texture_pixel_coords_bases_are_reduced():
    """The per-face base: in [0, n) under REPEAT, [0, 2n) under MIRRORED_REPEAT, clipped
    under CLAMP_TO_EDGE; the local part is the same whatever the mode."""
    from gpubake.gl.bake import texture_pixel_coords

    rng = np.random.default_rng(2)
    uv = rng.uniform(-1e5, 1e5, (50, 1, 2)) + rng.uniform(0, 0.3, (50, 3, 2))
    size = (37, 16)
    loc_r, base_r = texture_pixel_coords(uv, size, (REPEAT, MIRRORED_REPEAT))
    assert (base_r[:, 0] >= 0).all() and (base_r[:, 0] < 37).all()
    assert (base_r[:, 1] >= 0).all() and (base_r[:, 1] < 32).all()
    x = uv * np.asarray(size, np.float64) - 0.5
    full = np.floor(x.min(axis=1))
    assert (np.mod(full[:, 0] - base_r[:, 0], 37) == 0).all()
    assert (np.mod(full[:, 1] - base_r[:, 1], 32) == 0).all()
    loc_c, base_c = texture_pixel_coords(uv, size, (CLAMP_TO_EDGE, CLAMP_TO_EDGE))
    np.testing.assert_array_equal(loc_c, loc_r)
    span = np.ceil(loc_c.max(axis=1))
    assert (base_c >= -(span + 2)).all() and (base_c <= np.asarray(size) + 1).all()
    inside = (full >= -(span + 2)) & (full <= np.asarray(size) + 1)
    np.testing.assert_array_equal(base_c[inside], full[inside])


def test_texture_pixel_coords_clamp_keeps_wide_faces():
    """CLAMP_TO_EDGE: moving a face's base never changes a clamped index, also for a
    face spanning more than 2^30 pixels (the clip's floor is int32's, not 2^30)."""
    from gpubake.gl.bake import texture_pixel_coords

    size = (64, 32)
    # x from about -1.5e9 to +40 pixels (and a narrow far-out face, and one inside)
    uv = np.array([[[-1.5e9 / 64, 0.1], [40 / 64, 0.2], [0.3, 0.9]],
                   [[-4e8, -4e8], [-4e8 + 0.1, -4e8], [-4e8, -4e8 + 0.1]],
                   [[0.2, 0.2], [0.7, 0.3], [0.4, 0.8]]])
    loc, base = texture_pixel_coords(uv, size, (CLAMP_TO_EDGE, CLAMP_TO_EDGE))
    x = uv * np.asarray(size, np.float64) - 0.5
    n = np.asarray(size) - 1
    for t in np.linspace(0.0, 1.0, 7):  # along each edge, both ends included
        pts = x + t * (np.roll(x, -1, axis=1) - x)
        got = np.clip(base[:, None, :].astype(np.int64)
                      + np.floor(pts - (x - loc)).astype(np.int64), 0, n)
        np.testing.assert_array_equal(got, np.clip(np.floor(pts).astype(np.int64), 0, n))


def test_illuminance_range_1e_6_to_1e9(gl_session):
    rng = np.random.default_rng(11)
    xy = random_triangles(rng, 1000, 128, 128)
    faces = _faces(xy, rng)
    # each face at its own magnitude between 1e-6 and 1e9 lux, varying by 2x over the face
    # (float32 keeps 24 bits relative to a face's own range, not across faces)
    mag = 10.0 ** rng.uniform(-6, 9, (1000, 1, 1))
    ef = faces.e_front / 100 * mag
    eb = faces.e_back / 100 * mag
    faces = FaceData(faces.xy, ef.astype(np.float32), eb.astype(np.float32), faces.uv0,
                     faces.material)
    mats = [Material("m", kd=1.0, ktd=1.0)]
    page, ref = _compare(gl_session, faces, mats, [], (128, 128))
    assert np.isfinite(page.luminance).all() and (page.luminance >= 0).all()
    L, _, both = _owner_check(page, ref)
    # per-face relative error: relative to each texel's own value (faces don't mix)
    rel = (np.abs(page.luminance - L) / np.maximum(L, 1e-300)).max(axis=2)[both & (L.max(2) > 0)]
    assert np.percentile(rel, 99.9) <= TOL.rel_p999 and rel.max() <= TOL.rel_max


def test_variants_and_multiple_materials(gl_session):
    """Faces of 4 material variants drawn in one page: one draw call per variant."""
    rng = np.random.default_rng(5)
    xy = random_triangles(rng, 1200, 128, 128, kinds=("normal", "large"))
    mat = np.sort(rng.integers(0, 4, 1200)).astype(np.int32)
    faces = _faces(xy, rng, mat=mat)
    tex = Texture("t", smooth_texture(rng, 8, 8))
    mats = [Material("plain", kd=0.5), Material("trans", kd=0.3, ktd=0.6),
            Material("emit", self_luminance=(100, 50, 10)),
            Material("tex", texture=0, ktd=0.2, self_luminance=(1, 1, 1))]
    baker = GLBaker(gl_session, mats, [tex])
    page = baker.bake_page(0, (128, 128), faces)
    assert baker.draw_calls == 4
    _assert_close(page, _reference(faces, mats, [tex], (128, 128)))


def test_analytic_triangle(gl_session):
    """Hand-computed case: a right triangle with known corner illuminance and a constant
    texture; each texel is the exact linear function at its centre (or at the nearest
    point of the triangle for boundary texels)."""
    xy = np.array([[[2.0, 2.0], [18.0, 2.0], [2.0, 18.0]]], np.float32)
    e = np.array([[[0, 0, 0], [160, 160, 160], [0, 320, 0]]], np.float32)
    faces = FaceData(xy, e, np.zeros_like(e), np.zeros((1, 3, 2), np.float32),
                     np.zeros(1, np.int32))
    tex = Texture("grey", np.full((2, 2, 3), 0.5, np.float32))
    mats = [Material("m", color=(1.0, 1.0, 1.0), kd=np.pi, texture=0)]
    page = GLBaker(gl_session, mats, [tex]).bake_page(0, (20, 20), faces)
    # L = 0.5 * pi * E / pi = 0.5 * E; E(x, y) = 10 (x - 2) [R], 20 (y - 2) [G] inside
    for j in range(20):
        for i in range(20):
            cx, cy = i + 0.5, j + 0.5
            touches = (i + 1 > 2 and j + 1 > 2 and i < 18 and j < 18 and
                       (i + j) < 20)  # the square's min corner is below the hypotenuse
            assert page.covered[j, i] == touches, (i, j)
            if not touches:
                continue
            # nearest point of the triangle to the centre
            px, py = min(max(cx, 2), 18), min(max(cy, 2), 18)
            if px + py > 20:  # project onto the hypotenuse x + y = 20
                d = (px + py - 20) / 2
                px, py = px - d, py - d
                px, py = min(max(px, 2), 18), min(max(py, 2), 18)
            b, c = (px - 2) / 16, (py - 2) / 16
            want = 0.5 * np.array([160 * b, 160 * b + 320 * c, 160 * b])
            np.testing.assert_allclose(page.luminance[j, i], want, rtol=1e-5, atol=1e-4)


def test_one_draw_call_per_variant_and_texture(gl_session):
    """Six materials, two variants and one texture: three draw calls, each material's
    own parameters still applied."""
    rng = np.random.default_rng(9)
    xy = random_triangles(rng, 600, 64, 64, kinds=("normal",))
    mat = np.sort(rng.integers(0, 6, 600)).astype(np.int32)
    faces = _faces(xy, rng, mat=mat)
    tex = Texture("t", smooth_texture(rng, 8, 8))
    mats = [Material("a", kd=0.1), Material("b", kd=0.9, color=(1, 0, 0)),
            Material("c", kd=0.5, ktd=0.5), Material("d", kd=0.2, ktd=0.1),
            Material("e", texture=0, kd=0.3), Material("f", texture=0, kd=0.6)]
    order = np.argsort(draw_groups(mats)[mat], kind="stable")
    faces = FaceData(*(getattr(faces, k)[order] for k in ("xy", "e_front", "e_back", "uv0",
                                                           "material")))
    baker = GLBaker(gl_session, mats, [tex])
    page = baker.bake_page(0, (64, 64), faces)
    assert baker.draw_calls == 3
    _assert_close(page, _reference(faces, mats, [tex], (64, 64)))


def _tie_pages():
    """One-texel pages (centre (0.5, 0.5)) of two faces, face 0 drawn first, each
    covering the texel with positive area, at distances that tie exactly or nearly:

    * "inside": both contain the centre (on their shared diagonal) -> distance 0 each;
    * "corner": the centre outside both, nearest to their shared corner (0.7, 0.7);
    * "gap k": face 0's edge at x = 0.2 + k ulp, face 1's at x = 0.8, both vertical:
      face 0 is farther by -k * 1.5e-8 texel (k < 0), nearer (k > 0), level (k = 0);
    * "grazing": face 1, a sliver 3e-8 texel^2 of which lies in the square, is the
      nearest (3e-7) but a coverage tie: float32 does not see it there, face 0 wins.
    Returns [(name, xy (2, 3, 2) float32, owner both must pick or None: either within
    the tolerances)]."""
    diag = [[[0, 0], [1, 0], [1, 1]], [[0, 0], [1, 1], [0, 1]]]
    corner = [[[0.7, 0.7], [1.0, 0.8], [0.95, 1.0]], [[0.7, 0.7], [0.9, 1.0], [0.7, 1.0]]]
    out = []
    for name, t in (("inside", diag), ("corner", corner)):
        t = np.array(t, np.float32)
        out += [(name, t, 0), (name + " swapped", t[::-1].copy(), 0)]
    xb = np.float32(0.8)
    xa0 = np.float32(1.0) - xb  # exact: 0.5 - xa0 == xb - 0.5
    for k in (-12, -8, -4, -3, -2, -1, 0, 1, 2):
        xa = xa0 + np.float32(k) * np.spacing(xa0)
        t = np.array([[[0.0, 0.5], [xa, 0.0], [xa, 1.0]], [[1.0, 0.5], [xb, 1.0], [xb, 0.0]]],
                     np.float32)
        gap = (0.5 - np.float64(xa)) - (np.float64(xb) - 0.5)
        out.append((f"gap {k}", t, None if 0 < gap <= TOL.owner_dist_gap else int(gap > 0)))
    graze = [[[-1.0, -2.248369216918945], [38.33157730102539, 9.842424392700195],
              [15.61562156677246, 23.59697723388672]],
             [[1.0000009536743164, 1.0], [0.0, 0.0],
              [-1.0132789611816406e-06, -9.5367431640625e-07]]]
    out.append(("grazing", np.array(graze, np.float32), None))
    return out


def test_exact_and_near_ties_of_ownership(gl_session):
    """Exact ties (equal distances, 0 inside) go to the first drawn face in both paths;
    distances closer than the 24-bit depth resolves may go either way, and so may a
    face that only grazes the texel (counted, within TOL); every other pair goes to the
    nearer face."""
    rng = np.random.default_rng(12)
    mats = [Material("m", kd=0.5, ktd=0.5)]
    baker = GLBaker(gl_session, mats, [])
    differ = []
    for name, xy, want in _tie_pages():
        faces = _faces(xy, rng)
        page = baker.bake_page(0, (1, 1), faces)
        ref = _reference(faces, mats, [], (1, 1))
        assert page.covered[0, 0] and ref.covered[0, 0], name
        if want is not None:
            assert page.owner[0, 0] == ref.owner[0, 0] == want, name
        if page.owner[0, 0] != ref.owner[0, 0]:
            differ.append(name)
        _assert_close(page, ref)  # owners differ only as tolerated, luminance of the GPU's
    print(f"owners differ, as tolerated, on {differ}")
