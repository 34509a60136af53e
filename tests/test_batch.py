"""gpubake batch: folders and manifests, one bad scene fails only itself, skipping
unchanged inputs (content hash in report.json), --force, batch.json, the summary."""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path

import numpy as np
import pytest

from gpubake.batch import input_hash, load_jobs
from gpubake.cli import main
from gpubake.errors import OptionError, SceneReferenceError
from gpubake.exchange.preflight import preflight
from gpubake.options import OUTPUT_OPTIONS, BakeOptions, build_options
from gpubake.outdir import read_complete_report
from gpubake.synth import MaterialSpec, MeshSpec, SceneSpec, TextureSpec, quad_grid, write_scene

FAST = ["--atlas-size", "128", "--texel-size", "0.05"]


def make_scene(path: Path, n: int = 3, lux: float = 100.0, texture: bool = False,
               buffers: str = "external") -> Path:
    pos, tri = quad_grid(n, n, size=(1.0, 1.0))
    ep = np.full((pos.shape[0], 3), lux) * (1.0 + pos[:, :1])
    mats = [MaterialSpec(texture=0 if texture else None)]
    texs = [TextureSpec(pixels=np.full((4, 4, 3), 200, np.uint8))] if texture else []
    mesh = MeshSpec(positions=pos, indices=tri, e_pos=ep, uv0=pos[:, :2].copy(),
                    uv1=pos[:, :2].copy(), name="floor")
    return write_scene(path, SceneSpec(meshes=[mesh], materials=mats, textures=texs),
                       buffers=buffers)


def batch_json(path: Path) -> dict:
    doc = json.loads(path.read_text())
    return {Path(r["scene"]).name: r for r in doc["scenes"]} | {"_doc": doc}


@pytest.fixture()
def scenes(tmp_path: Path) -> Path:
    d = tmp_path / "scenes"
    d.mkdir()
    make_scene(d / "a.glb")
    make_scene(d / "b.gltf", n=4, lux=50.0)  # + b.bin
    (d / "corrupt.glb").write_bytes(b"glTF\x02\x00\x00\x00\xff\xff\x00\x00garbage")
    doc = json.loads((d / "b.gltf").read_text())
    doc["buffers"][0]["uri"] = "../outside.bin"
    (d / "escape.gltf").write_text(json.dumps(doc))
    (tmp_path / "outside.bin").write_bytes((d / "b.bin").read_bytes())
    (d / "notes.txt").write_text("not a scene")
    return d


