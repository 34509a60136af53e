"""gpubake.graph.scatter_reduce: the same result as ``ufunc.at`` (the layout's chart boxes
and alignment checks depend on it bit for bit)."""

from __future__ import annotations

import numpy as np
import pytest

from gpubake.graph import scatter_reduce


def _labels(rng, m: int, n: int, runs: bool) -> np.ndarray:
    if runs:  # faces of a chart in a row, charts revisited now and then
        lab = np.repeat(rng.integers(0, n, m // 7 + 1), 7)[:m]
    else:
        lab = rng.integers(0, n, m)
    return lab


@pytest.mark.parametrize("runs", [True, False])
@pytest.mark.parametrize("shape", [(), (2,), (3,)])
@pytest.mark.parametrize("ufunc", [np.minimum, np.maximum])
def test_scatter_reduce_matches_ufunc_at(runs, shape, ufunc):
    rng = np.random.default_rng(len(shape) * 2 + runs)
    m, n = 5000, 300
    lab = _labels(rng, m, n, runs)
    vals = rng.normal(size=(m, *shape))
    vals[rng.random(m) < 0.05] = 0.0  # ties and zeros
    start = np.inf if ufunc is np.minimum else -np.inf
    want = np.full((n, *shape), start)
    ufunc.at(want, lab, vals)
    got = np.full((n, *shape), start)
    scatter_reduce(ufunc, got, lab, vals)
    assert np.array_equal(want.view(np.uint64), got.view(np.uint64))


@pytest.mark.parametrize("runs", [True, False])
def test_scatter_reduce_logical_and(runs):
    rng = np.random.default_rng(5)
    lab = _labels(rng, 4000, 250, runs)
    vals = rng.random(4000) < 0.97
    want = np.ones(250, bool)
    np.logical_and.at(want, lab, vals)
    got = np.ones(250, bool)
    scatter_reduce(np.logical_and, got, lab, vals)
    assert np.array_equal(want, got)
    assert not got.all() and got.any()


def test_scatter_reduce_empty_and_nan():
    out = np.full(3, np.inf)
    scatter_reduce(np.minimum, out, np.zeros(0, np.int64), np.zeros(0))
    assert np.isinf(out).all()
    with np.errstate(invalid="ignore"):
        scatter_reduce(np.minimum, out, np.array([1, 1, 1]), np.array([2.0, np.nan, 1.0]))
    assert np.isnan(out[1]) and np.isinf(out[0])
