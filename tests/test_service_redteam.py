"""The service's red-team findings (issue 15), each kept fixed by a test, and what users of a
job service expect: retention, a storage cap, idempotent submits, progress events,
private file modes, server crashes that are not the job's fault, reference backend only
when allowed.

Servers run on loopback ports (see tests/test_service.py for the helpers); every wait
is bounded.
"""

from __future__ import annotations

import asyncio
import http.client
import io
import json
import logging
import os
import signal
import sqlite3
import subprocess
import sys
import tempfile
import threading
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("fastapi")
pytest.importorskip("uvicorn")
pytest.importorskip("multipart")

from gpubake.synth import glb_bytes  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
from tests.test_service import (  # noqa: E402
    FAST,
    HOST,
    LIMITS,
    SLOW,
    TOKEN,
    Server,
    _zip,
    children,
    glb,
    multipart,
    scene_doc,
)

pytestmark = pytest.mark.gl


@pytest.fixture(scope="module")
def served(tmp_path_factory, gl_ctx):
    root = tmp_path_factory.mktemp("rt-root")
    (root / "room.glb").write_bytes(glb())
    srv = Server(tmp_path_factory.mktemp("rt") / "data", root, *LIMITS,
                 "--max-texture-mpix", "4", workers=2)
    api = srv.start()
    yield srv, api
    assert srv.stop() == 0, srv.log.read_text()[-3000:]


def _log_tracebacks(srv: Server) -> int:
    return srv.log.read_text(errors="replace").count("Traceback")


def _texture_glb(data: bytes, mime: str) -> bytes:
    d, blob = scene_doc()
    d["bufferViews"].append({"buffer": 0, "byteOffset": len(blob), "byteLength": len(data)})
    d["images"] = [{"bufferView": len(d["bufferViews"]) - 1, "mimeType": mime}]
    d["textures"] = [{"source": 0}]
    d["materials"] = [{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}]
    for prim in d["meshes"][0]["primitives"]:
        prim["material"] = 0
    blob += data
    d["buffers"][0]["byteLength"] = len(blob)
    return glb_bytes(d, blob)


def _encoded(tmp: Path, ext: str, w: int, h: int) -> bytes:
    import OpenImageIO as oiio

    path = tmp / f"t{ext}"
    spec = oiio.ImageSpec(w, h, 1, oiio.UINT8 if ext == ".tif" else oiio.HALF)
    spec.attribute("compression", "zip")
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), spec)
    out.write_image(np.zeros((h, w, 1), np.uint8 if ext == ".tif" else np.float16))
    out.close()
    return path.read_bytes()


# ---------------------------------------------------------------- F1
def test_f1_texture_size_from_any_header(served, tmp_path):
    """A 4096^2 TIFF or EXR texture, even labelled image/png, is refused by its header
    (--max-texture-mpix 4) before a worker decodes it."""
    _srv, api = served
    for ext in (".tif", ".exr"):
        data = _encoded(tmp_path, ext, 4096, 4096)
        assert len(data) < 200_000  # fits the upload limit: only the header can refuse it
        for mime in ("image/png", "image/jpeg"):
            status, doc = api.submit(file=("big.glb", _texture_glb(data, mime)), options=FAST)
            assert status == 413, (ext, mime, doc)
            assert "4096 x 4096 pixels" in doc["error"]["message"], doc
    small = _encoded(tmp_path, ".tif", 64, 64)
    status, job = api.submit(file=("small.glb", _texture_glb(small, "image/png")),
                             options=FAST)
    assert status == 201, job


# ---------------------------------------------------------------- F2, F9
@pytest.mark.parametrize("options, word", [
    ({"false_color": "generated", "fc_max": 100, "fc_steps": 2_000_000}, "fc_steps"),
    ({"align": 0}, "align"), ({"align": -8}, "align"), ({"align": 100_000}, "align"),
    ({"padding": 100_000}, "padding"), ({"primaries": "bogus"}, "primaries"),
    ({"fc_steps": 8}, "fc_max"), ({"texel_size": 10 ** 400}, "texel_size"),
    ({"atlas_size": 0}, "atlas_size"), ({"max_error": -1}, "max_error"),
    ({"tonemap": "reinhard", "exposure": 2.0}, "exposure"),
])
def test_f2_f9_every_option_checked_at_submit(served, options, word):
    srv, api = served
    before = len(list((srv.data / "jobs").iterdir()))
    status, doc = api.submit(file=("a.glb", glb()), options=options)
    assert status == 422 and word in doc["error"]["message"], (options, doc)
    assert "internal error" not in doc["error"]["message"]
    assert len(list((srv.data / "jobs").iterdir())) == before  # nothing kept


