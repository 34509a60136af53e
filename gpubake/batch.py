"""``gpubake batch``: many scenes, one line each, skip what doesn't need doing.

JOBS is a folder of ``.glb``/``.gltf`` scenes or a manifest:

* JSON: ``[{"scene": "a.glb", "output": "out/a", "options": {...}}, ...]`` or
  ``{"defaults": {...}, "scenes": [...]}``; ``output`` is optional (default:
  ``OUTROOT/<scene stem>``), relative paths are relative to the manifest.
* CSV: a header with ``scene`` and optionally ``output``, ``options`` (a JSON
  object) and one column per option (``atlas_size``, ``texel_size``, ``format``...);
  empty cells keep the default.

Option names are the ``bake`` flags with underscores (``atlas_size``,
``texel_size``, ``padding``, ``texture_density``, ``format``, ``tonemap``,
``exposure``, ``hdr``, ``png``, ``backend``, ``check``, ``gzip``, ``collision``).

Every scene's ``report.json`` carries an ``input_hash``: SHA-256 over the
gpubake version, the output-relevant options and the content of the scene
file and every file it references (buffers, images). A re-run skips a scene
whose output is complete and whose hash is unchanged; ``--force`` rebakes.
One bad scene fails only itself; ``batch.json`` (per-scene status, error,
exit code, timings) is rewritten atomically after every scene.
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import os
import re
import struct
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field, fields, is_dataclass, replace
from pathlib import Path
from typing import Any, TextIO
from urllib.parse import unquote

from . import __version__
from .errors import GpubakeError, OptionError, SceneFileError, SceneReferenceError

SCENE_SUFFIXES = (".glb", ".gltf")
# BakeOptions fields that do not change the output (not part of the input hash,
# not settable per scene / per job).
_RUNTIME_FIELDS = ("quiet", "gl_backend", "device", "page_memory_mb")
_RUNTIME_LAYOUT_FIELDS = ("workers", "xatlas_timeout_s")


# ---------------------------------------------------------------- cheap glTF parse
@dataclass
class Preflight:
    """What a cheap parse of the glTF JSON tells, without decoding any data."""

    files: list[Path]  # the scene file, then referenced buffers/images (resolved)
    triangles: int  # TRIANGLES-mode triangles over all node instances
    node_instances: int = 0  # nodes the scene graph walk visits (instances counted)
    image_sizes: list[tuple[int, int] | None] = field(default_factory=list)  # PNG/JPEG/HDR
    problems: list[str] = field(default_factory=list)  # bad references (strict=False)

    @property
    def largest_image_pixels(self) -> int:
        return max((w * h for wh in self.image_sizes if wh for w, h in [wh]), default=0)


def _gltf_json(path: Path) -> tuple[dict, bytes | None]:
    """The glTF JSON and the GLB's binary chunk (None for .gltf)."""
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise SceneFileError(f"{path}: cannot read: {exc.strerror or exc}") from None
    binchunk = None
    if data[:4] == b"glTF":
        if len(data) < 20:
            raise SceneFileError(f"{path}: truncated GLB header ({len(data)} bytes)")
        clen, ctype = struct.unpack_from("<II", data, 12)
        if ctype != 0x4E4F534A or 20 + clen > len(data):
            raise SceneFileError(f"{path}: GLB has no complete JSON chunk first")
        off = 20 + clen
        if off + 8 <= len(data):
            blen, btype = struct.unpack_from("<II", data, off)
            if btype == 0x004E4942:
                binchunk = data[off + 8: off + 8 + blen]
        data = data[20:20 + clen]
    try:
        doc = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise SceneFileError(f"{path}: corrupt glTF JSON: {exc}") from None
    if not isinstance(doc, dict) or "asset" not in doc:
        raise SceneFileError(f"{path}: not a glTF document (no 'asset')")
    return doc, binchunk


_HEAD = 1 << 18  # image header bytes looked at


