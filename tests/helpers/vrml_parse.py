"""Parsers of what gpubake's exporters write, for the tests: a VRML97 / X3D classic
tokenizer and parser (just enough grammar for the writers' output), X3D XML and glTF
binary readers, each checking the invariants a viewer may rely on (tests/test_export.py,
tests/test_viewers.py)."""

from __future__ import annotations

import json
import re
import struct

import numpy as np

__all__ = [
    "ClassicParser",
    "check_ifs_indices",
    "glb_accessor",
    "read_glb",
    "shapes_from_classic",
    "shapes_from_glb",
    "shapes_from_xml",
    "tokenize",
]

# ---------------------------------------------------------------- VRML97 / X3D classic

_TOKEN = re.compile(r'"(?:[^"\\]|\\.)*"|[{}\[\]]|[^\s,{}\[\]"#]+')


def tokenize(text):
    """Tokens of VRML97 / X3D classic text: strings, braces, brackets, words.
    Comments (# to end of line, outside strings) and commas are dropped."""
    out = []
    for line in text.splitlines():
        pos = 0
        while pos < len(line):
            ch = line[pos]
            if ch.isspace() or ch == ",":
                pos += 1
                continue
            if ch == "#":
                break
            m = _TOKEN.match(line, pos)
            assert m, f"cannot tokenize {line[pos : pos + 20]!r}"
            out.append(m.group(0))
            pos = m.end()
    return out


def _atom(tok):
    if tok.startswith('"'):
        return re.sub(r"\\(.)", r"\1", tok[1:-1])
    if tok in ("TRUE", "FALSE"):
        return tok == "TRUE"
    try:
        return int(tok)
    except ValueError:
        return float(tok)


def _is_value(tok):
    if tok.startswith('"') or tok in ("TRUE", "FALSE"):
        return True
    try:
        float(tok)
        return True
    except ValueError:
        return False


class ClassicParser:
    """Just enough of the VRML97 / X3D classic grammar for the writers' output."""

    def __init__(self, text):
        self.t = tokenize(text)
        self.i = 0
        self.defs = {}

    def peek(self, k=0):
        return self.t[self.i + k] if self.i + k < len(self.t) else None

    def take(self, expect=None):
        tok = self.t[self.i]
        assert expect is None or tok == expect, f"expected {expect!r}, got {tok!r} at {self.i}"
        self.i += 1
        return tok

    def scene(self):
        nodes = []
        while self.peek() is not None:
            tok = self.peek()
            if tok in ("PROFILE", "COMPONENT"):
                self.take(), self.take()
            elif tok == "META":
                self.take(), self.take(), self.take()
            else:
                nodes.append(self.node())
        return nodes

    def node(self):
        tok = self.take()
        if tok == "USE":
            name = self.take()
            assert name in self.defs, f"USE {name} before its DEF"
            return self.defs[name]
        name = None
        if tok == "DEF":
            name = self.take()
            assert name not in self.defs, f"DEF {name} twice"
            tok = self.take()
        node = {"type": tok, "fields": {}}
        self.take("{")
        while self.peek() != "}":
            field = self.take()
            assert field not in node["fields"], f"{tok}.{field} twice"
            node["fields"][field] = self.value()
        self.take("}")
        if name:
            self.defs[name] = node
            node["def"] = name
        return node

    def value(self):
        tok = self.peek()
        if tok == "[":
            self.take()
            items = []
            while self.peek() != "]":
                items.append(_atom(self.take()) if _is_value(self.peek()) else self.node())
            self.take("]")
            return items
        if _is_value(tok):
            vals = []
            while self.peek() is not None and _is_value(self.peek()):
                vals.append(_atom(self.take()))
            return vals[0] if len(vals) == 1 else vals
        return self.node()


def _walk(nodes):
    for n in nodes:
        if isinstance(n, dict):
            yield n
            for v in n["fields"].values():
                if isinstance(v, dict):
                    yield from _walk([v])
                elif isinstance(v, list):
                    yield from _walk([x for x in v if isinstance(x, dict)])