# ---------------------------------------------------------------- F3
def test_f3_token_checked_before_the_body(served):
    """An unauthenticated upload is answered 401 on its headers: the client has sent
    none of its body, so nothing can have been spooled."""
    srv, _api = served
    for auth in (None, "Bearer wrong-token-0123456789", "Basic Zm9vOmJhcg=="):
        conn = http.client.HTTPConnection(HOST, srv.port, timeout=5)
        conn.putrequest("POST", "/jobs")
        conn.putheader("Content-Type", "multipart/form-data; boundary=x")
        conn.putheader("Content-Length", str(200_000))  # under the upload limit
        if auth:
            conn.putheader("Authorization", auth)
        conn.endheaders()  # and no body at all: a server reading it first times us out
        r = conn.getresponse()
        doc = json.loads(r.read())
        conn.close()
        assert r.status == 401, (auth, r.status)
        assert r.getheader("WWW-Authenticate") == "Bearer"
        assert doc["error"]["message"] == "missing or wrong bearer token"


# ---------------------------------------------------------------- F5
_UNWRAP = """
import numpy as np
from gpubake.layout import LayoutOptions, _run_xatlas

if __name__ == "__main__":  # the spawned helpers import this file too
    n = 600  # ~1M triangles in two objects: ~9 s of xatlas on 2 cores
    g = np.linspace(0.0, 10.0, n + 1)
    x, y = np.meshgrid(g, g)
    p = np.stack([x, y, np.sin(3 * x) * np.cos(2 * y)], -1)
    a, b, c, d = p[:-1, :-1], p[1:, :-1], p[1:, 1:], p[:-1, 1:]
    tri = np.concatenate([np.stack([a, b, c], 2).reshape(-1, 3, 3),
                          np.stack([a, c, d], 2).reshape(-1, 3, 3)])
    print("start", flush=True)
    _run_xatlas([(tri[k::2], 50.0) for k in range(2)],
                LayoutOptions(xatlas_timeout_s=600, workers=2), [], ["a", "b"])
    print("done", flush=True)
"""


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state not in ("Z", "X")


def _descendants(pid: int) -> list[int]:
    out, todo = [], [pid]
    while todo:
        kids = children(todo.pop())
        out += kids
        todo += kids
    return out


def test_f5_xatlas_helpers_die_with_a_killed_parent(tmp_path):
    script = tmp_path / "unwrap.py"
    script.write_text(_UNWRAP)
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True,
                            cwd=tmp_path, env={**os.environ, "PYTHONPATH": str(ROOT)})
    helpers: list[int] = []
    try:
        assert proc.stdout.readline().strip() == "start"
        t = time.monotonic()
        while time.monotonic() - t < 60:  # both helpers (and the resource tracker) up
            helpers = _descendants(proc.pid)
            if len(helpers) >= 3 and proc.poll() is None:
                break
            time.sleep(0.05)
        assert len(helpers) >= 3, helpers
        time.sleep(1.5)  # inside xatlas now
        assert proc.poll() is None, "the unwrap finished before the kill: use a larger mesh"
        helpers = _descendants(proc.pid)
        proc.kill()
        proc.wait(10)
        t = time.monotonic()
        while [p for p in helpers if _alive(p)] and time.monotonic() - t < 10:
            time.sleep(0.05)
        left = [p for p in helpers if _alive(p)]
        assert not left, f"{len(left)} of {len(helpers)} helpers outlived their parent"
    finally:
        if proc.poll() is None:
            proc.kill()
        for p in {*helpers, *_descendants(proc.pid)}:  # orphans are no descendants any more
            try:
                os.kill(p, signal.SIGKILL)
            except OSError:
                pass


# ---------------------------------------------------------------- F6
def test_f6_textures_are_decoded_without_temporary_files(tmp_path, monkeypatch):
    from gpubake.exchange.images import decode_image, image_size

    empty = tmp_path / "tmp"
    empty.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(empty))

    def no_files(*a, **k):
        raise AssertionError("a temporary file was made for an image")

    monkeypatch.setattr(tempfile, "mkstemp", no_files)
    for ext in (".tif", ".exr"):
        data = _encoded(tmp_path, ext, 32, 16)
        assert decode_image(data, ext).shape == (16, 32, 3)
        assert image_size(data) == (32, 16)
    assert os.listdir(empty) == []


