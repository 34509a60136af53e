"""Versions of one bake shader file timed page by page in one process, interleaved (A/B).

    python bench/bench_shader_ab.py FILE@REV FILE@REV [...] [--scene SCENE.glb]
                                    [--pages 0,16,32] [--repeat 5] [--json F]

FILE is a file under ``shaders/`` (``bake.frag``, ``texture.glsl``, ``bake.geom``, ...),
REV a git revision (``HEAD``, ``072977c``) or ``work`` (the checkout's file as it is),
or ``FILE=PATH`` for any file; a ``+hint`` suffix (``bake.frag@work+hint``): that version
redraws each page given the owner map of its warm-up draw (``bake_page(owner_hint=...)``:
the pass-2 redraw of ``--page-spill redraw``). For each version: a GLSession of its own
whose programs are compiled with that version in place of the file (the other shader files as in the
checkout), a ``GLBaker``, and one warm-up bake of every chosen page. Then ``--repeat``
rounds of every version's ``bake_page`` on every page, versions alternated within each
round (this machine's speed drifts over minutes: end-to-end A/B of one shader change is
lost in it, BENCHMARKS.md section 10). Printed: the median per page and version, the
total of the medians and its ratio to the first version, and whether every version's
pages (the RGBA32F luminance and the owner map) are bit-identical to the first's.

Default scene: the 1M hall building (as bench_ab.py); default pages: every 16th.

``--count``: instructions instead of seconds. A draw's time on this shared VM moves by
+-30 % from one minute to the next, more than most shader changes are worth; instruction
counts do not move. Each version bakes each chosen page (default: page 0) in a child
process under valgrind's callgrind with ``LP_NUM_THREADS=0`` (llvmpipe shades on the
calling thread), instrumentation switched on (``callgrind_control -i on``) only around
one draw, after warm-up draws that compiled the shaders. Printed: instructions per draw
(Ir) per page and version, and the ratio of the totals. A proxy for time (a double
division or a texel gather costs more cycles than an add) but a deterministic one: ~1.5
minutes per page and version whatever the machine does meanwhile. Needs ``valgrind``
(Debian: ``apt-get install valgrind``).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import pickle
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def version_text(spec: str) -> tuple[str, str, str]:
    """``FILE@REV`` / ``FILE=PATH`` (``+hint`` ignored) -> (label, shader file name, its
    text)."""
    spec = spec.removesuffix("+hint")
    if "=" in spec:
        name, path = spec.split("=", 1)
        return spec, name, Path(path).read_text()
    name, _, rev = spec.partition("@")
    rev = rev or "work"
    if rev == "work":
        return spec, name, (ROOT / "shaders" / name).read_text()
    text = subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:shaders/{name}"],
                          check=True, capture_output=True, text=True).stdout
    return spec, name, text


def _patched_source(name: str, text: str):
    from gpubake.gl import programs

    orig = programs.shader_source

    def source(n: str) -> str:
        return programs.expand_includes(text) if n == name else orig(n)
    return orig, source


def run(specs: list[str], scene_path: Path, pages: list[int] | None, repeat: int) -> dict:
    from gpubake.exchange.gltf import load_gltf
    from gpubake.gl import programs
    from gpubake.gl.bake import GLBaker
    from gpubake.gl.session import GLSession
    from gpubake.layout import make_charts, pack_charts, page_inputs
    from gpubake.options import BakeOptions

    scene = load_gltf(scene_path)
    opts = BakeOptions()
    layout = pack_charts(scene, make_charts(scene, opts.layout), opts.layout)
    pages = list(range(0, layout.page_count, 16)) if pages is None else pages
    inps = {p: page_inputs(scene, layout, p) for p in pages}
    sizes = {p: tuple(int(v) for v in layout.page_sizes[p]) for p in pages}
    versions = []
    try:
        for spec in specs:
            _, name, text = version_text(spec)
            label = spec
            hinted = spec.endswith("+hint")
            orig, source = _patched_source(name, text)
            programs.shader_source = source  # compiled below, on each page's warm-up
            try:
                gl = GLSession()
                baker = GLBaker(gl, scene.materials, scene.textures)
                digests, hints = [], {}
                for p in pages:
                    page = baker.bake_page(p, sizes[p], inps[p].faces, inps[p].first)
                    if hinted:
                        hints[p] = page.owner.copy()
                        page = baker.bake_page(p, sizes[p], inps[p].faces, inps[p].first,
                                               owner_hint=hints[p])
                    h = hashlib.sha1(page.luminance.base.tobytes())
                    h.update(page.owner.tobytes())
                    digests.append(h.hexdigest())
            finally:
                programs.shader_source = orig
            versions.append({"label": label, "gl": gl, "baker": baker, "digests": digests,
                             "hints": hints, "times": {p: [] for p in pages}})
        for _ in range(repeat):
            for v in versions:
                v["gl"].make_current()
                for p in pages:
                    v["gl"].finish()
                    t = time.perf_counter()
                    v["baker"].bake_page(p, sizes[p], inps[p].faces, inps[p].first,
                                         owner_hint=v["hints"].get(p))
                    v["times"][p].append(time.perf_counter() - t)
    finally:
        for v in versions:
            v["gl"].make_current()
            v["baker"].release()
            v["gl"].release()
    first = versions[0]
    rows = []
    for v in versions:
        med = {p: statistics.median(v["times"][p]) for p in pages}
        rows.append({"label": v["label"], "median_s": med, "total_s": sum(med.values()),
                     "identical_to_first": v["digests"] == first["digests"]})
    for r in rows:
        r["ratio"] = r["total_s"] / rows[0]["total_s"]
    return {"scene": str(scene_path), "pages": pages, "repeat": repeat,
            "faces": {p: int(inps[p].faces.material.size) for p in pages}, "versions": rows}


def count_child(spec: str, pkl: Path, sync: Path) -> None:
    """Under valgrind (``--count``): warm up, then one draw between the sync files."""
    from gpubake.gl import programs
    from gpubake.gl.bake import GLBaker
    from gpubake.gl.session import GLSession

    _, name, text = version_text(spec)
    programs.shader_source = _patched_source(name, text)[1]
    mats, texs, size, faces, first = pickle.loads(pkl.read_bytes())
    gl = GLSession()
    baker = GLBaker(gl, mats, texs)
    hint = baker.bake_page(0, size, faces, first).owner  # compiles the first draw's variant
    baker.bake_page(0, size, faces, first, owner_hint=hint)  # and the redraw's
    _signal(sync, "ready", "go")
    baker.bake_page(0, size, faces, first, owner_hint=hint if spec.endswith("+hint") else None)
    _signal(sync, "done", "end")
    baker.release()
    gl.release()


def _signal(sync: Path, mine: str, theirs: str) -> None:
    (sync / mine).touch()
    while not (sync / theirs).exists():
        time.sleep(0.05)


def _wait(path: Path, proc: subprocess.Popen, what: str, log: Path | None = None) -> None:
    while not path.exists():
        if proc.poll() is not None:
            tail = log.read_text(errors="replace")[-3000:] if log is not None else ""
            raise RuntimeError(f"the valgrind child exited ({proc.returncode}) before "
                               f"{what}" + (f"; its log ends:\n{tail}" if tail else ""))
        time.sleep(0.2)


def parse_collected(text: str) -> int:
    """callgrind's ``Collected : N`` from its log."""
    m = re.search(r"Collected\s*:\s*(\d+)", text)
    if m is None:
        raise RuntimeError("callgrind printed no 'Collected' line:\n" + text[-2000:])
    return int(m.group(1))


