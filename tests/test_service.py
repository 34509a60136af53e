"""gpubake serve, driven over HTTP on a loopback port: submit/poll/download, the
input root, every limit and hostile input, cancel, a bounded concurrent load,
and a restart (SIGKILL) with jobs queued and running.

Every request goes to 127.0.0.1 only; every loop is bounded in count and time.
"""

from __future__ import annotations

import http.client
import io
import json
import os
import signal
import socket
import sqlite3
import stat
import struct
import subprocess
import sys
import threading
import time
import uuid
import zipfile
import zlib
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("fastapi")
pytest.importorskip("uvicorn")
pytest.importorskip("multipart")

from gpubake.synth import MeshSpec, SceneSpec, build_gltf, glb_bytes, quad_grid  # noqa: E402

pytestmark = pytest.mark.gl
TOKEN = "test-token-" + "5f2a9c" * 4
HOST = "127.0.0.1"
FAST = {"atlas_size": 256, "texel_size": 0.05}
# ~1-3 s on llvmpipe: the float64 reference backend over a 3,200-triangle grid
SLOW = {"backend": "reference", "atlas_size": 1024, "texel_size": 0.0012}
LIMITS = ["--max-upload-mb", "0.25", "--max-triangles", "5000", "--max-pages", "3",
          "--max-atlas-size", "1024", "--job-timeout", "60", "--allow-reference"]


# ---------------------------------------------------------------- scenes
def scene_doc(n: int = 3, lux: float = 100.0) -> tuple[dict, bytes]:
    pos, tri = quad_grid(n, n, size=(1.0, 1.0))
    ep = np.full((pos.shape[0], 3), lux) * (1.0 + pos[:, :1])
    mesh = MeshSpec(positions=pos, indices=tri, e_pos=ep, uv1=pos[:, :2].copy(), name="floor")
    return build_gltf(SceneSpec(meshes=[mesh]))


def glb(n: int = 3, lux: float = 100.0) -> bytes:
    return glb_bytes(*scene_doc(n, lux))


def glb_quads(k: int) -> bytes:
    """``k`` separate 1 m quads (``k`` charts)."""
    meshes = []
    for i in range(k):
        pos, tri = quad_grid(1, 1, size=(1.0, 1.0), origin=(2.0 * i, 0.0, 0.0))
        ep = np.outer((1.0 + pos[:, 0] - 2.0 * i + pos[:, 1]) * (i + 1), [1.0, 2.0, 3.0])
        meshes.append(MeshSpec(positions=pos, indices=tri, e_pos=ep,
                               uv1=pos[:, :2] - pos[:1, :2], name=f"quad{i}"))
    return glb_bytes(*build_gltf(SceneSpec(meshes=meshes)))


def gltf_with_uri(uri: str) -> bytes:
    doc, _blob = scene_doc()
    doc["buffers"][0]["uri"] = uri
    return json.dumps(doc).encode()


# ---------------------------------------------------------------- HTTP
def multipart(fields: dict[str, str], files: dict[str, tuple[str, bytes]]) -> tuple[bytes, str]:
    boundary = uuid.uuid4().hex
    out = io.BytesIO()
    for k, v in fields.items():
        out.write(f'--{boundary}\r\nContent-Disposition: form-data; name="{k}"\r\n\r\n'.encode())
        out.write(v.encode() + b"\r\n")
    for k, (name, data) in files.items():
        out.write(f'--{boundary}\r\nContent-Disposition: form-data; name="{k}"; '
                  f'filename="{name}"\r\nContent-Type: application/octet-stream\r\n\r\n'.encode())
        out.write(data + b"\r\n")
    out.write(f"--{boundary}--\r\n".encode())
    return out.getvalue(), f"multipart/form-data; boundary={boundary}"


