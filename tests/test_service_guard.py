"""gpubake serve's connection guards (gpubake/service/guard.py), over loopback: a
slowloris from one address, stalled connections from many, a stalled request body, and
no false positives for keep-alive clients and slow-but-steady uploads.

The server runs with short limits (1.5 s header and body timeouts, 8 connections per
address). All of 127.0.0.0/8 is loopback on Linux: the attacker connects from
127.0.0.1 (or 127.0.0.1x), the innocent client from 127.0.0.2. Every loop is bounded
in time; every socket is closed in a ``finally``.
"""

from __future__ import annotations

import http.client
import json
import selectors
import socket
import time
from pathlib import Path

import pytest
from test_service import FAST, HOST, LIMITS, TOKEN, Server, glb, multipart

pytestmark = pytest.mark.gl

HEADER_T = 1.5
BODY_T = 1.5
PER_ADDR = 8
MARGIN = 1.5  # slack on every "closed by the server by then" on 2 busy cores
GUARD = ["--header-timeout", str(HEADER_T), "--body-timeout", str(BODY_T),
         "--max-client-connections", str(PER_ADDR)]
PARTIAL = b"GET /health HTTP/1.1\r\nHost: x\r\nX-Slow: "


@pytest.fixture(scope="module")
def guarded(tmp_path_factory, gl_ctx):
    srv = Server(tmp_path_factory.mktemp("guard") / "data", None, *LIMITS, *GUARD, workers=1)
    api = srv.start()
    yield srv, api
    code = srv.stop()
    assert code == 0, srv.log.read_text()[-3000:]
    assert not [p for p in srv.pids() if Path(f"/proc/{p}").exists()]


# ---------------------------------------------------------------- helpers
def connect(port: int, source: str = "127.0.0.1", timeout: float = 5) -> socket.socket:
    return socket.create_connection((HOST, port), timeout=timeout, source_address=(source, 0))


def health(port: int, source: str, timeout: float = 5) -> tuple[int, float]:
    """GET /health from ``source``: (status, seconds)."""
    t = time.monotonic()
    conn = http.client.HTTPConnection(HOST, port, timeout=timeout, source_address=(source, 0))
    try:
        conn.request("GET", "/health")
        r = conn.getresponse()
        r.read()
        return r.status, time.monotonic() - t
    finally:
        conn.close()


class Attack:
    """Sockets that sent a partial request; some dribble a byte every ``every`` s.
    :meth:`watch` reads them all until each is closed by the server or time is up."""

    def __init__(self) -> None:
        self.socks: list[socket.socket] = []
        self.opened: dict[socket.socket, float] = {}
        self.dribblers: set[socket.socket] = set()
        self.data: dict[socket.socket, bytes] = {}
        self.closed: dict[socket.socket, float] = {}  # seconds after its open
        self.sel = selectors.DefaultSelector()
        self.last_dribble = 0.0

    def open(self, port: int, source: str, dribble: bool = False) -> None:
        s = connect(port, source)
        self.socks.append(s)
        self.opened[s] = time.monotonic()
        self.data[s] = b""
        s.sendall(PARTIAL)
        s.setblocking(False)
        self.sel.register(s, selectors.EVENT_READ)
        if dribble:
            self.dribblers.add(s)

    def _closed(self, s: socket.socket) -> None:
        self.closed[s] = time.monotonic() - self.opened[s]
        self.sel.unregister(s)
        self.dribblers.discard(s)

    def watch(self, until: float, every: float = 0.3, stop_when_all_closed: bool = True,
              stop=None) -> None:
        while time.monotonic() < until:
            if stop_when_all_closed and len(self.closed) == len(self.socks):
                return
            if stop is not None and stop():
                return
            now = time.monotonic()
            if now - self.last_dribble >= every:
                self.last_dribble = now
                for s in list(self.dribblers):
                    try:
                        s.send(b"a")
                    except BlockingIOError:
                        pass
                    except OSError:  # reset / broken pipe: the server closed it
                        self._closed(s)
            for key, _ in self.sel.select(timeout=0.05):
                s = key.fileobj
                try:
                    chunk = s.recv(65536)
                except BlockingIOError:
                    continue
                except OSError:
                    chunk = b""
                if chunk:
                    self.data[s] += chunk
                else:
                    self._closed(s)

    def status(self, s: socket.socket) -> int | None:
        head = self.data[s][:12]
        return int(head[9:12]) if head.startswith(b"HTTP/1.1 ") and head[9:12].isdigit() else None

    def close(self) -> None:
        self.sel.close()
        for s in self.socks:
            s.close()


