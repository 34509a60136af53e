"""The Radiance side: where the programs are (the ``pyradiance`` wheel ships them), the
scene description (materials, triangles, light sources, sky), and running ``oconv``,
``ies2rad``, ``xform``, the sky generators and ``rtrace``.

Frame: Radiance's skies are +Z up (``gensky`` puts the zenith at +Z and north at +Y),
so a +Y-up glTF scene is written turned, ``(x, y, z) -> (x, -z, y)`` (a rotation: sides
and distances are unchanged, north is the scene's -Z). Irradiance does not depend on
the frame.

Photometry (Radiance's conventions): radiance in W/(sr m^2) per channel, luminance
= 179 lm/W x (0.265 R + 0.670 G + 0.065 B). A glTF value in cd/m^2 (RGB, luminance-like)
is written divided by 179, and irradiance comes back multiplied by 179: RGB lux-like
values whose Y (the same weights) is the illuminance in lux.
"""

from __future__ import annotations

import math
import os
import shlex
import subprocess
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import GpubakeError, OptionError

#: Radiance's luminous efficacy of its white (lm/W): luminance = 179 x Y(radiance)
EFFICACY = 179.0

INSTALL_HINT = "pip install 'gpubake[radiance]'"

#: sky generators --sky may run (their standard output is a Radiance description)
SKY_PROGRAMS = ("gensky", "gendaylit", "genssky")


class RadianceError(GpubakeError):
    """A Radiance program failed (exit code 1: the message carries its stderr)."""

    exit_code = 1


@dataclass(frozen=True)
class Tools:
    bin: Path
    lib: Path
    version: str

    def exe(self, name: str) -> str:
        return str(self.bin / name)

    def env(self, cwd: Path) -> dict[str, str]:
        env = dict(os.environ)
        env["PATH"] = f"{self.bin}{os.pathsep}{env.get('PATH', '')}"
        env["RAYPATH"] = f"{cwd}{os.pathsep}{self.lib}"
        return env


def find_tools() -> Tools:
    """The Radiance programs of the ``pyradiance`` wheel (an optional dependency).

    Raises :class:`OptionError` (exit 2, like the other optional extras) naming the
    install command when it is missing or incomplete.
    """
    try:
        import pyradiance
    except ImportError:
        raise OptionError("gpubake illuminate needs Radiance, from the pyradiance package: "
                          f"{INSTALL_HINT}") from None
    root = Path(pyradiance.__file__).resolve().parent
    bindir, lib = root / "bin", root / "lib"
    missing = [p for p in ("rtrace", "oconv", "xform", "ies2rad", "gensky")
               if not (bindir / p).is_file()]
    if missing or not (lib / "rayinit.cal").is_file():
        raise OptionError(f"the pyradiance package at {root} lacks Radiance's "
                          f"{', '.join(missing) or 'rayinit.cal'}; reinstall it: {INSTALL_HINT}")
    version = getattr(pyradiance, "__version__", "?")
    return Tools(bindir, lib, f"pyradiance {version}")


def radiance_version(tools: Tools, cwd: Path) -> str:
    try:
        out = subprocess.run([tools.exe("rtrace"), "-version"], capture_output=True,
                             text=True, env=tools.env(cwd), cwd=cwd, timeout=30)
        return out.stdout.strip() or out.stderr.strip()
    except (OSError, subprocess.TimeoutExpired):
        return "?"


# ---------------------------------------------------------------- frames
def frame(up: str) -> np.ndarray:
    """(3, 3) rotation from scene coordinates to Radiance's (+Z up)."""
    if up == "y":
        return np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    if up == "z":
        return np.eye(3)
    raise OptionError(f"--up {up}: expected y or z")


