"""Shared helpers of the scene writers (VRML97, X3D, glTF).

* :func:`check_mesh` validates an :class:`~gpubake.stages.ExportMesh`.
* :class:`Quantizer` rounds positions and page coordinates to the output
  precision *as integers*, so that welding (exact equality of the rounded rows,
  :func:`weld`) and number formatting (:func:`encode_rows`) agree exactly.
* :func:`shape_chunks` splits the faces into shapes: per page, then into chunks
  of at most ``chunk_faces`` faces.
* :func:`camera_frame`, :func:`rotation_to_axis_angle`, :func:`rotation_to_quaternion`
  and :func:`min_fov` implement the camera conventions shared by the writers and
  :mod:`gpubake.render`.
* :func:`atomic_output` writes a file under a temporary name in the same folder
  and renames it into place (never a half-written scene).
* The per-shape work (welding, number text) runs on a few threads, results in
  order (:func:`gpubake.threads.ordered_map`).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np

from ..stages import Camera, ExportMesh
from ..threads import ordered_map

#: relative precision of positions: 1e-5 of the scene's largest extent
POSITION_REL_PRECISION = 1e-5
#: texture coordinates are rounded to better than this many texels
TEXEL_PRECISION = 0.01


def check_mesh(mesh: ExportMesh) -> None:
    """Raise ValueError when the arrays of ``mesh`` are inconsistent."""
    f = int(np.shape(mesh.positions)[0])
    if np.shape(mesh.positions) != (f, 3, 3):
        raise ValueError(f"positions must be (F, 3, 3), got {np.shape(mesh.positions)}")
    if np.shape(mesh.page_uv) != (f, 3, 2):
        raise ValueError(f"page_uv must be (F, 3, 2), got {np.shape(mesh.page_uv)}")
    if np.shape(mesh.page) != (f,):
        raise ValueError(f"page must be (F,), got {np.shape(mesh.page)}")
    if np.shape(mesh.object_id) != (f,):
        raise ValueError(f"object_id must be (F,), got {np.shape(mesh.object_id)}")
    n_pages = len(mesh.page_files)
    if np.shape(mesh.page_sizes) != (n_pages, 2):
        raise ValueError(
            f"page_sizes must be ({n_pages}, 2) for {n_pages} page files, "
            f"got {np.shape(mesh.page_sizes)}"
        )
    if f:
        if not (np.isfinite(mesh.positions).all() and np.isfinite(mesh.page_uv).all()):
            raise ValueError("positions/page_uv contain NaN or Inf")
        lo, hi = int(np.min(mesh.page)), int(np.max(mesh.page))
        if lo < 0 or hi >= n_pages:
            raise ValueError(f"page index {lo if lo < 0 else hi} out of range [0, {n_pages})")


# ---------------------------------------------------------------- precision


def scene_extent(positions: np.ndarray) -> float:
    """Largest side of the axis-aligned bounding box (1.0 for an empty/flat-point scene)."""
    if positions.size == 0:
        return 1.0
    p = positions.reshape(-1, 3)
    # column by column: numpy reduces axis 0 of an (N, 3) array ~7x slower
    ext = float(max(p[:, k].max() - p[:, k].min() for k in range(3)))
    return ext if ext > 0 else max(1.0, float(np.max(np.abs(p))))


def position_decimals(extent: float, rel: float = POSITION_REL_PRECISION) -> int:
    """Decimals so that the rounding step is <= ``rel`` * ``extent``."""
    return max(0, int(math.ceil(-math.log10(extent * rel) - 1e-9)))


def texcoord_decimals(page_size: int) -> int:
    """Decimals of [0, 1] texture coordinates for a page of ``page_size`` texels.

    ``ceil(log10(page_size * 100))``: the rounding error (half a step) is then
    below 0.005 texel, well below :data:`TEXEL_PRECISION`.
    """
    return max(1, int(math.ceil(math.log10(max(int(page_size), 1) / TEXEL_PRECISION) - 1e-9)))


def quantize(x: np.ndarray, decimals: int) -> np.ndarray:
    """Round to ``decimals`` decimals, as int64 multiples of 10**-decimals."""
    return np.rint(np.asarray(x, dtype=np.float64) * 10.0**decimals).astype(np.int64)


def encode_rows(q: np.ndarray, decimals: int = 0, sep: str = " ", end: str = "\n") -> str:
    """Text of the quantised integers ``q`` (N, k), value = q * 10**-decimals.

    Values of a row are separated by ``sep``, every row ends with ``end`` (one
    character each). Exact (integer arithmetic) and compact: no leading or
    trailing zeros, no trailing point, no ``-0`` (``1250, 3 -> "1.25"``,
    ``-2000, 3 -> "-2"``, ``5, 2 -> "0.05"``). Vectorised: the characters are
    laid out at fixed width (uint8), then the unwanted ones are masked out. Digits
    come from repeated division by the scalar 10 (NumPy divides by a scalar with
    libdivide, ~5x faster than by a broadcast array of powers of ten).
    """
    if len(sep) != 1 or len(end) != 1:
        raise ValueError("sep and end must be single characters")
    q = np.asarray(q, dtype=np.int64)
    if q.ndim == 1:
        q = q[:, None]
    n, k = q.shape
    if n == 0:
        return ""
    v = q.reshape(-1)
    neg = v < 0
    a = np.abs(v)
    d = int(decimals)
    if d > 0:
        ip = a // (10 ** d)
        fp = a - ip * (10 ** d)
    else:
        ip, fp = a, None
    n_int = max(1, len(str(int(ip.max()))))
    width = 1 + n_int + (1 + d if d > 0 else 0) + 1
    chars = np.empty((v.size, width), np.uint8)
    keep = np.empty((v.size, width), bool)
    chars[:, 0] = ord("-")
    keep[:, 0] = neg
    t = ip  # integer digits, the units first (column 1 + j: place 10^(n_int - 1 - j))
    for j in range(n_int - 1, -1, -1):
        t10 = t // 10
        chars[:, 1 + j] = t - t10 * 10
        t = t10
        keep[:, 1 + j] = ip >= 10 ** (n_int - 1 - j) if j < n_int - 1 else True
    if d > 0:
        chars[:, 1 + n_int] = ord(".")
        nz = np.zeros(v.size, bool)  # a nonzero digit at this place or after it
        t = fp
        for j in range(d - 1, -1, -1):
            t10 = t // 10
            dig = t - t10 * 10
            chars[:, 2 + n_int + j] = dig
            nz |= dig != 0
            keep[:, 2 + n_int + j] = nz
            t = t10
        keep[:, 1 + n_int] = nz
    digits = chars[:, 1:1 + n_int]
    digits += ord("0")
    if d > 0:
        chars[:, 2 + n_int:-1] += ord("0")
    chars[:, -1] = ord(sep)
    chars.reshape(n, k, width)[:, -1, -1] = ord(end)
    keep[:, -1] = True
    return chars[keep].tobytes().decode("ascii")


def face_index_text(tris: np.ndarray) -> str:
    """coordIndex text of (F, 3) triangle indices: one ``a b c -1`` line per face."""
    tris = np.asarray(tris, dtype=np.int64)
    rows = np.concatenate([tris, np.full((tris.shape[0], 1), -1, np.int64)], axis=1)
    return encode_rows(rows)


# ---------------------------------------------------------------- welding


@dataclass(frozen=True)
class WeldedShape:
    """One shape: welded vertices and triangle indices.

    pos_q: (V, 3) int64 positions quantised with ``pos_decimals``.
    uv_q:  (V, 2) int64 page (u, v) quantised with ``uv_decimals`` (v down).
    tris:  (F, 3) int64 indices into the vertices, corner order of the input.
    page:  page index; faces: (F,) indices of the faces in the ExportMesh.
    """

    page: int
    faces: np.ndarray
    pos_q: np.ndarray
    uv_q: np.ndarray
    tris: np.ndarray
    pos_decimals: int
    uv_decimals: int

    @property
    def vertex_count(self) -> int:
        return int(self.pos_q.shape[0])

    def positions(self) -> np.ndarray:
        return self.pos_q.astype(np.float64) * 10.0**-self.pos_decimals

    def uv(self) -> np.ndarray:
        return self.uv_q.astype(np.float64) * 10.0**-self.uv_decimals


def packed_keys(rows: np.ndarray) -> list[np.ndarray]:
    """(N, k) int64 rows as a few int64 keys, in order (equal rows <-> equal keys, and
    the keys' lexicographic order is the rows'): each column minus its minimum, columns
    packed side by side into keys of at most 62 bits. A row of the export's welding (3
    quantised coordinates, 2 texture coordinates) packs into 2 keys: a lexsort of 2 keys
    instead of 5, and 2 compares per row."""
    rows = np.asarray(rows, np.int64)
    if rows.shape[0] == 0:
        return [rows[:, j] for j in range(rows.shape[1])]
    lo = rows.min(axis=0)
    span = rows.max(axis=0) - lo
    bits = [int(v).bit_length() for v in span]
    if (span < 0).any() or max(bits) > 62:  # a difference that overflows: the columns
        return [rows[:, j] for j in range(rows.shape[1])]
    keys: list[np.ndarray] = []
    cur, used = None, 0
    for j, b in enumerate(bits):
        col = rows[:, j] - lo[j]
        if cur is None or used + b > 62:
            if cur is not None:
                keys.append(cur)
            cur, used = col, b
        else:
            cur = (cur << b) | col
            used += b
    keys.append(cur)
    return keys


def weld(
    positions: np.ndarray, uv: np.ndarray, pos_decimals: int, uv_decimals: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Share corners whose rounded position *and* rounded uv are equal.

    positions (F, 3, 3), uv (F, 3, 2) -> (pos_q (V, 3), uv_q (V, 2), tris (F, 3)),
    vertices in first-use order (keeps index locality for the viewer's caches).
    """
    f = positions.shape[0]
    pq = quantize(positions.reshape(-1, 3), pos_decimals)
    tq = quantize(uv.reshape(-1, 2), uv_decimals)
    if f == 0:
        return pq, tq, np.zeros((0, 3), np.int64)
    keys = packed_keys(np.concatenate([pq, tq], axis=1))
    # stable: equal rows keep their input order
    order = np.argsort(keys[0], kind="stable") if len(keys) == 1 else np.lexsort(keys[::-1])
    new = np.zeros(order.size, bool)
    for k in keys:
        ks = k[order]
        new[1:] |= ks[1:] != ks[:-1]
    new[0] = True
    group = np.cumsum(new) - 1  # sorted rank of each corner's row
    first = order[new]  # first corner of each distinct row
    # number the distinct rows by first use (keeps index locality for viewers)
    rank = np.empty(first.size, np.int64)
    by_use = np.argsort(first, kind="stable")
    rank[by_use] = np.arange(first.size)
    idx = np.empty(order.size, np.int64)
    idx[order] = rank[group]
    keep = first[by_use]
    return pq[keep], tq[keep], idx.reshape(f, 3).astype(np.int64)


