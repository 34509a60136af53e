"""``gpubake illuminate``: per-vertex illuminance by Radiance against analytic values.

Every scene here is built in memory (+Y up, metres) and lit by the real ``rtrace`` of
the ``pyradiance`` wheel (the test extra installs it; without it these tests skip,
saying so). Expected values are closed forms:

* a point source of I cd at height h over a plane: E(r) = I h / (h^2 + r^2)^(3/2);
* a KHR spot: the same times the KHR falloff clamp((cos - cos_o)/(cos_i - cos_o))^2,
  exactly 0 outside the outer cone;
* a Lambertian polygon source of luminance L: Lambert's contour integral
  E = L/2 sum_i gamma_i n.(r_i x r_{i+1})/|r_i x r_{i+1}|, for a disc on its axis
  pi L sin^2(theta);
* an integrating sphere of reflectance rho around a source of flux Phi = 4 pi I:
  indirect E = rho Phi / (A (1 - rho)) at every point (A: the polyhedron's area);
* light through a diffusely transmitting pane (luminance tau E+/pi on its unlit side)
  onto a parallel receiver: the integral of L cos cos / s^2 over the pane.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from gpubake.errors import OptionError, SceneDataError
from gpubake.exchange.container import read_container
from gpubake.exchange.gltf import load_gltf
from gpubake.synth import MaterialSpec, MeshSpec, SceneSpec, build_gltf, glb_bytes, quad_grid

pyradiance = pytest.importorskip(
    "pyradiance", reason="Radiance (pip install 'gpubake[radiance]' or the test extra) is "
                         "not installed: gpubake illuminate cannot run")

from gpubake.radiance import IlluminateOptions, illuminate  # noqa: E402
from gpubake.radiance.scene import read_scene, split_vertices  # noqa: E402

WY = np.array([0.265, 0.670, 0.065])  # Radiance's RGB -> Y (gpubake --primaries radiance)


# ---------------------------------------------------------------- scene building
def floor(n: int, size: float, y: float = 0.0, centre=(0.0, 0.0), up: bool = True,
          name: str = "floor", material: int = 0) -> MeshSpec:
    """An n x n grid of size x size metres in the plane y, facing +Y (or -Y)."""
    pos, tri = quad_grid(n, n, (size, size), (-size / 2, -size / 2, 0.0))
    pos = np.stack([pos[:, 0] + centre[0], np.full(len(pos), y), -pos[:, 1] + centre[1]], 1)
    # quad_grid faces +z; (x, y, z) -> (x, z, -y) keeps the winding: it faces +Y
    normals = np.tile([0.0, 1.0, 0.0], (len(pos), 1))
    if not up:
        tri = tri[:, [0, 2, 1]]
        normals = -normals
    return MeshSpec(positions=pos, indices=tri, e_pos=np.zeros_like(pos), normals=normals,
                    name=name, material=material)


def write(path: Path, meshes, materials, lights=(), keep_illuminance=False,
          textures=()) -> Path:
    """A .glb of ``meshes`` without _ILLUMINANCE_* (unless kept), with KHR lights given
    as (light definition, node fields)."""
    doc, blob = build_gltf(SceneSpec(meshes=list(meshes), materials=list(materials),
                                     textures=list(textures)))
    if not keep_illuminance:
        for m in doc["meshes"]:
            for p in m["primitives"]:
                p["attributes"].pop("_ILLUMINANCE_POS", None)
                p["attributes"].pop("_ILLUMINANCE_NEG", None)
    if lights:
        doc["extensionsUsed"] = ["KHR_lights_punctual"]
        doc["extensions"] = {"KHR_lights_punctual": {"lights": [d for d, _ in lights]}}
        for i, (_, node) in enumerate(lights):
            doc["nodes"].append({"name": f"light{i}", **node,
                                 "extensions": {"KHR_lights_punctual": {"light": i}}})
            doc["scenes"][0]["nodes"].append(len(doc["nodes"]) - 1)
    path.write_bytes(glb_bytes(doc, blob))
    return path


def run(tmp_path: Path, scene: Path, **kw) -> tuple[dict, Path]:
    out = tmp_path / "lit.glb"
    rep = illuminate(scene, out, IlluminateOptions(quiet=True, **kw), overwrite=True)
    return rep, out


def vertex_attr(path: Path, mesh: int, name: str) -> np.ndarray | None:
    """A primitive's vertex attribute as written (float32 VEC3 or VEC2)."""
    from gpubake.radiance.scene import raw_rows

    c = read_container(path)
    attrs = c.json["meshes"][mesh]["primitives"][0]["attributes"]
    if name not in attrs:
        return None
    rows, acc = raw_rows(c, attrs[name], name)
    return rows.view(np.float32).reshape(acc["count"], -1).astype(np.float64)


