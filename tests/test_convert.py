"""``gpubake convert MESH -o scene.glb``: OBJ, PLY, OFF and STL meshes (read by trimesh)
with per-vertex illuminance from PLY vertex properties or an --illuminance CSV/NPY,
materials from a JSON; the output loads with the regular loader and bakes.

Each corner of every converted triangle is checked against the row of the file's vertex
it came from (positions are unique in these meshes, so the corner's position names its
file vertex independently of how trimesh splits and reorders vertices)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from gpubake.cli import main
from gpubake.exchange.gltf import load_gltf
from gpubake.exchange.images import decode_image, write_image

trimesh = pytest.importorskip("trimesh")

FAST = ["--atlas-size", "256", "--texel-size", "0.05", "-q"]


def _rows_at_corners(scene, file_positions: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """(T, 3, k): the row of the file vertex at each corner of the loaded scene."""
    corners = scene.positions.reshape(-1, 3)
    d = np.abs(corners[:, None, :] - file_positions[None, :, :]).max(axis=2)
    assert (d.min(axis=1) < 1e-6).all()
    return rows[d.argmin(axis=1)].reshape(scene.positions.shape[0], 3, -1)


# ---------------------------------------------------------------- PLY written by trimesh
def _ply(tmp_path: Path, neg: bool = True, encoding: str = "binary",
         **broken) -> tuple[Path, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(5)
    pos, tri = _grid(4, 3)
    e = rng.uniform(1, 900, (len(pos), 6))
    m = trimesh.Trimesh(vertices=pos, faces=tri, process=False)
    names = ["illuminance_pos_r", "illuminance_pos_g", "illuminance_pos_b"]
    if neg:
        names += ["illuminance_neg_r", "illuminance_neg_g", "illuminance_neg_b"]
    for i, n in enumerate(names):
        m.vertex_attributes[n] = e[:, i].astype(np.float32)
    for n, (row, value) in broken.items():
        if value is None:
            m.vertex_attributes.pop(n)
        else:
            m.vertex_attributes[n][row] = value
    path = tmp_path / "mesh.ply"
    path.write_bytes(trimesh.exchange.ply.export_ply(m, encoding=encoding))
    return path, pos, e[:, :len(names)].astype(np.float32).astype(np.float64)


def _grid(nx: int, ny: int):
    xs, ys = np.meshgrid(np.linspace(0, 1.5, nx + 1), np.linspace(0, 1.0, ny + 1))
    pos = np.stack([xs.ravel(), np.zeros(xs.size), ys.ravel()], axis=1)  # y = 0 floor
    i = np.arange(xs.size).reshape(ny + 1, nx + 1)
    a, b, c, d = i[:-1, :-1].ravel(), i[:-1, 1:].ravel(), i[1:, 1:].ravel(), i[1:, :-1].ravel()
    return pos, np.concatenate([np.stack([a, c, b], 1), np.stack([a, d, c], 1)])


@pytest.mark.parametrize("encoding", ["binary", "ascii"])
def test_ply_written_by_trimesh_with_illuminance_properties(tmp_path, capsys, encoding):
    path, pos, e = _ply(tmp_path, encoding=encoding)
    # trimesh itself reads the custom properties back (raw PLY elements)
    back = trimesh.load(path, process=False)
    raw = back.metadata["_ply_raw"]["vertex"]["data"]
    assert np.array_equal(np.asarray(raw["illuminance_neg_b"]).reshape(-1), e[:, 5])
    out = tmp_path / "scene.glb"
    assert main(["convert", str(path), "-o", str(out)]) == 0
    assert "illuminance (E+ and E-)" in capsys.readouterr().out
    scene = load_gltf(out)
    got = _rows_at_corners(scene, pos, e)
    assert np.array_equal(scene.e_pos, got[:, :, :3].astype(np.float32))
    assert np.array_equal(scene.e_neg, got[:, :, 3:].astype(np.float32))
    assert scene.materials[0].double_sided  # negative-side illuminance: both sides
    assert json.loads(out.read_bytes()[20:20 + int.from_bytes(out.read_bytes()[12:16],
                                                             "little")])["asset"][
        "generator"] == "gpubake convert"
    # the output bakes (the float64 reference: no GL needed)
    assert main(["bake", str(out), "-o", str(tmp_path / "baked"), "--backend", "reference",
                 *FAST]) == 0
    rep = json.loads((tmp_path / "baked" / "report.json").read_text())
    assert rep["layout"]["back_faces"] > 0 and rep["input"]["has_illuminance_neg"]


def test_ply_property_errors(tmp_path, capsys):
    out = tmp_path / "scene.glb"
    path, _, _ = _ply(tmp_path, illuminance_pos_g=(7, np.nan))
    assert main(["convert", str(path), "-o", str(out)]) == 5
    assert f"{path}: vertex 7, property illuminance_pos_g: NaN/Inf" in capsys.readouterr().err
    path, _, _ = _ply(tmp_path, illuminance_neg_r=(3, -2.5))
    assert main(["convert", str(path), "-o", str(out)]) == 5
    assert ("vertex 3, property illuminance_neg_r: negative illuminance (value -2.5)"
            in capsys.readouterr().err)
    path, _, _ = _ply(tmp_path, neg=False, illuminance_pos_b=(0, None))
    assert main(["convert", str(path), "-o", str(out)]) == 5
    assert ("vertex property illuminance_pos_b is missing (the file has illuminance_pos_r, "
            "illuminance_pos_g)" in capsys.readouterr().err)
    # properties and --illuminance: one or the other
    path, pos, _ = _ply(tmp_path)
    np.save(tmp_path / "e.npy", np.ones((len(pos), 3)))
    assert main(["convert", str(path), "-o", str(out), "--illuminance",
                 str(tmp_path / "e.npy")]) == 2
    assert "has illuminance vertex properties already" in capsys.readouterr().err
    # neither
    m = trimesh.Trimesh(vertices=pos, faces=_grid(4, 3)[1], process=False)
    m.export(tmp_path / "bare.ply")
    assert main(["convert", str(tmp_path / "bare.ply"), "-o", str(out)]) == 5
    assert "no per-vertex illuminance: give --illuminance FILE" in capsys.readouterr().err
    assert not out.exists() and not list(tmp_path.glob(".scene*"))  # nothing half-written


# ---------------------------------------------------------------- OBJ + CSV / NPY
OBJ = """\
# two materials, texture coordinates with a seam at vertex 2, one normal
mtllib room.mtl
v 0 0 0
v 1 0 0
v 1 0 1
v 0 0 1
v 2 0 0
v 2 0 1
v 5 5 5
vt 0 0
vt 1 0
vt 1 1
vt 0 1
vt 0.5 0.25
vn 0 1 0
usemtl wood
f 1/1/1 4/4/1 3/3/1 2/2/1
usemtl lamp
f 2/5/1 3/3/1 6/2/1 5/1/1
"""


def _obj(tmp_path: Path) -> tuple[Path, np.ndarray]:
    (tmp_path / "room.obj").write_text(OBJ)
    (tmp_path / "room.mtl").write_text("newmtl wood\nKd 1 1 1\nnewmtl lamp\nKd 1 1 1\n")
    pos = np.array([[float(x) for x in ln.split()[1:]] for ln in OBJ.splitlines()
                    if ln.startswith("v ")])
    return tmp_path / "room.obj", pos


def test_obj_with_csv_illuminance_and_materials(tmp_path, capsys):
    path, pos = _obj(tmp_path)
    rng = np.random.default_rng(2)
    e = np.round(rng.uniform(0, 500, (len(pos), 6)), 3)
    with open(tmp_path / "e.csv", "w") as f:
        f.write("e_pos_r,e_pos_g,e_pos_b,e_neg_r,e_neg_g,e_neg_b\n")
        for row in e:
            f.write(",".join(f"{v:g}" for v in row) + "\n")
    tex = np.random.default_rng(4).integers(0, 256, (4, 4, 3), dtype=np.uint8)
    (tmp_path / "tex").mkdir()
    write_image(str(tmp_path / "tex" / "wood.png"), tex)
    (tmp_path / "mats.json").write_text(json.dumps({
        "default": {"kd": 0.5},
        "materials": {"wood": {"texture": "tex/wood.png", "kd": 0.7, "color": [1, 0.5, 0.25]},
                      "lamp": {"ktd": 0.3, "self_luminance": [500, 480, 450],
                               "double_sided": False}}}))
    out = tmp_path / "scene.glb"
    assert main(["convert", str(path), "-o", str(out), "--illuminance",
                 str(tmp_path / "e.csv"), "--materials", str(tmp_path / "mats.json")]) == 0
    capsys.readouterr()
    scene = load_gltf(out)
    assert scene.triangle_count == 4  # two quads, triangulated; vertex 7 unused
    got = _rows_at_corners(scene, pos, e)
    assert np.array_equal(scene.e_pos, got[:, :, :3].astype(np.float32))
    assert np.array_equal(scene.e_neg, got[:, :, 3:].astype(np.float32))
    mats = {m.name: m for m in scene.materials}
    assert (mats["wood"].kd, mats["wood"].ktd, mats["wood"].color) == (
        pytest.approx(0.7), 0.0, pytest.approx((1, 0.5, 0.25)))
    assert mats["wood"].double_sided and not mats["lamp"].double_sided  # 6 columns: default
    assert mats["lamp"].self_luminance == (500, 480, 450) and mats["lamp"].ktd == pytest.approx(0.3)
    # the texture is the PNG's own image, and its coordinates are glTF's (v down)
    assert len(scene.textures) == 1
    png = decode_image((tmp_path / "tex" / "wood.png").read_bytes(), ".png")
    assert np.array_equal(scene.textures[0].pixels, png)
    vt = {1: (0, 0), 2: (1, 0), 3: (1, 1), 4: (0, 1), 5: (0.5, 0.25)}
    wood_corner_vt = {(0, 0, 0): 1, (1, 0, 0): 2, (1, 0, 1): 3, (0, 0, 1): 4}
    wood = scene.material == next(i for i, m in enumerate(scene.materials) if m.name == "wood")
    for t in np.flatnonzero(wood):
        for c in range(3):
            u, v = vt[wood_corner_vt[tuple(scene.positions[t, c].round(6))]]
            assert tuple(scene.uv0[t, c]) == pytest.approx((u, 1 - v))
    # lamp's corner at file vertex 2 has vt 5 (the seam): its own coordinates
    lamp = ~wood
    at2 = (np.abs(scene.positions[lamp] - [1, 0, 0]).max(axis=2) < 1e-9)
    assert scene.uv0[lamp][at2] == pytest.approx(np.array([[0.5, 0.75]] * int(at2.sum())))


@pytest.mark.gl
def test_converted_obj_bakes_on_gl(tmp_path, gl_ctx):
    path, pos = _obj(tmp_path)
    np.save(tmp_path / "e.npy", np.full((len(pos), 3), 300.0))
    out = tmp_path / "scene.glb"
    assert main(["convert", str(path), "-o", str(out), "--illuminance",
                 str(tmp_path / "e.npy"), "-q"]) == 0
    assert main(["bake", str(out), "-o", str(tmp_path / "baked"), "--format", "vrml,gltf",
                 *FAST]) == 0
    rep = json.loads((tmp_path / "baked" / "report.json").read_text())
    assert rep["input"]["triangles"] == 4 and rep["atlases"]["covered_texels"] > 0


def test_obj_with_npy_illuminance(tmp_path):
    path, pos = _obj(tmp_path)
    e = np.arange(len(pos) * 3, dtype=np.float32).reshape(-1, 3) * 10
    np.save(tmp_path / "e.npy", e)
    out = tmp_path / "scene.glb"
    assert main(["convert", str(path), "-o", str(out), "--illuminance",
                 str(tmp_path / "e.npy"), "-q"]) == 0
    scene = load_gltf(out)
    assert np.array_equal(scene.e_pos, _rows_at_corners(scene, pos, e.astype(np.float64))
                          .astype(np.float32))
    assert not scene.materials[0].double_sided and (scene.e_neg == 0).all()
    assert {m.name for m in scene.materials} == {"wood", "lamp"}


def test_stl_and_off(tmp_path):
    pos, tri = _grid(2, 1)
    m = trimesh.Trimesh(vertices=pos, faces=tri, process=False)
    m.export(tmp_path / "m.stl")
    corners = pos[tri].reshape(-1, 3)  # STL: three vertices per facet, in file order
    e = np.arange(len(corners) * 3, dtype=float).reshape(-1, 3)
    np.savetxt(tmp_path / "stl.csv", e, delimiter=",")
    out = tmp_path / "stl.glb"
    assert main(["convert", str(tmp_path / "m.stl"), "-o", str(out), "--illuminance",
                 str(tmp_path / "stl.csv"), "-q"]) == 0
    scene = load_gltf(out)
    assert scene.triangle_count == len(tri)
    assert sorted(scene.e_pos.reshape(-1, 3).tolist()) == sorted(e.tolist())
    # OFF: its vertex list
    m.export(tmp_path / "m.off")
    e = np.arange(len(pos) * 3, dtype=float).reshape(-1, 3) + 1
    np.savetxt(tmp_path / "off.csv", e, delimiter=",")
    assert main(["convert", str(tmp_path / "m.off"), "-o", str(tmp_path / "off.glb"),
                 "--illuminance", str(tmp_path / "off.csv"), "-q"]) == 0
    scene = load_gltf(tmp_path / "off.glb")
    assert np.array_equal(scene.e_pos, _rows_at_corners(scene, pos, e).astype(np.float32))


# ---------------------------------------------------------------- errors
@pytest.mark.parametrize("text, code, message", [
    ("1,2,3\n4,5\n", 5, "line 2: 2 columns; expected 3 (E+ r, g, b) or 6"),
    ("1,2,3\n4,5,6,7,8,9\n", 5, "line 2: 6 columns, but line 1 has 3"),
    ("r,g,b\n1,2,3\n4,x,6\n", 5, "line 3, column 2: 'x' is not a number"),
    ("1,2,3\n\n4,5,nan\n", 5, "line 3 (vertex 1), column 3 (E+ b): NaN/Inf"),
    ("1,2,3\n4,-5,6\n", 5, "line 2 (vertex 1), column 2 (E+ g): negative illuminance (value -5)"),
    ("1,2,3\n4,5,6\n", 5, "2 rows, but"),
    ("", 5, "no rows; expected one row per vertex"),
])
def test_csv_errors_name_line_and_column(tmp_path, capsys, text, code, message):
    path, pos = _obj(tmp_path)
    csv = tmp_path / "e.csv"
    csv.write_text(text)
    out = tmp_path / "scene.glb"
    assert main(["convert", str(path), "-o", str(out), "--illuminance", str(csv)]) == code
    err = capsys.readouterr().err
    assert f"gpubake: error: {csv}: " in err and message in err, err
    if "rows, but" in message:
        assert f"2 rows, but {path} has {len(pos)} vertices (one row per vertex" in err
    assert not out.exists() and not list(tmp_path.glob(".scene*"))


def test_npy_errors(tmp_path, capsys):
    path, pos = _obj(tmp_path)
    out = tmp_path / "scene.glb"
    for arr, message in ((np.ones((len(pos), 4)), "shape (7, 4); expected (vertices, 3)"),
                         (np.ones(len(pos) * 3), "shape (21,)"),
                         (np.array([["a"] * 3] * len(pos)), "expected numbers"),
                         (np.full((len(pos), 3), np.inf), "row 0, column 1 (E+ r): NaN/Inf")):
        np.save(tmp_path / "e.npy", arr)
        assert main(["convert", str(path), "-o", str(out), "--illuminance",
                     str(tmp_path / "e.npy")]) == 5
        assert message in capsys.readouterr().err
    (tmp_path / "e.npy").write_bytes(b"not numpy")
    assert main(["convert", str(path), "-o", str(out), "--illuminance",
                 str(tmp_path / "e.npy")]) == 3
    assert "not a NumPy .npy array" in capsys.readouterr().err
    assert main(["convert", str(path), "-o", str(out), "--illuminance",
                 str(tmp_path / "missing.npy")]) == 4
    assert main(["convert", str(path), "-o", str(out), "--illuminance",
                 str(tmp_path / "e.txt")]) == 2
    assert not out.exists()


def test_materials_errors(tmp_path, capsys):
    path, pos = _obj(tmp_path)
    np.save(tmp_path / "e.npy", np.ones((len(pos), 3)))
    out = tmp_path / "scene.glb"
    base = ["convert", str(path), "-o", str(out), "--illuminance", str(tmp_path / "e.npy"),
            "--materials", str(tmp_path / "m.json")]
    for doc, code, message in (
            ({"materials": {"wood": {"kd": -1}}}, 5, "materials.wood.kd is negative (-1)"),
            ({"materials": {"wood": {"shine": 1}}}, 5,
             "materials.wood: unknown key 'shine'; known: color, kd"),
            ({"materials": {"wod": {"kd": 1}}}, 4,
             f"materials.wod: {path} has no material of that name (its materials: lamp, wood)"),
            ({"default": {"color": [1, 1]}}, 5, "default.color must be [r, g, b]"),
            ({"defaults": {}}, 5, "unknown key 'defaults'"),
            ({"materials": {"wood": {"texture": "none.png"}}}, 4, "none.png"),
    ):
        (tmp_path / "m.json").write_text(json.dumps(doc))
        assert main(base) == code, doc
        err = capsys.readouterr().err
        assert message in err, err
    (tmp_path / "m.json").write_text("{")
    assert main(base) == 3
    # a textured material on a mesh without texture coordinates
    write_image(str(tmp_path / "t.png"), np.zeros((2, 2, 3), np.uint8))
    (tmp_path / "m.json").write_text(json.dumps({"default": {"texture": "t.png"}}))
    pos2, tri = _grid(1, 1)
    trimesh.Trimesh(vertices=pos2, faces=tri, process=False).export(tmp_path / "q.off")
    np.save(tmp_path / "q.npy", np.ones((len(pos2), 3)))
    assert main(["convert", str(tmp_path / "q.off"), "-o", str(out), "--illuminance",
                 str(tmp_path / "q.npy"), "--materials", str(tmp_path / "m.json")]) == 5
    assert "has a texture" in capsys.readouterr().err
    assert not out.exists()


def test_output_rules(tmp_path, capsys):
    path, pos, _ = _ply(tmp_path)
    out = tmp_path / "scene.glb"
    assert main(["convert", str(path), "-o", str(tmp_path / "scene.gltf")]) == 2
    assert "convert writes a .glb file" in capsys.readouterr().err
    assert main(["convert", str(path), "-o", str(out), "-q"]) == 0
    first = out.read_bytes()
    assert main(["convert", str(path), "-o", str(out)]) == 2  # exists
    assert "exists; pass --overwrite" in capsys.readouterr().err
    assert main(["convert", str(path), "-o", str(out), "--overwrite", "-q"]) == 0
    assert out.read_bytes() == first  # deterministic
    # never over an input, not even through a link
    link = tmp_path / "link.glb"
    link.symlink_to(path)
    assert main(["convert", str(path), "-o", str(link), "--overwrite"]) == 2
    assert "is an input of this conversion" in capsys.readouterr().err
    assert path.read_bytes()[:3] == b"ply"
    (tmp_path / "m.dae").write_text("x")
    assert main(["convert", str(tmp_path / "m.dae"), "-o", str(out), "--overwrite"]) == 3
    assert main(["convert", str(tmp_path / "none.ply"), "-o", str(out), "--overwrite"]) == 3
    (tmp_path / "junk.ply").write_bytes(b"ply\nformat nonsense\n")
    assert main(["convert", str(tmp_path / "junk.ply"), "-o", str(out), "--overwrite"]) == 3
    assert "cannot read as PLY" in capsys.readouterr().err
    assert out.read_bytes() == first and not list(tmp_path.glob(".scene*"))


def test_obj_without_mtl_and_relative_indices(tmp_path, capsys):
    (tmp_path / "m.obj").write_text("v 0 0 0\nv 1 0 0\nv 1 0 1\nusemtl wood\nf 1 2 3\n")
    np.save(tmp_path / "e.npy", np.ones((3, 3)))
    (tmp_path / "m.json").write_text(json.dumps({"materials": {"wood": {"kd": 0.5}}}))
    out = tmp_path / "scene.glb"
    args = ["convert", str(tmp_path / "m.obj"), "-o", str(out), "--illuminance",
            str(tmp_path / "e.npy")]
    assert main([*args, "--materials", str(tmp_path / "m.json")]) == 4
    assert ("its materials: none; an OBJ's material names come from its .mtl file"
            in capsys.readouterr().err)
    assert main([*args, "-q"]) == 0  # without --materials: the default material
    assert [m.name for m in load_gltf(out).materials] == ["default"]
    # relative indices (after all the v lines, as trimesh reads them); vertex 3 unused
    (tmp_path / "m.obj").write_text("v 0 0 0\nv 1 0 0\nv 1 0 1\nv 2 2 2\nf -4 -3 -2\n")
    e = np.array([[1.0, 1, 1], [2, 2, 2], [3, 3, 3], [4, 4, 4]])
    np.save(tmp_path / "e.npy", e)
    assert main([*args, "--overwrite", "-q"]) == 0
    scene = load_gltf(out)
    at = np.array([[0.0, 0, 0], [1, 0, 0], [1, 0, 1], [2, 2, 2]])
    assert np.array_equal(scene.e_pos, _rows_at_corners(scene, at, e).astype(np.float32))


def test_ply_texture_coordinates(tmp_path):
    """PLY s, t (v up, as trimesh writes them) become glTF's TEXCOORD_0 (v down); the
    PLY's one material is the JSON's default."""
    from trimesh.visual import TextureVisuals

    pos, tri = _grid(2, 2)
    uv = np.stack([pos[:, 0] / 1.5, pos[:, 2]], axis=1)
    m = trimesh.Trimesh(vertices=pos, faces=tri, process=False, visual=TextureVisuals(uv=uv))
    e = np.arange(len(pos) * 3, dtype=np.float32).reshape(-1, 3)
    for i, c in enumerate("rgb"):
        m.vertex_attributes[f"illuminance_pos_{c}"] = e[:, i]
    (tmp_path / "t.ply").write_bytes(trimesh.exchange.ply.export_ply(m, encoding="ascii"))
    write_image(str(tmp_path / "t.png"), np.full((2, 2, 3), 128, np.uint8))
    (tmp_path / "m.json").write_text(json.dumps({"default": {"texture": "t.png"}}))
    out = tmp_path / "scene.glb"
    assert main(["convert", str(tmp_path / "t.ply"), "-o", str(out), "--materials",
                 str(tmp_path / "m.json"), "-q"]) == 0
    scene = load_gltf(out)
    assert [m.name for m in scene.materials] == ["default"] and scene.materials[0].textured
    want = _rows_at_corners(scene, pos, np.stack([uv[:, 0], 1 - uv[:, 1]], axis=1))
    assert scene.uv0 == pytest.approx(want)
    assert np.array_equal(scene.e_pos, _rows_at_corners(scene, pos, e.astype(float))
                          .astype(np.float32))
