"""Layout: the density rule, TEXCOORD_1 islands, xatlas in a worker with a fallback,
charts fitting pages, gutters between packed charts."""

from __future__ import annotations

import os

import numpy as np
import pytest

from gpubake import layout as L
from gpubake.exchange.gltf import load_gltf
from gpubake.synth import MaterialSpec, MeshSpec, SceneSpec, TextureSpec, quad_grid, write_scene


def _scene(tmp_path, uv1=False, size=(1.0, 1.0), uv_repeat=2.0, tex_px=64):
    pos, tri = quad_grid(4, 4, size)
    e = np.full((len(pos), 3), 100.0)
    uv0 = pos[:, :2] / np.array(size) * uv_repeat
    u1 = pos[:, :2] / np.array(size) if uv1 else None
    spec = SceneSpec(
        meshes=[MeshSpec(pos, tri, e, uv0=uv0, uv1=u1, material=0, name="textured"),
                MeshSpec(pos + [2, 0, 0], tri, e, uv1=u1, material=1, name="plain")],
        materials=[MaterialSpec("t", texture=0, double_sided=False),
                   MaterialSpec("p", double_sided=False)],
        textures=[TextureSpec(np.full((tex_px, tex_px, 3), 128, np.uint8))])
    return load_gltf(write_scene(tmp_path / "s.glb", spec))


@pytest.mark.parametrize("uv1", [False, True])
def test_density_rule(tmp_path, uv1):
    s = _scene(tmp_path, uv1=uv1)
    opts = L.LayoutOptions(texel_size=0.05, atlas_size=512)
    lay = L.make_layout(s, opts)
    fmat = s.material[lay.face_tri]
    # textured: 2 repeats of 64 px over 1 m = 128 texels/m (>= 1/texel_size = 20)
    assert np.allclose(lay.chart_density[np.unique(lay.face_chart[fmat == 0])], 128.0)
    assert np.allclose(lay.chart_density[np.unique(lay.face_chart[fmat == 1])], 20.0)
    # the texel footprint of the 1 m x 1 m quad matches its density
    for m, dens in ((0, 128.0), (1, 20.0)):
        c = np.unique(lay.face_chart[fmat == m])
        area = lay.chart_rect[c, 2:].prod(axis=1).sum()
        assert dens**2 <= area <= (dens + 2) ** 2 * 1.2
    # without the rule every chart takes --texel-size
    lay2 = L.make_layout(s, L.LayoutOptions(texel_size=0.05, atlas_size=512,
                                            texture_density=False))
    assert np.allclose(lay2.chart_density, 20.0)


def test_uv1_islands_kept(tmp_path):
    s = _scene(tmp_path, uv1=True)
    ch = L.make_charts(s, L.LayoutOptions(texel_size=0.05))
    assert ch.count == 2  # one TEXCOORD_1 island per object
    lay = L.pack_charts(s, ch, L.LayoutOptions(texel_size=0.05))
    # the island keeps its shape: face layout is a scaled copy of TEXCOORD_1
    f = lay.face_chart == lay.face_chart[0]
    xy = lay.face_xy[f].reshape(-1, 2).astype(float)
    uv = s.uv1[lay.face_tri[f]].reshape(-1, 2)
    a = np.linalg.lstsq(np.c_[uv, np.ones(len(uv))], xy, rcond=None)
    assert a[1].max(initial=0) < 1e-6


def test_chart_larger_than_a_page_is_capped_with_a_warning(tmp_path):
    s = _scene(tmp_path, size=(10.0, 10.0))
    lay = L.make_layout(s, L.LayoutOptions(texel_size=0.001, atlas_size=256))
    assert any("density capped" in w for w in lay.warnings)
    assert (lay.chart_rect[:, 2:] <= 256 - 2 * lay.padding).all()


def crash(args):
    """A worker that dies like a segfault (module level: the spawned worker imports it)."""
    os._exit(11)


def test_xatlas_crash_falls_back_to_box_projection(tmp_path, monkeypatch):
    s = _scene(tmp_path)
    monkeypatch.setattr(L, "_xatlas_job", crash)
    lay = L.make_layout(s, L.LayoutOptions(texel_size=0.05))
    assert any("box projection" in w for w in lay.warnings)
    assert lay.face_count == s.triangle_count
    # every face keeps a positive lightmap area
    xy = lay.face_xy.astype(float)
    d1, d2 = xy[:, 1] - xy[:, 0], xy[:, 2] - xy[:, 0]
    assert (np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) > 0).all()


