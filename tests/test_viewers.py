"""The exported scenes in clients nobody here wrote.

* ``tovrmlx3d`` (Castle Game Engine's converter, Debian package view3dscene)
  parses VRML97 / X3D classic / X3D XML / glTF and must print nothing on
  stderr (it exits 0 even on errors).
* ``view3dscene`` under ``xvfb-run`` (Mesa llvmpipe) loads the scene with no
  warning in its log and its screenshot of the scene's viewpoint must match the
  NumPy render (:func:`gpubake.render.render`) of the same view.
* The Khronos glTF validator (npm ``gltf-validator``, run by
  ``tests/gltf_validate.mjs``) reports no error on the ``.glb``.

Tolerance of the screenshot comparison (8-bit values, largest channel
difference per pixel), measured on pixels farther than 2 pixels from an object
silhouette in the NumPy render (rasterisation at edges differs by design):
mean <= 0.3, 99th percentile <= 2, 99.9th percentile <= 4. Measured with
view3dscene 4.2.0 / Mesa llvmpipe: mean 0.09, p99 1, max 1 for every format
(the GPU's bilinear filter works in 8-bit fixed point: +-1 rounding). A camera
moved by 5 mm already gives mean 0.40 / p99.9 7, a 0.5 % wider field of view
mean 1.1 / p99 10, a half-texel shift mean 3.7, and v not flipped (t = v
instead of 1 - v) far more. The test scene is magnified everywhere (about 7
pixels per texel), so the GPU's mipmaps play no part; view3dscene applies no
gamma to unlit textures (VRML/X3D Appearance without Material, glTF
KHR_materials_unlit). Where a page is minified view3dscene uses mipmaps, which
the render's trilinear lookup follows loosely (test_view3dscene_minified_mipmaps).
"""

from __future__ import annotations

import dataclasses
import gzip
import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(__file__))

from test_export import big_mesh, read_glb, room_scene  # noqa: E402

from gpubake.exchange.gltf_out import write_glb  # noqa: E402
from gpubake.exchange.vrml import write_vrml  # noqa: E402
from gpubake.exchange.x3d import write_x3d  # noqa: E402
from gpubake.render import load_image, render  # noqa: E402
from gpubake.stages import Camera, ExportMesh  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
TOVRMLX3D = shutil.which("tovrmlx3d")
VIEW3DSCENE = shutil.which("view3dscene")
XVFB_RUN = shutil.which("xvfb-run")
NODE = shutil.which("node")

needs_tovrmlx3d = pytest.mark.skipif(
    TOVRMLX3D is None, reason="tovrmlx3d missing (apt-get install view3dscene)"
)
needs_view3dscene = pytest.mark.skipif(
    VIEW3DSCENE is None or XVFB_RUN is None,
    reason="view3dscene or xvfb-run missing (apt-get install view3dscene xvfb xauth)",
)

#: printed by view3dscene 4.2.0 itself on every start, whatever the file
KNOWN_LOG_WARNINGS = ("Using ApplicationConfig(",)

MEAN_MAX, P99_MAX, P999_MAX = 0.3, 2.0, 4.0
W, H = 320, 240


def _validator_env():
    """Environment in which ``require('gltf-validator')`` works, or None."""
    if NODE is None:
        return None
    env = dict(os.environ)
    # where .ci/run installs it, then NODE_PATH, then the global npm folder
    paths = [os.path.join(os.path.dirname(HERE), ".ci", "node_modules"), env.get("NODE_PATH")]
    npm = shutil.which("npm")
    if npm:
        r = subprocess.run([npm, "root", "-g"], capture_output=True, text=True, timeout=60)
        paths.append(r.stdout.strip())
    env["NODE_PATH"] = os.pathsep.join(p for p in paths if p)
    probe = subprocess.run(
        [NODE, "-e", "require('gltf-validator')"], env=env, capture_output=True, text=True
    )
    return env if probe.returncode == 0 else None


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """The room written in every format: {key: file name}, folder, mesh."""
    folder = str(tmp_path_factory.mktemp("viewers"))
    mesh = room_scene(folder)
    p = lambda name: os.path.join(folder, name)  # noqa: E731
    files = {
        "wrl": write_vrml(p("room.wrl"), mesh)[0],
        "wrz-nocollision-solid": write_vrml(
            p("room_nc.wrl"), mesh, gzip=True, collision=False, solid=True, chunk_faces=25
        )[0],
        "wrl-chunked": write_vrml(p("room_chunked.wrl"), mesh, chunk_faces=10)[0],
        "x3dv": write_x3d(p("room.x3dv"), mesh)[0],
        "x3dv-nocollision": write_x3d(p("room_nc.x3dv"), mesh, collision=False)[0],
        "x3d": write_x3d(p("room.x3d"), mesh, encoding="xml")[0],
        "x3d-nocollision": write_x3d(p("room_nc.x3d"), mesh, encoding="xml", collision=False)[0],
        "glb": write_glb(p("room.glb"), mesh)[0],
        "glb-solid": write_glb(p("room_solid.glb"), mesh, solid=True)[0],
    }
    return {k: os.path.basename(v) for k, v in files.items()}, folder, mesh