def euler_zyx(r: np.ndarray) -> tuple[float, float, float]:
    """(rx, ry, rz) degrees with r = Rz @ Ry @ Rx (``xform -rx . -ry . -rz .``)."""
    sy = -float(r[2, 0])
    sy = max(-1.0, min(1.0, sy))
    ry = math.asin(sy)
    if abs(sy) < 1.0 - 1e-12:
        rx = math.atan2(r[2, 1], r[2, 2])
        rz = math.atan2(r[1, 0], r[0, 0])
    else:  # gimbal lock: rx and rz turn about the same axis
        rx = 0.0
        rz = math.atan2(-r[0, 1], r[1, 1])
    return math.degrees(rx), math.degrees(ry), math.degrees(rz)


# ---------------------------------------------------------------- writing
def _g(x: float) -> str:
    return f"{float(x):.12g}"


def _rgb(c) -> str:
    return " ".join(_g(v) for v in c)


def polygons(mod: str, prefix: str, corners: np.ndarray) -> str:
    """Radiance triangles: ``mod polygon prefixN 0 0 9 x0 y0 z0 x1 ...`` (corners
    counter-clockwise seen from the front)."""
    if corners.shape[0] == 0:
        return ""
    flat = corners.reshape(-1, 9)
    body = np.char.mod("%.12g", flat)
    rows = [" ".join(r) for r in body.tolist()]
    return "".join(f"{mod} polygon {prefix}{i} 0 0 9 {r}\n" for i, r in enumerate(rows))


SPOT_CAL = """{ gpubake: the KHR_lights_punctual spot falloff
  A1..A3: spot axis (unit, pointing away from the light); A4: cos(outer angle);
  A5: 1 / max(0.001, cos(inner) - cos(outer)); D points from the receiver to the light }
spot_cd = -(Dx*A1 + Dy*A2 + Dz*A3);
spot_t = bound(0, (spot_cd - A4)*A5, 1);
spot_att = spot_t*spot_t;
"""


def material(name: str, m) -> str:
    """The Radiance material of a :class:`~.scene.SimMaterial` (not self-luminous)."""
    rho = np.asarray(m.reflect, float)
    tau = np.asarray(m.transmit, float)
    if tau.max() > 0:
        c = rho + tau
        t = m.ktd / (m.kd + m.ktd)
        return f"void trans {name} 0 0 7 {_rgb(c)} 0 0 {_g(t)} 0\n"
    return f"void plastic {name} 0 0 5 {_rgb(rho)} 0 0\n"


def emitter(name: str, m) -> str:
    return f"void light {name} 0 0 3 {_rgb(np.asarray(m.emit) / EFFICACY)}\n"


def point_light(name: str, pos, color, intensity: float, radius: float) -> str:
    """An isotropic source of ``intensity`` cd (RGB ``color``): a sphere of radius r
    whose projected area is pi r^2, so radiance = I / (179 pi r^2) in every direction."""
    rad = np.asarray(color, float) * intensity / (EFFICACY * math.pi * radius * radius)
    return (f"void light {name} 0 0 3 {_rgb(rad)}\n"
            f"{name} sphere {name}.s 0 0 4 {_rgb(pos)} {_g(radius)}\n")


def spot_light(name: str, pos, axis, color, intensity: float, inner: float, outer: float,
               radius: float) -> str:
    """A KHR spot: ``spotlight`` (cone 2 x outer, cut sharply) on the same sphere as a
    point light, modulated by the KHR falloff ((cos - cos_o)/(cos_i - cos_o))^2 clamped.
    The spotlight's direction vector is tiny: its length is Radiance's focus distance,
    added to every distance in the solid angle (1 would quarter the light at 1 m)."""
    rad = np.asarray(color, float) * intensity / (EFFICACY * math.pi * radius * radius)
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    co, ci = math.cos(outer), math.cos(inner)
    scale = 1.0 / max(0.001, ci - co)
    cone = min(2.0 * math.degrees(outer), 180.0)
    focus = axis * (radius * 1e-6)
    return (f"void brightfunc {name}.f 2 spot_att gpubake_spot.cal 0 5 {_rgb(axis)} "
            f"{_g(co)} {_g(scale)}\n"
            f"{name}.f spotlight {name} 0 0 7 {_rgb(rad)} {_g(cone)} {_rgb(focus)}\n"
            f"{name} sphere {name}.s 0 0 4 {_rgb(pos)} {_g(radius)}\n")


