"""Minimisation: constant charts become 4x4 blocks, smooth charts lower densities, the
error bound holds against the full-density bake, identical charts are stored once.

The bound is checked independently of ``minimise.verify``: the written pages of a
minimised bake against those of a full-density bake, pixel by pixel, through each
chart's mapping fitted from the two layouts' face corners; ``verify`` itself is tested
on hand-made pages with planted violations.
"""

from __future__ import annotations

import gc
import json
import weakref

import numpy as np
import pytest

from gpubake import minimise
from gpubake.cli import main
from gpubake.layout import Charts
from gpubake.stages import Layout
from gpubake.synth import MaterialSpec, MeshSpec, SceneSpec, quad_grid, write_scene
from tests.helpers.images import read_pixels

gl = pytest.mark.gl
BAKE = ["--atlas-size", "512", "--texel-size", "0.01", "--hdr", "-q"]


def _scene(tmp_path, name="m.glb"):
    # wall 1: uniform illuminance -> constant; wall 2: a gentle linear gradient -> smooth;
    # wall 3: a sharp spot -> needs its full density; walls 4+5: identical (an instance)
    meshes = []
    pos, tri = quad_grid(8, 8, (2.0, 2.0))
    meshes.append(MeshSpec(pos, tri, np.full((len(pos), 3), 200.0), name="uniform"))
    g = 100 + 60 * pos[:, 0]
    meshes.append(MeshSpec(pos + [3, 0, 0], tri, np.stack([g, g, g], 1), name="gradient"))
    r = np.hypot(pos[:, 0] - 1, pos[:, 1] - 1)
    spot = 50 + 5000 * np.exp(-(r / 0.3) ** 2)
    meshes.append(MeshSpec(pos + [6, 0, 0], tri, np.stack([spot] * 3, 1), name="spot"))
    for k in range(2):
        meshes.append(MeshSpec(pos, tri, np.stack([spot] * 3, 1), name=f"inst{k}",
                               translation=(0.0, 3.0 + 3 * k, 0.0)))
    return write_scene(tmp_path / name, SceneSpec(meshes=meshes,
                                                  materials=[MaterialSpec("w", kd=0.8)]))


def _recording(fn, into: list):
    """fn, appending what each call returns to ``into``."""
    def call(*a, **k):
        into.append(fn(*a, **k))
        return into[-1]
    return call


@pytest.fixture(scope="module")
def two_bakes(tmp_path_factory):
    """The scene baked minimised and at full density (--max-error 0), both --hdr, with
    the layouts each bake packed and its colourer (the pages' display function)."""
    import gpubake.pipeline as pipeline

    tmp = tmp_path_factory.mktemp("mini")
    scene = _scene(tmp)
    out = {}
    for name, extra in (("min", []), ("full", ["--max-error", "0"])):
        layouts, colourers = [], []
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(pipeline, "pack_charts", _recording(pipeline.pack_charts, layouts))
            mp.setattr(pipeline, "Colourer", _recording(pipeline.Colourer, colourers))
            assert main(["bake", str(scene), "-o", str(tmp / name), *BAKE, *extra]) == 0
        rep = json.loads((tmp / name / "report.json").read_text())
        out[name] = {"dir": tmp / name, "report": rep, "layouts": layouts,
                     "display": colourers[0].display}
    return out


@gl
def test_minimisation_bound_and_savings(two_bakes):
    rep = two_bakes["min"]["report"]
    m = rep["minimisation"]
    assert m["constant_charts"] >= 1
    assert m["scaled_charts"] >= 1
    assert m["deduplicated_charts"] >= 1
    assert m["texels_saved"] > 0.3 * m["texels_full"]
    assert m["verified_max_error_lsb"] <= m["max_error_lsb"] + 1e-9
    assert m.get("charts_over_bound", 0) == 0

    # the same scene without minimisation: more texels, same picture within the bound
    rep0 = two_bakes["full"]["report"]
    assert rep0["minimisation"] is None
    assert rep0["atlases"]["covered_texels"] > rep["atlases"]["covered_texels"]




