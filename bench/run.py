"""Reproduce every table of BENCHMARKS.md.

    python bench/run.py                      # everything (~1 h on 2 cores)
    python bench/run.py --only bake error    # some of: bake, error, scale, dask
    python bench/run.py --quick              # smaller, for a smoke run (~10 min)
    python bench/run.py --4m                 # also the 4M-triangle scene (scale)
    python bench/run.py --only --peer --bpy-python PY   # Blender Cycles peer (bench_peer.py)

Each benchmark prints its Markdown tables; the raw numbers go to
``--out`` (default ``$TMPDIR/gpubake-bench/results/``) as ``bake.json``, ``error.json``,
``scale.json``, ``dask.json`` (``peer.json``) and all tables together to ``tables.md``.
``LP_NUM_THREADS`` is set to the number of CPUs unless already set, before any GL
context exists, and printed.
Generated scenes are cached in ``$TMPDIR/gpubake-bench``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
for p in (ROOT, HERE):
    if str(p) not in sys.path:
        sys.path.insert(0, str(p))

import bench_bake  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", nargs="*", choices=["bake", "error", "align", "scale", "dask"],
                    default=["bake", "error", "align", "scale", "dask"])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--4m", dest="four", action="store_true")
    ap.add_argument("--peer", action="store_true",
                    help="also bench_peer.py (Blender Cycles; skipped when bpy is absent)")
    ap.add_argument("--bpy-python", help="interpreter with bpy for --peer")
    ap.add_argument("--out", type=Path,
                    default=Path(tempfile.gettempdir()) / "gpubake-bench" / "results")
    a = ap.parse_args(argv)
    lp = bench_bake.set_lp_threads()
    print(f"LP_NUM_THREADS={lp}", flush=True)
    a.out.mkdir(parents=True, exist_ok=True)
    md = [f"<!-- bench/run.py {' '.join(argv or sys.argv[1:])} -->"]
    t0 = time.perf_counter()

    def emit(name: str, res: dict, text: str) -> None:
        (a.out / f"{name}.json").write_text(json.dumps(res, indent=1, default=float))
        md.append(f"\n## {name}\n\n{text}\n")
        (a.out / "tables.md").write_text("\n".join(md))
        print(text, flush=True)

    if "bake" in a.only:
        res = bench_bake.run(repeat=1 if a.quick else 3, large=None if a.quick else "1M",
                             ref_pages=2)
        emit("bake", res, bench_bake.tables(res))
    if "error" in a.only:
        import bench_error

        res = bench_error.run(ROOT / "gpubake" / "data" / "room.glb",
                              points=50_000 if a.quick else 200_000,
                              repeat=1 if a.quick else 3)
        emit("error", res, bench_error.tables(res))
    if "align" in a.only:
        import bench_align

        res = bench_align.run(repeat=1 if a.quick else 3,
                              points=50_000 if a.quick else 200_000)
        emit("align", res, bench_align.table(res))
    if "scale" in a.only:
        import bench_scale

        sizes = ["10k", "100k"] if a.quick else ["10k", "100k", "1M"]
        res = bench_scale.run(sizes, four=a.four, no_uv1=True, repeat=1 if a.quick else 3,
                              repeat_large=1 if a.quick else 3)
        emit("scale", res, bench_scale.tables(res))
    if "dask" in a.only:
        import bench_dask

        try:
            import dask.distributed  # noqa: F401
        except ImportError:
            print("dask: skipped: dask.distributed not installed", flush=True)
        else:
            res = bench_dask.run("100k" if a.quick else "1M")
            emit("dask", res, bench_dask.tables(res))
    if a.peer:
        import bench_peer

        py = bench_peer.bpy_python(a.bpy_python)
        if bench_peer.bpy_probe(py) is None:
            print(f"peer: {bench_peer.SKIP_LINE} ({py})", flush=True)
        else:
            res = bench_peer.run(ROOT / "gpubake" / "data" / "room.glb", py,
                                 points=50_000 if a.quick else 200_000,
                                 repeat=1 if a.quick else 3,
                                 samples=(1,) if a.quick else (1, 4, 16))
            emit("peer", res, bench_peer.tables(res))
    print(f"\nall done in {time.perf_counter() - t0:.0f} s; tables in {a.out / 'tables.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
