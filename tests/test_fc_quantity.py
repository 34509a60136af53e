"""False colours of illuminance (``--fc-quantity illuminance``, isolux maps as Radiance
``falsecolor -i``): the bands follow the photometric Y of E of the side shown, in lux,
whatever the material (colour, kd, ktd, texture, self-luminance).

Expected band colours are computed here from the scene (an analytic gradient, and the
room's per-vertex E interpolated at texel centres) and compared texel by texel with
the baked PNG pages; texels whose expected value lies within ``EDGE_LUX`` of a band
edge are left out (the bake's float32 interpolation may fall on either side).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from gpubake.colour import y_weights
from gpubake.errors import OptionError
from gpubake.falsecolor import illuminance_scene, load_table
from gpubake.layout import make_charts, pack_charts
from gpubake.options import build_options, false_color_table
from gpubake.pipeline import bake
from gpubake.synth import (
    MaterialSpec,
    MeshSpec,
    SceneSpec,
    TextureSpec,
    build_gltf,
    glb_bytes,
    quad_grid,
)

ROOM = Path(__file__).resolve().parents[2] / "shared" / "scenes" / "room.glb"
# float32 interpolation of E (relative ~1e-7 of the face's largest corner value, a few
# thousand lux here) and kd = pi in float32 (3e-8): a texel this close to a band edge
# may land in either band
EDGE_LUX = 0.05


def _png(path: Path) -> np.ndarray:
    """(H, W, 3) uint8 of a PNG page, row 0 at the top."""
    import OpenImageIO as oiio

    px = oiio.ImageBuf(str(path)).get_pixels(oiio.UINT8)
    assert px is not None, path
    return np.asarray(px)[:, :, :3]


def _gradient_scene(tmp_path: Path) -> Path:
    """A 1 m quad, two-sided: E+ = 1000 x lux (grey), E- = 200 + 300 y lux; a coloured,
    textured, transmissive, self-luminous material that illuminance must ignore."""
    pos, tri = quad_grid(4, 4, size=(1.0, 1.0))
    ep = np.repeat(1000.0 * pos[:, :1], 3, axis=1)
    en = np.repeat(200.0 + 300.0 * pos[:, 1:2], 3, axis=1)
    checker = (np.indices((8, 8)).sum(0) % 2 * 200 + 30).astype(np.uint8)
    tex = TextureSpec(pixels=np.repeat(checker[:, :, None], 3, axis=2))
    mat = MaterialSpec(color=(0.3, 0.5, 0.7), kd=0.6, ktd=0.2, self_luminance=(50, 60, 70),
                       texture=0, double_sided=True)
    mesh = MeshSpec(positions=pos, indices=tri, e_pos=ep, e_neg=en, uv0=pos[:, :2] * 3.0,
                    uv1=pos[:, :2].copy(), name="quad")
    path = tmp_path / "gradient.glb"
    path.write_bytes(glb_bytes(*build_gltf(SceneSpec(meshes=[mesh], materials=[mat],
                                                     textures=[tex]))))
    return path


def _expected(layout, values, table) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Per page: (H, W, 3) uint8 expected band colours and (H, W) bool mask of texels
    whose centre lies strictly inside a face and not within EDGE_LUX of a band edge.
    values(face, bary (n, 3)) -> (n,) expected Y at those points."""
    pages = [np.zeros((int(h), int(w), 3), np.uint8) for w, h in layout.page_sizes]
    masks = [np.zeros((int(h), int(w)), bool) for w, h in layout.page_sizes]
    edges = np.array([b.min for b in table.bands] + [table.bands[-1].max])
    for f in range(layout.face_count):
        xy = layout.face_xy[f].astype(np.float64)
        lo = np.floor(xy.min(0)).astype(int)
        hi = np.ceil(xy.max(0)).astype(int)
        ii, jj = np.meshgrid(np.arange(lo[0], hi[0]), np.arange(lo[1], hi[1]))
        c = np.stack([ii.ravel() + 0.5, jj.ravel() + 0.5], 1)
        a, b, d = xy
        m = np.array([[b[0] - a[0], d[0] - a[0]], [b[1] - a[1], d[1] - a[1]]])
        if abs(np.linalg.det(m)) < 1e-12:
            continue
        st = np.linalg.solve(m, (c - a).T).T
        bary = np.stack([1 - st.sum(1), st[:, 0], st[:, 1]], 1)
        inside = (bary > 1e-6).all(1)
        if not inside.any():
            continue
        y = values(f, bary[inside])
        near = (np.abs(y[:, None] - edges[None, :]) < EDGE_LUX).any(1)
        col, row = ii.ravel()[inside][~near], jj.ravel()[inside][~near]
        y = y[~near]
        k = np.searchsorted(edges, y, side="right") - 1
        cols = np.array([b.color for b in table.bands] + [table.over], np.uint8)
        rgb = np.where((k < 0)[:, None], np.array(table.under, np.uint8),
                       cols[np.clip(k, 0, len(table.bands))])
        p = int(layout.face_page[f])
        pages[p][row, col] = rgb
        masks[p][row, col] = True
    return pages, masks