def defines_appearance(shapes: list[WeldedShape]) -> list[bool]:
    """Per shape: whether it DEFines its page's appearance (the page's first shape), or
    USEs the one defined before it (the VRML and X3D writers)."""
    seen: set[int] = set()
    out = []
    for s in shapes:
        out.append(s.page not in seen)
        seen.add(s.page)
    return out


def shape_chunks(mesh: ExportMesh, chunk_faces: int = 20000) -> list[tuple[int, np.ndarray]]:
    """[(page, face indices)]: faces grouped per page (objects kept together,
    input order within an object), split into chunks of <= ``chunk_faces``."""
    if chunk_faces < 1:
        raise ValueError(f"chunk_faces must be >= 1, got {chunk_faces}")
    page = np.asarray(mesh.page, dtype=np.int64)
    if page.size == 0:
        return []
    obj = np.asarray(mesh.object_id, dtype=np.int64)
    order = np.lexsort((np.arange(page.size), obj, page))
    out = []
    sp = page[order]
    cuts = np.flatnonzero(np.concatenate([[True], sp[1:] != sp[:-1], [True]]))
    for a, b in zip(cuts[:-1], cuts[1:]):
        p, faces = sp[a], order[a:b]
        for s in range(0, faces.size, chunk_faces):
            out.append((int(p), faces[s : s + chunk_faces]))
    return out