def directional_light(name: str, toward, color, illuminance: float,
                      angle_deg: float = 0.1) -> str:
    """A distant ``source`` of ``illuminance`` lux at normal incidence: radiance
    E / (179 x its solid angle 2 pi (1 - cos(angle / 2)))."""
    omega = 2.0 * math.pi * (1.0 - math.cos(math.radians(angle_deg) / 2.0))
    rad = np.asarray(color, float) * illuminance / (EFFICACY * omega)
    return (f"void light {name} 0 0 3 {_rgb(rad)}\n"
            f"{name} source {name}.s 0 0 4 {_rgb(toward)} {_g(angle_deg)}\n")


SKY_GLOW = """
skyfunc glow sky_glow 0 0 4 1 1 1 0
sky_glow source sky 0 0 4 0 0 1 180
skyfunc glow ground_glow 0 0 4 1 1 1 0
ground_glow source ground 0 0 4 0 0 -1 180
"""


def sky_command(sky: str) -> list[str]:
    """``--sky "gensky 3 21 12 +s"`` as an argument list; only the sky generators run."""
    try:
        args = shlex.split(sky)
    except ValueError as exc:
        raise OptionError(f"--sky {sky!r}: {exc}") from None
    if not args or os.path.basename(args[0]) not in SKY_PROGRAMS:
        raise OptionError(f"--sky {sky!r}: must start with one of {', '.join(SKY_PROGRAMS)} "
                          "(its arguments follow, e.g. --sky \"gensky 3 21 12 +s\")")
    args[0] = os.path.basename(args[0])
    if "skyfunc" in sky:
        raise OptionError(f"--sky {sky!r}: give the generator's arguments only")
    return args


# ---------------------------------------------------------------- running
def run_tool(tools: Tools, args: list[str], cwd: Path, log: list[dict], *,
             stdout=None, input_bytes: bytes | None = None, what: str = "") -> bytes:
    """Run a Radiance program (its name first), record its command line and time in
    ``log``; a failure raises :class:`RadianceError` with its stderr."""
    cmd = [tools.exe(args[0]), *args[1:]]
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, cwd=cwd, env=tools.env(cwd), input=input_bytes,
                              stdout=stdout if stdout is not None else subprocess.PIPE,
                              stderr=subprocess.PIPE)
    except OSError as exc:
        raise RadianceError(f"cannot run {args[0]}: {exc.strerror or exc}") from None
    dt = time.perf_counter() - t0
    err = proc.stderr.decode("utf-8", "replace").strip()
    log.append({"command": shlex.join(args), "seconds": round(dt, 3),
                **({"stderr": err[-4000:]} if err else {})})
    if proc.returncode != 0:
        where = f" for {what}" if what else ""
        raise RadianceError(f"{args[0]} failed (exit {proc.returncode}){where}: "
                            f"{err[-2000:] or 'no message'}")
    return proc.stdout if stdout is None else b""


