"""Large generated scenes for benchmarks and stress tests.

A generated scene is a grid of copies ("rooms") of a source glTF scene (by
default the built-in furnished room, ``gpubake/data/room.glb``), each of its
triangles subdivided into ``subdiv**2`` smaller ones with every per-vertex
attribute (position, normal, TEXCOORD_0, TEXCOORD_1, E+, E-) interpolated
linearly, so the illuminance field and the textures of a room are exactly
those of the source. Every room gets its own lighting scale (so no two rooms
have identical content) and its own meshes.

Triangle count = rooms x subdiv^2 x (source triangles with non-zero area).
Lightmap texel count grows with ``rooms`` only (the surfaces are the same),
so the two knobs separate cost per triangle from cost per texel.

With ``uv1=True`` every source mesh first gets a lightmap layout from xatlas
(vertices split at chart seams; computed once, on the unsubdivided source),
which is then interpolated like every other attribute and written as
``TEXCOORD_1``: gpubake then skips its own unwrap.

    from gpubake.scenegen import generate, PRESETS
    info = generate("big.glb", **PRESETS["1M"], uv1=True)

or ``python -m gpubake.scenegen OUT.glb --preset 1M [--no-uv1]``.

:func:`generate_halls` writes the other kind of large scene (issue 16's "hall
building"): ``halls`` copies of a 10 x 7 x 4 m hall (+Y up, floor at y = 0) with a
tiled floor texture (``tile_px`` square, 2 x 2 tiles with grout lines, repeating every
``tile_m`` metres through TEXCOORD_0 > 1 and REPEAT: texels per metre = tile_px /
tile_m), a textured
table, a painting, two translucent double-sided lamp shades and a self-luminous
ceiling panel; analytic illuminance (point lights' cosine / r^2 + ambient), every
triangle subdivided into ``subdiv**2``. Here tiled textures drive the page count:
``HALL_PRESETS["1M"]`` (defaults: 280 px per 0.5 m, 560 texels/m, 0.5 m floor panels)
needs 160 pages of 2048^2 (layout alone).
``python -m gpubake.scenegen OUT.glb --halls 27 --subdiv 2``.
"""

from __future__ import annotations

import argparse
import json
import struct
from dataclasses import asdict, dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

ROOM = Path(__file__).resolve().parent / "data" / "room.glb"

#: name -> (rooms, subdiv); triangle counts for the built-in room are in the docstring
#: of :func:`generate` (9,196 non-degenerate triangles per unsubdivided room).
PRESETS: dict[str, dict[str, int]] = {
    "10k": {"rooms": 1, "subdiv": 1},     # 9,196 triangles
    "100k": {"rooms": 3, "subdiv": 2},    # 110,352
    "1M": {"rooms": 12, "subdiv": 3},     # 993,168
    "4M": {"rooms": 12, "subdiv": 6},     # 3,972,672
}

_CTYPE = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32,
          5126: np.float32}
_NCOMP = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}
_ATTRS = ("POSITION", "NORMAL", "TEXCOORD_0", "TEXCOORD_1", "_ILLUMINANCE_POS",
          "_ILLUMINANCE_NEG")


@dataclass
class SourceMesh:
    """One drawn primitive of the source, in world space, indexed."""

    name: str
    material: int | None
    attrs: dict[str, np.ndarray]  # name -> (V, k) float64
    indices: np.ndarray  # (T, 3) int64


@dataclass(frozen=True)
class GenInfo:
    path: str
    rooms: int
    subdiv: int
    uv1: bool
    triangles: int
    vertices: int
    meshes: int
    bytes: int


# ---------------------------------------------------------------- reading the source
def _read_glb(path: Path) -> tuple[dict, bytes]:
    data = path.read_bytes()
    magic, version, _total = struct.unpack_from("<4sII", data, 0)
    if magic != b"glTF" or version != 2:
        raise ValueError(f"{path}: not a glTF 2.0 binary")
    off = 12
    doc, blob = None, b""
    while off + 8 <= len(data):
        n, kind = struct.unpack_from("<II", data, off)
        chunk = data[off + 8: off + 8 + n]
        if kind == 0x4E4F534A:
            doc = json.loads(chunk)
        elif kind == 0x004E4942:
            blob = chunk
        off += 8 + n
    if doc is None:
        raise ValueError(f"{path}: no JSON chunk")
    return doc, blob


