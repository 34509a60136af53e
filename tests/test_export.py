"""Exporters (VRML97, X3D classic/XML, glTF binary) and the NumPy renderer.

The scene is synthetic (no bake pipeline): a 4 x 2.5 x 3 m box room seen from
inside, a 0.8 m box standing in it (second page) and a single-sided panel
seen from behind, every face textured with a patterned chart of a page image.
:func:`room_scene` is shared with ``test_viewers.py``; the parsers of the written
files are in ``tests/helpers/vrml_parse.py``.
"""

from __future__ import annotations

import gzip
import math
import os
import re

import numpy as np
import pytest

from gpubake.exchange import common as C
from gpubake.exchange.gltf_out import write_glb
from gpubake.exchange.vrml import write_vrml
from gpubake.exchange.x3d import write_x3d
from gpubake.render import load_pages, render
from gpubake.stages import Camera, ExportMesh
from tests.helpers.vrml_parse import (
    glb_accessor,
    read_glb,  # also imported from here by test_viewers.py
    shapes_from_classic,
    shapes_from_glb,
    shapes_from_xml,
)

# ---------------------------------------------------------------- the scene

DENSITY = 10.0  # texels per metre
PAD = 2  # gutter texels around each chart (pattern continued)


def _quad_grid(o, a, b, n):
    """Triangles of the parallelogram o + s*a + t*b, s,t in [0,1], n x n cells,
    counter-clockwise seen from the side a x b points to; also (s, t) per corner."""
    o, a, b = (np.asarray(x, np.float64) for x in (o, a, b))
    tris, st = [], []
    for i in range(n):
        for j in range(n):
            s0, s1, t0, t1 = i / n, (i + 1) / n, j / n, (j + 1) / n
            c = [(s0, t0), (s1, t0), (s1, t1), (s0, t1)]
            for tri in ((0, 1, 2), (0, 2, 3)):
                st.append([c[k] for k in tri])
                tris.append([o + c[k][0] * a + c[k][1] * b for k in tri])
    return np.array(tris), np.array(st)


def _pattern(kind, lx, ly):
    """Chart pattern: smooth gradients + coarse checker, distinct per chart."""
    chk = ((np.floor(lx / 6) + np.floor(ly / 6)) % 2)[..., None]
    base = np.stack(
        [
            0.15 + 0.7 * (lx % 37) / 37,
            0.15 + 0.7 * (ly % 29) / 29,
            np.full_like(lx, 0.2 + 0.6 * ((kind * 0.37) % 1.0)),
        ],
        axis=-1,
    )
    return np.clip(base * (0.75 + 0.25 * chk), 0, 1)


def room_scene(folder, *, subdiv=3, chunk_faces=20000):
    """Write the page PNGs into ``folder``; return the ExportMesh."""
    import OpenImageIO as oiio

    L, H, D = 4.0, 2.5, 3.0
    # (origin, a, b): a x b points into the room (walls/floor/ceiling) or out of
    # the box; each is one object / one chart
    room = [
        ("floor", (0, 0, 0), (0, 0, D), (L, 0, 0)),
        ("ceiling", (0, H, 0), (L, 0, 0), (0, 0, D)),
        ("wall_back", (0, 0, 0), (L, 0, 0), (0, H, 0)),
        ("wall_front", (L, 0, D), (-L, 0, 0), (0, H, 0)),
        ("wall_left", (0, 0, D), (0, 0, -D), (0, H, 0)),
        ("wall_right", (L, 0, 0), (0, 0, D), (0, H, 0)),
    ]
    bx, bz, s, bh = 2.4, 1.0, 0.8, 0.8
    box = [
        ("box_top", (bx, bh, bz), (0, 0, s), (s, 0, 0)),
        ("box_front", (bx, 0, bz + s), (s, 0, 0), (0, bh, 0)),
        ("box_left", (bx, 0, bz), (0, 0, s), (0, bh, 0)),
        ("box_back", (bx + s, 0, bz), (-s, 0, 0), (0, bh, 0)),
        ("box_right", (bx + s, 0, bz + s), (0, 0, -s), (0, bh, 0)),
    ]
    # single-sided panel, its shown side facing the back wall: the camera sees
    # its back (only visible with solid FALSE / doubleSided)
    panel = [("panel", (2.0, 0.3, 1.6), (-0.8, 0, 0), (0, 1.2, 0))]
    pages = [(128, 128), (64, 32)]
    groups = [(0, room), (1, box + panel)]
    images = [np.zeros((h, w, 3)) for w, h in pages]
    pos, uv, page, obj, names = [], [], [], [], []
    for p, faces in groups:
        pw, ph = pages[p]
        cx = cy = PAD
        row_h = 0
        for name, o, a, b in faces:
            la, lb = np.linalg.norm(a), np.linalg.norm(b)
            cw, ch = math.ceil(la * DENSITY), math.ceil(lb * DENSITY)
            if cx + cw + PAD > pw:
                cx, cy = PAD, cy + row_h + 2 * PAD
                row_h = 0
            assert cy + ch + PAD <= ph, "test atlas too small"
            tris, st = _quad_grid(o, a, b, subdiv)
            x = cx + st[..., 0] * la * DENSITY
            y = cy + (1 - st[..., 1]) * lb * DENSITY  # b up in the world = up in the image
            pos.append(tris)
            uv.append(np.stack([x / pw, y / ph], axis=-1))
            page.append(np.full(len(tris), p))
            obj.append(np.full(len(tris), len(names)))
            # the chart and its gutter: pattern in chart-local texel coordinates
            y0, y1, x0, x1 = cy - PAD, cy + ch + PAD, cx - PAD, cx + cw + PAD
            ly, lx = np.mgrid[y0:y1, x0:x1] + 0.5
            images[p][y0:y1, x0:x1] = _pattern(len(names), lx - cx, ly - cy)
            names.append(name)
            cx += cw + 2 * PAD
            row_h = max(row_h, ch)
    files = []
    for p, img in enumerate(images):
        fname = f"atlas_{p:03d}.png"
        out = oiio.ImageOutput.create(fname)
        px = np.clip(np.rint(img * 255), 0, 255).astype(np.uint8)
        out.open(os.path.join(folder, fname), oiio.ImageSpec(px.shape[1], px.shape[0], 3, "uint8"))
        out.write_image(px)
        out.close()
        files.append(fname)
    cam = Camera(
        position=(0.7, 1.3, 2.6),
        target=(3.1, 0.7, 0.5),
        up=(0.0, 1.0, 0.0),
        yfov_rad=math.radians(60.0),
        aspect=4.0 / 3.0,
        name="overview",
    )
    return ExportMesh(
        positions=np.concatenate(pos),
        page_uv=np.concatenate(uv),
        page=np.concatenate(page).astype(np.int32),
        object_id=np.concatenate(obj).astype(np.int32),
        object_names=tuple(names),
        page_files=tuple(files),
        page_sizes=np.array(pages, np.int32),
        camera=cam,
    )