def test_packed_charts_keep_their_gutters(tmp_path, room_path):
    s = load_gltf(room_path)
    opts = L.LayoutOptions(texel_size=0.05, atlas_size=1024)
    lay = L.make_layout(s, opts)
    p = lay.padding
    reps = lay.chart_rep == np.arange(lay.chart_rect.shape[0])
    for page in range(lay.page_count):
        r = lay.chart_rect[reps & (lay.chart_page == page)].astype(int)
        w, h = lay.page_sizes[page]
        assert (r[:, 0] >= p).all() and (r[:, 1] >= p).all()
        assert (r[:, 0] + r[:, 2] + p <= w).all() and (r[:, 1] + r[:, 3] + p <= h).all()
        assert (r[:, 0] % opts.align == 0).all() and (r[:, 1] % opts.align == 0).all()
        g = np.c_[r[:, :2] - p, r[:, :2] + r[:, 2:] + p]
        for i in range(len(g)):
            ov = ((g[i, 0] < g[:, 2]) & (g[:, 0] < g[i, 2]) & (g[i, 1] < g[:, 3])
                  & (g[:, 1] < g[i, 3]))
            ov[i] = False
            assert not ov.any()
    # every face lies inside its chart's rectangle
    rect = lay.chart_rect[lay.chart_rep[lay.face_chart]]
    xy = lay.face_xy
    assert (xy[..., 0] >= rect[:, None, 0] - 1e-3).all()
    assert (xy[..., 0] <= rect[:, None, 0] + rect[:, None, 2] + 1e-3).all()
    assert (xy[..., 1] >= rect[:, None, 1] - 1e-3).all()
    assert (xy[..., 1] <= rect[:, None, 1] + rect[:, None, 3] + 1e-3).all()


# ---------------------------------------------------------------- components (no scipy)
def _scipy_components(tri_vid: np.ndarray, nverts: int) -> np.ndarray:
    """The oracle: scipy's connected components of the triangle-vertex graph, labelled
    by first triangle (what layout._components did before it dropped scipy)."""
    sp = pytest.importorskip("scipy.sparse")
    from scipy.sparse.csgraph import connected_components

    t = tri_vid.shape[0]
    rows = np.repeat(np.arange(t), tri_vid.shape[1])
    g = sp.coo_matrix((np.ones(rows.size), (rows, tri_vid.reshape(-1) + t)),
                      shape=(t + nverts, t + nverts))
    _, lab = connected_components(g, directed=False)
    return np.unique(lab[:t], return_inverse=True)[1].reshape(-1)


