"""Consistency check of a Radiance-lit bake against Radiance's own picture (issue 18).

The built-in room with the lamps of ``gpubake demo --illuminate`` is lit with
``gpubake.radiance`` (per-vertex illuminance, ``rtrace -I``), baked (GL backend,
``--max-error 0``, atlas 2048, default texel size, ``--hdr``: linear cd/m2 pages) and
rendered from the scene's camera with :func:`gpubake.render.render` from the EXR pages;
the same Radiance description (the octree ``illuminate`` built, kept with its
``keep_dir``) is rendered by ``rpict`` from the same view with the same ambient
parameters. Both pictures are turned into luminance (cd/m2, Radiance's RGB -> Y
weights; 179 lm/W for rpict's radiance), graded by the same Reinhard 2002 operator
(:func:`gpubake.colour.reinhard` with the rpict picture's pixel statistics), sRGB
encoded, binned 2 x 2 and quantised to 8 bits.

    python bench/bench_rpict.py [--quality low] [--size 640x480] [--keep DIR] [--json F]

Prints PSNR (dB) of the graded 8-bit images over the bins both cover, the mean and
median of the per-pixel luminance ratio bake / rpict (pixels both cover) overall and
per object, the vertex density of the illuminance map (vertices per m2 of surface of
the lit .glb) and the machine, commit and timings. A benchmark, not a CI test: the two
sides differ by design (the bake interpolates illuminance linearly between vertices
and shows the textures, rpict traces every pixel with the textures averaged; the
translucent lamp shades show only their reflected light in the bake).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from gpubake.colour import StatsAccumulator, luminance, reinhard, srgb_encode  # noqa: E402
from gpubake.exchange.common import camera_frame, fovs_for_window, min_fov  # noqa: E402
from gpubake.radiance import RTRACE_KEYS, IlluminateOptions, demo_lamps, illuminate  # noqa: E402
from gpubake.radiance import rad as R  # noqa: E402
from gpubake.radiance.scene import read_scene  # noqa: E402

ROOM = ROOT / "gpubake" / "data" / "room.glb"
INT_KEYS = {"ab", "ar", "ad", "as", "lr"}


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} CPUs, {platform.system()} {platform.release()}"


def commit() -> str:
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, text=True,
                              capture_output=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=ROOT, text=True, capture_output=True).stdout.strip()
        return head + (" (modified)" if dirty else "")
    except OSError:
        return "?"


def vertex_density(lit: Path) -> tuple[int, float]:
    """(vertices, surface m2) of the lit scene's primitives (split vertices included)."""
    scene = read_scene(lit)
    nv, area = 0, 0.0
    for p in scene.prims:
        nv += p.positions.shape[0]
        c = p.positions[p.tri]
        area += 0.5 * float(np.linalg.norm(np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]),
                                           axis=1).sum())
    return nv, area


def rpict_view(cam, width: int, height: int, up: str) -> list[str]:
    """rpict's view options for the scene camera: the render's field-of-view rule (the
    camera's smaller fov on the image's smaller side), in Radiance's frame."""
    right, vup, fwd = camera_frame(cam)
    hfov, vfov = fovs_for_window(min_fov(cam), width, height)
    rot = R.frame(up)
    g = R._g
    return ["-vtv", "-vp", *(g(v) for v in rot @ np.asarray(cam.position, float)),
            "-vd", *(g(v) for v in rot @ fwd), "-vu", *(g(v) for v in rot @ vup),
            "-vh", g(math.degrees(hfov)), "-vv", g(math.degrees(vfov)),
            "-vs", "0", "-vl", "0"]


def read_picture(tools: R.Tools, pic: Path, width: int, height: int) -> np.ndarray:
    """(H, W, 3) float64 radiance (W/sr/m2, exposure undone), row 0 = top."""
    raw = subprocess.run([tools.exe("pvalue"), "-h", "-H", "-o", "-df", str(pic)],
                         capture_output=True, check=True, env=tools.env(pic.parent)).stdout
    a = np.frombuffer(raw, dtype=np.float32)
    if a.size != width * height * 3:
        raise RuntimeError(f"pvalue gave {a.size} floats, expected {width * height * 3}")
    return a.reshape(height, width, 3).astype(np.float64)


def grade(y: np.ndarray, stats) -> np.ndarray:
    """Display values in [0, 1]: Reinhard 2002 of the luminance, sRGB encoded."""
    return srgb_encode(np.asarray(reinhard(y, stats), np.float64))