def rtrace(tools: Tools, args: list[str], octree: str, rays: np.ndarray, cwd: Path,
           log: list[dict], progress: Callable[[int, int], None] | None = None
           ) -> np.ndarray:
    """Irradiance (W/m^2 RGB, (N, 3) float64) of ``rays`` ((N, 6): origin, direction)
    by ``rtrace -I -h -fdd ARGS OCTREE``, rays written by a thread and results read as
    they come (``progress(done, total)``)."""
    full = ["rtrace", "-I", "-h", "-fdd", *args, octree]
    cmd = [tools.exe("rtrace"), *full[1:]]
    n = rays.shape[0]
    data = np.ascontiguousarray(rays, np.float64).tobytes()
    t0 = time.perf_counter()
    try:
        proc = subprocess.Popen(cmd, cwd=cwd, env=tools.env(cwd), stdin=subprocess.PIPE,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                start_new_session=True)
    except OSError as exc:
        raise RadianceError(f"cannot run rtrace: {exc.strerror or exc}") from None
    err_chunks: list[bytes] = []

    def feed() -> None:
        try:
            view = memoryview(data)
            step = 1 << 16
            for i in range(0, len(view), step):
                proc.stdin.write(view[i:i + step])
            proc.stdin.close()
        except (BrokenPipeError, OSError, ValueError):
            pass

    def drain() -> None:
        err_chunks.append(proc.stderr.read())

    threads = [threading.Thread(target=feed, daemon=True),
               threading.Thread(target=drain, daemon=True)]
    for t in threads:
        t.start()
    want = n * 24
    buf = bytearray()
    try:
        while len(buf) < want:
            chunk = proc.stdout.read1(min(1 << 16, want - len(buf)))
            if not chunk:
                break
            buf.extend(chunk)
            if progress is not None:
                progress(len(buf) // 24, n)
        proc.wait()
    except BaseException:
        _kill(proc)
        raise
    for t in threads:
        t.join(timeout=5)
    dt = time.perf_counter() - t0
    err = b"".join(err_chunks).decode("utf-8", "replace").strip()
    log.append({"command": shlex.join(full), "seconds": round(dt, 3), "rays": n,
                **({"stderr": err[-4000:]} if err else {})})
    if proc.returncode != 0 or len(buf) != want:
        raise RadianceError(f"rtrace failed (exit {proc.returncode}, {len(buf) // 24} of {n} "
                            f"results): {err[-2000:] or 'no message'}")
    return np.frombuffer(bytes(buf), np.float64).reshape(n, 3)


def _kill(proc: subprocess.Popen) -> None:
    import signal

    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError, OSError):
        pass
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        pass


# ---------------------------------------------------------------- emitters as polygons
def _hull2d(pts: np.ndarray) -> np.ndarray:
    """Indices of the convex hull of (N, 2) points, counter-clockwise, collinear points
    dropped (Andrew's monotone chain)."""
    order = np.lexsort((pts[:, 1], pts[:, 0]))
    ext = float(np.ptp(pts, axis=0).max()) if len(pts) else 0.0
    eps = 1e-9 * ext * ext  # rounding: points on an edge are collinear

    def cross(o, a, b) -> float:
        return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))

    lower: list[int] = []
    for i in order:
        while len(lower) >= 2 and cross(pts[lower[-2]], pts[lower[-1]], pts[i]) <= eps:
            lower.pop()
        lower.append(int(i))
    upper: list[int] = []
    for i in order[::-1]:
        while len(upper) >= 2 and cross(pts[upper[-2]], pts[upper[-1]], pts[i]) <= eps:
            upper.pop()
        upper.append(int(i))
    return np.array(lower[:-1] + upper[:-1], np.int64)


def _find(parent: list[int], a: int) -> int:
    while parent[a] != a:
        parent[a] = parent[parent[a]]
        a = parent[a]
    return a


