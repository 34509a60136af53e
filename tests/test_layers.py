"""The package's layering: no import cycle anywhere (imports inside functions included),
moderngl only in gpubake.gl, and the import-linter contracts of pyproject.toml."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

grimp = pytest.importorskip("grimp")
ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def graph():
    return grimp.build_graph("gpubake", include_external_packages=True)


def _cycles(adj: dict[str, list[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (iterative Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    counter = 0
    for root in adj:
        if root in index:
            continue
        work = [(root, iter(adj[root]))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on.add(root)
        while work:
            v, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(adj[w])))
                    break
                if w in on:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on.discard(w)
                        comp.append(w)
                        if w == v:
                            break
                    if len(comp) > 1:
                        out.append(sorted(comp))
    return out


def _adjacency(graph) -> dict[str, list[str]]:
    mods = sorted(m for m in graph.modules if m.startswith("gpubake"))
    return {m: sorted(x for x in graph.find_modules_directly_imported_by(m)
                      if x.startswith("gpubake") and x != m) for m in mods}


def test_cycle_finder_finds_a_planted_cycle():
    assert _cycles({"a": ["b"], "b": ["c"], "c": ["a"], "d": ["a"]}) == [["a", "b", "c"]]
    assert _cycles({"a": ["b"], "b": [], "c": ["a"]}) == []


def test_no_import_cycle(graph):
    assert _cycles(_adjacency(graph)) == []


def test_only_gl_imports_moderngl(graph):
    users = sorted(m for m in graph.modules if m.startswith("gpubake")
                   and "moderngl" in graph.find_modules_directly_imported_by(m))
    assert users and all(m.startswith("gpubake.gl.") for m in users), users


def test_front_ends_do_not_import_each_other(graph):
    fronts = ("gpubake.batch", "gpubake.service", "gpubake.distributed")
    for a in fronts:
        for b in fronts:
            if a != b:
                assert not graph.chain_exists(importer=a, imported=b, as_packages=True), (a, b)


def test_import_linter_contracts():
    exe = shutil.which("lint-imports")
    if exe is None:
        pytest.skip("import-linter is not installed")
    r = subprocess.run([exe], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