class Api:
    def __init__(self, port: int, token: str | None = TOKEN) -> None:
        self.port = port
        self.token = token
        self.errors_seen = 0

    def raw(self, method: str, path: str, body: bytes | None = None,
            headers: dict | None = None, token: str | None | bool = True, timeout: float = 30):
        h = dict(headers or {})
        tok = self.token if token is True else token
        if tok:
            h["Authorization"] = f"Bearer {tok}"
        conn = http.client.HTTPConnection(HOST, self.port, timeout=timeout)
        try:
            conn.request(method, path, body=body, headers=h)
            r = conn.getresponse()
            return r.status, dict(r.getheaders()), r.read()
        finally:
            conn.close()

    def call(self, method: str, path: str, **kw) -> tuple[int, dict | bytes]:
        status, headers, data = self.raw(method, path, **kw)
        ctype = headers.get("content-type", "")
        if status >= 400:
            assert ctype.startswith("application/json"), (status, ctype, data[:200])
            doc = json.loads(data)
            assert doc["error"]["status"] == status and isinstance(doc["error"]["message"], str)
            assert b"Traceback" not in data and b'File "' not in data, data
            self.errors_seen += 1
            return status, doc
        if ctype.startswith("application/json"):
            return status, json.loads(data)
        return status, data

    def submit(self, file: tuple[str, bytes] | None = None, scene: str | None = None,
               options: dict | str | None = None, timeout_s: float | None = None, **kw):
        fields = {}
        if scene is not None:
            fields["scene"] = scene
        if options is not None:
            fields["options"] = options if isinstance(options, str) else json.dumps(options)
        if timeout_s is not None:
            fields["timeout_s"] = str(timeout_s)
        body, ctype = multipart(fields, {"file": file} if file else {})
        return self.call("POST", "/jobs", body=body, headers={"Content-Type": ctype}, **kw)

    def job(self, job_id: str) -> dict:
        status, doc = self.call("GET", f"/jobs/{job_id}")
        assert status == 200, doc
        return doc

    def wait(self, job_id: str, states=("done", "failed", "cancelled"), timeout: float = 60,
             seen_progress: list | None = None) -> dict:
        t = time.monotonic()
        while time.monotonic() - t < timeout:
            doc = self.job(job_id)
            if seen_progress is not None:
                seen_progress.append(doc["progress"])
            if doc["state"] in states:
                return doc
            time.sleep(0.05)
        raise AssertionError(f"job {job_id} still {doc['state']} after {timeout} s")


def free_port() -> int:
    with socket.socket() as s:
        s.bind((HOST, 0))
        return s.getsockname()[1]


def children(pid: int) -> list[int]:
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                fields = Path(f"/proc/{d}/stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                out.append(int(d))
    return out


def rss_bytes(pid: int) -> int:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0


class Server:
    def __init__(self, data: Path, root: Path | None, *extra: str, workers: int = 2) -> None:
        self.data, self.root, self.extra, self.workers = data, root, list(extra), workers
        self.proc: subprocess.Popen | None = None
        self.port = 0
        self.log = data.parent / f"{data.name}-serve.log"

    def cmd(self, port: int) -> list[str]:
        cmd = [sys.executable, "-m", "gpubake.cli", "serve", "--host", HOST, "--port", str(port),
               "--data-dir", str(self.data), "--workers", str(self.workers),
               "--log-level", "warning", *self.extra]
        if self.root is not None:
            cmd += ["--input-root", str(self.root)]
        return cmd

    def start(self, timeout: float = 60) -> Api:
        env = {**os.environ, "GPUBAKE_TOKEN": TOKEN}
        for _attempt in range(3):
            self.port = free_port()
            with open(self.log, "ab") as log:
                self.proc = subprocess.Popen(self.cmd(self.port), env=env, stdout=log,
                                             stderr=subprocess.STDOUT, start_new_session=True)
            api = Api(self.port)
            t = time.monotonic()
            while time.monotonic() - t < timeout and self.proc.poll() is None:
                try:
                    status, doc = api.call("GET", "/health", token=False, timeout=2)
                    if status == 200 and doc["workers_ready"] >= self.workers:
                        return api
                except OSError:
                    pass
                time.sleep(0.1)
            if self.proc.poll() is None:
                break
        raise AssertionError("service did not start:\n" + self.log.read_text()[-3000:])

    def pids(self) -> list[int]:
        return [self.proc.pid, *children(self.proc.pid)] if self.proc else []

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 20) -> int | None:
        if self.proc is None or self.proc.poll() is not None:
            return self.proc.returncode if self.proc else None
        self.proc.send_signal(sig)
        try:
            return self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)
            return self.proc.wait(10)


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    r = tmp_path_factory.mktemp("root")
    (r / "sub").mkdir()
    (r / "room.glb").write_bytes(glb())
    (r / "sub" / "slow.glb").write_bytes(glb(40))
    (r / "notes.txt").write_text("x")
    outside = r.parent / f"{r.name}-outside.glb"
    outside.write_bytes(glb())
    (r / "link.glb").symlink_to(outside)
    return r