def merge_flat(corners: np.ndarray, rel: float = 1e-9) -> list[np.ndarray]:
    """Coplanar, connected triangles that exactly tile a parallelogram, as that
    parallelogram: a window panel of many triangles becomes one Radiance source, which
    Radiance samples exactly (other flat sources it samples through a square of the
    same area: a few % off) and tests with one shadow ray instead of many. Other
    pieces keep their triangles, pairs forming a parallelogram joined.
    corners: (T, 3, 3), front counter-clockwise. Returns polygons ((k, 3) arrays,
    counter-clockwise from the front); triangles that do not merge come back alone."""
    t = corners.shape[0]
    if t == 0:
        return []
    e1 = corners[:, 1] - corners[:, 0]
    e2 = corners[:, 2] - corners[:, 0]
    cr = np.cross(e1, e2)
    area2 = np.linalg.norm(cr, axis=1)
    n = cr / area2[:, None]
    scale = float(np.abs(corners).max()) or 1.0
    tol = rel * 1e3 * scale
    # planes: normal and offset, rounded
    key_n = np.round(n / 1e-6).astype(np.int64)
    key_d = np.round(np.einsum("ij,ij->i", n, corners[:, 0]) / tol).astype(np.int64)
    groups: dict[tuple, list[int]] = {}
    for i in range(t):
        groups.setdefault((*key_n[i], key_d[i]), []).append(i)
    out: list[np.ndarray] = []
    for members in groups.values():
        # connected components by shared (rounded) vertex positions
        vkey: dict[tuple, int] = {}
        parent = list(range(len(members)))
        for j, ti in enumerate(members):
            for c in corners[ti]:
                k = tuple(np.round(c / tol).astype(np.int64))
                if k in vkey:
                    ra, rb = _find(parent, j), _find(parent, vkey[k])
                    if ra != rb:
                        parent[ra] = rb
                else:
                    vkey[k] = j
        comps: dict[int, list[int]] = {}
        for j, ti in enumerate(members):
            comps.setdefault(_find(parent, j), []).append(ti)
        for tris in comps.values():
            if len(tris) == 1:
                out.append(corners[tris[0]])
                continue
            nn = n[tris[0]]
            u = e1[tris[0]] / np.linalg.norm(e1[tris[0]])
            v = np.cross(nn, u)
            pts3 = corners[tris].reshape(-1, 3)
            o = pts3[0]
            pts2 = np.stack([(pts3 - o) @ u, (pts3 - o) @ v], axis=1)
            hull = _hull2d(pts2)
            h = pts2[hull]
            hull_area = 0.5 * abs(float(np.sum(h[:, 0] * np.roll(h[:, 1], -1)
                                               - np.roll(h[:, 0], -1) * h[:, 1])))
            tri_area = 0.5 * float(area2[tris].sum())
            q = pts2[hull]
            if (len(hull) == 4 and abs(hull_area - tri_area) <= 1e-7 * tri_area
                    and np.abs(q[0] + q[2] - q[1] - q[3]).max() <= 1e-7 * np.abs(q).max()):
                out.append(pts3[hull])  # exactly a parallelogram: one exact source
            else:
                out.extend(_pairs(corners[tris], tol))
    return out


def _pairs(tris: np.ndarray, tol: float) -> list[np.ndarray]:
    """Triangles, with pairs that share an edge and together form a parallelogram
    (a quad of a grid) joined into that parallelogram."""
    keys = [[tuple(np.round(c / tol).astype(np.int64)) for c in t] for t in tris]
    edge: dict[frozenset, int] = {}
    done = [False] * len(tris)
    out: list[np.ndarray] = []
    for i, ks in enumerate(keys):
        if done[i]:
            continue
        for e in range(3):
            a, b, c = ks[e], ks[(e + 1) % 3], ks[(e + 2) % 3]
            j = edge.get(frozenset((a, b)))
            if j is None or done[j]:
                continue
            d = next(k for k in keys[j] if k not in (a, b))
            if all(abs(ca + cd - pa - pb) <= 1 for ca, cd, pa, pb in zip(c, d, a, b)):
                pa, pb, pc = (tris[i][e], tris[i][(e + 1) % 3], tris[i][(e + 2) % 3])
                pd = tris[j][keys[j].index(d)]
                out.append(np.array([pa, pd, pb, pc]))  # counter-clockwise, as tri i
                done[i] = done[j] = True
                break
        if not done[i]:
            for e in range(3):
                edge.setdefault(frozenset((ks[e], ks[(e + 1) % 3])), i)
    return [t for t, dn in zip(tris, done) if not dn] + out


def polygon_list(mod: str, prefix: str, polys: list[np.ndarray]) -> str:
    lines = []
    for i, p in enumerate(polys):
        coords = " ".join(np.char.mod("%.12g", p.reshape(-1)).tolist())
        lines.append(f"{mod} polygon {prefix}{i} 0 0 {p.size} {coords}\n")
    return "".join(lines)
