"""Connected components of triangles (charts of TEXCOORD_1 islands, box-projection
groups): ``gpubake.graph.components`` (a NumPy union-find, no scipy) vs what it
replaced, ``scipy.sparse.csgraph.connected_components`` on the triangle-vertex graph
plus ``np.unique`` to number the labels (scipy: ``pip install -e '.[test]'``).

    python bench/bench_components.py [--repeat 5] [--triangles 1000000]

Meshes of about ``--triangles`` triangles: a regular grid (one component), the same
grid with shuffled triangles and vertex ids, 500k separate quads (many components), a
triangle strip (the deepest trees), the strip reversed. Prints a Markdown table of the
median seconds of each (interleaved runs) and checks the labels are identical.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import time

import numpy as np


def scipy_components(tri_vid: np.ndarray, nverts: int) -> np.ndarray:
    """The code gpubake.graph.components had before it dropped scipy."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    t = tri_vid.shape[0]
    rows = np.repeat(np.arange(t), 3)
    g = sp.coo_matrix((np.ones(3 * t), (rows, tri_vid.reshape(-1) + t)),
                      shape=(t + nverts, t + nverts))
    _, lab = connected_components(g, directed=False)
    _, tri_lab = np.unique(lab[:t], return_inverse=True)
    return tri_lab.reshape(-1)


def grid(m: int, shuffle: bool = False) -> tuple[np.ndarray, int]:
    i, j = np.meshgrid(np.arange(m), np.arange(m), indexing="ij")
    a = (i * (m + 1) + j).ravel()
    b, c = a + 1, a + m + 1
    tri = np.concatenate([np.stack([a, b, c + 1], 1), np.stack([a, c + 1, c], 1)])
    nv = (m + 1) ** 2
    if shuffle:
        rng = np.random.default_rng(0)
        tri = rng.permutation(nv)[tri[rng.permutation(len(tri))]]
    return tri, nv


def meshes(n: int) -> dict[str, tuple[np.ndarray, int]]:
    m = int(round((n / 2) ** 0.5))
    k = n // 2
    quads = np.arange(k)[:, None] * 4
    islands = np.concatenate([quads + [0, 1, 2], quads + [0, 2, 3]])
    islands = islands[np.random.default_rng(1).permutation(len(islands))]
    s = np.arange(n)
    strip = np.stack([s, s + 1, s + 2], 1)
    return {f"grid {m}x{m} quads": grid(m), "grid, shuffled": grid(m, shuffle=True),
            f"{k:,} separate quads": (islands, 4 * k), "strip": (strip, n + 2),
            "strip, reversed": (strip[::-1].copy(), n + 2)}


def main() -> None:
    from gpubake.graph import components as _components

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--triangles", type=int, default=1_000_000)
    a = ap.parse_args()
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True).stdout.strip()
    print(f"commit {commit}, {a.repeat} interleaved runs, medians; load average "
          f"{' '.join(f'{x:.1f}' for x in os.getloadavg())}\n")
    print("| mesh | triangles | components | scipy s | union-find s | ratio | same labels |")
    print("|---|---|---|---|---|---|---|")
    for name, (tri, nv) in meshes(a.triangles).items():
        ts: dict[str, list[float]] = {"scipy": [], "uf": []}
        for _ in range(a.repeat):
            t = time.perf_counter()
            want = scipy_components(tri, nv)
            ts["scipy"].append(time.perf_counter() - t)
            t = time.perf_counter()
            got = _components(tri, nv)
            ts["uf"].append(time.perf_counter() - t)
        s, u = statistics.median(ts["scipy"]), statistics.median(ts["uf"])
        print(f"| {name} | {len(tri):,} | {int(want.max()) + 1:,} | {s:.3f} | {u:.3f} | "
              f"{u / s:.2f} | {'yes' if np.array_equal(got, want) else 'NO'} |")


if __name__ == "__main__":
    main()