def test_f6_a_job_s_temporary_files_live_in_its_folder(tmp_path):
    from gpubake.service.worker import job_tempdir

    before = tempfile.gettempdir()
    with job_tempdir(tmp_path) as tmp:
        assert tempfile.gettempdir() == str(tmp) and tmp.parent == tmp_path
        fd, name = tempfile.mkstemp()
        os.close(fd)
        assert Path(name).parent == tmp
    assert tempfile.gettempdir() == before and not tmp.exists()


# ---------------------------------------------------------------- F7 and retention
def test_f7_orphan_job_folders_swept_at_start(tmp_path, gl_ctx):
    data = tmp_path / "data"
    srv = Server(data, None, *LIMITS, workers=1)
    api = srv.start()
    status, kept = api.submit(file=("k.glb", glb()), options=FAST)
    assert api.wait(kept["id"])["state"] == "done"
    assert srv.stop() == 0
    orphan = data / "jobs" / ("ab" * 16)
    (orphan / "input").mkdir(parents=True)
    (orphan / "input" / "s.glb").write_bytes(glb())
    other = data / "jobs" / "not-a-job"  # not named like a job: not gpubake's to remove
    other.mkdir()
    api = srv.start()
    try:
        assert not orphan.exists() and other.is_dir()
        assert (data / "jobs" / kept["id"] / "result.zip").is_file()
        assert api.call("GET", f"/jobs/{kept['id']}/result")[0] == 200
    finally:
        assert srv.stop() == 0


def test_retention_and_storage_cap(tmp_path, gl_ctx):
    # 0.00004 days = 3.5 s; 1 kB of storage: every older finished job goes at once
    srv = Server(tmp_path / "data", None, *LIMITS, "--keep-results", "0.00004",
                 "--max-storage", "0.000001", workers=1)
    api = srv.start()
    try:
        ids = []
        for i in range(3):
            status, job = api.submit(file=(f"r{i}.glb", glb(3, 10.0 + i)), options=FAST)
            ids.append(job["id"])
            assert api.wait(job["id"])["state"] == "done"
            t = time.monotonic()
            while time.monotonic() - t < 5 and any(
                    api.call("GET", f"/jobs/{j}")[0] != 404 for j in ids[:-1]):
                time.sleep(0.1)
            # the oldest go first; the newest finished result stays to be downloaded
            assert [api.call("GET", f"/jobs/{j}")[0] for j in ids] == [404] * i + [200]
            assert sorted(p.name for p in (srv.data / "jobs").iterdir()) == [ids[-1]]
        status, health = api.call("GET", "/health", token=False)
        assert health["storage_bytes"] > 0
        # ... and after --keep-results, the newest goes too
        t = time.monotonic()
        while api.call("GET", f"/jobs/{ids[-1]}")[0] != 404 and time.monotonic() - t < 15:
            time.sleep(0.2)
        assert api.call("GET", f"/jobs/{ids[-1]}")[0] == 404
        assert list((srv.data / "jobs").iterdir()) == []
        assert api.call("GET", "/health", token=False)[1]["storage_bytes"] == 0
    finally:
        assert srv.stop() == 0


# ---------------------------------------------------------------- F8
@pytest.mark.filterwarnings("ignore:Duplicate name")
def test_f8_hostile_requests_get_4xx_not_500(served):
    srv, api = served
    tracebacks = _log_tracebacks(srv)
    deep = "/".join(["d"] * 40) + "/x.bin"
    cases = [
        ([("s.glb", glb()), ("x" * 300 + ".bin", b"x")], "too long"),
        ([("s.glb", glb()), ("/".join(["y" * 200] * 6) + ".bin", b"x")], "too long"),
        ([("s.glb", glb()), (deep, b"x")], "deep"),
        ([("s.glb", glb()), ("a", b"x"), ("a/b", b"y")], "both a file and a folder"),
        ([("s.glb", glb()), ("a/b", b"x"), ("a", b"y")], "both a file and a folder"),
        ([("s.glb", glb()), ("a/b", b"x"), ("a/b", b"y")], "twice"),
    ]
    for members, word in cases:
        status, doc = api.submit(file=("z.zip", _zip(members)))
        assert status == 422 and word in doc["error"]["message"], (members[1][0][:40], doc)
        assert str(srv.data) not in doc["error"]["message"]
    for options, word in (('{"atlas_size": ' + "9" * 5000 + "}", "digits"),
                          ("[" * 30_000 + "]" * 30_000, "nested too deeply"),
                          ('{"a": ' * 9_000 + "1" + "}" * 9_000, "nested too deeply"),
                          ('{"a": "' + "x" * 70_000 + '"}', "characters")):
        status, doc = api.submit(file=("a.glb", glb()), options=options)
        assert 400 <= status < 500 and word in doc["error"]["message"], doc
    for query in ("offset=100000000000000000000", "offset=1e20", "limit=1e20",
                  "offset=-1", "limit=99999999999999999999"):
        status, doc = api.call("GET", f"/jobs?{query}")
        assert status == 422, (query, doc)
    status, doc = api.call("GET", "/jobs?offset=" + str(2 ** 62))
    assert status == 200 and doc["jobs"] == []
    assert _log_tracebacks(srv) == tracebacks