def _image_dims(head: bytes) -> tuple[int, int] | None:
    """(width, height) from a PNG, JPEG or Radiance HDR header; None if unknown."""
    if head[:8] == b"\x89PNG\r\n\x1a\n" and len(head) >= 24:
        return struct.unpack(">II", head[16:24])
    if head[:2] == b"\xff\xd8":
        i = 2
        while i + 9 < len(head):
            if head[i] != 0xFF:
                i += 1
                continue
            marker = head[i + 1]
            if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7 or marker == 0xFF:
                i += 1 if marker == 0xFF else 2
                continue
            seg = struct.unpack(">H", head[i + 2:i + 4])[0]
            if marker in (0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD,
                          0xCE, 0xCF):
                h, w = struct.unpack(">HH", head[i + 5:i + 9])
                return w, h
            i += 2 + seg
        return None
    if head[:2] == b"#?":
        m = re.search(rb"\n[-+]Y (\d+) [-+]X (\d+)\n", head[:8192])
        if m:
            return int(m.group(2)), int(m.group(1))
    return None


def _data_uri_head(uri: str) -> bytes:
    import base64
    import binascii

    header, _, payload = uri.partition(",")
    try:
        if ";base64" in header:
            chunk = payload[:(_HEAD // 3) * 4]
            return base64.b64decode(chunk + "=" * (-len(chunk) % 4))
        return unquote(payload[:_HEAD]).encode("latin-1", "replace")
    except (ValueError, binascii.Error):
        return b""


def _file_head(base: Path, uri: str, offset: int = 0) -> bytes:
    try:
        with open(_resolve(base, uri), "rb") as f:
            f.seek(max(int(offset), 0))
            return f.read(_HEAD)
    except (OSError, SceneReferenceError, ValueError, TypeError):
        return b""


def _image_sizes(doc: dict, base: Path, binchunk: bytes | None) -> list:
    images = doc.get("images") or []
    views = doc.get("bufferViews") or []
    buffers = doc.get("buffers") or []
    out: list[tuple[int, int] | None] = []
    for img in images if isinstance(images, list) else []:
        head = b""
        try:
            uri = img.get("uri")
            if isinstance(uri, str):
                head = _data_uri_head(uri) if uri.startswith("data:") else _file_head(base, uri)
            elif "bufferView" in img:
                bv = views[img["bufferView"]]
                off = int(bv.get("byteOffset", 0))
                buf = buffers[bv.get("buffer", 0)]
                buri = buf.get("uri")
                if buri is None and binchunk is not None:
                    head = binchunk[off:off + _HEAD]
                elif isinstance(buri, str) and buri.startswith("data:"):
                    import base64

                    payload = buri.partition(",")[2]
                    start = (off // 3) * 4
                    chunk = payload[start:start + (_HEAD // 3) * 4 + 8]
                    head = base64.b64decode(chunk + "=" * (-len(chunk) % 4))[off % 3:]
                elif isinstance(buri, str):
                    head = _file_head(base, buri, off)
        except (AttributeError, IndexError, KeyError, TypeError, ValueError):
            head = b""
        except Exception:  # noqa: BLE001 - a malformed header is the loader's to report
            head = b""
        out.append(_image_dims(head) if head else None)
    return out


def _resolve(base: Path, uri: str) -> Path:
    """The file a relative URI names, under the loader's rules (no escaping ``base``)."""
    rel = unquote(uri)
    if "://" in rel or rel.startswith(("/", "\\")) or os.path.isabs(rel) or (
            len(rel) > 1 and rel[1] == ":"):
        raise SceneReferenceError(f"URI {uri!r} is absolute; only files inside the scene's "
                                  "folder may be referenced")
    target = (base / rel).resolve()
    if target != base and base not in target.parents:
        raise SceneReferenceError(f"URI {uri!r} escapes the scene's folder")
    if not target.is_file():
        raise SceneReferenceError(f"file {uri!r} not found")
    return target


def _count(doc: dict, acc: Any) -> int:
    try:
        return max(int(doc["accessors"][acc].get("count", 0)), 0)
    except (KeyError, IndexError, TypeError, ValueError, AttributeError):
        return 0


def _graph_counts(doc: dict) -> tuple[int, int]:
    """(triangles, node instances) over the scene graph, by counting paths with an
    iterative walk: a DAG that references one node 2^40 times, or a chain 10^6 deep,
    is counted, not walked."""
    nodes = doc.get("nodes") or []
    meshes = doc.get("meshes") or []
    if not isinstance(nodes, list) or not isinstance(meshes, list):
        return 0, 0

    def mesh_tris(mi: Any) -> int:
        try:
            prims = meshes[mi].get("primitives", [])
        except (IndexError, TypeError, AttributeError):
            return 0
        n = 0
        for p in prims if isinstance(prims, list) else []:
            if not isinstance(p, dict) or p.get("mode", 4) != 4:
                continue
            if "indices" in p:
                n += _count(doc, p["indices"]) // 3
            else:
                n += _count(doc, (p.get("attributes") or {}).get("POSITION")) // 3
        return n

    def valid(ni: Any) -> bool:
        return isinstance(ni, int) and 0 <= ni < len(nodes) and isinstance(nodes[ni], dict)

    def kids(ni: int) -> list:
        k = nodes[ni].get("children", [])
        return [c for c in k if valid(c)] if isinstance(k, list) else []

    memo: dict[int, tuple[int, int]] = {}
    open_: set[int] = set()  # on the current path (a child among them is a cycle)

    def walk(root: int) -> tuple[int, int]:
        stack = [(root, False)]
        while stack:
            ni, done = stack.pop()
            if ni in memo:
                continue
            if done:
                tris = mesh_tris(nodes[ni]["mesh"]) if "mesh" in nodes[ni] else 0
                count = 1
                for c in kids(ni):
                    t, n = memo.get(c, (0, 0))
                    tris, count = tris + t, count + n
                memo[ni] = (tris, count)
                open_.discard(ni)
                continue
            if ni in open_:
                continue
            open_.add(ni)
            stack.append((ni, True))
            stack.extend((c, False) for c in kids(ni) if c not in memo and c not in open_)
        return memo.get(root, (0, 0))

    scenes = doc.get("scenes")
    roots: Iterable[Any]
    if isinstance(scenes, list) and scenes:
        si = doc.get("scene", 0)
        try:
            roots = scenes[si].get("nodes", [])
        except (IndexError, TypeError, AttributeError):
            roots = []
    else:
        children = {c for n in nodes if isinstance(n, dict)
                    for c in (n.get("children") or []) if isinstance(c, int)}
        roots = [i for i in range(len(nodes)) if i not in children]
    tris = count = 0
    for r in roots if isinstance(roots, list) else []:
        if valid(r):
            t, n = walk(r)
            tris, count = tris + t, count + n
    return tris, count


def preflight(path: str | os.PathLike, strict: bool = True) -> Preflight:
    """Parse a scene's JSON cheaply: referenced files, triangle and node-instance
    counts, the pixel sizes of its PNG/JPEG/HDR images (headers only).

    strict: raise :class:`SceneReferenceError` for a URI that is absolute,
    escapes the scene's folder or names a missing file (the loader's rules);
    otherwise list it in ``problems`` (the bake then reports it).
    """
    path = Path(path)
    doc, binchunk = _gltf_json(path)
    base = path.parent.resolve()
    files = [path.resolve()]
    problems: list[str] = []
    for kind in ("buffers", "images"):
        items = doc.get(kind) or []
        for i, item in enumerate(items if isinstance(items, list) else []):
            uri = item.get("uri") if isinstance(item, dict) else None
            if not isinstance(uri, str) or uri.startswith("data:"):
                continue
            try:
                f = _resolve(base, uri)
            except SceneReferenceError as exc:
                msg = f"{path}: {kind[:-1]} {i}: {exc}"
                if strict:
                    raise SceneReferenceError(msg) from None
                problems.append(msg)
                continue
            if f not in files:
                files.append(f)
    tris, count = _graph_counts(doc)
    return Preflight(files=files, triangles=tris, node_instances=count,
                     image_sizes=_image_sizes(doc, base, binchunk), problems=problems)


# ---------------------------------------------------------------- options
def apply_overrides(base, overrides: dict[str, Any] | None):
    """``BakeOptions`` with per-scene/per-job overrides (names as in :mod:`gpubake.batch`).

    Names are BakeOptions fields, or fields of its nested option groups
    (``layout``: atlas_size, texel_size, padding, texture_density; any other
    group's fields likewise, also as ``group.field``). Raises
    :class:`OptionError` for an unknown name or a value of the wrong kind.
    """
    from .pipeline import BakeOptions

    if not overrides:
        return base
    if not isinstance(overrides, dict):
        raise OptionError(f"options must be an object of name: value, got {overrides!r}")
    types = {f.name: f.type for f in fields(BakeOptions)}
    groups = {n: getattr(base, n) for n in types if is_dataclass(getattr(base, n))}
    sub: dict[str, tuple[str, Any]] = {}  # field name -> (group, annotation)
    for g, obj in groups.items():
        for f in fields(obj):
            if g == "layout" and f.name in _RUNTIME_LAYOUT_FIELDS:
                continue
            sub.setdefault(f.name, (g, f.type))
            sub.setdefault(f"{g}.{f.name}", (g, f.type))
    plain = set(types) - set(_RUNTIME_FIELDS) - set(groups)
    top: dict[str, Any] = {}
    nested: dict[str, dict[str, Any]] = {g: {} for g in groups}
    for raw, value in overrides.items():
        name = str(raw).strip().replace("-", "_")
        if name in ("format", "formats"):
            top["formats"] = _formats_value(value)
        elif name in ("no_texture_density", "no_collision"):
            flag = _typed(name, value, "bool")
            key = name[3:]
            if key in sub:
                nested[sub[key][0]][key] = not flag
            else:
                top[key] = not flag
        elif name in plain:
            top[name] = _typed(name, value, types[name])
        elif name in sub:
            g, ann = sub[name]
            nested[g][name.rpartition(".")[2]] = _typed(name, value, ann)
        else:
            known = sorted({*plain, *(k for k in sub if "." not in k), "format"} - {"formats"})
            raise OptionError(f"unknown option {raw!r}; known: {', '.join(known)}")
    for g, changes in nested.items():
        if changes:
            top[g] = replace(groups[g], **changes)
    opts = replace(base, **top)
    _check_options(opts)
    return opts


def _formats_value(value: Any) -> tuple[str, ...]:
    from .cli import FORMATS

    if isinstance(value, str):
        out = tuple(f.strip().lower() for f in value.split(",") if f.strip())
    elif isinstance(value, (list, tuple)) and all(isinstance(v, str) for v in value):
        out = tuple(v.strip().lower() for v in value)
    else:
        raise OptionError(f"format must be a string or a list of strings, got {value!r}")
    bad = [f for f in out if f not in FORMATS]
    if bad or not out:
        raise OptionError(f"unknown format {', '.join(bad) or value!r}; choose from "
                          f"{', '.join(FORMATS)}")
    return out


_TRUE = {"1", "true", "yes", "on"}
_FALSE = {"0", "false", "no", "off"}


def _kind(annotation: Any) -> tuple[str, bool]:
    """('bool' | 'int' | 'float' | 'str', optional) of a dataclass field annotation."""
    text = annotation if isinstance(annotation, str) else getattr(
        annotation, "__name__", str(annotation))
    optional = "None" in text or "Optional" in text
    for kind in ("bool", "float", "int", "str"):
        if re.search(rf"\b{kind}\b", text):
            return kind, optional
    return "other", optional


def _typed(name: str, value: Any, annotation: Any) -> Any:
    """``value`` converted to the field's kind (CSV cells arrive as strings)."""
    kind, optional = _kind(annotation)
    if optional and (value is None or (isinstance(value, str) and value.strip().lower() in (
            "", "none", "null"))):
        return None
    if kind == "bool":
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.strip().lower() in _TRUE | _FALSE:
            return value.strip().lower() in _TRUE
        raise OptionError(f"option {name}: expected true/false, got {value!r}")
    if kind in ("float", "int"):
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise OptionError(f"option {name}: expected a number, got {value!r}") from None
        if isinstance(value, bool) or not math.isfinite(v):
            raise OptionError(f"option {name}: expected a finite number, got {value!r}")
        if kind == "float":
            return v
        if abs(v) > 2**31 or v != int(v):
            raise OptionError(f"option {name}: expected an integer, got {value!r}")
        return int(v)
    if kind == "str":
        if not isinstance(value, str):
            raise OptionError(f"option {name}: expected a string, got {value!r}")
        return value
    raise OptionError(f"option {name} cannot be set here")


def _check_options(opts) -> None:
    lay = opts.layout
    if lay.atlas_size <= 0:
        raise OptionError(f"atlas_size must be > 0, got {lay.atlas_size}")
    if not lay.texel_size > 0:
        raise OptionError(f"texel_size must be > 0, got {lay.texel_size}")
    if lay.padding < 0:
        raise OptionError(f"padding must be >= 0, got {lay.padding}")
    if opts.exposure is not None and not opts.exposure > 0:
        raise OptionError(f"exposure must be > 0, got {opts.exposure}")
    if opts.backend not in ("gl", "reference"):
        raise OptionError(f"backend must be gl or reference, got {opts.backend!r}")
    if opts.page_memory_mb < 0:
        raise OptionError(f"page_memory_mb must be >= 0, got {opts.page_memory_mb}")
    if opts.png not in ("fast", "small"):
        raise OptionError(f"png must be fast or small, got {opts.png!r}")
    if opts.tonemap not in ("reinhard", "exposure", "drago", "ward-histogram"):
        raise OptionError(f"unknown tonemap {opts.tonemap!r}; choose from reinhard, exposure, "
                          "drago, ward-histogram")


def options_for_hash(opts) -> dict:
    """The output-relevant options (what the input hash covers)."""
    d = asdict(opts)
    for k in _RUNTIME_FIELDS:
        d.pop(k, None)
    for k in _RUNTIME_LAYOUT_FIELDS:
        d["layout"].pop(k, None)
    d["formats"] = list(opts.formats)
    return d


def _sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def input_hash(scene: str | os.PathLike, opts) -> tuple[str, list[dict]]:
    """(hex SHA-256 key, [{"file", "sha256", "bytes"}]) of a scene's inputs + options."""
    pf = preflight(scene, strict=False)
    base = Path(scene).parent.resolve()
    items = []
    for f in pf.files:
        items.append({"file": os.path.relpath(f, base).replace(os.sep, "/"),
                      "sha256": _sha256_file(f), "bytes": f.stat().st_size})
    table = getattr(opts, "false_color", None)
    if table and table != "generated" and Path(table).is_file():  # the table's content counts
        items.append({"file": f"false_color:{Path(table).name}",
                      "sha256": _sha256_file(Path(table)), "bytes": Path(table).stat().st_size})
    h = hashlib.sha256()
    h.update(json.dumps({"gpubake": __version__, "options": options_for_hash(opts),
                         "inputs": [[i["file"], i["sha256"]] for i in items],
                         "problems": pf.problems}, sort_keys=True, default=str).encode())
    return h.hexdigest(), items


def read_complete_report(outdir: str | os.PathLike) -> dict | None:
    """The output's report.json if the folder is complete (every file it lists present)."""
    outdir = Path(outdir)
    try:
        report = json.loads((outdir / "report.json").read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(report, dict):
        return None
    for name in report_files(report):
        if not (outdir / name).is_file():
            return None
    return report


def report_files(report: dict) -> list[str]:
    """Every file a report.json says its folder holds (itself excluded)."""
    at = report.get("atlases") or {}
    names = [*(at.get("files") or []), *(at.get("hdr_files") or []),
             *(report.get("outputs") or [])]
    return list(dict.fromkeys(str(n) for n in names))


# ---------------------------------------------------------------- calling the pipeline
ProgressFn = Callable[[str, int, int], None]


def run_bake(scene: str | os.PathLike, outdir: str | os.PathLike, opts,
             extra_report: dict | None = None, page_baker=None,
             progress: ProgressFn | None = None) -> dict:
    """:func:`gpubake.pipeline.bake` with the hooks batch/service/Dask use.

    page_baker: a callable ``(page, size, FaceData, first_face) -> BakedPage``; if
    it has ``prepare(scene, layout)``, that is called before the pages of each
    layout are baked (limits, submitting pages to a cluster). progress:
    ``(stage, done, total)`` instead of the stderr bars.
    """
    from . import pipeline

    return pipeline.bake(scene, outdir, opts, extra_report=extra_report,
                         page_baker=page_baker, progress=progress)


# ---------------------------------------------------------------- jobs
@dataclass
class BatchEntry:
    scene: Path
    output: Path
    overrides: dict[str, Any] = field(default_factory=dict)


def load_jobs(jobs: str | os.PathLike, out_root: str | os.PathLike | None) -> list[BatchEntry]:
    """Entries of a folder of scenes or a JSON/CSV manifest (see module docstring)."""
    jobs = Path(jobs)
    if jobs.is_dir():
        if out_root is None:
            raise OptionError("batch over a folder needs -o OUTROOT (one subfolder per scene)")
        scenes = sorted(p for p in jobs.iterdir() if p.is_file()
                        and p.suffix.lower() in SCENE_SUFFIXES)
        if not scenes:
            raise OptionError(f"{jobs}: no .glb or .gltf scenes in this folder")
        return _unique([BatchEntry(p, Path(out_root) / p.stem) for p in scenes], jobs)
    if not jobs.is_file():
        raise OptionError(f"{jobs}: no such folder or manifest")
    base = jobs.parent
    root = Path(out_root) if out_root is not None else base
    suffix = jobs.suffix.lower()
    if suffix == ".json":
        try:
            doc = json.loads(jobs.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise OptionError(f"{jobs}: not a JSON manifest: {exc}") from None
        defaults: dict = {}
        if isinstance(doc, dict):
            defaults = doc.get("defaults") or {}
            doc = doc.get("scenes")
        if not isinstance(doc, list) or not isinstance(defaults, dict):
            raise OptionError(f"{jobs}: expected a list of scenes or "
                              '{"defaults": {...}, "scenes": [...]}')
        rows = []
        for i, item in enumerate(doc):
            if isinstance(item, str):
                item = {"scene": item}
            if not isinstance(item, dict) or not isinstance(item.get("scene"), str):
                raise OptionError(f"{jobs}: entry {i}: needs a \"scene\" path")
            opts = item.get("options") or {}
            if not isinstance(opts, dict):
                raise OptionError(f"{jobs}: entry {i}: \"options\" must be an object")
            rows.append((item["scene"], item.get("output"), {**defaults, **opts}))
    elif suffix == ".csv":
        rows = []
        try:
            with open(jobs, newline="") as f:
                reader = csv.DictReader(f)
                if not reader.fieldnames or "scene" not in [
                        c.strip() for c in reader.fieldnames]:
                    raise OptionError(f"{jobs}: the CSV header needs a 'scene' column")
                for i, row in enumerate(reader):
                    row = {(k or "").strip(): (v or "").strip() for k, v in row.items()
                           if k is not None}
                    if not row.get("scene"):
                        continue
                    opts: dict[str, Any] = {}
                    if row.get("options"):
                        try:
                            opts = json.loads(row["options"])
                        except json.JSONDecodeError as exc:
                            raise OptionError(f"{jobs}: row {i + 2}: options: {exc}") from None
                    for k, v in row.items():
                        if k not in ("scene", "output", "options") and v != "":
                            opts[k] = v
                    rows.append((row["scene"], row.get("output") or None, opts))
        except (OSError, UnicodeDecodeError, csv.Error) as exc:
            raise OptionError(f"{jobs}: not a CSV manifest: {exc}") from None
    else:
        raise OptionError(f"{jobs}: a manifest must be .json or .csv")
    out = []
    for scene, output, opts in rows:
        table = opts.get("false_color")
        if isinstance(table, str) and table and table != "generated" and not Path(
                table).is_absolute():
            opts = {**opts, "false_color": str(base / table)}  # relative to the manifest
        sp = Path(scene) if Path(scene).is_absolute() else base / scene
        if output:
            op = Path(output) if Path(output).is_absolute() else base / output
        else:
            op = root / sp.stem
        out.append(BatchEntry(sp, op, opts))
    if not out:
        raise OptionError(f"{jobs}: the manifest lists no scenes")
    return _unique(out, jobs)


def _unique(entries: list[BatchEntry], jobs: Path) -> list[BatchEntry]:
    seen: dict[Path, Path] = {}
    for e in entries:
        key = e.output.resolve()
        if key in seen:
            raise OptionError(f"{jobs}: {seen[key]} and {e.scene} both write {e.output}")
        seen[key] = e.scene
    return entries


# ---------------------------------------------------------------- progress display
class BatchDisplay:
    """One line per scene plus an overall bar (redrawn in place on a terminal)."""

    def __init__(self, total: int, stream: TextIO | None = None, quiet: bool = False) -> None:
        self.total = total
        self.stream = stream or sys.stderr
        self.quiet = quiet
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.done = 0
        self.t0 = time.perf_counter()
        self.width = 30

    def _bar(self, extra: str = "") -> str:
        fill = int(self.width * self.done / max(self.total, 1))
        return (f"[{'#' * fill}{'.' * (self.width - fill)}] {self.done}/{self.total} "
                f"{time.perf_counter() - self.t0:6.1f} s {extra}")

    def stage(self, name: str, stage: str, done: int, total: int) -> None:
        if self.quiet or not self.tty:
            return
        self.stream.write(f"\r\033[K{self._bar(f'{name}: {stage} {done}/{total}')}")
        self.stream.flush()

    def scene(self, row: dict) -> None:
        self.done += 1
        if self.quiet:
            return
        n = len(str(self.total))
        line = (f"[{self.done:>{n}}/{self.total}] {row['status']:<7} {row['scene']}  "
                f"{_row_detail(row)}")
        if self.tty:
            self.stream.write(f"\r\033[K{line}\n{self._bar()}")
            if self.done == self.total:
                self.stream.write("\n")
        else:
            self.stream.write(line + "\n")
        self.stream.flush()


def _row_detail(row: dict) -> str:
    if row["status"] == "failed":
        return f"(exit {row.get('exit_code')}) {row.get('error', '')}"
    if row["status"] == "skipped":
        return "unchanged"
    t = row.get("timings_s") or {}
    return f"{row.get('pages', '?')} page(s), {t.get('total', 0):.2f} s"


def summary_table(rows: list[dict]) -> str:
    """The end-of-batch table: scene, status, pages, seconds, output or error."""
    head = ("scene", "status", "pages", "time s", "output / error")
    body = []
    for r in rows:
        t = (r.get("timings_s") or {}).get("total")
        detail = r.get("output", "") if r["status"] != "failed" else (
            f"exit {r.get('exit_code')}: {r.get('error', '')}")
        body.append((r["scene"], r["status"], "" if r.get("pages") is None else str(r["pages"]),
                     "" if t is None else f"{t:.2f}", detail))
    widths = [max(len(h), *(len(b[i]) for b in body)) if body else len(h)
              for i, h in enumerate(head)]
    widths[-1] = min(widths[-1], 100)

    def fmt(cells):
        return "  ".join(str(c)[:w].ljust(w) for c, w in zip(cells, widths)).rstrip()

    counts: dict[str, int] = {}
    for r in rows:
        counts[r["status"]] = counts.get(r["status"], 0) + 1
    lines = [fmt(head), fmt(["-" * w for w in widths]), *(fmt(b) for b in body),
             ", ".join(f"{v} {k}" for k, v in sorted(counts.items())) or "no scenes"]
    return "\n".join(lines)


# ---------------------------------------------------------------- running a batch
def _write_json_atomic(path: Path, doc: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.parent / f".{path.name}.tmp-{os.getpid()}"
    tmp.write_text(json.dumps(doc, indent=2, default=str))
    os.replace(tmp, path)


def _error_message(exc: BaseException) -> tuple[str, int]:
    if isinstance(exc, GpubakeError):
        return str(exc), exc.exit_code
    return f"internal error: {type(exc).__name__}: {exc}", 1


def plan(entries: list[BatchEntry], base_opts, force: bool) -> list[dict]:
    """Per entry: options, input hash and whether the existing output is current."""
    out = []
    for e in entries:
        item: dict[str, Any] = {"entry": e, "scene": str(e.scene), "output": str(e.output)}
        try:
            opts = apply_overrides(base_opts, e.overrides)
            item["opts"] = opts
            key, files = input_hash(e.scene, opts)
            item["input_hash"], item["input_files"] = key, files
            prev = None if force else read_complete_report(e.output)
            item["skip"] = bool(prev and prev.get("input_hash") == key)
            if item["skip"]:
                item["previous"] = prev
        except GpubakeError as exc:
            item["error"], item["exit_code"] = _error_message(exc)
        out.append(item)
    return out


def _row(item: dict, status: str, **extra) -> dict:
    row = {"scene": item["scene"], "output": item["output"], "status": status,
           "input_hash": item.get("input_hash")}
    row.update(extra)
    return row


def _ok_row(item: dict, report: dict) -> dict:
    at = report.get("atlases") or {}
    return _row(item, "ok", pages=at.get("count"), outputs=report.get("outputs"),
                renderer=report.get("renderer"), timings_s=report.get("timings_s"))


def run_batch(entries: list[BatchEntry], base_opts, *, force: bool = False,
              report_path: str | os.PathLike, dask: str | None = None,
              stream: TextIO | None = None, quiet: bool = False) -> dict:
    """Bake every entry (locally, or on a Dask cluster), write ``report_path`` (batch.json)."""
    report_path = Path(report_path)
    t0 = time.time()
    items = plan(entries, base_opts, force)
    display = BatchDisplay(len(items), stream, quiet)
    rows: list[dict | None] = [None] * len(items)
    doc = {"gpubake_version": __version__, "started": t0, "finished": None,
           "executor": f"dask {dask}" if dask else "local", "force": force,
           "options": options_for_hash(base_opts), "scenes": rows, "counts": {}}

    def record(i: int, row: dict) -> None:
        rows[i] = row
        display.scene(row)
        doc["counts"] = _counts([r for r in rows if r])
        _write_json_atomic(report_path, {**doc, "scenes": [r for r in rows if r]})

    def settled(i: int, item: dict) -> bool:
        if "error" in item:
            record(i, _row(item, "failed", error=item["error"], exit_code=item["exit_code"]))
        elif item["skip"]:
            prev = item["previous"]
            record(i, _row(item, "skipped", pages=(prev.get("atlases") or {}).get("count"),
                           outputs=prev.get("outputs"), renderer=prev.get("renderer")))
        else:
            return False
        return True

    if dask:
        from .distributed import bake_batch_dask

        todo = [i for i, item in enumerate(items) if not settled(i, item)]
        for i, result in bake_batch_dask(dask, [items[i] for i in todo], todo):
            record(i, _result_row(items[i], result))
    else:
        for i, item in enumerate(items):
            if not settled(i, item):
                record(i, _result_row(item, _bake_local(item, display)))
    doc["finished"] = time.time()
    doc["scenes"] = rows
    doc["counts"] = _counts(rows)
    doc["wall_s"] = doc["finished"] - t0
    _write_json_atomic(report_path, doc)
    return doc


def _counts(rows: list[dict]) -> dict:
    c = {"ok": 0, "skipped": 0, "failed": 0}
    for r in rows:
        c[r["status"]] = c.get(r["status"], 0) + 1
    return c


def batch_extra_report(item: dict) -> dict:
    return {"input_hash": item["input_hash"], "input_files": item["input_files"]}


def _bake_local(item: dict, display: BatchDisplay) -> dict:
    name = Path(item["scene"]).name
    opts = replace(item["opts"], quiet=True)
    t = time.perf_counter()
    try:
        report = run_bake(item["scene"], item["output"], opts,
                          extra_report=batch_extra_report(item),
                          progress=lambda s, d, n: display.stage(name, s, d, n))
        return {"report": report}
    except Exception as exc:  # noqa: BLE001 - one bad scene fails only itself
        msg, code = _error_message(exc)
        return {"error": msg, "exit_code": code, "wall_s": time.perf_counter() - t}


def _result_row(item: dict, result: dict) -> dict:
    if "report" in result:
        return _ok_row(item, result["report"])
    return _row(item, "failed", error=result["error"], exit_code=result["exit_code"],
                timings_s={"total": result.get("wall_s", 0.0)})


__all__ = ["BatchEntry", "Preflight", "apply_overrides", "input_hash", "load_jobs",
           "options_for_hash", "plan", "preflight", "read_complete_report", "report_files",
           "run_bake", "run_batch", "summary_table"]