def read_response(s: socket.socket, timeout: float) -> tuple[int | None, bytes, bool, float]:
    """Read from ``s`` until EOF or ``timeout``: (status, body, closed, seconds)."""
    t = time.monotonic()
    data = b""
    closed = False
    while time.monotonic() - t < timeout:
        s.settimeout(max(0.01, timeout - (time.monotonic() - t)))
        try:
            chunk = s.recv(65536)
        except TimeoutError:
            break
        except OSError:
            closed = True
            break
        if not chunk:
            closed = True
            break
        data += chunk
    elapsed = time.monotonic() - t
    head, _, body = data.partition(b"\r\n\r\n")
    status = int(head[9:12]) if head.startswith(b"HTTP/1.1 ") else None
    return status, body, closed, elapsed


def json_error(body: bytes, status: int) -> None:
    doc = json.loads(body)
    assert doc["error"]["status"] == status and isinstance(doc["error"]["message"], str), doc


# ---------------------------------------------------------------- slowloris
def test_slowloris_from_one_address(guarded):
    """260 stalled connections from 127.0.0.1 (4 of them dribbling a header byte every
    0.3 s): /health from 127.0.0.2 answers at once; the connections over the per-address
    cap are refused (429) at once; the others are cut at the header deadline."""
    srv, _api = guarded
    attack = Attack()
    try:
        t0 = time.monotonic()
        for i in range(260):
            attack.open(srv.port, "127.0.0.1", dribble=i < 4)
        opened_s = time.monotonic() - t0
        # the innocent client, while every attacking connection is still open or refused
        status, health_s = health(srv.port, "127.0.0.2")
        assert status == 200 and health_s < 2.0, (status, health_s)
        attack.watch(until=time.monotonic() + HEADER_T + 2 * MARGIN)
        statuses = [attack.status(s) for s in attack.socks]
        refused = [s for s in attack.socks if attack.status(s) == 429]
        held = [s for s in attack.socks if s not in refused]
        summary = (f"opened in {opened_s:.2f} s, /health in {health_s * 1000:.0f} ms; "
                   f"{len(refused)} refused, {len(held)} held, {len(attack.closed)} closed; "
                   f"statuses {sorted(set(statuses), key=str)}")
        print(summary)
        assert len(attack.closed) == len(attack.socks), summary
        assert len(refused) >= 260 - PER_ADDR and len(held) <= PER_ADDR, summary
        for s in refused:
            json_error(attack.data[s].partition(b"\r\n\r\n")[2], 429)
        slowest_refusal = max(attack.closed[s] for s in refused)
        assert slowest_refusal < HEADER_T - 0.3, (slowest_refusal, summary)
        # the held ones (the 4 dribblers among them: opened first) cut at the deadline,
        # dribbling or not, with a 408 (part of a request had come)
        assert set(attack.socks[:4]) <= set(held), summary
        cut = [attack.closed[s] for s in held]
        assert all(HEADER_T - 0.1 <= c <= HEADER_T + MARGIN for c in cut), (cut, summary)
        assert all(attack.status(s) == 408 for s in held), [attack.data[s] for s in held]
        print(f"refused within {slowest_refusal * 1000:.0f} ms; held ones cut after "
              f"{min(cut):.2f}-{max(cut):.2f} s (header timeout {HEADER_T} s)")
    finally:
        attack.close()
    status, health_s = health(srv.port, "127.0.0.1")
    assert status == 200 and health_s < 2.0, (status, health_s)


def test_stalled_connections_from_many_addresses_are_cut(guarded):
    """8 stalled connections from each of 32 addresses (256: uvicorn's old concurrency
    limit, none over the per-address cap): /health still answers, and every one is cut
    at the header deadline."""
    srv, _api = guarded
    attack = Attack()
    try:
        t0 = time.monotonic()
        for a in range(32):
            for _ in range(PER_ADDR):
                attack.open(srv.port, f"127.0.1.{a + 1}", dribble=a == 0)
        opened_s = time.monotonic() - t0
        status, health_s = health(srv.port, "127.0.0.2")
        assert status == 200 and health_s < 2.0, (status, health_s)
        attack.watch(until=time.monotonic() + HEADER_T + 2 * MARGIN)
        cut = sorted(attack.closed.values())
        summary = (f"opened in {opened_s:.2f} s, /health in {health_s * 1000:.0f} ms, "
                   f"{len(cut)} of {len(attack.socks)} closed"
                   + (f" after {cut[0]:.2f}-{cut[-1]:.2f} s" if cut else ""))
        print(summary)
        assert len(cut) == len(attack.socks), summary
        assert all(attack.status(s) == 408 for s in attack.socks), summary
        assert HEADER_T - 0.1 <= cut[0] and cut[-1] <= HEADER_T + MARGIN, summary
    finally:
        attack.close()
    status, _ = health(srv.port, "127.0.0.1")
    assert status == 200


