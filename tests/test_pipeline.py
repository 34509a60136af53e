"""End to end through the real pipeline on the room scene (a path-traced illuminance
map): GPU vs reference (--check), HDR pages, report, determinism, a real VRML parser."""

from __future__ import annotations

import json
import shutil
import subprocess

import numpy as np
import pytest

from gpubake.cli import main
from gpubake.synth import MaterialSpec, MeshSpec, SceneSpec, TextureSpec, quad_grid, write_scene
from gpubake.tolerances import TOL

pytestmark = pytest.mark.gl

FAST = ["--atlas-size", "1024", "--texel-size", "0.05", "-q"]
# a small two-sided, transmissive, textured grid baked without minimisation: the same
# layout whatever the backend or the lighting scale, so pages compare texel by texel
GRID = ["--atlas-size", "256", "--texel-size", "0.02", "--max-error", "0", "--hdr", "-q"]


def lit_grid(path, scale: float = 1.0):
    """A 1 m grid lit over three decades on each side, kd 0.6 / ktd 0.3, a tiled texture."""
    rng = np.random.default_rng(5)
    pos, tri = quad_grid(4, 4, (1.0, 1.0))
    e = 10.0 ** rng.uniform(0, 3, pos.shape)
    en = 10.0 ** rng.uniform(0, 3, pos.shape)
    tex = TextureSpec(rng.integers(64, 256, (8, 8, 3)).astype(np.uint8))
    return write_scene(path, SceneSpec(
        meshes=[MeshSpec(pos, tri, scale * e, e_neg=scale * en, uv0=2.0 * pos[:, :2],
                         uv1=pos[:, :2].copy(), name="q")],
        materials=[MaterialSpec("m", kd=0.6, ktd=0.3, texture=0)], textures=[tex]))


def read_exr(path) -> np.ndarray:
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(str(path))
    assert inp is not None, oiio.geterror()
    try:
        return np.asarray(inp.read_image(0, 0, 0, 4, oiio.FLOAT))
    finally:
        inp.close()


def rel_error(got: np.ndarray, want: np.ndarray) -> np.ndarray:
    """Per texel, as the check block measures it (gpubake.tolerances): the largest channel
    difference relative to the texel's largest channel, floored at TOL.rel_floor of the
    page's largest value."""
    floor = TOL.rel_floor * float(want.max(initial=0.0))
    return np.abs(got - want).max(axis=-1) / np.maximum(want.max(axis=-1), max(floor, 1e-30))


@pytest.fixture(scope="module")
def room_bake(tmp_path_factory, room_path):
    out = tmp_path_factory.mktemp("room") / "out"
    rc = main(["bake", str(room_path), "-o", str(out), "--check", "--hdr",
               "--format", "vrml,x3d,gltf", *FAST])
    assert rc == 0
    return out, json.loads((out / "report.json").read_text())


def test_room_gpu_matches_reference(room_bake):
    _, rep = room_bake
    c = rep["check"]
    n = c["covered_texels_reference"]["front"] + c["covered_texels_reference"]["back"]
    assert n > 1_000_000
    assert c["covered_texels_reference"]["back"] > 0  # the shades' insides
    assert c["coverage_mismatch"] <= TOL.coverage_mismatch_fraction * n
    assert c["coverage_mismatch_max_area"] < TOL.tie_area
    assert c["rel_error_p999"] <= TOL.rel_p999, c
    assert c["rel_error_max"] <= TOL.rel_max, c
    assert c["tie_texels"] <= 1e-3 * n and c["tie_rel_error_max"] <= TOL.tie_rel_max, c
    assert c["below_floor_over_bound"] == 0, c  # texels under the relative floor, absolutely