def _sample(img: np.ndarray, fx: np.ndarray, fy: np.ndarray) -> np.ndarray:
    """A viewer's bilinear lookup of a whole page at texel coordinates (texel (i, j)
    centred at (i, j)), clamp-to-edge at the page border: (N, C)."""
    h, w = img.shape[:2]
    x0, y0 = np.floor(fx).astype(int), np.floor(fy).astype(int)
    tx, ty = (fx - x0)[:, None], (fy - y0)[:, None]

    def at(y, x):
        return img[np.clip(y, 0, h - 1), np.clip(x, 0, w - 1)]

    return ((1 - ty) * ((1 - tx) * at(y0, x0) + tx * at(y0, x0 + 1))
            + ty * ((1 - tx) * at(y0 + 1, x0) + tx * at(y0 + 1, x0 + 1)))


def _chart_map(full: Layout, final: Layout, c: int):
    """(x scale, x offset, y scale, y offset) taking chart c's full-density page
    coordinates to its final ones, fitted from the corners of its faces (matched by
    triangle and side) in the two layouts: no use of chart_scale or of verify's mapping."""
    kf, kn = np.flatnonzero(full.face_chart == c), np.flatnonzero(final.face_chart == c)
    kf = kf[np.lexsort((full.face_side[kf], full.face_tri[kf]))]
    kn = kn[np.lexsort((final.face_side[kn], final.face_tri[kn]))]
    assert np.array_equal(full.face_tri[kf], final.face_tri[kn])
    p = full.face_xy[kf].reshape(-1, 2).astype(np.float64)
    q = final.face_xy[kn].reshape(-1, 2).astype(np.float64)
    fit = []
    for k in range(2):
        a, b = np.polyfit(p[:, k], q[:, k], 1)
        assert np.abs(a * p[:, k] + b - q[:, k]).max() < 1e-3, c  # one affine map
        fit += [a, b]
    return fit


@gl
def test_minimised_pages_within_bound_of_full_bake(two_bakes):
    """Every covered texel of the full-density bake against a viewer's bilinear lookup
    of the minimised pages at the same surface point: within --max-error in display
    units (what minimisation guarantees: its comparisons are before dither), and within
    --max-error + 2 in the written 8-bit values (each side's dither moves a value by
    less than one step)."""
    mn, fu = two_bakes["min"], two_bakes["full"]
    assert mn["report"]["color"] == fu["report"]["color"]  # one display function
    display = mn["display"]
    max_error = mn["report"]["minimisation"]["max_error_lsb"]
    full = fu["layouts"][0]
    final = mn["layouts"][-1]
    assert len(fu["layouts"]) == 1 and len(mn["layouts"]) >= 2
    np.testing.assert_array_equal(mn["layouts"][0].face_xy, full.face_xy)

    def pages(b):
        at = b["report"]["atlases"]
        hdr = [read_pixels(b["dir"] / f) for f in at["hdr_files"]]
        return ([display(h[..., :3]) for h in hdr], [h[..., 3] > 0 for h in hdr],
                [read_pixels(b["dir"] / f)[..., :3] * 255 for f in at["files"]])

    d_full, cov_full, q_full = pages(fu)
    d_min, _, q_min = pages(mn)
    worst, worst8, seen = {}, {}, np.zeros(len(d_full), np.int64)
    for c in range(final.chart_rect.shape[0]):
        ax, bx, ay, by = _chart_map(full, final, c)
        x, y, w, h = (int(v) for v in full.chart_rect[full.chart_rep[c]])
        pf, pn = int(full.chart_page[c]), int(final.chart_page[c])
        jj, ii = np.nonzero(cov_full[pf][y:y + h, x:x + w])
        jj, ii = jj + y, ii + x
        if full.chart_rep[c] == c:
            seen[pf] += jj.size
        fx, fy = ax * (ii + 0.5) + bx - 0.5, ay * (jj + 0.5) + by - 0.5
        worst[c] = float(np.abs(_sample(d_min[pn], fx, fy) - d_full[pf][jj, ii]).max())
        worst8[c] = float(np.abs(_sample(q_min[pn], fx, fy) - q_full[pf][jj, ii]).max())
    # every covered full-density texel was compared, through the chart that owns it
    assert seen.tolist() == [int(m.sum()) for m in cov_full]
    assert max(worst.values()) <= max_error + 1e-6, worst
    assert max(worst8.values()) < max_error + 2, worst8
    # and the scene exercises the bound: a smooth chart close to it
    assert max(worst.values()) > 0.5 * max_error, worst
    assert max(worst.values()) == pytest.approx(
        mn["report"]["minimisation"]["verified_max_error_lsb"], abs=1e-3)