def bin2(a: np.ndarray) -> np.ndarray:
    h, w = a.shape[0] // 2 * 2, a.shape[1] // 2 * 2
    a = a[:h, :w]
    return 0.25 * (a[0::2, 0::2] + a[1::2, 0::2] + a[0::2, 1::2] + a[1::2, 1::2])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quality", default="low", help="illuminate preset (default low)")
    ap.add_argument("--size", default="640x480", help="picture size WxH (default 640x480)")
    ap.add_argument("--rpict-args", default="-pj 0 -ps 1",
                    help="further rpict options (default: pixel centres, every pixel traced)")
    ap.add_argument("--keep", default=None, help="keep the work folder here (new or empty)")
    ap.add_argument("--json", default=None, help="also write the results as JSON")
    a = ap.parse_args()
    width, height = (int(v) for v in a.size.lower().split("x"))
    print(f"machine: {machine()}; commit {commit()}", flush=True)
    res: dict = {"machine": machine(), "commit": commit(), "quality": a.quality,
                 "size": [width, height], "timings_s": {}}
    tm = res["timings_s"]

    ctx = tempfile.TemporaryDirectory(prefix="bench-rpict-") if a.keep is None else None
    work = Path(ctx.name if ctx else a.keep)
    work.mkdir(parents=True, exist_ok=True)
    try:
        # 1. the room with the demo's lamps, lit by Radiance (its work folder kept)
        t = time.perf_counter()
        lamps = work / "room_lamps.glb"
        lamps.write_bytes(demo_lamps(ROOM))
        lit = work / "room.glb"
        rad_dir = work / "radiance"
        rep = illuminate(lamps, lit, IlluminateOptions(quality=a.quality, quiet=True),
                         report=work / "illuminate.json", overwrite=True, keep_dir=rad_dir)
        tm["illuminate"] = time.perf_counter() - t
        tm["illuminate_rtrace"] = rep["timings_s"]["rtrace"]
        nv, area = vertex_density(lit)
        res["imap"] = {"vertices": nv, "area_m2": area, "vertices_per_m2": nv / area,
                       "points_traced": rep["scene"]["points_traced"]}
        print(f"illuminate --quality {a.quality}: {tm['illuminate']:.1f} s (rtrace "
              f"{tm['illuminate_rtrace']:.1f} s); i-map {nv:,} vertices on {area:.1f} m2 = "
              f"{nv / area:.1f} vertices/m2", flush=True)

        # 2. bake (GL, --hdr) and render the EXR pages from the scene's camera
        from gpubake.cli import main as cli
        from gpubake.exchange.gltf import load_gltf
        from gpubake.layout import LayoutOptions, make_charts, pack_charts
        from gpubake.pipeline import export_mesh
        from gpubake.render import render

        t = time.perf_counter()
        out = work / "bake"
        code = cli(["bake", str(lit), "-o", str(out), "--atlas-size", "2048",
                    "--max-error", "0", "--hdr", "--primaries", "radiance", "-q",
                    "--overwrite"])
        if code != 0:
            raise RuntimeError(f"gpubake bake exited {code}")
        tm["bake"] = time.perf_counter() - t
        brep = json.loads((out / "report.json").read_text())
        res["bake"] = {"renderer": brep.get("renderer"), "pages": brep["atlases"]["count"]}
        t = time.perf_counter()
        scene = load_gltf(lit)  # the same layout again (deterministic; minimisation off)
        lopts = LayoutOptions(atlas_size=2048)
        layout = pack_charts(scene, make_charts(scene, lopts), lopts)
        mesh = export_mesh(scene, layout, tuple(brep["atlases"]["hdr_files"]))
        rgb_b, ids = render(mesh, str(out), width, height, cull_back=True, as_uint8=False,
                          return_ids=True)
        tm["render"] = time.perf_counter() - t
        print(f"bake: {tm['bake']:.1f} s ({res['bake']['renderer']}, "
              f"{res['bake']['pages']} pages); NumPy render {width}x{height} of the EXR "
              f"pages: {tm['render']:.1f} s", flush=True)

        # 3. rpict of the same octree from the same view, same ambient parameters
        tools = R.find_tools()
        params = rep["options"]["rtrace_parameters"]
        amb = []
        for key in RTRACE_KEYS:
            v = params[key]
            amb += [f"-{key}", str(int(v)) if key in INT_KEYS else R._g(v)]
        if params["aa"] > 0:
            amb += ["-af", "rpict.amb"]  # its own cache: not rtrace's vertex values
        args = ["rpict", *rpict_view(scene.camera, width, height, "y"),
                "-x", str(width), "-y", str(height), "-pa", "0", *amb,
                *shlex.split(a.rpict_args), "scene.oct"]
        res["rpict"] = shlex.join(args)
        t = time.perf_counter()
        pic = rad_dir / "rpict.hdr"
        with open(pic, "wb") as f:
            subprocess.run([tools.exe(args[0]), *args[1:]], cwd=rad_dir, stdout=f,
                           check=True, env=tools.env(rad_dir))
        tm["rpict"] = time.perf_counter() - t
        rad_rgb = read_picture(tools, pic, width, height)
        print(f"{res['rpict']}: {tm['rpict']:.1f} s", flush=True)

        # 4. luminance, the same grading, 2 x 2 bins, PSNR and ratios
        t = time.perf_counter()
        y_b = luminance(rgb_b, "radiance")
        y_r = R.EFFICACY * luminance(rad_rgb, "radiance")
        both = (ids >= 0) & (y_r > 0) & (y_b > 0)
        acc = StatsAccumulator("radiance")
        acc.add_values(y_r[y_r > 0].astype(np.float64), np.ones(int((y_r > 0).sum())))
        stats = acc.result(histogram=False)
        d_b = bin2(grade(y_b, stats))
        d_r = bin2(grade(y_r, stats))
        m2 = bin2(both.astype(np.float64)) == 1.0
        q_b = np.rint(np.clip(d_b, 0, 1) * 255)[m2]
        q_r = np.rint(np.clip(d_r, 0, 1) * 255)[m2]
        mse = float(np.mean((q_b - q_r) ** 2))
        psnr = 10 * math.log10(255.0 ** 2 / mse) if mse > 0 else math.inf
        ratio = y_b[both] / y_r[both]
        obj = np.asarray(mesh.object_id)[ids[both]]
        per = {}
        for o in np.unique(obj):
            sel = obj == o
            per[mesh.object_names[int(o)]] = {"pixels": int(sel.sum()),
                                              "median": float(np.median(ratio[sel]))}
        tm["compare"] = time.perf_counter() - t
        res["compare"] = {
            "pixels_both": int(both.sum()), "bins_both": int(m2.sum()),
            "psnr_db": psnr, "mean_abs_8bit": float(np.mean(np.abs(q_b - q_r))),
            "ratio_mean": float(ratio.mean()), "ratio_median": float(np.median(ratio)),
            "ratio_p10_p90": [float(v) for v in np.percentile(ratio, [10, 90])],
            "log_average_cd_m2": {"rpict": stats.log_average,
                                  "bake": float(np.exp(np.log(y_b[both]).mean()))},
            "per_object_median": per,
        }
        c = res["compare"]
        print(f"pixels both cover: {c['pixels_both']:,} of {width * height:,}; grading: "
              f"Reinhard 2002 with rpict's Lwa {stats.log_average:.2f} cd/m2, Lmax "
              f"{stats.y_max:.4g} cd/m2 (bake's Lwa {c['log_average_cd_m2']['bake']:.2f})")
        print(f"PSNR (8-bit, 2x2 bins, {c['bins_both']:,} bins): {psnr:.2f} dB; mean |d| "
              f"{c['mean_abs_8bit']:.2f} levels")
        print(f"luminance ratio bake/rpict: mean {c['ratio_mean']:.3f}, median "
              f"{c['ratio_median']:.3f}, p10..p90 {c['ratio_p10_p90'][0]:.3f}.."
              f"{c['ratio_p10_p90'][1]:.3f}")
        big = sorted(per.items(), key=lambda kv: -kv[1]["pixels"])
        print("median ratio per object (pixels): " + ", ".join(
            f"{k} {v['median']:.2f} ({v['pixels']:,})" for k, v in big
            if v["pixels"] >= 0.005 * width * height))
        print("timings s: " + ", ".join(f"{k} {v:.1f}" for k, v in tm.items()))
        if a.json:
            Path(a.json).write_text(json.dumps(res, indent=2))
    finally:
        if ctx is not None:
            ctx.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