def welded_shapes(
    mesh: ExportMesh,
    chunk_faces: int = 20000,
    rel_precision: float = POSITION_REL_PRECISION,
) -> list[WeldedShape]:
    """Every shape of the scene, welded, with the scene's number precisions."""
    pos = np.asarray(mesh.positions, dtype=np.float64)
    uv = np.asarray(mesh.page_uv, dtype=np.float64)
    pd = position_decimals(scene_extent(pos), rel_precision)

    def one(chunk: tuple[int, np.ndarray]) -> WeldedShape:
        p, faces = chunk
        w, h = (int(x) for x in mesh.page_sizes[p])
        ud = texcoord_decimals(max(w, h))
        pq, tq, tris = weld(pos[faces], uv[faces], pd, ud)
        return WeldedShape(p, faces, pq, tq, tris, pd, ud)

    return list(ordered_map(one, shape_chunks(mesh, chunk_faces)))


def xml_safe(text: str) -> str:
    """``text`` as XML 1.0 can hold it: lone surrogates shown as U+FFFD
    (:func:`display_name`), C0 controls but tab, LF and CR, and U+FFFE, U+FFFF each a
    space (an .x3d with one is not well-formed: X3D browsers refuse the whole file)."""
    return "".join(" " if (ord(ch) < 0x20 and ch not in "\t\n\r") or ch in "\ufffe\uffff"
                   else ch for ch in display_name(text))