def point_E(I, src, p, n):
    d = src - p
    dist = np.linalg.norm(d, axis=1)
    return I * np.maximum(np.einsum("ij,ij->i", d, n) / dist, 0) / dist ** 2


# ---------------------------------------------------------------- analytic: direct
def test_point_light_over_plane_within_1_percent(tmp_path):
    h = 1.5
    src = np.array([0.4, h, -0.3])
    color = (1.0, 0.5, 0.25)
    scene = write(tmp_path / "plane.glb", [floor(16, 12.0)], [MaterialSpec(kd=0.5,
                                                                           double_sided=False)],
                  [({"type": "point", "intensity": 250.0, "color": list(color)},
                    {"translation": src.tolist()})])
    rep, out = run(tmp_path, scene, ab=0)
    P = vertex_attr(out, 0, "POSITION")
    E = vertex_attr(out, 0, "_ILLUMINANCE_POS")
    want = point_E(250.0, src, P, np.tile([0, 1.0, 0], (len(P), 1)))
    for c in range(3):  # RGB lux-like: each channel is colour x the point formula
        rel = np.abs(E[:, c] / (color[c] * want) - 1)
        assert rel.max() < 0.01, (c, rel.max())
    assert vertex_attr(out, 0, "_ILLUMINANCE_NEG") is None  # one-sided, opaque
    assert rep["lights"][0]["kind"] == "point"
    assert any(c["command"].startswith("rtrace -I -h") for c in rep["commands"])
    assert any(c["command"].startswith("oconv") for c in rep["commands"])


def test_spot_light_cone_and_falloff(tmp_path):
    h = 1.0
    inner, outer = math.radians(20), math.radians(35)
    # the node's -Z is the spot axis: rotate -90 degrees about X so -Z points down (-Y)
    q = [-math.sin(math.pi / 4), 0.0, 0.0, math.cos(math.pi / 4)]
    scene = write(tmp_path / "spot.glb", [floor(40, 4.0)], [MaterialSpec(kd=0.5,
                                                                         double_sided=False)],
                  [({"type": "spot", "intensity": 100.0,
                     "spot": {"innerConeAngle": inner, "outerConeAngle": outer}},
                    {"translation": [0.0, h, 0.0], "rotation": q})])
    _, out = run(tmp_path, scene, ab=0)
    P = vertex_attr(out, 0, "POSITION")
    E = vertex_attr(out, 0, "_ILLUMINANCE_POS") @ WY
    r = np.hypot(P[:, 0], P[:, 2])
    ang = np.arctan2(r, h)
    point = 100.0 * h / (h * h + r * r) ** 1.5
    inside = ang < inner - 0.01
    outside = ang > outer + 0.01
    assert inside.sum() > 20 and outside.sum() > 100
    assert np.abs(E[inside] / point[inside] - 1).max() < 0.01  # the point formula
    assert np.all(E[outside] == 0)  # nothing outside the cone
    att = np.clip((np.cos(ang) - math.cos(outer)) / (math.cos(inner) - math.cos(outer)), 0, 1)
    between = ~inside & ~outside
    assert np.abs(E[between] - point[between] * att[between] ** 2).max() < 0.01 * 100.0


def test_directional_light(tmp_path):
    # a light pointing along its node's -Z, turned 30 degrees off the vertical
    t = math.radians(30)
    # -Z -> (sin t, -cos t, 0): rotate about Z by t after -90 degrees about X
    rx = np.array([-math.sin(math.pi / 4), 0, 0, math.cos(math.pi / 4)])
    rz = np.array([0, 0, math.sin(t / 2), math.cos(t / 2)])

    def qmul(a, b):  # Hamilton product, (x, y, z, w)
        ax, ay, az, aw = a
        bx, by, bz, bw = b
        return [aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz]

    scene = write(tmp_path / "sun.glb", [floor(4, 2.0)], [MaterialSpec(kd=0.5,
                                                                       double_sided=False)],
                  [({"type": "directional", "intensity": 1000.0},
                    {"rotation": qmul(rz, rx)})])
    _, out = run(tmp_path, scene, ab=0)
    E = vertex_attr(out, 0, "_ILLUMINANCE_POS") @ WY
    assert np.abs(E / (1000.0 * math.cos(t)) - 1).max() < 0.01


def lambert_polygon(L: float, poly: np.ndarray, p: np.ndarray, n: np.ndarray) -> float:
    """Illuminance at p (normal n) from a Lambertian polygon of luminance L (exact)."""
    s = 0.0
    k = len(poly)
    for i in range(k):
        r0, r1 = poly[i] - p, poly[(i + 1) % k] - p
        c = np.cross(r0, r1)
        g = math.acos(np.clip(r0 @ r1 / np.linalg.norm(r0) / np.linalg.norm(r1), -1, 1))
        s += g * (n @ c) / np.linalg.norm(c)
    return abs(L / 2 * s)