def random_scene(folder, n=300, seed=1):
    """Disjoint random triangles, negative and large coordinates, three pages
    (one of them unused), several objects; page images written into ``folder``."""
    import OpenImageIO as oiio

    rng = np.random.default_rng(seed)
    pos = rng.normal(size=(n, 3, 3)) * np.array([50.0, 3.0, 0.2]) + np.array([-120.0, 7.5, 0.0])
    # some corners shared (same position and uv) to exercise welding
    pos[1::3, 0] = pos[0::3, 0][: pos[1::3].shape[0]]
    uv = rng.uniform(size=(n, 3, 2))
    uv[1::3, 0] = uv[0::3, 0][: uv[1::3].shape[0]]
    page = rng.integers(0, 2, n).astype(np.int32)
    page[1::3] = page[0::3][: page[1::3].shape[0]]
    sizes = [(256, 64), (32, 512), (16, 16)]
    files = []
    for p, (w, h) in enumerate(sizes):
        fname = f"rand page {p}.png"  # a space: must be %-escaped in URLs
        px = rng.integers(0, 256, (h, w, 3)).astype(np.uint8)
        out = oiio.ImageOutput.create(fname)
        out.open(os.path.join(folder, fname), oiio.ImageSpec(w, h, 3, "uint8"))
        out.write_image(px)
        out.close()
        files.append(fname)
    cam = Camera((1.0, 2.0, 3.0), (1.0, -5.0, 3.0), (0.0, 0.0, -1.0), 0.9, 0.6, "down")
    return ExportMesh(
        positions=pos,
        page_uv=uv,
        page=page,
        object_id=rng.integers(0, 4, n).astype(np.int32),
        object_names=("a", "b", "c", "d"),
        page_files=tuple(files),
        page_sizes=np.array(sizes, np.int32),
        camera=cam,
    )


def expected_order(mesh):
    return np.lexsort((np.arange(len(mesh.page)), mesh.object_id, mesh.page))


def assert_same_faces(mesh, shapes, page_of, pos_tol, uv_tol_texels=0.01):
    """The shapes hold exactly the mesh's faces, in page/object order, corner order kept."""
    order = expected_order(mesh)
    pos = np.concatenate([s[1] for s in shapes])
    uv = np.concatenate([s[2] for s in shapes])
    pages = np.concatenate([np.full(len(s[1]), page_of(s[0])) for s in shapes])
    assert len(pos) == len(mesh.positions), "face count"
    np.testing.assert_array_equal(pages, mesh.page[order])
    np.testing.assert_allclose(pos, mesh.positions[order], rtol=0, atol=pos_tol)
    texel = np.abs(uv - mesh.page_uv[order]) * mesh.page_sizes[pages][:, None, :]
    assert texel.max() < uv_tol_texels, f"texcoords off by {texel.max():.4f} texel"


