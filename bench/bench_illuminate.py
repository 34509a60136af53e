"""Time ``gpubake illuminate`` per ``--quality`` preset on the built-in room (four
600 cd point lights in its lamp shades, as ``gpubake demo --illuminate``), and compare
the result with the room's stored illuminance (an independent path tracer, Blender
Cycles, with its own, unknown lamp power: a plausibility check, not a reference).

    python bench/bench_illuminate.py [--quality low,medium,high] [--json out.json]

Prints one row per preset: points traced, seconds (total and rtrace), and per surface
the ratio of mean E+ (this run / the stored maps). The lamp shades are left out of the
comparison: the stored E+ of their outer side folds in the light they transmit
(E+ ~ E_out + ktd/kd E_in), which the scene format's E+ does not.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from gpubake.exchange.container import read_container  # noqa: E402
from gpubake.radiance import IlluminateOptions, demo_lamps, illuminate  # noqa: E402
from gpubake.radiance.scene import raw_rows  # noqa: E402

ROOM = ROOT / "gpubake" / "data" / "room.glb"
SURFACES = ("floor", "ceiling", "wall0", "wall2", "tabletop", "painting")


def mean_e(path: Path) -> dict[str, float]:
    """Mean E+ (RGB mean) over the input vertices of each mesh (split copies left out)."""
    c = read_container(path)
    out = {}
    for m in c.json["meshes"]:
        attrs = m["primitives"][0]["attributes"]
        n = c.json["accessors"][attrs["POSITION"]]["count"]
        rows, acc = raw_rows(c, attrs["_ILLUMINANCE_POS"], "E+")
        e = rows.view(np.float32).reshape(acc["count"], 3)
        out[m["name"]] = float(e[:n].mean())
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quality", default="low,medium,high")
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    stored = mean_e(ROOM)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        lamps = Path(tmp) / "room_lamps.glb"
        lamps.write_bytes(demo_lamps(ROOM))
        for q in a.quality.split(","):
            out = Path(tmp) / f"room_{q}.glb"
            t = time.perf_counter()
            rep = illuminate(lamps, out, IlluminateOptions(quality=q, quiet=True),
                             overwrite=True)
            dt = time.perf_counter() - t
            got = mean_e(out)
            ratio = {s: got[s] / stored[s] for s in SURFACES}
            rows.append({"quality": q, "seconds": round(dt, 1),
                         "rtrace_s": rep["timings_s"]["rtrace"],
                         "points": rep["scene"]["points_traced"],
                         "rtrace": next(c["command"] for c in rep["commands"]
                                        if c["command"].startswith("rtrace")),
                         "ratio_to_stored": {k: round(v, 3) for k, v in ratio.items()}})
            print(f"{q:7s} {rows[-1]['points']:,} points  {dt:7.1f} s (rtrace "
                  f"{rows[-1]['rtrace_s']:.1f} s)  "
                  + "  ".join(f"{k} {v:.2f}" for k, v in ratio.items()), flush=True)
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
