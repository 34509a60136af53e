"""bench/bench_peer.py without Blender: the skip path and the pure-Python parts."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "bench"))

import bench_peer  # noqa: E402


def test_skips_without_bpy(capsys):
    assert bench_peer.main(["--bpy-python", "/nonexistent/python3"]) == 0
    out = capsys.readouterr().out
    assert out.startswith(bench_peer.SKIP_LINE)


def test_probe_of_an_interpreter_without_bpy():
    pytest.importorskip("numpy")
    try:
        import bpy  # noqa: F401
    except ImportError:
        assert bench_peer.bpy_probe(sys.executable, timeout=30) is None
    else:  # pragma: no cover - bpy in the test env
        assert bench_peer.bpy_probe(sys.executable) is not None


def test_vertex_luminance_times_colour_is_the_reference():
    """Lv interpolated x color = reference.luminance (L is linear in E)."""
    from gpubake import reference
    from gpubake.stages import Material

    mats = (Material("a", color=(0.5, 0.7, 0.9), kd=0.8, ktd=0.0),
            Material("b", color=(1.0, 0.9, 0.7), kd=0.5, ktd=0.35,
                     self_luminance=(7.0, 0.0, 3.0)))
    rng = np.random.default_rng(1)
    n = 64
    ef = rng.random((n, 3, 3)) * 1e3
    eb = rng.random((n, 3, 3)) * 1e2
    mat = rng.integers(0, 2, n)
    bary = rng.dirichlet((1, 1, 1), n)
    lv = bench_peer.vertex_luminance(ef, eb, mat, mats)
    col = np.array([m.color for m in mats])[mat]
    got = np.einsum("nk,nkc->nc", bary, lv) * col
    want = reference.luminance(bary, ef, eb, np.zeros((n, 3, 2)), mat, mats)
    np.testing.assert_allclose(got, want, rtol=1e-12)


def test_blender_uv_flips_v():
    uv = np.array([[[0.25, 0.0], [1.0, 0.75], [0.5, 1.5]]])
    out = bench_peer.blender_uv(uv)
    np.testing.assert_array_equal(out[..., 0], uv[..., 0])
    np.testing.assert_array_equal(out[..., 1], 1.0 - uv[..., 1])
    assert uv[0, 0, 1] == 0.0  # input untouched


def test_export_inputs_of_the_room(tmp_path, room_path):
    from gpubake.exchange.gltf import load_gltf
    from gpubake.layout import LayoutOptions, make_charts, pack_charts

    scene = load_gltf(room_path)
    opts = LayoutOptions(atlas_size=512, texel_size=0.08, texture_density=False)
    layout = pack_charts(scene, make_charts(scene, opts), opts)
    s = bench_peer.export_inputs(scene, layout, tmp_path / "in.npz")
    drawn = np.flatnonzero(layout.face_baked)
    assert s["faces"] == drawn.size and s["pages"] == layout.page_count
    with np.load(tmp_path / "in.npz") as z:
        d = {k: z[k] for k in z.files}
    f = drawn.size
    assert d["pos"].shape == (f, 3, 3) and d["lv"].shape == (f, 3, 3)
    assert d["lm"].shape == (f, 3, 2) and d["uv0"].shape == (f, 3, 2)
    # lightmap UVs: the layout's page coordinates, normalised to each face's page
    sizes = d["page_sizes"][d["page"]].astype(np.float64)
    np.testing.assert_allclose(d["lm"] * sizes[:, None, :], layout.face_xy[drawn], atol=1e-3)
    assert d["lm"].min() >= 0.0 and d["lm"].max() <= 1.0
    np.testing.assert_array_equal(d["material"], scene.material[layout.face_tri[drawn]])
    # corner order and sides: positive sides are the scene's corners, back sides reversed
    side = layout.face_side[drawn].astype(bool)
    tri = layout.face_tri[drawn]
    np.testing.assert_allclose(d["pos"][~side], scene.positions[tri[~side]], rtol=1e-6)
    np.testing.assert_allclose(d["pos"][side], scene.positions[tri[side]][:, [0, 2, 1]],
                               rtol=1e-6)
    # a back side shows E-: its Lv uses (kd E- + ktd E+)
    k = np.flatnonzero(side)[0]
    m = scene.materials[int(d["material"][k])]
    want = (m.kd * scene.e_neg[tri[k]][[0, 2, 1]] + m.ktd * scene.e_pos[tri[k]][[0, 2, 1]]) \
        / np.pi + np.asarray(m.self_luminance)
    np.testing.assert_allclose(d["lv"][k], want, rtol=1e-5)
    for t, tex in enumerate(scene.textures):
        np.testing.assert_array_equal(d[f"tex{t}"], tex.pixels)
        assert tuple(d["tex_wrap"][t]) == (tex.wrap_s, tex.wrap_t)


def test_page_coverage_and_errors():
    from gpubake.stages import Layout

    rgba = np.full((4, 4, 4), bench_peer.SENTINEL, np.float32)
    rgba[1:3, 1:3] = (2.0, 2.0, 2.0, 1.0)
    cov = bench_peer.page_coverage(rgba)
    assert cov.sum() == 4 and cov[1:3, 1:3].all()
    # one face over the whole page, constant L = 2: a constant page has no error
    lay = Layout(face_tri=np.zeros(1, np.int32), face_side=np.zeros(1, np.int8),
                 face_page=np.zeros(1, np.int32),
                 face_xy=np.array([[[0, 0], [4, 0], [0, 4]]], np.float32),
                 face_chart=np.zeros(1, np.int32), chart_page=np.zeros(1, np.int32),
                 chart_rect=np.array([[0, 0, 4, 4]], np.int32), chart_density=np.ones(1),
                 page_sizes=np.array([[4, 4]], np.int32), padding=0)
    face = np.zeros(50, np.int64)
    bary = np.random.default_rng(0).dirichlet((1, 1, 1), 50)
    Lx = np.full((50, 3), 2.0)
    e = bench_peer.point_errors(lay, face, bary, Lx, [np.full((4, 4, 3), 2.0, np.float32)])
    assert e["rel_max"] == 0.0 and e["nonfinite"] == 0
    c = bench_peer.compare_coverage([cov], [np.ones((4, 4), bool)], [rgba], [rgba])
    assert c["gl_only"] == 0 and c["blender_only"] == 12 and c["both_rel_max"] == 0.0


def test_bracket_ratios_before_and_after():
    """The drift report: gpubake's medians before and after Blender's runs, and the
    first Cycles row's bake call over each."""
    before = [{"bake+fill": v} for v in (0.5, 0.6, 0.4)]
    after = [{"bake+fill": v} for v in (0.8, 0.7, 0.9)]
    rows = [{"baker": "gpubake", "bake_call": 0.6},
            {"baker": "blender", "bake_call": 3.0}, {"baker": "blender", "bake_call": 9.0}]
    b = bench_peer.bracket(before, after, rows, True)
    assert (b["before"], b["after"]) == (0.5, 0.8)
    assert b["ratio_before"] == pytest.approx(6.0) and b["ratio_after"] == pytest.approx(3.75)
    assert b["same_bytes"] is True


