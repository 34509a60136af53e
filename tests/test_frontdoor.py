"""The front door: what a user meets at the command line.

Data safety (nothing a user owns is replaced, a failed / full-disk / interrupted bake
leaves the previous output as it was), error messages and exit codes (no traceback),
option combinations that would be silently ignored (the same rules on the command line,
in batch manifests and in the HTTP service), warnings and progress on stderr.

End-to-end cases run ``python -m gpubake`` as a subprocess; cases that inject faults
call :func:`gpubake.cli.main.main` in-process. In-process bakes use a tiny synthetic
scene and the NumPy reference backend (no OpenGL); the room bakes are marked ``gl``.
"""

from __future__ import annotations

import base64
import errno
import hashlib
import json
import os
import pathlib
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from gpubake.synth import (
    MaterialSpec,
    MeshSpec,
    SceneSpec,
    TextureSpec,
    build_gltf,
    quad_grid,
    write_scene,
)

ROOT = Path(__file__).resolve().parent.parent
# a quick room bake (about 1 s on llvmpipe)
FAST = ["--atlas-size", "512", "--texel-size", "0.1", "--max-error", "0", "-q"]
# a quick bake of the tiny synthetic scene without OpenGL
REF = ["--backend", "reference", "--atlas-size", "64", "--texel-size", "0.1",
       "--max-error", "0", "-q"]
NOSPACE = "no space left on the device writing"