def _accessor(doc: dict, blob: bytes, i: int) -> np.ndarray:
    acc = doc["accessors"][i]
    view = doc["bufferViews"][acc["bufferView"]]
    dt = np.dtype(_CTYPE[acc["componentType"]])
    k = _NCOMP[acc["type"]]
    start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    stride = view.get("byteStride") or dt.itemsize * k
    n = acc["count"]
    raw = np.frombuffer(blob, np.uint8, count=stride * (n - 1) + dt.itemsize * k, offset=start)
    out = np.lib.stride_tricks.as_strided(raw, (n, k * dt.itemsize), (stride, 1))
    return np.ascontiguousarray(out).view(dt).reshape(n, k)


def _node_matrix(node: dict) -> np.ndarray:
    if "matrix" in node:
        return np.asarray(node["matrix"], float).reshape(4, 4).T
    m = np.eye(4)
    x, y, z, w = node.get("rotation", [0, 0, 0, 1])
    r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    m[:3, :3] = r * np.asarray(node.get("scale", [1, 1, 1]), float)[None, :]
    m[:3, 3] = node.get("translation", [0, 0, 0])
    return m


def read_source(path: str | Path = ROOM) -> tuple[dict, bytes, list[SourceMesh]]:
    """The source document, its binary chunk and its meshes in world space.

    Triangles with zero 3-D area are dropped (gpubake drops them too, and xatlas
    would give them no chart)."""
    doc, blob = _read_glb(Path(path))
    out: list[SourceMesh] = []

    def walk(ni: int, parent: np.ndarray) -> None:
        node = doc["nodes"][ni]
        m = parent @ _node_matrix(node)
        if "mesh" in node:
            mesh = doc["meshes"][node["mesh"]]
            for pi, prim in enumerate(mesh["primitives"]):
                if prim.get("mode", 4) != 4:
                    continue
                attrs = {a: _accessor(doc, blob, prim["attributes"][a]).astype(np.float64)
                         for a in _ATTRS if a in prim["attributes"]}
                nv = attrs["POSITION"].shape[0]
                idx = (_accessor(doc, blob, prim["indices"])[:, 0].astype(np.int64)
                       if "indices" in prim else np.arange(nv))
                tri = idx.reshape(-1, 3)
                attrs["POSITION"] = attrs["POSITION"] @ m[:3, :3].T + m[:3, 3]
                if "NORMAL" in attrs:
                    nrm = attrs["NORMAL"] @ np.linalg.inv(m[:3, :3])
                    attrs["NORMAL"] = nrm / np.maximum(
                        np.linalg.norm(nrm, axis=1, keepdims=True), 1e-30)
                p = attrs["POSITION"][tri]
                a3 = np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
                tri = tri[a3 > 0]
                name = node.get("name") or mesh.get("name") or f"mesh{node['mesh']}"
                if len(mesh["primitives"]) > 1:
                    name = f"{name}.{pi}"
                if tri.size:
                    out.append(SourceMesh(name, prim.get("material"), attrs, tri))
        for c in node.get("children", []):
            walk(c, m)

    for ni in doc["scenes"][doc.get("scene", 0)]["nodes"]:
        walk(ni, np.eye(4))
    return doc, blob, out


# ---------------------------------------------------------------- lightmap UVs
def with_xatlas_uv1(mesh: SourceMesh) -> SourceMesh:
    """The mesh split at xatlas chart seams, with the xatlas layout as TEXCOORD_1
    (normalised to [0, 1] over the object's own xatlas atlas: charts never overlap)."""
    import xatlas

    pos = mesh.attrs["POSITION"]
    centre = pos.mean(axis=0)
    atlas = xatlas.Atlas()
    atlas.add_mesh((pos - centre).astype(np.float32), mesh.indices.astype(np.uint32))
    po = xatlas.PackOptions()  # as gpubake.layout's own unwrap: axis-aligned charts
    po.texels_per_unit = 100.0
    po.padding = 1
    po.bilinear = False
    po.blockAlign = False
    po.rotate_charts = False
    atlas.generate(xatlas.ChartOptions(), po)
    vmap, idx, uv = atlas[0]
    attrs = {k: v[vmap] for k, v in mesh.attrs.items()}
    attrs["TEXCOORD_1"] = uv.astype(np.float64)
    return SourceMesh(mesh.name, mesh.material, attrs, idx.astype(np.int64))


