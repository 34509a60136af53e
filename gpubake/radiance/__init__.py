"""``gpubake illuminate``: compute a scene's per-vertex illuminance with Radiance.

Reads a glTF scene of the scene format (``docs/SCENE_FORMAT.md``) that has no
``_ILLUMINANCE_*`` attributes (or replaces them), describes it to Radiance (materials
from colour x kd / ktd with textures averaged, self-luminous surfaces as ``light``,
``KHR_lights_punctual`` point, spot and directional lights, IES luminaires through
``ies2rad``, an optional sky), computes the irradiance at every vertex on each side
with ``rtrace -I`` and writes the same scene with ``_ILLUMINANCE_POS`` (and, for
two-sided or transmissive materials, ``_ILLUMINANCE_NEG``) in lux, ready for
``gpubake bake``.

Radiance comes from the optional ``pyradiance`` wheel (``pip install
'gpubake[radiance]'``). Conventions are in :mod:`.rad`; the README's "Lighting a scene
with Radiance" lists inputs, units, simplifications and options.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..colour import Y_WEIGHTS
from ..errors import OptionError, SceneDataError
from ..outdir import sha256_file, write_bytes_atomic, write_json_atomic
from . import rad as R
from .output import PrimResult, lit_glb
from .scene import LightScene, read_scene, split_vertices

#: ``--quality`` presets, after Radiance's ``rad`` (QUALITY= LOW / MEDIUM / HIGH) for an
#: interior: ambient bounces, accuracy, resolution, divisions, super-samples; direct
#: source subdivision, jitter, threshold, certainty; reflection and weight limits.
QUALITY: dict[str, dict[str, float]] = {
    "low": {"ab": 3, "aa": 0.25, "ar": 32, "ad": 256, "as": 64,
            "ds": 0.3, "dj": 0.0, "dt": 0.1, "dc": 0.5, "lr": 6, "lw": 2e-3},
    "medium": {"ab": 5, "aa": 0.15, "ar": 64, "ad": 512, "as": 128,
               "ds": 0.2, "dj": 0.5, "dt": 0.05, "dc": 0.75, "lr": 8, "lw": 5e-4},
    "high": {"ab": 7, "aa": 0.1, "ar": 128, "ad": 1024, "as": 256,
             "ds": 0.05, "dj": 0.7, "dt": 0.02, "dc": 0.9, "lr": 10, "lw": 1e-4},
}
#: the rtrace options a preset sets, in the order written
RTRACE_KEYS = ("ab", "aa", "ar", "ad", "as", "ds", "dj", "dt", "dc", "lr", "lw")
_INT_KEYS = {"ab", "ar", "ad", "as", "lr"}

REPORT_NAME = "illuminate.json"


@dataclass
class IlluminateOptions:
    """What ``gpubake illuminate`` takes (flags of the same names, ``-`` for ``_``)."""

    quality: str = "medium"
    ab: int | None = None  # None: the preset's
    aa: float | None = None
    ar: int | None = None
    ad: int | None = None
    as_: int | None = None
    rtrace_args: str = ""  # further rtrace options, appended last (override the above)
    sky: str | None = None  # "gensky 3 21 12 +s" or "gendaylit ..."
    up: str = "y"  # the scene's up axis (where a sky's zenith is)
    split_angle: float = 30.0  # degrees between face normals that split a vertex
    offset: float | None = None  # metres off the surface; None: 1e-5 x scene diagonal
    point_radius: float = 0.001  # metres: the sphere of a point or spot light
    processes: int | None = None  # rtrace -n; None: the CPUs this process may use
    quiet: bool = False

    def check(self) -> None:
        if self.quality not in QUALITY:
            raise OptionError(f"--quality {self.quality}: expected one of "
                              f"{', '.join(QUALITY)}")
        for name, lo in (("ab", 0), ("ar", 0), ("ad", 1), ("as_", 0)):
            v = getattr(self, name)
            if v is not None and (not isinstance(v, int) or isinstance(v, bool) or v < lo):
                raise OptionError(f"--{name.rstrip('_')} {v}: expected an integer >= {lo}")
        if self.aa is not None and not (math.isfinite(self.aa) and self.aa >= 0):
            raise OptionError(f"--aa {self.aa}: expected a number >= 0")
        if self.up not in ("y", "z"):
            raise OptionError(f"--up {self.up}: expected y or z")
        if not (math.isfinite(self.split_angle) and 0 <= self.split_angle <= 180):
            raise OptionError(f"--split-angle {self.split_angle}: expected degrees in 0..180")
        if self.offset is not None and not (math.isfinite(self.offset) and self.offset > 0):
            raise OptionError(f"--offset {self.offset}: expected metres > 0")
        if not (math.isfinite(self.point_radius) and self.point_radius > 0):
            raise OptionError(f"--point-radius {self.point_radius}: expected metres > 0")
        if self.processes is not None and self.processes < 1:
            raise OptionError(f"--processes {self.processes}: expected >= 1")
        if self.sky is not None:
            R.sky_command(self.sky)
        self.rtrace_list()

    def parameters(self) -> dict[str, float]:
        """The rtrace parameters: the preset, overridden by the options given."""
        p = dict(QUALITY[self.quality])
        for k in ("ab", "aa", "ar", "ad"):
            if getattr(self, k) is not None:
                p[k] = getattr(self, k)
        if self.as_ is not None:
            p["as"] = self.as_
        p["lr"] = max(int(p["lr"]), int(p["ab"]) + 2)  # every bounce is a reflection
        if p["aa"] == 0:  # pure Monte Carlo: a ray's weight falls by 1/ad per bounce,
            p["lw"] = min(p["lw"], 1e-9)  # the preset's limit would cut deep bounces
        return p

    def rtrace_list(self) -> list[str]:
        import shlex

        try:
            extra = shlex.split(self.rtrace_args or "")
        except ValueError as exc:
            raise OptionError(f"--rtrace-args {self.rtrace_args!r}: {exc}") from None
        if extra and not extra[0].startswith("-"):
            raise OptionError(f"--rtrace-args {self.rtrace_args!r}: expected rtrace options "
                              "(-name value ...)")
        banned = {"-I", "-h", "-fdd", "-i", "-o", "-x", "-y"}
        bad = [a for a in extra if a in banned or a.startswith(("-f", "-o", "-h"))]
        if bad:
            raise OptionError(f"--rtrace-args: {bad[0]} is set by gpubake illuminate")
        return extra


def _cpus() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)




def check_output(output: Path, report: Path, inputs: list[str], overwrite: bool) -> None:
    """Refuse an output (or report) that is an input of the scene, a folder, not a .glb,
    or an existing file gpubake did not write there (unless ``overwrite``).

    An existing output is "ours" when the report beside it names it with the same
    SHA-256; an existing report is ours when it is an ``illuminate`` report.
    """
    if output.suffix.lower() != ".glb":
        raise OptionError(f"-o {output}: the lit scene is written as a .glb file "
                          "(give a name ending in .glb)")
    resolved = {Path(os.path.realpath(f)) for f in inputs}
    for what, p in (("-o", output), ("--report", report)):
        rp = Path(os.path.realpath(p))
        if rp in resolved:
            raise OptionError(f"{what} {p}: is an input of this scene; refusing to overwrite "
                              "it (--overwrite does not change this)")
        if rp.is_dir():
            raise OptionError(f"{what} {p}: is a folder; give a file name")
    if Path(os.path.realpath(output)) == Path(os.path.realpath(report)):
        raise OptionError(f"--report {report}: is the output file")
    old = None
    if report.is_file():
        try:
            old = json.loads(report.read_text())
        except (OSError, ValueError, UnicodeDecodeError):
            old = None
        if not (isinstance(old, dict) and old.get("tool") == "gpubake illuminate"):
            old = None
            if not overwrite:
                raise OptionError(f"--report {report}: the file exists and is not a gpubake "
                                  "illuminate report; choose another --report or pass "
                                  "--overwrite")
    if output.exists() and not overwrite:
        ours = (old is not None and Path(str(old.get("output", ""))).name == output.name
                and old.get("output_sha256") == sha256_file(output))
        if not ours:
            raise OptionError(f"-o {output}: the file exists and is not the output of a "
                              "previous gpubake illuminate (its report beside it does not "
                              "list it); choose another name or pass --overwrite")


class _Progress:
    def __init__(self, quiet: bool, stream=None) -> None:
        self.quiet = quiet
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.t0 = time.perf_counter()
        self._last = -1

    def say(self, text: str) -> None:
        if not self.quiet:
            self.stream.write(f"gpubake illuminate: {text}\n")
            self.stream.flush()

    def rays(self, done: int, total: int) -> None:
        if self.quiet or total == 0:
            return
        pct = int(100 * done / total)
        step = pct if self.tty else pct // 10 * 10
        if step == self._last:
            return
        self._last = step
        el = time.perf_counter() - self.t0
        if self.tty:
            self.stream.write(f"\rgpubake illuminate: rtrace {done:,}/{total:,} points "
                              f"({pct}%, {el:.1f} s)" + ("\n" if done >= total else ""))
        else:
            self.stream.write(f"gpubake illuminate: rtrace {pct}% ({done:,}/{total:,} points, "
                              f"{el:.1f} s)\n")
        self.stream.flush()


def _light_count(scene: LightScene) -> tuple[list[int], int]:
    used = {scene.default_material if p.material is None else p.material for p in scene.prims}
    emissive = [i for i in sorted(used) if scene.materials[i].emissive]
    return emissive, len(scene.lights)


def describe(scene: LightScene, opts: IlluminateOptions, eps: float, tools: R.Tools,
             work: Path, log: list[dict]) -> tuple[str, dict]:
    """Write the Radiance description into ``work``: returns the octree's file name and
    counts."""
    rot = R.frame(opts.up)
    parts: list[str] = ["# gpubake illuminate: scene description\n"]
    counts = {"radiance_polygons": 0, "emitting_polygons": 0, "skipped_degenerate": 0}
    for i, m in enumerate(scene.materials):
        if m.emissive:
            parts.append(R.emitter(f"m{i}", m))
        else:
            parts.append(R.material(f"m{i}", m))
    for k, p in enumerate(scene.prims):
        mi = scene.default_material if p.material is None else p.material
        m = scene.materials[mi]
        tri = p.tri.copy()
        tri[p.flip] = tri[p.flip][:, [0, 2, 1]]  # front = positive side
        corners = p.positions[tri] @ rot.T
        e1 = corners[:, 1] - corners[:, 0]
        e2 = corners[:, 2] - corners[:, 0]
        cr = np.cross(e1, e2)
        area2 = np.linalg.norm(cr, axis=1)
        scale2 = np.maximum(np.einsum("ij,ij->i", e1, e1), np.einsum("ij,ij->i", e2, e2))
        keep = area2 > 1e-10 * np.maximum(scale2, 1e-300)
        counts["skipped_degenerate"] += int(np.count_nonzero(~keep))
        corners = corners[keep]
        if m.emissive:  # one source per flat convex piece (a window: one polygon)
            polys = R.merge_flat(corners)
            parts.append(R.polygon_list(f"m{mi}", f"p{k}.", polys))
            counts["radiance_polygons"] += len(polys)
            counts["emitting_polygons"] += len(polys)
            if m.double_sided:  # light is one-sided: a reversed copy just behind
                back = []
                for q in polys:
                    nq = np.cross(q[1] - q[0], q[2] - q[0])
                    nq /= np.linalg.norm(nq)
                    back.append(q[::-1] - (eps / 4) * nq)
                parts.append(R.polygon_list(f"m{mi}", f"b{k}.", back))
                counts["emitting_polygons"] += len(back)
        else:
            parts.append(R.polygons(f"m{mi}", f"p{k}.", corners))
            counts["radiance_polygons"] += corners.shape[0]
    lights_out = []
    spot_cal = False
    for li, light in enumerate(scene.lights):
        pos = rot @ light.position
        axis = rot @ light.direction
        name = f"L{li}"
        entry = {"name": light.name, "node": light.node, "kind": light.kind,
                 "position": [round(float(v), 6) for v in light.position],
                 "color": list(light.color)}
        if light.kind == "point":
            parts.append(R.point_light(name, pos, light.color, light.intensity,
                                       opts.point_radius))
            entry["intensity_cd"] = light.intensity
        elif light.kind == "spot":
            parts.append(R.spot_light(name, pos, axis, light.color, light.intensity,
                                      light.inner, light.outer, opts.point_radius))
            entry.update(intensity_cd=light.intensity, direction=[float(v) for v in
                                                                  light.direction],
                         inner_cone_rad=light.inner, outer_cone_rad=light.outer)
            spot_cal = True
        elif light.kind == "directional":
            parts.append(R.directional_light(name, -axis, light.color, light.intensity))
            entry.update(illuminance_lux=light.intensity,
                         direction=[float(v) for v in light.direction])
        else:  # IES
            parts.append(_ies(light, li, rot, tools, work, log))
            entry.update(ies=str(light.ies), multiplier=light.ies_multiplier)
        lights_out.append(entry)
    if spot_cal:
        (work / "gpubake_spot.cal").write_text(R.SPOT_CAL)
    sky_text = ""
    if opts.sky:
        args = R.sky_command(opts.sky)
        sky_text = R.run_tool(tools, args, work, log, what="the sky").decode(
            "utf-8", "replace") + R.SKY_GLOW
        parts.append(sky_text)
    (work / "scene.rad").write_text("".join(parts))
    with open(work / "scene.oct", "wb") as octree:
        R.run_tool(tools, ["oconv", "-f", "scene.rad"], work, log, what="the scene",
                   stdout=octree)
    counts["lights"] = lights_out
    return "scene.oct", counts


def _ies(light, li: int, rot: np.ndarray, tools: R.Tools, work: Path, log: list[dict]) -> str:
    """An IES luminaire by ``ies2rad`` (metres, colour and multiplier), placed by
    ``xform``: its nadir (IES 0 degrees vertical) along the node's -Z, 0 degrees
    horizontal along the node's +X."""
    import shutil

    name = f"ies{li}"
    src = work / f"{name}.ies"
    shutil.copyfile(light.ies, src)
    R.run_tool(tools, ["ies2rad", "-dm", "-o", name, "-t", "default",
                       "-c", *(R._g(c) for c in light.color), "-m", R._g(light.ies_multiplier),
                       src.name], work, log, what=str(light.ies))
    rx, ry, rz = R.euler_zyx(rot @ light.rotation)
    pos = rot @ light.position
    return R.run_tool(tools, ["xform", "-rx", R._g(rx), "-ry", R._g(ry), "-rz", R._g(rz),
                              "-t", *(R._g(v) for v in pos), f"{name}.rad"], work, log,
                      what=str(light.ies)).decode("utf-8", "replace")