# ---------------------------------------------------------------- helpers
def cli(*args, cwd=None, timeout=180, env=None) -> subprocess.CompletedProcess:
    """``python -m gpubake ARGS`` (stdout/stderr captured as text)."""
    e = {k: v for k, v in os.environ.items() if k != "GPUBAKE_DEBUG"}
    e["PYTHONPATH"] = str(ROOT) + os.pathsep + e.get("PYTHONPATH", "")
    e.update(env or {})
    return subprocess.run([sys.executable, "-m", "gpubake", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=timeout, env=e)


def inproc(capsys, monkeypatch, *args) -> tuple[int, str, str]:
    """``gpubake ARGS`` in this process: (exit code, stdout, stderr)."""
    from gpubake.cli.main import main

    monkeypatch.setenv("GPUBAKE_TUNE_MEMORY", "0")  # leave this process's malloc alone
    monkeypatch.delenv("GPUBAKE_DEBUG", raising=False)
    capsys.readouterr()
    try:
        code = main([str(a) for a in args])
    except SystemExit as exc:  # argparse
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


def clean(err: str) -> None:
    """No traceback (or Python's last-words) in a user's stderr."""
    assert "Traceback" not in err, err
    assert "Exception ignored" not in err, err
    assert 'File "' not in err, err


def snapshot(folder: Path) -> dict[str, str]:
    """relative path -> SHA-256 of every file under ``folder`` (plus the folders)."""
    out = {}
    for p in sorted(Path(folder).rglob("*")):
        rel = p.relative_to(folder).as_posix()
        out[rel] = hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "<dir>"
    return out


def leftovers(parent: Path) -> list[str]:
    """Staging / old-output / temporary leftovers in ``parent``."""
    names = os.listdir(parent)
    return sorted(n for n in names if re.match(r"^\..+\.(partial|old)-\d+(-[0-9a-f]+)?$", n)
                  or n.endswith(".tmp"))


def tiny_scene(path: Path, lux: float = 100.0, nan: bool = False, name: str = "floor") -> Path:
    """A 2x2 quad grid with per-vertex illuminance (one atlas page)."""
    pos, tri = quad_grid(2, 2)
    ep = np.full((pos.shape[0], 3), lux) * (1.0 + pos[:, :1])
    if nan:
        ep[1, 1] = np.nan
    mesh = MeshSpec(positions=pos, indices=tri, e_pos=ep, uv1=pos[:, :2].copy(), name=name)
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_scene(path, SceneSpec(meshes=[mesh]), buffers="datauri")


def textured_gltf_external(folder: Path) -> Path:
    """``folder/scene.gltf`` with its buffer and its texture PNG in ``folder/res/``."""
    from gpubake.synth import encode_image

    pos, tri = quad_grid(2, 2)
    ep = np.full((pos.shape[0], 3), 50.0)
    tex = TextureSpec(pixels=np.full((8, 8, 3), 180, np.uint8))
    mesh = MeshSpec(positions=pos, indices=tri, e_pos=ep, uv0=pos[:, :2].copy(),
                    uv1=pos[:, :2].copy(), name="wall")
    doc, blob = build_gltf(SceneSpec(meshes=[mesh], materials=[MaterialSpec(texture=0)],
                                     textures=[tex]))
    res = folder / "res"
    res.mkdir(parents=True)
    (res / "scene.bin").write_bytes(blob)
    (res / "tex.png").write_bytes(encode_image(tex))
    doc["buffers"][0]["uri"] = "res/scene.bin"
    doc["images"] = [{"uri": "res/tex.png"}]
    path = folder / "scene.gltf"
    path.write_text(json.dumps(doc))
    return path


def dead_pid() -> int:
    pid = 999999  # above the usual pid_max
    while True:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return pid
        except PermissionError:
            pass
        pid += 1


@pytest.fixture()
def tiny(tmp_path) -> Path:
    return tiny_scene(tmp_path / "scenes" / "tiny.gltf")


@pytest.fixture()
def table(tmp_path) -> Path:
    p = tmp_path / "table.json"
    p.write_text(json.dumps({"bands": [{"min": 0, "max": 100, "color": "#2b83ba"},
                                       {"min": 100, "max": 1000, "color": "#fdae61"}]}))
    return p


# ================================================================ 1-4: data safety
@pytest.mark.gl
def test_folder_with_user_file_is_refused(tmp_path):
    victim = tmp_path / "victim"
    victim.mkdir()
    (victim / "notes.txt").write_text("my notes\n")
    r = cli("demo", "-o", victim, *FAST)
    assert r.returncode == 2, r.stderr
    assert "notes.txt" in r.stderr and "--overwrite" in r.stderr, r.stderr
    clean(r.stderr)
    assert (victim / "notes.txt").read_text() == "my notes\n"
    assert sorted(os.listdir(victim)) == ["notes.txt"]
    assert leftovers(tmp_path) == []


@pytest.mark.gl
def test_folder_with_user_file_replaced_with_overwrite(tmp_path):
    victim = tmp_path / "victim"
    victim.mkdir()
    (victim / "notes.txt").write_text("my notes\n")
    r = cli("demo", "-o", victim, "--overwrite", *FAST)
    assert r.returncode == 0, r.stderr
    clean(r.stderr)
    assert not (victim / "notes.txt").exists()
    assert (victim / "report.json").is_file() and (victim / "room.wrl").is_file()
    assert leftovers(tmp_path) == []


def test_output_above_cwd_is_refused(tmp_path):
    here = tmp_path / "here"
    scene = tiny_scene(here / "scene.glb")
    before = scene.read_bytes()
    r = cli("bake", "scene.glb", "-o", "../here", *REF, cwd=here)
    assert r.returncode == 2, r.stderr
    clean(r.stderr)
    assert scene.read_bytes() == before
    assert sorted(os.listdir(here)) == ["scene.glb"]
    assert leftovers(tmp_path) == []


def test_output_cwd_dot_is_refused(tmp_path, tiny):
    work = tmp_path / "work"
    work.mkdir()
    (work / "keep.txt").write_text("x")
    for extra in ([], ["--overwrite"]):
        r = cli("bake", tiny, "-o", ".", *REF, *extra, cwd=work)
        assert r.returncode == 2, r.stderr
        assert "current folder" in r.stderr, r.stderr
        clean(r.stderr)
    assert sorted(os.listdir(work)) == ["keep.txt"]
    assert leftovers(tmp_path) == []


def test_output_folder_of_the_scene_is_refused_even_with_overwrite(tmp_path, tiny):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    before = snapshot(tiny.parent)
    r = cli("bake", tiny, "-o", tiny.parent, "--overwrite", *REF, cwd=elsewhere)
    assert r.returncode == 2, r.stderr
    assert "input" in r.stderr, r.stderr
    clean(r.stderr)
    assert snapshot(tiny.parent) == before
    assert leftovers(tmp_path) == []


@pytest.mark.parametrize("target", ["res", "."], ids=["referenced-subfolder", "scene-folder"])
def test_output_folder_holding_a_referenced_file_is_refused(tmp_path, target):
    folder = tmp_path / "s"
    scene = textured_gltf_external(folder)
    before = snapshot(folder)
    out = (folder / target).resolve()
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    r = cli("bake", scene, "-o", out, "--overwrite", *REF, cwd=elsewhere)
    assert r.returncode == 2, r.stderr
    assert "input" in r.stderr and "--overwrite does not change this" in r.stderr, r.stderr
    clean(r.stderr)
    assert snapshot(folder) == before
    assert leftovers(folder) == [] and leftovers(tmp_path) == []


def test_output_that_is_a_file_is_refused(tmp_path, tiny):
    f = tmp_path / "some_file"
    f.write_bytes(b"precious\n")
    r = cli("bake", tiny, "-o", f, *REF)
    assert r.returncode == 2, r.stderr
    assert "some_file" in r.stderr, r.stderr
    clean(r.stderr)
    assert f.read_bytes() == b"precious\n"
    assert not list(tmp_path.glob(".some_file.partial-*"))
    assert leftovers(tmp_path) == []


@pytest.mark.parametrize("command", ["bake", "batch"])
def test_output_below_a_file_is_an_option_error(tmp_path, tiny, command):
    f = tmp_path / "some_file"
    f.write_bytes(b"precious\n")
    target, out = (tiny, f / "sub") if command == "bake" else (tiny.parent, f)
    r = cli(command, target, "-o", out, *REF)
    assert r.returncode == 2, r.stderr
    assert "is a file, not a folder" in r.stderr, r.stderr
    clean(r.stderr)
    assert f.read_bytes() == b"precious\n" and leftovers(tmp_path) == []


def test_rebake_into_previous_output_needs_no_overwrite(tmp_path, tiny):
    out = tmp_path / "out"
    r = cli("bake", tiny, "-o", out, *REF)
    assert r.returncode == 0, r.stderr
    r = cli("bake", tiny, "-o", out, *REF, "--hdr")
    assert r.returncode == 0, r.stderr
    clean(r.stderr)
    assert (out / "atlas_000.exr").is_file()
    assert leftovers(tmp_path) == []


def test_previous_output_plus_user_file_is_refused(tmp_path, tiny):
    out = tmp_path / "out"
    r = cli("bake", tiny, "-o", out, *REF)
    assert r.returncode == 0, r.stderr
    (out / "extra.txt").write_text("mine")
    before = snapshot(out)
    r = cli("bake", tiny, "-o", out, *REF)
    assert r.returncode == 2, r.stderr
    assert "extra.txt" in r.stderr and "--overwrite" in r.stderr, r.stderr
    clean(r.stderr)
    assert snapshot(out) == before
    assert leftovers(tmp_path) == []


def test_symlinked_input_inside_the_output_is_refused_even_with_overwrite(tmp_path, tiny):
    """The scene given as a link inside -o: replacing the folder would delete the link."""
    out = tmp_path / "out"
    out.mkdir()
    link = out / "tiny.gltf"
    link.symlink_to(tiny)
    r = cli("bake", link, "-o", out, "--overwrite", *REF)
    assert r.returncode == 2, r.stderr
    assert "input" in r.stderr, r.stderr
    clean(r.stderr)
    assert link.is_symlink() and sorted(os.listdir(out)) == ["tiny.gltf"]
    assert leftovers(tmp_path) == []


def test_viewer_assets_folder_is_an_input(tmp_path, tiny):
    """--viewer-assets names a folder the bake reads: never replaced, even with
    --overwrite (as the scene's folder)."""
    site = tmp_path / "web" / "site"
    (site / "node_modules" / "x_ite").mkdir(parents=True)
    (site / "package.json").write_text("{}")
    before = snapshot(site)
    for where in (site, site.parent):
        r = cli("bake", tiny, "-o", where, "--format", "vrml,html", "--viewer-assets", site,
                "--overwrite", *REF, cwd=tiny.parent)
        assert r.returncode == 2, r.stderr
        assert "input" in r.stderr, r.stderr
        clean(r.stderr)
    assert snapshot(site) == before


@pytest.mark.parametrize("name", ["index.html", "legend.png"])
def test_page_and_legend_names_are_a_users_files_unless_the_report_lists_them(
        tmp_path, tiny, name):
    out = tmp_path / "out"
    r = cli("bake", tiny, "-o", out, *REF)
    assert r.returncode == 0, r.stderr
    (out / name).write_text("mine\n")
    before = snapshot(out)
    r = cli("bake", tiny, "-o", out, *REF)
    assert r.returncode == 2, r.stderr
    assert name in r.stderr and "--overwrite" in r.stderr, r.stderr
    clean(r.stderr)
    assert snapshot(out) == before


def test_false_colour_output_with_its_legend_is_rebaked(tmp_path, tiny, table):
    """The legend is listed by the report (and recognised in reports that only name the
    table in their options): a second bake needs no --overwrite."""
    out = tmp_path / "out"
    for _ in range(2):
        r = cli("bake", tiny, "-o", out, "--false-color", table, *REF)
        assert r.returncode == 0, r.stderr
    rep = json.loads((out / "report.json").read_text())
    assert rep["atlases"]["legend"] == "legend.png" and (out / "legend.png").is_file()
    del rep["atlases"]["legend"]  # as an earlier version wrote it
    (out / "report.json").write_text(json.dumps(rep))
    r = cli("bake", tiny, "-o", out, "--false-color", table, *REF)
    assert r.returncode == 0, r.stderr


def _manifest(tmp_path, rows) -> Path:
    m = tmp_path / "jobs.json"
    m.write_text(json.dumps(rows))
    return m


@pytest.mark.parametrize("where, overwrite", [
    ("scene", False), ("scene", True), ("manifest", False), ("manifest", True),
    ("texture", True), ("user-file", False), ("default-user-file", False)])
def test_batch_report_never_replaces_a_users_file(tmp_path, where, overwrite):
    """Only a previous batch report is replaced; --overwrite allows a user's file, never
    an input (the scene, a file it references, the manifest)."""
    scene = textured_gltf_external(tmp_path / "in")
    manifest = _manifest(tmp_path, [{"scene": "in/scene.gltf", "output": "o"}])
    notes = tmp_path / "notes.json"
    notes.write_text('{"mine": 1}\n')
    report = {"scene": scene, "manifest": manifest, "texture": scene.parent / "res" / "tex.png",
              "user-file": notes, "default-user-file": tmp_path / "batch.json"}[where]
    if where == "default-user-file":
        report.write_text("my own batch.json\n")
    before = snapshot(tmp_path)
    extra = [] if where == "default-user-file" else ["--report", report]
    r = cli("batch", manifest, *extra, *REF, *(["--overwrite"] if overwrite else []))
    assert r.returncode == 2, r.stderr
    assert str(report.name) in r.stderr and "batch report" in r.stderr, r.stderr
    if overwrite:
        assert "an input of this batch" in r.stderr, r.stderr
    clean(r.stderr)
    assert snapshot(tmp_path) == before  # nothing baked, nothing replaced


def test_batch_report_over_a_users_file_with_overwrite(tmp_path):
    tiny_scene(tmp_path / "s.glb")
    manifest = _manifest(tmp_path, [{"scene": "s.glb", "output": "o"}])
    notes = tmp_path / "notes.json"
    notes.write_text('{"mine": 1}\n')
    r = cli("batch", manifest, "--report", notes, "--overwrite", *REF)
    assert r.returncode == 0, r.stderr
    assert json.loads(notes.read_text())["scenes"][0]["status"] == "ok"


def test_batch_report_replaces_its_previous_report_only(tmp_path):
    tiny_scene(tmp_path / "s.glb")
    manifest = _manifest(tmp_path, [{"scene": "s.glb", "output": "o"}])
    rep = tmp_path / "reports" / "run.json"
    rep.parent.mkdir()
    for _ in range(2):
        r = cli("batch", manifest, "--report", rep, *REF)
        assert r.returncode == 0, r.stderr
    assert [s["status"] for s in json.loads(rep.read_text())["scenes"]] == ["skipped"]
    r = cli("batch", manifest, "--report", tmp_path / "o" / "batch.json", *REF)
    assert r.returncode == 2 and "inside the output" in r.stderr, r.stderr
    clean(r.stderr)


def test_batch_output_never_holds_another_rows_inputs_or_the_manifest(tmp_path):
    """Row a's output is the folder of files row b's scene references; another
    manifest's row writes the manifest's own folder: those rows fail (exit 2 in the
    report), nothing is deleted, even with --overwrite."""
    tiny_scene(tmp_path / "a.gltf")
    textured_gltf_external(tmp_path / "tx")
    manifest = _manifest(tmp_path, [{"scene": "a.gltf", "output": "tx/res"},
                                    {"scene": "tx/scene.gltf", "output": "out/b"}])
    m2 = tmp_path / "m2"
    m2.mkdir()
    (m2 / "jobs.json").write_text(json.dumps([{"scene": str(tmp_path / "a.gltf"),
                                                "output": "."}]))
    before = snapshot(tmp_path)
    for jobs, status, bad in ((manifest, ["failed", "ok"], "res"), (m2 / "jobs.json",
                                                                    ["failed"], "jobs.json")):
        rep = tmp_path / "rep" / f"{jobs.parent.name}.json"
        r = cli("batch", jobs, "--overwrite", "--report", rep, *REF)
        assert r.returncode == 1, r.stderr
        clean(r.stderr)
        rows = json.loads(rep.read_text())["scenes"]
        assert [row["status"] for row in rows] == status, rows
        assert rows[0]["exit_code"] == 2 and "an input of this batch" in rows[0]["error"]
        assert bad in rows[0]["error"], rows[0]
    after = snapshot(tmp_path)
    assert {k: v for k, v in after.items() if k in before} == before  # all still there


@pytest.mark.parametrize("args", [["-o", "ROOT", "--report", "FILE/b.json"], ["-o", "FILE/x"]],
                         ids=["report-below-a-file", "outroot-below-a-file"])
def test_batch_paths_below_a_file_fail_before_any_bake(tmp_path, args):
    scenes = tmp_path / "scenes"
    tiny_scene(scenes / "a.gltf")
    f = tmp_path / "afile"
    f.write_text("x")
    words = [w.replace("ROOT", str(tmp_path / "root")).replace("FILE", str(f)) for w in args]
    r = cli("batch", scenes, *words, *REF)
    assert r.returncode == 2, r.stderr
    assert "is a file, not a folder" in r.stderr, r.stderr
    clean(r.stderr)
    assert not (tmp_path / "root").exists() and f.read_text() == "x"


def test_manifest_row_overrides_a_default_under_its_other_name(tmp_path):
    from gpubake.batch import load_jobs
    from gpubake.errors import OptionError
    from gpubake.options import build_options

    tiny_scene(tmp_path / "a.gltf")
    m = tmp_path / "jobs.json"
    m.write_text(json.dumps({"defaults": {"formats": "vrml", "layout.atlas_size": 128,
                                          "no_collision": True},
                             "scenes": [{"scene": "a.gltf", "output": "o",
                                         "options": {"format": "gltf", "atlas-size": 64,
                                                     "collision": True}}]}))
    (e,) = load_jobs(m, None)
    o = build_options(e.overrides)
    assert o.formats == ("gltf",) and o.layout.atlas_size == 64 and o.collision is True
    m.write_text(json.dumps({"scenes": [{"scene": "a.gltf", "options": {
        "format": "gltf", "formats": "vrml"}}]}))
    with pytest.raises(OptionError, match="entry 0: 'format' and 'formats' name the same"):
        load_jobs(m, None)


def test_view_stops_on_sigterm(tmp_path, tiny):
    out = tmp_path / "out"
    r = cli("bake", tiny, "-o", out, "--format", "vrml,html", *REF)
    assert r.returncode == 0, r.stderr
    env = {k: v for k, v in os.environ.items() if k != "GPUBAKE_DEBUG"}
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    proc = subprocess.Popen([sys.executable, "-m", "gpubake", "view", str(out), "--port", "0"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        line = proc.stdout.readline()
        assert line.startswith("serving"), line
        proc.send_signal(signal.SIGTERM)
        rest, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    assert "stopped" in rest, rest
    clean(err)


@pytest.mark.parametrize("rows, message", [
    ([{"scene": "a.glb", "output": "o"}, {"scene": "b.glb", "output": "o/inner"}],
     "lies inside the output"),
    ([{"scene": "a.glb", "output": "o"}, {"scene": "o/b.glb", "output": "p"}],
     "would contain the scene"),
    ([{"scene": "a.glb", "output": 5}], "entry 0: \"output\" must be a folder path"),
], ids=["nested", "scene-inside", "not-a-path"])
def test_batch_manifest_outputs_that_would_lose_files_are_refused(tmp_path, rows, message):
    for name in ("a.glb", "b.glb", "o/b.glb"):
        tiny_scene(tmp_path / name)
    manifest = _manifest(tmp_path, rows)
    before = snapshot(tmp_path)
    r = cli("batch", manifest, "--overwrite", "--force", *REF)
    assert r.returncode == 2, r.stderr
    assert message in r.stderr, r.stderr
    clean(r.stderr)
    assert snapshot(tmp_path) == before


# ================================================================ 5: no space left
def _enospc(path) -> OSError:
    return OSError(errno.ENOSPC, "No space left on device", os.fspath(path))


def _assert_nospace(code: int, err: str) -> None:
    assert code == 8, err
    m = re.search(NOSPACE + r" (\S+)", err)
    assert m, err
    assert "/" in m.group(1), err  # a path
    clean(err)


def _previous_output(capsys, monkeypatch, tiny, out) -> dict:
    code, _, err = inproc(capsys, monkeypatch, "bake", tiny, "-o", out, *REF)
    assert code == 0, err
    return snapshot(out)


def test_enospc_in_page_spill(tmp_path, tiny, capsys, monkeypatch):
    out = tmp_path / "out"
    before = _previous_output(capsys, monkeypatch, tiny, out)
    calls = []

    def save(file, *a, **k):
        calls.append(file)
        raise _enospc(file)

    monkeypatch.setattr("gpubake.pagestore._save", save)
    code, _, err = inproc(capsys, monkeypatch, "bake", tiny, "-o", out, *REF,
                          "--page-memory", "0")
    assert calls, "no page was spilled with --page-memory 0"
    _assert_nospace(code, err)
    assert snapshot(out) == before
    assert leftovers(tmp_path) == []


def test_enospc_writing_images(tmp_path, tiny, capsys, monkeypatch):
    out = tmp_path / "out"
    before = _previous_output(capsys, monkeypatch, tiny, out)

    def write_image(path, *a, **k):
        raise _enospc(path)

    monkeypatch.setattr("gpubake.pipeline.write_image", write_image)
    code, _, err = inproc(capsys, monkeypatch, "bake", tiny, "-o", out, *REF)
    _assert_nospace(code, err)
    assert ".png" in err or ".exr" in err, err
    assert snapshot(out) == before
    assert leftovers(tmp_path) == []


def test_enospc_writing_report_json(tmp_path, tiny, capsys, monkeypatch):
    out = tmp_path / "out"
    before = _previous_output(capsys, monkeypatch, tiny, out)
    real = pathlib.Path.write_bytes

    def write_bytes(self, data):
        if self.name == "report.json":
            raise _enospc(self)
        return real(self, data)

    monkeypatch.setattr(pathlib.Path, "write_bytes", write_bytes)
    code, _, err = inproc(capsys, monkeypatch, "bake", tiny, "-o", out, *REF)
    _assert_nospace(code, err)
    assert "report.json" in err, err
    assert snapshot(out) == before
    assert leftovers(tmp_path) == []


@pytest.mark.parametrize("where", ["os.replace", "write_json_atomic"])
def test_enospc_writing_batch_json(tmp_path, tiny, capsys, monkeypatch, where):
    root = tmp_path / "outroot"
    code, _, err = inproc(capsys, monkeypatch, "batch", tiny.parent, "-o", root, *REF)
    assert code == 0, err
    assert (root / "batch.json").is_file() and (root / "tiny" / "report.json").is_file()
    before = snapshot(root)
    if where == "os.replace":
        real = os.replace

        def replace(src, dst, *a, **k):
            if os.path.basename(os.fspath(dst)) == "batch.json":
                raise _enospc(dst)
            return real(src, dst, *a, **k)

        monkeypatch.setattr(os, "replace", replace)
    else:
        import gpubake.batch

        real_w = gpubake.batch.write_json_atomic

        def write_json_atomic(path, doc, *a, **k):
            if Path(path).name == "batch.json":
                raise _enospc(path)
            return real_w(path, doc, *a, **k)

        monkeypatch.setattr(gpubake.batch, "write_json_atomic", write_json_atomic)
    code, _, err = inproc(capsys, monkeypatch, "batch", tiny.parent, "-o", root, *REF)
    _assert_nospace(code, err)
    assert "batch.json" in err, err
    assert snapshot(root) == before
    assert leftovers(root) == [] and leftovers(tmp_path) == []


@pytest.fixture()
def small_tmpfs(tmp_path):
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    try:
        r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=3m", "tmpfs", str(mnt)],
                           capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired) as exc:
        pytest.skip(f"cannot mount a tmpfs: {exc}")
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs: {r.stderr.strip() or r.returncode}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", str(mnt)], capture_output=True, timeout=30)


@pytest.mark.gl
def test_enospc_real_small_tmpfs(small_tmpfs):
    out = small_tmpfs / "out"
    r = cli("demo", "-o", out, "-q", "--max-error", "0")  # atlas 2048: > 3 MB of PNG
    assert r.returncode == 8, (r.returncode, r.stderr)
    assert NOSPACE in r.stderr, r.stderr
    clean(r.stderr)
    assert os.listdir(small_tmpfs) == []  # no output, nothing partial


@pytest.mark.gl
def test_enospc_real_small_tmpfs_in_page_spill(small_tmpfs):
    """A float page spilled to a full disk: the same message as any full disk (NumPy's
    own writer raised one without an errno)."""
    out = small_tmpfs / "out"
    r = cli("demo", "-o", out, "-q", "--max-error", "0", "--page-spill", "disk",
            "--page-memory", "0")  # a 64 MB float page onto 3 MB
    assert r.returncode == 8, (r.returncode, r.stderr)
    assert NOSPACE in r.stderr and ".npy" in r.stderr, r.stderr
    clean(r.stderr)
    assert os.listdir(small_tmpfs) == []


# ================================================================ 6: Ctrl-C
@pytest.mark.gl
@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)],
                         ids=["ctrl-c", "sigterm"])