# ---------------------------------------------------------------- subdivision
def subdivide(mesh: SourceMesh, n: int) -> SourceMesh:
    """Every triangle into n^2, attributes interpolated linearly; points on shared
    edges are shared (computed from the edge's lower vertex id, so bit-identical)."""
    if n <= 1:
        return mesh
    tri = mesh.indices
    nv = next(iter(mesh.attrs.values())).shape[0]
    t = tri.shape[0]
    # unique edges
    e_all = np.stack([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]], axis=1)  # (t,3,2)
    e_lo = e_all.min(axis=2)
    e_hi = e_all.max(axis=2)
    key = e_lo * nv + e_hi
    ukey, einv = np.unique(key.reshape(-1), return_inverse=True)
    einv = einv.reshape(t, 3)
    ne = ukey.size
    ua, ub = ukey // nv, ukey % nv
    k_e = np.arange(1, n) / n  # (n-1,) positions along the edge from its lower vertex
    # interior grid points (i, j) with i, j >= 1, i + j <= n - 1
    ii, jj = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    ii, jj = ii.ravel(), jj.ravel()
    valid = ii + jj <= n
    ii, jj = ii[valid], jj[valid]
    kk = n - ii - jj  # weight of corner 0
    interior = (ii > 0) & (jj > 0) & (kk > 0)
    ni_ = int(interior.sum())
    new_attrs = {}
    for name, a in mesh.attrs.items():
        ea = (a[ua][:, None, :] * (1 - k_e)[None, :, None]
              + a[ub][:, None, :] * k_e[None, :, None]).reshape(-1, a.shape[1])
        wi = np.stack([kk[interior], ii[interior], jj[interior]], axis=1) / n  # (ni,3)
        ia = np.einsum("pc,tck->tpk", wi, a[tri]).reshape(-1, a.shape[1])
        out = np.concatenate([a, ea, ia])
        if name == "NORMAL":
            out /= np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-30)
        new_attrs[name] = out
    base_e = nv
    base_i = nv + ne * (n - 1)
    # global index of each grid point of each triangle: (t, G)
    g = ii.size
    gid = np.zeros((t, g), np.int64)
    corner = np.stack([kk == n, ii == n, jj == n], axis=1)  # corners 0, 1, 2
    for c in range(3):
        sel = corner[:, c]
        gid[:, sel] = tri[:, c][:, None]
    # edges: e0 = (v0, v1): jj == 0, position ii from v0; e1 = (v1, v2): kk == 0, jj from v1;
    # e2 = (v2, v0): ii == 0, kk from v2
    edge_defs = [((jj == 0) & (ii > 0) & (kk > 0), 0, 0, ii),
                 ((kk == 0) & (ii > 0) & (jj > 0), 1, 1, jj),
                 ((ii == 0) & (jj > 0) & (kk > 0), 2, 2, kk)]
    for sel, e, start_corner, steps in edge_defs:
        s = steps[sel]  # steps from the edge's first corner (start_corner)
        first = tri[:, start_corner]
        forward = first == e_lo[:, e]  # the edge runs from its lower id
        pos = np.where(forward[:, None], s[None, :], n - s[None, :])  # steps from lower id
        gid[:, sel] = base_e + einv[:, e][:, None] * (n - 1) + (pos - 1)
    gid[:, interior] = base_i + np.arange(t)[:, None] * ni_ + np.arange(ni_)[None, :]
    # sub-triangles on the (i, j) grid
    lut = -np.ones((n + 1, n + 1), np.int64)
    lut[ii, jj] = np.arange(g)
    up = [(i, j) for i in range(n) for j in range(n - i)]
    down = [(i, j) for i in range(n - 1) for j in range(n - 1 - i)]
    local = np.array([[lut[i, j], lut[i + 1, j], lut[i, j + 1]] for i, j in up]
                     + [[lut[i + 1, j], lut[i + 1, j + 1], lut[i, j + 1]] for i, j in down])
    sub = gid[:, local].reshape(-1, 3)
    return SourceMesh(mesh.name, mesh.material, new_attrs, sub)


# ---------------------------------------------------------------- writing
@lru_cache(maxsize=4)
def _base_meshes(source: str, subdiv: int, uv1: bool) -> tuple:
    doc, blob, meshes = read_source(source)
    if uv1:
        meshes = [with_xatlas_uv1(m) for m in meshes]
    else:
        for m in meshes:
            m.attrs.pop("TEXCOORD_1", None)
    return doc, blob, tuple(subdivide(m, subdiv) for m in meshes)


def room_scale(room: int, seed: int) -> float:
    """The lighting scale of room ``room``: 0.5 .. 2, deterministic."""
    if room == 0:
        return 1.0
    return float(2.0 ** np.random.default_rng([seed, room]).uniform(-1, 1))


