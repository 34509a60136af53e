"""Does the GL skip an untaken branch? A full-screen shader with and without one.

    python bench/bench_llvmpipe_branches.py [--size 2048] [--repeat 9]

A 2048² RGBA32F full-screen pass whose fragment shader runs 40 chained double
divisions and square roots under ``if (cond)`` (or after ``if (!cond) discard;``, or as
the body of a loop that runs once where ``cond`` holds, none times elsewhere), for
conditions true for every fragment, for none, for one column in 64 and in 1024, and a
version without the block. On a GPU (and in a renderer that jumps over blocks no lane
takes) the never-true versions cost what the one without the block costs; Mesa 22.3's
llvmpipe turns control flow into lane masks and runs every block for every fragment
(BENCHMARKS.md, section 10, 2026-12-23 late night): a shader's cost there is the sum
of all its code, taken or not. Prints the median milliseconds of each version.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

VS = """#version 450 core
void main() {
    vec2 p = vec2(float((gl_VertexID << 1) & 2), float(gl_VertexID & 2));
    gl_Position = vec4(p * 2.0 - 1.0, 0.0, 1.0);
}"""
HEAVY = "".join(f"        d = sqrt(d / (d + {i}.5lf)) + 1.0lf;\n" for i in range(40))
CONDS = {"every fragment": "c.x >= 0.0", "none": "c.x < -1.0",
         "one column in 64": "(int(c.x) & 63) == 0", "one column in 1024": "(int(c.x) & 1023) == 5"}


MODES = ("if", "discard", "loop")


def fragment(cond: str | None, mode: str) -> str:
    if cond is None:
        body = ""
    elif mode == "if":
        body = f"    if ({cond}) {{\n{HEAVY}    }}\n"
    elif mode == "loop":  # a loop's exit is a real branch in llvmpipe: is its body skipped?
        body = f"    for (int k = 0; k < (({cond}) ? 1 : 0); ++k) {{\n{HEAVY}    }}\n"
    else:
        body = f"    if (!({cond})) discard;\n{HEAVY}"
    return ("#version 450 core\nout vec4 o;\nuniform float u;\nvoid main() {\n"
            "    vec2 c = gl_FragCoord.xy;\n    double d = double(c.x * u);\n"
            + body + "    o = vec4(float(d), c, 1.0);\n}\n")


def run(size: int, repeat: int) -> list[tuple[str, float]]:
    from gpubake.gl.session import GLSession

    gl = GLSession()
    ctx = gl.make_current()
    tex = ctx.texture((size, size), 4, dtype="f4")
    fbo = ctx.framebuffer([tex])
    cases = [("no block", None, "if")] + [
        (f"{mode}, taken by {name}", cond, mode) for mode in MODES
        for name, cond in CONDS.items()]
    progs = []
    for label, cond, mode in cases:
        prog = ctx.program(vertex_shader=VS, fragment_shader=fragment(cond, mode))
        prog["u"].value = 1.0
        progs.append((label, prog, ctx.vertex_array(prog, [])))
    times: dict[str, list[float]] = {label: [] for label, _, _ in progs}
    fbo.use()
    for _, _, vao in progs:
        vao.render(vertices=3)
    ctx.finish()
    for _ in range(repeat):  # versions interleaved: the machine's speed drifts
        for label, _, vao in progs:
            t = time.perf_counter()
            vao.render(vertices=3)
            ctx.finish()
            times[label].append(time.perf_counter() - t)
    gl.release_objects(*(v for _, _, v in progs), *(p for _, p, _ in progs), fbo, tex)
    gl.release()
    return [(label, 1000 * statistics.median(ts)) for label, ts in times.items()]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=2048)
    ap.add_argument("--repeat", type=int, default=9)
    a = ap.parse_args(argv)
    sys.path.insert(0, str(HERE))
    from bench_bake import machine, renderer, set_lp_threads

    print(f"LP_NUM_THREADS={set_lp_threads()}; {renderer()}; {machine()['date']}")
    print("| shader | ms (median) |\n|---|---|")
    for label, ms in run(a.size, a.repeat):
        print(f"| {label} | {ms:.1f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
