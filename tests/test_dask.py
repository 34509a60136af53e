"""Scale-out on Dask: ``bake --dask`` (pages on the workers) and ``batch --dask``
(scenes on the workers) on a LocalCluster of 2 worker processes give outputs
byte-identical to local bakes (report.json aside: timings and renderer)."""

from __future__ import annotations

import filecmp
import json
import os
from pathlib import Path

import pytest

pytest.importorskip("distributed")

from gpubake.cli import main  # noqa: E402

ROOM = Path(__file__).resolve().parent.parent / "gpubake" / "data" / "room.glb"
ROOM_OPTS = ["--atlas-size", "256", "--texel-size", "0.08", "-q"]
pytestmark = pytest.mark.gl


@pytest.fixture(scope="module")
def cluster(gl_ctx):
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None, silence_logs=40) as c:
        yield c


def _pixel_diff(a: Path, b: Path) -> str:
    """Where two pages differ (for the failure message): texels, max |difference|, box."""
    import numpy as np

    from gpubake.exchange.images import read_uint8

    pa, pb = read_uint8(a), read_uint8(b)
    if pa is None or pb is None:
        return "not decodable"
    if pa.shape != pb.shape:
        return f"shapes {pa.shape} vs {pb.shape}"
    d = np.abs(pa.astype(np.int16) - pb.astype(np.int16)).max(axis=2)
    ys, xs = np.nonzero(d)
    if not ys.size:
        return "same pixels (PNG bytes differ)"
    return (f"{ys.size} texels differ, max {int(d.max())}, rows {ys.min()}-{ys.max()}, "
            f"columns {xs.min()}-{xs.max()}")


def same_outputs(a: Path, b: Path) -> list[str]:
    names = sorted(os.listdir(a))
    assert names == sorted(os.listdir(b))
    differ = [n for n in names if n != "report.json"
              and not filecmp.cmp(a / n, b / n, shallow=False)]
    assert not differ, f"differ: {differ}; " + "; ".join(
        f"{n}: {_pixel_diff(a / n, b / n)}" for n in differ if n.endswith(".png"))
    return names


def test_bake_pages_on_dask_is_byte_identical(cluster, tmp_path):
    local, dist = tmp_path / "local", tmp_path / "dask"
    assert main(["bake", str(ROOM), "-o", str(local), *ROOM_OPTS, "--format", "vrml,gltf"]) == 0
    assert main(["bake", str(ROOM), "-o", str(dist), *ROOM_OPTS, "--format", "vrml,gltf",
                 "--dask", cluster.scheduler_address]) == 0
    from distributed import Client

    from gpubake.distributed import pages_baked

    with Client(cluster.scheduler_address) as client:
        per_worker = client.run(pages_baked)
    assert len(per_worker) == 2 and min(per_worker.values()) >= 1, per_worker  # both baked
    names = same_outputs(local, dist)
    rl = json.loads((local / "report.json").read_text())
    rd = json.loads((dist / "report.json").read_text())
    assert rd["atlases"]["count"] == rl["atlases"]["count"] >= 4  # several pages to spread
    assert rd["renderer"].startswith("dask (2 workers): ")
    assert {"room.wrl", "room.glb", "atlas_000.png"} <= set(names)
    # --page-spill auto: a local GL bake draws pages again, Dask's pages go to disk
    assert (rl["atlases"].pop("page_spill"), rd["atlases"].pop("page_spill")) == (
        "redraw", "disk")
    for key in ("atlases", "layout", "outputs", "input"):
        assert rd[key] == rl[key], key


def test_batch_on_dask_matches_local_batch_and_skips(cluster, tmp_path):
    import numpy as np

    from gpubake.synth import MeshSpec, SceneSpec, quad_grid, write_scene

    scenes = tmp_path / "scenes"
    scenes.mkdir()
    for i, n in enumerate((3, 5)):
        pos, tri = quad_grid(n, n)
        ep = np.full((pos.shape[0], 3), 30.0 * (i + 1)) * (1.0 + pos[:, :1])
        write_scene(scenes / f"s{i}.gltf", SceneSpec(meshes=[MeshSpec(
            positions=pos, indices=tri, e_pos=ep, uv1=pos[:, :2].copy())]))
    (scenes / "broken.glb").write_bytes(b"nope")
    fast = ["--atlas-size", "128", "--texel-size", "0.05", "-q"]
    assert main(["batch", str(scenes), "-o", str(tmp_path / "L"), *fast]) == 1
    assert main(["batch", str(scenes), "-o", str(tmp_path / "D"), *fast,
                 "--dask", cluster.scheduler_address]) == 1
    doc = json.loads((tmp_path / "D" / "batch.json").read_text())
    assert doc["executor"].startswith("dask")
    status = {Path(r["scene"]).name: r["status"] for r in doc["scenes"]}
    assert status == {"s0.gltf": "ok", "s1.gltf": "ok", "broken.glb": "failed"}
    for s in ("s0", "s1"):
        same_outputs(tmp_path / "L" / s, tmp_path / "D" / s)
        rep = json.loads((tmp_path / "D" / s / "report.json").read_text())
        assert rep["input"]["file"] == str(scenes / f"{s}.gltf")  # not the worker's copy
        assert len(rep["input_hash"]) == 64
    assert not [p for p in os.listdir(tmp_path / "D") if p.startswith(".")]
    # re-run: nothing to do
    assert main(["batch", str(scenes), "-o", str(tmp_path / "D"), *fast,
                 "--dask", cluster.scheduler_address]) == 1
    doc = json.loads((tmp_path / "D" / "batch.json").read_text())
    assert sorted(r["status"] for r in doc["scenes"]) == ["failed", "skipped", "skipped"]


def test_unreachable_scheduler_is_a_clear_error(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("GPUBAKE_DASK_TIMEOUT", "1")
    rc = main(["bake", str(ROOM), "-o", str(tmp_path / "o"), *ROOM_OPTS,
               "--dask", "tcp://127.0.0.1:9"])
    assert rc == 2
    assert "cannot reach the Dask scheduler" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