def generate(path: str | Path, rooms: int = 12, subdiv: int = 3, uv1: bool = True,
             source: str | Path = ROOM, seed: int = 0, spacing: float = 1.0) -> GenInfo:
    """Write a generated scene to ``path`` (.glb) and describe it.

    rooms: copies of the source laid out on a square grid in the floor plane (x, z: the
    source is +Y up) with ``spacing`` m between bounding boxes; subdiv: each triangle
    becomes subdiv^2 triangles.
    uv1: give TEXCOORD_1 (xatlas layout of each source mesh, interpolated).
    Indices are always 32-bit. Room ``r`` has illuminance scaled by
    :func:`room_scale` (room 0 keeps the source's values).
    """
    if rooms < 1 or subdiv < 1:
        raise ValueError("rooms and subdiv must be >= 1")
    doc, blob, meshes = _base_meshes(str(source), int(subdiv), bool(uv1))
    lo = np.min([m.attrs["POSITION"].min(axis=0) for m in meshes], axis=0)
    hi = np.max([m.attrs["POSITION"].max(axis=0) for m in meshes], axis=0)
    step = (hi - lo) + spacing
    cols = int(np.ceil(np.sqrt(rooms)))

    out = bytearray()
    views: list[dict] = []
    accessors: list[dict] = []

    def add_view(data: bytes, target: int | None = None) -> int:
        while len(out) % 4:
            out.append(0)
        v = {"buffer": 0, "byteOffset": len(out), "byteLength": len(data)}
        if target:
            v["target"] = target
        out.extend(data)
        views.append(v)
        return len(views) - 1

    def add(arr: np.ndarray, kind: str, target: int, minmax: bool = False) -> int:
        arr = np.ascontiguousarray(arr)
        acc = {"bufferView": add_view(arr.tobytes(), target),
               "componentType": 5125 if arr.dtype == np.uint32 else 5126,
               "count": int(arr.shape[0]), "type": kind}
        if minmax:
            acc["min"] = arr.min(axis=0).astype(float).tolist()
            acc["max"] = arr.max(axis=0).astype(float).tolist()
        accessors.append(acc)
        return len(accessors) - 1

    kinds = {"POSITION": "VEC3", "NORMAL": "VEC3", "TEXCOORD_0": "VEC2", "TEXCOORD_1": "VEC2",
             "_ILLUMINANCE_POS": "VEC3", "_ILLUMINANCE_NEG": "VEC3"}
    # shared per-mesh accessors (indices, normals, uvs are the same in every room)
    shared = []
    for m in meshes:
        s = {"indices": add(m.indices.astype(np.uint32).reshape(-1), "SCALAR", 34963)}
        for a in ("NORMAL", "TEXCOORD_0", "TEXCOORD_1"):
            if a in m.attrs:
                s[a] = add(m.attrs[a].astype(np.float32), kinds[a], 34962)
        shared.append(s)
    gl_meshes, nodes = [], []
    ntri = nvert = 0
    for r in range(rooms):
        off = np.array([(r % cols) * step[0], 0.0, (r // cols) * step[2]])  # +Y up
        k = room_scale(r, seed)
        for m, s in zip(meshes, shared):
            attrs = {"POSITION": add((m.attrs["POSITION"] + off).astype(np.float32), "VEC3",
                                     34962, minmax=True)}
            for a in ("_ILLUMINANCE_POS", "_ILLUMINANCE_NEG"):
                if a in m.attrs:
                    attrs[a] = add((m.attrs[a] * k).astype(np.float32), "VEC3", 34962)
            attrs.update({a: s[a] for a in ("NORMAL", "TEXCOORD_0", "TEXCOORD_1") if a in s})
            prim = {"attributes": attrs, "indices": s["indices"], "mode": 4}
            if m.material is not None:
                prim["material"] = m.material
            name = m.name if rooms == 1 else f"r{r}_{m.name}"
            gl_meshes.append({"name": name, "primitives": [prim]})
            nodes.append({"name": name, "mesh": len(gl_meshes) - 1})
            ntri += m.indices.shape[0]
            nvert += m.attrs["POSITION"].shape[0]
    # materials, textures, samplers and images copied from the source
    new: dict = {"asset": {"version": "2.0", "generator": "gpubake.scenegen"},
                 "scene": 0, "scenes": [{"nodes": list(range(len(nodes)))}],
                 "nodes": nodes, "meshes": gl_meshes}
    for key in ("materials", "textures", "samplers"):
        if key in doc:
            new[key] = doc[key]
    if "images" in doc:
        images = []
        for im in doc["images"]:
            im = dict(im)
            if "bufferView" in im:
                v = doc["bufferViews"][im["bufferView"]]
                o = v.get("byteOffset", 0)
                im["bufferView"] = add_view(blob[o:o + v["byteLength"]])
            images.append(im)
        new["images"] = images
    scene_extras = doc["scenes"][doc.get("scene", 0)].get("extras")
    if scene_extras:
        new["scenes"][0]["extras"] = scene_extras
    while len(out) % 4:
        out.append(0)
    new["bufferViews"] = views
    new["accessors"] = accessors
    new["buffers"] = [{"byteLength": len(out)}]
    j = json.dumps(new, separators=(",", ":")).encode()
    j += b" " * ((4 - len(j) % 4) % 4)
    total = 12 + 8 + len(j) + 8 + len(out)
    path = Path(path)
    with open(path, "wb") as f:
        f.write(struct.pack("<4sII", b"glTF", 2, total))
        f.write(struct.pack("<II", len(j), 0x4E4F534A))
        f.write(j)
        f.write(struct.pack("<II", len(out), 0x004E4942))
        f.write(out)
    return GenInfo(str(path), rooms, int(subdiv), bool(uv1), ntri, nvert, len(gl_meshes), total)


# ---------------------------------------------------------------- the hall building
HALL_SIZE = (10.0, 4.0, 7.0)  # x, y (up), z in metres

#: name -> (halls, subdiv); 9,696 triangles per unsubdivided hall
HALL_PRESETS: dict[str, dict[str, int]] = {
    "tiny": {"halls": 1, "subdiv": 1},     # 9,696 triangles
    "1M": {"halls": 27, "subdiv": 2},      # 1,047,168
    "4M": {"halls": 27, "subdiv": 4},      # 4,188,672
}


@dataclass(frozen=True)
class HallInfo:
    path: str
    halls: int
    subdiv: int
    uv1: bool
    tile_px: int
    tile_m: float
    floor_texels_per_m: float
    triangles: int
    vertices: int
    meshes: int
    bytes: int


class _Patches:
    """Planar grid patches merged into one mesh; every patch its own TEXCOORD_1 island."""

    def __init__(self) -> None:
        self.pos: list[np.ndarray] = []
        self.nrm: list[np.ndarray] = []
        self.uv0: list[np.ndarray] = []
        self.uv1: list[np.ndarray] = []
        self.tri: list[np.ndarray] = []
        self.nv = 0
        self.u_off = 0.0

    def quad(self, origin, eu, ev, nu: int, nv: int, uv0_scale=None) -> None:
        """origin + s eu + t ev, s, t in [0, 1] on an nu x nv grid; normal eu x ev.
        uv0_scale: TEXCOORD_0 = (s |eu|, t |ev|) / uv0_scale (metres per repeat), or
        (s, t) when None."""
        o, eu, ev = (np.asarray(v, float) for v in (origin, eu, ev))
        s, t = np.meshgrid(np.linspace(0, 1, nu + 1), np.linspace(0, 1, nv + 1))
        s, t = s.ravel(), t.ravel()
        self._add(o + s[:, None] * eu + t[:, None] * ev,
                  np.repeat(_unit(np.cross(eu, ev))[None], s.size, 0),
                  s, t, np.linalg.norm(eu), np.linalg.norm(ev), nu, nv, uv0_scale)

    def frustum(self, centre, r0: float, r1: float, h: float, nseg: int, nring: int) -> None:
        """An open truncated cone around +Y: radius r0 at centre.y, r1 at centre.y + h;
        normals outward; TEXCOORD_1 unrolled (cylindrical)."""
        c = np.asarray(centre, float)
        s, t = np.meshgrid(np.linspace(0, 1, nseg + 1), np.linspace(0, 1, nring + 1))
        s, t = s.ravel(), t.ravel()
        a = -2 * np.pi * s  # clockwise seen from above: (d/ds) x (d/dt) points outward
        r = r0 + (r1 - r0) * t
        pos = c + np.stack([r * np.cos(a), h * t, r * np.sin(a)], 1)
        nrm = _unit(np.stack([np.cos(a) * h, np.full_like(a, r0 - r1), np.sin(a) * h], 1))
        self._add(pos, nrm, s, t, np.pi * (r0 + r1), float(np.hypot(h, r1 - r0)),
                  nseg, nring, None)

    def box(self, lo, hi, n: int = 1, uv0_scale=None) -> None:
        """The six faces of an axis-aligned box, outward."""
        (x0, y0, z0), (x1, y1, z1) = lo, hi
        dx, dy, dz = x1 - x0, y1 - y0, z1 - z0
        q = self.quad
        q((x0, y1, z1), (dx, 0, 0), (0, 0, -dz), n, n, uv0_scale)  # top
        q((x0, y0, z0), (dx, 0, 0), (0, 0, dz), n, n, uv0_scale)  # bottom
        q((x0, y0, z1), (dx, 0, 0), (0, dy, 0), n, 1, uv0_scale)  # +z
        q((x1, y0, z0), (-dx, 0, 0), (0, dy, 0), n, 1, uv0_scale)  # -z
        q((x1, y0, z1), (0, 0, -dz), (0, dy, 0), n, 1, uv0_scale)  # +x
        q((x0, y0, z0), (0, 0, dz), (0, dy, 0), n, 1, uv0_scale)  # -x

    def _add(self, pos, nrm, s, t, lu, lv, nu, nv, uv0_scale) -> None:
        self.pos.append(pos)
        self.nrm.append(nrm)
        if uv0_scale is None:
            self.uv0.append(np.stack([s, 1 - t], 1))
        else:
            self.uv0.append(np.stack([s * lu, t * lv], 1) / uv0_scale)
        self.uv1.append(np.stack([self.u_off + s * lu, t * lv], 1))
        self.u_off += lu + 1.0  # islands apart: TEXCOORD_1 charts never weld
        i = np.arange((nu + 1) * (nv + 1)).reshape(nv + 1, nu + 1) + self.nv
        a, b, c, d = i[:-1, :-1].ravel(), i[:-1, 1:].ravel(), i[1:, 1:].ravel(), i[1:, :-1].ravel()
        self.tri.append(np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)]))
        self.nv += pos.shape[0]

    def mesh(self, name: str, material: int) -> SourceMesh:
        attrs = {"POSITION": np.concatenate(self.pos), "NORMAL": np.concatenate(self.nrm),
                 "TEXCOORD_0": np.concatenate(self.uv0), "TEXCOORD_1": np.concatenate(self.uv1)}
        return SourceMesh(name, material, attrs, np.concatenate(self.tri))


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-30)