def _emitter_test(tmp_path, emitter: MeshSpec, L: float, args: str):
    mats = [MaterialSpec(kd=0.5, double_sided=False),
            MaterialSpec(name="lum", kd=0.0, self_luminance=(L, L, L), double_sided=False)]
    scene = write(tmp_path / "emitter.glb", [floor(10, 5.0), emitter], mats)
    rep, out = run(tmp_path, scene, ab=0, rtrace_args=args)
    P = vertex_attr(out, 0, "POSITION")
    E = vertex_attr(out, 0, "_ILLUMINANCE_POS") @ WY
    return rep, P, E


def test_self_luminous_disc(tmp_path):
    a, h, L, k = 0.5, 1.0, 1000.0, 48
    ring = np.array([[a * math.cos(2 * math.pi * i / k), h, a * math.sin(2 * math.pi * i / k)]
                     for i in range(k)])
    pos = np.vstack([[0.0, h, 0.0], ring])
    tri = np.array([[0, 1 + i, 1 + (i + 1) % k] for i in range(k)])  # faces -Y (down)
    disc = MeshSpec(positions=pos, indices=tri, e_pos=np.zeros_like(pos),
                    normals=np.tile([0, -1.0, 0], (len(pos), 1)), name="disc", material=1)
    # Radiance samples a flat source that is not a parallelogram through a square of
    # the same area, split into pieces under -ds x their distance: -ds .02 makes the
    # pieces small, -dj 0 aims at their centres (deterministic), -dt 0 -dc 1 tests every
    # piece. What remains is the square's misfit to each thin triangle of the fan:
    # about 1.3 % (measured -ds .2 .. .02: 1.31 .. 1.27 %); the test allows 2 %
    rep, P, E = _emitter_test(tmp_path, disc, L, "-ds .02 -dj 0 -dt 0 -dc 1")
    assert rep["scene"]["emitting_polygons"] == k  # a fan: one source per triangle
    up = np.array([0, 1.0, 0])
    want = np.array([lambert_polygon(L, ring, p, up) for p in P])
    assert np.abs(E / want - 1).max() < 0.02
    centre = int(np.argmin(np.hypot(P[:, 0], P[:, 2])))
    disc_formula = math.pi * L * a * a / (a * a + h * h)  # pi L sin^2(theta)
    assert abs(E[centre] / disc_formula - 1) < 0.02  # (the 48-gon has 0.3 % less area)


def test_self_luminous_rectangle_is_one_exact_source(tmp_path):
    L, h = 800.0, 0.8
    panel = floor(4, 1.2, y=h, up=False, name="panel", material=1)  # 32 triangles
    rep, P, E = _emitter_test(tmp_path, panel, L, "-ds .02 -dj 0 -dt 0 -dc 1")
    assert rep["scene"]["emitting_polygons"] == 1  # merged: one parallelogram
    rect = np.array([[-0.6, h, -0.6], [0.6, h, -0.6], [0.6, h, 0.6], [-0.6, h, 0.6]])
    want = np.array([lambert_polygon(L, rect, p, np.array([0, 1.0, 0])) for p in P])
    assert np.abs(E / want - 1).max() < 0.005  # sampled exactly


# ---------------------------------------------------------------- two sides
def test_translucent_pane_two_sides(tmp_path):
    h, d, tau, rho = 1.0, 0.5, 0.5, 0.3
    pane = floor(24, 6.0, y=0.0, name="pane", material=0)
    receiver = floor(4, 0.8, y=-d, name="receiver", material=1)  # faces the pane
    away = floor(2, 0.4, y=-d - 0.3, up=False, name="away", material=1)  # faces the void
    mats = [MaterialSpec(name="pane", kd=rho, ktd=tau, double_sided=True),
            MaterialSpec(name="black", color=(0, 0, 0), kd=1.0, double_sided=False)]
    scene = write(tmp_path / "pane.glb", [pane, receiver, away], mats,
                  [({"type": "point", "intensity": 100.0}, {"translation": [0.0, h, 0.0]})])
    rep, out = run(tmp_path, scene, ab=1, aa=0, ad=2048, as_=0)
    P = vertex_attr(out, 0, "POSITION")
    Ep = vertex_attr(out, 0, "_ILLUMINANCE_POS") @ WY
    En = vertex_attr(out, 0, "_ILLUMINANCE_NEG") @ WY
    r2 = P[:, 0] ** 2 + P[:, 2] ** 2
    assert np.abs(Ep / (100.0 * h / (h * h + r2) ** 1.5) - 1).max() < 0.01
    assert np.all(En == 0)  # the unlit side sees only a black receiver and the void
    # the receiver: the pane's unlit side shines tau E+/pi towards it
    xs = np.linspace(-3, 3, 601)
    X, Z = np.meshgrid(xs, xs)
    Lp = tau * 100.0 * h / (h * h + X ** 2 + Z ** 2) ** 1.5 / math.pi
    dA = (xs[1] - xs[0]) ** 2
    R = vertex_attr(out, 1, "POSITION")
    Er = vertex_attr(out, 1, "_ILLUMINANCE_POS") @ WY
    want = np.array([np.sum(Lp * d * d / (d * d + (X - x) ** 2 + (Z - z) ** 2) ** 2) * dA
                     for x, _, z in R])
    rel = Er / want - 1
    assert np.abs(rel).max() < 0.03, rel  # Monte Carlo, 2048 samples: 0.2 % measured
    assert abs(rel.mean()) < 0.01
    assert np.all(vertex_attr(out, 2, "_ILLUMINANCE_POS") == 0)  # faces away from all
    assert vertex_attr(out, 1, "_ILLUMINANCE_NEG") is None


