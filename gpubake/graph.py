"""Mesh graph helpers over plain arrays: welding points by equality and connected
components of faces sharing an id (a vectorised union-find, no scipy)."""

from __future__ import annotations

import numpy as np


def weld(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weld (N, k) points by exact equality: (unique points in lexicographic order,
    inverse indices). A lexsort of the columns: several times faster than
    ``np.unique(axis=0)``, which sorts rows as opaque records."""
    points = np.asarray(points)
    if points.shape[0] == 0:
        return points.copy(), np.zeros(0, np.int64)
    order = np.lexsort(points.T[::-1])
    srt = points[order]
    new = np.concatenate([[True], np.any(srt[1:] != srt[:-1], axis=1)])
    inv = np.empty(points.shape[0], np.int64)
    inv[order] = np.cumsum(new) - 1
    return srt[new], inv


def _roots(parent: np.ndarray) -> np.ndarray:
    """Pointer jumping: ``parent`` (a forest, ``parent[i] <= i``) until every entry names
    its tree's root (the smallest index of the tree). ~log2(depth) gathers."""
    while True:
        grand = parent[parent]
        if np.array_equal(grand, parent):
            return parent
        parent = grand


def components(tri_vid: np.ndarray, nverts: int) -> np.ndarray:
    """Connected components of triangles sharing a vertex id: (t,) int64 labels,
    numbered by each component's first triangle (0 for triangle 0's component).

    A vectorised union-find in NumPy: triangle i first joins the first triangle of
    each of its vertices (a forest, every parent <= its child), then the roots of
    the edges that still join two trees are hooked to the smaller one (a scatter-min)
    and the trees flattened by pointer jumping, until no edge joins two trees.
    scipy.sparse.csgraph.connected_components, which it replaces (scipy is not a
    runtime dependency), gives the same labels; on 1M triangles this takes 0.2-1.1x
    its time (BENCHMARKS.md, section 8).
    """
    tri_vid = np.asarray(tri_vid)
    t, k = tri_vid.shape
    if t == 0:
        return np.zeros(0, np.int64)
    nverts = int(nverts)
    idt = np.int32 if max(t, nverts) < 2**31 - 1 else np.int64
    vid = tri_vid.astype(idt, copy=False)
    tri = np.arange(t, dtype=idt)
    first = np.full(nverts, t, idt)  # first triangle of each vertex (t: unused)
    np.minimum.at(first, vid.reshape(-1), np.repeat(tri, k))
    corner_first = first[vid]  # (t, k), each <= its row's triangle
    parent = corner_first[:, 0].copy()
    for j in range(1, k):
        np.minimum(parent, corner_first[:, j], out=parent)
    parent = _roots(parent)
    a = np.repeat(parent, k)  # every (triangle, first triangle of its vertex) edge
    b = parent[corner_first.reshape(-1)]
    while True:
        joins = a != b
        a, b = a[joins], b[joins]
        if not a.size:
            break
        lo = np.minimum(a, b)
        hi = np.maximum(a, b)
        np.minimum.at(parent, hi, lo)  # hook each root to the smallest root it meets
        parent = _roots(parent)
        a, b = parent[lo], parent[hi]
    rank = np.cumsum(parent == tri, dtype=np.int64) - 1  # roots numbered in order
    return rank[parent]


def scatter_reduce(ufunc: np.ufunc, out: np.ndarray, labels: np.ndarray,
                   values: np.ndarray) -> None:
    """``ufunc.at(out, labels, values)`` for ``np.minimum``, ``np.maximum`` or
    ``np.logical_and`` (associative, commutative): the values are first reduced over runs
    of equal labels (``ufunc.reduceat``; the faces of a chart mostly come in a row), and
    only the runs' results are scattered. out: (n, ...) written in place; labels: (m,)
    int; values: (m, ...) matching ``out[labels]``. ~10x faster than ``ufunc.at`` on the
    charts' boxes of a 4M-face layout (0.39 s -> 0.02 s); a (m, k) ufunc.at takes
    NumPy's slow path, a 1-D one per column its fast path."""
    labels = np.asarray(labels)
    if labels.size == 0:
        return
    starts = np.flatnonzero(np.concatenate([[True], labels[1:] != labels[:-1]]))
    if 4 * starts.size > labels.size:  # hardly any runs: the scatter itself, per column
        if values.ndim == 1 or out.ndim == 1:
            ufunc.at(out, labels, values)
            return
        for k in range(out.shape[1]):
            col = np.ascontiguousarray(out[:, k])
            ufunc.at(col, labels, np.ascontiguousarray(values[:, k]))
            out[:, k] = col
        return
    ufunc.at(out, labels[starts], ufunc.reduceat(values, starts, axis=0))