def test_f8_an_unexpected_error_is_one_json_500_logged_once(caplog):
    from gpubake.service.app import CatchAll

    async def broken(scope, receive, send):
        raise RuntimeError("boom")

    sent: list[dict] = []

    async def send(msg):
        sent.append(msg)

    async def receive():
        return {"type": "http.request", "body": b"", "more_body": False}

    scope = {"type": "http", "method": "GET", "path": "/x", "headers": []}
    with caplog.at_level(logging.ERROR, logger="gpubake.service"):
        asyncio.run(CatchAll(broken)(scope, receive, send))  # does not raise: not re-logged
    assert sent[0]["status"] == 500
    body = json.loads(sent[1]["body"])
    assert body["error"]["status"] == 500 and "boom" not in body["error"]["message"]
    records = [r for r in caplog.records if r.levelno >= logging.ERROR]
    assert len(records) == 1 and records[0].exc_info is not None


# ---------------------------------------------------------------- F10
def test_f10_low_disk_is_507_and_health_degraded(tmp_path, gl_ctx):
    srv = Server(tmp_path / "data", None, *LIMITS, "--min-free-mb", "1e9", workers=1)
    api = srv.start()
    try:
        status, health = api.call("GET", "/health", token=False)
        assert health["status"] == "degraded"
        assert any("low disk space" in p for p in health["problems"]), health
        status, doc = api.submit(file=("a.glb", glb()), options=FAST)
        assert status == 507 and "disk space" in doc["error"]["message"], doc
        assert list((srv.data / "jobs").iterdir()) == []
    finally:
        assert srv.stop() == 0


@pytest.fixture
def tmpfs(tmp_path):
    mnt = tmp_path / "tmpfs"
    mnt.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=6m", "tmpfs", str(mnt)],
                       capture_output=True, text=True)
    if r.returncode != 0:
        if os.environ.get("CI") and os.geteuid() == 0:
            pytest.fail(f"cannot mount a tmpfs as root in CI: {r.stderr.strip()}")
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


def test_f10_a_full_disk_fails_the_job_clearly(tmpfs, gl_ctx):
    data = tmpfs / "data"
    srv = Server(data, None, *LIMITS, "--min-free-mb", "0.1", workers=1)
    api = srv.start()
    try:
        status, first = api.submit(file=("a.glb", glb()), options=FAST)
        assert api.wait(first["id"])["state"] == "done"
        filler = data / "filler.bin"  # the disk fills up behind the service's back
        free = os.statvfs(data).f_bavail * os.statvfs(data).f_frsize
        with open(filler, "wb") as f:
            f.write(bytes(max(free - (200 << 10), 0)))
        status, job = api.submit(file=("b.glb", glb(8)),
                                 options={"atlas_size": 1024, "texel_size": 0.002,
                                          "hdr": True})
        assert status == 201, job
        failed = api.wait(job["id"], timeout=60)
        assert failed["state"] == "failed", failed
        assert "disk space" in failed["error"]["message"], failed
        assert failed["error"]["exit_code"] == 8
        assert not (data / "jobs" / job["id"] / "out").exists()
        status, health = api.call("GET", "/health", token=False)
        assert status == 200
        free = os.statvfs(data).f_bavail * os.statvfs(data).f_frsize
        with open(filler, "ab") as f:  # below the floor now: refused at the door
            f.write(bytes(max(free - (40 << 10), 0)))
        status, health = api.call("GET", "/health", token=False)
        assert health["status"] == "degraded", health
        status, doc = api.submit(file=("c.glb", glb()), options=FAST)
        assert status == 507, doc
        filler.unlink()
        status, job = api.submit(file=("d.glb", glb()), options=FAST)
        assert status == 201 and api.wait(job["id"])["state"] == "done"
    finally:
        assert srv.stop() == 0


