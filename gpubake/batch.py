"""``gpubake batch``: many scenes, one line each, skip what doesn't need doing.

JOBS is a folder of ``.glb``/``.gltf`` scenes or a manifest:

* JSON: ``[{"scene": "a.glb", "output": "out/a", "options": {...}}, ...]`` or
  ``{"defaults": {...}, "scenes": [...]}``; ``output`` is optional (default:
  ``OUTROOT/<scene stem>``), relative paths are relative to the manifest.
* CSV: a header with ``scene`` and optionally ``output``, ``options`` (a JSON
  object) and one column per option (``atlas_size``, ``texel_size``, ``format``...);
  empty cells keep the default.

Option names are those of :data:`gpubake.options.SPECS` (the ``bake`` flags with
underscores), checked by :func:`gpubake.options.build_options` when the batch is
planned: a bad row fails alone, before any scene is baked.

Every scene's ``report.json`` carries an ``input_hash``: SHA-256 over the
gpubake version, the output-relevant options and the content of the scene
file and every file it references (buffers, images). A re-run skips a scene
whose output is complete and whose hash is unchanged; ``--force`` rebakes.
One bad scene fails only itself; ``batch.json`` (per-scene status, error,
exit code, timings) is rewritten atomically after every scene.

The scenes are baked by an *executor* the caller hands in: :class:`LocalExecutor`
here, :class:`gpubake.distributed.DaskSceneExecutor` on a cluster.
"""

from __future__ import annotations

import csv
import hashlib
import json
import os
import sys
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Protocol, TextIO

from . import __version__
from .errors import GpubakeError, OptionError
from .exchange.preflight import preflight
from .options import OUTPUT_OPTIONS, BakeOptions, build_options, input_paths, merge_values
from .outdir import (
    check_folder,
    check_parents,
    check_target,
    contains,
    input_locations,
    read_complete_report,
    resolve_target,
    sha256_file,
    sweep,
    write_json_atomic,
)
from .stages import ProgressFn

SCENE_SUFFIXES = (".glb", ".gltf")


# ---------------------------------------------------------------- options and hashes


def input_hash(scene: str | os.PathLike, opts: BakeOptions) -> tuple[str, list[dict]]:
    """(hex SHA-256 key, [{"file", "sha256", "bytes"}]) of a scene's inputs + options."""
    pf = preflight(scene, strict=False)
    base = Path(scene).parent.resolve()
    items = []
    for f in pf.files:
        items.append({"file": os.path.relpath(f, base).replace(os.sep, "/"),
                      "sha256": sha256_file(f), "bytes": f.stat().st_size})
    table = opts.false_color
    if table and table != "generated" and Path(table).is_file():  # the table's content counts
        items.append({"file": f"false_color:{Path(table).name}",
                      "sha256": sha256_file(Path(table)), "bytes": Path(table).stat().st_size})
    h = hashlib.sha256()
    h.update(json.dumps({"gpubake": __version__, "options": opts.output_dict(),
                         "inputs": [[i["file"], i["sha256"]] for i in items],
                         "problems": pf.problems}, sort_keys=True, default=str).encode())
    return h.hexdigest(), items


def batch_extra_report(item: dict) -> dict:
    """What a batch adds to each scene's report.json (the skip test reads it back)."""
    return {"input_hash": item["input_hash"], "input_files": item["input_files"]}


# ---------------------------------------------------------------- jobs
@dataclass
class BatchEntry:
    scene: Path
    output: Path
    overrides: dict[str, Any] = field(default_factory=dict)


def load_jobs(jobs: str | os.PathLike, out_root: str | os.PathLike | None) -> list[BatchEntry]:
    """Entries of a folder of scenes or a JSON/CSV manifest (see module docstring)."""
    jobs = Path(jobs)
    if out_root is not None:
        check_folder(out_root, f"-o {out_root}", " (OUTROOT holds one output folder per scene)")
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
            if item.get("output") is not None and not isinstance(item["output"], str):
                raise OptionError(f"{jobs}: entry {i}: \"output\" must be a folder path (a "
                                  f"string), got {type(item['output']).__name__}")
            opts = item.get("options") or {}
            if not isinstance(opts, dict):
                raise OptionError(f"{jobs}: entry {i}: \"options\" must be an object")
            try:
                merged = merge_values(defaults, opts)
            except OptionError as exc:
                raise OptionError(f"{jobs}: entry {i}: {exc}") from None
            rows.append((item["scene"], item.get("output"), merged))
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
                    cols = {k: v for k, v in row.items()
                            if k not in ("scene", "output", "options") and v != ""}
                    try:
                        opts = merge_values(opts, cols)  # a column over the options cell
                    except OptionError as exc:
                        raise OptionError(f"{jobs}: row {i + 2}: {exc}") from None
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
    """The entries, refused (exit 2) when two write the same folder, one's output folder
    lies inside another's (each bake replaces its folder as a whole), or an output folder
    would contain a scene of the batch."""
    seen: dict[Path, BatchEntry] = {}
    for e in entries:
        key = resolve_target(e.output)
        if key in seen:
            raise OptionError(f"{jobs}: {seen[key].scene} and {e.scene} both write {e.output}")
        seen[key] = e

    def enclosing(path: Path) -> BatchEntry | None:
        for folder in (path, *path.parents):
            if folder in seen:
                return seen[folder]
        return None

    for key, e in seen.items():
        outer = enclosing(key.parent)
        if outer is not None:
            raise OptionError(f"{jobs}: the output {e.output} of {e.scene} lies inside the "
                              f"output {outer.output} of {outer.scene}, which its bake replaces "
                              "as a whole; give every scene a folder of its own")
    for e in entries:
        for loc in input_locations(e.scene):
            outer = enclosing(loc)
            if outer is not None:
                raise OptionError(f"{jobs}: the output {outer.output} of {outer.scene} would "
                                  f"contain the scene {e.scene}; choose output folders that "
                                  "hold no input")
    return entries