def float32_origin(positions: np.ndarray) -> np.ndarray:
    """(3,) float64, whole metres: where the outputs' vertices are measured from (a
    .glb's nodes' translation, a VRML/X3D Transform's), as viewers hold them in float32.
    Zero near the origin (the vertices as they are); for a scene far from it
    (georeferenced, 10^6 m away, where float32 steps are 6 cm) the centre of its bounds,
    so its vertices keep float32's precision of the scene's own size."""
    if positions.size == 0:
        return np.zeros(3)
    lo = positions.reshape(-1, 3).min(axis=0)
    hi = positions.reshape(-1, 3).max(axis=0)
    centre = (lo + hi) / 2
    if np.abs(centre).max() < 1024.0:
        return np.zeros(3)
    return np.round(centre)


def origin_text(origin: np.ndarray) -> str:
    """A whole-metre origin as VRML/X3D text (exact integers)."""
    return " ".join(str(int(v)) for v in origin)


def shape_points(s: WeldedShape, origin: np.ndarray) -> str:
    """A shape's points as VRML/X3D text, measured from ``origin`` (whole metres, from
    :func:`float32_origin`): the fixed-point positions less the origin in the same
    units, so that they and the origin add up to the same decimals exactly."""
    shift = np.asarray(origin).astype(np.int64) * 10**s.pos_decimals
    return encode_rows(s.pos_q - shift if shift.any() else s.pos_q, s.pos_decimals)


# ---------------------------------------------------------------- cameras


def camera_frame(cam: Camera) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(right, up, forward) unit vectors of a camera; ``up`` is made orthogonal.

    Raises ValueError when target == position or up is parallel to the view.
    """
    pos = np.asarray(cam.position, dtype=np.float64)
    fwd = np.asarray(cam.target, dtype=np.float64) - pos
    n = np.linalg.norm(fwd)
    if not n > 0:
        raise ValueError(f"camera {cam.name!r}: target equals position")
    fwd /= n
    up = np.asarray(cam.up, dtype=np.float64)
    right = np.cross(fwd, up)
    rn = np.linalg.norm(right)
    if not rn > 1e-9 * max(np.linalg.norm(up), 1e-300) and cam.up_default:
        # no up given and the view along the up axis (a plan view): the image's top is
        # -Z (glTF's forward), or +X when the view runs along Z
        up = np.array([0.0, 0.0, -1.0]) if abs(fwd[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        right = np.cross(fwd, up)
        rn = np.linalg.norm(right)
    if not rn > 1e-9 * max(np.linalg.norm(up), 1e-300):
        raise ValueError(f"camera {cam.name!r}: up is parallel to the view direction")
    right /= rn
    up = np.cross(right, fwd)
    return right, up, fwd


def camera_rotation(cam: Camera) -> np.ndarray:
    """3x3 rotation taking the VRML/X3D/glTF default camera (looks down -Z, +Y up,
    +X right) to ``cam``: columns are right, up, -forward."""
    right, up, fwd = camera_frame(cam)
    return np.stack([right, up, -fwd], axis=1)


def rotation_to_quaternion(r: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w), w >= 0, of a 3x3 rotation matrix (Shepperd)."""
    m = np.asarray(r, dtype=np.float64)
    t = np.trace(m)
    if t > 0:
        s = 2.0 * math.sqrt(1.0 + t)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, s / 4]
    elif m[0, 0] >= m[1, 1] and m[0, 0] >= m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [s / 4, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] >= m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 1] + m[1, 0]) / s, s / 4, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, s / 4, (m[1, 0] - m[0, 1]) / s]
    q = np.asarray(q)
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def rotation_to_axis_angle(r: np.ndarray) -> tuple[np.ndarray, float]:
    """(unit axis, angle in [0, pi]) of a rotation matrix; axis (0, 0, 1) for identity."""
    q = rotation_to_quaternion(r)
    s = float(np.linalg.norm(q[:3]))
    if s < 1e-12:
        return np.array([0.0, 0.0, 1.0]), 0.0
    return q[:3] / s, 2.0 * math.atan2(s, float(q[3]))


