"""Output folders and files: the one place gpubake writes where a user looks.

Rules (README, "Output folder"):

* ``-o DIR`` may replace a folder only when it is empty or holds a previous gpubake
  output (its ``report.json`` lists every file in it); anything else is refused
  naming the first foreign entry, unless ``overwrite`` is given.
* Never, even with ``overwrite``: a folder that contains the input scene or a file
  it references (or another protected path), the current folder or one above it, a
  mount point, or a path that is a file.
* A bake writes into ``.NAME.partial-PID-TAG`` beside the output and swaps it into place
  when complete (one atomic step where the kernel can exchange two folders); a
  failure or Ctrl-C removes it and leaves the previous output as it was.
  Leftovers of dead processes are swept when a staging folder is made (and by
  ``batch`` for every scene, skipped ones too).
* Single files (``batch.json``, a service's zip, exporters' files) are written under
  a temporary name in the same folder and renamed: :func:`atomic_file`.
* An OS error while writing (no space left, permission denied, read-only file
  system) becomes :class:`~gpubake.errors.OutputWriteError` naming the path.

This module depends on nothing else in gpubake but :mod:`gpubake.errors`.
"""

from __future__ import annotations

import collections
import contextlib
import ctypes
import errno
import glob
import gzip as _gzip
import hashlib
import json
import os
import secrets
import shutil
import tempfile
import threading
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import IO, Any

from .errors import OptionError, OutputWriteError

REPORT = "report.json"
#: the false-colour legend a bake writes beside the atlases (listed by the report as
#: ``atlases.legend``; reports of earlier versions name it only through their options)
LEGEND = "legend.png"


# ---------------------------------------------------------------- errors
#: errno values that mean "the output cannot be written here" (exit 8)
WRITE_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EACCES, errno.EPERM, errno.EROFS})


def write_error(exc: OSError, path: str | os.PathLike | None = None) -> OutputWriteError:
    """The user-facing error of an OS error while writing ``path``."""
    where = exc.filename if exc.filename else path
    where = f" writing {where}" if where else ""
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        what = "no space left on the device"
    elif exc.errno in (errno.EACCES, errno.EPERM):
        what = "permission denied"
    elif exc.errno == errno.EROFS:
        what = "read-only file system"
    else:
        what = exc.strerror or str(exc)
    return OutputWriteError(f"{what}{where}")


@contextlib.contextmanager
def writing(path: str | os.PathLike | None = None) -> Iterator[None]:
    """Turn OS errors raised inside the block into :class:`OutputWriteError`."""
    try:
        yield
    except OutputWriteError:
        raise
    except OSError as exc:
        raise write_error(exc, path) from None


# ---------------------------------------------------------------- single files
def current_umask() -> int:
    """The process umask, read without changing it where Linux shows it (/proc), else by
    the set-and-restore of ``os.umask``."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    old = os.umask(0o022)
    os.umask(old)
    return old


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, *, mode: int | None = None) -> Iterator[str]:
    """A temporary path beside ``path`` (same extension: writers that choose the format by
    it, such as OpenImageIO, still work) that is renamed to ``path`` when the block
    succeeds and removed otherwise. The one atomic writer: every file gpubake writes
    where a user looks goes through it.

    mode: the file's permissions; None (default) is what ``open()`` would give,
    0o666 less the process umask (0644 under the usual 022, 0600 under the service's 077).
    """
    if mode is None:
        mode = 0o666 & ~current_umask()
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    root, ext = os.path.splitext(os.path.basename(path))
    with writing(path):
        os.makedirs(folder, exist_ok=True)
        # a short, bounded prefix: a name near the file system's 255 bytes must not fail
        # for its temporary file's longer one
        fd, tmp = tempfile.mkstemp(prefix=f".{_short(root)}.", suffix=f".tmp{ext[:16]}",
                                   dir=folder)
        os.close(fd)
    try:
        with writing(path):
            yield tmp
            os.chmod(tmp, mode)
            os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


@contextlib.contextmanager
def atomic_file(path: str | os.PathLike, *, gzip: bool = False, mode: int | None = None
                ) -> Iterator[IO[bytes]]:
    """Binary file object writing ``path`` through :func:`atomic_path`.

    gzip: compress (no name, mtime 0: reproducible bytes). mode: the file's permissions.
    """
    with atomic_path(path, mode=mode) as tmp, writing(path), open(tmp, "wb") as raw:
        if gzip:
            with _gzip.GzipFile(filename="", mode="wb", fileobj=raw, compresslevel=6,
                                mtime=0) as gz:
                yield gz  # type: ignore[misc]
        else:
            yield raw


def write_bytes_atomic(path: str | os.PathLike, data: bytes, mode: int | None = None) -> None:
    with atomic_file(path, mode=mode) as f:
        f.write(data)


def sha256_file(path: str | os.PathLike) -> str:
    """Hex SHA-256 of a file's bytes, read in 1 MiB chunks (the digests batch skips and
    ``illuminate``'s rewrite check compare)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def json_bytes(doc: Any) -> bytes:
    """Strict JSON (non-finite floats as null, NumPy scalars and arrays as numbers)."""
    return json.dumps(_finite(doc), indent=2, default=_json_default, allow_nan=False).encode()


def write_json_atomic(path: str | os.PathLike, doc: Any, mode: int | None = None) -> None:
    write_bytes_atomic(path, json_bytes(doc), mode=mode)


def _finite(o: Any) -> Any:
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_finite(v) for v in o]
    if isinstance(o, float) or type(o).__name__ in ("float32", "float64", "float16"):
        f = float(o)
        return f if f == f and f not in (float("inf"), float("-inf")) else None
    return o