def _is_batch_report(path: Path) -> bool:
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        return False
    return (isinstance(doc, dict) and "gpubake_version" in doc
            and isinstance(doc.get("scenes"), list) and "executor" in doc)


def check_report_path(path: str | os.PathLike, entries: list[BatchEntry], *,
                      overwrite: bool = False,
                      protect: Iterable[str | os.PathLike] = ()) -> Path:
    """Refuse (exit 2) a batch report path that would replace a file gpubake did not
    write -- anything but a previous batch report; with ``overwrite`` a user's file, but
    never an input: a scene, a file it references, the manifest (``protect``) -- or that
    lies inside an output folder; returns it absolute."""
    p = Path(os.path.abspath(os.fspath(path)))
    hint = "name another file with --report"
    if p.is_symlink() or (p.exists() and not p.is_file()):
        raise OptionError(f"batch report {path}: is not a plain file; {hint}")
    check_parents(p, f"batch report {path}")
    here = input_locations(p)
    for f in [*protect, *(e.scene for e in entries)]:
        if here & input_locations(f):
            raise OptionError(f"batch report {path}: is {f}, an input of this batch; {hint} "
                              "(--overwrite does not change this)")
    if p.exists() and not overwrite and not _is_batch_report(p):
        raise OptionError(f"batch report {path}: the file exists and is not a gpubake batch "
                          f"report; refusing to replace it ({hint}, or pass --overwrite)")
    for e in entries:
        out = resolve_target(e.output)
        if any(contains(out, loc) for loc in here):
            raise OptionError(f"batch report {path}: lies inside the output {e.output} of "
                              f"{e.scene}, which its bake replaces; {hint}")
    return p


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
            if row["status"] == "failed":  # -q keeps the errors, as a single bake does
                self.stream.write(f"gpubake: error: {row['scene']}: {_row_detail(row)}\n")
                self.stream.flush()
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
def _error_message(exc: BaseException) -> tuple[str, int]:
    if isinstance(exc, GpubakeError):
        return str(exc), exc.exit_code
    return f"internal error: {type(exc).__name__}: {exc}", 1


def plan(entries: list[BatchEntry], base_opts: BakeOptions, force: bool,
         overwrite: bool = False, manifest: str | os.PathLike | None = None) -> list[dict]:
    """Per entry: options, input hash and whether the existing output is current.

    Leftovers of killed bakes beside every output are swept here, also for scenes that
    are skipped; an output folder that would lose a user's file fails its scene -- one
    holding an input of any scene of the batch (or the manifest) too, even with
    ``overwrite``."""
    out = []
    for e in entries:
        item: dict[str, Any] = {"entry": e, "scene": str(e.scene), "output": str(e.output)}
        try:
            sweep(e.output)
            opts = build_options(e.overrides, base=base_opts, allow=OUTPUT_OPTIONS)
            item["opts"] = opts
            key, files = input_hash(e.scene, opts)
            item["input_hash"], item["input_files"] = key, files
            item["extra_report"] = batch_extra_report(item)
            base = Path(e.scene).parent.resolve()
            # the scene's files (as the input hash names them), the table, viewer assets
            item["protect"] = [*(str(base / f["file"]) for f in files
                                 if not f["file"].startswith("false_color:")),
                               *input_paths(opts)]
        except GpubakeError as exc:
            item["error"], item["exit_code"] = _error_message(exc)
        out.append(item)
    # every folder holding an input of the batch, and the input (a row's output must
    # contain none: its bake replaces the folder, --overwrite or not)
    holders: dict[Path, str] = {}
    for f in [*([manifest] if manifest is not None else []),
              *(f for item in out for f in item.get("protect", ()))]:
        for loc in input_locations(f):
            for folder in (loc, *loc.parents):
                holders.setdefault(folder, str(f))
    for item in out:
        if "error" in item:
            continue
        e = item["entry"]
        try:
            held = holders.get(resolve_target(e.output))
            if held is not None:
                raise OptionError(f"output {e.output}: the output folder would contain {held}, "
                                  "an input of this batch; choose a folder that holds no "
                                  "input files (--overwrite does not change this)")
            check_target(e.output, overwrite=overwrite, flag="output",
                         protect=item["protect"])
            prev = None if force else read_complete_report(e.output)
            item["skip"] = bool(prev and prev.get("input_hash") == item["input_hash"])
            if item["skip"]:
                item["previous"] = prev
        except GpubakeError as exc:
            item["error"], item["exit_code"] = _error_message(exc)
    return out