def _same_partition(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal as partitions: a bijection between the labels."""
    pairs = np.unique(np.c_[a, b], axis=0)
    return len(pairs) == len(np.unique(a)) == len(np.unique(b))


@pytest.mark.parametrize("seed", range(12))
def test_components_equal_scipy_on_random_graphs(seed):
    rng = np.random.default_rng(seed)
    t = int(rng.integers(1, 3000))
    # from a few vertices (one giant component) to many (many islands, lone triangles)
    nverts = int(rng.integers(3, 4 * t + 4))
    tri = rng.integers(0, nverts, size=(t, 3))
    if seed % 3 == 0:  # long chains (deep trees for the pointer jumping), shuffled
        s = rng.permutation(t + 2)
        tri = np.stack([s[:t], s[1:t + 1], s[2:t + 2]], 1)[rng.permutation(t)]
        nverts = t + 2
    got = L._components(tri, nverts)
    want = _scipy_components(tri, nverts)
    assert got.dtype == np.int64 and got.shape == (t,)
    assert _same_partition(got, want)
    assert np.array_equal(got, want)  # also the same numbering: charts keep their order


def test_components_edge_cases():
    assert L._components(np.zeros((0, 3), np.int64), 0).shape == (0,)
    assert L._components(np.array([[0, 0, 0]]), 1).tolist() == [0]
    # isolated triangles, and two joined through one vertex, out of order
    tri = np.array([[6, 7, 8], [0, 1, 2], [3, 4, 5], [2, 9, 10]])
    assert L._components(tri, 11).tolist() == [0, 1, 2, 1]


def test_layout_runs_without_scipy(tmp_path):
    """scipy is not a runtime dependency: import and layout work with it blocked."""
    import subprocess
    import sys

    code = f"""
import sys
sys.modules["scipy"] = None  # any "import scipy..." raises ImportError
import numpy as np
import gpubake.layout as L
from gpubake.exchange.gltf import load_gltf
from gpubake.synth import MeshSpec, SceneSpec, quad_grid, write_scene
pos, tri = quad_grid(4, 4, (1.0, 1.0))
e = np.full((len(pos), 3), 100.0)
spec = SceneSpec(meshes=[MeshSpec(pos, tri, e, uv1=pos[:, :2], name="a"),
                         MeshSpec(pos + [2, 0, 0], tri, e, name="b")])
s = load_gltf(write_scene({str(tmp_path / "s.glb")!r}, spec))
lay = L.make_layout(s, L.LayoutOptions(texel_size=0.05, atlas_size=256))
uv, lab = L.box_unwrap(s.positions, 20.0)
assert lay.face_count >= s.triangle_count and lab.size == s.triangle_count
assert not any(m == "scipy" or m.startswith("scipy.") for m in sys.modules
               if sys.modules[m] is not None)
print("ok")
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr


def test_a_hung_unwrap_falls_back_after_one_timeout():
    """One of 20 jobs hangs (xatlas can, in its own threads): the other 19 finish, the
    hung one is retried alone, then box-projected with a warning. The pool notices
    after ``xatlas_timeout_s`` without progress, not after the whole batch's share
    (20 jobs / 2 helpers x 1 s before: >= 11 s with the retry)."""
    import multiprocessing as mp
    import time

    from helpers.hang import hang_on_negative

    tri = np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[1, 0, 0], [1, 1, 0], [0, 1, 0]]],
                   np.float64)
    jobs = [(tri, 10.0)] * 19 + [(tri, -1.0)]
    names = [f"job{i}" for i in range(20)]
    warnings: list[str] = []
    t = time.perf_counter()
    res = L._run_pools(jobs, L.LayoutOptions(xatlas_timeout_s=1.0, workers=2), warnings,
                       names, mp.get_context("spawn"), 2, fn=hang_on_negative)
    assert all(r[0].shape == (2, 3, 2) for r in res)
    assert warnings == ["xatlas crashed or timed out on job19; box projection used"]
    assert time.perf_counter() - t < 8.0  # a hang guard: 2 time-outs and the spawns


@pytest.mark.parametrize("wrap,shared", [(10497, True), (33648, False), (33071, False)])
def test_dedupe_keeps_charts_whose_texture_lookups_differ(tmp_path, wrap, shared):
    """Two identical quads (same illuminance, same chart shape) whose TEXCOORD_0 differ by
    one whole period: the same texels under REPEAT (deduplicated), a mirrored texture
    under MIRRORED_REPEAT and a clamped one under CLAMP_TO_EDGE (both baked)."""
    from gpubake.exchange.gltf import load_gltf
    from gpubake.synth import MaterialSpec, MeshSpec, SceneSpec, TextureSpec, write_scene

    pos = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], np.float64)
    idx = np.array([[0, 1, 2], [0, 2, 3]])
    uv = pos[:, :2] * 0.5 + 0.25  # dyadic: exact in float32 one period further too
    meshes = [MeshSpec(pos + [3.0 * k, 0, 0], idx, np.full((4, 3), 100.0), uv0=uv + [k, 0.0],
                       uv1=pos[:, :2], material=0, name=f"q{k}") for k in (0, 1)]
    tex = np.random.default_rng(3).random((8, 8, 3)).astype(np.float32)
    spec = SceneSpec(meshes=meshes,
                     materials=[MaterialSpec("m", kd=0.7, texture=0, double_sided=False)],
                     textures=[TextureSpec(tex, fmt="exr", wrap_s=wrap, wrap_t=wrap)])
    scene = load_gltf(write_scene(tmp_path / "q.glb", spec))
    opts = L.LayoutOptions(texture_align=False, texel_size=0.05)
    lay = L.make_layout(scene, opts)
    assert lay.chart_rect.shape[0] == 2
    assert (lay.chart_rep[1] == 0) == shared, lay.chart_rep


def test_objects_on_threads_give_the_same_layout(room_path):
    """make_charts works on the objects on a few threads (gpubake.threads): the charts
    are numbered in object order, so one thread and several give the same arrays."""
    from dataclasses import fields

    scene = load_gltf(room_path)
    one = L.make_charts(scene, L.LayoutOptions(workers=1))
    many = L.make_charts(scene, L.LayoutOptions(workers=3))
    for f in fields(one):
        a, b = getattr(one, f.name), getattr(many, f.name)
        if isinstance(a, np.ndarray):
            assert a.dtype == b.dtype and np.array_equal(a, b), f.name
        else:
            assert a == b, f.name