def test_room_report(room_bake, gl_session):
    out, rep = room_bake
    inp = rep["input"]
    assert (inp["triangles"], inp["meshes"], inp["materials"]) == (9324, 21, 7)
    for k in ("load", "layout", "bake", "color", "pack", "export", "total"):
        assert rep["timings_s"][k] >= 0
    # the renderer of the context the bake ran on, as this process's own session names it
    # (GL_RENDERER and GL_VERSION: llvmpipe here, the GPU's name on a GPU machine)
    assert rep["renderer"] == gl_session.renderer and rep["renderer"].strip(), rep["renderer"]
    at = rep["atlases"]
    assert at["count"] == len(at["files"]) == len(at["hdr_files"])
    assert 0.3 < at["utilisation_overall"] <= 1
    dens = rep["layout"]["density_per_material"]
    assert dens["wall"]["min"] == pytest.approx(20.0)  # 1 / --texel-size
    # textured charts get at least their texture's density: the floor's 512 px tile
    # repeats 4 times over 6 m (capped to fit a 1024 page)
    assert dens["floor"]["min"] > 150
    assert rep["color"]["mode"] == "tonemap" and rep["color"]["operator"] == "reinhard"
    st = rep["color"]["statistics"]
    assert st["histogram"] is None  # no operator needs it: the second pass is skipped
    assert st["texels"] == at["covered_texels"] and st["log_average"] > 0
    for f in rep["outputs"] + at["files"] + at["hdr_files"]:
        assert (out / f).is_file(), f


def test_hdr_pages_hold_linear_luminance(room_bake, tmp_path):
    """The EXR pages hold L itself (cd/m^2, before any tone mapping): the room's are
    finite, non-negative, page-sized with a 0/1 coverage alpha; and L is linear in the
    illuminance: the grid lit x3 gives x3 pages, texel by texel (a tone-mapped or
    gamma-encoded page would not scale)."""
    out, rep = room_bake
    import OpenImageIO as oiio

    for png, exr in zip(rep["atlases"]["files"], rep["atlases"]["hdr_files"]):
        px = read_exr(out / exr)
        b = oiio.ImageInput.open(str(out / png))
        spec = b.spec()
        b.close()
        assert px.shape[:2] == (spec.height, spec.width)
        assert np.isfinite(px).all() and (px >= 0).all()
        cov = px[:, :, 3]
        assert set(np.unique(cov)) <= {0.0, 1.0} and cov.sum() > 0

    k = 3.0
    pages = {}
    for scale in (1.0, k):
        o = tmp_path / f"x{scale:g}"
        assert main(["bake", str(lit_grid(tmp_path / f"g{scale:g}.glb", scale)), "-o", str(o),
                     *GRID]) == 0
        r = json.loads((o / "report.json").read_text())
        pages[scale] = [read_exr(o / f) for f in r["atlases"]["hdr_files"]]
    assert len(pages[1.0]) == len(pages[k]) >= 1
    for a, b in zip(pages[1.0], pages[k]):
        assert a.shape == b.shape
        np.testing.assert_array_equal(a[:, :, 3], b[:, :, 3])  # the same texels
        cov = a[:, :, 3] > 0
        assert cov.sum() > 1000 and (a[:, :, :3][cov] > 0).all()
        # the two bakes do the same float32 arithmetic on inputs a factor k apart (each
        # also rounded to float32 once in the glTF): a few roundings of 6e-8 apart per
        # texel, inside TOL.rel_p999 (1e-5, the budget of ~10 roundings) at every texel,
        # gutter included; L^1.01 would be 3^0.01 - 1 = 1.1e-2 off
        rel = rel_error(b[:, :, :3], k * a[:, :, :3])
        assert rel.max() <= TOL.rel_p999, rel.max()


def test_vrml_parses_in_tovrmlx3d(room_bake):
    out, rep = room_bake
    if shutil.which("tovrmlx3d") is None:
        pytest.skip("tovrmlx3d (Debian view3dscene) not installed")
    for f in rep["outputs"]:
        if f.endswith((".wrl", ".x3dv", ".x3d")):
            r = subprocess.run(["tovrmlx3d", str(out / f)], capture_output=True, text=True,
                               timeout=120)
            assert r.stderr.strip() == "", f"{f}: {r.stderr}"
    wrl = (out / "room.wrl").read_text()
    for page in rep["atlases"]["files"]:
        assert f'"{page}"' in wrl


