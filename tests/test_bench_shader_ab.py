"""bench/bench_shader_ab.py: versions of a shader file on the room, timed and compared
bit for bit (a changed lookup is seen; the sessions are released)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "bench"))

import bench_shader_ab  # noqa: E402

ROOM = ROOT / "gpubake" / "data" / "room.glb"


def test_version_specs(tmp_path):
    label, name, text = bench_shader_ab.version_text("texture.glsl@work")
    assert name == "texture.glsl" and text == (ROOT / "shaders" / "texture.glsl").read_text()
    f = tmp_path / "t.glsl"
    f.write_text("// x\n")
    assert bench_shader_ab.version_text(f"texture.glsl={f}") == (
        f"texture.glsl={f}", "texture.glsl", "// x\n")
    if subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"],
                      capture_output=True).returncode == 0:
        assert "sample_bilinear" in bench_shader_ab.version_text("texture.glsl@HEAD")[2]


def test_mixed_files_refused():
    with pytest.raises(SystemExit):
        bench_shader_ab.main(["texture.glsl@work", "bake.frag@work", "--scene", str(ROOM)])


@pytest.mark.gl
def test_same_and_changed_lookup_on_the_room(tmp_path, gl_session):
    work = (ROOT / "shaders" / "texture.glsl").read_text()
    # REPEAT's footprint taken backwards (the two texels of a pair swapped): a different
    # page wherever a textured face's bilinear weights mix two different texels
    bad = work.replace("return ivec2(pmod(i, n), 0);", "return ivec2(pmod(i, n), 1);")
    assert bad != work
    (tmp_path / "bad.glsl").write_text(bad)
    out = tmp_path / "r.json"
    rc = bench_shader_ab.main(["texture.glsl@work", "texture.glsl@work",
                               f"texture.glsl={tmp_path / 'bad.glsl'}", "--scene", str(ROOM),
                               "--pages", "0", "--repeat", "1", "--json", str(out)])
    res = json.loads(out.read_text())
    assert [v["identical_to_first"] for v in res["versions"]] == [True, True, False]
    assert rc == 3
    assert all(v["total_s"] > 0 for v in res["versions"])
    gl_session.make_current()  # the bench's sessions are gone; the tests' is current again


@pytest.mark.gl
def test_hinted_redraw_on_the_room(tmp_path, gl_session):
    """``+hint``: the redraw given the warm-up draw's owner map, the same bits."""
    out = tmp_path / "r.json"
    rc = bench_shader_ab.main(["bake.frag@work", "bake.frag@work+hint", "--scene", str(ROOM),
                               "--pages", "0", "--repeat", "1", "--json", str(out)])
    res = json.loads(out.read_text())
    assert rc == 0 and [v["label"] for v in res["versions"]] == ["bake.frag@work",
                                                                 "bake.frag@work+hint"]
    assert res["versions"][1]["identical_to_first"]
    gl_session.make_current()


def test_count_parses_callgrind_and_prints_the_table():
    """--count's parts that need no valgrind: the log's total and the table."""
    log = "==123== Events    : Ir\n==123== Collected : 1968745648\n==123==\n"
    assert bench_shader_ab.parse_collected(log) == 1968745648
    with pytest.raises(RuntimeError, match="no 'Collected'"):
        bench_shader_ab.parse_collected("==1== killed\n")
    res = {"pages": [0], "faces": {0: 12},
           "versions": [{"label": "bake.frag@HEAD", "ir": {0: 200}, "total_ir": 200,
                         "ratio": 1.0},
                        {"label": "bake.frag@work", "ir": {0: 150}, "total_ir": 150,
                         "ratio": 0.75}]}
    text = bench_shader_ab.count_table(res)
    assert "| 0 | 12 | 200 | 150 |" in text and "(0.7500x)" in text


@pytest.mark.slow
@pytest.mark.gl
@pytest.mark.skipif(subprocess.run(["which", "valgrind"], capture_output=True).returncode != 0,
                    reason="valgrind not installed")
def test_count_a_shader_change_on_a_small_page(tmp_path):
    """--count end to end on the 1-hall building's smallest page: a version with an extra
    loop of work per texel executes more instructions than the checkout's."""
    from gpubake.scenegen import generate_halls

    scene = tmp_path / "hall.glb"
    generate_halls(scene, halls=1, subdiv=1)
    heavier = tmp_path / "bake.frag"
    src = (ROOT / "shaders" / "bake.frag").read_text()
    heavier.write_text(src.replace("    o_lum = vec4(L, 1.0);",
                                   "    for (int k = 0; k < 20; ++k) L = sqrt(L * L + 1e-9);\n"
                                   "    o_lum = vec4(L, 1.0);"))
    res = bench_shader_ab.run_count(["bake.frag@work", f"bake.frag={heavier}"], scene, [0])
    assert res["versions"][1]["total_ir"] > res["versions"][0]["total_ir"] > 0