def _compare(out: Path, layout, values, table) -> int:
    pages, masks = _expected(layout, values, table)
    compared = 0
    for p, (want, mask) in enumerate(zip(pages, masks, strict=True)):
        got = _png(out / f"atlas_{p:03d}.png")
        bad = (got[mask] != want[mask]).any(1)
        assert not bad.any(), (p, int(bad.sum()), int(mask.sum()))
        compared += int(mask.sum())
    return compared


def _layout(scene_path: Path, opts):
    from gpubake.exchange.gltf import load_gltf

    scene = illuminance_scene(load_gltf(scene_path))
    charts = make_charts(scene, opts.layout)
    return scene, pack_charts(scene, charts, opts.layout)


@pytest.mark.gl
def test_analytic_gradient_both_sides(tmp_path, gl_session):
    scene_path = _gradient_scene(tmp_path)
    opts = build_options({"fc_max": 1000, "fc_steps": 10, "fc_quantity": "illuminance",
                          "atlas_size": 256, "texel_size": 0.01, "max_error": 0,
                          "quiet": True})
    report = bake(scene_path, tmp_path / "out", opts, gl=gl_session)
    scene, layout = _layout(scene_path, opts)
    assert layout.page_count == report["atlases"]["count"]
    assert set(layout.face_side.tolist()) == {0, 1}  # both sides baked
    pos = scene.positions[layout.face_tri]  # (F, 3, 3), corners in the scene's order
    rev = np.where(layout.face_side[:, None] == 1, [0, 2, 1], [0, 1, 2])

    def values(f, bary):
        p = bary @ pos[f][rev[f]]
        return 1000.0 * p[:, 0] if layout.face_side[f] == 0 else 200.0 + 300.0 * p[:, 1]

    table = false_color_table(opts)
    n = _compare(tmp_path / "out", layout, values, table)
    assert n > 0.9 * 2 * 100 * 100, n  # nearly every texel of both 100 x 100 charts
    doc = json.loads((tmp_path / "out" / "report.json").read_text())
    assert doc["options"]["fc_quantity"] == "illuminance"
    assert "lux" in json.dumps(doc["color"])


@pytest.mark.gl
@pytest.mark.skipif(not ROOM.is_file(), reason="../shared/scenes/room.glb is not here")
def test_room_bands_from_vertex_illuminance(tmp_path, gl_session):
    opts = build_options({"fc_max": 2000, "fc_steps": 8, "fc_log": 3,
                          "fc_quantity": "illuminance", "atlas_size": 1024,
                          "texel_size": 0.05, "max_error": 0, "quiet": True})
    bake(ROOM, tmp_path / "out", opts, gl=gl_session)
    scene, layout = _layout(ROOM, opts)
    wy = np.asarray(y_weights(opts.primaries), np.float64)
    rev = np.where(layout.face_side[:, None] == 1, [0, 2, 1], [0, 1, 2])
    t = layout.face_tri
    e = np.where(layout.face_side[:, None, None] == 1,
                 scene.e_neg[t[:, None], rev], scene.e_pos[t[:, None], rev]).astype(np.float64)
    y_corner = e @ wy  # (F, 3) CIE Y of the side shown at the corners

    def values(f, bary):
        return bary @ y_corner[f]

    n = _compare(tmp_path / "out", layout, values, false_color_table(opts))
    assert n > 30_000, n  # 38,574 on llvmpipe: most of the room's texels