@gl
def test_minimised_bake_is_deterministic(tmp_path):
    scene = _scene(tmp_path)
    outs = []
    for k in range(2):
        out = tmp_path / f"o{k}"
        assert main(["bake", str(scene), "-o", str(out), "--atlas-size", "512",
                     "--texel-size", "0.01", "-q"]) == 0
        outs.append(out)
    rep = json.loads((outs[0] / "report.json").read_text())
    for f in rep["atlases"]["files"] + ["m.wrl"]:
        assert (outs[0] / f).read_bytes() == (outs[1] / f).read_bytes()


@gl
def test_two_sided_faces(tmp_path):
    """Negative sides: own texels where the sides differ, a 4x4 black block where the
    negative side is unlit, the positive side's texels where both sides are equal;
    one-sided materials get no negative side."""
    from gpubake.exchange.gltf import load_gltf
    from gpubake.layout import LayoutOptions, make_charts, pack_charts

    pos, tri = quad_grid(2, 2, (1.0, 1.0))
    e = np.full((len(pos), 3), 100.0)
    spec = SceneSpec(meshes=[
        MeshSpec(pos, tri, e, e_neg=e * 0.5, name="differs", material=0),
        MeshSpec(pos + [2, 0, 0], tri, e, name="unlit_back", material=2),
        MeshSpec(pos + [4, 0, 0], tri, e, e_neg=e, name="equal", material=0),
        MeshSpec(pos + [6, 0, 0], tri, e, e_neg=e * 0.5, name="onesided", material=1),
    ], materials=[MaterialSpec("two", kd=0.7, ktd=0.2, double_sided=True),
                  MaterialSpec("one", kd=0.7, double_sided=False),
                  MaterialSpec("opaque", kd=0.7, ktd=0.0, double_sided=True)])
    scene = load_gltf(write_scene(tmp_path / "t.glb", spec))
    opts = LayoutOptions(texel_size=0.05)
    charts = make_charts(scene, opts)
    lay = pack_charts(scene, charts, opts)
    for m, info in enumerate(scene.meshes):
        faces = scene.mesh[lay.face_tri] == m
        back = faces & (lay.face_side == 1)
        front = faces & (lay.face_side == 0)
        bc = np.unique(lay.face_chart[back])
        if info.name == "onesided":
            assert not back.any()
        elif info.name == "differs":
            assert back.any() and not lay.chart_constant[bc].any()
            assert set(lay.chart_rep[bc]).isdisjoint(set(lay.face_chart[front]))
        elif info.name == "unlit_back":
            assert lay.chart_constant[bc].all() and (lay.chart_rect[bc, 2:] == 4).all()
        elif info.name == "equal":
            fc = np.unique(lay.face_chart[front])
            assert set(lay.chart_rep[bc]) <= set(lay.chart_rep[fc])
            assert not lay.face_baked[back].any()  # drawn once, through the front


# ---------------------------------------------------------------- minimise.verify
def _verify_layouts(final_const: bool = True):
    """Hand-made layouts of one 64 x 64 page: chart 0 smooth (16 x 16 texels, final at
    half density, 8 x 8), chart 1 constant (16 x 16, final a 4 x 4 block whose inner
    2 x 2 texels are covered), chart 2 a duplicate of chart 0. Faces 0, 1, 2 own them."""
    n = 3

    def lay(rect, scale, constant):
        return Layout(face_tri=np.arange(n, dtype=np.int32), face_side=np.zeros(n, np.int8),
                      face_page=np.zeros(n, np.int32), face_xy=np.zeros((n, 3, 2), np.float32),
                      face_chart=np.arange(n, dtype=np.int32), chart_page=np.zeros(n, np.int32),
                      chart_rect=np.array(rect, np.int32), chart_density=np.ones(n),
                      page_sizes=np.array([[64, 64]], np.int32), padding=4,
                      face_baked=np.array([True, True, False]), chart_scale=np.array(scale),
                      chart_constant=np.array(constant), chart_rep=np.array([0, 1, 0], np.int32))

    full = lay([[8, 8, 16, 16], [32, 8, 16, 16], [8, 8, 16, 16]], [1.0, 1.0, 1.0],
               [False, False, False])
    final = lay([[8, 8, 8, 8], [32, 32, 4, 4], [8, 8, 8, 8]], [0.5, 1.0, 0.5],
                [False, final_const, False])
    charts = Charts(tri=np.arange(n), side=np.zeros(n, np.int8), chart=np.arange(n),
                    local=np.zeros((n, 3, 2)), ext=np.full((n, 2), 16.0), density=np.ones(n),
                    textured=np.zeros(n, bool))
    return full, final, charts


