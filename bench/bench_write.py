"""Atlas page writing, side by side (interleaved runs):

* ``direct``: OpenImageIO (libpng, zlib level 1, up filter) straight to the file;
* ``memfd``: the same encoding into an anonymous memfd, the bytes written by Python (what
  ``write_image`` does for OpenImageIO's formats, so that a full disk is an error: libpng
  once reported success for a PNG truncated by ENOSPC);
* ``isal``: ``write_image(..., png="fast")`` as the bake calls it for its 8-bit pages
  (``gpubake.exchange.png``: the same up filter, ISA-L's deflate, Python's write);
* ``zlib``: the same writer with the standard zlib at level 1 (its stand-in without ISA-L);
* ``small``: ``write_image(..., png="small")`` (OpenImageIO, zlib 6, adaptive filters).

    python bench/bench_write.py [--repeat 7] [--size 2048]       # a synthetic page
    python bench/bench_write.py --pages OUT [--limit 16]         # a bake's own atlas pages

Prints the median seconds of each way per page (and summed over the pages), the ratios
to ``direct``, the file sizes, and whether every way decodes to the same pixels.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np


def _pages(a) -> list[tuple[str, np.ndarray]]:
    from gpubake.exchange.images import read_uint8

    if a.pages is None:
        rng = np.random.default_rng(0)
        n = a.size
        img = (rng.random((n, n, 3)) ** 4 * 255).astype(np.uint8)
        img[::2] = img[1::2]  # some structure, like a baked page
        return [(f"synthetic {n}x{n}", img)]
    files = sorted(Path(a.pages).glob("atlas_*.png"))
    if not files:
        raise SystemExit(f"{a.pages}: no atlas_*.png pages")
    step = max(1, len(files) // a.limit)
    out = []
    for f in files[::step][: a.limit]:
        out.append((f.name, read_uint8(f)))
    return out


def _decoded(path: str) -> bytes:
    from gpubake.exchange.images import read_uint8

    return read_uint8(path).tobytes()


def main() -> None:
    import zlib

    import OpenImageIO as oiio

    from gpubake.exchange import images, png
    from gpubake.outdir import atomic_file

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--size", type=int, default=2048)
    ap.add_argument("--pages", help="a bake's output folder: time its own atlas pages")
    ap.add_argument("--limit", type=int, default=16, help="at most this many pages")
    a = ap.parse_args()
    level, filt = images.PNG_COMPRESSION["fast"]

    def spec_of(img):
        h, w, c = img.shape
        spec = oiio.ImageSpec(w, h, c, oiio.UINT8)
        spec.attribute("png:compressionLevel", level)
        spec.attribute("png:filter", filt)
        return spec

    def direct(path, img):
        images._write_oiio(oiio, path, path, path, spec_of(img), img)

    def memfd(path, img):
        data = images._encode(oiio, path, spec_of(img), img)
        with atomic_file(path) as f:
            f.write(data)

    def isal(path, img):
        images.write_image(path, img, "fast")

    def zlib1(path, img):
        with atomic_file(path) as f:
            f.write(png.encode_png(img, deflater=zlib, level=1))

    def small(path, img):
        images.write_image(path, img, "small")

    ways = {"direct": direct, "memfd": memfd, "isal": isal, "zlib": zlib1, "small": small}
    pages = _pages(a)
    times = {w: [[] for _ in pages] for w in ways}
    sizes = {w: 0 for w in ways}
    same = True
    with tempfile.TemporaryDirectory() as d:
        for _ in range(a.repeat):
            for i, (_, img) in enumerate(pages):
                for name, fn in ways.items():
                    t = time.perf_counter()
                    fn(os.path.join(d, f"{name}.png"), img)
                    times[name][i].append(time.perf_counter() - t)
        for _, img in pages:  # sizes and pixels, once more outside timing
            for name, fn in ways.items():
                path = os.path.join(d, f"{name}.png")
                fn(path, img)
                sizes[name] += os.path.getsize(path)
                same &= _decoded(path) == img.tobytes()
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True).stdout.strip()
    where = a.pages or "synthetic"
    print(f"commit {commit}, {len(pages)} page(s) of {where}, PNG fast, {a.repeat} "
          f"interleaved runs, deflate of the writer: {png.DEFLATE}")
    med = {w: [statistics.median(ts) for ts in times[w]] for w in ways}
    print("| way | median s per page (min .. max over pages) | sum of medians s | "
          "ratio to direct | MB (all pages) |")
    print("|---|---|---|---|---|")
    for w in ways:
        m = med[w]
        print(f"| {w} | {statistics.median(m):.3f} ({min(m):.3f} .. {max(m):.3f}) | "
              f"{sum(m):.3f} | {sum(m) / sum(med['direct']):.2f} | {sizes[w] / 1e6:.1f} |")
    print(f"every way decodes to the page's pixels: {same}")


if __name__ == "__main__":
    main()
