"""Speed of the CPU reference rasteriser (gpubake.reference.rasterize).

    python bench/bench_coverage.py [--size 2048] [--faces 10000]

Scenes:
  tiled  - a jittered grid of quads split into two triangles each, tiling the
           page (a dense lightmap page: every texel covered, ~2 faces/texel on
           edges);
  mixed  - tests/helpers/generators.random_triangles without the "large" kind (slivers,
           sub-texel, edge/corner-snapped, normal up to 40 texels).
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from gpubake import reference as R  # noqa: E402
from tests.helpers.generators import TRIANGLE_KINDS, random_triangles  # noqa: E402


def tiled(n_faces: int, size: int, rng: np.random.Generator) -> np.ndarray:
    q = int(np.sqrt(n_faces / 2))
    g = np.linspace(0, size, q + 1)
    X, Y = np.meshgrid(g, g)
    P = np.stack([X, Y], -1)
    jit = rng.uniform(-0.3, 0.3, P.shape) * (size / q)
    jit[0, :] = jit[-1, :] = jit[:, 0] = jit[:, -1] = 0
    P = P + jit
    a, b, c, d = P[:-1, :-1], P[:-1, 1:], P[1:, 1:], P[1:, :-1]
    t = np.concatenate([np.stack([a, b, c], 2), np.stack([a, c, d], 2)]).reshape(-1, 3, 2)
    return t.astype(np.float32)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--size", type=int, default=2048)
    ap.add_argument("--faces", type=int, default=10000)
    ap.add_argument("--chunk", type=int, default=R.DEFAULT_CHUNK)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    kinds = [k for k in TRIANGLE_KINDS if k != "large"]
    scenes = {
        "tiled": tiled(args.faces, args.size, rng),
        "mixed": random_triangles(rng, args.faces, args.size, args.size, kinds=kinds),
    }
    for name, xy in scenes.items():
        t0, c0 = time.perf_counter(), time.process_time()
        r = R.rasterize(xy, args.size, args.size, chunk=args.chunk)
        dt, cpu = time.perf_counter() - t0, time.process_time() - c0
        print(
            f"{name:6s} faces={len(xy):7d} page={args.size}^2 candidates={r.candidates:9d} "
            f"pairs={r.pairs:9d} covered={int((r.owner >= 0).sum()):9d} "
            f"wall={dt:6.2f}s cpu={cpu:6.2f}s ({1e6 * cpu / max(r.candidates, 1):.2f} us/candidate)"
        )
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak RSS {rss:.0f} MiB")


if __name__ == "__main__":
    main()
