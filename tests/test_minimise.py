"""Minimisation: constant charts become 4x4 blocks, smooth charts lower densities, the
error bound holds against the full-density bake, identical charts are stored once."""

from __future__ import annotations

import json

import numpy as np
import pytest

from gpubake.cli import main
from gpubake.synth import MaterialSpec, MeshSpec, SceneSpec, quad_grid, write_scene

pytestmark = pytest.mark.gl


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


def test_minimisation_bound_and_savings(tmp_path):
    scene = _scene(tmp_path)
    out = tmp_path / "o"
    assert main(["bake", str(scene), "-o", str(out), "--atlas-size", "512",
                 "--texel-size", "0.01", "--hdr", "-q"]) == 0
    rep = json.loads((out / "report.json").read_text())
    m = rep["minimisation"]
    assert m["constant_charts"] >= 1
    assert m["scaled_charts"] >= 1
    assert m["deduplicated_charts"] >= 1
    assert m["texels_saved"] > 0.3 * m["texels_full"]
    assert m["verified_max_error_lsb"] <= m["max_error_lsb"] + 1e-9
    assert m.get("charts_over_bound", 0) == 0

    # the same scene without minimisation: more texels, same picture within the bound
    out0 = tmp_path / "o0"
    assert main(["bake", str(scene), "-o", str(out0), "--atlas-size", "512",
                 "--texel-size", "0.01", "--max-error", "0", "-q"]) == 0
    rep0 = json.loads((out0 / "report.json").read_text())
    assert rep0["minimisation"] is None
    assert rep0["atlases"]["covered_texels"] > rep["atlases"]["covered_texels"]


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