# ---------------------------------------------------------------- idempotency
def test_idempotency_key(served):
    srv, api = served

    def post(key: str | None, options: dict, name: str = "i.glb", data: bytes | None = None):
        body, ctype = multipart({"options": json.dumps(options)},
                                {"file": (name, data or glb(3, 77.0))})
        headers = {"Content-Type": ctype}
        if key is not None:
            headers["Idempotency-Key"] = key
        status, h, raw = api.raw("POST", "/jobs", body=body, headers=headers)
        return status, h, json.loads(raw)

    s1, _, j1 = post("order-42", FAST)
    s2, h2, j2 = post("order-42", FAST)
    assert (s1, s2) == (201, 200) and j2["id"] == j1["id"], (j1, j2)
    assert h2.get("idempotent-replayed") == "true" and h2.get("location") == f"/jobs/{j1['id']}"
    for changed in (({**FAST, "atlas_size": 512},), (FAST, "other.glb"),
                    (FAST, "i.glb", glb(3, 78.0))):
        status, _, doc = post("order-42", *changed)
        assert status == 422 and "different request" in doc["error"]["message"], doc
    for bad in ("", "x" * 256, "bad key"):
        assert post(bad, FAST)[0] == 422
    # concurrent first submissions with one key make one job
    results: list[tuple] = []
    threads = [threading.Thread(target=lambda: results.append(post("burst-7", FAST)))
               for _ in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    ids = {doc["id"] for _s, _h, doc in results}
    assert len(results) == 6 and len(ids) == 1, results
    assert sorted(s for s, _h, _d in results) == [200] * 5 + [201]
    con = sqlite3.connect(srv.data / "jobs.sqlite")
    n = con.execute("SELECT COUNT(*) FROM jobs WHERE idem_key = 'burst-7'").fetchone()[0]
    con.close()
    assert n == 1
    assert sorted(p.name for p in (srv.data / "jobs").iterdir()) == sorted(
        j["id"] for j in api.call("GET", "/jobs?limit=1000")[1]["jobs"])
    assert api.wait(j1["id"])["state"] == "done"


# ---------------------------------------------------------------- events
def _events(port: int, job_id: str, timeout: float = 60) -> list[tuple[str, dict]]:
    conn = http.client.HTTPConnection(HOST, port, timeout=timeout)
    conn.request("GET", f"/jobs/{job_id}/events", headers={"Authorization": f"Bearer {TOKEN}"})
    r = conn.getresponse()
    assert r.status == 200 and r.getheader("Content-Type").startswith("text/event-stream")
    events, event, t = [], None, time.monotonic()
    while time.monotonic() - t < timeout:
        line = r.fp.readline().decode()
        if not line:
            break
        line = line.rstrip("\n")
        if line.startswith("event: "):
            event = line[7:]
        elif line.startswith("data: "):
            events.append((event, json.loads(line[6:])))
            if event == "end":
                break
    conn.close()
    return events


def test_progress_events(served):
    srv, api = served
    status, job = api.submit(file=("e.glb", glb(6)), options=FAST)
    events = _events(srv.port, job["id"])
    kinds = [e for e, _ in events]
    assert kinds[-1] == "end" and set(kinds[:-1]) == {"progress"}, kinds
    progress = [d["progress"] for e, d in events if e == "progress"]
    assert progress == sorted(progress) and progress[-1] == 1.0, progress
    assert {d["state"] for e, d in events if e == "progress"} <= {"queued", "running", "done"}
    assert events[-1][1]["state"] == "done" and events[-1][1]["result"]["pages"] >= 1
    # a finished job's stream is one progress and one end; unknown and unauthenticated fail
    assert [e for e, _ in _events(srv.port, job["id"])] == ["progress", "end"]
    assert api.call("GET", f"/jobs/{'0' * 32}/events")[0] == 404
    assert api.raw("GET", f"/jobs/{job['id']}/events", token=False)[0] == 401


# ---------------------------------------------------------------- file modes
def test_data_folder_is_private(served):
    srv, api = served
    status, job = api.submit(file=("m.glb", glb()), options=FAST)
    assert api.wait(job["id"])["state"] == "done"
    loose = []
    for dirpath, dirs, files in os.walk(srv.data):
        for name in [*dirs, *files]:
            p = Path(dirpath) / name
            if p.stat().st_mode & 0o077:
                loose.append(f"{p.relative_to(srv.data)} {oct(p.stat().st_mode & 0o777)}")
    assert not loose, loose
    assert srv.data.stat().st_mode & 0o077 == 0
    with zipfile.ZipFile(io.BytesIO(api.call("GET", f"/jobs/{job['id']}/result")[1])) as z:
        assert "report.json" in z.namelist()


# ---------------------------------------------------------------- crashes and attempts
def test_a_server_crash_is_not_an_attempt(tmp_path, gl_ctx):
    """Killed mid-job, the service resumes the job on its next start without counting
    that attempt: a later worker death is then still retried."""
    srv = Server(tmp_path / "data", None, *LIMITS, workers=1)
    api = srv.start()
    try:
        slower = {**SLOW, "texel_size": 0.001}  # ~2-4 s on llvmpipe: killed twice mid-bake
        status, job = api.submit(file=("slow.glb", glb(40)), options=slower)
        assert api.wait(job["id"], states=("running", "done"))["state"] == "running"
        srv.stop(signal.SIGKILL)
        api = srv.start()
        running = api.wait(job["id"], states=("running", "done"))
        assert running["state"] == "running" and running["attempts"] == 1, running
        con = sqlite3.connect(srv.data / "jobs.sqlite")
        (pid,) = con.execute("SELECT pid FROM workers").fetchone()
        con.close()
        os.kill(pid, signal.SIGKILL)  # the worker dies once: the job is retried
        done = api.wait(job["id"], timeout=90)
        assert done["state"] == "done" and done["attempts"] == 2, done
        # the killed attempts left nothing behind in the job's folder
        assert sorted(p.name for p in (srv.data / "jobs" / job["id"]).iterdir()) == [
            "input", "result.zip"]
    finally:
        srv.stop(signal.SIGKILL)


# ---------------------------------------------------------------- the reference backend
def test_reference_backend_only_when_allowed(tmp_path):
    from gpubake.service.config import LimitError, ServiceConfig, job_options

    strict = ServiceConfig(data_dir=tmp_path)
    with pytest.raises(LimitError, match="--allow-reference"):
        job_options(strict, {"backend": "reference"})
    assert job_options(strict, {}).backend != "reference"
    allowed = ServiceConfig(data_dir=tmp_path, allow_reference=True)
    assert job_options(allowed, {"backend": "reference"}).backend == "reference"
    with pytest.raises(LimitError, match="limit of 4096"):
        job_options(strict, {"atlas_size": 8192})
    with pytest.raises(LimitError, match="viewer_assets names a folder on the server"):
        job_options(allowed, {"format": "vrml,html", "viewer_assets": "/etc"})


def test_operator_context_settings_are_checked_at_start_not_per_job(tmp_path):
    """--gl / --device / --port are the operator's: a bad combination stops the service
    at start (exit 2), and a job asking for the reference backend is not refused for
    the operator's context settings."""
    import argparse

    from gpubake.cli.main import build_parser
    from gpubake.errors import OptionError
    from gpubake.service.config import ServiceConfig, job_options

    def args(*extra):
        a = build_parser().parse_args(["serve", "--insecure-local", "--data-dir",
                                       str(tmp_path / "d"), *extra])
        assert isinstance(a, argparse.Namespace)
        return a

    afile = tmp_path / "afile"
    afile.write_text("x")
    for extra, shown in ((["--gl", "osmesa", "--device", "0"], "--device"),
                         (["--device", "-3"], "--device"), (["--port", "99999"], "--port"),
                         (["--port", "0"], "--port"),
                         (["--data-dir", str(afile)], "is a file"),
                         (["--data-dir", str(afile / "sub")], "is a file, not a folder")):
        with pytest.raises(OptionError, match=shown):
            ServiceConfig.from_args(args(*extra))
    cfg = ServiceConfig.from_args(args("--gl", "egl", "--device", "0", "--allow-reference"))
    ref = job_options(cfg, {"backend": "reference"})
    assert ref.backend == "reference"
    gl = job_options(cfg, {})
    assert (gl.gl_backend, gl.device) == ("egl", 0)
    with pytest.raises(OptionError, match="gl"):
        job_options(cfg, {"gl": "osmesa"})  # still not a job's option


def test_reference_backend_refused_over_http(tmp_path, gl_ctx):
    srv = Server(tmp_path / "data", None, "--max-upload-mb", "1", workers=1)
    api = srv.start()
    try:
        status, doc = api.submit(file=("a.glb", glb()), options={"backend": "reference"})
        assert status == 422 and "--allow-reference" in doc["error"]["message"], doc
    finally:
        assert srv.stop() == 0