def _json_default(o: Any) -> Any:
    if hasattr(o, "tolist"):  # NumPy scalars and arrays
        return _finite(o.tolist())
    if isinstance(o, os.PathLike):
        return os.fspath(o)
    raise TypeError(f"not JSON-serialisable: {type(o).__name__}")


# ---------------------------------------------------------------- what a folder holds
def read_report(outdir: str | os.PathLike) -> dict | None:
    """The folder's report.json if it is a gpubake report (else None)."""
    try:
        report = json.loads((Path(outdir) / REPORT).read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        return None
    if not isinstance(report, dict) or "gpubake_version" not in report:
        return None
    return report


def report_files(report: dict) -> list[str]:
    """Every file a report.json says its folder holds (itself excluded)."""
    at = report.get("atlases") or {}
    names = [*(at.get("files") or []), *(at.get("hdr_files") or []),
             *(report.get("outputs") or [])]
    opts = report.get("options")
    if at.get("legend") or (isinstance(opts, dict) and opts.get("false_color")):
        names.append(at.get("legend") or LEGEND)
    return list(dict.fromkeys(str(n) for n in names))


def read_complete_report(outdir: str | os.PathLike) -> dict | None:
    """The output's report.json if the folder is complete (every file it lists present)."""
    report = read_report(outdir)
    if report is None:
        return None
    for name in report_files(report):
        if not (Path(outdir) / name).is_file():
            return None
    return report


def foreign_entries(outdir: Path) -> list[str]:
    """Entries of ``outdir`` that a gpubake output did not write (sorted)."""
    try:
        names = sorted(os.listdir(outdir))
    except FileNotFoundError:
        return []
    if not names:
        return []
    report = read_report(outdir)
    if report is None:
        return names
    own = set(report_files(report)) | {REPORT}
    return [n for n in names if n not in own or not (outdir / n).is_file()
            or (outdir / n).is_symlink()]


# ---------------------------------------------------------------- checking a target
def contains(folder: Path, path: Path) -> bool:
    """Whether ``path`` is ``folder`` or inside it (both absolute, as given)."""
    return path == folder or folder in path.parents


def input_locations(f: str | os.PathLike) -> set[Path]:
    """Where an input lives as far as replacing a folder is concerned: the path as given
    (a symbolic link in the output folder is removed with it), with its folders'
    links followed, and its target."""
    ab = Path(os.path.abspath(os.fspath(f)))
    return {ab, Path(os.path.realpath(ab.parent)) / ab.name, Path(os.path.realpath(ab))}


def check_folder(path: str | os.PathLike, label: str, why: str = "") -> None:
    """Refuse (exit 2) a folder path that is a file or lies below one (the nearest
    existing folder above it is a file). label: how the message names the path
    (``-o out``); why: appended to the message when the path itself is a file."""
    p = Path(os.path.abspath(os.fspath(path)))
    if p.exists() and not p.is_dir():
        raise OptionError(f"{label}: is a file, not a folder{why}")
    check_parents(p, label)


def check_parents(path: str | os.PathLike, label: str) -> None:
    """Refuse (exit 2) a path that cannot be made: the nearest existing folder above it
    is a file. label: how the message names the path (``-o out``)."""
    for up in Path(os.path.abspath(os.fspath(path))).parents:
        if up.exists():
            if not up.is_dir():
                raise OptionError(f"{label}: {up} is a file, not a folder")
            return


def resolve_target(outdir: str | os.PathLike) -> Path:
    """The absolute output path (a symlink to a folder is followed: the link stays)."""
    p = Path(os.path.abspath(os.fspath(outdir)))
    if p.is_symlink() and p.is_dir():
        return p.resolve()
    return Path(os.path.realpath(p.parent)) / p.name if p.name else p


def check_target(outdir: str | os.PathLike, *, overwrite: bool = False,
                 protect: Iterable[str | os.PathLike] = (), flag: str = "-o",
                 overwrite_flag: str = "--overwrite") -> Path:
    """Refuse an output path that would lose a user's file; returns the resolved path.

    protect: files the output folder must never contain (the input scene and every file
    it references, a false-colour table). flag, overwrite_flag: how the caller's front
    end names the output and the overwrite switch in messages (``outdir`` and
    ``overwrite=True`` for the Python API). Raises :class:`OptionError` (exit 2).
    """
    target = resolve_target(outdir)
    shown = os.fspath(outdir)
    check_folder(target, f"{flag} {shown}",
                 "; gpubake writes a folder of files (choose a new folder name)")
    if target.parent == target:
        raise OptionError(f"{flag} {shown}: refusing to replace the root folder")
    cwd = Path.cwd().resolve()
    if contains(target, cwd):
        example = f", e.g. {flag} out" if flag.startswith("-") else ""
        raise OptionError(f"{flag} {shown}: refusing to replace the current folder or one "
                          f"above it; choose a new folder{example}")
    home = Path.home().resolve() if os.environ.get("HOME") else None
    if home is not None and contains(target, home):
        raise OptionError(f"{flag} {shown}: refusing to replace your home folder or one "
                          "above it")
    for f in protect:
        if any(contains(target, fp) for fp in input_locations(f)):
            raise OptionError(f"{flag} {shown}: the output folder would contain {f}, an input "
                              "of this bake; choose a folder that holds no input files "
                              f"({overwrite_flag} does not change this)")
    if target.is_dir():
        if os.path.ismount(target):
            raise OptionError(f"{flag} {shown}: is a mount point; gpubake replaces its output "
                              "folder as a whole, so give a folder inside it")
        foreign = foreign_entries(target)
        if foreign and not overwrite:
            more = f" and {len(foreign) - 1} more" if len(foreign) > 1 else ""
            raise OptionError(
                f"{flag} {shown}: the folder holds files gpubake did not write (first: "
                f"{foreign[0]}{more}); gpubake replaces only an empty folder or a previous "
                f"gpubake output. Choose another folder, or pass {overwrite_flag} to replace "
                "it")
    return target


# ---------------------------------------------------------------- staging
def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _short(name: str, limit: int = 64) -> str:
    """``name`` as part of a temporary name: itself when short, else its start and a hash
    of the whole (the same for the same name: :func:`sweep` finds a bake's leftovers)."""
    raw = os.fsencode(name)
    if len(raw) <= limit:
        return name
    digest = hashlib.sha1(raw).hexdigest()[:10]
    return os.fsdecode(raw[:limit // 2]).encode("utf-8", "surrogateescape").decode(
        "utf-8", "ignore") + "~" + digest


def _owner_pid(name: str, outdir_name: str, kind: str) -> int | None:
    """The process id in a ``.NAME.KIND-PID-TAG`` (or older ``.NAME.KIND-PID``) name."""
    rest = name[len(f".{_short(outdir_name)}.{kind}-"):]
    pid = rest.split("-", 1)[0]
    return int(pid) if pid.isdigit() else None


def sweep(outdir: str | os.PathLike) -> list[Path]:
    """Remove ``.NAME.partial-PID-TAG`` / ``.NAME.old-PID-TAG`` beside ``outdir`` left by
    processes that no longer run; returns what was removed."""
    outdir = Path(outdir)
    removed = []
    if not outdir.parent.is_dir():
        return removed
    for kind in ("partial", "old"):
        for left in outdir.parent.glob(f".{glob.escape(_short(outdir.name))}.{kind}-*"):
            pid = _owner_pid(left.name, outdir.name, kind)
            if pid is not None and pid != os.getpid() and not _pid_alive(pid):
                shutil.rmtree(left, ignore_errors=True)
                removed.append(left)
    return removed


def _sibling(outdir: Path, kind: str) -> Path:
    """A name beside ``outdir`` no other bake uses: ``.NAME.KIND-PID-TAG`` (the process id
    for :func:`sweep`, a random tag for bakes of one process on several threads)."""
    return outdir.parent / f".{_short(outdir.name)}.{kind}-{os.getpid()}-{secrets.token_hex(4)}"


def stage_dir(outdir: str | os.PathLike) -> Path:
    """A fresh temporary folder beside ``outdir`` (leftovers of dead processes swept)."""
    outdir = Path(outdir)
    with writing(outdir.parent):
        outdir.parent.mkdir(parents=True, exist_ok=True)
        sweep(outdir)
        while True:  # each bake its own folder, even two threads into one output
            tmp = _sibling(outdir, "partial")
            try:
                tmp.mkdir()
            except FileExistsError:
                continue
            return tmp


def _exchange(a: Path, b: Path) -> bool:
    """Atomically swap two paths (Linux renameat2 RENAME_EXCHANGE); False if unsupported."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd, rename_exchange = -100, 2
    return fn(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0


#: the output folders this process has put in place: how many, and the latest few
_COMMITS = {"count": 0}
_COMMITTED: collections.deque[Path] = collections.deque(maxlen=16)


def _committed(outdir: Path) -> None:
    _COMMITS["count"] += 1
    _COMMITTED.append(outdir)


def commit_count() -> int:
    """How many output folders this process has swapped into place so far."""
    return _COMMITS["count"]


def committed_since(count: int) -> tuple[Path, ...]:
    """The output folders put in place after :func:`commit_count` was ``count`` (the
    latest 16 of them): an interrupted command names its complete outputs."""
    n = min(_COMMITS["count"] - count, len(_COMMITTED))
    return tuple(_COMMITTED)[len(_COMMITTED) - n:] if n > 0 else ()


#: commits of this process one at a time: two bakes of one output on two threads may
#: both find it missing (or both move it aside) between the test and the rename
_COMMIT_LOCK = threading.Lock()


def commit_dir(tmp: Path, outdir: Path) -> None:
    """Move the finished folder into place. Where the kernel can swap two folders in one
    step the output path always holds a complete output (the previous one, then the new
    one); elsewhere there is a moment with none, never a mix."""
    with _COMMIT_LOCK, writing(outdir):
        if outdir.exists():
            if _exchange(tmp, outdir):
                _committed(outdir)
                shutil.rmtree(tmp, ignore_errors=True)  # tmp now holds the previous output
                return
            old = _sibling(outdir, "old")
            os.replace(outdir, old)
            os.replace(tmp, outdir)
            _committed(outdir)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, outdir)
            _committed(outdir)


@contextlib.contextmanager
def staged(outdir: str | os.PathLike) -> Iterator[Path]:
    """Yield a staging folder for ``outdir``; on success it replaces ``outdir``, on any
    error or interruption it is removed (``outdir`` stays as it was). OS errors while
    writing become :class:`OutputWriteError`. Check the target first
    (:func:`check_target`)."""
    outdir = Path(outdir)
    tmp = stage_dir(outdir)
    try:
        with writing(tmp):
            yield tmp
        commit_dir(tmp, outdir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


__all__ = ["LEGEND", "REPORT", "WRITE_ERRNOS", "atomic_file", "atomic_path", "check_folder",
           "check_parents", "check_target", "commit_count", "commit_dir", "committed_since",
           "contains", "foreign_entries", "input_locations",
           "json_bytes", "read_complete_report", "read_report", "report_files",
           "resolve_target", "stage_dir", "staged", "sweep", "write_bytes_atomic",
           "write_error", "write_json_atomic", "writing"]