@pytest.fixture(scope="module")
def server(tmp_path_factory, root, gl_ctx):
    srv = Server(tmp_path_factory.mktemp("svc") / "data", root, *LIMITS, workers=2)
    api = srv.start()
    yield srv, api
    code = srv.stop()
    assert code == 0, srv.log.read_text()[-3000:]
    assert not [p for p in srv.pids() if Path(f"/proc/{p}").exists()]


# ---------------------------------------------------------------- start-up refusals
def test_refuses_to_start_without_token_or_on_public_insecure(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "GPUBAKE_TOKEN"}
    base = [sys.executable, "-m", "gpubake.cli", "serve", "--data-dir", str(tmp_path / "d"),
            "--port", str(free_port())]
    cases = [([], env, "without a bearer token"),
             (["--insecure-local", "--host", "0.0.0.0"], env, "loopback only"),
             ([], {**env, "GPUBAKE_TOKEN": "short"}, "too short"),
             (["--token-file", str(tmp_path / "missing")], env, "token-file")]
    for extra, e, msg in cases:
        r = subprocess.run(base + extra, env=e, capture_output=True, text=True, timeout=60)
        assert r.returncode == 2 and msg in r.stderr, (extra, r.returncode, r.stderr)
        assert "Traceback" not in r.stderr


# ---------------------------------------------------------------- basics
def test_health_docs_and_auth(server):
    _srv, api = server
    status, doc = api.call("GET", "/health", token=False)
    assert status == 200 and doc["status"] == "ok" and doc["workers_ready"] == 2
    status, schema = api.call("GET", "/openapi.json", token=False)
    assert status == 200 and {"/jobs", "/jobs/{job_id}", "/jobs/{job_id}/result",
                              "/jobs/{job_id}/cancel", "/health"} <= set(schema["paths"])
    status, html = api.call("GET", "/docs", token=False)
    assert status == 200 and b"swagger" in html.lower()
    some = "0" * 32
    for method, path in (("GET", "/jobs"), ("GET", f"/jobs/{some}"), ("POST", "/jobs"),
                         ("GET", f"/jobs/{some}/result"), ("POST", f"/jobs/{some}/cancel"),
                         ("DELETE", f"/jobs/{some}")):
        for tok in (False, "wrong-token-0123456789"):
            status, headers, body = api.raw(method, path, token=tok)
            assert status == 401, (method, path, status)
            assert headers.get("www-authenticate") == "Bearer"
            assert json.loads(body)["error"]["message"] == "missing or wrong bearer token"
    status, _ = api.call("GET", "/nowhere")
    assert status == 404
    status, _ = api.call("PUT", "/jobs")
    assert status == 405
    status, _ = api.call("GET", "/jobs/not-an-id")
    assert status == 404
    status, _ = api.call("GET", "/jobs?state=bogus")
    assert status == 422
    status, _ = api.call("GET", "/jobs?limit=0")
    assert status == 422


def test_submit_poll_download(server, tmp_path, gl_session):
    srv, api = server
    status, job = api.submit(file=("My Scene.glb", glb(4)),
                             options={**FAST, "format": "vrml,gltf", "hdr": True})
    assert status == 201, job
    assert job["state"] == "queued" and job["scene"] == "My_Scene.glb"
    progress: list[float] = []
    done = api.wait(job["id"], seen_progress=progress)
    assert done["state"] == "done", done
    assert done["progress"] == 1.0 and all(0.0 <= p <= 1.0 for p in progress)
    assert progress == sorted(progress)
    res = done["result"]
    # the worker's context names the renderer this process's session does (same backend)
    assert res["pages"] >= 1 and res["renderer"] == gl_session.renderer, res
    status, data = api.call("GET", done["links"]["result"])
    assert status == 200
    z = zipfile.ZipFile(io.BytesIO(data))
    names = z.namelist()
    assert not [n for n in names if n.startswith("/") or ".." in n.split("/") or "\\" in n]
    assert {"report.json", "My_Scene.wrl", "My_Scene.glb", "atlas_000.png",
            "atlas_000.exr"} <= set(names)
    assert sorted(names) == sorted(res["files"])
    report = json.loads(z.read("report.json"))
    assert report["atlases"]["count"] == res["pages"]
    assert z.read("atlas_000.png")[:8] == b"\x89PNG\r\n\x1a\n"
    # listed, newest first, with counts
    status, listing = api.call("GET", "/jobs?state=done&limit=5")
    assert status == 200 and listing["jobs"][0]["id"] == job["id"]
    assert listing["counts"]["done"] >= 1
    # a finished job's result cannot be cancelled; it can be deleted
    status, doc = api.call("POST", f"/jobs/{job['id']}/cancel")
    assert status == 409
    status, _ = api.call("DELETE", f"/jobs/{job['id']}")
    assert status == 204
    assert api.call("GET", f"/jobs/{job['id']}")[0] == 404
    assert not (srv.data / "jobs" / job["id"]).exists()