@contextlib.contextmanager
def _work_dir(keep: str | os.PathLike | None):
    """Radiance's working folder: a temporary one, or ``keep`` (new or empty: a stale
    ambient file would be reused by rtrace), left in place."""
    if keep is None:
        with tempfile.TemporaryDirectory(prefix="gpubake-illuminate-") as tmp:
            yield Path(tmp)
        return
    keep = Path(keep)
    if keep.exists() and (not keep.is_dir() or any(keep.iterdir())):
        raise OptionError(f"keep_dir {keep}: expected a new or empty folder")
    keep.mkdir(parents=True, exist_ok=True)
    yield keep.resolve()


def illuminate(scene_path: str | os.PathLike, output: str | os.PathLike,
               opts: IlluminateOptions | None = None, *, report: str | os.PathLike | None = None,
               overwrite: bool = False, progress_stream=None,
               keep_dir: str | os.PathLike | None = None) -> dict:
    """Light ``scene_path`` with Radiance and write ``output`` (.glb) and its report
    (``illuminate.json`` beside it unless ``report``); returns the report.

    keep_dir: a new (or empty) folder to do Radiance's work in and keep afterwards
    (``scene.rad``, ``scene.oct``, ``ambient.amb``, IES conversions; the report's
    ``work_dir``), e.g. to render the same description with ``rpict``; by default a
    temporary folder, removed.

    Raises :class:`~gpubake.errors.OptionError` (exit 2) for bad options, a missing
    ``pyradiance`` or a refused output; the loader's errors for a bad scene;
    :class:`~gpubake.errors.SceneDataError` (exit 5) for a scene without any light
    source (and no sky); :class:`.rad.RadianceError` (exit 1) when Radiance fails.
    """
    from .. import __version__

    opts = opts or IlluminateOptions()
    opts.check()
    t_all = time.perf_counter()
    timings: dict[str, float] = {}
    prog = _Progress(opts.quiet, progress_stream)
    tools = R.find_tools()
    scene_path = Path(scene_path)
    output = Path(output)
    report_path = Path(report) if report is not None else output.parent / REPORT_NAME
    if output.suffix.lower() != ".glb":
        check_output(output, report_path, [], overwrite)  # the suffix message first

    t = time.perf_counter()
    scene = read_scene(scene_path)
    check_output(output, report_path, scene.files, overwrite)
    warnings = list(scene.warnings)
    emissive, n_lights = _light_count(scene)
    if not emissive and not n_lights and not opts.sky:
        raise SceneDataError(
            f"{scene_path}: the scene has no light source: no KHR_lights_punctual light, no "
            "material with extras.self_luminance, no extras.ies; add one, or give a sky "
            "(--sky \"gensky MONTH DAY HOUR\")")
    samples = [split_vertices(p, opts.split_angle) for p in scene.prims]
    allp = np.concatenate([p.positions for p in scene.prims])
    diag = float(np.linalg.norm(allp.max(axis=0) - allp.min(axis=0)))
    eps = opts.offset if opts.offset is not None else max(1e-5 * diag, 1e-5)
    timings["read"] = time.perf_counter() - t
    n_tri = sum(p.tri.shape[0] for p in scene.prims)
    prog.say(f"{scene_path.name}: {len(scene.prims)} primitives, {n_tri:,} triangles, "
             f"{n_lights} lights, {len(emissive)} self-luminous materials"
             f"{', sky' if opts.sky else ''} ({timings['read']:.2f} s)")
    if opts.sky and opts.parameters()["ab"] == 0:
        warnings.append("a sky with -ab 0 gives only the sun's direct light (the sky "
                        "itself is reached by ambient bounces: -ab >= 1)")

    # the rays: E+ at every used vertex, E- where the material is two-sided or transmissive
    rot = R.frame(opts.up)
    rays, slots = [], []
    for k, (p, s) in enumerate(zip(scene.prims, samples)):
        used = np.nonzero(s.used)[0]
        two = scene.material_of(p).two_sided
        for sign in (1.0, -1.0) if two else (1.0,):
            n = s.normals[used] * sign
            org = s.points[used] + eps * n + eps * s.inward[used]
            rays.append(np.concatenate([org @ rot.T, n @ rot.T], axis=1))
            slots.append((k, sign, used))
    rays_a = np.concatenate(rays) if rays else np.zeros((0, 6))
    params = opts.parameters()
    procs = opts.processes or _cpus()
    args = []
    for key in RTRACE_KEYS:
        v = params[key]
        args += [f"-{key}", str(int(v)) if key in _INT_KEYS else R._g(v)]
    args += ["-n", str(procs)]
    log: list[dict] = []
    with _work_dir(keep_dir) as work:
        t = time.perf_counter()
        octree, counts = describe(scene, opts, eps, tools, work, log)
        timings["describe"] = time.perf_counter() - t
        prog.say(f"Radiance scene: {counts['radiance_polygons']:,} polygons, "
                 f"{len(counts['lights'])} light sources ({timings['describe']:.2f} s)")
        if params["aa"] > 0:
            args += ["-af", "ambient.amb"]
        args += opts.rtrace_list()
        t = time.perf_counter()
        prog.say(f"rtrace {' '.join(args)} on {rays_a.shape[0]:,} points")
        prog.t0 = time.perf_counter()
        irr = R.rtrace(tools, args, octree, rays_a, work, log, progress=prog.rays)
        timings["rtrace"] = time.perf_counter() - t
        version = R.radiance_version(tools, work)
    for entry in log:
        for line in (entry.get("stderr") or "").splitlines():
            if "warning" in line.lower():
                warnings.append(f"{entry['command'].split()[0]}: {line.strip()}")
    e = (R.EFFICACY * irr).astype(np.float32)
    if not np.all(np.isfinite(e)):
        raise R.RadianceError("rtrace returned NaN/Inf irradiance")
    e = np.maximum(e, 0.0)

    t = time.perf_counter()
    results: dict[int, PrimResult] = {}
    pos = 0
    for k, s in enumerate(samples):
        results[k] = PrimResult(samples=s, e_pos=np.zeros((s.src.size, 3), np.float32),
                                e_neg=(np.zeros((s.src.size, 3), np.float32)
                                       if scene.material_of(scene.prims[k]).two_sided
                                       else None))
    for k, sign, used in slots:
        block = e[pos:pos + used.size]
        pos += used.size
        target = results[k].e_pos if sign > 0 else results[k].e_neg
        target[used] = block
    glb, notes = lit_glb(scene, results)
    write_bytes_atomic(output, glb)
    timings["write"] = time.perf_counter() - t
    timings["total"] = time.perf_counter() - t_all

    wy = np.asarray(Y_WEIGHTS["radiance"])
    ypos = np.concatenate([r.e_pos for r in results.values()]) @ wy
    negs = [r.e_neg for r in results.values() if r.e_neg is not None]
    yneg = np.concatenate(negs) @ wy if negs else np.zeros(0)
    v_in = sum(s.n_input for s in samples)
    v_out = sum(int(s.src.size) for s in samples)
    doc = {
        "tool": "gpubake illuminate",
        "gpubake_version": __version__,
        "radiance": version,
        "radiance_package": tools.version,
        "input": str(scene_path),
        "output": str(output),
        "output_bytes": len(glb),
        "output_sha256": hashlib.sha256(glb).hexdigest(),
        "conventions": {
            "illuminance": "_ILLUMINANCE_POS/_NEG are RGB lux-like values: 179 lm/W x "
                           "Radiance irradiance per channel; their Y with Radiance's "
                           "weights (0.265, 0.670, 0.065) is the illuminance in lux "
                           "(bake with --primaries radiance for that Y)",
            "frame": "+Y up scenes are given to Radiance turned (x, y, z) -> (x, -z, y) "
                     "(zenith +Y, north -Z)" if opts.up == "y" else
                     "+Z up scene given to Radiance as it is (north +Y)",
            "offset_m": eps,
        },
        "options": {**{k: v for k, v in asdict(opts).items() if k != "as_"},
                    "as": opts.as_, "rtrace_parameters": params, "processes": procs},
        "scene": {
            "primitives": len(scene.prims), "triangles": n_tri,
            "vertices_in": v_in, "vertices_out": v_out, "vertices_split": v_out - v_in,
            "points_traced": int(rays_a.shape[0]),
            "two_sided_primitives": sum(1 for p in scene.prims
                                        if scene.material_of(p).two_sided),
            **notes,
            "radiance_polygons": counts["radiance_polygons"],
            "emitting_polygons": counts["emitting_polygons"],
            "degenerate_triangles_skipped": counts["skipped_degenerate"],
        },
        "lights": counts["lights"],
        "self_luminous_materials": [scene.materials[i].name for i in emissive],
        "sky": opts.sky,
        "materials": [{"name": m.name, "reflectance_rgb": list(m.reflect),
                       "transmittance_rgb": list(m.transmit),
                       "self_luminance_rgb": list(m.emit),
                       **({"texture_mean_rgb": list(m.texture_mean)} if m.texture_mean
                          else {})} for m in scene.materials[:-1]],
        "commands": log,
        "illuminance_lux": {
            "pos": [float(ypos.min()), float(ypos.max())] if ypos.size else None,
            "neg": [float(yneg.min()), float(yneg.max())] if yneg.size else None,
        },
        "timings_s": {k: round(v, 3) for k, v in timings.items()},
        "warnings": warnings,
        **({"work_dir": str(keep_dir)} if keep_dir is not None else {}),
    }
    write_json_atomic(report_path, doc)
    prog.say(f"wrote {output} ({len(glb):,} bytes) and {report_path}: E+ "
             f"{doc['illuminance_lux']['pos'][0]:.4g} .. {doc['illuminance_lux']['pos'][1]:.4g}"
             f" lux; {timings['total']:.2f} s (read {timings['read']:.2f}, describe "
             f"{timings['describe']:.2f}, rtrace {timings['rtrace']:.2f}, write "
             f"{timings['write']:.2f})")
    for w in warnings:
        if not opts.quiet:
            (progress_stream or sys.stderr).write(f"gpubake illuminate: warning: {w}\n")
    return doc


__all__ = ["QUALITY", "IlluminateOptions", "illuminate"]


#: luminous intensity (cd) of each lamp ``gpubake demo --illuminate`` puts in the room's
#: shades (about a 7,500 lm bulb: the built-in room's illuminance maps, from an
#: independent path tracer, show E d^2 of about 550..660 cd on the shades)
DEMO_LAMP_CD = 600.0


def demo_lamps(scene_path: str | os.PathLike, prefix: str = "shade",
               intensity: float = DEMO_LAMP_CD) -> bytes:
    """The scene with a KHR_lights_punctual point light of ``intensity`` cd at the
    centre of the bounding box of every primitive whose node is named ``prefix...``
    (the built-in room's four lamp shades), as GLB bytes."""
    from .output import with_point_lights

    scene = read_scene(scene_path)
    lamps = []
    for p in scene.prims:
        if p.name.startswith(prefix):
            c = 0.5 * (p.positions.min(axis=0) + p.positions.max(axis=0))
            lamps.append((f"lamp_{p.name}", c, intensity))
    if not lamps:
        raise SceneDataError(f"{scene_path}: no node named {prefix}* to put a lamp in")
    return with_point_lights(scene, lamps)