# materials of the hall: (name, colour, kd, ktd, self-luminance, texture, double-sided)
_HALL_MATS = (
    ("floor_tiles", (1.0, 1.0, 1.0), 0.6, 0.0, None, 0, False),
    ("wall", (0.85, 0.82, 0.78), 0.7, 0.0, None, None, False),
    ("ceiling", (0.9, 0.9, 0.9), 0.8, 0.0, None, None, False),
    ("table_wood", (1.0, 1.0, 1.0), 0.5, 0.0, None, 1, False),
    ("painting", (1.0, 1.0, 1.0), 0.6, 0.0, None, 2, False),
    ("lamp_shade", (1.0, 0.92, 0.8), 0.45, 0.35, None, None, True),
    ("light_panel", (1.0, 0.97, 0.9), 0.0, 0.0, (800.0, 800.0, 800.0), None, False),
)
# point lights of a hall: (position, intensity cd (white), emitting downwards only)
_HALL_LIGHTS = (((3.0, 2.95, 3.5), 400.0, False), ((7.0, 2.95, 3.5), 400.0, False),
                ((5.0, 3.98, 3.5), 250.0, True))
_HALL_AMBIENT = 12.0  # lux, every surface, both sides
_LIGHT_RGB = np.array([1.0, 0.93, 0.82])


