"""The bake with draws that cost nothing: what the CPU stages around them can do.

    python bench/bench_replay.py [--scene S] [--rounds 5] [--threads 1 2] [--json F]

On a GPU server a page's draw takes milliseconds and the stages around it -- the
statistics (pass 1), the gutter fill, the colour pass and the PNG encode (pass 2) --
set the pace. No GPU is lent here, so this emulates one: the scene's pages are drawn
once (the default backend, `--page-spill redraw`), then every bake replays them
(a fresh copy of each page per call, as a read-back makes) through
``pipeline.bake(page_baker=...)``. Each round bakes with each ``pipeline.PAGE_THREADS``
(the colour pass's fill and PNG-writer threads), alternated; printed: the medians of
the wall time, of pass 1 (``bake``) and of pass 2 (``color``), and whether every
round's atlases are byte-identical.
"""

from __future__ import annotations

import argparse
import hashlib
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
for _p in (ROOT, HERE):
    if str(_p) not in sys.path:
        sys.path.insert(0, str(_p))


class Replay:
    """A page baker returning the pages ``inner`` baked, each once (then copies)."""

    renderer = "replay"

    def __init__(self, inner) -> None:
        self.inner, self.pages = inner, {}

    def __call__(self, index, size, faces, first_face):
        from gpubake.stages import BakedPage

        pg = self.pages.get(index)
        if pg is None:
            pg = self.pages[index] = self.inner(index, size, faces, first_face)
        rgba = np.empty(pg.luminance.shape[:2] + (4,), np.float32)  # as a read-back
        rgba[:, :, :3] = pg.luminance
        return BakedPage(index, rgba[:, :, :3], pg.covered.copy(), pg.owner.copy())


def run(scene_path, rounds: int = 5, threads=(1, 2), values: dict | None = None,
        out: Path | None = None) -> dict:
    import tempfile

    from gpubake import pipeline
    from gpubake.exchange.gltf import load_gltf
    from gpubake.options import build_options

    scene = load_gltf(scene_path)
    opts = build_options({"page_spill": "redraw", "quiet": True, **(values or {})})
    tmp = tempfile.TemporaryDirectory(prefix="gpubake-replay-") if out is None else None
    out = Path(tmp.name) / "out" if tmp else Path(out)
    gl = None
    if opts.backend == "gl":
        from gpubake.gl.session import GLSession

        gl = GLSession(opts.gl_backend, opts.device)
    saved = pipeline.PAGE_THREADS
    try:
        inner, renderer = pipeline.make_baker(scene, opts, gl)
        replay = Replay(inner)
        pipeline.bake(scene, out, opts, page_baker=replay, gl=gl, overwrite=True)  # records
        times: dict[int, list] = {n: [] for n in threads}
        hashes: set[str] = set()
        pages = 0
        for r in range(rounds):
            for n in (threads if r % 2 == 0 else tuple(reversed(threads))):
                pipeline.PAGE_THREADS = n
                t = time.perf_counter()
                rep = pipeline.bake(scene, out, opts, page_baker=replay, gl=gl, overwrite=True)
                wall = time.perf_counter() - t
                ts = rep["timings_s"]
                times[n].append({"wall": wall, "bake": ts["bake"], "color": ts["color"],
                                 "pack": ts["pack"]})
                files = rep["atlases"]["files"]
                pages = len(files)
                hashes.add(hashlib.sha256(b"".join((out / f).read_bytes() for f in files))
                           .hexdigest())
                print(f"  round {r + 1}, {n} thread(s): wall {wall:.2f} s, pass 1 "
                      f"{ts['bake']:.2f} s, pass 2 {ts['color']:.2f} s", file=sys.stderr,
                      flush=True)
    finally:
        pipeline.PAGE_THREADS = saved
        if gl is not None:
            gl.release()
        if tmp:
            tmp.cleanup()
    rows = []
    for n, v in times.items():
        rows.append({"threads": n, "runs": len(v),
                     **{k: float(np.median([x[k] for x in v])) for k in v[0]}})
    return {"scene": str(scene_path), "renderer": renderer, "pages": pages,
            "rounds": rounds, "rows": rows, "same_bytes": len(hashes) == 1}


def tables(res: dict) -> str:
    from bench_bake import fmt_table

    base = res["rows"][0]
    body = [[r["threads"], r["runs"], f"{r['wall']:.2f}", f"{r['bake']:.2f}",
             f"{r['color']:.2f}", f"{r['pack']:.2f}", f"{r['color'] / base['color']:.3f}"]
            for r in res["rows"]]
    head = ["PAGE_THREADS", "runs", "wall s", "pass 1 (bake) s", "pass 2 (color) s",
            "gutter fill s (sum on its threads)", "pass 2 / first row"]
    return (f"Scene {Path(res['scene']).name}, {res['pages']} pages, draws replayed "
            f"(recorded with {res['renderer']}); medians of {res['rounds']} alternated "
            f"rounds; atlases byte-identical in every run: "
            f"{'yes' if res['same_bytes'] else 'NO'}\n\n" + fmt_table(head, body))


def main(argv=None) -> int:
    from bench_bake import add_json_args, emit, print_saved, set_lp_threads

    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", type=Path, default=ROOT / "gpubake" / "data" / "room.glb")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    add_json_args(ap)
    a = ap.parse_args(argv)
    if print_saved(a, tables):
        return 0
    set_lp_threads()
    emit(run(a.scene, a.rounds, tuple(a.threads)), tables, a.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
