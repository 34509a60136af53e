"""Reading a scene to light: the glTF document, its triangle primitives placed in the
world (one entry per node instance), the materials averaged for the simulation, and
its light sources.

The reading is the loader's (:mod:`gpubake.exchange.gltf`): the same container,
accessor decoding, node walk (world matrices) and material checks; only
``_ILLUMINANCE_*`` are not required (they are what this computes). Sides are the
loader's too (:func:`gpubake.exchange.gltf.place_primitive`): a face's positive side
is the one its ``NORMAL`` points to, else its counter-clockwise winding (reversed
under a mirroring node transform).
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import SceneDataError, SceneFileError
from ..exchange import gltf as G
from ..exchange.container import Container, read_container

#: glTF vertex attribute component sizes (bytes) by componentType
_CSIZE = {5120: 1, 5121: 1, 5122: 2, 5123: 2, 5125: 4, 5126: 4}


@dataclass
class Prim:
    """One TRIANGLES primitive of one node instance, in the world."""

    node: int
    mesh: int
    prim: int
    name: str
    material: int | None  # glTF material index (None: the default material)
    positions: np.ndarray  # (V, 3) float64, world space
    normals: np.ndarray | None  # (V, 3) float64, world space (unnormalised), or None
    tri: np.ndarray  # (T, 3) int64 vertex indices, in the file's order
    flip: np.ndarray  # (T,) bool: the positive side is the reverse of the file's winding
    indexed: bool


@dataclass
class SimMaterial:
    """A material as the simulation sees it (RGB; textures averaged)."""

    name: str
    reflect: tuple[float, float, float]  # colour x mean texture x kd
    transmit: tuple[float, float, float]  # colour x mean texture x ktd
    emit: tuple[float, float, float]  # colour x mean texture x self-luminance, cd/m^2
    double_sided: bool
    kd: float
    ktd: float
    texture_mean: tuple[float, float, float] | None = None

    @property
    def emissive(self) -> bool:
        return max(self.emit) > 0.0

    @property
    def two_sided(self) -> bool:
        """Whether the negative side's illuminance is wanted: two-sided or transmissive."""
        return self.double_sided or self.ktd > 0.0


@dataclass
class Light:
    """A KHR_lights_punctual light (or an IES luminaire) placed in the world."""

    index: int  # KHR light index (-1: IES only)
    node: int
    kind: str  # point, spot, directional, ies
    name: str
    position: np.ndarray  # (3,) world
    direction: np.ndarray  # (3,) world unit vector the light points to (node -Z)
    rotation: np.ndarray  # (3, 3) world rotation of the node (scale removed)
    color: tuple[float, float, float]
    intensity: float  # cd (point, spot), lux (directional)
    inner: float = 0.0  # spot cone angles, radians
    outer: float = math.pi / 4
    ies: Path | None = None  # IES file (extras.ies)
    ies_multiplier: float = 1.0
    notes: list[str] = field(default_factory=list)


@dataclass
class LightScene:
    path: Path
    doc: Container
    prims: list[Prim]
    materials: list[SimMaterial]  # by glTF index; the default material last
    default_material: int  # index in ``materials`` of the default material
    lights: list[Light]
    files: list[str]  # every file the scene reads (resolved)
    warnings: list[str]

    @property
    def emissive_materials(self) -> list[int]:
        return [i for i, m in enumerate(self.materials) if m.emissive]

    def material_of(self, p: Prim) -> SimMaterial:
        return self.materials[self.default_material if p.material is None else p.material]