# ---------------------------------------------------------------- interreflection
def _midpoint(v: list, cache: dict, a: int, b: int) -> int:
    key = (min(a, b), max(a, b))
    if key not in cache:
        m = v[a] + v[b]
        v.append(m / np.linalg.norm(m))
        cache[key] = len(v) - 1
    return cache[key]


def icosphere(n: int) -> tuple[np.ndarray, np.ndarray]:
    t = (1 + 5 ** 0.5) / 2
    v = [np.array(x, float) / np.linalg.norm(x) for x in
         [(-1, t, 0), (1, t, 0), (-1, -t, 0), (1, -t, 0), (0, -1, t), (0, 1, t), (0, -1, -t),
          (0, 1, -t), (t, 0, -1), (t, 0, 1), (-t, 0, -1), (-t, 0, 1)]]
    f = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4),
         (11, 10, 2), (10, 7, 6), (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8),
         (3, 8, 9), (4, 9, 5), (2, 4, 11), (6, 2, 10), (8, 6, 7), (9, 8, 1)]
    for _ in range(n):
        cache: dict = {}
        nf = []
        for a, b, c in f:
            ab, bc, ca = (_midpoint(v, cache, a, b), _midpoint(v, cache, b, c),
                          _midpoint(v, cache, c, a))
            nf += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
        f = nf
    return np.array(v), np.array(f)


def _integrating_sphere(tmp_path, subdiv: int, **kw):
    R, I, rho = 1.0, 100.0, 0.5
    v, f = icosphere(subdiv)
    v = v * R
    f = f[:, [0, 2, 1]]  # wound to face the centre
    sphere = MeshSpec(positions=v, indices=f, e_pos=np.zeros_like(v), normals=-v / R,
                      name="sphere")
    scene = write(tmp_path / "sphere.glb", [sphere], [MaterialSpec(kd=rho, double_sided=False)],
                  [({"type": "point", "intensity": I}, {})])
    rep, out = run(tmp_path, scene, **kw)
    c = v[f]
    area = 0.5 * np.linalg.norm(np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]), axis=1).sum()
    E = vertex_attr(out, 0, "_ILLUMINANCE_POS") @ WY
    direct = I / R ** 2  # every vertex lies on the sphere, its normal radial
    indirect = rho * (4 * math.pi * I) / (area * (1 - rho))
    return (E - direct) / indirect - 1, rep


def test_integrating_sphere_interreflection(tmp_path):
    # 42 vertices; -ab 8 leaves rho^9 = 0.2 % of the series out; the irradiance cache
    # (-aa .1, 64 + 16 samples) is a mid quality: within 3 % at every vertex
    rel, rep = _integrating_sphere(tmp_path, 1, ab=8, aa=0.1, ad=64, as_=16)
    assert np.abs(rel).max() < 0.03, rel
    assert abs(rel.mean()) < 0.015, rel.mean()
    assert rep["options"]["rtrace_parameters"]["lr"] >= 10  # every bounce a reflection


@pytest.mark.slow
def test_integrating_sphere_medium_quality(tmp_path):
    rel, _ = _integrating_sphere(tmp_path, 2, quality="medium", ab=10)
    assert np.abs(rel).max() < 0.02, rel
    assert abs(rel.mean()) < 0.01, rel.mean()


# ---------------------------------------------------------------- split vertices
def box(size: float, centre, material: int = 0) -> MeshSpec:
    """A cube of 8 shared corners (12 triangles, outward), smooth normals."""
    c = np.array(centre, float)
    v = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    f = []
    for axis in range(3):
        for s in (-1, 1):
            quad = [i for i in range(8) if v[i, axis] == s]
            pts = v[quad]
            u, w = [a for a in range(3) if a != axis]
            ang = np.arctan2(pts[:, w], pts[:, u])
            ring = [quad[i] for i in np.argsort(ang)]
            tris = [(ring[0], ring[1], ring[2]), (ring[0], ring[2], ring[3])]
            for t in tris:
                n = np.cross(v[t[1]] - v[t[0]], v[t[2]] - v[t[0]])
                f.append(t if n[axis] * s > 0 else (t[0], t[2], t[1]))
    return MeshSpec(positions=v * size / 2 + c, indices=np.array(f), e_pos=np.zeros((8, 3)),
                    normals=v / np.sqrt(3), name="box", material=material)