# ---------------------------------------------------------------- request bodies
def test_stalled_body_is_answered_408_and_creates_no_job(guarded):
    srv, api = guarded
    body, ctype = multipart({"options": json.dumps(FAST)}, {"file": ("stalled.glb", glb())})
    body = body + b"x" * (100_000 - len(body))  # what the Content-Length promises
    head = (f"POST /jobs HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {TOKEN}\r\n"
            f"Content-Type: {ctype}\r\nContent-Length: {len(body)}\r\n\r\n").encode()
    s = connect(srv.port)
    try:
        s.sendall(head + body[:1000])
        status, answer, closed, elapsed = read_response(s, BODY_T + 2 * MARGIN)
    finally:
        s.close()
    print(f"stalled body: {status} after {elapsed:.2f} s (body timeout {BODY_T} s), "
          f"closed={closed}")
    assert closed and BODY_T - 0.1 <= elapsed <= BODY_T + MARGIN, (status, elapsed, closed)
    assert status in (408, None), (status, answer)
    if status == 408:
        json_error(answer, 408)
    code, listing = api.call("GET", "/jobs")
    assert code == 200 and not [j for j in listing["jobs"] if j["scene"] == "stalled.glb"]
    code, doc = api.call("GET", "/health", token=False)
    assert code == 200 and doc["status"] == "ok"


def test_keepalive_and_slow_upload_pass_and_a_slow_next_request_is_cut(guarded):
    """One keep-alive connection: requests with pauses shorter than the header timeout
    (3.9 s in all), an upload sent in chunks 0.5 s apart (3 s, twice the header
    timeout, never a pause of the body timeout): all answered on the same connection.
    Then a next request dribbled a byte every 0.3 s is cut at the header deadline,
    counted from the end of the previous response."""
    srv, api = guarded
    conn = http.client.HTTPConnection(HOST, srv.port, timeout=10)
    auth = {"Authorization": f"Bearer {TOKEN}"}
    try:
        conn.connect()
        local = conn.sock.getsockname()
        for pause, path in ((0.0, "/health"), (1.0, "/jobs"), (1.2, "/health"),
                            (1.2, "/jobs?limit=1"), (0.5, "/health")):
            time.sleep(pause)
            conn.request("GET", path, headers=auth)
            r = conn.getresponse()
            r.read()
            assert r.status == 200 and conn.sock.getsockname() == local, (path, r.status)
        body, ctype = multipart({"options": json.dumps(FAST)}, {"file": ("slow.glb", glb())})
        n = 7
        step = -(-len(body) // n)
        t = time.monotonic()
        conn.putrequest("POST", "/jobs")
        conn.putheader("Authorization", auth["Authorization"])
        conn.putheader("Content-Type", ctype)
        conn.putheader("Content-Length", str(len(body)))
        conn.endheaders()
        for i in range(n):
            if i:
                time.sleep(0.5)
            conn.send(body[i * step:(i + 1) * step])
        r = conn.getresponse()
        job = json.loads(r.read())
        answered = time.monotonic()
        upload_s = answered - t
        print(f"slow upload: {r.status} after {upload_s:.2f} s")
        assert r.status == 201, job
        assert upload_s > 2 * HEADER_T and conn.sock.getsockname() == local
        assert api.wait(job["id"])["state"] == "done"
        # a slow next request on the same connection: cut, dribbling or not
        sock = conn.sock
        t = time.monotonic()
        request = b"GET /health HTTP/1.1\r\nHost: x\r\nX-Slow: " + b"a" * 100
        sent = 0
        closed = False
        sock.settimeout(0.3)
        while time.monotonic() - t < HEADER_T + 2 * MARGIN and sent < len(request):
            try:
                sock.send(request[sent:sent + 1])
                sent += 1
                chunk = sock.recv(65536)  # waits up to 0.3 s
            except TimeoutError:
                continue
            except OSError:
                closed = True
                break
            if not chunk or chunk.startswith(b"HTTP/1.1 408"):
                closed = True
                break
        cut_s = time.monotonic() - answered
        print(f"slow next request cut {cut_s:.2f} s after the previous response "
              f"({sent} bytes dribbled)")
        assert closed and HEADER_T - 0.1 <= cut_s <= HEADER_T + MARGIN, (closed, cut_s, sent)
    finally:
        conn.close()