def _walk_placed(nodes, shift=None):
    """(node, translation of the Transforms around it) depth first (gpubake writes only
    translations, for scenes far from the origin)."""
    shift = np.zeros(3) if shift is None else shift
    for n in nodes:
        if not isinstance(n, dict):
            continue
        yield n, shift
        inner = shift
        if n["type"] == "Transform":
            f = n["fields"]
            assert set(f) <= {"translation", "children"}, f
            inner = shift + np.asarray(f.get("translation", [0, 0, 0]), np.float64)
        for v in n["fields"].values():
            if isinstance(v, dict):
                yield from _walk_placed([v], inner)
            elif isinstance(v, list):
                yield from _walk_placed([x for x in v if isinstance(x, dict)], inner)


def check_ifs_indices(coord_index, tex_index, n_points, n_tex):
    """The index checks a viewer may skip: -1 terminated triangles referencing
    existing points; texCoordIndex empty (coordIndex used, so as many texture
    coordinates as points) or of the same length with -1 at the same places."""
    ci = np.asarray(coord_index, np.int64)
    assert ci.size % 4 == 0, "coordIndex is not a list of -1 terminated triangles"
    faces = ci.reshape(-1, 4)
    assert (faces[:, 3] == -1).all(), "a face without its -1 terminator"
    assert faces[:, :3].min() >= 0 and faces[:, :3].max() < n_points, "coordIndex out of range"
    if tex_index is None or len(tex_index) == 0:
        assert n_tex == n_points, "texCoordIndex empty but texCoord and coord differ in length"
        return faces[:, :3], faces[:, :3]
    ti = np.asarray(tex_index, np.int64)
    assert ti.size == ci.size, f"texCoordIndex length {ti.size} != coordIndex length {ci.size}"
    tf = ti.reshape(-1, 4)
    assert (tf[:, 3] == -1).all()
    assert tf[:, :3].min() >= 0 and tf[:, :3].max() < n_tex, "texCoordIndex out of range"
    return faces[:, :3], tf[:, :3]


def shapes_from_classic(text):
    """[(url, positions (f,3,3), uv (f,3,2) with v = 1 - t, node fields)] per Shape."""
    parser = ClassicParser(text)
    nodes = parser.scene()
    out = []
    for n, shift in _walk_placed(nodes):
        if n["type"] != "Shape":
            continue
        app = n["fields"]["appearance"]
        assert app["type"] == "Appearance"
        assert "material" not in app["fields"], "a Material would light the shape"
        tex = app["fields"]["texture"]
        assert tex["type"] == "ImageTexture"
        assert tex["fields"]["repeatS"] is False and tex["fields"]["repeatT"] is False
        url = tex["fields"]["url"]
        url = url[0] if isinstance(url, list) else url
        geo = n["fields"]["geometry"]
        assert geo["type"] == "IndexedFaceSet"
        g = geo["fields"]
        assert "color" not in g, "no Color node"
        pts = np.asarray(g["coord"]["fields"]["point"], np.float64).reshape(-1, 3) + shift
        st = np.asarray(g["texCoord"]["fields"]["point"], np.float64).reshape(-1, 2)
        ci, ti = check_ifs_indices(g["coordIndex"], g.get("texCoordIndex"), len(pts), len(st))
        uv = np.stack([st[:, 0], 1.0 - st[:, 1]], axis=1)
        out.append((url, pts[ci], uv[ti], g))
    return nodes, parser.defs, out