def test_box_corners_split_one_value_per_face(tmp_path):
    src = np.array([1.3, 2.1, 0.9])
    scene = write(tmp_path / "box.glb", [box(1.0, (0, 0.5, 0))],
                  [MaterialSpec(kd=0.0, double_sided=False)],
                  [({"type": "point", "intensity": 100.0}, {"translation": src.tolist()})])
    s = read_scene(scene)
    smp = split_vertices(s.prims[0], 30.0)
    assert smp.src.size == 24 and smp.split == 16  # 3 faces meet at each corner
    rep, out = run(tmp_path, scene, ab=0)
    assert rep["scene"]["vertices_split"] == 16
    lit = load_gltf(out)  # the loader's own corners, sides and per-corner E
    corners = lit.positions
    n = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    for k in range(3):
        want = point_E(100.0, src, corners[:, k], n)
        got = lit.e_pos[:, k].astype(np.float64) @ WY
        lit_faces = want > 1.0
        assert lit_faces.sum() == 6  # three faces see the lamp
        assert np.abs(got[lit_faces] / want[lit_faces] - 1).max() < 0.01
        assert np.all(got[~lit_faces] < 1e-3 * want.max())


# ---------------------------------------------------------------- round trip, bytes
def textured_room(tmp_path: Path) -> Path:
    from gpubake.synth import TextureSpec

    rng = np.random.default_rng(3)
    tex = TextureSpec(pixels=(rng.uniform(0.3, 0.9, (8, 8, 3)) * 255).astype(np.uint8))
    fl = floor(6, 4.0)
    fl.uv0 = np.stack([fl.positions[:, 0], fl.positions[:, 2]], 1) * 0.5
    ceiling = floor(4, 4.0, y=2.5, up=False, name="ceiling", material=1)
    mats = [MaterialSpec(name="floor", kd=0.7, texture=0, double_sided=True),
            MaterialSpec(name="ceiling", kd=0.8, double_sided=False),
            MaterialSpec(name="lamp", kd=0.0, self_luminance=(500, 480, 450),
                         double_sided=False)]
    lamp = floor(1, 0.3, y=2.4, up=False, name="lamp", material=2)
    return write(tmp_path / "room.glb", [fl, ceiling, lamp, box(0.6, (0.8, 0.3, 0.2), material=1)],
                 mats, [({"type": "point", "intensity": 80.0}, {"translation": [0, 2.0, 0]})],
                 keep_illuminance=True, textures=[tex])


def test_output_same_json_and_bytes_plus_illuminance(tmp_path):
    scene = textured_room(tmp_path)
    rep, out = run(tmp_path, scene, quality="low", ab=1)
    a, b = read_container(scene), read_container(out)
    ja, jb = a.json, b.json
    assert b.bin[:len(a.bin)] == a.bin  # the input's binary chunk first, byte for byte
    for key in ja:
        if key not in ("accessors", "bufferViews", "buffers", "meshes"):
            assert jb[key] == ja[key], key
    assert jb["accessors"][:len(ja["accessors"])] == ja["accessors"]
    assert jb["bufferViews"][:len(ja["bufferViews"])] == ja["bufferViews"]
    assert jb["buffers"] == [{"byteLength": len(b.bin)}]
    for ma, mb in zip(ja["meshes"], jb["meshes"]):
        pa, pb = ma["primitives"][0], mb["primitives"][0]
        assert {k: v for k, v in pa.items() if k not in ("attributes", "indices")} == \
            {k: v for k, v in pb.items() if k not in ("attributes", "indices")}
        if ma["name"] != "box":  # not split: the same accessors
            assert pa.get("indices") == pb.get("indices")
            assert {k: v for k, v in pa["attributes"].items() if not k.startswith("_")} == \
                {k: v for k, v in pb["attributes"].items() if not k.startswith("_")}
        # the stale illuminance is replaced (new accessors)
        assert pb["attributes"]["_ILLUMINANCE_POS"] >= len(ja["accessors"])
    two = {m["name"]: "_ILLUMINANCE_NEG" in m["primitives"][0]["attributes"]
           for m in jb["meshes"]}
    assert two == {"floor": True, "ceiling": False, "lamp": False, "box": False}
    assert rep["materials"][0]["texture_mean_rgb"] is not None
    report = json.loads((tmp_path / "illuminate.json").read_text())
    assert report["output_sha256"] == rep["output_sha256"]
    assert report["timings_s"]["rtrace"] > 0


