"""Cost per covered texel of the hall building at two subdivisions, alternated (issue 16's
"4M triangles within 1.3x per covered texel of 1M").

    python bench/bench_texel_cost.py [--halls 27] [--subdiv 2 4] [--rounds 1]
                                     [--cache DIR] [--json F] [--quick]

The same surfaces, charts and pages at two triangle counts
(:func:`gpubake.scenegen.generate_halls`: ``--subdiv 2`` = 1,047,168 triangles, ``4`` =
4,188,672; 160 pages, 612.6 M covered texels both), each baked end to end with default
options (``python -m gpubake bake``, a child process: :func:`bench_floor.bake_cli`), the
scenes alternated in each round. Before and after every bake a fixed CPU probe (NumPy
``log`` of 4 M values, a Python loop, zlib of 2 MB: :func:`probe`) is timed: on these
shared VMs the machine's speed drifts by tens of per cent within minutes, and the probe
shows when a ratio is the machine's. Printed per bake: wall, CPU, peak RSS, stage
timings, s per G covered texels, the probe before / after; then the ratio of the
medians. ``--quick``: 2 halls at subdivisions 1 and 2 (a smoke run).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
for p in (ROOT, HERE):
    if str(p) not in sys.path:
        sys.path.insert(0, str(p))

from bench_bake import STAGES, machine, set_lp_threads  # noqa: E402
from bench_floor import bake_cli, hall_scene  # noqa: E402


def probe() -> float:
    """Seconds of a fixed CPU workload (best of 3): NumPy log of 4 M float64 values, a
    2 M-step Python loop, zlib level 1 of 2 MB of random bytes."""
    import zlib

    import numpy as np

    x = np.random.default_rng(0).random(4_000_000)
    b = np.random.default_rng(1).integers(0, 255, 2_000_000, dtype=np.uint8).tobytes()
    best = float("inf")
    for _ in range(3):
        t = time.perf_counter()
        np.log(x)
        s = 0
        for i in range(2_000_000):
            s += i
        zlib.compress(b, 1)
        best = min(best, time.perf_counter() - t)
    return best


def run(halls: int, subdivs: list[int], rounds: int, cache: Path, timeout: float) -> dict:
    scenes = {s: hall_scene(halls, s, cache)[0] for s in subdivs}
    bakes: dict[int, list[dict]] = {s: [] for s in subdivs}
    with tempfile.TemporaryDirectory(prefix="gpubake-texel-cost-") as tmp:
        for r in range(rounds):
            for s in subdivs:
                before = probe()
                res = bake_cli(scenes[s], Path(tmp) / f"s{s}", timeout)
                res["probe_before_s"], res["probe_after_s"] = before, probe()
                if "error" in res:
                    raise SystemExit(f"subdiv {s}: {res['error']}")
                res["s_per_g_texels"] = res["wall"] / (res["covered"] / 1e9)
                bakes[s].append(res)
                print(f"round {r + 1} subdiv {s}: {res['triangles']:,} triangles, wall "
                      f"{res['wall']:.1f} s, CPU {res['cpu_s']:.1f} s, "
                      f"{res['s_per_g_texels']:.0f} s/G texels, RSS {res['rss_mb']:,.0f} MB, "
                      f"probe {before:.3f} -> {res['probe_after_s']:.3f} s, "
                      + ", ".join(f"{k} {res['timings'].get(k, 0):.1f}" for k in STAGES),
                      flush=True)
    med = {s: statistics.median(b["s_per_g_texels"] for b in bakes[s]) for s in subdivs}
    return {"halls": halls, "subdivs": subdivs, "rounds": rounds, "bakes": bakes,
            "median_s_per_g_texels": med, "ratio": med[subdivs[-1]] / med[subdivs[0]]}


def table(res: dict) -> str:
    out = ["| subdiv | triangles | pages | covered texels | wall s | CPU s | s per G covered "
           "texels | probe before / after s | peak RSS MB | "
           + " | ".join(STAGES) + " |", "|---" * (9 + len(STAGES)) + "|"]
    for s in res["subdivs"]:
        for b in res["bakes"][s]:
            out.append(f"| {s} | {b['triangles']:,} | {b['pages']} | {b['covered']:,} | "
                       f"{b['wall']:.1f} | {b['cpu_s']:.1f} | {b['s_per_g_texels']:.0f} | "
                       f"{b['probe_before_s']:.3f} / {b['probe_after_s']:.3f} | "
                       f"{b['rss_mb']:,.0f} | "
                       + " | ".join(f"{b['timings'].get(k, 0):.2f}" for k in STAGES) + " |")
    lo, hi = res["subdivs"][0], res["subdivs"][-1]
    out.append("")
    out.append(f"cost per covered texel, subdiv {hi} / subdiv {lo} (medians): "
               f"**{res['ratio']:.2f}x**")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--halls", type=int, default=27)
    ap.add_argument("--subdiv", type=int, nargs=2, default=[2, 4])
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--cache", type=Path,
                    default=Path(tempfile.gettempdir()) / "gpubake-bench")
    ap.add_argument("--timeout", type=float, default=1800.0)
    ap.add_argument("--quick", action="store_true", help="2 halls, subdivisions 1 and 2")
    ap.add_argument("--json", type=Path)
    a = ap.parse_args(argv)
    if a.quick:
        a.halls, a.subdiv = 2, [1, 2]
    print(f"LP_NUM_THREADS={set_lp_threads()}")
    res = run(a.halls, a.subdiv, a.rounds, a.cache, a.timeout)
    res["machine"] = m = machine()
    print(f"{m.get('cpu')}, {m.get('cpus')} cores, LP_NUM_THREADS={m.get('LP_NUM_THREADS')}, "
          f"load {m.get('loadavg')}, {m.get('date')}, gpubake {m.get('commit')}")
    print(table(res))
    if a.json:
        a.json.write_text(json.dumps(res, indent=1, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