def test_rebake_is_byte_identical(room_bake, tmp_path, room_path):
    out, rep = room_bake
    out2 = tmp_path / "again"
    assert main(["bake", str(room_path), "-o", str(out2), "--format", "vrml,x3d,gltf",
                 *FAST]) == 0
    for f in rep["atlases"]["files"] + ["room.wrl", "room.x3dv", "room.glb"]:
        assert (out / f).read_bytes() == (out2 / f).read_bytes(), f


def test_false_colour_room(tmp_path, room_path):
    table = {"quantity": "luminance", "unit": "cd/m2",
             "bands": [{"min": 0, "max": 10, "color": "#2b83ba"},
                       {"min": 10, "max": 100, "color": "#abdda4"},
                       {"min": 100, "max": 1000, "color": "#fdae61"},
                       {"min": 1000, "max": 100000, "color": "#d7191c"}],
             "under": "#000000", "over": "#ffffff", "invalid": "#ff00ff"}
    tpath = tmp_path / "bands.json"
    tpath.write_text(json.dumps(table))
    out = tmp_path / "fc"
    assert main(["bake", str(room_path), "-o", str(out), "--false-color", str(tpath),
                 "--hdr", *FAST]) == 0
    rep = json.loads((out / "report.json").read_text())
    assert rep["color"]["mode"] == "false-color" and (out / "legend.png").is_file()
    import OpenImageIO as oiio

    allowed = {(0x2B, 0x83, 0xBA), (0xAB, 0xDD, 0xA4), (0xFD, 0xAE, 0x61), (0xD7, 0x19, 0x1C),
               (0, 0, 0), (255, 255, 255)}
    for png, exr in zip(rep["atlases"]["files"], rep["atlases"]["hdr_files"]):
        i = oiio.ImageInput.open(str(out / png))
        px = i.read_image(0, 0, 0, 3, oiio.UINT8)
        i.close()
        j = oiio.ImageInput.open(str(out / exr))
        cov = j.read_image(0, 0, 0, 4, oiio.FLOAT)[:, :, 3] > 0
        j.close()
        colours = {tuple(int(v) for v in c) for c in px[cov].reshape(-1, 3)}
        assert colours <= allowed, colours - allowed


def test_bad_false_colour_table_fails_before_work(tmp_path, room_path, capsys):
    t = tmp_path / "gap.json"
    t.write_text(json.dumps({"bands": [{"min": 0, "max": 10, "color": "#000000"},
                                       {"min": 20, "max": 30, "color": "#ffffff"}]}))
    out = tmp_path / "o"
    assert main(["bake", str(room_path), "-o", str(out), "--false-color", str(t), "-q"]) == 2
    err = capsys.readouterr().err
    assert "gap.json" in err and not out.exists()


def test_reference_backend_bakes(tmp_path):
    """--backend reference runs the whole pipeline without the GPU bake, and its pages are
    the GL bake's within the GPU-vs-reference tolerances (gpubake.tolerances), both sides
    of a two-sided, transmissive, textured surface."""
    scene = lit_grid(tmp_path / "q.glb")
    pages, reps = {}, {}
    for backend in ("reference", "gl"):
        out = tmp_path / backend
        assert main(["bake", str(scene), "-o", str(out), "--backend", backend, *GRID]) == 0
        reps[backend] = rep = json.loads((out / "report.json").read_text())
        pages[backend] = [read_exr(out / f) for f in rep["atlases"]["hdr_files"]]
        assert (out / "q.wrl").is_file() and rep["atlases"]["count"] == 1
    assert reps["reference"]["renderer"].startswith("numpy-reference")
    assert not reps["gl"]["renderer"].startswith("numpy-reference")
    assert reps["gl"]["layout"]["back_faces"] > 0  # the negative side has its own texels
    ref, gpu = pages["reference"][0], pages["gl"][0]
    assert ref.shape == gpu.shape
    cov_r, cov_g = ref[:, :, 3] > 0, gpu[:, :, 3] > 0
    n = int(cov_r.sum())
    assert n > 2000
    # coverage: the GPU's rule and exact clipping may differ only on ties (check block)
    assert int((cov_r != cov_g).sum()) <= max(1.0, TOL.coverage_mismatch_fraction * n)
    both = cov_r & cov_g
    rel = rel_error(gpu[:, :, :3][both], ref[:, :, :3][both])
    assert np.quantile(rel, 0.999) <= TOL.rel_p999, np.quantile(rel, 0.999)
    assert rel.max() <= TOL.rel_max, rel.max()