@pytest.mark.gl
def test_round_trip_bakes(tmp_path, gl_ctx):
    from gpubake.options import build_options
    from gpubake.pipeline import bake

    scene = textured_room(tmp_path)
    _, out = run(tmp_path, scene, quality="low", ab=1)
    lit = load_gltf(out)
    assert lit.e_pos.max() > 100  # under the lamp
    assert np.all(np.isfinite(lit.e_pos)) and lit.e_pos.min() >= 0
    report = bake(out, tmp_path / "baked", build_options({"atlas_size": 256, "quiet": True,
                                                          "primaries": "radiance"}))
    assert report["atlases"]["count"] >= 1
    assert (tmp_path / "baked" / report["outputs"][0]).is_file()


def test_gltf_input_packs_buffers_and_embeds_images(tmp_path):
    from gpubake.synth import TextureSpec, write_scene

    rng = np.random.default_rng(1)
    tex = TextureSpec(pixels=(rng.uniform(0, 1, (4, 4, 3)) * 255).astype(np.uint8))
    fl = floor(4, 2.0)
    fl.uv0 = fl.positions[:, [0, 2]]
    spec = SceneSpec(meshes=[fl], materials=[MaterialSpec(kd=0.6, texture=0)], textures=[tex])
    (tmp_path / "in").mkdir()
    gltf = write_scene(tmp_path / "in" / "s.gltf", spec)
    doc = json.loads(gltf.read_text())
    doc["extensionsUsed"] = ["KHR_lights_punctual"]
    doc["extensions"] = {"KHR_lights_punctual": {"lights": [{"type": "point",
                                                             "intensity": 10.0}]}}
    doc["nodes"].append({"translation": [0, 1, 0],
                         "extensions": {"KHR_lights_punctual": {"light": 0}}})
    doc["scenes"][0]["nodes"].append(len(doc["nodes"]) - 1)
    gltf.write_text(json.dumps(doc))
    rep, out = run(tmp_path, gltf, ab=0)
    assert rep["scene"]["buffers_packed"] == 1
    lit = load_gltf(out)  # self-contained: the loader reads it from another folder
    assert lit.textures and lit.e_pos.max() > 5


def test_mesh_drawn_twice_gets_a_copy_per_node(tmp_path):
    scene = write(tmp_path / "two.glb", [floor(2, 1.0)], [MaterialSpec(kd=0.5)],
                  [({"type": "point", "intensity": 10.0}, {"translation": [0, 1, 0]})])
    c = read_container(scene)
    doc = c.json
    doc["nodes"].append({"name": "again", "mesh": 0, "translation": [5.0, 0, 0]})
    doc["scenes"][0]["nodes"].append(len(doc["nodes"]) - 1)
    scene.write_bytes(glb_bytes(doc, c.bin))
    rep, out = run(tmp_path, scene, ab=0)
    assert rep["scene"]["meshes_copied"] == 1
    lit = load_gltf(out)
    near = lit.mesh == 0
    assert lit.e_pos[near].max() > 5 * lit.e_pos[~near].max()


# ---------------------------------------------------------------- IES, sky
def _ies(path: Path, candela, step_h: int = 10) -> Path:
    """An LM-63 file: type C, metres, a 1 cm luminous square; candela(vertical angle,
    horizontal angle) in radians, vertical every 5 degrees, horizontal every step_h."""
    vert = np.arange(0, 181, 5)
    horiz = np.arange(0, 361, step_h)
    lines = ["IESNA:LM-63-2002", "[TEST] gpubake", "TILT=NONE",
             f"1 -1 1 {len(vert)} {len(horiz)} 1 2 0.01 0.01 0", "1.0 1.0 10",
             " ".join(str(int(a)) for a in vert), " ".join(str(int(a)) for a in horiz)]
    for hz in horiz:
        lines.append(" ".join(f"{candela(math.radians(v), math.radians(hz)):.6f}"
                              for v in vert))
    path.write_text("\n".join(lines) + "\n")
    return path