def count_draw(spec: str, pkl: Path, work: Path) -> int:
    """Instructions (callgrind Ir) of one draw of the pickled page with ``spec``."""
    tag = hashlib.sha1(f"{spec}{pkl}".encode()).hexdigest()[:10]
    sync = work / f"sync-{tag}"
    sync.mkdir()
    log = work / f"callgrind-{tag}.log"
    cmd = ["valgrind", "--tool=callgrind", "--instr-atstart=no",
           f"--callgrind-out-file={work / f'callgrind-{tag}.out'}", sys.executable,
           str(Path(__file__).resolve()), "--count-child", spec, str(pkl), str(sync)]
    with log.open("w") as f:
        proc = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT, cwd=ROOT,
                                env={**os.environ, "LP_NUM_THREADS": "0"})
    try:
        _wait(sync / "ready", proc, "its warm-up draws", log)
        subprocess.run(["callgrind_control", "-i", "on", str(proc.pid)], check=True,
                       capture_output=True)
        (sync / "go").touch()
        _wait(sync / "done", proc, "its draw", log)
        subprocess.run(["callgrind_control", "-i", "off", str(proc.pid)], check=True,
                       capture_output=True)
        (sync / "end").touch()
        proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
    return parse_collected(log.read_text())


def run_count(specs: list[str], scene_path: Path, pages: list[int]) -> dict:
    """``--count``: instructions of one draw per page and version."""
    from gpubake.exchange.gltf import load_gltf
    from gpubake.layout import make_charts, pack_charts, page_inputs
    from gpubake.options import BakeOptions

    scene = load_gltf(scene_path)
    opts = BakeOptions()
    layout = pack_charts(scene, make_charts(scene, opts.layout), opts.layout)
    faces, ir = {}, {s: {} for s in specs}
    with tempfile.TemporaryDirectory(prefix="gpubake-ir-") as d:
        work = Path(d)
        for p in pages:
            inp = page_inputs(scene, layout, p)
            faces[p] = int(inp.faces.material.size)
            pkl = work / f"page{p}.pkl"
            pkl.write_bytes(pickle.dumps((scene.materials, scene.textures,
                                          tuple(int(v) for v in layout.page_sizes[p]),
                                          inp.faces, inp.first)))
            for spec in specs:
                print(f"  page {p}, {spec}: valgrind", file=sys.stderr)
                ir[spec][p] = count_draw(spec, pkl, work)
    rows = [{"label": s, "ir": ir[s], "total_ir": sum(ir[s].values())} for s in specs]
    for r in rows:
        r["ratio"] = r["total_ir"] / rows[0]["total_ir"]
    return {"scene": str(scene_path), "pages": pages, "faces": faces, "versions": rows,
            "count": True}