def hall_meshes(panel_m: float = 0.5) -> list[SourceMesh]:
    """One unsubdivided hall in local coordinates (x 0..10, y 0..4 up, z 0..7); the
    floor in ``panel_m`` square panels (10 and 7 multiples of it), one chart each."""
    X, Y, Z = HALL_SIZE
    q = 0.25  # grid step of the big surfaces, metres
    nx, ny, nz = int(X / q), int(Y / q), int(Z / q)
    out = []
    floor = _Patches()  # panels: charts of at most a page at the tile density
    npx, npz = round(X / panel_m), round(Z / panel_m)
    if not (np.isclose(npx * panel_m, X) and np.isclose(npz * panel_m, Z)):
        raise ValueError(f"panel_m {panel_m} does not divide the hall's {X} x {Z} m floor")
    nq = max(1, round(panel_m / q))
    for i in range(npx):
        for k in range(npz):
            floor.quad((i * panel_m, 0, (k + 1) * panel_m), (panel_m, 0, 0),
                       (0, 0, -panel_m), nq, nq, uv0_scale=1.0)
    out.append(("floor", 0, floor))
    walls = _Patches()
    walls.quad((0, 0, 0), (X, 0, 0), (0, Y, 0), nx, ny)  # z = 0, facing +z
    walls.quad((X, 0, Z), (-X, 0, 0), (0, Y, 0), nx, ny)  # z = Z, facing -z
    walls.quad((0, 0, Z), (0, 0, -Z), (0, Y, 0), nz, ny)  # x = 0, facing +x
    walls.quad((X, 0, 0), (0, 0, Z), (0, Y, 0), nz, ny)  # x = X, facing -x
    out.append(("walls", 1, walls))
    ceil = _Patches()
    ceil.quad((0, Y, 0), (X, 0, 0), (0, 0, Z), nx, nz)  # facing -y
    out.append(("ceiling", 2, ceil))
    table = _Patches()
    table.box((4.0, 0.72, 3.0), (6.0, 0.76, 4.0), 4, uv0_scale=1.0)  # wood: 1 m repeats
    for lx in (4.05, 5.9):
        for lz in (3.05, 3.9):
            table.box((lx, 0.0, lz), (lx + 0.05, 0.72, lz + 0.05), 1, uv0_scale=1.0)
    out.append(("table", 3, table))
    paint = _Patches()
    paint.quad((4.25, 1.5, 0.02), (1.5, 0, 0), (0, 1.0, 0), 12, 8)
    out.append(("painting", 4, paint))
    for li, (lp, _, _) in enumerate(_HALL_LIGHTS[:2]):
        shade = _Patches()
        shade.frustum((lp[0], lp[1] - 0.15, lp[2]), 0.25, 0.15, 0.3, 32, 4)
        out.append((f"shade{li}", 5, shade))
    panel = _Patches()
    panel.quad((4.4, Y - 0.01, 3.2), (1.2, 0, 0), (0, 0, 0.6), 4, 2)
    out.append(("panel", 6, panel))
    return [p.mesh(n, m) for n, m, p in out]