def _pos_tol(mesh):
    return C.scene_extent(mesh.positions) * C.POSITION_REL_PRECISION + 1e-12


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    folder = tmp_path_factory.mktemp("room")
    return str(folder), room_scene(str(folder))


@pytest.fixture(scope="module")
def rand(tmp_path_factory):
    folder = tmp_path_factory.mktemp("rand")
    return str(folder), random_scene(str(folder))


# ---------------------------------------------------------------- number formatting, welding


def _ref_fixed(q, d):
    # exact reference from integer string arithmetic
    a = str(abs(int(q))).rjust(d + 1, "0")
    ip, fp = (a[:-d], a[-d:]) if d else (a, "")
    fp = fp.rstrip("0")
    s = ip + ("." + fp if fp else "")
    return ("-" + s) if q < 0 else s


def test_encode_rows_exact_and_compact():
    rng = np.random.default_rng(0)
    for d in (0, 1, 3, 6, 9):
        q = np.concatenate([rng.integers(-(10**12), 10**12, 300), [0, 1, -1, 10**d, -(10**d)]])
        q = q[: len(q) // 3 * 3].reshape(-1, 3)
        text = C.encode_rows(q, d)
        lines = text.split("\n")
        assert lines[-1] == "" and len(lines) == len(q) + 1
        for row, line in zip(q, lines[:-1], strict=False):
            assert line.split(" ") == [_ref_fixed(x, d) for x in row]
            for tok in line.split(" "):
                assert tok != "-0" and not tok.endswith(".")
                assert "." not in tok or not tok.endswith("0")
    assert C.encode_rows(np.array([[1250, -2000, 5]]), 3) == "1.25 -2 0.005\n"
    assert C.face_index_text(np.array([[0, 1, 2], [2, 3, 10]])) == "0 1 2 -1\n2 3 10 -1\n"


def test_precisions():
    assert C.texcoord_decimals(1024) == 6  # 0.5e-6 * 1024 = 0.0005 texel
    assert C.texcoord_decimals(100) == 4
    for size in (1, 7, 64, 1000, 4096, 16384):
        d = C.texcoord_decimals(size)
        assert 0.5 * 10.0**-d * size <= C.TEXEL_PRECISION / 2
    assert C.position_decimals(4.0) == 5  # step 1e-5 <= 4e-5
    assert C.position_decimals(100.0) == 3
    assert C.position_decimals(1e6) == 0


def test_weld_shares_equal_corners_only():
    pos = np.array([[[0, 0, 0], [1, 0, 0], [1, 1, 0]], [[0, 0, 0], [1, 1, 0], [0, 1, 0]]], float)
    uv = np.array([[[0, 0], [1, 0], [1, 1]], [[0, 0], [1, 1], [0, 1]]], float)
    pq, tq, tris = C.weld(pos, uv, 3, 3)
    assert len(pq) == 4
    np.testing.assert_array_equal(tris, [[0, 1, 2], [0, 2, 3]])
    uv2 = uv.copy()
    uv2[1, 0] = (0.5, 0.5)  # same position, other texcoord: not shared
    pq, tq, tris = C.weld(pos, uv2, 3, 3)
    assert len(pq) == 5
    # equal after rounding to the output precision: shared
    pos3 = pos.copy()
    pos3[1, 0, 0] += 4e-4
    assert len(C.weld(pos3, uv, 3, 3)[0]) == 4
    assert len(C.weld(pos3, uv, 4, 3)[0]) == 5


def test_room_welding(room):
    folder, mesh = room
    shapes = C.welded_shapes(mesh)
    # 12 objects, each a 3 x 3 grid of quads: 16 shared corners each
    assert sum(s.vertex_count for s in shapes) == 12 * 16
    for s in shapes:
        rows = np.concatenate([s.pos_q, s.uv_q], axis=1)
        assert len(np.unique(rows, axis=0)) == len(rows)


def test_chunks_per_page(rand):
    _, mesh = rand
    chunks = C.shape_chunks(mesh, 7)
    for p in (0, 1):
        n = int((mesh.page == p).sum())
        mine = [f for q, f in chunks if q == p]
        assert len(mine) == -(-n // 7) and all(len(f) <= 7 for f in mine)
    allf = np.concatenate([f for _, f in chunks])
    np.testing.assert_array_equal(allf, expected_order(mesh))


# ---------------------------------------------------------------- cameras


def _rotate(axis, angle, v):
    axis = np.asarray(axis) / np.linalg.norm(axis)
    v = np.asarray(v, float)
    return (
        v * math.cos(angle)
        + np.cross(axis, v) * math.sin(angle)
        + axis * np.dot(axis, v) * (1 - math.cos(angle))
    )


def _quat_rotate(q, v):
    x, y, z, w = q
    u = np.array([x, y, z])
    return 2 * np.dot(u, v) * u + (w * w - np.dot(u, u)) * v + 2 * w * np.cross(u, v)


CAMERAS = [
    ((0, 0, 0), (0, 0, -1), (0, 1, 0)),  # identity
    ((0, 0, 0), (0, 0, 1), (0, 1, 0)),  # turned round: angle pi
    ((1, 2, 3), (1, -5, 3), (0, 0, -1)),  # straight down
    ((1, 2, 3), (1, 9, 3), (1, 0, 0)),  # straight up
    ((0.7, 1.3, 2.6), (3.1, 0.7, 0.5), (0, 1, 0)),
    ((0, 0, 0), (-1, 0, 0), (0, 1, 0.3)),  # up not orthogonal
    ((0, 0, 0), (1, 0, 0), (0, -1, 0)),  # upside down
]


@pytest.mark.parametrize("pos,target,up", CAMERAS)
def test_viewpoint_orientation(pos, target, up):
    cam = Camera(pos, target, up, 0.8)
    right, up_o, fwd = C.camera_frame(cam)
    v = C.view_params(cam)
    np.testing.assert_allclose(_rotate(v.axis, v.angle, (0, 0, -1)), fwd, atol=1e-9)
    np.testing.assert_allclose(_rotate(v.axis, v.angle, (0, 1, 0)), up_o, atol=1e-9)
    assert 0 <= v.angle <= math.pi + 1e-12
    q = C.rotation_to_quaternion(C.camera_rotation(cam))
    np.testing.assert_allclose(_quat_rotate(q, np.array([0, 0, -1.0])), fwd, atol=1e-9)
    np.testing.assert_allclose(_quat_rotate(q, np.array([0, 1.0, 0])), up_o, atol=1e-9)
    assert np.dot(up_o, up) > 0


def test_min_fov():
    assert C.min_fov(Camera((0, 0, 0), (0, 0, -1), (0, 1, 0), 1.0, 4 / 3)) == 1.0
    portrait = Camera((0, 0, 0), (0, 0, -1), (0, 1, 0), 1.0, 0.5)
    assert C.min_fov(portrait) == pytest.approx(2 * math.atan(math.tan(0.5) * 0.5))
    hf, vf = C.fovs_for_window(C.min_fov(portrait), 100, 200)
    assert vf == pytest.approx(1.0) and hf == pytest.approx(C.min_fov(portrait))


# ---------------------------------------------------------------- VRML


def test_vrml_structure_and_round_trip(rand):
    folder, mesh = rand
    path = os.path.join(folder, "rand.wrl")
    assert write_vrml(path, mesh, chunk_faces=40) == [path]
    text = open(path, encoding="utf-8").read()
    assert text.startswith("#VRML V2.0 utf8\n")
    assert not re.search(r"\b(Material|Color)\b", text)
    assert not os.listdir(folder) or not any(f.endswith(".tmp") for f in os.listdir(folder))
    nodes, defs, shapes = shapes_from_classic(text)
    types = [n["type"] for n in nodes]
    assert types[:3] == ["WorldInfo", "NavigationInfo", "Viewpoint"]
    nav = nodes[1]["fields"]
    assert nav["type"] == ["WALK", "ANY"] and nav["headlight"] is False
    assert len(nav["avatarSize"]) == 3 and nav["speed"] > 0
    # one DEF Appearance per used page, USEd by the other shapes of the page
    assert sorted(defs) == ["page_000", "page_001"]
    assert text.count("DEF page_000 Appearance") == 1
    n_shapes = sum(-(-int((mesh.page == p).sum()) // 40) for p in (0, 1))
    assert len(shapes) == n_shapes and text.count("USE page_") == n_shapes - 2
    urls = {"rand%20page%200.png": 0, "rand%20page%201.png": 1}
    assert {s[0] for s in shapes} == set(urls)
    assert all(s[3]["solid"] is False for s in shapes)
    assert all(len(s[1]) <= 40 for s in shapes)
    assert_same_faces(mesh, shapes, urls.__getitem__, _pos_tol(mesh))
    # Viewpoint: the camera's position, look direction and min fov
    vp = nodes[2]["fields"]
    np.testing.assert_allclose(vp["position"], mesh.camera.position)
    ax, ang = vp["orientation"][:3], vp["orientation"][3]
    _, _, fwd = C.camera_frame(mesh.camera)
    np.testing.assert_allclose(_rotate(ax, ang, (0, 0, -1)), fwd, atol=1e-7)
    assert vp["fieldOfView"] == pytest.approx(C.min_fov(mesh.camera), abs=1e-8)
    assert vp["fieldOfView"] < mesh.camera.yfov_rad  # portrait camera: horizontal is smaller


def test_vrml_options(room):
    folder, mesh = room
    plain = os.path.join(folder, "opt.wrl")
    write_vrml(plain, mesh, collision=False, solid=True, scene_name='My "room"')
    text = open(plain, encoding="utf-8").read()
    nodes, _, shapes = shapes_from_classic(text)
    assert nodes[0]["fields"]["title"] == 'My "room"'
    coll = [n for n in nodes if n["type"] == "Collision"]
    assert len(coll) == 1 and coll[0]["fields"]["collide"] is False
    assert len(coll[0]["fields"]["children"]) == len(shapes) == 2
    assert nodes[1]["fields"]["type"] == ["FLY", "ANY"]  # no gravity without collisions
    assert all("solid" not in s[3] for s in shapes)  # default TRUE
    out = write_vrml(plain, mesh, gzip=True, collision=False, solid=True, scene_name='My "room"')
    assert out == [plain[:-4] + ".wrz"]
    with gzip.open(out[0], "rt", encoding="utf-8") as f:
        assert f.read() == text
    assert_same_faces(mesh, shapes, {"atlas_000.png": 0, "atlas_001.png": 1}.get, _pos_tol(mesh))


def test_vrml_compact_numbers(room):
    folder, mesh = room
    path = os.path.join(folder, "num.wrl")
    write_vrml(path, mesh)
    text = open(path).read()
    body = text[text.index("Shape") :]
    nums = re.findall(r"-?\d+\.\d+|-?\d+", body)
    assert nums and not [n for n in nums if "." in n and n.endswith("0")]
    assert "-0 " not in body and "-0\n" not in body
    # 128-texel page: 5 decimals; 4 m scene: 5 decimals
    assert max(len(n.split(".")[1]) for n in nums if "." in n) <= 5


def test_write_is_atomic(room, tmp_path):
    _, mesh = room
    path = tmp_path / "scene.glb"
    path.write_bytes(b"old")
    with pytest.raises(FileNotFoundError):  # pages are not in tmp_path
        write_glb(str(path), mesh)
    assert path.read_bytes() == b"old" and os.listdir(tmp_path) == ["scene.glb"]
    bad = ExportMesh(**{**mesh.__dict__, "page": mesh.page + 5})
    with pytest.raises(ValueError, match="page index"):
        write_vrml(str(tmp_path / "x.wrl"), bad)
    assert os.listdir(tmp_path) == ["scene.glb"]


def test_empty_mesh(tmp_path):
    m = ExportMesh(
        np.zeros((0, 3, 3)),
        np.zeros((0, 3, 2)),
        np.zeros(0, np.int32),
        np.zeros(0, np.int32),
        (),
        (),
        np.zeros((0, 2), np.int32),
        None,
    )
    for fn, name in ((write_vrml, "e.wrl"), (write_x3d, "e.x3dv"), (write_glb, "e.glb")):
        fn(str(tmp_path / name), m)
    shapes_from_classic((tmp_path / "e.wrl").read_text())
    doc, shapes = shapes_from_glb(str(tmp_path / "e.glb"))
    assert shapes == [] and "nodes" not in doc


# ---------------------------------------------------------------- X3D


def test_x3d_classic(rand):
    folder, mesh = rand
    path = os.path.join(folder, "rand.x3dv")
    write_x3d(path, mesh, chunk_faces=64, collision=False)
    text = open(path, encoding="utf-8").read()
    assert text.startswith("#X3D V3.2 utf8\nPROFILE Interchange\nCOMPONENT Navigation:2\n")
    assert not re.search(r"\b(Material|Color)\b", text)
    nodes, defs, shapes = shapes_from_classic(text)
    coll = [n for n in nodes if n["type"] == "Collision"]
    assert coll and coll[0]["fields"]["enabled"] is False
    urls = {"rand%20page%200.png": 0, "rand%20page%201.png": 1}
    assert_same_faces(mesh, shapes, urls.__getitem__, _pos_tol(mesh))
    # identical geometry text as VRML97
    write_vrml(os.path.join(folder, "same.wrl"), mesh, chunk_faces=64, collision=False)
    vrml = open(os.path.join(folder, "same.wrl")).read()
    assert text.split("Shape {", 1)[1] == vrml.split("Shape {", 1)[1]


def test_x3d_xml(rand):
    folder, mesh = rand
    path = os.path.join(folder, "rand.x3d")
    write_x3d(path, mesh, encoding="xml", chunk_faces=50)
    root, shapes = shapes_from_xml(open(path, encoding="utf-8").read())
    urls = {"rand%20page%200.png": 0, "rand%20page%201.png": 1}
    assert_same_faces(mesh, shapes, urls.__getitem__, _pos_tol(mesh))
    assert all(s[3].get("solid") == "false" for s in shapes)
    nav = root.find("Scene/NavigationInfo")
    assert nav.get("type") == '"WALK" "ANY"' and nav.get("headlight") == "false"
    vp = root.find("Scene/Viewpoint")
    assert float(vp.get("fieldOfView")) == pytest.approx(C.min_fov(mesh.camera), abs=1e-8)
    assert len(root.findall(".//Appearance[@DEF]")) == 2
    with pytest.raises(ValueError):
        write_x3d(path, mesh, encoding="json")


# ---------------------------------------------------------------- glTF


def test_glb_round_trip(rand):
    folder, mesh = rand
    path = os.path.join(folder, "rand.glb")
    write_glb(path, mesh, chunk_faces=70)
    doc, shapes = shapes_from_glb(path)
    assert doc["extensionsUsed"] == ["KHR_materials_unlit"]
    assert "extensionsRequired" not in doc
    for m in doc["materials"]:
        assert m["extensions"] == {"KHR_materials_unlit": {}} and m["doubleSided"] is True
    assert doc["samplers"] == [
        {"magFilter": 9729, "minFilter": 9987, "wrapS": 33071, "wrapT": 33071}
    ]
    _, binary = read_glb(path)
    for i, img in enumerate(doc["images"]):
        v = doc["bufferViews"][img["bufferView"]]
        data = binary[v["byteOffset"] : v["byteOffset"] + v["byteLength"]]
        assert data == open(os.path.join(folder, mesh.page_files[i]), "rb").read()
        assert img["mimeType"] == "image/png"
    for a in doc["accessors"]:
        if a["type"] == "VEC3":
            pos = glb_accessor(doc, binary, doc["accessors"].index(a))
            assert a["min"] == [float(x) for x in pos.min(axis=0)]
            assert a["max"] == [float(x) for x in pos.max(axis=0)]
        if a["type"] == "SCALAR":
            assert a["componentType"] == 5123
    assert_same_faces(mesh, shapes, lambda m: m, _pos_tol(mesh) + 1e-4)
    # the camera node looks along the camera's direction
    cam_node = next(n for n in doc["nodes"] if "camera" in n)
    _, up, fwd = C.camera_frame(mesh.camera)
    np.testing.assert_allclose(
        _quat_rotate(cam_node["rotation"], np.array([0, 0, -1.0])), fwd, atol=1e-9
    )
    np.testing.assert_allclose(cam_node["translation"], mesh.camera.position)
    persp = doc["cameras"][0]["perspective"]
    assert persp["yfov"] == mesh.camera.yfov_rad and 0 < persp["znear"] < persp["zfar"]


def big_mesh(n_faces, folder):
    """Disjoint triangles (no welding): 3 vertices per face, one page."""
    rng = np.random.default_rng(5)
    pos = rng.uniform(-1, 1, (n_faces, 3, 3))
    uv = rng.uniform(0, 1, (n_faces, 3, 2))
    import OpenImageIO as oiio

    out = oiio.ImageOutput.create("big.png")
    out.open(os.path.join(folder, "big.png"), oiio.ImageSpec(8, 8, 3, "uint8"))
    out.write_image(np.full((8, 8, 3), 200, np.uint8))
    out.close()
    return ExportMesh(
        pos,
        uv,
        np.zeros(n_faces, np.int32),
        np.zeros(n_faces, np.int32),
        ("x",),
        ("big.png",),
        np.array([[8, 8]], np.int32),
        None,
    )


def test_glb_uint32_indices(tmp_path):
    mesh = big_mesh(21900, str(tmp_path))  # 65700 vertices
    write_glb(str(tmp_path / "big.glb"), mesh, chunk_faces=30000)
    doc, shapes = shapes_from_glb(str(tmp_path / "big.glb"))
    assert doc["accessors"][2]["componentType"] == 5125
    write_glb(str(tmp_path / "small.glb"), mesh, chunk_faces=21845)  # 65535 vertices
    doc, _ = shapes_from_glb(str(tmp_path / "small.glb"))
    assert [doc["accessors"][i]["componentType"] for i in (2, 5)] == [5123, 5123]
    assert "cameras" not in doc


# ---------------------------------------------------------------- the NumPy renderer


def test_render_texel_exact(tmp_path):
    """A quad filling the view exactly, its texture at one texel per pixel:
    every pixel centre samples a texel centre, so the render is the texture."""
    rng = np.random.default_rng(3)
    w, h = 48, 32
    tex = rng.integers(0, 256, (h, w, 3)).astype(np.uint8)
    fov = math.radians(50)
    zd = 2.0
    hy = zd * math.tan(fov / 2)
    hx = hy * w / h
    quad = np.array([[-hx, -hy, -zd], [hx, -hy, -zd], [hx, hy, -zd], [-hx, hy, -zd]])
    quv = np.array([[0, 1], [1, 1], [1, 0], [0, 0]], float)  # v down: top of image at +y
    tri = [[0, 1, 2], [0, 2, 3]]
    cam = Camera((0, 0, 0), (0, 0, -1), (0, 1, 0), fov, w / h)
    m = ExportMesh(
        quad[tri],
        quv[tri],
        np.zeros(2, np.int32),
        np.zeros(2, np.int32),
        ("q",),
        ("t.png",),
        np.array([[w, h]], np.int32),
        cam,
    )
    img = render(m, [tex], w, h)
    np.testing.assert_array_equal(img, tex)
    # seen from behind: still drawn unless culled
    back = ExportMesh(
        **{**m.__dict__, "positions": m.positions[:, ::-1], "page_uv": m.page_uv[:, ::-1]}
    )
    np.testing.assert_array_equal(render(back, [tex], w, h), tex)
    culled, ids = render(back, [tex], w, h, cull_back=True, return_ids=True)
    assert (ids == -1).all() and (culled == 0).all()
    assert (render(m, [tex], w, h, cull_back=True) == tex).all()


def test_render_room(room):
    """Triangles crossing the camera plane (floor, walls) and occlusion."""
    folder, mesh = room
    img, ids = render(mesh, folder, 160, 120, return_ids=True)
    assert (ids >= 0).all(), "a closed room covers every pixel"
    assert img.dtype == np.uint8 and img.shape == (120, 160, 3)
    names = np.array(mesh.object_names)[mesh.object_id[ids]]
    assert names[60, 50] == "panel"  # in front of the far walls
    assert names[119, 80] == "floor" and names[0, 80] == "ceiling"
    # the single-sided panel is seen from behind: gone with back-face culling
    _, ids2 = render(mesh, load_pages(mesh, folder), 160, 120, return_ids=True, cull_back=True)
    assert "panel" not in set(np.array(mesh.object_names)[mesh.object_id[ids2]].ravel())


@pytest.mark.parametrize("scale", [10, 10**7, 2**40, 2**62])
def test_packed_keys_keep_the_rows_order_and_equality(scale):
    """The welding's keys: the same stable order as a lexsort of the columns, and equal
    keys exactly for equal rows (wide columns fall back to the columns themselves)."""
    rng = np.random.default_rng(scale % 97)
    rows = rng.integers(-scale, scale, (3000, 5), dtype=np.int64)
    rows[1000:1500] = rows[:500]  # repeated rows
    rows[::7, 2] = rows[0, 2]  # repeated values in a column
    keys = C.packed_keys(rows)
    assert len(keys) <= 5 and (scale >= 2**40 or len(keys) < 5)
    want = np.lexsort(rows.T[::-1])
    got = np.lexsort(keys[::-1])
    assert np.array_equal(want, got)
    srt, ks = rows[want], np.stack([k[want] for k in keys], axis=1)
    assert np.array_equal((srt[1:] != srt[:-1]).any(axis=1), (ks[1:] != ks[:-1]).any(axis=1))


# ---------------------------------------------------------------- names, titles, far scenes
def test_glb_far_from_the_origin_keeps_float32_precision(rand, tmp_path):
    """A scene 10^6 m from the origin (georeferenced): its .glb vertices are measured from
    the centre of its bounds (the nodes' translation), not stored absolute as float32,
    which put them on a 6 - 12 cm grid there."""
    import dataclasses
    import shutil

    folder, mesh = rand
    for f in mesh.page_files:
        shutil.copy(os.path.join(folder, f), tmp_path / f)
    far = dataclasses.replace(mesh, positions=mesh.positions + np.array([1e6, 0.0, 2e6]))
    path = str(tmp_path / "far.glb")
    write_glb(path, far, chunk_faces=70)
    doc, shapes = shapes_from_glb(path)
    assert {tuple(n["translation"]) for n in doc["nodes"] if "mesh" in n} == {
        tuple(np.round((far.positions.reshape(-1, 3).min(0) + far.positions.reshape(-1, 3).max(0))
                       / 2))}
    assert_same_faces(far, shapes, lambda m: m, 1e-3)  # float32 steps of a ~300 m scene
    near = str(tmp_path / "near.glb")
    write_glb(near, mesh, chunk_faces=70)
    assert not [n for n in read_glb(near)[0]["nodes"] if "translation" in n and "mesh" in n]
    # VRML and X3D: the points relative to a Transform, the sum the same decimals exactly
    urls = {"rand%20page%200.png": 0, "rand%20page%201.png": 1}
    centre = np.round((far.positions.reshape(-1, 3).min(0) + far.positions.reshape(-1, 3)
                       .max(0)) / 2)
    for name, parse in (("far.wrl", lambda t: shapes_from_classic(t)[2]),
                        ("far.x3dv", lambda t: shapes_from_classic(t)[2]),
                        ("far.x3d", lambda t: shapes_from_xml(t)[1])):
        path = str(tmp_path / name)
        if name.endswith(".wrl"):
            write_vrml(path, far, chunk_faces=40)
        else:
            write_x3d(path, far, encoding="xml" if name.endswith(".x3d") else "classic",
                      chunk_faces=40)
        text = open(path, encoding="utf-8").read()
        assert f"translation{'=' if name.endswith('.x3d') else ' '}" in text
        assert " ".join(str(int(v)) for v in centre) in text
        # the parsers add the Transform's translation: points written absolute would be
        # off by it
        assert_same_faces(far, parse(text), urls.__getitem__, _pos_tol(far))
    assert "Transform" not in open(write_vrml(str(tmp_path / "n.wrl"), mesh)[0]).read()


def test_every_format_names_the_scene_alike_and_xml_stays_well_formed(rand, tmp_path):
    """The title inside every output is the output stem (room.x3d: it lost '.x3d' in
    some formats only); a stem that is not UTF-8 shows U+FFFD (the writers failed), and
    control characters in a name become spaces in XML, which cannot hold them (X3D
    browsers refused the file); a stem near 255 bytes still writes (its temporary file's
    name was longer)."""
    import json
    import shutil
    import xml.etree.ElementTree as ET

    from gpubake.exchange.export import export

    folder, mesh = rand
    import dataclasses

    cam = dataclasses.replace(mesh.camera, name="cam\x01era\x00")
    mesh = dataclasses.replace(mesh, camera=cam)
    stems = {"dots": "room.x3d", "latin1": os.fsdecode(b"K\xfcche"), "ctrl": "a\x01b",
             "long": "x" * 245}
    want = {"dots": "room.x3d", "latin1": "K\ufffdche", "ctrl": "a b", "long": "x" * 245}
    for key, stem in stems.items():
        out = tmp_path / key
        out.mkdir()
        for f in mesh.page_files:
            shutil.copy(os.path.join(folder, f), out / f)
        formats = ("vrml", "x3d", "gltf", "html") if key != "long" else ("vrml", "x3d")
        names = export(formats, out, stem, mesh, collision=False)
        assert all((out / n).is_file() for n in names), names
        titles = [re.search(r'title "(.*?)"', (out / f"{stem}.wrl").read_text()).group(1),
                  re.search(r'title "(.*?)"', (out / f"{stem}.x3dv").read_text()).group(1)]
        root = ET.parse(out / f"{stem}.x3d").getroot()  # well-formed
        titles.append(root.find(".//WorldInfo").get("title"))
        assert root.find(".//Viewpoint").get("description") == "cam era "
        assert root.find(".//Collision").get("enabled") == "false"  # --no-collision too
        assert "Collision" in (out / f"{stem}.x3dv").read_text()
        if "gltf" in formats:
            titles.append(read_glb(str(out / f"{stem}.glb"))[0]["scenes"][0]["name"])
            page = (out / "index.html").read_text(encoding="utf-8")
            config = re.search(r'id="gpubake-config">(.*?)</script>', page, re.S).group(1)
            titles.append(json.loads(config)["title"])
        assert set(titles) == {want[key]}, (key, titles)


def test_a_camera_without_up_looking_along_the_up_axis_gets_one():
    """A file's camera that names no up vector (extras.camera; the scene's up axis,
    +Z turned with --up z) may look straight down: a plan view. It is accepted and the
    writers choose the image's top (-Z, or +X when the view runs along Z); an up the
    file gives along the view is refused when the scene is built."""
    from gpubake.errors import SceneDataError
    from gpubake.exchange.gltf import check_camera
    from gpubake.exchange.upaxis import turn_camera

    down = Camera((0.0, 5.0, 0.0), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0), 0.9, up_default=True)
    check_camera("f.glb", down)
    right, up, fwd = C.camera_frame(down)
    assert np.allclose(fwd, [0, -1, 0]) and np.allclose(up, [0, 0, -1])
    assert abs(np.dot(right, up)) < 1e-12 and abs(np.dot(up, fwd)) < 1e-12
    # +Z up file, plan view: turned, the up stays a default and the frame exists
    zdown = Camera((0.0, 0.0, 5.0), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0), 0.9, up_default=True)
    turned = turn_camera(zdown, "z")
    assert turned.up_default and np.allclose(C.camera_frame(turned)[2], [0, -1, 0])
    given = Camera((0.0, 5.0, 0.0), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0), 0.9)
    with pytest.raises(SceneDataError, match="the up vector is zero or along the view"):
        check_camera("f.glb", given)


def test_text_utf8_cannot_hold_is_replaced_in_vrml(rand, tmp_path):
    """A camera named with a JSON escape of a lone surrogate ("\\ud800") loads; its VRML
    string shows U+FFFD (the writer failed after the bake)."""
    import dataclasses

    folder, mesh = rand
    mesh = dataclasses.replace(mesh, camera=dataclasses.replace(mesh.camera, name="c\ud800"))
    path = os.path.join(folder, "sur.wrl")
    write_vrml(path, mesh)
    assert 'description "c\ufffd"' in open(path, encoding="utf-8").read()
