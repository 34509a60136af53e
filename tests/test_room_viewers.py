"""The room scene's real bake (VRML, X3D, glTF outputs of one bake) in view3dscene:
no warnings, and its screenshot from the scene's camera matches the NumPy render of
the same baked pages. Tolerance: mean <= 1, p99 <= 4, p99.9 <= 8 (8-bit, away from
silhouettes), looser than test_viewers' magnified-only scene because the room's
textured floor and table legs are minified at 640 x 480, where view3dscene's mipmaps
and the render's trilinear lookup differ by design; measured (view3dscene 4.2.0,
llvmpipe): mean 0.45, p99 2, max 3 for all four files."""

from __future__ import annotations

import json
import os
import sys

import pytest

sys.path.insert(0, os.path.dirname(__file__))

from test_viewers import VIEW3DSCENE, XVFB_RUN, compare, view3dscene_shot  # noqa: E402

from gpubake.cli import main  # noqa: E402

pytestmark = [pytest.mark.gl, pytest.mark.skipif(
    VIEW3DSCENE is None or XVFB_RUN is None,
    reason="view3dscene or xvfb-run missing (apt-get install view3dscene xvfb xauth)")]


@pytest.fixture(scope="module")
def baked(tmp_path_factory, room_path):
    from gpubake.exchange.gltf import load_gltf
    from gpubake.layout import LayoutOptions, make_charts, pack_charts
    from gpubake.pipeline import export_mesh

    out = tmp_path_factory.mktemp("roomv") / "out"
    args = ["--atlas-size", "1024", "--texel-size", "0.05", "--max-error", "0"]
    assert main(["bake", str(room_path), "-o", str(out), "--format", "vrml,x3d,gltf", "-q",
                 *args]) == 0
    rep = json.loads((out / "report.json").read_text())
    # the same layout again (deterministic; minimisation off) for the NumPy render
    scene = load_gltf(room_path)
    opts = LayoutOptions(atlas_size=1024, texel_size=0.05)
    layout = pack_charts(scene, make_charts(scene, opts), opts)
    mesh = export_mesh(scene, layout, tuple(rep["atlases"]["files"]))
    return out, rep, mesh


@pytest.mark.parametrize("name", ["room.wrl", "room.x3dv", "room.x3d", "room.glb"])
def test_room_in_view3dscene(baked, name, tmp_path):
    from gpubake.render import render

    out, rep, mesh = baked
    assert name in rep["outputs"]
    shot, warnings = view3dscene_shot(str(out), name, 640, 480, tmp_path)
    assert warnings == [], warnings
    mine, ids = render(mesh, str(out), 640, 480, cull_back=True, return_ids=True)
    stats = compare(shot, mine, ids, mesh)
    print(name, json.dumps(stats))
    assert stats["pixels"] > 0.5 * 640 * 480
    assert stats["mean"] <= 1.0 and stats["p99"] <= 4 and stats["p999"] <= 8, stats