def test_pairs_round_by_round():
    gl = [{"bake+fill": v} for v in (0.5, 0.4, 0.8)]
    cyc = [{"bake": v} for v in (3.0, 2.0, 4.0)]
    p = bench_peer.pairs(gl, cyc)
    assert p["ratios"] == pytest.approx([6.0, 5.0, 5.0]) and p["median"] == pytest.approx(5.0)
    assert p["gpubake"] == [0.5, 0.4, 0.8] and p["cycles"] == [3.0, 2.0, 4.0]


def test_run_child_pairs_each_round(tmp_path, monkeypatch):
    """The parent's side of the pairing protocol, against a stand-in child that asks for
    three rounds and prints other lines between them; a failing child is an error."""
    import subprocess

    script = tmp_path / "child.py"
    script.write_text(
        "import sys\n"
        "for k in range(3):\n"
        f"    print('{bench_peer.PAIR_LINE}', k, flush=True)\n"
        "    assert sys.stdin.readline() == 'go\\n'\n"
        "    print('Info: Baking map saved', flush=True)\n"
        "sys.exit(int(sys.argv[1]))\n")
    real_popen = subprocess.Popen
    code = {"rc": "0"}
    # run_child starts `PYTHON bench_peer.py --child WORK`: the stand-in instead
    monkeypatch.setattr(subprocess, "Popen", lambda args, **kw: real_popen(
        [sys.executable, str(script), code["rc"]], **kw))
    calls = []

    def one_run():
        calls.append(len(calls))
        return {"bake+fill": 0.1 * len(calls)}

    got = bench_peer.run_child(sys.executable, tmp_path, one_run)
    assert calls == [0, 1, 2]
    assert [g["bake+fill"] for g in got] == pytest.approx([0.1, 0.2, 0.3])
    code["rc"] = "3"
    with pytest.raises(subprocess.CalledProcessError):
        bench_peer.run_child(sys.executable, tmp_path, one_run)


@pytest.mark.gl
def test_pipelined_fill_gives_the_serial_pages(gl_session, room_path):
    """The fill of page p on a second thread beside page p + 1's draw: the same filled
    pages and coverage as filling each page after its draw (each page its own buffer)."""
    from gpubake.exchange.gltf import load_gltf
    from gpubake.layout import LayoutOptions, make_charts, pack_charts

    scene = load_gltf(room_path)
    lopts = LayoutOptions()
    layout = pack_charts(scene, make_charts(scene, lopts), lopts)
    assert layout.page_count >= 2  # otherwise nothing overlaps
    fp, cp, rp, _ = bench_peer.gpubake_pages(scene, layout, 1, "pipelined", gl=gl_session)
    fs, cs, rs, _ = bench_peer.gpubake_pages(scene, layout, 1, "serial", gl=gl_session)
    assert len(fp) == len(fs) == layout.page_count
    for a, b, ca, cb in zip(fp, fs, cp, cs):
        np.testing.assert_array_equal(ca, cb)
        assert a.tobytes() == b.tobytes()
        assert ca.any() and not ca.all()  # a gutter was filled
    assert len({id(a.base) for a in fp}) == len(fp)
    for r in rp + rs:
        assert set(r) == {"init", "bake", "fill", "bake+fill", "total"}
    with pytest.raises(ValueError, match="pipelined"):
        bench_peer.gpubake_pages(scene, layout, 1, "threads", gl=gl_session)