@pytest.mark.gl
def test_folder_batch_bad_scenes_fail_alone_then_skip_and_force(scenes, tmp_path, capsys,
                                                                gl_ctx, monkeypatch):
    out = tmp_path / "out"
    rc = main(["batch", str(scenes), "-o", str(out), *FAST])
    assert rc == 1  # some scene failed
    cap = capsys.readouterr()
    lines = [ln for ln in cap.err.splitlines() if ln.startswith("[")]
    assert len(lines) == 4, cap.err  # one line per scene (notes.txt is no scene)
    assert "scene" in cap.out and "status" in cap.out and "2 failed, 2 ok" in cap.out
    rows = batch_json(out / "batch.json")
    assert rows["a.glb"]["status"] == "ok" and rows["b.gltf"]["status"] == "ok"
    assert rows["corrupt.glb"]["status"] == "failed" and rows["corrupt.glb"]["exit_code"] == 3
    assert rows["escape.gltf"]["status"] == "failed" and rows["escape.gltf"]["exit_code"] == 4
    assert "escapes" in rows["escape.gltf"]["error"]
    assert rows["_doc"]["counts"] == {"ok": 2, "skipped": 0, "failed": 2}
    for name, scene, inputs in (("a", "a.glb", ["a.glb"]), ("b", "b.gltf", ["b.gltf", "b.bin"])):
        rep = read_complete_report(out / name)
        assert rep is not None and len(rep["input_hash"]) == 64
        assert rep["input_hash"] == rows[scene]["input_hash"]
        assert [f["file"] for f in rep["input_files"]] == inputs
        assert rows[scene]["timings_s"]["total"] > 0
    assert not (out / "corrupt").exists() and not (out / "escape").exists()

    # unchanged: skipped, i.e. not baked at all (counted, not timed): only the scene that
    # failed in its bake is tried again (corrupt.glb fails before, in the plan)
    import gpubake.pipeline

    baked = []
    real_bake = gpubake.pipeline.bake

    def counting_bake(scene, *args, **kwargs):
        baked.append(Path(scene).name)
        return real_bake(scene, *args, **kwargs)

    mtime = (out / "a" / "report.json").stat().st_mtime_ns
    with monkeypatch.context() as m:
        m.setattr(gpubake.pipeline, "bake", counting_bake)
        assert main(["batch", str(scenes), "-o", str(out), *FAST, "-q"]) == 1
    assert baked == ["escape.gltf"], baked
    rows = batch_json(out / "batch.json")
    assert rows["a.glb"]["status"] == "skipped" and rows["b.gltf"]["status"] == "skipped"
    assert (out / "a" / "report.json").stat().st_mtime_ns == mtime

    # a referenced buffer changes -> only that scene is baked again
    with open(scenes / "b.bin", "ab") as f:
        f.write(b"\0\0\0\0")
    assert main(["batch", str(scenes), "-o", str(out), *FAST, "-q"]) == 1
    rows = batch_json(out / "batch.json")
    assert rows["a.glb"]["status"] == "skipped" and rows["b.gltf"]["status"] == "ok"

    # options change -> baked again; --force -> baked again
    assert main(["batch", str(scenes), "-o", str(out), "--atlas-size", "256",
                 "--texel-size", "0.05", "-q"]) == 1
    rows = batch_json(out / "batch.json")
    assert rows["a.glb"]["status"] == "ok" and rows["b.gltf"]["status"] == "ok"
    assert main(["batch", str(scenes), "-o", str(out), "--atlas-size", "256",
                 "--texel-size", "0.05", "-q", "--force"]) == 1
    rows = batch_json(out / "batch.json")
    assert rows["a.glb"]["status"] == "ok"
    assert (out / "a" / "report.json").stat().st_mtime_ns != mtime

    # an incomplete output (a page deleted) is not skipped
    (out / "a" / "atlas_000.png").unlink()
    assert read_complete_report(out / "a") is None
    assert main(["batch", str(scenes), "-o", str(out), "--atlas-size", "256",
                 "--texel-size", "0.05", "-q"]) == 1
    assert batch_json(out / "batch.json")["a.glb"]["status"] == "ok"
    assert (out / "a" / "atlas_000.png").is_file()


