"""Numerical stress through the real pipeline (``gpubake.pipeline.bake``), in CI.

Every case bakes a small synthetic scene with ``--check --hdr`` on small atlases and
asserts, on what was written:

* no NaN/Inf anywhere: the float pages (``atlas_NNN.exr`` read back with
  OpenImageIO, RGB and coverage alpha), the 8-bit pages, ``report.json`` (parsed
  strictly: a NaN/Infinity literal is an error);
* the bake-correctness bounds of the ``check`` block (GPU vs the float64 reference,
  :data:`gpubake.tolerances.TOL`): coverage mismatches only on ties (exact
  intersection area below ``TOL.tie_area``) and at most
  ``TOL.coverage_mismatch_fraction`` of the covered texels (at least one allowed on
  the tiny pages here), relative error p99.9 and max, rule ties bounded apart;
* or, for input outside the format, a clear :class:`gpubake.errors.GpubakeError`
  with the documented exit code and no output folder left.

Cases: illuminance 1e-6..1e9 lux (property-based and targeted), kd and ktd at 0
and 1, slivers of aspect 1e6, sub-texel and zero-area triangles, TEXCOORD_0 up to
1e4 with every wrap mode, world coordinates offset by 1e6 m (node translation and
raw float32 vertices), a mesh with more than 65,536 vertices (32-bit indices), a
page with a single covered texel, a scene where every value is 0.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gpubake.errors import GpubakeError, SceneDataError
from gpubake.layout import LayoutOptions
from gpubake.pipeline import BakeOptions, bake
from gpubake.synth import MaterialSpec, MeshSpec, SceneSpec, TextureSpec, quad_grid, write_scene
from gpubake.tolerances import TOL
from tests.helpers.images import read_pixels

pytestmark = pytest.mark.gl


CLAMP, MIRROR, REPEAT = 33071, 33648, 10497


# ---------------------------------------------------------------- helpers
#: report.json entries known to be written as a non-finite JSON literal (invalid JSON):
#: ``log_mean`` of a scene whose every covered texel is black is -inf and json.dumps
#: writes ``-Infinity`` (see test_report_json_strict_when_everything_is_black).
KNOWN_NONFINITE = {"color.statistics.log_mean"}


def _nonfinite_paths(obj, path="") -> set[str]:
    if isinstance(obj, float):
        return set() if math.isfinite(obj) else {path}
    if isinstance(obj, dict):
        return set().union(*(_nonfinite_paths(v, f"{path}.{k}" if path else k)
                             for k, v in obj.items())) if obj else set()
    if isinstance(obj, list):
        return set().union(*(_nonfinite_paths(v, path) for v in obj)) if obj else set()
    return set()


def check_outputs(out: Path, rep: dict) -> dict:
    """Everything written is finite; the check block holds the bounds. Returns it."""
    on_disk = json.loads((out / "report.json").read_text())
    assert _nonfinite_paths(on_disk) <= KNOWN_NONFINITE, _nonfinite_paths(on_disk)
    assert on_disk["atlases"]["count"] == rep["atlases"]["count"] >= 1
    for name in rep["atlases"]["hdr_files"]:
        px = read_pixels(out / name)
        assert px.shape[2] == 4
        assert np.isfinite(px).all(), f"{name}: non-finite texels"
        assert set(np.unique(px[:, :, 3])) <= {0.0, 1.0}
        assert (px[:, :, :3] >= 0).all()
    for name in rep["atlases"]["files"]:
        px = read_pixels(out / name)
        assert np.isfinite(px).all() and px.min() >= 0 and px.max() <= 1
    assert any(out.glob("*.wrl"))
    c = rep["check"]
    n = c["covered_texels_reference"]["front"] + c["covered_texels_reference"]["back"]
    assert c["coverage_mismatch_max_area"] < TOL.tie_area, c
    assert c["coverage_mismatch"] <= max(1.0, TOL.coverage_mismatch_fraction * n), c
    assert c["rel_error_p999"] <= TOL.rel_p999, c
    assert c["rel_error_max"] <= TOL.rel_max, c
    assert c["tie_texels"] <= max(8.0, 1e-3 * n), c  # adversarial slivers: a few ties
    assert c["tie_rel_error_max"] <= TOL.tie_rel_max, c
    assert c["below_floor_over_bound"] == 0, c  # texels under the relative floor, absolutely
    return c


def run(tmp: Path, spec: SceneSpec, name: str = "s", atlas: int = 256, texel: float = 0.05,
        **kw) -> tuple[Path, dict]:
    path = write_scene(tmp / f"{name}.glb", spec)
    out = tmp / f"{name}_out"
    opts = BakeOptions(layout=LayoutOptions(atlas_size=atlas, texel_size=texel, **kw),
                       hdr=True, check=True, quiet=True)
    rep = bake(path, out, opts)
    return out, rep


def quad(size=1.0, origin=(0.0, 0.0, 0.0), n=1):
    pos, tri = quad_grid(n, n, (size, size), origin)
    uv1 = (pos[:, :2] - np.asarray(origin[:2])) / size
    return pos, tri, uv1


def lit_quad(e, e_neg=None, material=0, size=1.0, origin=(0.0, 0.0, 0.0), n=1, name="q",
             uv0=None, **kw) -> MeshSpec:
    pos, tri, uv1 = quad(size, origin, n)
    ev = np.broadcast_to(np.asarray(e, float), pos.shape).copy() if np.ndim(e) <= 1 else e
    en = None
    if e_neg is not None:
        en = np.broadcast_to(np.asarray(e_neg, float), pos.shape).copy() if np.ndim(
            e_neg) <= 1 else e_neg
    return MeshSpec(pos, tri, ev, e_neg=en, uv1=uv1, uv0=uv0, material=material, name=name,
                    normals=np.tile([0.0, 0.0, 1.0], (pos.shape[0], 1)), **kw)


# ---------------------------------------------------------------- property-based
@st.composite
def random_scene(draw):
    """A few quads (random grid, size, offset up to 1e6 m) with log-uniform illuminance
    in 1e-6..1e9 lux (zeros mixed in), kd/ktd from {0, random, 1}, optional tiled
    texture (offset up to 1e4 periods, every wrap mode)."""
    rng = np.random.default_rng(draw(st.integers(0, 2**31 - 1)))
    nmesh = draw(st.integers(1, 3))
    unit = st.sampled_from([0.0, 1.0, None])
    mats, meshes, textures = [], [], []
    for i in range(nmesh):
        kd, ktd = draw(unit), draw(unit)
        kd = float(rng.uniform()) if kd is None else kd
        ktd = float(rng.uniform()) if ktd is None else ktd
        textured = draw(st.booleans())
        if textured:
            # moderate contrast (64..255); high-contrast textures exceed the bound, see
            # test_textured_face_spanning_many_texture_pixels
            textures.append(TextureSpec(rng.integers(64, 256, (8, 8, 3)).astype(np.uint8),
                                        draw(st.sampled_from([REPEAT, CLAMP, MIRROR])),
                                        draw(st.sampled_from([REPEAT, CLAMP, MIRROR]))))
        mats.append(MaterialSpec(f"m{i}", color=tuple(rng.uniform(0, 1, 3)), kd=kd, ktd=ktd,
                                 texture=len(textures) - 1 if textured else None))
        n = draw(st.integers(1, 6))
        size = 10.0 ** draw(st.floats(-1.5, 0.5))
        off = 10.0 ** draw(st.floats(0, 6)) * draw(st.sampled_from([0.0, 1.0]))
        pos, tri, uv1 = quad(size, (off, -off, 0.5 * i), n)
        pos[:, :2] += rng.uniform(-0.2, 0.2, (pos.shape[0], 2)) * size / n
        # 1e-6..1e9 lux over the scene, <= 4 decades between the corners of one face
        # (15 decades within one face: test_fifteen_decades_within_one_triangle)
        lvl = draw(st.floats(-6, 9))
        e = 10.0 ** np.clip(lvl + rng.uniform(-2, 2, pos.shape), -6, 9)
        e[rng.random(pos.shape) < 0.1] = 0.0
        en = 10.0 ** np.clip(draw(st.floats(-6, 9)) + rng.uniform(-2, 2, pos.shape), -6, 9) \
            if draw(st.booleans()) else None
        # tiled: offset up to 1e4 periods, a few periods across the mesh (a face spanning
        # hundreds of texture pixels is test_textured_face_spanning_many_texture_pixels)
        uv0 = (np.round(rng.uniform(-1, 1, 2) * 10.0 ** draw(st.floats(0, 4)))
               + rng.uniform(-2, 2, (pos.shape[0], 2))) if textured else None
        meshes.append(MeshSpec(pos.astype(np.float32).astype(float), tri, e, e_neg=en,
                               uv0=uv0, uv1=uv1, material=i, name=f"mesh{i}"))
    return SceneSpec(meshes=meshes, materials=mats, textures=textures)


@settings(max_examples=40, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(spec=random_scene())
def test_random_scenes(tmp_path_factory, spec):
    tmp = tmp_path_factory.mktemp("rand")
    out, rep = run(tmp, spec, texel=0.1)
    check_outputs(out, rep)


# ---------------------------------------------------------------- targeted
def test_illuminance_1e_minus6_to_1e9(tmp_path):
    """Corners spanning 15 decades on one triangle, both sides, a transmissive surface."""
    pos, tri, uv1 = quad(2.0, n=4)
    rng = np.random.default_rng(1)
    e = 10.0 ** rng.uniform(-6, 9, pos.shape)
    e[0] = 1e-6
    e[1] = 1e9
    en = 10.0 ** rng.uniform(-6, 9, pos.shape)
    spec = SceneSpec(meshes=[MeshSpec(pos, tri, e, e_neg=en, uv1=uv1, name="decades")],
                     materials=[MaterialSpec("t", kd=0.6, ktd=0.4)])
    out, rep = run(tmp_path, spec)
    c = check_outputs(out, rep)
    assert c["covered_texels_reference"]["back"] > 0
    s = rep["color"]["statistics"]
    assert s["y_max"] > 1e7 and 0 < s["y_min"] < s["y_max"] * 1e-3


def texels_by_side(wrl: Path, width: int, height: int) -> dict[int, np.ndarray]:
    """Per side (0: the positive side, facing +z here; 1: the negative one) the flat
    indices of the page texels the exported faces of that side cover, from the VRML a
    viewer reads (its texture coordinates, 4 decimals: slivers of rounding, < 0.01
    texel^2, are not counted)."""
    from gpubake.reference import coverage_pairs
    from tests.helpers.vrml_parse import shapes_from_classic

    _, _, shapes = shapes_from_classic(wrl.read_text())
    pos = np.concatenate([s[1] for s in shapes])
    uv = np.concatenate([s[2] for s in shapes])  # (s, 1 - t): x right, y down
    nz = np.cross(pos[:, 1] - pos[:, 0], pos[:, 2] - pos[:, 0])[:, 2]
    assert (nz != 0).all()
    side = (nz < 0).astype(int)
    cp = coverage_pairs(uv * [width, height], width, height)
    keep = cp.area > 0.01
    flat = cp.iy[keep].astype(np.int64) * width + cp.ix[keep]
    return {s: np.unique(flat[side[cp.face[keep]] == s]) for s in (0, 1)}


@pytest.mark.parametrize("kd,ktd", [(0.0, 0.0), (0.0, 1.0), (1.0, 0.0), (1.0, 1.0)])
def test_kd_ktd_extremes(tmp_path, kd, ktd):
    """E+ = 500, E- = 2000 lux: every covered texel of the positive side holds
    (kd E+ + ktd E-) / pi, every one of the negative side (kd E- + ktd E+) / pi (the
    same texels when the two are equal), located through the exported faces."""
    pos, tri, uv1 = quad(1.0, n=2)
    spec = SceneSpec(meshes=[MeshSpec(pos, tri, np.full(pos.shape, 500.0),
                                      e_neg=np.full(pos.shape, 2000.0), uv1=uv1, name="k")],
                     materials=[MaterialSpec("k", color=(1, 1, 1), kd=kd, ktd=ktd)])
    out, rep = run(tmp_path, spec)
    check_outputs(out, rep)
    assert rep["atlases"]["count"] == 1
    px = read_pixels(out / rep["atlases"]["hdr_files"][0])
    h, w = px.shape[:2]
    cov = (px[:, :, 3] > 0).ravel()
    rgb = px[:, :, :3].reshape(-1, 3)
    expect = {0: (kd * 500.0 + ktd * 2000.0) / math.pi, 1: (kd * 2000.0 + ktd * 500.0) / math.pi}
    sides = texels_by_side(out / "s.wrl", w, h)
    for s, want in expect.items():
        t = sides[s][cov[sides[s]]]
        assert t.size > 0, f"side {s}: no covered texel"
        np.testing.assert_allclose(rgb[t], want, rtol=1e-6, atol=0, err_msg=f"side {s}")
    seen = np.union1d(sides[0], sides[1])
    assert cov[seen].sum() == cov.sum()  # the checks above saw every covered texel


def test_slivers_subtexel_and_zero_area(tmp_path):
    """Aspect 1e6 slivers, sub-texel triangles, zero-area triangles (collinear and a
    repeated vertex), with TEXCOORD_1 given and without (xatlas path)."""
    L = 2.0
    sliver = np.array([[0, 0, 0], [L, 0, 0], [L / 2, L * 1e-6, 0]], float)
    tiny = np.array([[0, 0, 1], [1e-3, 0, 1], [0, 1e-3, 1]], float)
    coll = np.array([[0, 0, 2], [1, 0, 2], [2, 0, 2]], float)
    rep_v = np.array([[0, 0, 3], [1, 0, 3], [1, 0, 3]], float)
    normal = np.array([[0, 0, 1.0]] * 3)
    meshes = []
    for p, nm in [(sliver, "sliver"), (tiny, "tiny"), (coll, "collinear"),
                  (rep_v, "repeated")]:
        e = np.array([[10.0, 20.0, 30.0], [1e5, 1e5, 1e5], [3.0, 2.0, 1.0]])
        meshes.append(MeshSpec(p, np.array([[0, 1, 2]]), e, uv1=p[:, :2] - p[0, :2],
                               normals=normal, name=nm))
    # a fan of slivers sharing a vertex, inside an otherwise normal mesh
    ang = np.linspace(0, 1e-5, 8)
    fan = np.concatenate([[[0, 0, 4]], np.stack([np.cos(ang), np.sin(ang), 4 + 0 * ang], 1)])
    ftri = np.stack([np.zeros(7, int), np.arange(1, 8), np.arange(2, 9)], 1)
    meshes.append(MeshSpec(fan * [3, 3, 1], ftri, np.full(fan.shape, 700.0), name="fan"))
    spec = SceneSpec(meshes=meshes, materials=[MaterialSpec("w", kd=0.8)])
    out, rep = run(tmp_path, spec, texel=0.02)
    c = check_outputs(out, rep)
    # the sliver (0.0001 texel thin, 100 texels long) still gets its texels
    assert c["covered_texels_reference"]["front"] >= 100
    assert rep["input"]["degenerate_triangles_3d"] >= 2


@pytest.mark.parametrize("wrap", [REPEAT, MIRROR, CLAMP])
def test_tiled_uv_1e4_and_world_offset_1e6(tmp_path, wrap):
    """TEXCOORD_0 around 1e4 (a tiled texture) on a quad 1e6 m from the origin: once by
    node translation, once with raw float32 vertices (0.0625 m resolution there)."""
    rng = np.random.default_rng(2)
    tex = TextureSpec(rng.integers(0, 256, (16, 16, 3)).astype(np.uint8), wrap, wrap)
    pos, tri, uv1 = quad(2.0, n=2)
    uv0 = 1e4 + pos[:, :2] * 1.5
    e = 10.0 ** rng.uniform(1, 4, pos.shape)
    m1 = MeshSpec(pos, tri, e, uv0=uv0, uv1=uv1, name="translated",
                  translation=(1e6, -1e6, 1e6))
    far = pos * 2 + [1e6, 1e6, 0]  # multiples of the float32 spacing at 1e6
    m2 = MeshSpec(far, tri, e, uv0=-uv0, uv1=uv1, name="raw_far")
    spec = SceneSpec(meshes=[m1, m2], materials=[MaterialSpec("t", kd=0.7, texture=0)],
                     textures=[tex])
    out, rep = run(tmp_path, spec, texel=0.05, texture_density=False)
    check_outputs(out, rep)
    assert rep["check"]["covered_texels_reference"]["front"] > 2000


def test_more_than_65536_vertices(tmp_path):
    """One mesh of 257 x 257 = 66,049 vertices (32-bit indices), sub-texel triangles."""
    pos, tri = quad_grid(256, 256, (8.0, 8.0))
    assert pos.shape[0] > 65536
    x = pos[:, 0] / 8.0
    e = np.stack([1e3 * x + 1, 1e3 * (1 - x) + 1, np.full_like(x, 50.0)], 1)
    spec = SceneSpec(meshes=[MeshSpec(pos, tri, e, uv1=pos[:, :2] / 8.0, name="big",
                                      normals=np.tile([0, 0, 1.0], (pos.shape[0], 1)))],
                     materials=[MaterialSpec("w", kd=0.9)])
    out, rep = run(tmp_path, spec, atlas=128, texel=0.1)
    check_outputs(out, rep)
    assert rep["input"]["triangles"] == tri.shape[0] == 131072
    assert rep["layout"]["faces"] >= 131072


def test_single_covered_texel(tmp_path):
    """A triangle well inside one texel: a page with exactly one covered texel."""
    p = np.array([[0.011, 0.011, 0], [0.014, 0.011, 0], [0.011, 0.014, 0]])
    spec = SceneSpec(meshes=[MeshSpec(p, np.array([[0, 1, 2]]), np.full((3, 3), 123.0),
                                      uv1=p[:, :2], name="dot")],
                     materials=[MaterialSpec("w", kd=0.5, double_sided=False)])
    out, rep = run(tmp_path, spec, atlas=64, texel=0.1, padding=1)
    c = check_outputs(out, rep)
    assert c["covered_texels_gpu"]["front"] == c["covered_texels_reference"]["front"] == 1
    px = read_pixels(out / rep["atlases"]["hdr_files"][0])
    assert (px[:, :, 3] > 0).sum() == 1
    assert np.allclose(px[:, :, :3][px[:, :, 3] > 0], 0.5 * 123.0 / math.pi, rtol=1e-6)
    s = rep["color"]["statistics"]
    assert s["texels"] == 1 and math.isfinite(s["log_mean"])


def test_everything_zero(tmp_path):
    """Zero illuminance, zero colour, kd = ktd = 0, no self-luminance, no light at all."""
    pos, tri, uv1 = quad(1.0, n=3)
    z = np.zeros(pos.shape)
    spec = SceneSpec(meshes=[MeshSpec(pos, tri, z, e_neg=z, uv1=uv1, name="dark"),
                             lit_quad(0.0, origin=(0, 0, 1), material=1, name="black")],
                     materials=[MaterialSpec("z", color=(0, 0, 0), kd=0.0, ktd=0.0),
                                MaterialSpec("b", kd=0.8)])
    out, rep = run(tmp_path, spec)
    check_outputs(out, rep)
    for name in rep["atlases"]["hdr_files"]:
        assert (read_pixels(out / name)[:, :, :3] == 0).all()
    for name in rep["atlases"]["files"]:
        assert read_pixels(out / name).max() == 0


def test_self_luminous_only(tmp_path):
    """No illuminance at all, light only from self-luminance (textured)."""
    rng = np.random.default_rng(3)
    tex = TextureSpec(rng.integers(0, 256, (8, 8, 3)).astype(np.uint8))
    pos, tri, uv1 = quad(1.0, n=2)
    spec = SceneSpec(meshes=[MeshSpec(pos, tri, np.zeros(pos.shape), uv0=pos[:, :2] * 3,
                                      uv1=uv1, name="glow")],
                     materials=[MaterialSpec("g", kd=0.0, self_luminance=(1e-6, 1.0, 1e9),
                                             texture=0)], textures=[tex])
    out, rep = run(tmp_path, spec, texture_density=False)
    check_outputs(out, rep)


# ---------------------------------------------------------------- invalid input
@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -1e-6])
def test_invalid_illuminance_is_a_clear_error(tmp_path, bad):
    pos, tri, uv1 = quad(1.0, n=2)
    e = np.full(pos.shape, 10.0)
    e[4, 1] = bad
    spec = SceneSpec(meshes=[MeshSpec(pos, tri, e, uv1=uv1, name="bad")],
                     materials=[MaterialSpec("w")])
    with pytest.raises(SceneDataError) as ei:
        run(tmp_path, spec)
    msg = str(ei.value)
    assert "_ILLUMINANCE_POS" in msg and "element 4" in msg and "'bad'" in msg
    assert ei.value.exit_code == 5
    assert not (tmp_path / "s_out").exists()


def _overflow_spec() -> SceneSpec:
    pos, tri, uv1 = quad(1.0, n=1)
    e = np.full(pos.shape, 3e38)
    return SceneSpec(meshes=[MeshSpec(pos, tri, e, e_neg=e, uv1=uv1, name="sun")],
                     materials=[MaterialSpec("w", kd=1.0, ktd=1.0)])


def test_float32_overflow_of_luminance(tmp_path):
    """Finite but huge illuminance whose luminance overflows float32 (E+ = E- = 3e38,
    kd = ktd = 1): either finite outputs or a clear error, never Inf/NaN pages."""
    try:
        out, rep = run(tmp_path, _overflow_spec())
    except GpubakeError as exc:
        assert exc.exit_code == 5 and "sun" in str(exc)
        assert not (tmp_path / "s_out").exists()
        return
    check_outputs(out, rep)


def test_report_json_strict_when_everything_is_black(tmp_path):
    """report.json must be strict JSON (RFC 8259 has no NaN/Infinity literals)."""
    pos, tri, uv1 = quad(1.0, n=1)
    spec = SceneSpec(meshes=[MeshSpec(pos, tri, np.zeros(pos.shape), uv1=uv1, name="dark")],
                     materials=[MaterialSpec("z", kd=0.8)])
    out, _ = run(tmp_path, spec)
    text = (out / "report.json").read_text()

    def bad(name):
        raise ValueError(f"non-finite literal {name} in report.json")

    json.loads(text, parse_constant=bad)


def test_fifteen_decades_within_one_triangle(tmp_path):
    rng = np.random.default_rng(2)
    pos, tri, uv1 = quad(1.0, n=4)
    pos[:, :2] += rng.uniform(-0.05, 0.05, (pos.shape[0], 2))
    e = 10.0 ** rng.uniform(-6, 9, pos.shape)
    spec = SceneSpec(meshes=[MeshSpec(pos, tri, e, uv1=uv1, name="decades")],
                     materials=[MaterialSpec("t", color=(0.05, 0.87, 0.81), kd=0.8, ktd=0.35)])
    out, rep = run(tmp_path, spec, texel=0.1)
    check_outputs(out, rep)


def test_textured_face_spanning_many_texture_pixels(tmp_path):
    """Two triangles, each spanning ~15 periods of a random 8 x 8 texture (~120 pixels)
    at the texture's own density, constant illuminance."""
    pos = np.array([[-0.085, -0.035, 0.0], [1.127, 0.051, 0.0], [0.184, 0.948, 0.0],
                    [1.021, 1.038, 0.0]])
    uv0 = np.array([[-4.603, 7.262], [7.626, 0.214], [-3.114, 9.898], [-3.681, -6.346]])
    tex = TextureSpec(np.random.default_rng(0).integers(0, 256, (8, 8, 3)).astype(np.uint8))
    spec = SceneSpec(meshes=[MeshSpec(pos, np.array([[0, 1, 3], [0, 3, 2]]),
                                      np.full((4, 3), 1000.0), uv0=uv0,
                                      uv1=np.array([[0, 0], [1, 0], [0, 1], [1, 1.0]]))],
                     materials=[MaterialSpec("m", kd=0.7, texture=0, double_sided=False)],
                     textures=[tex])
    out, rep = run(tmp_path, spec, texel=0.1)
    check_outputs(out, rep)