class Executor(Protocol):
    """Bakes planned batch items; yields ``(index, {"report": ...} | {"error", "exit_code",
    "wall_s"})`` in any order."""

    name: str

    def run(self, items: list[tuple[int, dict]], stage: ProgressFn | None, *,
            overwrite: bool = False) -> Iterator[tuple[int, dict]]: ...

    def close(self) -> None: ...


class LocalExecutor:
    """Bakes the scenes one after another in this process."""

    name = "local"

    def run(self, items, stage=None, *, overwrite=False):
        for i, item in items:
            yield i, self._bake(item, stage, overwrite)

    def _bake(self, item: dict, stage, overwrite: bool) -> dict:
        from .pipeline import bake

        name = Path(item["scene"]).name
        opts = replace(item["opts"], quiet=True)
        t = time.perf_counter()
        try:
            report = bake(item["scene"], item["output"], opts, overwrite=overwrite,
                          extra_report=item["extra_report"],
                          progress=(lambda s, d, n: stage(name, s, d, n)) if stage else None)
            return {"report": report}
        except Exception as exc:  # noqa: BLE001 - one bad scene fails only itself
            msg, code = _error_message(exc)
            return {"error": msg, "exit_code": code, "wall_s": time.perf_counter() - t}

    def close(self) -> None:
        pass


def _row(item: dict, status: str, **extra) -> dict:
    row = {"scene": item["scene"], "output": item["output"], "status": status,
           "input_hash": item.get("input_hash")}
    row.update(extra)
    return row


def _ok_row(item: dict, report: dict) -> dict:
    at = report.get("atlases") or {}
    return _row(item, "ok", pages=at.get("count"), outputs=report.get("outputs"),
                renderer=report.get("renderer"), timings_s=report.get("timings_s"))


def run_batch(entries: list[BatchEntry], base_opts: BakeOptions, *, force: bool = False,
              report_path: str | os.PathLike, executor: Executor | None = None,
              stream: TextIO | None = None, quiet: bool = False,
              overwrite: bool = False, manifest: str | os.PathLike | None = None) -> dict:
    """Bake every entry with ``executor`` (default: :class:`LocalExecutor`) and write
    ``report_path`` (batch.json) after every scene (checked first:
    :func:`check_report_path`; ``manifest``: the jobs file, an input too)."""
    executor = executor or LocalExecutor()
    t0 = time.time()
    items = plan(entries, base_opts, force, overwrite, manifest)
    inputs = [manifest] if manifest is not None else []
    for item in items:
        inputs += item.get("protect", [])
    report_path = check_report_path(report_path, entries, overwrite=overwrite,
                                    protect=inputs)
    display = BatchDisplay(len(items), stream, quiet)
    rows: list[dict | None] = [None] * len(items)
    doc = {"gpubake_version": __version__, "started": t0, "finished": None,
           "executor": executor.name, "force": force,
           "options": base_opts.output_dict(), "scenes": rows, "counts": {}}

    def record(i: int, row: dict) -> None:
        rows[i] = row
        display.scene(row)
        doc["counts"] = _counts([r for r in rows if r])
        write_json_atomic(report_path, {**doc, "scenes": [r for r in rows if r]})

    todo = []
    for i, item in enumerate(items):
        if "error" in item:
            record(i, _row(item, "failed", error=item["error"], exit_code=item["exit_code"]))
        elif item["skip"]:
            prev = item["previous"]
            record(i, _row(item, "skipped", pages=(prev.get("atlases") or {}).get("count"),
                           outputs=prev.get("outputs"), renderer=prev.get("renderer")))
        else:
            todo.append((i, item))
    for i, result in executor.run(todo, display.stage, overwrite=overwrite):
        record(i, _result_row(items[i], result))
    doc["finished"] = time.time()
    doc["scenes"] = rows
    doc["counts"] = _counts([r for r in rows if r])
    doc["wall_s"] = doc["finished"] - t0
    write_json_atomic(report_path, doc)
    return doc


def _counts(rows: list[dict]) -> dict:
    c = {"ok": 0, "skipped": 0, "failed": 0}
    for r in rows:
        c[r["status"]] = c.get(r["status"], 0) + 1
    return c


def _result_row(item: dict, result: dict) -> dict:
    if "report" in result:
        return _ok_row(item, result["report"])
    return _row(item, "failed", error=result["error"], exit_code=result["exit_code"],
                timings_s={"total": result.get("wall_s", 0.0)})


__all__ = ["BatchEntry", "Executor", "LocalExecutor", "check_report_path", "input_hash",
           "load_jobs",
           "plan", "run_batch", "summary_table"]