def test_ies_luminaire_orientation_and_photometry(tmp_path):
    from scipy.spatial.transform import Rotation

    # I(g, c) = 100 cos g (1 + 0.5 sin g cos c) below the luminaire, 0 above (g from the
    # nadir, c the C-plane angle from the luminaire's +X towards +Y; one value at g = 0)
    def candela(g, c):
        return 100 * max(math.cos(g), 0.0) * (1 + 0.5 * math.sin(g) * math.cos(c))

    _ies(tmp_path / "lum.ies", candela)
    h = 1.2
    # the node's -Z (the IES nadir) turned down (-Y), then tilted 20 degrees about Y up
    rot = Rotation.from_euler("xy", [-90, 20], degrees=True)
    doc, blob = build_gltf(SceneSpec(meshes=[floor(12, 4.0)],
                                     materials=[MaterialSpec(kd=0.5, double_sided=False)]))
    doc["meshes"][0]["primitives"][0]["attributes"].pop("_ILLUMINANCE_POS")
    doc["nodes"].append({"name": "luminaire", "translation": [0, h, 0],
                         "rotation": rot.as_quat().tolist(), "extras": {"ies": "lum.ies"}})
    doc["scenes"][0]["nodes"].append(1)
    scene = tmp_path / "ies.glb"
    scene.write_bytes(glb_bytes(doc, blob))
    rep, out = run(tmp_path, scene, ab=0)
    assert rep["lights"][0]["kind"] == "ies"
    assert any(c["command"].startswith("ies2rad -dm") for c in rep["commands"])
    assert any(c["command"].startswith("xform -rx") for c in rep["commands"])
    P = vertex_attr(out, 0, "POSITION")
    E = vertex_attr(out, 0, "_ILLUMINANCE_POS") @ WY
    src = np.array([0, h, 0])
    d = np.linalg.norm(P - src, axis=1)
    local = rot.inv().apply((P - src) / d[:, None])  # towards each vertex, in the node
    g = np.arccos(np.clip(-local[:, 2], -1, 1))
    c = np.arctan2(local[:, 1], local[:, 0])
    want = np.array([candela(gi, ci) for gi, ci in zip(g, c)]) * (h / d) / d ** 2
    lit = want > 0.02 * want.max()
    assert lit.sum() > 50
    assert np.abs(E[lit] / want[lit] - 1).max() < 0.01  # 10-degree C planes: linear
    assert np.all(E[want == 0] < 1e-3 * want.max())


def test_euler_angles_match_xform(tmp_path):
    """rad.euler_zyx gives the angles with which Radiance's xform applies a rotation."""
    from scipy.spatial.transform import Rotation

    from gpubake.radiance import rad as R

    tools = R.find_tools()
    (tmp_path / "p.rad").write_text("void sphere s 0 0 4 0.3 -0.7 1.1 0.1\n")
    for seed in range(4):
        m = Rotation.random(random_state=seed).as_matrix()
        if seed == 3:  # gimbal lock: ry = 90 degrees
            m = Rotation.from_euler("xyz", [30, 90, 0], degrees=True).as_matrix()
        rx, ry, rz = R.euler_zyx(m)
        out = R.run_tool(tools, ["xform", "-rx", repr(rx), "-ry", repr(ry), "-rz", repr(rz),
                                 "p.rad"], tmp_path, []).decode()
        got = np.array([float(v) for v in out.split()[-4:-1]])
        assert np.allclose(got, m @ np.array([0.3, -0.7, 1.1]), atol=1e-6), seed


def test_sky_only_scene_lit_by_gensky(tmp_path):
    scene = write(tmp_path / "open.glb", [floor(2, 2.0)], [MaterialSpec(kd=0.2)])
    with pytest.raises(SceneDataError, match="no light source"):
        run(tmp_path, scene)
    rep, out = run(tmp_path, scene, sky="gensky 6 21 12 +s -a 45 -o 0 -m 0", ab=1, aa=0,
                   ad=64, as_=0)
    E = vertex_attr(out, 0, "_ILLUMINANCE_POS") @ WY
    assert E.min() > 1e4  # the summer sun at noon
    assert any(c["command"].startswith("gensky 6 21 12") for c in rep["commands"])


# ---------------------------------------------------------------- errors, CLI
def test_no_light_source_is_an_error(tmp_path):
    from gpubake.cli.main import main

    scene = write(tmp_path / "dark.glb", [floor(2, 1.0)], [MaterialSpec(kd=0.5)])
    with pytest.raises(SceneDataError, match="no light source"):
        run(tmp_path, scene)
    assert main(["illuminate", str(scene), "-o", str(tmp_path / "x.glb"), "-q"]) == 5
    assert not (tmp_path / "x.glb").exists()


def test_pyradiance_missing_names_the_extra(tmp_path, monkeypatch, capsys):
    from gpubake.cli.main import main

    scene = write(tmp_path / "s.glb", [floor(2, 1.0)], [MaterialSpec(kd=0.5)],
                  [({"type": "point", "intensity": 1.0}, {"translation": [0, 1, 0]})])
    monkeypatch.setitem(sys.modules, "pyradiance", None)  # import pyradiance fails
    with pytest.raises(OptionError, match=r"pip install 'gpubake\[radiance\]'"):
        run(tmp_path, scene)
    assert main(["illuminate", str(scene), "-o", str(tmp_path / "x.glb")]) == 2
    assert "pip install 'gpubake[radiance]'" in capsys.readouterr().err


