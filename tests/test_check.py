"""``--check`` below its relative floor: on a 15-decade page (1e-6..1e9 lux) the relative
error is floored at 1e-6 x the page's largest value, so texels under ~1e3 lux are
measured against 1e3 lux, not their own value; they are bounded absolutely as well,
against their face's own magnitude (TOL.below_floor_abs)."""

from __future__ import annotations

import numpy as np
import pytest

from gpubake.check import CheckAccumulator, face_magnitude
from gpubake.exchange.gltf import load_gltf
from gpubake.layout import LayoutOptions, face_data, make_charts, pack_charts, page_faces
from gpubake.minimise import MinimiseOptions
from gpubake.pipeline import BakeOptions, bake
from gpubake.stages import BakedPage
from gpubake.synth import MaterialSpec, MeshSpec, SceneSpec, TextureSpec, quad_grid, write_scene
from gpubake.tolerances import TOL

LAYOUT = LayoutOptions(atlas_size=256, texel_size=0.05)


def _spec() -> SceneSpec:
    pos, tri = quad_grid(2, 2, (1.0, 1.0))
    uv1 = pos[:, :2].copy()
    x = pos[:, :1]
    rgb = np.array([1.0, 0.5, 2.0])

    def mesh(e, name, dx, material=0, **kw):
        return MeshSpec(pos + [dx, 0, 0], tri, e, uv1=uv1, material=material, name=name, **kw)

    return SceneSpec(meshes=[
        mesh(1e9 * (1 + x) * rgb, "bright", 0.0),       # the page's maximum, ~5e8 lux
        mesh(1e-6 * (1 + 2 * x) * rgb, "dim", 2.0),      # 1e-6 lux: 15 decades below
        mesh(1e-3 * (1 + x) * rgb, "dim_tex", 4.0, material=1,
             uv0=np.stack([1e3 + pos[:, 0], pos[:, 1]], 1)),
        mesh(10.0 ** (3 * x - 3) * rgb, "span", 6.0),   # 1e-3..1 lux across the quad
    ], materials=[MaterialSpec("w", kd=0.8, double_sided=False),
                  MaterialSpec("t", kd=0.5, texture=0, double_sided=False)],
        textures=[TextureSpec(np.linspace(0.1, 4.0, 8 * 8 * 3, dtype=np.float32)
                              .reshape(8, 8, 3), fmt="exr")])


@pytest.fixture(scope="module")
def page(tmp_path_factory):
    """The scene's one page baked by the reference, as a stand-in for the GPU page."""
    from gpubake import reference

    path = write_scene(tmp_path_factory.mktemp("chk") / "decades.glb", _spec())
    scene = load_gltf(path)
    layout = pack_charts(scene, make_charts(scene, LAYOUT), LAYOUT)
    assert layout.page_count == 1
    sl = page_faces(layout, 0)
    faces = face_data(scene, layout, sl)
    size = tuple(int(v) for v in layout.page_sizes[0])
    L, covered, owner, _ = reference.bake_page(
        faces.xy, faces.e_front, faces.e_back, faces.uv0, faces.material, scene.materials,
        scene.textures, *size)
    return path, scene, layout, sl, faces, size, L, covered, owner


def _check(page, lum) -> dict:
    _, scene, layout, sl, faces, size, _, covered, owner = page
    acc = CheckAccumulator(scene, layout)
    own = np.where(covered, owner + sl.start, -1).astype(np.int32)
    acc.add(0, size, faces, sl.start, BakedPage(0, lum.astype(np.float32), covered, own))
    return acc.result()


def test_face_magnitude_bounds_the_page(page):
    _, scene, _, _, faces, _, L, covered, owner = page
    fm = face_magnitude(faces, scene.materials, scene.textures)
    texel = np.abs(L[covered]).max(axis=1)
    bound = fm[owner[covered]]
    assert (texel <= bound * (1 + 1e-12)).all()
    assert (texel >= 0.1 * bound).mean() > 0.5  # and a tight one on smooth faces
    assert fm.max() > 1e8 and fm.min() < 1e-5  # 15 decades on one page


def test_below_floor_texels_are_checked(page):
    """The float32 GPU page within the bounds; a dim face off by 100% is invisible to
    the floored relative error but not to the absolute bound."""
    _, scene, layout, sl, _, _, L, covered, owner = page
    c = _check(page, L)
    names = np.array([m.name for m in scene.meshes])
    mesh_of = np.full(covered.shape, "", object)
    mesh_of[covered] = names[scene.mesh[layout.face_tri[owner[covered] + sl.start]]]
    dim = covered & np.isin(mesh_of, ["dim", "dim_tex", "span"])
    assert c["below_floor_texels"] == dim.sum() > 1000
    assert c["below_floor_over_bound"] == 0 and c["abs_error_below_floor_ratio_max"] <= 1, c
    assert c["rel_error_max"] <= TOL.rel_max

    # (face, factor, fraction of its texels caught): "span" is bounded by its own
    # brightest corner, 1e3 times its dimmest texels
    for name, factor, frac in (("dim", 2.0, 1.0), ("dim_tex", 1.01, 0.9),
                               ("span", 1.01, 0.5)):
        bad = L.copy()
        bad[covered & (mesh_of == name)] *= factor
        c = _check(page, bad)
        # the floored relative error does not see it...
        assert c["rel_error_max"] <= TOL.rel_p999, (name, c["rel_error_max"])
        # ...the absolute bound does, on that face's texels
        assert c["below_floor_over_bound"] >= frac * (mesh_of == name).sum(), (name, c)
        assert c["abs_error_below_floor_ratio_max"] > 1, name
        w = c["below_floor_worst_texel"]
        assert mesh_of[w["y"], w["x"]] == name
    bad = L.copy()
    y, x = np.argwhere(covered & (mesh_of == "dim"))[0]
    bad[y, x, 1] = np.nan
    assert _check(page, bad)["below_floor_over_bound"] == 1  # a NaN is never within


@pytest.mark.gl
def test_gpu_below_floor_within_bound(page, tmp_path):
    """The GPU bake of the 15-decade page through the pipeline, --check (full density:
    minimised, the dim faces would be 4 x 4 blocks)."""
    path = page[0]
    rep = bake(path, tmp_path / "out", BakeOptions(layout=LAYOUT, check=True, quiet=True,
                                                   minimise=MinimiseOptions(max_error=0)))
    c = rep["check"]
    assert c["below_floor_texels"] > 1000
    assert c["below_floor_over_bound"] == 0, c["below_floor_worst_texel"]
    assert c["abs_error_below_floor_ratio_max"] <= 1.0, c["below_floor_worst_texel"]
    assert c["rel_error_max"] <= TOL.rel_max and c["coverage_mismatch"] == 0
    assert c["tolerances"]["below_floor_abs"] == TOL.below_floor_abs