def test_scenes_under_the_input_root(server, root):
    _srv, api = server
    status, job = api.submit(scene="room.glb", options=FAST)
    assert status == 201 and job["source"] == "root", job
    assert api.wait(job["id"])["state"] == "done"
    for name, code in (("../room.glb", 422), ("/etc/passwd", 422), ("sub/../../x.glb", 422),
                       ("sub\\..\\..\\x.glb", 422), ("missing.glb", 404), ("notes.txt", 422),
                       ("link.glb", 422), ("C:/x.glb", 422), ("", 422)):
        status, doc = api.submit(scene=name, options=FAST)
        assert status == code, (name, status, doc)
        assert str(root) not in doc["error"]["message"]
    status, doc = api.submit(scene="room.glb", file=("a.glb", glb()))
    assert status == 422 and "either" in doc["error"]["message"]
    status, doc = api.submit()
    assert status == 422


# ---------------------------------------------------------------- hostile inputs
def _zip(members: list[tuple[zipfile.ZipInfo | str, bytes]]) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        for info, data in members:
            z.writestr(info, data)
    return buf.getvalue()


def test_hostile_uploads(server):
    srv, api = server
    data_dir = str(srv.data)
    # path traversal from an uploaded scene: refused with the loader's exit code 4
    for uri, word in (("../../jobs.sqlite", "escapes"), ("../../../../etc/passwd", "escapes"),
                      ("/etc/passwd", "absolute"), ("file:///etc/passwd", "absolute"),
                      ("..%2F..%2Fjobs.sqlite", "escapes"), ("missing.bin", "not found")):
        status, doc = api.submit(file=("s.gltf", gltf_with_uri(uri)))
        assert status == 422 and doc["error"]["exit_code"] == 4, (uri, doc)
        assert word in doc["error"]["message"] and data_dir not in doc["error"]["message"]
    # an image reference inside a .glb is checked the same way
    d, blob = scene_doc()
    d["images"] = [{"uri": "../../../secret.png"}]
    status, doc = api.submit(file=("i.glb", glb_bytes(d, blob)))
    assert status == 422 and doc["error"]["exit_code"] == 4
    # corrupt / truncated / not glTF: exit code 3
    for name, data in (("c.glb", b"glTF\x02\x00\x00\x00\xff\xff\x00\x00junk"),
                       ("t.glb", glb()[:30]), ("n.gltf", b"{not json"),
                       ("a.gltf", b'{"no": "asset"}')):
        status, doc = api.submit(file=(name, data))
        assert status == 422 and doc["error"]["exit_code"] == 3, (name, doc)
    # not a scene type
    status, doc = api.submit(file=("x.txt", b"hello"))
    assert status == 415
    # a file name with a path is reduced to its last part inside the upload
    status, job = api.submit(file=("../../evil name.glb", glb()), options=FAST)
    assert status == 201 and job["scene"] == "evil_name.glb"
    assert not list(srv.data.parent.glob("evil*")) and not list(srv.data.glob("evil*"))
    # invalid data found by the worker's loader: the job fails with exit code 5
    d, blob = scene_doc()
    arr = np.frombuffer(blob, np.float32).copy()
    acc = d["accessors"][d["meshes"][0]["primitives"][0]["attributes"]["_ILLUMINANCE_POS"]]
    arr[d["bufferViews"][acc["bufferView"]]["byteOffset"] // 4] = np.nan
    status, bad = api.submit(file=("nan.glb", glb_bytes(d, arr.tobytes())))
    assert status == 201
    failed = api.wait(bad["id"])
    assert failed["state"] == "failed" and failed["error"]["exit_code"] == 5
    assert "_ILLUMINANCE_POS" in failed["error"]["message"]
    assert data_dir not in failed["error"]["message"]
    assert api.call("GET", f"/jobs/{bad['id']}/result")[0] == 409
    assert api.wait(job["id"])["state"] == "done"
    # options
    for opts, word in (("{nope", "not JSON"), ("[1, 2]", "JSON object"),
                       ({"bogus": 1}, "unknown option"), ({"atlas_size": 4096}, "limit"),
                       ({"atlas_size": "x"}, "number"), ({"false_color": "/etc/passwd"},
                                                         "not accepted"),
                       ({"gl_backend": "osmesa"}, "not settable here")):
        status, doc = api.submit(file=("a.glb", glb()), options=opts)
        assert status == 422 and word in doc["error"]["message"], (opts, doc)
    for t in ("0", "-1", "61", "nan", "abc"):
        status, doc = api.submit(file=("a.glb", glb()), timeout_s=t)
        assert status == 422, (t, doc)
    # zips: one scene and its files is fine; unsafe names, links, bombs are refused
    d, blob = scene_doc()
    d["buffers"][0]["uri"] = "data/scene.bin"
    ok = _zip([("scene.gltf", json.dumps(d).encode()), ("data/scene.bin", blob)])
    status, zjob = api.submit(file=("bundle.zip", ok), options=FAST)
    assert status == 201 and zjob["scene"] == "zip/scene.gltf", zjob
    link = zipfile.ZipInfo("link.bin")
    link.external_attr = (stat.S_IFLNK | 0o777) << 16
    for members, code, word in (
            ([("../evil.bin", b"x"), ("s.glb", glb())], 422, "'..'"),
            ([("/abs.bin", b"x"), ("s.glb", glb())], 422, "absolute"),
            ([(link, b"/etc/passwd"), ("s.glb", glb())], 422, "links"),
            ([("a.glb", glb()), ("b.glb", glb())], 422, "exactly one"),
            ([("readme.txt", b"x")], 422, "exactly one"),
            ([("s.glb", glb()), ("zeros.bin", bytes(1_100_000))], 413, "unpacks")):
        status, doc = api.submit(file=("z.zip", _zip(members)))
        assert status == code and word in doc["error"]["message"], (members[0][0], doc)
    status, doc = api.submit(file=("z.zip", b"PK\x03\x04 not really"))
    assert status == 422
    d["buffers"][0]["uri"] = "../outside.bin"
    status, doc = api.submit(file=("z.zip", _zip([("s.gltf", json.dumps(d).encode())])))
    assert status == 422 and doc["error"]["exit_code"] == 4
    assert api.wait(zjob["id"])["state"] == "done"
    # nothing was written outside the job folders
    assert sorted(p.name for p in srv.data.iterdir()) == sorted(
        ["jobs", "jobs.sqlite", "jobs.sqlite-shm", "jobs.sqlite-wal", "service.lock"])


# ---------------------------------------------------------------- limits
def test_limits(server):
    srv, api = server
    # request bodies over --max-upload-mb: by Content-Length, before reading
    conn = http.client.HTTPConnection(HOST, srv.port, timeout=30)
    conn.putrequest("POST", "/jobs")
    conn.putheader("Authorization", f"Bearer {TOKEN}")
    conn.putheader("Content-Type", "multipart/form-data; boundary=x")
    conn.putheader("Content-Length", str(10 << 20))
    conn.endheaders()
    r = conn.getresponse()
    doc = json.loads(r.read())
    conn.close()
    assert r.status == 413 and "limit" in doc["error"]["message"]
    # ... and while reading a chunked body that has no Content-Length
    body, ctype = multipart({}, {"file": ("big.glb", bytes(400_000))})
    conn = http.client.HTTPConnection(HOST, srv.port, timeout=30)
    try:
        conn.request("POST", "/jobs",
                     body=(body[i:i + 16384] for i in range(0, len(body), 16384)),
                     headers={"Authorization": f"Bearer {TOKEN}", "Content-Type": ctype,
                              "Transfer-Encoding": "chunked"}, encode_chunked=True)
    except (BrokenPipeError, ConnectionResetError):
        pass  # the answer may come before the whole body is sent
    r = conn.getresponse()
    doc = json.loads(r.read())
    conn.close()
    assert r.status == 413 and "limit" in doc["error"]["message"], doc
    # triangles (counted over node instances, before any decoding)
    status, doc = api.submit(file=("big.glb", glb(60)))  # 7,200 triangles
    assert status == 413 and "7,200 triangles" in doc["error"]["message"], doc
    d, blob = scene_doc()
    d["nodes"] = [{"children": [i + 1, i + 1]} for i in range(40)] + [{"mesh": 0}]
    d["scenes"] = [{"nodes": [0]}]
    status, doc = api.submit(file=("dag.glb", glb_bytes(d, blob)))
    assert status == 413 and "triangles" in doc["error"]["message"]
    d["nodes"] = [{"children": [i + 1, i + 1]} for i in range(40)] + [{}]  # no mesh at all
    status, doc = api.submit(file=("nodes.glb", glb_bytes(d, blob)))
    assert status == 413 and "node instances" in doc["error"]["message"], doc
    # a texture whose header claims 100,000 x 100,000 pixels (decoding it would take 30 GB)
    d, blob = scene_doc()
    ihdr = struct.pack(">IIBBBBB", 100_000, 100_000, 8, 2, 0, 0, 0)
    png = (b"\x89PNG\r\n\x1a\n" + struct.pack(">I", 13) + b"IHDR" + ihdr
           + struct.pack(">I", zlib.crc32(b"IHDR" + ihdr)) + bytes(64))
    d["bufferViews"].append({"buffer": 0, "byteOffset": len(blob), "byteLength": len(png)})
    d["images"] = [{"bufferView": len(d["bufferViews"]) - 1, "mimeType": "image/png"}]
    blob += png
    d["buffers"][0]["byteLength"] = len(blob)
    status, doc = api.submit(file=("bomb.glb", glb_bytes(d, blob)))
    assert status == 413 and "100000 x 100000 pixels" in doc["error"]["message"], doc
    # pages: known once the layout is made -> the job fails
    status, job = api.submit(file=("p.glb", glb_quads(8)), options={"atlas_size": 64,
                                                                    "texel_size": 0.02})
    assert status == 201
    failed = api.wait(job["id"])
    assert failed["state"] == "failed" and "atlas pages" in failed["error"]["message"]
    assert failed["error"]["exit_code"] == 2
    # per-job timeout: the worker is killed, the job fails, a new worker takes over
    status, job = api.submit(file=("slow.glb", glb(40)), options=SLOW, timeout_s=0.5)
    assert status == 201
    failed = api.wait(job["id"], timeout=30)
    assert failed["state"] == "failed" and "timed out after 0.5 s" in failed["error"]["message"]
    # not timed (a loaded 2-core machine): failed no earlier than its deadline, in its one
    # attempt, its bake cut short, and the worker process that ran it killed
    assert failed["finished"] - failed["started"] >= 0.5 and failed["attempts"] == 1
    assert failed["progress"] < 1.0 and failed["result"] is None
    con = sqlite3.connect(srv.data / "jobs.sqlite")
    (pid,) = con.execute("SELECT worker_pid FROM jobs WHERE id = ?", (job["id"],)).fetchone()
    con.close()
    assert pid and not Path(f"/proc/{pid}").exists(), pid
    assert not (srv.data / "jobs" / job["id"] / "result.zip").exists()
    assert not list((srv.data / "jobs" / job["id"]).glob(".out.partial*"))
    status, job = api.submit(file=("after.glb", glb()), options=FAST)
    assert api.wait(job["id"])["state"] == "done"


def test_cancel_queued_and_running(server):
    srv, api = server
    slow = [api.submit(file=("slow.glb", glb(40)), options=SLOW)[1] for _ in range(2)]
    status, queued = api.submit(file=("q.glb", glb()), options=FAST)
    status, doc = api.call("POST", f"/jobs/{queued['id']}/cancel")
    assert status == 200 and doc["state"] == "cancelled"
    assert api.call("POST", f"/jobs/{queued['id']}/cancel")[0] == 409
    running = api.wait(slow[0]["id"], states=("running", "done", "failed"))
    assert running["state"] == "running", running
    status, doc = api.call("POST", f"/jobs/{slow[0]['id']}/cancel")
    assert status == 200 and doc["state"] == "cancelled"
    assert api.call("DELETE", f"/jobs/{slow[1]['id']}")[0] in (409, 204)
    api.wait(slow[1]["id"], timeout=60)
    # the cancelled job stays cancelled, without a result; the worker is free again soon
    time.sleep(0.5)
    for j in (queued, slow[0]):
        doc = api.job(j["id"])
        assert doc["state"] == "cancelled" and doc["result"] is None
        assert api.call("GET", f"/jobs/{j['id']}/result")[0] == 409
        assert not (srv.data / "jobs" / j["id"] / "result.zip").exists()
    assert api.job(queued["id"])["started"] is None  # never ran
    status, job = api.submit(file=("after.glb", glb()), options=FAST)
    assert api.wait(job["id"])["state"] == "done"
    # not timed (a loaded 2-core machine; every wait above is bounded, a hang guard): the
    # cancelled run was one attempt, not retried as if its worker had crashed
    assert api.job(slow[0]["id"])["attempts"] == 1


def test_concurrent_load(server, record_property):
    """A bounded load: 30 jobs from 6 client threads onto 2 workers; every result valid,
    the service process's memory bounded."""
    srv, api = server
    n_jobs, n_threads = 30, 6
    peak = [0]
    peak_server = [0]
    stop = threading.Event()

    def sample():
        while not stop.is_set():
            peak[0] = max(peak[0], sum(rss_bytes(p) for p in srv.pids()))
            peak_server[0] = max(peak_server[0], rss_bytes(srv.proc.pid))
            time.sleep(0.05)

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    ids: list[str] = []
    lock = threading.Lock()
    errors: list[object] = []

    def client(k: int):
        try:
            for i in range(n_jobs // n_threads):
                status, job = api.submit(file=(f"load{k}_{i}.glb", glb(6, 10.0 * (i + 1))),
                                         options=FAST)
                assert status == 201, job
                with lock:
                    ids.append(job["id"])
        except BaseException as exc:  # noqa: BLE001
            errors.append(exc)

    t0 = time.monotonic()
    threads = [threading.Thread(target=client, args=(k,)) for k in range(n_threads)]
    for th in threads:
        th.start()
    for th in threads:
        th.join(60)
    assert not errors, errors
    t_submit = time.monotonic() - t0
    jobs = [api.wait(i, timeout=90 - (time.monotonic() - t0)) for i in ids]
    wall = time.monotonic() - t0
    stop.set()
    sampler.join(2)
    assert len(jobs) == n_jobs and all(j["state"] == "done" for j in jobs), jobs
    for j in jobs:  # every result a valid zip of the outputs its job lists
        status, data = api.call("GET", j["links"]["result"])
        assert status == 200
        with zipfile.ZipFile(io.BytesIO(data)) as z:
            assert z.testzip() is None and sorted(z.namelist()) == sorted(j["result"]["files"])
            assert json.loads(z.read("report.json"))["atlases"]["count"] == j["result"]["pages"]
    bake_s = [j["result"]["wall_s"] for j in jobs]
    stats = {"jobs": n_jobs, "workers": 2, "wall_s": round(wall, 2),
             "submit_s": round(t_submit, 2), "throughput_jobs_per_s": round(n_jobs / wall, 2),
             "job_wall_s_median": round(float(np.median(bake_s)), 3),
             "peak_rss_mb_service_and_workers": round(peak[0] / 2**20, 1),
             "peak_rss_mb_service": round(peak_server[0] / 2**20, 1)}
    print("load:", json.dumps(stats))
    for k, v in stats.items():
        record_property(k, v)
    assert peak[0] < 3 * 2**30
    assert peak_server[0] < 400 * 2**20  # the API process holds no scene and no page


# ---------------------------------------------------------------- restart
def test_restart_with_queued_and_running_jobs(tmp_path, root, gl_ctx):
    srv = Server(tmp_path / "data", root, *LIMITS, workers=1)
    api = srv.start()
    try:
        status, first = api.submit(file=("first.glb", glb()), options=FAST)
        assert api.wait(first["id"])["state"] == "done"
        zip_before = api.call("GET", f"/jobs/{first['id']}/result")[1]
        slow_opts = SLOW
        ids = [api.submit(file=("slow.glb", glb(40)), options=slow_opts)[1]["id"]]
        ids += [api.submit(file=(f"q{i}.glb", glb(3, 50.0 + i)), options=FAST)[1]["id"]
                for i in range(3)]
        assert api.wait(ids[0], states=("running", "done"))["state"] == "running"
        pids = srv.pids()
        assert len(pids) >= 2  # the service and its worker
        srv.stop(signal.SIGKILL)
        t = time.monotonic()
        while [p for p in pids if Path(f"/proc/{p}").exists()] and time.monotonic() - t < 10:
            time.sleep(0.05)
        assert not [p for p in pids if Path(f"/proc/{p}").exists()], "workers outlived it"
        con = sqlite3.connect(srv.data / "jobs.sqlite")
        states = dict(con.execute("SELECT id, state FROM jobs").fetchall())
        con.close()
        assert states[ids[0]] == "running" and {states[i] for i in ids[1:]} == {"queued"}

        api = srv.start()
        # a second service on the same data folder is refused
        r = subprocess.run(Server(srv.data, None).cmd(free_port()),
                           env={**os.environ, "GPUBAKE_TOKEN": TOKEN}, capture_output=True,
                           text=True, timeout=60)
        assert r.returncode == 2 and "another gpubake serve" in r.stderr
        jobs = [api.wait(i, timeout=60) for i in ids]
        assert [j["state"] for j in jobs] == ["done"] * 4, jobs
        # the service's death is not the job's: the attempt it cut short is not counted
        assert jobs[0]["attempts"] == 1
        assert api.call("GET", f"/jobs/{first['id']}/result")[1] == zip_before
        status, listing = api.call("GET", "/jobs")
        assert len(listing["jobs"]) == 5 and listing["counts"]["done"] == 5

        # a graceful stop puts a running job back in the queue
        status, job = api.submit(file=("slow.glb", glb(40)), options=slow_opts)
        assert api.wait(job["id"], states=("running", "done"))["state"] == "running"
        assert srv.stop(signal.SIGTERM) == 0
        con = sqlite3.connect(srv.data / "jobs.sqlite")
        state, attempts = con.execute("SELECT state, attempts FROM jobs WHERE id = ?",
                                      (job["id"],)).fetchone()
        mode = con.execute("PRAGMA journal_mode").fetchone()[0]
        con.close()
        assert (state, attempts, mode) == ("queued", 0, "wal")
    finally:
        srv.stop(signal.SIGKILL)


def test_workers_are_spawned_without_the_serving_script(tmp_path):
    """Bake workers are spawned inside ``procs.main_not_reimported``, so a script that
    serves without an ``if __name__ == "__main__":`` guard is not run again in them (its
    second run would start another service in the worker)."""
    import multiprocessing.spawn as spawn

    from gpubake.service.config import ServiceConfig
    from gpubake.service.db import JobStore
    from gpubake.service.worker import WorkerPool

    seen = []

    class Proc:
        pid = 12345

        def __init__(self, **kw):
            self.kw = kw

        def start(self):
            seen.append(sorted(spawn.get_preparation_data("w")))

    class Ctx:
        Process = Proc

    cfg = ServiceConfig(data_dir=tmp_path, workers=1)
    pool = WorkerPool(cfg, JobStore(cfg.db_path))
    pool._ctx = Ctx()
    pool._spawn(0)
    assert len(seen) == 1
    assert not {"init_main_from_path", "init_main_from_name"} & set(seen[0])


def test_the_service_page_limit_is_the_layouts(tmp_path, room_path):
    """A job's layout gets the service's --max-pages, so a scene that needs more is
    refused before it is unwrapped (PageLimitError), worded as this service's limit."""
    import dataclasses

    from gpubake.errors import PageLimitError
    from gpubake.exchange.gltf import load_gltf
    from gpubake.layout import make_charts
    from gpubake.service.config import ServiceConfig, job_options

    cfg = ServiceConfig(data_dir=tmp_path, max_pages=5)
    opts = job_options(cfg, {})
    assert opts.layout.max_pages == 5
    mm = load_gltf(room_path)
    mm = dataclasses.replace(mm, positions=mm.positions * 1000.0)
    with pytest.raises(PageLimitError) as e:
        make_charts(mm, opts.layout)
    assert e.value.limit == 5 and e.value.pages.startswith("at least ")