def test_output_never_an_input_and_not_a_foreign_file(tmp_path):
    from gpubake.cli.main import main

    scene = write(tmp_path / "s.glb", [floor(2, 1.0)], [MaterialSpec(kd=0.5)],
                  [({"type": "point", "intensity": 1.0}, {"translation": [0, 1, 0]})])
    before = scene.read_bytes()
    for overwrite in (False, True):
        with pytest.raises(OptionError, match="input of this scene"):
            illuminate(scene, scene, IlluminateOptions(quiet=True), overwrite=overwrite)
    assert main(["illuminate", str(scene), "-o", str(scene), "-q"]) == 2
    assert scene.read_bytes() == before
    with pytest.raises(OptionError, match=r"\.glb"):
        illuminate(scene, tmp_path / "lit.gltf", IlluminateOptions(quiet=True))
    foreign = tmp_path / "lit.glb"
    foreign.write_bytes(b"mine")
    with pytest.raises(OptionError, match="not the output of a previous"):
        illuminate(scene, foreign, IlluminateOptions(quiet=True, ab=0))
    assert foreign.read_bytes() == b"mine"
    illuminate(scene, foreign, IlluminateOptions(quiet=True, ab=0), overwrite=True)
    # a second run over its own output (listed in illuminate.json) needs no --overwrite
    assert main(["illuminate", str(scene), "-o", str(foreign), "-q", "--ab", "0"]) == 0
    assert load_gltf(foreign).e_pos.max() > 0


def test_cli_options(tmp_path, capsys):
    from gpubake.cli.main import main

    scene = write(tmp_path / "s.glb", [floor(2, 1.0)], [MaterialSpec(kd=0.5)],
                  [({"type": "point", "intensity": 1.0}, {"translation": [0, 1, 0]})])
    out = tmp_path / "o" / "lit.glb"
    code = main(["illuminate", str(scene), "-o", str(out), "--quality", "low", "--ab", "0",
                 "--ad", "32", "--as", "8", "--rtrace-args", "-dj .5",
                 "--report", str(tmp_path / "r.json")])
    assert code == 0
    rep = json.loads((tmp_path / "r.json").read_text())
    rt = next(c["command"] for c in rep["commands"] if c["command"].startswith("rtrace"))
    assert " -ab 0 " in rt and " -ad 32 " in rt and " -as 8 " in rt and " -dj .5 " in rt
    assert "rtrace" in capsys.readouterr().err  # progress names the command line
    assert main(["illuminate", str(scene), "-o", str(out), "--sky", "rm -rf /"]) == 2
    assert main(["illuminate", str(scene), "-o", str(out), "--rtrace-args=-h+"]) == 2


def test_demo_lamps_in_the_room_shades(tmp_path):
    from gpubake.radiance import DEMO_LAMP_CD, demo_lamps

    room = Path(__file__).resolve().parent.parent / "gpubake" / "data" / "room.glb"
    path = tmp_path / "lamps.glb"
    path.write_bytes(demo_lamps(room))
    s = read_scene(path)
    assert len(s.lights) == 4 and {li.kind for li in s.lights} == {"point"}
    assert all(li.intensity == DEMO_LAMP_CD for li in s.lights)
    for li in s.lights:  # inside its shade's bounding box
        shade = next(p for p in s.prims if f"lamp_{p.name}" == li.name)
        lo, hi = shade.positions.min(axis=0), shade.positions.max(axis=0)
        assert np.all(li.position > lo) and np.all(li.position < hi)
    a, b = read_container(room), read_container(path)
    assert b.bin[:len(a.bin)] == a.bin and b.json["meshes"] == a.json["meshes"]


@pytest.mark.slow
@pytest.mark.gl
def test_demo_illuminate_bakes(tmp_path, gl_ctx):
    from gpubake.cli.main import main

    assert main(["demo", "--illuminate", "-o", str(tmp_path / "demo"), "-q",
                 "--atlas-size", "512"]) == 0
    assert (tmp_path / "demo" / "room.wrl").is_file()


def test_output_passes_the_gltf_validator(tmp_path):
    """No error and no warning from the Khronos validator (.ci/run installs it); the
    replaced _ILLUMINANCE_* and the split box's old accessors are only 'unused' infos."""
    import os
    import shutil
    import subprocess

    root = Path(__file__).resolve().parent.parent
    node = shutil.which("node")
    env = dict(os.environ, NODE_PATH=os.pathsep.join(
        p for p in (str(root / ".ci" / "node_modules"), os.environ.get("NODE_PATH")) if p))
    if node is None or subprocess.run([node, "-e", "require('gltf-validator')"], env=env,
                                      capture_output=True).returncode != 0:
        pytest.skip("node or the npm package gltf-validator missing (.ci/run installs it)")
    _, out = run(tmp_path, textured_room(tmp_path), quality="low", ab=0)
    r = subprocess.run([node, str(root / "tests" / "gltf_validate.mjs"), str(out)], env=env,
                       capture_output=True, text=True, timeout=120)
    issues = json.loads(r.stdout)["issues"]
    assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, issues["messages"]
    assert {m["code"] for m in issues["messages"]} <= {"UNUSED_OBJECT"}