def shapes_from_xml(text):
    import xml.etree.ElementTree as ET

    root = ET.fromstring(text)
    assert root.tag == "X3D" and root.get("profile") == "Interchange"
    defs = {}
    out = []
    moved = {}  # Shape element -> the translation of its Transforms
    for tr in root.iter("Transform"):
        t = np.array(tr.get("translation", "0 0 0").split(), float)
        for shape in tr.iter("Shape"):
            moved[id(shape)] = moved.get(id(shape), np.zeros(3)) + t
    for shape in root.iter("Shape"):
        app = shape.find("Appearance")
        if app.get("USE"):
            app = defs[app.get("USE")]
        else:
            defs[app.get("DEF")] = app
        assert app.find("Material") is None
        tex = app.find("ImageTexture")
        assert tex.get("repeatS") == "false" and tex.get("repeatT") == "false"
        url = re.fullmatch(r'"(.*)"', tex.get("url").strip()).group(1)
        ifs = shape.find("IndexedFaceSet")
        assert ifs.find("Color") is None
        pts = np.array(ifs.find("Coordinate").get("point").replace(",", " ").split(), float)
        st = np.array(ifs.find("TextureCoordinate").get("point").replace(",", " ").split(), float)
        pts, st = pts.reshape(-1, 3) + moved.get(id(shape), np.zeros(3)), st.reshape(-1, 2)
        ci = [int(x) for x in ifs.get("coordIndex").split()]
        tci = ifs.get("texCoordIndex")
        tci = [int(x) for x in tci.split()] if tci else None
        ci, ti = check_ifs_indices(ci, tci, len(pts), len(st))
        uv = np.stack([st[:, 0], 1.0 - st[:, 1]], axis=1)
        out.append((url, pts[ci], uv[ti], ifs.attrib))
    return root, out


def read_glb(path):
    """(json, bin chunk) of a .glb, with the container's invariants checked."""
    data = open(path, "rb").read()
    magic, version, length = struct.unpack_from("<4sII", data, 0)
    assert (magic, version, length) == (b"glTF", 2, len(data))
    jlen, jtype = struct.unpack_from("<I4s", data, 12)
    assert jtype == b"JSON" and jlen % 4 == 0
    doc = json.loads(data[20 : 20 + jlen])
    off = 20 + jlen
    binary = b""
    if off < len(data):
        blen, btype = struct.unpack_from("<I4s", data, off)
        assert btype == b"BIN\0" and blen % 4 == 0 and off + 8 + blen == len(data)
        binary = data[off + 8 : off + 8 + blen]
    return doc, binary


_NP = {5126: np.float32, 5125: np.uint32, 5123: np.uint16}
_NC = {"SCALAR": 1, "VEC2": 2, "VEC3": 3}


def glb_accessor(doc, binary, i):
    a = doc["accessors"][i]
    v = doc["bufferViews"][a["bufferView"]]
    dt = np.dtype(_NP[a["componentType"]])
    assert v["byteOffset"] % 4 == 0 and "byteStride" not in v
    n = a["count"] * _NC[a["type"]]
    assert n * dt.itemsize == v["byteLength"]
    arr = np.frombuffer(binary, dt, n, v["byteOffset"] + a.get("byteOffset", 0))
    return arr.reshape(a["count"], -1) if _NC[a["type"]] > 1 else arr


def shapes_from_glb(path):
    doc, binary = read_glb(path)
    out = []
    for node in doc.get("nodes", []):
        if "mesh" not in node:
            continue
        # gpubake's mesh nodes at most move their vertices (a scene far from the origin)
        assert "matrix" not in node and "rotation" not in node and "scale" not in node
        shift = np.array(node.get("translation", [0.0, 0.0, 0.0]), np.float64)
        for prim in doc["meshes"][node["mesh"]]["primitives"]:
            assert prim.get("mode", 4) == 4
            pos = glb_accessor(doc, binary, prim["attributes"]["POSITION"]).astype(np.float64)
            pos = pos + shift
            uv = glb_accessor(doc, binary, prim["attributes"]["TEXCOORD_0"]).astype(np.float64)
            idx = glb_accessor(doc, binary, prim["indices"]).astype(np.int64).reshape(-1, 3)
            assert idx.min() >= 0 and idx.max() < len(pos)
            out.append((prim["material"], pos[idx], uv[idx], prim))
    return doc, out
