"""Dask scale-out: the same bake locally and with its pages on a Dask LocalCluster.

    python bench/bench_dask.py [--size 1M] [--workers 1 2] [--timeout 1200] [--json F]

The scene is the ``bench_scale`` preset (TEXCOORD_1 given, cached in
``$TMPDIR/gpubake-bench``). Each configuration runs ``gpubake bake SCENE -o OUT -q``
in a fresh process (``--dask ADDRESS`` for the cluster runs: a ``LocalCluster`` of
``n`` single-threaded worker processes started by this script, each worker with its
own GL context). Reported: wall time of the command, the report's stage timings, and
whether every output file is byte-identical to the local bake's (report.json aside:
it holds timings and the renderer).  One run per configuration (each is about a
minute at 1M triangles).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
for p in (ROOT, HERE):
    if str(p) not in sys.path:
        sys.path.insert(0, str(p))

from bench_bake import (  # noqa: E402
    STAGES,
    add_json_args,
    emit,
    fmt_table,
    machine,
    print_saved,
    renderer,
    set_lp_threads,
)


def digests(folder: Path) -> dict[str, str]:
    """SHA-256 of every output file except report.json."""
    return {f.name: hashlib.sha256(f.read_bytes()).hexdigest()
            for f in sorted(folder.iterdir()) if f.is_file() and f.name != "report.json"}


def bake_cli(scene: Path, out: Path, timeout: float, address: str | None = None) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    cmd = [sys.executable, "-m", "gpubake.cli", "bake", str(scene), "-o", str(out), "-q"]
    if address:
        cmd += ["--dask", address]
    t = time.perf_counter()
    try:
        subprocess.run(cmd, env=env, check=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"error": f"timed out after {timeout:.0f} s"}
    except subprocess.CalledProcessError as exc:
        return {"error": f"exit code {exc.returncode}"}
    wall = time.perf_counter() - t
    rep = json.loads((out / "report.json").read_text())
    return {"wall": wall, "timings": rep["timings_s"], "renderer": rep["renderer"],
            "pages": rep["atlases"]["count"], "digests": digests(out)}


def run(size: str = "1M", workers=(1, 2), timeout: float = 1200.0,
        cache: Path | None = None) -> dict:
    from bench_scale import scene_for
    from dask.distributed import LocalCluster

    from gpubake.scenegen import PRESETS

    cache = cache or Path(tempfile.gettempdir()) / "gpubake-bench"
    pre = PRESETS[size]
    scene, info = scene_for(pre["rooms"], pre["subdiv"], True, cache)
    rows = []
    with tempfile.TemporaryDirectory(prefix="gpubake-dask-") as d:
        print(f"  {size}: local bake ({info['triangles']:,} triangles)", file=sys.stderr)
        local = bake_cli(scene, Path(d) / "local", timeout)
        rows.append({"config": "local", **local})
        for n in workers:
            print(f"  {size}: Dask LocalCluster, {n} worker(s)", file=sys.stderr)
            with LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                              dashboard_address=None) as cluster:
                r = bake_cli(scene, Path(d) / f"dask{n}", timeout, cluster.scheduler_address)
            rows.append({"config": f"Dask, {n} worker{'s' if n > 1 else ''}", **r})
    ref = rows[0].get("digests")
    for r in rows:
        r["identical"] = ref is not None and r.get("digests") == ref
        r.pop("digests", None)
    return {"machine": {**machine(), "renderer": renderer()}, "scene": size,
            "triangles": info["triangles"], "rows": rows}


def tables(res: dict) -> str:
    m = res["machine"]
    head = (f"{m.get('cpu', '?')}, {m['cpus']} cores, {m['renderer']}, "
            f"LP_NUM_THREADS={m['LP_NUM_THREADS']}, load {m.get('loadavg')}, {m['date']}, "
            f"gpubake {m.get('commit', '?')}")
    rows = []
    for r in res["rows"]:
        if "error" in r:
            rows.append([r["config"], r["error"]] + [""] * (len(STAGES) + 2))
            continue
        t = r["timings"]
        rows.append([r["config"], r["wall"], *[t.get(s, 0.0) for s in STAGES],
                     "yes" if r["identical"] else "NO"])
    return "\n".join([head, fmt_table(
        ["configuration", "wall s", *[f"{s} s" for s in STAGES],
         "outputs byte-identical to local"], rows,
        f"**Dask scale-out, {res['scene']} scene ({res['triangles']:,} triangles), one run "
        "each**")])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size", default="1M")
    ap.add_argument("--workers", type=int, nargs="*", default=[1, 2])
    ap.add_argument("--timeout", type=float, default=1200.0)
    ap.add_argument("--cache", type=Path)
    add_json_args(ap)
    a = ap.parse_args(argv)
    if print_saved(a, tables):
        return 0
    try:
        import dask.distributed  # noqa: F401
    except ImportError:
        print("skipped: dask.distributed not installed (pip install 'gpubake[dask]')")
        return 0
    print(f"LP_NUM_THREADS={set_lp_threads()}")
    res = run(a.size, a.workers, a.timeout, a.cache)
    emit(res, tables, a.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