def raw_rows(doc: Container, index: int, where: str) -> tuple[np.ndarray, dict]:
    """An accessor's elements as raw bytes, (count, element size) uint8, and its JSON:
    rows can be duplicated exactly, whatever their component type."""
    acc = doc.get("accessors", index, where)
    if "sparse" in acc:
        raise SceneDataError(f"{doc.path}: {where}: accessor {index}: sparse accessors are "
                             "not supported")
    csize = _CSIZE.get(acc.get("componentType"))
    ncomp = G._NCOMP.get(acc.get("type"), 0)
    if csize is None or ncomp == 0:
        raise SceneDataError(f"{doc.path}: {where}: accessor {index}: componentType "
                             f"{acc.get('componentType')!r} / type {acc.get('type')!r}")
    count = int(acc.get("count", 0))
    elem = csize * ncomp
    if acc.get("type", "").startswith("MAT") and csize < 4:  # matrix columns are padded
        col = -(-csize * int(math.sqrt(ncomp)) // 4) * 4
        elem = col * int(math.sqrt(ncomp))
    if "bufferView" not in acc:
        return np.zeros((count, elem), np.uint8), acc
    data, off, length, stride = doc.buffer_view(acc["bufferView"], where)
    stride = int(stride) if stride else elem
    aoff = int(acc.get("byteOffset", 0))
    need = (count - 1) * stride + elem if count else 0
    if aoff + need > length:
        raise SceneFileError(f"{doc.path}: {where}: accessor {index} runs past the end of "
                             "its bufferView (truncated or corrupt file)")
    raw = np.frombuffer(data, np.uint8, count=need, offset=off + aoff)
    rows = np.lib.stride_tricks.as_strided(raw, shape=(count, elem), strides=(stride, 1))
    return np.ascontiguousarray(rows), acc


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.divide(v, n, out=np.zeros_like(v), where=n > 0)


def face_sides(pw: np.ndarray, tri: np.ndarray, m: np.ndarray,
               normals_local: np.ndarray | None) -> tuple[np.ndarray, np.ndarray | None]:
    """(flip mask, world normals): the loader's rule for the positive side of each face
    (:func:`gpubake.exchange.gltf.place_primitive`): reversed under a mirroring
    transform, and wherever the winding disagrees with the vertices' NORMAL."""
    corners = pw[tri]
    flip = np.zeros(tri.shape[0], dtype=bool)
    if np.linalg.det(m[:3, :3]) < 0:
        flip[:] = True
    nw = None
    if normals_local is not None:
        nw = normals_local @ G.normal_matrix(m).T
        vn = nw[tri].sum(axis=1)
        gn = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
        if flip.any():
            gn = -gn
        flip ^= np.einsum("ij,ij->i", gn, vn) < 0
    return flip, nw


def _texture_means(doc: Container, tex_of: list[int]) -> dict[int, tuple[float, float, float]]:
    out = {}
    for ti in sorted({t for t in tex_of if t >= 0}):
        px = G._load_texture(doc, ti).pixels
        mean = px.reshape(-1, 3).astype(np.float64).mean(axis=0)
        out[ti] = tuple(float(v) for v in mean)
    return out


def _sim_materials(doc: Container) -> list[SimMaterial]:
    mats, tex_of, _ = G._materials(doc)
    means = _texture_means(doc, tex_of)
    out = []
    for m, ti in zip(mats, tex_of):
        t = means.get(ti, (1.0, 1.0, 1.0)) if ti >= 0 else (1.0, 1.0, 1.0)
        c = tuple(ci * tc for ci, tc in zip(m.color, t))
        out.append(SimMaterial(
            name=m.name, reflect=tuple(ci * m.kd for ci in c),
            transmit=tuple(ci * m.ktd for ci in c),
            emit=tuple(ci * s for ci, s in zip(c, m.self_luminance)),
            double_sided=m.double_sided, kd=m.kd, ktd=m.ktd,
            texture_mean=means.get(ti) if ti >= 0 else None))
    out.append(SimMaterial(name="default", reflect=(1.0, 1.0, 1.0), transmit=(0.0, 0.0, 0.0),
                           emit=(0.0, 0.0, 0.0), double_sided=False, kd=1.0, ktd=0.0))
    return out


def _number(doc: Container, where: str, value, name: str) -> float:
    return G.check_number(str(doc.path), where, value, name)


def _rotation(m: np.ndarray) -> np.ndarray:
    """The rotation of a world matrix (scale and shear removed: the polar factor)."""
    u, _, vt = np.linalg.svd(m[:3, :3])
    r = u @ vt
    if np.linalg.det(r) < 0:  # a mirroring node: keep a proper rotation
        u[:, -1] = -u[:, -1]
        r = u @ vt
    return r


def _lights(doc: Container, walked: list[tuple[int, np.ndarray]], warnings: list[str]
            ) -> list[Light]:
    ext = (doc.json.get("extensions") or {}).get("KHR_lights_punctual") or {}
    defs = ext.get("lights") or []
    if not isinstance(defs, list):
        raise SceneDataError(f"{doc.path}: extensions.KHR_lights_punctual.lights is not a list")
    nodes = doc.json.get("nodes") or []
    out: list[Light] = []
    for ni, m in walked:
        node = nodes[ni]
        node_ext = (node.get("extensions") or {}).get("KHR_lights_punctual")
        extras = node.get("extras") or {}
        ies = extras.get("ies") if isinstance(extras, dict) else None
        if node_ext is None and ies is None:
            continue
        rot = _rotation(m)
        pos = m[:3, 3].astype(np.float64)
        direction = -rot[:, 2]
        where = f"node {ni} ({node.get('name', '')!r})"
        light = None
        if node_ext is not None:
            li = node_ext.get("light") if isinstance(node_ext, dict) else None
            if not isinstance(li, int) or isinstance(li, bool) or not 0 <= li < len(defs) \
                    or not isinstance(defs[li], dict):
                raise SceneDataError(f"{doc.path}: {where}: KHR_lights_punctual light "
                                     f"{li!r} does not exist ({len(defs)} lights)")
            d = defs[li]
            lw = f"{where}, KHR_lights_punctual light {li} ({d.get('name', '')!r})"
            kind = d.get("type")
            if kind not in ("point", "spot", "directional"):
                raise SceneDataError(f"{doc.path}: {lw}: type {kind!r} is not point, spot "
                                     "or directional")
            col = d.get("color", [1.0, 1.0, 1.0])
            if not isinstance(col, list) or len(col) != 3:
                raise SceneDataError(f"{doc.path}: {lw}: color must be [r, g, b]")
            color = tuple(_number(doc, lw, c, "color") for c in col)
            intensity = _number(doc, lw, d.get("intensity", 1.0), "intensity")
            light = Light(index=li, node=ni, kind=kind, name=str(d.get("name", f"light{li}")),
                          position=pos, direction=direction, rotation=rot, color=color,
                          intensity=intensity)
            if "range" in d:
                light.notes.append(f"{lw}: range {d['range']} ignored (light falls off as "
                                   "1/d^2 everywhere)")
            if kind == "spot":
                spot = d.get("spot") or {}
                inner = _number(doc, lw, spot.get("innerConeAngle", 0.0), "spot.innerConeAngle")
                outer = _number(doc, lw, spot.get("outerConeAngle", math.pi / 4),
                                "spot.outerConeAngle")
                if not (inner < outer <= math.pi / 2 + 1e-9):
                    raise SceneDataError(
                        f"{doc.path}: {lw}: spot cone angles must satisfy 0 <= "
                        f"innerConeAngle < outerConeAngle <= pi/2, got {inner}, {outer}")
                light.inner, light.outer = inner, outer
        if ies is not None:
            if not isinstance(ies, str):
                raise SceneDataError(f"{doc.path}: {where}: extras.ies must be a URI string")
            path = doc.resolve(ies, f"{where} extras.ies") if not ies.startswith("data:") \
                else None
            if path is None:
                raise SceneDataError(f"{doc.path}: {where}: extras.ies must name a file "
                                     "(data URIs are not supported)")
            doc.files.append(str(path))
            mult = _number(doc, where, extras.get("ies_multiplier", 1.0),
                           "extras.ies_multiplier")
            if light is None:
                light = Light(index=-1, node=ni, kind="ies", name=str(node.get("name", ies)),
                              position=pos, direction=direction, rotation=rot,
                              color=(1.0, 1.0, 1.0), intensity=1.0)
            else:
                light.notes.append(f"{where}: extras.ies replaces the {light.kind} light's "
                                   "intensity (its colour is kept)")
                light.kind = "ies"
            light.ies, light.ies_multiplier = path, mult
        warnings.extend(light.notes)
        out.append(light)
    return out


def read_scene(path: str | Path) -> LightScene:
    """Read a glTF scene for lighting (positions, normals, materials, lights).

    Raises the loader's errors (:mod:`gpubake.errors`) for unreadable files, broken
    references and invalid data.
    """
    path = Path(path)
    doc = read_container(path)
    where_file = str(doc.path)
    G.check_extensions(doc)
    materials = _sim_materials(doc)
    default = len(materials) - 1
    walked = G._walk_nodes(doc)
    warnings: list[str] = []
    instances = Counter(ni for ni, _ in walked)
    shared = [ni for ni, k in instances.items() if k > 1
              and "mesh" in doc.json["nodes"][ni]]
    if shared:
        ni = shared[0]
        raise SceneDataError(
            f"{doc.path}: node {ni} ({doc.json['nodes'][ni].get('name', '')!r}) is instanced "
            f"{instances[ni]} times by the node graph; a vertex attribute cannot hold one "
            "illuminance per instance: flatten the scene first (one node per placed mesh)")
    prims: list[Prim] = []
    for ni, m, mesh_i, mname, pi, prim, where in G.node_primitives(doc, walked):
        node = doc.json["nodes"][ni]
        if prim.get("mode", 4) != 4:
            warnings.append(f"{where}: mode {prim.get('mode')} is not TRIANGLES: not lit, "
                            "not an occluder")
            continue
        attrs = prim.get("attributes", {})
        if "POSITION" not in attrs:
            raise SceneDataError(f"{doc.path}: {where}: missing attribute POSITION")
        data = {}
        for name in ("POSITION", "NORMAL"):
            if name in attrs:
                arr = G._accessor(doc, attrs[name], f"{where}, attribute {name}")
                data[name] = G.check_attribute(where_file, where, name, arr)
        G._morph(doc, node, prim, data, where)  # the shape the bake will load
        tri = G.check_primitive(where_file, where, data, G.read_indices(doc, prim, where))
        mi = prim.get("material")
        if mi is not None:
            doc.get("materials", mi, where)
        pw = data["POSITION"] @ m[:3, :3].T + m[:3, 3]
        flip, nw = face_sides(pw, tri, m, data.get("NORMAL"))
        prims.append(Prim(node=ni, mesh=mesh_i, prim=pi, name=str(node.get("name") or mname),
                          material=mi, positions=pw, normals=nw, tri=tri, flip=flip,
                          indexed="indices" in prim))
    if not prims:
        raise SceneDataError(f"{doc.path}: the scene has no triangle primitives")
    lights = _lights(doc, walked, warnings)
    from ..exchange.preflight import preflight

    files = [str(f) for f in preflight(path, strict=True).files]
    files += [f for f in doc.files if f not in files]
    return LightScene(path=path, doc=doc, prims=prims, materials=materials,
                      default_material=default, lights=lights, files=files, warnings=warnings)


# ---------------------------------------------------------------- sample points
@dataclass
class Samples:
    """Where each primitive's illuminance is computed: one sample per output vertex.

    src: (V',) int64, the input vertex each output vertex copies (V' >= V; the first V
    are the input's own, in order, the rest duplicates where faces disagree).
    tri: (T, 3) int64 output vertex indices (file winding kept).
    points, normals: (V', 3) world sample points (on the surface) and unit normals of
    the positive side; inward: (V', 3) unit vector along the surface into the faces the
    vertex serves (sample points move a little that way, off the edges of the faces).
    """

    src: np.ndarray
    tri: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    inward: np.ndarray
    used: np.ndarray  # (V',) bool: the vertex is used by a face
    n_input: int  # V

    @property
    def split(self) -> int:
        """Vertices added by splitting."""
        return int(self.src.size) - self.n_input


def split_vertices(p: Prim, angle_deg: float) -> Samples:
    """One output vertex per input vertex and group of its faces whose positive-side
    normals lie within ``angle_deg`` of the group's first face: a box corner (faces
    90 degrees apart) gets one vertex per face, a smooth surface keeps its vertices.

    The sample normal of a vertex is its NORMAL (world space) when the primitive has
    one and it lies within the angle of the group's faces, else the area-weighted mean
    of the group's face normals.
    """
    pw, tri = p.positions, p.tri
    nv = pw.shape[0]
    corners = pw[tri]
    gn = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    gn[p.flip] = -gn[p.flip]
    area2 = np.linalg.norm(gn, axis=1)
    fn = _unit(gn)
    good = area2 > 1e-12 * np.maximum(
        np.einsum("ij,ij->i", corners[:, 1] - corners[:, 0], corners[:, 1] - corners[:, 0]),
        1e-300)
    cos_t = math.cos(math.radians(angle_deg))
    t = tri.shape[0]
    cv = tri.reshape(-1)  # corner -> vertex
    cf = np.repeat(np.arange(t), 3)  # corner -> face
    # the reference face of each vertex: its first non-degenerate face
    order = np.lexsort((~good[cf], cv))  # by vertex, good faces first
    first = np.full(nv, -1, np.int64)
    sv = cv[order]
    starts = np.r_[0, np.nonzero(np.diff(sv))[0] + 1]
    first[sv[starts]] = cf[order][starts]
    ref = fn[np.maximum(first, 0)]
    dots = np.einsum("ij,ij->i", fn[cf], ref[cv])
    ok = (dots >= cos_t) | ~good[cf] | (first[cv] < 0) | ~good[np.maximum(first, 0)][cv]
    group = np.zeros(cv.size, np.int64)  # 0: the vertex itself, else extra group number
    src = list(range(nv))
    if not ok.all():
        bad = np.nonzero(~ok)[0]
        reps: dict[int, list[tuple[np.ndarray, int]]] = {}
        for c in bad:
            v = int(cv[c])
            n = fn[cf[c]]
            lst = reps.setdefault(v, [])
            for rn, g in lst:
                if float(n @ rn) >= cos_t:
                    group[c] = g
                    break
            else:
                g = len(src)
                src.append(v)
                lst.append((n, g))
                group[c] = g
    src_a = np.asarray(src, np.int64)
    new_v = np.where(group > 0, group, cv)
    tri_out = new_v.reshape(t, 3)
    n_out = src_a.size
    # per output vertex: area-weighted face normal sum and face-centroid sum
    w = np.where(good, area2, 0.0)
    acc_n = np.zeros((n_out, 3))
    np.add.at(acc_n, new_v, (fn * w[:, None])[cf])
    cen = corners.mean(axis=1)
    acc_c = np.zeros((n_out, 3))
    cnt = np.zeros(n_out)
    np.add.at(acc_c, new_v, cen[cf])
    np.add.at(cnt, new_v, 1.0)
    normals = _unit(acc_n)
    if p.normals is not None:
        vn = _unit(p.normals[src_a])
        agree = np.einsum("ij,ij->i", vn, normals) >= cos_t
        normals = np.where(agree[:, None], vn, normals)
        missing = np.linalg.norm(normals, axis=1) == 0
        normals[missing] = vn[missing]
    points = pw[src_a]
    used = cnt > 0
    centroid = np.divide(acc_c, cnt[:, None], out=points.copy(), where=cnt[:, None] > 0)
    inward = centroid - points
    inward -= np.einsum("ij,ij->i", inward, normals)[:, None] * normals
    inward = _unit(inward)
    return Samples(src=src_a, tri=tri_out, points=points, normals=normals, inward=inward,
                   used=used, n_input=nv)
