"""``gpubake``: the command line (bake, demo, info, convert, batch, serve).

Every subcommand builds its options with :func:`gpubake.options.build_options` and
writes through :mod:`gpubake.outdir`; :func:`main` turns every error into one line on
stderr and an exit code (README, "Exit codes"): no traceback reaches a user unless
``GPUBAKE_DEBUG=1``.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import traceback

from ..errors import GpubakeError, OutputWriteError
from ..outdir import commit_count, committed_since
from . import commands


def build_parser() -> argparse.ArgumentParser:
    from .. import __version__

    ap = argparse.ArgumentParser(
        prog="gpubake",
        description="Bake per-vertex illuminance maps into tone-mapped texture atlases and "
                    "unlit VRML97 / X3D / glTF.",
        epilog="Exit codes: 0 ok, 1 internal error or failed batch scenes, 2 bad option or "
               "output folder, 3 unreadable scene file, 4 broken reference, 5 invalid data, "
               "6 no OpenGL context, 7 layout failure, 8 output not writable (disk full), "
               "130 interrupted (Ctrl-C), 143 terminated (SIGTERM).")
    ap.add_argument("--version", action="version", version=f"gpubake {__version__}")
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for register in (commands.register_bake, commands.register_demo, commands.register_view,
                     commands.register_info,
                     commands.register_convert, commands.register_illuminate,
                     commands.register_batch,
                     commands.register_serve):
        register(sub)
    return ap


def _debug() -> bool:
    return os.environ.get("GPUBAKE_DEBUG", "").strip() not in ("", "0")


def _say(text: str) -> None:
    try:
        sys.stderr.write(text + "\n")
        sys.stderr.flush()
    except (OSError, ValueError):
        pass


def _stdout_gone() -> int:
    """The reader went away (``gpubake info scene.glb | head``): quietly, like other
    tools; stdout goes to /dev/null so that the interpreter's last flush is silent."""
    try:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    except (OSError, ValueError):
        pass
    return 141


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where the command is: a KeyboardInterrupt (what stops on Ctrl-C
    stops on it too -- ``view`` says "stopped", a staging folder is removed), told apart
    at the top (exit 143)."""


def _terminate(signum, frame) -> None:
    signal.signal(signal.SIGTERM, signal.SIG_IGN)  # once: no second one in the clean-up
    raise Terminated


def _interrupted(how: str, before: int) -> str:
    done = committed_since(before)
    if not done:
        return f"gpubake: {how}; the output folder is as it was before this command"
    names = ", ".join(str(p) for p in done[:3]) + (f" and {len(done) - 3} more"
                                                    if len(done) > 3 else "")
    return (f"gpubake: {how}; complete before it: {names}; any output still in progress "
            "is as it was before this command")


def run(a: argparse.Namespace) -> int:
    """Run a parsed command; every failure becomes a message and an exit code."""
    before = commit_count()
    try:
        return a.func(a)
    except GpubakeError as exc:
        _say(f"gpubake: error: {exc}")
        return exc.exit_code
    except Terminated:
        _say(_interrupted("terminated", before))
        return 143
    except KeyboardInterrupt:
        _say(_interrupted("interrupted", before))
        return 130
    except BrokenPipeError:
        return _stdout_gone()
    except OSError as exc:
        from ..outdir import WRITE_ERRNOS, write_error

        if exc.errno in WRITE_ERRNOS:
            _say(f"gpubake: error: {write_error(exc)}")
            return OutputWriteError.exit_code
        if _debug():
            traceback.print_exc()
        where = f": {exc.filename}" if exc.filename else ""
        _say(f"gpubake: error: {exc.strerror or exc}{where}")
        return 1
    except MemoryError:
        _say("gpubake: error: out of memory (try a smaller --atlas-size or --page-memory, or "
             "a larger --texel-size)")
        return 1
    except Exception as exc:  # noqa: BLE001 - the last line of defence: no traceback
        if _debug():
            traceback.print_exc()
        _say(f"gpubake: internal error: {type(exc).__name__}: {exc}\n"
             "This is a bug in gpubake: please report it with the command line "
             "(GPUBAKE_DEBUG=1 shows the traceback).")
        return 1


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    a = ap.parse_args(argv)
    from ..memory import tune_process_memory

    tune_process_memory()  # pages reuse the memory of the previous page (gpubake.memory)
    try:  # SIGTERM as Ctrl-C: staged output removed, a message, exit 143
        previous = signal.signal(signal.SIGTERM, _terminate)
    except ValueError:  # not the main thread: leave the signal alone
        previous = None
    try:
        code = run(a)
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    try:
        sys.stdout.flush()
    except BrokenPipeError:
        return _stdout_gone()
    except (OSError, ValueError):
        pass
    return code


if __name__ == "__main__":
    sys.exit(main())