def _verify_pages():
    """(full lum, full owner, final lum, final owner), display values = luminance:
    chart 0 a linear ramp (0.25 LSB per texel in x, 0.125 in y) whose corner texel
    (15, 15) is uncovered, the final chart its 2 x 2 block means; chart 1 within 0.3 of
    50, its final block 50."""
    lum_f, own_f = np.zeros((64, 64, 3)), np.full((64, 64), -1, np.int32)
    j, i = np.mgrid[0:16, 0:16]
    lum_f[8:24, 8:24] = (100 + 0.25 * i + 0.125 * j)[..., None]
    own_f[8:24, 8:24] = 0
    own_f[23, 23] = -1
    lum_f[8:24, 32:48] = (50 + 0.3 * np.sin(1.3 * i + 0.7 * j))[..., None]
    lum_f[8, 32] = 50 + 0.3  # the largest deviation, at a corner
    own_f[8:24, 32:48] = 1
    lum_n, own_n = np.zeros((64, 64, 3)), np.full((64, 64), -1, np.int32)
    cov = own_f[8:24, 8:24] == 0
    s = np.where(cov[..., None], lum_f[8:24, 8:24], 0).reshape(8, 2, 8, 2, 3).sum((1, 3))
    lum_n[8:16, 8:16] = s / cov.reshape(8, 2, 8, 2).sum((1, 3))[..., None]
    own_n[8:16, 8:16] = 0
    lum_n[33:35, 33:35] = 50.0
    own_n[33:35, 33:35] = 1
    return lum_f, own_f, lum_n, own_n


def _verify(lum_f, own_f, lum_n, own_n, final_const=True):
    full, final, charts = _verify_layouts(final_const)
    full_texels = minimise.page_texels(full, lambda p: (lum_f.astype(np.float32), own_f))
    return minimise.verify(full, final, charts, full_texels,
                           lambda p: (lum_n.astype(np.float32), own_n),
                           lambda v: np.asarray(v, np.float64))


def test_verify_detects_planted_violations():
    base = _verify_pages()
    clean = _verify(*base)
    # the ramp is reproduced inside; clamp-to-edge costs half a texel's slope at the rim
    assert clean[0] == pytest.approx(0.1875, abs=1e-4) and clean[2] == clean[0]
    assert clean[1] == pytest.approx(0.3, abs=1e-4)

    def planted(edit):
        pages = [a.copy() for a in base]
        edit(*pages)
        return _verify(*pages)

    def spike_full(lf, of, ln, on):
        lf[17, 13] += 3.0  # full-density texel (5, 9) of chart 0: not in any block mean

    e = planted(spike_full)
    assert e[0] == pytest.approx(3.0, abs=1e-4) and e[2] == e[0]  # the duplicate follows
    assert e[1] == clean[1]

    def spike_final(lf, of, ln, on):
        ln[10, 13] += 2.0  # final texel (5, 2) of chart 0

    # its nearest full-density texel centres, (10.5, 4.5) and (11.5, 5.5), sit a quarter
    # texel from it on both axes: weight 0.75^2 (a mapping off by half a texel gives 1)
    assert planted(spike_final)[0] == pytest.approx(2.0 * 0.75 ** 2, abs=1e-4)

    def corner_full(lf, of, ln, on):
        lf[23, 47] = 51.0  # the far corner of the constant chart

    assert planted(corner_full)[1] == pytest.approx(1.0, abs=1e-4)

    def shift_block(lf, of, ln, on):
        ln[33:35, 33:35] = 50.8

    assert planted(shift_block)[1] == pytest.approx(1.1, abs=1e-4)

    def uncovered(lf, of, ln, on):
        lf[23, 23] = 1e6  # uncovered full-density texel: no part of the picture
        ln[32, 32] = ln[35, 35] = 1e6  # the block's gutter ring: filled before the lookup
        ln[20, 20] = 1e6  # outside every chart

    np.testing.assert_array_equal(planted(uncovered), clean)