def hall_illuminance(pos: np.ndarray, nrm: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """(V, 3) analytic illuminance (lux) on the side ``nrm`` faces: the hall's point
    lights, I cos / r^2 (no occlusion), plus the ambient term."""
    e = np.full(pos.shape[0], _HALL_AMBIENT)
    for lp, inten, down in _HALL_LIGHTS:
        d = np.asarray(lp) - pos
        r2 = np.maximum((d * d).sum(axis=1), 0.01)
        cos = np.maximum((nrm * d).sum(axis=1), 0.0) / np.sqrt(r2)
        lobe = np.maximum(-d[:, 1], 0.0) / np.sqrt(r2) if down else 1.0
        e = e + inten * cos * lobe / r2
    return (scale * e)[:, None] * _LIGHT_RGB[None, :]


def _hall_textures(tile_px: int, seed: int) -> list:
    from .synth import TextureSpec

    rng = np.random.default_rng(seed)
    n = int(tile_px)
    # floor: four 0.5-repeat tiles per texture with dark grout lines, slight mottling
    y, x = np.mgrid[0:n, 0:n]
    grout = ((x % (n // 2)) < max(n // 64, 2)) | ((y % (n // 2)) < max(n // 64, 2))
    base = np.array([196.0, 184.0, 160.0]) * (1 + 0.06 * rng.standard_normal((n, n, 1)))
    quad_tint = np.where(((x // (n // 2) + y // (n // 2)) % 2 == 0)[..., None], 1.0, 0.93)
    floor = np.where(grout[..., None], np.array([60.0, 56.0, 52.0]), base * quad_tint)
    # wood: stripes along u
    w = 256
    v = np.mgrid[0:w, 0:w][0]
    wood = np.stack([150 + 30 * np.sin(v / 5.0 + 2 * np.sin(v / 37.0)),
                     95 + 20 * np.sin(v / 5.0 + 2 * np.sin(v / 37.0)),
                     60 + 10 * np.sin(v / 5.0)], -1)
    wood = np.broadcast_to(wood, (w, w, 3)) * (1 + 0.04 * rng.standard_normal((w, w, 1)))
    # painting: a landscape-ish gradient with a sun
    ph, pw = 256, 384
    yy, xx = np.mgrid[0:ph, 0:pw] / np.array([ph, pw])[:, None, None]
    sky = np.stack([90 + 120 * yy, 140 + 80 * yy, 220 - 40 * yy], -1)
    hill = yy > 0.6 + 0.1 * np.sin(xx * 9)
    paint = np.where(hill[..., None], np.array([70.0, 120.0, 50.0]), sky)
    sun = (xx - 0.75) ** 2 * 2.25 + (yy - 0.3) ** 2 < 0.01
    paint = np.where(sun[..., None], np.array([250.0, 230.0, 140.0]), paint)
    return [TextureSpec(np.clip(a, 0, 255).astype(np.uint8)) for a in (floor, wood, paint)]


def generate_halls(path: str | Path, halls: int = 27, subdiv: int = 2, uv1: bool = True,
                   tile_px: int = 280, tile_m: float = 0.5, seed: int = 0,
                   panel_m: float = 0.5) -> HallInfo:
    """Write the hall building to ``path`` (.glb, through gpubake.synth) and describe it.

    halls: copies on a 3-D grid, ``ceil(cbrt(halls))`` per row and column, storeys
    4.5 m apart (hall 0 at the origin: floor y = 0, ceiling y = 4); subdiv: each
    triangle into subdiv^2; uv1: give TEXCOORD_1 (one island per planar patch, every
    1 m floor panel its own); the floor texture is ``tile_px`` square and holds four
    tiles (2 x 2), repeating every ``tile_m`` metres: texels per metre = tile_px /
    tile_m (the density gpubake gives the floor's charts). Hall ``h``'s lights are scaled by
    :func:`room_scale`.
    """
    from .synth import MaterialSpec, MeshSpec, SceneSpec, build_gltf, glb_bytes

    if halls < 1 or subdiv < 1:
        raise ValueError("halls and subdiv must be >= 1")
    base = [subdivide(m, int(subdiv)) for m in hall_meshes(panel_m)]
    for m in base:  # floor TEXCOORD_0 = (x, z) / tile_m: one texture repeat per tile_m
        if m.material == 0:
            m.attrs["TEXCOORD_0"] = m.attrs["POSITION"][:, [0, 2]] / tile_m
    mats = [MaterialSpec(n, c, kd, ktd if ktd else None, sl, tex, ds)
            for n, c, kd, ktd, sl, tex, ds in _HALL_MATS]
    side = int(np.ceil(round(halls ** (1 / 3), 9)))
    step = np.array([HALL_SIZE[0] + 1.0, HALL_SIZE[1] + 0.5, HALL_SIZE[2] + 1.0])
    specs = []
    ntri = nvert = 0
    for h in range(halls):
        off = step * np.array([h % side, h // (side * side), (h // side) % side])
        k = room_scale(h, seed)
        for m in base:
            p, n = m.attrs["POSITION"], m.attrs["NORMAL"]
            two = _HALL_MATS[m.material][6]
            tex = _HALL_MATS[m.material][5] is not None
            specs.append(MeshSpec(
                positions=p + off, indices=m.indices,
                e_pos=hall_illuminance(p, n, k),
                e_neg=hall_illuminance(p, -n, k) if two else None,
                uv0=m.attrs["TEXCOORD_0"] if tex else None,
                uv1=m.attrs["TEXCOORD_1"] if uv1 else None, normals=n,
                material=m.material, name=m.name if halls == 1 else f"h{h}_{m.name}"))
            ntri += m.indices.shape[0]
            nvert += p.shape[0]
    spec = SceneSpec(specs, mats, _hall_textures(tile_px, seed), generator="gpubake.scenegen")
    data = glb_bytes(*build_gltf(spec))
    path = Path(path)
    path.write_bytes(data)
    return HallInfo(str(path), halls, int(subdiv), bool(uv1), int(tile_px), float(tile_m),
                    tile_px / tile_m, ntri, nvert, len(specs), len(data))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m gpubake.scenegen", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out")
    ap.add_argument("--preset", choices=sorted(PRESETS))
    ap.add_argument("--rooms", type=int)
    ap.add_argument("--subdiv", type=int)
    ap.add_argument("--no-uv1", action="store_true")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--halls", type=int, help="the hall building instead (generate_halls)")
    ap.add_argument("--tile-px", type=int, default=280)
    ap.add_argument("--tile-m", type=float, default=0.5)
    a = ap.parse_args(argv)
    if a.halls:
        info = generate_halls(a.out, a.halls, a.subdiv or 2, not a.no_uv1, a.tile_px,
                              a.tile_m, a.seed)
        print(json.dumps(asdict(info)))
        return 0
    kw = dict(PRESETS[a.preset]) if a.preset else {"rooms": 1, "subdiv": 1}
    if a.rooms:
        kw["rooms"] = a.rooms
    if a.subdiv:
        kw["subdiv"] = a.subdiv
    info = generate(a.out, uv1=not a.no_uv1, seed=a.seed, **kw)
    print(json.dumps(asdict(info)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