@pytest.mark.gl
def test_manifests_json_and_csv(tmp_path, gl_ctx, capsys):
    d = tmp_path / "m"
    d.mkdir()
    make_scene(d / "one.glb")
    make_scene(d / "two.gltf", texture=True, buffers="datauri")
    manifest = {"defaults": {"atlas_size": 128, "texel_size": 0.05},
                "scenes": [{"scene": "one.glb", "output": "baked/first",
                            "options": {"format": "vrml,gltf", "atlas_size": 256}},
                           "two.gltf",
                           {"scene": "one.glb", "output": "baked/bad",
                            "options": {"no_such_option": 1}}]}
    (d / "jobs.json").write_text(json.dumps(manifest))
    assert main(["batch", str(d / "jobs.json"), "-q"]) == 1
    rows = json.loads((d / "batch.json").read_text())["scenes"]
    assert [r["status"] for r in rows] == ["ok", "ok", "failed"]
    assert rows[2]["exit_code"] == 2 and "no_such_option" in rows[2]["error"]
    first = json.loads((d / "baked" / "first" / "report.json").read_text())
    assert first["options"]["layout"]["atlas_size"] == 256
    assert sorted(first["outputs"]) == ["one.glb", "one.wrl"]
    two = json.loads((d / "two" / "report.json").read_text())  # default output: root/stem
    assert two["options"]["layout"]["atlas_size"] == 128

    with open(d / "jobs.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["scene", "output", "atlas_size", "texel_size", "hdr", "options"])
        w.writerow(["one.glb", "csv/one", "128", "0.05", "true", ""])
        w.writerow(["two.gltf", "csv/two", "", "0.05", "", '{"atlas_size": 256}'])
    assert main(["batch", str(d / "jobs.csv"), "--report", str(d / "csv.json"), "-q"]) == 0
    rows = json.loads((d / "csv.json").read_text())["scenes"]
    assert [r["status"] for r in rows] == ["ok", "ok"]
    one = json.loads((d / "csv" / "one" / "report.json").read_text())
    assert one["options"]["hdr"] is True and one["atlases"]["hdr_files"]
    two = json.loads((d / "csv" / "two" / "report.json").read_text())
    assert two["options"]["layout"]["atlas_size"] == 256
    assert main(["batch", str(d / "jobs.csv"), "--report", str(d / "csv.json"), "-q"]) == 0
    rows = json.loads((d / "csv.json").read_text())["scenes"]
    assert [r["status"] for r in rows] == ["skipped", "skipped"]


def test_manifest_errors(tmp_path):
    d = tmp_path
    make_scene(d / "s.glb")
    with pytest.raises(OptionError, match="-o OUTROOT"):
        load_jobs(d, None)
    (d / "dup.json").write_text(json.dumps([{"scene": "s.glb", "output": "o"},
                                            {"scene": "s.glb", "output": "o"}]))
    with pytest.raises(OptionError, match="both write"):
        load_jobs(d / "dup.json", None)
    (d / "bad.json").write_text("{")
    with pytest.raises(OptionError, match="not a JSON manifest"):
        load_jobs(d / "bad.json", None)
    (d / "noscene.csv").write_text("file,output\nx,y\n")
    with pytest.raises(OptionError, match="'scene' column"):
        load_jobs(d / "noscene.csv", None)
    (d / "x.yaml").write_text("")
    with pytest.raises(OptionError, match=".json or .csv"):
        load_jobs(d / "x.yaml", None)
    empty = d / "empty"
    empty.mkdir()
    with pytest.raises(OptionError, match="no .glb"):
        load_jobs(empty, d / "o")


def test_options_from_manifests_are_typed_and_checked():
    o = build_options({"atlas_size": "512", "texel_size": 0.1, "hdr": "yes",
                                        "format": ["vrml", "x3d"], "no_collision": True,
                       "layout.padding": 2})
    assert o.layout.atlas_size == 512 and o.layout.texel_size == 0.1 and o.layout.padding == 2
    assert o.hdr is True and o.formats == ("vrml", "x3d") and o.collision is False
    for bad in ({"atlas_size": "big"}, {"atlas_size": 1.5}, {"hdr": "perhaps"},
                {"format": "obj"}, {"texel_size": -1}, {"texel_size": "nan"},
                {"gl_backend": "egl"}, {"quiet": True}, {"tonemap": "nope"}, {"x": 1}):
        with pytest.raises(OptionError):
            build_options(bad, allow=OUTPUT_OPTIONS)


def test_input_hash_covers_files_options_and_tables(tmp_path):
    s = make_scene(tmp_path / "s.gltf", texture=True)
    base = BakeOptions()
    h0, files = input_hash(s, base)
    assert [f["file"] for f in files] == ["s.gltf", "s.bin"]
    assert input_hash(s, base)[0] == h0
    assert input_hash(s, BakeOptions(quiet=True, gl_backend="osmesa"))[0] == h0  # runtime only
    assert input_hash(s, base.replace(atlas_size=512))[0] != h0
    data = (tmp_path / "s.bin").read_bytes()
    (tmp_path / "s.bin").write_bytes(data[:-1] + bytes([data[-1] ^ 1]))
    assert input_hash(s, base)[0] != h0
    table = tmp_path / "fc.json"
    table.write_text('{"a": 1}')
    ht = input_hash(s, BakeOptions(false_color=str(table)))[0]
    table.write_text('{"a": 2}')
    assert input_hash(s, BakeOptions(false_color=str(table)))[0] != ht


def test_preflight_counts_instances_without_walking_them(tmp_path, monkeypatch):
    s = make_scene(tmp_path / "s.gltf")  # 18 triangles
    assert preflight(s).triangles == 18
    doc = json.loads(s.read_text())
    # node i has two children i+1: 2^40 instances of the mesh at the leaf
    doc["nodes"] = [{"children": [i + 1, i + 1]} for i in range(40)] + [{"mesh": 0}]
    doc["scenes"] = [{"nodes": [0]}]
    (tmp_path / "dag.gltf").write_text(json.dumps(doc))
    # counted, not timed: every node is weighed once (41), not once per instance (2^41);
    # a walk fails here at the 42nd weighing instead of running for days
    import gpubake.exchange.preflight as pf_mod

    weighed = []
    real_count = pf_mod.count_paths

    def count_paths(c, roots, weight=None):
        def w(node):
            weighed.append(node)
            assert len(weighed) <= len(doc["nodes"]), "the node graph is walked, not counted"
            return weight(node)

        return real_count(c, roots, w)

    with monkeypatch.context() as m:
        m.setattr(pf_mod, "count_paths", count_paths)
        assert preflight(tmp_path / "dag.gltf").triangles == 18 * 2 ** 40
    assert len(weighed) == len(doc["nodes"]) == 41
    doc["buffers"][0]["uri"] = "/etc/passwd"
    (tmp_path / "abs.gltf").write_text(json.dumps(doc))
    with pytest.raises(SceneReferenceError, match="absolute"):
        preflight(tmp_path / "abs.gltf")
    assert preflight(tmp_path / "abs.gltf", strict=False).problems


@pytest.mark.gl
def test_batch_json_written_atomically_and_kept_per_scene(scenes, tmp_path, gl_ctx):
    out = tmp_path / "o"
    main(["batch", str(scenes), "-o", str(out), *FAST, "-q"])
    doc = json.loads((out / "batch.json").read_text())
    assert doc["finished"] >= doc["started"] and doc["executor"] == "local"
    assert len(doc["scenes"]) == 4
    assert not [p for p in os.listdir(out) if p.startswith(".")]  # no temp files left


def test_preflight_deep_chains_and_image_headers(tmp_path):
    import struct
    import zlib

    s = make_scene(tmp_path / "s.gltf", texture=True)
    pf = preflight(s)
    assert pf.node_instances == 1 and pf.image_sizes == [(4, 4)]
    doc = json.loads(s.read_text())
    n = 200_000  # a chain deeper than any recursion limit
    doc["nodes"] = [{"children": [i + 1]} for i in range(n)] + [{"mesh": 0}]
    doc["scenes"] = [{"nodes": [0]}]
    (tmp_path / "deep.gltf").write_text(json.dumps(doc))
    pf = preflight(tmp_path / "deep.gltf")
    assert (pf.triangles, pf.node_instances) == (18, n + 1)
    # forged headers: a 100,000^2 PNG and a 30,000 x 20,000 JPEG in a few bytes
    ihdr = struct.pack(">IIBBBBB", 100_000, 100_000, 8, 2, 0, 0, 0)
    png = (b"\x89PNG\r\n\x1a\n" + struct.pack(">I", 13) + b"IHDR" + ihdr
           + struct.pack(">I", zlib.crc32(b"IHDR" + ihdr)))
    jpg = b"\xff\xd8\xff\xe0\x00\x10JFIF\x00\x01\x01\x00\x00\x01\x00\x01\x00\x00" \
          b"\xff\xc0\x00\x11\x08" + struct.pack(">HH", 20_000, 30_000) + b"\x03" + bytes(9)
    (tmp_path / "big.png").write_bytes(png)
    import base64

    doc = json.loads(s.read_text())
    doc["images"] = [{"uri": "big.png"},
                     {"uri": "data:image/jpeg;base64," + base64.b64encode(jpg).decode()}]
    (tmp_path / "img.gltf").write_text(json.dumps(doc))
    pf = preflight(tmp_path / "img.gltf")
    assert pf.image_sizes == [(100_000, 100_000), (30_000, 20_000)]
    assert pf.largest_image_pixels == 10**10


def test_dask_scene_payload_carries_the_false_colour_table(tmp_path):
    """batch --dask ships a scene's false-colour table with its files: the worker bakes
    from its own copy (no shared file system), with the same legend and atlases."""
    from gpubake.batch import plan
    from gpubake.distributed import _payload, _scene_task

    d = tmp_path / "jobs"
    d.mkdir()
    make_scene(d / "s.gltf")
    table = d / "bands.json"
    table.write_text(json.dumps({"bands": [{"min": 0, "max": 50, "color": "#2b83ba"},
                                           {"min": 50, "max": 1e4, "color": "#fdae61"}]}))
    (d / "jobs.json").write_text(json.dumps({"defaults": {
        "backend": "reference", "atlas_size": 64, "texel_size": 0.1, "max_error": 0,
        "false_color": "bands.json"}, "scenes": ["s.gltf"]}))
    (item,) = plan(load_jobs(d / "jobs.json", None), BakeOptions(quiet=True), force=True)
    assert "error" not in item, item
    payload = _payload(item)
    assert payload["table"] and payload["files"][payload["table"]] == table.read_bytes()
    local = _scene_task(payload)
    table.unlink()  # the worker's copy only
    res = _scene_task(payload)
    assert "error" not in res, res
    assert "legend.png" in res["files"]
    assert res["files"].keys() == local["files"].keys()
    for name in res["files"]:
        if name.endswith(".png"):
            assert res["files"][name] == local["files"][name], name
    from gpubake.distributed import _write_output

    table.write_text("{}")  # the client's file again (the report names it, not the copy)
    _write_output(item, res, overwrite=False)
    rep = json.loads((Path(item["output"]) / "report.json").read_text())
    assert rep["options"]["false_color"] == str(table)
    assert (Path(item["output"]) / "legend.png").is_file()