def test_verify_checks_changed_charts_only():
    """A chart neither scaled nor constant in the final layout is baked as at full
    density and not re-checked (the page test above compares it too); the others keep
    their errors."""
    base = _verify_pages()
    e = _verify(*base, final_const=False)
    assert e[0] == _verify(*base)[0]
    assert e[1] == 0.0


def test_chart_store_keeps_candidates_within_the_budget_and_reads_the_rest():
    """ChartStore: a chart's kept texels are its page's (copied, so the page may go);
    charts beyond the budget come from their page, each page read once in page order;
    close() gives the bytes back."""
    from gpubake.pagestore import Budget

    full, _final, charts = _verify_layouts(True)
    lum_f, own_f, _, _ = _verify_pages()
    lum = lum_f.astype(np.float32)
    reads = []
    page_ref: list = []

    def pages(p):
        reads.append(p)
        page_ref.append(lum.copy())  # a fresh array per read, as a page store's
        return page_ref[-1], own_f

    cand = np.arange(charts.count)
    want = {int(c): minimise.chart_texels(full, lum, own_f, int(c)) for c in cand}
    for budget_bytes, kept in ((1 << 20, len(cand)), (0, 0)):
        budget = Budget(budget_bytes)
        store = minimise.ChartStore(budget, full, cand, pages)
        page = lum.copy()
        store.put(0, page, own_f)
        page[:] = -1.0  # the kept texels are copies
        assert (store.kept, store.not_kept) == (kept, len(cand) - kept)
        reads.clear()
        for c in cand:
            sub, mask = store.texels(int(c))
            np.testing.assert_array_equal(sub, want[int(c)][0])
            np.testing.assert_array_equal(mask, want[int(c)][1])
        assert reads == ([] if kept else [0])  # one read for all the charts of page 0
        held = weakref.ref(page_ref[0]) if page_ref else None
        page_ref.clear()
        del sub, mask  # views of the page
        store.close()
        assert budget.left == budget_bytes
        if held is not None:  # close() lets the page last read go
            gc.collect()
            assert held() is None


def test_bilinear_grid_is_the_pointwise_lookup_bit_for_bit():
    """decide and verify look charts up on a grid (separable): every value is the
    pointwise _bilinear's, bit for bit, for the lookups they make (block means at 1/k,
    scaled charts, constant 4 x 4 blocks) and edges clamped on every side."""
    rng = np.random.default_rng(0)
    for _ in range(100):
        h, w = rng.integers(1, 30, 2)
        img = rng.normal(size=(h, w, 3)) * 10.0 ** rng.uniform(-3, 3)
        big_h, big_w = rng.integers(1, 70, 2)
        k, s = int(rng.choice([1, 2, 4, 8])), float(rng.uniform(0.01, 1.2))
        ii, jj = np.arange(big_w), np.arange(big_h)
        for fx, fy in (((ii + 0.5) / k - 0.5, (jj + 0.5) / k - 0.5),
                       ((ii + 0.5) * s - 0.5, (jj + 0.5) * s - 0.5),
                       (1.0 + (ii + 0.5) * 2.0 / max(big_w, big_h) - 0.5,
                        1.0 + (jj + 0.5) * 2.0 / max(big_w, big_h) - 0.5)):
            grid = minimise._bilinear_grid(img, fx, fy)
            yy, xx = np.nonzero(np.ones((big_h, big_w), bool))
            want = minimise._bilinear(img, fx[xx], fy[yy])
            assert grid.reshape(-1, 3).tobytes() == want.tobytes()