# ---------------------------------------------------------------- tovrmlx3d


@needs_tovrmlx3d
@pytest.mark.parametrize(
    "key",
    ["wrl", "wrz-nocollision-solid", "x3dv", "x3dv-nocollision", "x3d", "x3d-nocollision", "glb"],
)
def test_tovrmlx3d_silent(scene, key):
    files, folder, mesh = scene
    r = subprocess.run(
        [TOVRMLX3D, files[key]], cwd=folder, capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 0
    assert r.stderr == "", f"tovrmlx3d complains about {files[key]}:\n{r.stderr}"
    # every shape made it through, unlit
    name = files[key]
    if name.endswith(".glb"):
        n_shapes = sum(
            len(m["primitives"]) for m in read_glb(os.path.join(folder, name))[0]["meshes"]
        )
        assert r.stdout.count("geometry IndexedTriangleSet") == n_shapes
        assert r.stdout.count("UnlitMaterial") == 2  # glTF unlit -> X3D 4 UnlitMaterial
    else:
        opener = gzip.open if name.endswith("z") else open
        with opener(os.path.join(folder, name), "rt", encoding="utf-8") as f:
            text = f.read()
        n_shapes = text.count("<Shape>") if name.endswith(".x3d") else text.count("Shape {")
        assert n_shapes >= 2
        assert r.stdout.count("geometry IndexedFaceSet") == n_shapes
        assert "Material" not in r.stdout


# ---------------------------------------------------------------- view3dscene


def view3dscene_shot(folder, file_name, width, height, tmp_path):
    """Screenshot (height, width, 3) uint8 of the scene's first viewpoint at time 0,
    and the warnings of view3dscene's log."""
    cfg = tmp_path / f"cfg_{file_name}"
    shutil.rmtree(cfg, ignore_errors=True)
    cfg.mkdir()
    shot = str(tmp_path / f"shot_{file_name}.png")
    cmd = [
        XVFB_RUN, "-a", "-s", "-screen 0 1024x768x24",
        VIEW3DSCENE, file_name, "--geometry", f"{width}x{height}",
        "-H", "--hide-menu", "--no-sound", "--screenshot", "0", shot,
    ]  # fmt: skip
    env = dict(os.environ, XDG_CONFIG_HOME=str(cfg))
    r = subprocess.run(cmd, cwd=folder, env=env, capture_output=True, text=True, timeout=120)
    log_path = cfg / "view3dscene" / "view3dscene.log"
    log = log_path.read_text(errors="replace") if log_path.exists() else ""
    assert r.returncode == 0 and os.path.exists(shot), (
        f"view3dscene failed ({r.returncode}):\n{r.stdout}\n{r.stderr}\n{log}"
    )
    warnings = [
        line
        for line in log.splitlines()
        if line.lstrip().lower().startswith(("warning", "error"))
        and not any(k in line for k in KNOWN_LOG_WARNINGS)
    ]
    warnings += [line for line in (r.stdout + r.stderr).splitlines() if "arning" in line]
    img = (np.clip(np.rint(load_image(shot) * 255), 0, 255)).astype(np.uint8)
    return img, warnings


def compare(shot, mine, ids, mesh, border=2):
    """Difference statistics of two renders away from object silhouettes."""
    obj = np.where(ids >= 0, mesh.object_id[np.maximum(ids, 0)], -1)
    edge = np.zeros(obj.shape, bool)
    dx = obj[:, 1:] != obj[:, :-1]
    dy = obj[1:] != obj[:-1]
    edge[:, 1:] |= dx
    edge[:, :-1] |= dx
    edge[1:] |= dy
    edge[:-1] |= dy
    grown = edge.copy()
    for _ in range(border):  # dilate by `border` pixels (8-neighbourhood)
        g = grown.copy()
        g[1:] |= grown[:-1]
        g[:-1] |= grown[1:]
        g[:, 1:] |= g[:, :-1].copy()
        g[:, :-1] |= g[:, 1:].copy()
        grown = g
    keep = ~grown
    d = np.abs(shot.astype(np.int16) - mine.astype(np.int16)).max(axis=2)[keep]
    return {
        "mean": float(d.mean()),
        "p99": float(np.percentile(d, 99)),
        "p999": float(np.percentile(d, 99.9)),
        "max": float(d.max()),
        "pixels": int(d.size),
        "all_mean": float(np.abs(shot.astype(float) - mine).max(axis=2).mean()),
    }


def within(stats):
    return stats["mean"] <= MEAN_MAX and stats["p99"] <= P99_MAX and stats["p999"] <= P999_MAX


@needs_view3dscene
@pytest.mark.parametrize(
    "key,width,height",
    [
        ("wrl", W, H),
        ("x3dv", W, H),
        ("x3d", W, H),
        ("glb", W, H),
        ("wrz-nocollision-solid", W, H),
        ("glb-solid", W, H),
        ("wrl-chunked", W, H),
        ("x3d-nocollision", W, H),
        ("wrl", H, W),  # portrait window: fieldOfView applies to the smaller side
        ("glb", H, W),
    ],
)
def test_view3dscene_matches_render(scene, key, width, height, tmp_path):
    files, folder, mesh = scene
    shot, warnings = view3dscene_shot(folder, files[key], width, height, tmp_path)
    assert warnings == [], f"view3dscene warns about {files[key]}: {warnings}"
    assert shot.shape == (height, width, 3)
    solid = "solid" in key
    mine, ids = render(mesh, folder, width, height, cull_back=solid, return_ids=True)
    stats = compare(shot, mine, ids, mesh)
    print(f"{files[key]} {width}x{height}: {json.dumps(stats)}")
    assert stats["pixels"] > 0.6 * width * height
    assert within(stats), f"screenshot differs from the NumPy render: {stats}"
    # the comparison discriminates: a texture flipped vertically, or a camera
    # 1 cm off, is far outside the tolerance
    flipped = dataclasses.replace(mesh, page_uv=mesh.page_uv * [1, -1] + [0, 1])
    assert not within(compare(shot, render(flipped, folder, width, height, cull_back=solid),
                              ids, mesh))  # fmt: skip
    moved = dataclasses.replace(
        mesh.camera, position=tuple(np.add(mesh.camera.position, (0.01, 0, 0)))
    )
    other = render(mesh, folder, width, height, camera=moved, cull_back=solid)
    assert not within(compare(shot, other, ids, mesh))
    if not solid:  # the single-sided panel is visible from behind
        assert (np.array(mesh.object_names)[mesh.object_id[ids[ids >= 0]]] == "panel").any()


def minified_scene(folder):
    """A 4 m floor and a 3 m wall sharing one fine 256 x 256 page, seen low and
    from afar: the page is minified (up to ~8 texels per pixel on the floor)."""
    import OpenImageIO as oiio

    n = 256
    yy, xx = np.mgrid[0:n, 0:n]
    tex = np.stack([(xx * 7) % 256, (yy * 5) % 256, ((xx // 4 + yy // 4) % 2) * 200 + 20], -1)
    out = oiio.ImageOutput.create("fine.png")
    out.open(os.path.join(folder, "fine.png"), oiio.ImageSpec(n, n, 3, "uint8"))
    out.write_image(tex.astype(np.uint8))
    out.close()
    floor = np.array([(-2, 0, -4), (-2, 0, 0), (2, 0, 0), (2, 0, -4)], float)
    wall = np.array([(-2, 0, -4), (2, 0, -4), (2, 3, -4), (-2, 3, -4)], float)
    floor_uv = np.array([(0, 0), (0, 1), (0.5, 1), (0.5, 0)])
    wall_uv = np.array([(0.5, 1), (1, 1), (1, 0), (0.5, 0)])
    tri = [[0, 1, 2], [0, 2, 3]]
    cam = Camera((0, 0.4, 1.5), (0, 0.2, -4), (0, 1, 0), np.radians(50), 4 / 3, "low")
    return ExportMesh(
        np.concatenate([floor[tri], wall[tri]]),
        np.concatenate([floor_uv[tri], wall_uv[tri]]),
        np.zeros(4, np.int32),
        np.array([0, 0, 1, 1], np.int32),
        ("floor", "wall"),
        ("fine.png",),
        np.array([[n, n]], np.int32),
        cam,
    )


@needs_view3dscene
def test_view3dscene_minified_mipmaps(tmp_path):
    """Where the page is minified, view3dscene samples mipmaps (trilinear) for
    VRML ImageTexture and glTF LINEAR_MIPMAP_LINEAR alike; the render's trilinear
    lookup follows it loosely (the GPU's pyramid and per-quad derivatives
    differ), its level-0 lookup does not at all. Measured: VRML mean 0.7 /
    p99 4, glTF mean 1.2 / p99 8 with mipmaps; mean 15 / p99 100 without."""
    folder = str(tmp_path)
    mesh = minified_scene(folder)
    files = [write_vrml(os.path.join(folder, "fine.wrl"), mesh)[0],
             write_glb(os.path.join(folder, "fine.glb"), mesh)[0]]  # fmt: skip
    for path in files:
        shot, warnings = view3dscene_shot(folder, os.path.basename(path), W, H, tmp_path)
        assert warnings == []
        # the sky: VRML/X3D get Background black; view3dscene's own for glTF is 0.1 grey
        bg = (0.0,) * 3 if path.endswith(".wrl") else (26 / 255,) * 3
        mine, ids = render(mesh, folder, W, H, background=bg, return_ids=True)
        stats = compare(shot, mine, ids, mesh)
        print(f"{os.path.basename(path)} minified: {json.dumps(stats)}")
        assert stats["mean"] <= 2.5 and stats["p99"] <= 14, stats
        flat = render(mesh, folder, W, H, background=bg, mipmap=False)
        assert compare(shot, flat, ids, mesh)["mean"] > 5


# ---------------------------------------------------------------- glTF validator


def _validate(path):
    env = _validator_env()
    if env is None:
        pytest.skip(
            "node or the npm package gltf-validator missing (npm install -g gltf-validator)"
        )
    r = subprocess.run(
        [NODE, os.path.join(HERE, "gltf_validate.mjs"), path],
        env=env, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert r.returncode in (0, 1), f"validator did not run: {r.stderr}"
    report = json.loads(r.stdout)
    issues = report["issues"]
    for msg in issues["messages"]:
        print(f"{os.path.basename(path)}: {msg['severity']} {msg['code']} {msg['message']} "
              f"{msg.get('pointer', '')}")  # fmt: skip
    assert issues["numErrors"] == 0, json.dumps(issues["messages"], indent=1)
    return report


def test_gltf_validator_room(scene):
    files, folder, mesh = scene
    for key in ("glb", "glb-solid"):
        report = _validate(os.path.join(folder, files[key]))
        info = report["info"]
        assert info["extensionsUsed"] == ["KHR_materials_unlit"]
        assert info["materialCount"] == 2 and info["hasTextures"]
        assert report["issues"]["numWarnings"] == 0


def test_gltf_validator_uint32_and_chunks(tmp_path):
    mesh = big_mesh(21900, str(tmp_path))
    path = str(tmp_path / "big.glb")
    write_glb(path, mesh, chunk_faces=30000)  # one primitive of 65700 vertices: uint32
    _validate(path)
    write_glb(path, mesh, chunk_faces=5000)  # 5 primitives, uint16
    report = _validate(path)
    assert report["info"]["drawCallCount"] == 5