# a user's script as it would be written, without an ``if __name__ == "__main__":`` guard:
# every run of its top level leaves a line in the marker file
UNGUARDED = """
import os, sys
with open(sys.argv[1], "a") as f:
    f.write(f"{os.getpid()}\\n")
from gpubake.exchange.gltf import load_gltf
from gpubake.layout import LayoutOptions, make_charts
scene = load_gltf(sys.argv[2])
charts = make_charts(scene, LayoutOptions(workers=2))
print("warnings:", charts.warnings)
"""


@pytest.mark.parametrize("how", ["file", "module"])
def test_spawned_helpers_do_not_run_the_callers_script_again(tmp_path, how):
    """xatlas runs in spawned helpers, and spawn imports the parent's main script again in
    each of them: a script without a main guard ran its own statements (side effects
    included) once per helper, the helpers died, and every mesh was box-projected. Run as
    ``python script.py`` (main by file) and ``python -m module`` (main by name)."""
    import subprocess
    import sys

    from conftest import ROOM

    (tmp_path / "user_script.py").write_text(UNGUARDED)
    marker = tmp_path / "ran.txt"
    cmd = ["user_script.py"] if how == "file" else ["-m", "user_script"]
    r = subprocess.run([sys.executable, *cmd, str(marker), str(ROOM)], capture_output=True,
                       text=True, timeout=300, cwd=tmp_path,
                       env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr and "bootstrapping" not in r.stderr, r.stderr
    assert "box projection" not in r.stdout, r.stdout  # xatlas unwrapped every mesh
    assert len(marker.read_text().splitlines()) == 1  # the script ran once, not per helper


OTHER_THREAD = """
import sys, threading, concurrent.futures as cf, multiprocessing as mp
from gpubake.procs import main_not_reimported

def square(x):  # a function of the application's own script, run in its own helpers
    return x * x

with open(sys.argv[1], "a") as f:
    f.write("ran\\n")
if __name__ == "__main__":
    inside, leave = threading.Event(), threading.Event()
    def gpubake_thread():
        with main_not_reimported():
            inside.set()
            leave.wait(60)
    t = threading.Thread(target=gpubake_thread)
    t.start()
    inside.wait(60)
    # while another thread is inside the block, this thread's helpers still import
    # __main__ (square lives there), and __main__ keeps its file
    with cf.ProcessPoolExecutor(1, mp_context=mp.get_context("spawn")) as pool:
        got = pool.submit(square, 7).result(timeout=60)
    print(got, hasattr(sys.modules["__main__"], "__file__"))
    leave.set()
    t.join()
"""


def test_main_not_reimported_is_per_thread(tmp_path):
    """The block changes nothing of ``__main__`` and concerns only the processes its own
    thread starts: an application's spawn pool on another thread meanwhile still runs
    functions of the application's script (which its helpers import again: the marker
    gets a line per process)."""
    import subprocess
    import sys

    (tmp_path / "app.py").write_text(OTHER_THREAD)
    marker = tmp_path / "ran.txt"
    r = subprocess.run([sys.executable, "app.py", str(marker)], capture_output=True,
                       text=True, timeout=120, cwd=tmp_path,
                       env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["49", "True"], r.stdout + r.stderr
    assert len(marker.read_text().splitlines()) == 2  # the app, and its own helper


def test_main_not_reimported_filters_only_inside_the_block():
    """Inside the block (nested too) the spawn preparation data of this thread's
    processes has no way to import ``__main__``; outside it, the data is the stdlib's."""
    import multiprocessing.spawn as spawn
    import sys

    from gpubake.procs import main_not_reimported

    main = sys.modules["__main__"]
    keys = ("init_main_from_path", "init_main_from_name")
    before = (getattr(main, "__file__", None), getattr(main, "__spec__", None))
    with main_not_reimported():
        with main_not_reimported():
            assert not set(keys) & set(spawn.get_preparation_data("x"))
        assert not set(keys) & set(spawn.get_preparation_data("x"))
        assert (getattr(main, "__file__", None), getattr(main, "__spec__", None)) == before
    outside = spawn.get_preparation_data("x")
    if getattr(main, "__file__", None) or getattr(main, "__spec__", None):
        assert set(keys) & set(outside)  # pytest's own __main__ is named again


# ---------------------------------------------------------------- --max-pages
def _scaled(scene, k):
    import dataclasses

    return dataclasses.replace(scene, positions=scene.positions * k)


def test_a_scene_in_millimetres_is_refused_before_unwrapping(room_path, monkeypatch):
    """The room written in millimetres asks for 10^6 times the texels: refused at once,
    naming the mesh that needs most and what to do, before xatlas runs (it would unwrap
    and split charts for minutes, then the bake would draw thousands of pages)."""
    from gpubake.errors import LayoutError

    def no_unwrap(*a, **k):
        raise AssertionError("xatlas ran")

    monkeypatch.setattr(L, "_run_xatlas", no_unwrap)
    mm = _scaled(load_gltf(room_path), 1000.0)
    with pytest.raises(LayoutError, match=r"^the layout needs at least [\d,]+ pages of "
                       r"2048x2048 texels, more than --max-pages 1000 \(most: mesh 'floor'.*"
                       r"millimetres.*--max-pages \(0: no limit\)$"):
        L.make_charts(mm, L.LayoutOptions())
    # coordinates past any sensible size (areas overflow to inf): refused the same way
    with pytest.raises(LayoutError, match="the layout needs more pages"):
        L.make_charts(_scaled(mm, 1e300), L.LayoutOptions())
    with pytest.raises(AssertionError, match="xatlas ran"):  # 0: no limit
        L.make_charts(mm, L.LayoutOptions(max_pages=0))


def test_the_texel_need_is_a_lower_bound_of_the_layout(tmp_path, room_path):
    """What the early refusal counts never exceeds the packed charts' boxes: on the room
    at two densities, scaled ten times, and on faces larger than a page (their density capped)."""
    cases = [(load_gltf(room_path), L.LayoutOptions(texel_size=t)) for t in (0.1, 0.02)]
    cases.append((_scaled(load_gltf(room_path), 10.0), L.LayoutOptions(atlas_size=512,
                                                                        max_pages=0)))
    cases.append((_scene(tmp_path, size=(10.0, 10.0)),
                  L.LayoutOptions(texel_size=0.001, atlas_size=256)))
    cases.append((_copies(tmp_path), L.LayoutOptions(texel_size=0.005, atlas_size=256,
                                                     max_pages=0)))
    for scene, opts in cases:
        a3 = L._tri_area3(scene.positions)
        need = L.texel_need(scene, opts, a3, L.triangle_density(scene, opts, a3))
        shared = L._shared_once(scene, need).sum()
        lay = L.make_layout(scene, opts)
        packed = lay.chart_rep == np.arange(lay.chart_rep.size)  # shared charts: once
        rect = lay.chart_rect[packed].astype(float)
        boxes = float((rect[:, 2] * rect[:, 3]).sum())
        assert 0 < shared <= boxes and shared <= need.sum(), (opts, shared, boxes)


def _copies(tmp_path, n=40):
    """n identical, identically lit 1 m quads with their own TEXCOORD_1: the packer bakes
    one chart for all of them."""
    pos, tri = quad_grid(2, 2, (1.0, 1.0))
    e = np.full((len(pos), 3), 100.0)
    meshes = [MeshSpec(pos + [2.0 * k, 0, 0], tri, e, uv1=pos[:, :2], name=f"q{k}")
              for k in range(n)]
    return load_gltf(write_scene(tmp_path / "copies.glb", SceneSpec(meshes=meshes)))


def test_shared_charts_are_not_refused_early(tmp_path):
    """Copies of one chart are packed once: a scene whose copies would fill more pages
    than --max-pages, but whose one chart fits, is laid out (the texel bound counted each
    copy: it refused what packs in one page)."""
    scene = _copies(tmp_path)
    free = L.make_layout(scene, L.LayoutOptions(texel_size=0.005, atlas_size=256, max_pages=0))
    assert free.page_count <= 2
    lay = L.make_layout(scene, L.LayoutOptions(texel_size=0.005, atlas_size=256,
                                               max_pages=free.page_count))
    assert lay.page_count == free.page_count


def test_max_pages_counts_the_packed_pages(room_path):
    """A layout that packs into more pages than --max-pages is refused with its count
    (the texel bound let it through); within the limit, or with 0, it is made."""
    from gpubake.errors import LayoutError

    scene = load_gltf(room_path)
    opts = L.LayoutOptions(atlas_size=512)
    pages = L.make_layout(scene, opts).page_count
    assert pages > 2
    with pytest.raises(LayoutError, match=rf"^the layout needs {pages} pages of 512x512 "
                                          rf"texels, more than --max-pages {pages - 1}\. "):
        L.make_layout(scene, L.LayoutOptions(atlas_size=512, max_pages=pages - 1))
    assert L.make_layout(scene, L.LayoutOptions(atlas_size=512, max_pages=pages)
                         ).page_count == pages
