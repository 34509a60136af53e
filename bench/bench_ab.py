"""Two commits' end-to-end bakes of one scene, alternated, on the same machine (A/B).

    python bench/bench_ab.py OLD NEW [--scene SCENE.glb] [--rounds 2] [--json F]
                             [-- BAKE OPTIONS]

This machine is shared and noisy (section 10 of BENCHMARKS.md): comparing two commits
means baking with both in one run, alternated. For each round, ``OLD`` then ``NEW``:
``python -m gpubake bake SCENE -o OUT -q [options]`` in a child process with the
commit's code (a ``git worktree`` of it first on ``PYTHONPATH``) and its shaders (the
checkout's ``shaders/`` is set to the commit's with ``git restore --worktree --source REV
-- shaders`` for the bake, the index left alone -- an editable install reads its shaders
from there -- and restored to HEAD at the end; refused when ``shaders/`` has uncommitted
changes). Printed per bake: wall, CPU, the report's stage timings; per round: whether
every output file but report.json is byte-identical between the two (or, where only PNG
files' bytes differ, whether they decode to the same pixels: a change of PNG writer).
Default scene: the
1M hall building (``scenegen --halls 27 --subdiv 2``, generated into
``$TMPDIR/gpubake-bench``).
"""

from __future__ import annotations

import argparse
import filecmp
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))

from bench_bake import STAGES  # noqa: E402  (report.json's stage timings)


def git(*args: str) -> str:
    return subprocess.run(["git", "-C", str(ROOT), *args], check=True, capture_output=True,
                          text=True).stdout.strip()


def same_outputs(a: Path, b: Path) -> bool:
    """Every output file but report.json byte-identical."""
    return compare_outputs(a, b) == "identical"


def _pixels(path: Path) -> bytes | None:
    from gpubake.exchange.images import read_uint8

    a = read_uint8(path)
    return None if a is None else repr(a.shape).encode() + a.tobytes()


def compare_outputs(a: Path, b: Path) -> str:
    """``identical`` (every file but report.json, byte for byte); ``identical pixels
    (N PNG files' bytes differ)`` when only PNG encodings differ and every such file
    decodes to the same pixels (a change of PNG writer); else ``DIFFER: names``."""
    names = sorted(p.name for p in a.iterdir() if p.name != "report.json")
    other = sorted(p.name for p in b.iterdir() if p.name != "report.json")
    if names != other:
        return "DIFFER: files " + ", ".join(sorted(set(names) ^ set(other))[:5])
    differ = [n for n in names if not filecmp.cmp(a / n, b / n, shallow=False)]
    if not differ:
        return "identical"
    pngs = [n for n in differ if n.lower().endswith(".png")
            and (pa := _pixels(a / n)) is not None and pa == _pixels(b / n)]
    rest = [n for n in differ if n not in pngs]
    if rest:
        return "DIFFER: " + ", ".join(rest[:5]) + (" ..." if len(rest) > 5 else "")
    return f"identical pixels ({len(pngs)} PNG files' bytes differ)"


def median_wall(rows: list[dict], which: str) -> float:
    """Median wall time of the ``which`` ("old" / "new") bakes (of an even count: the mean
    of the two middle ones)."""
    return statistics.median(r["wall"] for r in rows if r["which"] == which)


def bake(tree: Path, scene: Path, out: Path, options: list[str]) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree))
    env.setdefault("LP_NUM_THREADS", str(os.cpu_count() or 1))
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    subprocess.run([sys.executable, "-m", "gpubake", "bake", str(scene), "-o", str(out),
                    "-q", "--overwrite", *options], env=env, cwd=tempfile.gettempdir(),
                   check=True)
    wall = time.perf_counter() - t
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    rep = json.loads((out / "report.json").read_text())
    return {"wall": wall, "cpu": (r1.ru_utime + r1.ru_stime) - (r0.ru_utime + r0.ru_stime),
            "timings": {k: rep["timings_s"].get(k, 0.0) for k in STAGES}}


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    options = argv[argv.index("--") + 1:] if "--" in argv else []
    argv = argv[:argv.index("--")] if "--" in argv else argv
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("old")
    ap.add_argument("new")
    ap.add_argument("--scene", type=Path)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--json", type=Path)
    a = ap.parse_args(argv)
    if git("status", "--porcelain", "--", "shaders"):
        print("bench_ab: shaders/ has uncommitted changes; commit or stash them",
              file=sys.stderr)
        return 2
    work = Path(tempfile.gettempdir()) / "gpubake-bench"
    work.mkdir(exist_ok=True)
    scene = a.scene
    if scene is None:
        scene = work / "halls27_subdiv2.glb"
        if not scene.exists():
            subprocess.run([sys.executable, "-m", "gpubake.scenegen", str(scene), "--halls",
                            "27", "--subdiv", "2"], cwd=ROOT, check=True,
                           stdout=subprocess.DEVNULL)
    revs = {"old": git("rev-parse", "--short", a.old), "new": git("rev-parse", "--short", a.new)}
    trees = {k: Path(tempfile.mkdtemp(prefix=f"gpubake-ab-{k}-")) for k in revs}
    rows = []
    try:
        for k, rev in revs.items():
            git("worktree", "add", "--detach", "-f", str(trees[k]), rev)
        for rnd in range(a.rounds):
            outs = {}
            for k, rev in revs.items():
                # the work tree only: the index stays HEAD's, so that a commit made while
                # this runs does not take the other commit's shaders with it
                git("restore", "--worktree", "--source", rev, "--", "shaders")
                outs[k] = work / f"ab-{k}"
                row = {"round": rnd + 1, "which": k, "commit": rev,
                       **bake(trees[k], scene, outs[k], options)}
                rows.append(row)
                t = row["timings"]
                print(f"round {rnd + 1} {k} {rev}: wall {row['wall']:.1f} s, CPU "
                      f"{row['cpu']:.1f} s, " + ", ".join(f"{s} {t[s]:.2f}" for s in STAGES),
                      flush=True)
            verdict = compare_outputs(outs["old"], outs["new"])
            rows[-1]["identical_to_old"] = verdict == "identical"
            rows[-1]["outputs"] = verdict
            print(f"round {rnd + 1}: outputs {verdict}", flush=True)
    finally:
        git("restore", "--worktree", "--source", "HEAD", "--", "shaders")
        for tree in trees.values():
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force",
                            str(tree)], capture_output=True)
    for k, rev in revs.items():
        walls = [r["wall"] for r in rows if r["which"] == k]
        print(f"{k} {rev}: median wall {median_wall(rows, k):.1f} s of {len(walls)}")
    if a.json:
        a.json.write_text(json.dumps({"scene": str(scene), "options": options,
                                      "commits": revs, "bakes": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