def _page_rows(res: dict, unit: str, cell, total) -> list[str]:
    """The per-page Markdown rows of a run: a column per version, ``cell(v, p)`` per
    page, ``total(v)`` in the last row."""
    vs = res["versions"]
    out = ["| page | faces | " + " | ".join(f"`{v['label']}` {unit}" for v in vs) + " |",
           "|---|---|" + "---|" * len(vs)]
    for p in res["pages"]:
        out.append(f"| {p} | {res['faces'][p]:,} | " + " | ".join(cell(v, p) for v in vs)
                   + " |")
    out.append("| **total** | | " + " | ".join(total(v) for v in vs) + " |")
    return out


def count_table(res: dict) -> str:
    return "\n".join(_page_rows(res, "Ir", lambda v, p: f"{v['ir'][p]:,}",
                                lambda v: f"**{v['total_ir']:,}** ({v['ratio']:.4f}x)"))


def table(res: dict) -> str:
    vs = res["versions"]
    out = _page_rows(res, "s", lambda v, p: f"{v['median_s'][p]:.3f}",
                     lambda v: f"**{v['total_s']:.3f}** ({v['ratio']:.3f}x)")
    out.append("")
    out.append("bit-identical to the first version: " + ", ".join(
        f"`{v['label']}` {'yes' if v['identical_to_first'] else 'NO'}" for v in vs[1:]))
    return "\n".join(out)


def main(argv=None) -> int:
    from bench_bake import machine, set_lp_threads

    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "--count-child":
        count_child(argv[1], Path(argv[2]), Path(argv[3]))
        return 0
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("versions", nargs="+", help="FILE@REV, FILE@work or FILE=PATH")
    ap.add_argument("--scene", type=Path)
    ap.add_argument("--pages", help="comma-separated page indices (default: every 16th)")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--count", action="store_true",
                    help="instructions of one draw under callgrind instead of seconds "
                         "(default page: 0)")
    a = ap.parse_args(argv)
    if len(a.versions) < 2:
        ap.error("give at least two versions")
    names = {version_text(s)[1] for s in a.versions}
    if len(names) != 1:
        ap.error(f"the versions must be of one shader file, got {sorted(names)}")
    print(f"LP_NUM_THREADS={set_lp_threads()}")
    scene = a.scene
    if scene is None:
        from gpubake.scenegen import generate_halls

        scene = Path(tempfile.gettempdir()) / "gpubake-bench" / "halls27_subdiv2.glb"
        if not scene.exists():  # the file bench_ab.py bakes
            scene.parent.mkdir(parents=True, exist_ok=True)
            generate_halls(scene, halls=27, subdiv=2)
    pages = [int(x) for x in a.pages.split(",")] if a.pages else None
    if a.count:
        res = run_count(a.versions, scene, pages or [0])
        res["machine"] = machine()
        print(count_table(res))
        if a.json:
            a.json.write_text(json.dumps(res, indent=1, default=str))
        return 0
    res = run(a.versions, scene, pages, a.repeat)
    res["machine"] = machine()
    m = res["machine"]
    print(f"{m.get('cpu')}, {m.get('cpus')} cores, LP_NUM_THREADS={m.get('LP_NUM_THREADS')}, "
          f"load {m.get('loadavg')}, {m.get('date')}, gpubake {m.get('commit')}")
    print(table(res))
    if a.json:
        a.json.write_text(json.dumps(res, indent=1, default=str))
    return 0 if all(v["identical_to_first"] for v in res["versions"]) else 3


if __name__ == "__main__":
    sys.path.insert(0, str(HERE))
    raise SystemExit(main())