def test_info_needs_no_gl(room_path):
    """`gpubake info` runs in a process where moderngl cannot even be imported."""
    import sys

    code = ("import sys; sys.modules['moderngl'] = None; import gpubake; "
            "from gpubake.cli import main; sys.exit(main(['info', sys.argv[1]]))")
    r = subprocess.run([sys.executable, "-c", code, str(room_path)], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "9,324 triangles in 21 meshes, 7 materials" in r.stdout
    for name in ("floor", "wood", "painting", "shade", "panel"):
        assert name in r.stdout


def test_tonemap_parameters_from_the_command_line(tmp_path, room_path, capsys):
    out = tmp_path / "d"
    assert main(["bake", str(room_path), "-o", str(out), "--tonemap", "drago", "--bias", "0.7",
                 "--ldmax", "80", "--atlas-size", "512", "--texel-size", "0.1",
                 "--no-texture-density", "-q"]) == 0
    rep = json.loads((out / "report.json").read_text())
    assert rep["color"]["parameters"] == {"bias": 0.7, "ldmax": 80.0}
    assert main(["bake", str(room_path), "-o", str(tmp_path / "x"), "--tonemap", "drago",
                 "--key", "0.3", "-q"]) == 2
    assert "--key" in capsys.readouterr().err and not (tmp_path / "x").exists()


def test_rebake_replaces_output_and_clears_leftovers(tmp_path):
    from gpubake.synth import MaterialSpec, MeshSpec, SceneSpec, quad_grid, write_scene

    pos, tri = quad_grid(2, 2, (1.0, 1.0))
    scene = write_scene(tmp_path / "q.glb", SceneSpec(
        meshes=[MeshSpec(pos, tri, np.full((len(pos), 3), 10.0), name="q")],
        materials=[MaterialSpec("m")]))
    out = tmp_path / "o"
    out.mkdir()
    (out / "stale.txt").write_text("from an older bake")
    dead = tmp_path / ".o.partial-999999999"  # a killed bake's temporary folder
    dead.mkdir()
    # a folder holding a file gpubake did not write is refused, untouched ...
    assert main(["bake", str(scene), "-o", str(out), "-q", "--texel-size", "0.1"]) == 2
    assert (out / "stale.txt").read_text() == "from an older bake"
    # ... and replaced with --overwrite
    assert main(["bake", str(scene), "-o", str(out), "-q", "--texel-size", "0.1",
                 "--overwrite"]) == 0
    assert not (out / "stale.txt").exists() and (out / "report.json").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o", "q.glb"]


def test_ward_histogram_bake_bins_every_positive_texel(tmp_path, room_path):
    out = tmp_path / "w"
    assert main(["bake", str(room_path), "-o", str(out), "--tonemap", "ward-histogram",
                 "--atlas-size", "512", "--texel-size", "0.1", "--no-texture-density",
                 "-q"]) == 0
    st = json.loads((out / "report.json").read_text())["color"]["statistics"]
    assert len(st["histogram"]) == 100 and st["histogram"][0] == 0.0
    assert sum(st["histogram"]) == pytest.approx(st["area"] - st["zero_area"], rel=1e-9)


def test_png_encodings_are_lossless_and_ordered(tmp_path):
    """--png fast / small: the same pixels back, small is the smaller file."""
    import OpenImageIO as oiio

    from gpubake.exchange.images import write_image

    rng = np.random.default_rng(0)
    img = np.repeat(np.repeat(rng.integers(0, 256, (64, 64, 3), np.uint8), 4, 0), 4, 1)
    img[::7] = rng.integers(0, 256, img[::7].shape, np.uint8)  # some noise
    sizes = {}
    for enc in ("fast", "small"):
        f = tmp_path / f"{enc}.png"
        write_image(str(f), img, enc)
        sizes[enc] = f.stat().st_size
        inp = oiio.ImageInput.open(str(f))
        back = inp.read_image(format="uint8")
        inp.close()
        np.testing.assert_array_equal(back, img)
    assert sizes["small"] < sizes["fast"]
    with pytest.raises(ValueError, match="unknown PNG encoding"):
        write_image(str(tmp_path / "x.png"), img, "tiny")
    assert not list(tmp_path.glob("x*"))


def test_page_store_budget_spills_and_returns_memory(tmp_path):
    from gpubake.pagestore import Budget, PageStore
    from gpubake.stages import BakedPage

    rng = np.random.default_rng(1)

    def page(i):
        rgba = rng.random((8, 16, 4)).astype(np.float32)
        owner = rng.integers(-1, 50, (8, 16)).astype(np.int32)
        return BakedPage(i, rgba[:, :, :3], owner >= 0, owner), rgba[:, :, :3].copy(), owner

    budget = Budget(2 * 8 * 16 * 16)  # room for two pages
    store = PageStore(budget, folder=tmp_path / "spill")
    kept = {}
    for i in range(3):
        pg, lum, owner = page(i)
        store.put(i, pg)
        kept[i] = (lum, owner)
    assert store.spilled == 1 and budget.left == 0 and (tmp_path / "spill" / "2.npy").is_file()
    for i, (lum, owner) in kept.items():
        got_l, got_o = store.get(i)
        np.testing.assert_array_equal(got_l, lum)
        np.testing.assert_array_equal(got_o, owner)
    store.drop(0)
    assert budget.left == 8 * 16 * 16
    store.close()
    assert budget.left == 2 * 8 * 16 * 16 and not (tmp_path / "spill").exists()


def test_page_store_redraws_what_it_does_not_keep():
    from gpubake.pagestore import Budget, PageStore
    from gpubake.stages import BakedPage

    def draw(i):
        rgba = np.full((8, 16, 4), float(i), np.float32)
        owner = np.full((8, 16), i, np.int32)
        return BakedPage(i, rgba[:, :, :3], owner >= 0, owner)

    drawn = []
    budget = Budget(8 * 16 * 16)  # room for one page
    store = PageStore(budget, redraw=lambda i: drawn.append(i) or draw(i))
    for i in range(3):
        store.put(i, draw(i))
    assert store.not_kept == 2 and budget.left == 0 and drawn == []
    for i in (0, 1, 2, 2):
        lum, owner = store.get(i)
        assert (lum == i).all() and (owner == i).all()
    assert drawn == [1, 2, 2] and store.redrawn == 3
    with pytest.raises(ValueError):
        PageStore(budget)


@pytest.mark.parametrize("spill", ["disk", "redraw"])
def test_pages_in_memory_on_disk_or_redrawn_give_the_same_bytes(tmp_path, room_path, spill):
    """--page-memory 0 (no page kept) with either --page-spill gives the bytes of a bake
    that keeps every page in memory; redraw writes nothing to disk."""
    outs = {}
    for mb in (0, 4096):
        out = tmp_path / f"m{mb}"
        assert main(["bake", str(room_path), "-o", str(out), "--atlas-size", "512",
                     "--texel-size", "0.1", "--no-texture-density", "--hdr",
                     "--page-memory", str(mb), "--page-spill", spill, "-q"]) == 0
        rep = json.loads((out / "report.json").read_text())
        outs[mb] = (out, rep)
    (a, ra), (b, rb) = outs[0], outs[4096]
    n = ra["atlases"]["count"]
    assert ra["atlases"]["page_spill"] == spill
    if spill == "disk":
        assert ra["atlases"]["float_pages_spilled"]["full"] >= n
        assert sum(ra["atlases"]["float_pages_redrawn"].values()) == 0
    else:
        assert ra["atlases"]["float_pages_redrawn"]["full"] >= n
        assert sum(ra["atlases"]["float_pages_spilled"].values()) == 0
    assert sum(rb["atlases"]["float_pages_spilled"].values()) == 0
    assert sum(rb["atlases"]["float_pages_redrawn"].values()) == 0
    # minimisation's candidate charts: none kept without memory, read from their pages
    ma, mb_ = ra["minimisation"], rb["minimisation"]
    assert ma["candidate_charts_kept"] == 0 and mb_["candidate_charts_reread"] == 0
    assert ma["candidate_charts_reread"] == mb_["candidate_charts_kept"] > 0
    files = sorted(p.name for p in a.iterdir() if p.name != "report.json")
    assert files == sorted(p.name for p in b.iterdir() if p.name != "report.json")
    import OpenImageIO as oiio

    for f in files:
        if f.endswith(".exr"):  # its header holds a time stamp: compare the pixels
            px = []
            for d in (a, b):
                inp = oiio.ImageInput.open(str(d / f))
                px.append(inp.read_image(format="float"))
                inp.close()
            assert px[0].tobytes() == px[1].tobytes(), f
        else:
            assert (a / f).read_bytes() == (b / f).read_bytes(), f
    assert any(f.endswith(".exr") for f in files)
    assert not [p for p in a.iterdir() if p.name.startswith(".")]


def test_page_spill_auto_follows_the_backend():
    """auto: redraw with the GL backend (llvmpipe included: nothing on disk by default),
    disk for the reference backend and external page bakers (Dask, a service)."""
    from gpubake.options import build_options
    from gpubake.pipeline import _spill_policy

    auto = build_options({})
    assert auto.page_spill == "auto" and auto.page_memory_mb == 512
    assert _spill_policy(auto, external=False) == "redraw"
    assert _spill_policy(auto, external=True) == "disk"
    assert _spill_policy(build_options({"backend": "reference"}), external=False) == "disk"
    assert _spill_policy(build_options({"page_spill": "disk"}), external=False) == "disk"
    assert _spill_policy(build_options({"page_spill": "redraw"}), external=True) == "redraw"


@pytest.mark.parametrize("view", [True, False])
def test_page_values_are_the_direct_float64_products(view):
    """page_values reads a page store's RGBA rows in place (or a plain (H, W, 3) page);
    y and w are bit for bit the full-page float64 products, compacted."""
    from gpubake.colour import y_weights
    from gpubake.pipeline import page_values

    rng = np.random.default_rng(5)
    owner = rng.integers(-1, 40, (70, 90)).astype(np.int32)
    rgba = rng.uniform(0, 1e5, (70, 90, 4)).astype(np.float32)
    rgba[:, :, 3] = owner.view(np.float32)
    lum = rgba[:, :, :3] if view else np.ascontiguousarray(rgba[:, :, :3])
    area = rng.uniform(0.1, 2.0, 40)
    y, w = page_values(lum, owner, area, "radiance")
    wr, wg, wb = y_weights("radiance")
    full = lum[:, :, 0].astype(np.float64) * wr
    full += lum[:, :, 1].astype(np.float64) * wg
    full += lum[:, :, 2].astype(np.float64) * wb
    cov = owner >= 0
    assert y.tobytes() == full[cov].tobytes()
    assert w.tobytes() == area[owner[cov]].tobytes()