def test_ctrl_c_leaves_previous_output(tmp_path, sig, code):
    out = tmp_path / "out"
    r = cli("demo", "-o", out, *FAST)
    assert r.returncode == 0, r.stderr
    before = snapshot(out)
    env = {k: v for k, v in os.environ.items() if k != "GPUBAKE_DEBUG"}
    proc = subprocess.Popen([sys.executable, "-m", "gpubake", "demo", "-o", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env)
    seen = []
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            line = proc.stderr.readline()
            if not line:
                break
            seen.append(line)
            if line.startswith("gpubake: layout:"):
                break
        assert seen and seen[-1].startswith("gpubake: layout:"), "".join(seen)
        proc.send_signal(sig)
        _, rest = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    err = "".join(seen) + rest
    assert proc.returncode == code, err
    clean(err)
    assert "KeyboardInterrupt" not in err and "as it was before" in err, err
    assert snapshot(out) == before
    assert leftovers(tmp_path) == []


def test_interrupt_after_an_output_is_in_place_says_so(tmp_path, monkeypatch, capsys):
    """An interrupt after a folder was swapped into place (the summary being printed, the
    next scene of a batch) names the complete outputs instead of claiming none changed."""
    import argparse

    from gpubake import outdir
    from gpubake.cli.main import run

    out = tmp_path / "out"

    def command(a):
        tmp = outdir.stage_dir(out)
        outdir.commit_dir(tmp, out)
        raise KeyboardInterrupt

    assert run(argparse.Namespace(func=command)) == 130
    err = capsys.readouterr().err
    assert f"complete before it: {out}" in err, err
    assert run(argparse.Namespace(func=lambda a: (_ for _ in ()).throw(KeyboardInterrupt))) \
        == 130
    assert "as it was before this command" in capsys.readouterr().err


# ================================================================ 7: batch sweeps leftovers
def test_batch_sweeps_dead_partials_of_skipped_scenes(tmp_path):
    scenes = tmp_path / "scenes"
    tiny_scene(scenes / "room.glb")
    root = tmp_path / "outroot"
    r = cli("batch", scenes, "-o", root, *REF)
    assert r.returncode == 0, r.stderr
    pid = dead_pid()
    stale = root / f".room.partial-{pid}"
    stale.mkdir()
    (stale / "atlas_000.png").write_bytes(b"half")
    old = root / f".room.old-{pid}"
    old.mkdir()
    r = cli("batch", scenes, "-o", root, *REF)
    assert r.returncode == 0, r.stderr
    clean(r.stderr)
    doc = json.loads((root / "batch.json").read_text())
    assert [s["status"] for s in doc["scenes"]] == ["skipped"]
    assert not stale.exists() and not old.exists()
    assert leftovers(root) == []


def test_quiet_batch_still_names_its_failed_scenes(tmp_path):
    scenes = tmp_path / "scenes"
    tiny_scene(scenes / "good.gltf")
    (scenes / "bad.glb").write_bytes(b"not a glb at all")
    r = cli("batch", scenes, "-o", tmp_path / "root", "-q", *REF)
    assert r.returncode == 1, r.stderr
    lines = r.stderr.splitlines()
    assert len(lines) == 1 and "bad.glb" in lines[0] and "exit 3" in lines[0], r.stderr
    assert r.stdout == ""
    clean(r.stderr)


def test_batch_keeps_partials_of_live_processes(tmp_path):
    scenes = tmp_path / "scenes"
    tiny_scene(scenes / "room.glb")
    root = tmp_path / "outroot"
    r = cli("batch", scenes, "-o", root, *REF)
    assert r.returncode == 0, r.stderr
    live = root / f".room.partial-{os.getpid()}"  # this test process: alive
    live.mkdir()
    r = cli("batch", scenes, "-o", root, *REF)
    assert r.returncode == 0, r.stderr
    assert live.is_dir()


# ================================================================ 8: errors and messages
def test_bake_folder_points_to_batch(tmp_path, tiny):
    r = cli("bake", tiny.parent, "-o", tmp_path / "out")
    assert r.returncode == 3, r.stderr
    assert "gpubake batch" in r.stderr, r.stderr
    clean(r.stderr)
    assert not (tmp_path / "out").exists()


def test_bake_obj_is_not_gltf(tmp_path):
    obj = tmp_path / "model.obj"
    obj.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    r = cli("bake", obj, "-o", tmp_path / "out")
    assert r.returncode == 3, r.stderr
    assert re.search(r"not (a )?glTF", r.stderr), r.stderr
    assert ".glb" in r.stderr and ".gltf" in r.stderr, r.stderr
    clean(r.stderr)


def test_batch_dask_unreachable(tmp_path, tiny):
    pytest.importorskip("distributed")
    r = cli("batch", tiny.parent, "-o", tmp_path / "root", "--dask", "tcp://127.0.0.1:1",
            env={"GPUBAKE_DASK_TIMEOUT": "3"}, timeout=120)
    assert r.returncode == 2, r.stderr
    assert "127.0.0.1:1" in r.stderr, r.stderr
    clean(r.stderr)


@pytest.mark.parametrize("address, env, shown", [
    ("garbage", {}, "--dask garbage: not a scheduler address"),
    ("tcp://127.0.0.1", {}, "not a scheduler address"),
    ("", {}, "--dask needs the scheduler's address"),
    ("tcp://127.0.0.1:1", {"GPUBAKE_DASK_TIMEOUT": "abc"}, "GPUBAKE_DASK_TIMEOUT='abc'"),
], ids=["no-port-no-scheme", "no-port", "empty", "bad-timeout"])
@pytest.mark.parametrize("command", ["batch", "bake"])
def test_bad_dask_address_is_an_option_error(tmp_path, tiny, command, address, env, shown):
    if "not a scheduler" in shown:
        pytest.importorskip("distributed")
    target = tiny.parent if command == "batch" else tiny
    r = cli(command, target, "-o", tmp_path / "root", "--dask", address, *REF, env=env,
            timeout=120)
    assert r.returncode == 2, r.stderr
    assert shown in r.stderr and "internal error" not in r.stderr, r.stderr
    clean(r.stderr)
    assert not (tmp_path / "root").exists()


@pytest.mark.parametrize("command", ["batch", "bake"])
def test_dask_extra_missing(tmp_path, tiny, capsys, monkeypatch, command):
    monkeypatch.setitem(sys.modules, "distributed", None)
    target = tiny.parent if command == "batch" else tiny
    code, _, err = inproc(capsys, monkeypatch, command, target, "-o", tmp_path / "root",
                          "--dask", "tcp://127.0.0.1:1", *REF)
    assert code == 2, err
    assert "pip install 'gpubake[dask]'" in err, err
    clean(err)


@pytest.mark.parametrize("reader", ["head -c 10", "true"])
def test_info_into_closed_pipe(room_path, reader):
    env = {k: v for k, v in os.environ.items() if k != "GPUBAKE_DEBUG"}
    r = subprocess.run(["sh", "-c", f'"$0" -m gpubake info "$1" | {reader}', sys.executable,
                        str(room_path)], capture_output=True, text=True, timeout=120, env=env)
    assert "BrokenPipeError" not in r.stderr, r.stderr
    clean(r.stderr)
    if reader.startswith("head"):
        assert len(r.stdout) == 10


# ================================================================ 9: silently ignored options
# (id, command-line words, flat names for manifests and the service, what the message names)
BAD = [
    ("fc-steps-without-fc-max", ["--fc-steps", "4"], {"fc_steps": 4}, ["fc_steps"]),
    ("fc-log-without-fc-max", ["--fc-log", "2"], {"fc_log": 2}, ["fc_log"]),
    ("fc-smooth-without-fc-max", ["--fc-smooth"], {"fc_smooth": True}, ["fc_smooth"]),
    ("fc-palette-without-fc-max", ["--fc-palette", "viridis"], {"fc_palette": "viridis"},
     ["fc_palette"]),
    ("fc-contours-without-false-colour", ["--fc-contours"], {"fc_contours": True},
     ["fc_contours"]),
    ("fc-max-with-table", ["--fc-max", "100", "--false-color", "TABLE"],
     {"fc_max": 100, "false_color": "TABLE"}, ["fc_max", "false_color"]),
    ("key-with-drago", ["--key", "0.2", "--tonemap", "drago"],
     {"key": 0.2, "tonemap": "drago"}, ["key"]),
    ("bias-with-reinhard", ["--bias", "0.8"], {"bias": 0.8}, ["bias"]),
    ("ldmax-with-manual-exposure", ["--tonemap", "exposure", "--exposure", "0.02", "--ldmax",
                                    "5"], {"tonemap": "exposure", "exposure": 0.02, "ldmax": 5},
     ["ldmax", "exposure"]),
    ("exposure-with-reinhard", ["--exposure", "2"], {"exposure": 2}, ["exposure"]),
    ("tonemap-with-fc-max", ["--tonemap", "drago", "--fc-max", "100"],
     {"tonemap": "drago", "fc_max": 100}, ["tonemap"]),
    ("gzip-with-x3d", ["--gzip", "--format", "x3d"], {"gzip": True, "format": "x3d"},
     ["gzip"]),
    ("gzip-with-html-showing-x3d", ["--gzip", "--format", "x3d,html"],
     {"gzip": True, "format": "x3d,html"}, ["gzip"]),
    ("device-with-reference", ["--device", "0", "--backend", "reference"],
     {"device": 0, "backend": "reference"}, ["device"]),
]
# (id, words, flat, the number as the message must show it)
RANGE = [
    ("atlas-size-0", ["--atlas-size", "0"], {"atlas_size": 0}, ["atlas_size"], "0"),
    ("padding-100000", ["--padding", "100000"], {"padding": 100000}, ["padding"], "100000"),
    ("align-0", ["--align", "0"], {"align": 0}, ["align"], "0"),
    ("fc-steps-2000000", ["--fc-max", "100", "--fc-steps", "2000000"],
     {"fc_max": 100, "fc_steps": 2000000}, ["fc_steps"], "2000000"),
    ("texel-size-minus-1", ["--texel-size", "-1"], {"texel_size": -1}, ["texel_size"], "-1"),
    ("max-error-nan", ["--max-error", "nan"], {"max_error": "nan"}, ["max_error"], "nan"),
]
GOOD = [
    ("drago-bias", ["--tonemap", "drago", "--bias", "0.8"], {"tonemap": "drago", "bias": 0.8}),
    ("fc-max-steps-log", ["--fc-max", "100", "--fc-steps", "4", "--fc-log", "2"],
     {"fc_max": 100, "fc_steps": 4, "fc_log": 2}),
    ("table-contours", ["--false-color", "TABLE", "--fc-contours"],
     {"false_color": "TABLE", "fc_contours": True}),
    # html alone writes its scene as VRML: the VRML options apply
    ("html-alone-gzip-no-collision", ["--format", "html", "--gzip", "--no-collision"],
     {"format": "html", "gzip": True, "no_collision": True}),
]


def _flag(name: str) -> str:
    from gpubake.options import SPEC

    return SPEC[name].flag


def _words(words, table) -> list[str]:
    return [str(table) if w == "TABLE" else w for w in words]


def _no_repr(err: str) -> None:
    assert "np." not in err and "float64" not in err and "numpy" not in err, err


@pytest.mark.parametrize("case", BAD, ids=[c[0] for c in BAD])
def test_cli_ignored_option_is_an_error(tmp_path, tiny, table, capsys, monkeypatch, case):
    _id, words, _flat, names = case
    out = tmp_path / "out"
    code, _, err = inproc(capsys, monkeypatch, "bake", tiny, "-o", out, "-q",
                          *_words(words, table))
    assert code == 2, err
    for n in names:
        assert _flag(n) in err, err
    clean(err)
    assert not out.exists()


@pytest.mark.parametrize("case", GOOD, ids=[c[0] for c in GOOD])
def test_cli_valid_combination_is_accepted(tmp_path, tiny, table, capsys, monkeypatch, case):
    _id, words, _flat = case
    out = tmp_path / "out"
    code, _, err = inproc(capsys, monkeypatch, "bake", tiny, "-o", out, *REF,
                          *_words(words, table))
    assert code == 0, err
    assert (out / "report.json").is_file()


@pytest.mark.parametrize("case", RANGE, ids=[c[0] for c in RANGE])
def test_cli_range_error(tmp_path, tiny, capsys, monkeypatch, case):
    _id, words, _flat, names, shown = case
    code, _, err = inproc(capsys, monkeypatch, "bake", tiny, "-o", tmp_path / "out", "-q",
                          *words)
    assert code == 2, err
    for n in names:
        assert _flag(n) in err, err
    assert re.search(rf"(?<![\d.]){re.escape(shown)}(\.0)?(?![\d.])", err), err
    _no_repr(err)
    clean(err)


# the same rules for manifest rows: one batch, one bad row per case, one good row
ROWS = [(c[0], c[2], c[3]) for c in BAD] + [(c[0], c[2], c[3]) for c in RANGE]


@pytest.fixture(scope="module")
def manifest_batch(tmp_path_factory):
    d = tmp_path_factory.mktemp("manifest")
    tiny_scene(d / "tiny.gltf")
    table = d / "table.json"
    table.write_text(json.dumps({"bands": [{"min": 0, "max": 100, "color": "#2b83ba"}]}))
    rows = [{"scene": "tiny.gltf", "output": "out/good", "options": {}}]
    for rid, flat, _names in ROWS:
        opts = {k: ("table.json" if v == "TABLE" else v) for k, v in flat.items()}
        rows.append({"scene": "tiny.gltf", "output": f"out/{rid}", "options": opts})
    (d / "jobs.json").write_text(json.dumps(
        {"defaults": {"backend": "reference", "atlas_size": 64, "texel_size": 0.1,
                      "max_error": 0}, "scenes": rows}))
    r = cli("batch", d / "jobs.json", "-q")
    doc = json.loads((d / "batch.json").read_text())
    by_output = {Path(s["output"]).name: s for s in doc["scenes"]}
    return r, by_output, d


def test_manifest_good_row_bakes_beside_bad_rows(manifest_batch):
    r, rows, d = manifest_batch
    assert r.returncode == 1, r.stderr  # some scenes failed
    clean(r.stderr)
    assert rows["good"]["status"] == "ok", rows["good"]
    assert (d / "out" / "good" / "report.json").is_file()


@pytest.mark.parametrize("row", ROWS, ids=[r[0] for r in ROWS])
def test_manifest_bad_row_fails_alone(manifest_batch, row):
    rid, _flat, names = row
    _r, rows, d = manifest_batch
    s = rows[rid]
    assert s["status"] == "failed" and s["exit_code"] == 2, s
    for n in names:
        assert n in s["error"], s
    _no_repr(s["error"])
    assert not (d / "out" / rid).exists()


@pytest.mark.parametrize("row", ROWS, ids=[r[0] for r in ROWS])
def test_service_job_options_refuse(tmp_path, row):
    from gpubake.errors import OptionError
    from gpubake.service.config import ServiceConfig, job_options

    _rid, flat, names = row
    cfg = ServiceConfig(data_dir=tmp_path)
    flat = {k: (str(tmp_path / "table.json") if v == "TABLE" else v) for k, v in flat.items()}
    with pytest.raises(OptionError) as info:
        job_options(cfg, flat)
    for n in names:
        assert n in str(info.value), str(info.value)
    _no_repr(str(info.value))


@pytest.mark.parametrize("case", GOOD[:2], ids=[c[0] for c in GOOD[:2]])
def test_service_job_options_accept(tmp_path, case):
    from gpubake.service.config import ServiceConfig, job_options

    job_options(ServiceConfig(data_dir=tmp_path), case[2])


@pytest.mark.parametrize("row", [ROWS[0], ROWS[7], RANGE[0][:1] + RANGE[0][2:4]],
                         ids=["fc-steps", "bias", "atlas-size"])
def test_service_submit_bad_options_is_422(tmp_path, row):
    pytest.importorskip("fastapi")
    pytest.importorskip("httpx")  # fastapi.testclient
    pytest.importorskip("multipart")
    from fastapi.testclient import TestClient

    from gpubake.service.app import create_app
    from gpubake.service.config import ServiceConfig

    _rid, flat, names = row
    cfg = ServiceConfig(data_dir=tmp_path / "data")
    scene = tiny_scene(tmp_path / "a.glb")
    with TestClient(create_app(cfg, start_workers=False)) as client:
        r = client.post("/jobs", files={"file": ("a.glb", scene.read_bytes())},
                        data={"options": json.dumps(flat)})
    assert r.status_code == 422, r.text
    assert "Traceback" not in r.text
    for n in names:
        assert n in r.text, r.text


# ================================================================ 10-11: warnings, progress
@pytest.fixture(scope="module")
def demo_default(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo") / "out"
    r = cli("demo", "-o", out)
    return r, out


@pytest.mark.gl
def test_demo_split_charts_reported_and_none_capped(demo_default):
    """Charts larger than a page are split at full density (issue 13): the demo room at
    the default 2048 page has no capped chart, and the split is counted once, in
    report.json's layout warnings and on stderr."""
    r, out = demo_default
    assert r.returncode == 0, r.stderr
    clean(r.stderr)
    report = json.loads((out / "report.json").read_text())
    warnings = report["layout"]["warnings"]
    assert not any("capped" in w for w in warnings), warnings
    split = [w for w in warnings if "split into" in w]
    assert len(split) == 1, warnings
    m = re.match(r"(\d+) chart\(s\) larger than a page split into (\d+) pieces", split[0])
    assert m and 0 < int(m.group(1)) < int(m.group(2)), split[0]
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("gpubake: warning:")]
    assert not any("density capped" in ln for ln in lines), r.stderr
    assert [ln for ln in lines if split[0] in ln], r.stderr


@pytest.mark.gl
def test_demo_progress_without_tty_is_one_line_per_stage(demo_default):
    r, _out = demo_default
    assert r.returncode == 0, r.stderr
    assert "\r" not in r.stderr, repr(r.stderr[:500])
    assert "\x1b[" not in r.stderr
    lines = r.stderr.splitlines()
    for stage in ("load", "layout", "bake", "color", "export"):
        mine = [ln for ln in lines if ln.startswith(f"gpubake: {stage}:")]
        assert len(mine) == 1, (stage, r.stderr)
        assert re.search(r"\d+\.\d+ s$", mine[0]), mine[0]
    for ln in lines:
        assert ln.startswith("gpubake: "), ln


# ================================================================ 12: numbers print plainly
def test_nan_illuminance_message_is_plain(tmp_path):
    scene = tiny_scene(tmp_path / "nan.glb", nan=True)
    r = cli("bake", scene, "-o", tmp_path / "out", *REF)
    assert r.returncode == 5, r.stderr
    assert "nan" in r.stderr.lower(), r.stderr
    assert "np.float" not in r.stderr, r.stderr
    _no_repr(r.stderr)
    clean(r.stderr)


def test_negative_fc_max_message_is_plain(tmp_path, tiny, capsys, monkeypatch):
    code, _, err = inproc(capsys, monkeypatch, "bake", tiny, "-o", tmp_path / "out",
                          "--fc-max", "-5")
    assert code == 2, err
    assert re.search(r"got -5(\.0)?\b", err), err
    _no_repr(err)
    clean(err)


# ================================================================ 13: info on an unbakeable scene
def _no_illuminance_gltf(path: Path) -> Path:
    pos, tri = quad_grid(1, 1)
    mesh = MeshSpec(positions=pos[:3], indices=np.array([[0, 1, 2]]),
                    e_pos=np.ones((3, 3)), name="lonely_tri")
    doc, blob = build_gltf(SceneSpec(meshes=[mesh]))
    del doc["meshes"][0]["primitives"][0]["attributes"]["_ILLUMINANCE_POS"]
    doc["buffers"][0]["uri"] = ("data:application/octet-stream;base64,"
                                + base64.b64encode(blob).decode())
    path.write_text(json.dumps(doc))
    return path


def test_info_says_what_is_missing(tmp_path):
    scene = _no_illuminance_gltf(tmp_path / "noillum.gltf")
    r = cli("info", scene)
    assert r.returncode == 0, r.stderr
    assert "_ILLUMINANCE_POS" in r.stdout and "lonely_tri" in r.stdout, r.stdout
    assert "refuses it (exit 5)" in r.stdout, r.stdout
    clean(r.stderr)


def test_info_names_the_exit_code_bake_would_give(tmp_path):
    scene = textured_gltf_external(tmp_path / "s")
    (tmp_path / "s" / "res" / "scene.bin").unlink()  # a missing file: exit 4
    bake = cli("bake", scene, "-o", tmp_path / "out", *REF)
    assert bake.returncode == 4, bake.stderr
    r = cli("info", scene)
    assert r.returncode == 0, r.stderr
    assert "refuses it (exit 4)" in r.stdout, r.stdout
    clean(r.stderr)


def test_info_json_not_bakeable(tmp_path):
    scene = _no_illuminance_gltf(tmp_path / "noillum.gltf")
    r = cli("info", "--json", scene)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["bakeable"] is False
    assert "_ILLUMINANCE_POS" in json.dumps(doc)


def test_bake_scene_without_illuminance_exits_5(tmp_path):
    scene = _no_illuminance_gltf(tmp_path / "noillum.gltf")
    r = cli("bake", scene, "-o", tmp_path / "out", *REF)
    assert r.returncode == 5, r.stderr
    assert "_ILLUMINANCE_POS" in r.stderr and "lonely_tri" in r.stderr, r.stderr
    clean(r.stderr)
    assert not (tmp_path / "out").exists()