@pytest.mark.gl
def test_illuminance_equals_luminance_of_a_grey_diffuse_scene(tmp_path, gl_session):
    """Untextured grey kd: L = c kd E / pi, so illuminance bands up to M lux are the
    luminance bands up to M c kd / pi cd/m2, texel for texel."""
    pos, tri = quad_grid(3, 3)
    ep = np.repeat(50.0 + 900.0 * pos[:, :1] * pos[:, 1:2], 3, axis=1)
    mat = MaterialSpec(color=(0.5, 0.5, 0.5), kd=0.8, double_sided=False)
    path = tmp_path / "grey.glb"
    path.write_bytes(glb_bytes(*build_gltf(SceneSpec(
        meshes=[MeshSpec(positions=pos, indices=tri, e_pos=ep, uv1=pos[:, :2].copy())],
        materials=[mat]))))
    base = {"fc_steps": 12, "atlas_size": 256, "texel_size": 0.01, "quiet": True}
    bake(path, tmp_path / "E", build_options({**base, "fc_max": 1000,
                                              "fc_quantity": "illuminance"}), gl=gl_session)
    bake(path, tmp_path / "L", build_options({**base, "fc_max": 1000 * 0.4 / np.pi}),
         gl=gl_session)
    a = _png(tmp_path / "E" / "atlas_000.png")
    b = _png(tmp_path / "L" / "atlas_000.png")
    assert a.shape == b.shape
    differ = (a != b).any(2).mean()
    assert differ < 1e-3, differ  # only texels on a band edge, within float rounding


def test_quantity_options_and_tables(tmp_path):
    lux = tmp_path / "lux.json"
    lux.write_text(json.dumps({"quantity": "Illuminance", "bands": [
        {"min": 0, "max": 100, "color": "#0000ff"}, {"min": 100, "max": 500,
                                                     "color": "#ff0000"}]}))
    t = load_table(lux)
    assert (t.quantity, t.unit) == ("illuminance", "lux")  # the unit follows the quantity
    opts = build_options({"false_color": str(lux), "fc_quantity": "illuminance"})
    assert false_color_table(opts).quantity == "illuminance"
    with pytest.raises(OptionError, match="quantity is 'illuminance'.*fc_quantity"):
        false_color_table(build_options({"false_color": str(lux)}))
    cd = tmp_path / "cd.csv"
    cd.write_text("min,max,color\n0,10,#000080\nquantity,,luminance\n")
    with pytest.raises(OptionError, match="quantity is 'luminance'"):
        false_color_table(build_options({"false_color": str(cd),
                                         "fc_quantity": "illuminance"}))
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"quantity": "exitance", "bands": [
        {"min": 0, "max": 1, "color": "#000000"}]}))
    with pytest.raises(OptionError, match="bad.json: 'quantity' is 'exitance'"):
        load_table(bad)
    with pytest.raises(OptionError, match="fc_quantity needs false colours"):
        build_options({"fc_quantity": "illuminance"})
    with pytest.raises(OptionError, match="unknown value"):
        build_options({"fc_max": 10, "fc_quantity": "radiance"})
    gen = false_color_table(build_options({"fc_max": 500, "fc_quantity": "illuminance"}))
    assert (gen.quantity, gen.unit) == ("illuminance", "lux")
    gen = false_color_table(build_options({"fc_max": 500}))
    assert (gen.quantity, gen.unit) == ("luminance", "cd/m2")


def test_cli_flag_and_exit_code(tmp_path, capsys):
    from gpubake.cli.main import main

    code = main(["bake", str(tmp_path / "none.glb"), "-o", str(tmp_path / "o"),
                 "--fc-quantity", "illuminance"])
    assert code == 2 and "--fc-quantity needs false colours" in capsys.readouterr().err
