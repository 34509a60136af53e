"""Random test triangles for the rasterisers (the GL bake and gpubake.reference).

Used by tests/test_reference.py, tests/test_bake_gl.py and bench/bench_coverage.py;
import as ``tests.helpers.generators`` (tests/conftest.py and the bench scripts put
the repository root on sys.path).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["TRIANGLE_KINDS", "random_triangles"]

TRIANGLE_KINDS = ("normal", "sliver", "subtexel", "edge", "corner", "large")


def random_triangles(
    rng: np.random.Generator,
    n: int,
    width: int = 256,
    height: int = 256,
    kinds: Sequence[str] = TRIANGLE_KINDS,
    max_size: float = 40.0,
    dtype: type = np.float32,
) -> np.ndarray:
    """Random test triangles inside a ``width x height`` page.

    Kinds (drawn uniformly from ``kinds``):
      normal   - random triangles of size up to ``max_size`` texels;
      sliver   - length 1..max_size, aspect ratio log-uniform in 10..1e6,
                 random direction (includes axis-aligned ones);
      subtexel - all corners within one texel (size 1e-3..1);
      edge     - corners snapped onto texel edges (one coordinate an integer,
                 sometimes off by one float32 ulp);
      corner   - some corners exactly on texel corners or within 1e-6 of them;
      large    - size up to half the page.
    Either winding. Returns (n, 3, 2) of ``dtype`` (float32 by default, the
    precision the GPU receives), all corners inside [0, width] x [0, height].
    Note that "large" triangles cover ~1-10 % of the page each: leave that
    kind out for thousands of triangles in a big page.
    """
    kinds = list(kinds)
    pick = rng.integers(0, len(kinds), n)
    out = np.zeros((n, 3, 2))
    page = np.array([width, height], dtype=np.float64)
    for kk, kind in enumerate(kinds):
        sel = np.flatnonzero(pick == kk)
        m = sel.size
        if m == 0:
            continue
        if kind == "normal":
            size = rng.uniform(0.5, max_size, (m, 1, 1))
            base = rng.uniform(0, 1, (m, 1, 2)) * page
            t = base + size * rng.uniform(-1, 1, (m, 3, 2))
        elif kind == "sliver":
            length = rng.uniform(1.0, max_size, m)
            aspect = 10.0 ** rng.uniform(1, 6, m)
            ang = rng.uniform(0, 2 * np.pi, m)
            ang = np.where(rng.random(m) < 0.2, np.round(ang / (np.pi / 2)) * np.pi / 2, ang)
            d = np.stack([np.cos(ang), np.sin(ang)], 1)
            nrm = np.stack([-d[:, 1], d[:, 0]], 1)
            p0 = rng.uniform(0, 1, (m, 2)) * page
            p1 = p0 + d * length[:, None]
            along = (length * rng.uniform(0, 1, m))[:, None]
            p2 = p0 + d * along + nrm * (length / aspect)[:, None]
            t = np.stack([p0, p1, p2], 1)
        elif kind == "subtexel":
            cell = np.floor(rng.uniform(0, 1, (m, 1, 2)) * page)
            size = 10.0 ** rng.uniform(-3, 0, (m, 1, 1))
            corner = cell + rng.uniform(0, 1, (m, 1, 2)) * (1 - size)
            t = corner + size * rng.uniform(0, 1, (m, 3, 2))
        elif kind == "edge":
            size = rng.uniform(0.5, 6.0, (m, 1, 1))
            base = rng.uniform(0, 1, (m, 1, 2)) * page
            t = base + size * rng.uniform(-1, 1, (m, 3, 2))
            axis = rng.integers(0, 2, (m, 3))
            r_, c_ = np.nonzero(np.ones((m, 3), dtype=bool))
            t[r_, c_, axis.ravel()] = np.round(t[r_, c_, axis.ravel()])
        elif kind == "corner":
            size = rng.uniform(0.5, 6.0, (m, 1, 1))
            base = rng.uniform(0, 1, (m, 1, 2)) * page
            t = np.round(base + size * rng.uniform(-1, 1, (m, 3, 2)))
            jitter = rng.random((m, 3, 1)) < 0.3
            t = t + jitter * rng.choice([-1e-6, 1e-6, 0.0], (m, 3, 2))
        elif kind == "large":
            size = rng.uniform(0.1, 0.5, (m, 1, 1)) * page.min()
            base = rng.uniform(0, 1, (m, 1, 2)) * page
            t = base + size * rng.uniform(-1, 1, (m, 3, 2))
        else:
            raise ValueError(f"unknown triangle kind {kind!r}")
        out[sel] = t
    out = np.clip(out, 0.0, page)
    out = out.astype(dtype)
    if kinds.count("edge") and np.issubdtype(np.dtype(dtype), np.floating):
        # nudge some snapped coordinates by one ulp of the target dtype
        e = np.flatnonzero(pick == kinds.index("edge"))
        if e.size:
            nudge = rng.random((e.size, 3, 2)) < 0.15
            direction = rng.choice(np.array([-np.inf, np.inf], dtype=dtype), (e.size, 3, 2))
            moved = np.nextafter(out[e], direction.astype(dtype))
            out[e] = np.where(nudge, moved, out[e])
            out = np.clip(out, dtype(0), page.astype(dtype))
    return out
