"""Atlas page writing: OpenImageIO straight to the file vs encoded in a memfd and written
by Python (what ``gpubake.exchange.images.write_image`` does, so that a full disk is an
error: libpng once reported success for a PNG truncated by ENOSPC).

    python bench/bench_write.py [--repeat 7] [--size 2048]

Prints the median seconds of each way (interleaved runs) and whether the bytes agree.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import tempfile
import time

import numpy as np


def main() -> None:
    import OpenImageIO as oiio

    from gpubake.exchange import images

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--size", type=int, default=2048)
    a = ap.parse_args()
    rng = np.random.default_rng(0)
    n = a.size
    img = (rng.random((n, n, 3)) ** 4 * 255).astype(np.uint8)
    img[::2] = img[1::2]  # some structure, like a baked page
    level, filt = images.PNG_COMPRESSION["fast"]

    def direct(path: str) -> None:
        spec = oiio.ImageSpec(n, n, 3, oiio.UINT8)
        spec.attribute("png:compressionLevel", level)
        spec.attribute("png:filter", filt)
        images._write_oiio(oiio, path, path, path, spec, img)

    def memfd(path: str) -> None:
        images.write_image(path, img, "fast")

    times: dict[str, list[float]] = {"direct": [], "memfd": []}
    with tempfile.TemporaryDirectory() as d:
        for _ in range(a.repeat):
            for name, fn in (("direct", direct), ("memfd", memfd)):
                t = time.perf_counter()
                fn(os.path.join(d, f"{name}.png"))
                times[name].append(time.perf_counter() - t)
        same = open(os.path.join(d, "direct.png"), "rb").read() == open(
            os.path.join(d, "memfd.png"), "rb").read()
        size = os.path.getsize(os.path.join(d, "memfd.png"))
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True).stdout.strip()
    print(f"commit {commit}, {n}x{n} RGB8 page, PNG fast, {a.repeat} interleaved runs")
    for name, ts in times.items():
        print(f"{name:7s} median {statistics.median(ts):.3f} s  (min {min(ts):.3f})")
    ratio = statistics.median(times["memfd"]) / statistics.median(times["direct"])
    print(f"memfd/direct {ratio:.2f}; bytes identical: {same}; {size / 1e6:.1f} MB")


if __name__ == "__main__":
    main()
