"""Benchmark of gpubake.pack.pack_rects (and rectpack for comparison).

    python bench/bench_pack.py [--padding 2] [--align 4] [--page 2048] [--quick]

Prints the machine, then a table: N rectangles (sizes drawn like real charts:
90 % small 4-64 texels, 9 % medium 64-256, 1 % large 256-1024, log-uniform),
median time of 3 runs, pages, fill ratio (chart texels / page texels, last
page shrunk) and "eff. pages" (full pages + the cell fill of the last one: the
density measure that compares packers, padding included).  Then rectpack
(offline, best-fit bins, no rotation, same cell problem) on 1k and 5k
rectangles when it is installed, and the cost of the padding / align choice.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from gpubake.pack import pack_rects, utilisation  # noqa: E402


def chart_sizes(n: int, seed: int = 0, big: int = 1024):
    rng = np.random.default_rng(seed)
    u = rng.random(n)
    lo = np.where(u < 0.90, 4, np.where(u < 0.99, 64, 256))
    hi = np.minimum(np.where(u < 0.90, 64, np.where(u < 0.99, 256, big)), big)
    lo = np.minimum(lo, hi)

    def draw():
        return np.exp(rng.uniform(np.log(lo), np.log(hi + 1))).astype(np.int64)

    return np.clip(draw(), 1, big), np.clip(draw(), 1, big)


def cells(w, h, page, p, a):
    m = -(-p // a) * a
    region = (page + p - m) // a * a
    return -(-(w + 2 * p) // a) * a, -(-(h + 2 * p) // a) * a, region


def machine() -> str:
    model = platform.processor() or "?"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return (
        f"{platform.node()} | {model} | {os.cpu_count()} cores | "
        f"Python {platform.python_version()} | numpy {np.__version__}"
    )


def run_ours(w, h, page, p, a, repeat=3):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        pk = pack_rects(w, h, page, p, a)
        times.append(time.perf_counter() - t0)
    cw, ch, region = cells(w, h, page, p, a)
    full = pack_rects(w, h, page, p, a, shrink_last=False) if repeat else pk
    last = (cw * ch)[full.page == full.page_count - 1].sum() / region**2
    return statistics.median(times), pk.page_count, utilisation(pk), full.page_count - 1 + last


def run_rectpack(rp, algo, w, h, page, p, a):
    cw, ch, region = cells(w, h, page, p, a)
    t0 = time.perf_counter()
    packer = rp.newPacker(
        mode=rp.PackingMode.Offline,
        bin_algo=rp.PackingBin.BFF,
        pack_algo=algo,
        sort_algo=rp.SORT_AREA,
        rotation=False,
    )
    for i, (x, y) in enumerate(zip(cw.tolist(), ch.tolist())):
        packer.add_rect(x, y, i)
    packer.add_bin(region, region, count=float("inf"))
    packer.pack()
    dt = time.perf_counter() - t0
    npages = len(packer)
    fill = float((w * h).sum()) / (npages * page * page)
    last = sum(r.width * r.height for r in packer[-1]) / region**2
    return dt, npages, fill, npages - 1 + last


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--padding", type=int, default=2)
    ap.add_argument("--align", type=int, default=4)
    ap.add_argument("--page", type=int, default=2048)
    ap.add_argument("--quick", action="store_true", help="skip 100k and rectpack on 5k")
    args = ap.parse_args(argv)
    page, p, a = args.page, args.padding, args.align

    print(f"machine: {machine()}")
    print(f"page {page}x{page}, padding {p}, align {a}\n")
    row = "{:<36} {:>7} {:>9} {:>6} {:>7} {:>10}"
    print(row.format("packer", "N", "time s", "pages", "fill", "eff.pages"))
    sizes = [1_000, 10_000, 50_000] + ([] if args.quick else [100_000])
    for n in sizes:
        w, h = chart_sizes(n, seed=1)
        t, pages, fill, eff = run_ours(w, h, page, p, a)
        print(row.format("gpubake pack_rects", n, f"{t:.3f}", pages, f"{fill:.3f}", f"{eff:.3f}"))

    try:
        import rectpack as rp
    except ImportError:
        print("\nrectpack not installed: comparison skipped (pip install rectpack)")
    else:
        print("\nrectpack has no last-page shrink: compare eff.pages (fill counts whole pages)")
        for n in [1_000] + ([] if args.quick else [5_000]):
            w, h = chart_sizes(n, seed=1)
            t, pages, fill, eff = run_ours(w, h, page, p, a)
            print(
                row.format("gpubake pack_rects", n, f"{t:.3f}", pages, f"{fill:.3f}", f"{eff:.3f}")
            )
            for name in ("GuillotineBssfSas", "GuillotineBafSas", "MaxRectsBssf"):
                t, pages, fill, eff = run_rectpack(rp, getattr(rp, name), w, h, page, p, a)
                print(
                    row.format(
                        f"rectpack {name} (1 run)",
                        n,
                        f"{t:.3f}",
                        pages,
                        f"{fill:.3f}",
                        f"{eff:.3f}",
                    )
                )

    print("\ncost of the gutter (10k rects): padding, align -> pages, fill")
    w, h = chart_sizes(10_000, seed=1)
    for pp, aa in [(2, 4), (4, 4), (4, 8), (8, 8), (8, 16)]:
        t, pages, fill, eff = run_ours(w, h, page, pp, aa, repeat=1)
        print(f"  padding {pp}, align {aa:>2}: {pages:>3} pages, fill {fill:.3f}, {t:.3f} s")


if __name__ == "__main__":
    main()