def min_fov(cam: Camera) -> float:
    """The smaller of the vertical and horizontal field of view of ``cam`` (radians).

    VRML97/X3D ``fieldOfView`` is the *minimum* viewing angle: a browser applies
    it to the smaller of the window's width and height.
    """
    xfov = 2.0 * math.atan(math.tan(cam.yfov_rad / 2.0) * cam.aspect)
    return min(float(cam.yfov_rad), xfov)


def fovs_for_window(fov_min: float, width: int, height: int) -> tuple[float, float]:
    """(horizontal, vertical) fov of a window when ``fov_min`` applies to its
    smaller side (VRML/X3D rule)."""
    t = math.tan(fov_min / 2.0)
    if width >= height:
        ty, tx = t, t * width / height
    else:
        tx, ty = t, t * height / width
    return 2.0 * math.atan(tx), 2.0 * math.atan(ty)


# ---------------------------------------------------------------- files


def atomic_output(path: str, *, gzip: bool = False):
    """Binary file object writing to a temporary name beside ``path``, renamed when the
    block succeeds: :func:`gpubake.outdir.atomic_file` (the one atomic writer)."""
    from ..outdir import atomic_file

    return atomic_file(path, gzip=gzip)


def vrml_string(s: str) -> str:
    """A VRML/X3D classic SFString literal (quotes and backslashes escaped; text UTF-8
    cannot hold shown as U+FFFD, :func:`display_name`)."""
    s = display_name(s)
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def url_of(file_name: str) -> str:
    """Relative URL of a page file (path separators to '/', unsafe characters %-escaped)."""
    from urllib.parse import quote

    # the name's bytes as the file system holds them (a name that is not UTF-8 too)
    return quote(os.fsencode(file_name.replace(os.sep, "/")), safe="/._-~")


def display_name(name: str) -> str:
    """Text that UTF-8 can hold: a file name's bytes that are not UTF-8 (which Python
    keeps as lone surrogates) and lone surrogates from JSON escapes ("\\ud800") shown
    as U+FFFD; for names and titles inside files."""
    return "".join("\ufffd" if 0xD800 <= ord(ch) <= 0xDFFF else ch for ch in name)


# ---------------------------------------------------------------- scene-level values


@dataclass(frozen=True)
class ViewParams:
    """A camera in VRML/X3D terms: position, orientation (axis, angle), fieldOfView."""

    position: tuple[float, float, float]
    axis: tuple[float, float, float]
    angle: float
    field_of_view: float
    description: str


def view_params(cam: Camera) -> ViewParams:
    axis, angle = rotation_to_axis_angle(camera_rotation(cam))
    return ViewParams(
        tuple(float(x) for x in cam.position),
        tuple(float(x) for x in axis),
        float(angle),
        min_fov(cam),
        cam.name,
    )


@dataclass(frozen=True)
class NavParams:
    """NavigationInfo values for walking through a room-sized, metre-unit scene."""

    speed: float
    avatar_size: tuple[float, float, float]


def nav_params(extent: float) -> NavParams:
    """Walking speed 1.4 m/s (slower in scenes under 7 m), the VRML default avatar
    (collision radius 0.25 m, eye height 1.6 m, step 0.75 m) scaled down for
    scenes smaller than 4 m."""
    speed = min(1.4, max(extent / 5.0, 1e-3))
    s = min(1.0, max(extent / 4.0, 1e-3))
    return NavParams(speed, (0.25 * s, 1.6 * s, 0.75 * s))


def fmt_float(x: float, sig: int = 7) -> str:
    """Short decimal of a scalar: ``sig`` significant digits, trailing zeros
    stripped, no ``-0`` (exponent form for tiny/huge values, valid in VRML/X3D)."""
    x = float(x)
    if x == 0.0:
        return "0"
    s = f"{x:.{sig}g}"
    if "e" not in s and "." in s:
        s = s.rstrip("0").rstrip(".")
    return "0" if s in ("-0", "0") else s


def fmt_vec(v, sig: int = 7) -> str:
    return " ".join(fmt_float(x, sig) for x in v)
