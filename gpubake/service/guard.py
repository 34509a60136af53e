"""Connection guards of the HTTP service: what a slow or greedy client may hold.

Without them, a few hundred stalled TCP connections (a "slowloris": a request line and
half the headers, then nothing, or a header byte now and then) fill uvicorn's
``limit_concurrency`` and every other client, ``/health`` included, gets 503 until the
attacker lets go. Three limits, all from :class:`~gpubake.service.config.ServiceConfig`:

* **header deadline** (``header_timeout_s``): a request's headers must be complete
  within this many seconds of the connection opening, or of the end of the previous
  response on a keep-alive connection. The deadline is fixed when it is armed; bytes
  dribbling in do not move it. A connection past it is closed (with a 408 when part of
  a request had arrived). "Headers complete" is the ASGI application being entered for
  a request on that connection, seen from inside the protocol (its ``app`` is wrapped
  per connection), so it works the same with uvicorn's h11 and httptools protocols.
* **body timeout** (``body_timeout_s``): the longest the application waits for the next
  chunk of a request body (:class:`BodyTimeout`, an ASGI middleware; the answer is a
  JSON 408 with ``Connection: close``).
* **connections per client address** (``max_client_connections``): a connection over
  the cap is answered with a JSON 429 (``Connection: close``) and closed at once, before
  uvicorn counts it, so it never takes a place under the global cap
  (``max_connections``, uvicorn's ``limit_concurrency``; over it uvicorn answers 503).

Behind a reverse proxy every connection comes from the proxy's address: raise
``--max-client-connections`` to the proxy's upstream connection count and let the proxy
limit its clients (``limit_conn`` in nginx).

:class:`ConnectionGuard` holds the per-address counts (one per server; the event loop
is its only thread) and makes the protocol class (:meth:`ConnectionGuard.protocol`).
"""

from __future__ import annotations

import asyncio
import ipaddress
import json
import logging
import time
from collections.abc import Awaitable, Callable, MutableMapping
from typing import Any

from uvicorn.protocols.http.auto import AutoHTTPProtocol
from uvicorn.protocols.utils import get_remote_addr

log = logging.getLogger("gpubake.service")

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]

LINGER_S = 1.0  # a refused connection is kept at most this long for its answer to leave
_WARN_EVERY_S = 10.0  # guard warnings are logged at most this often (per kind)


def error_body(status: int, message: str) -> bytes:
    """The service's JSON error document."""
    return json.dumps({"error": {"status": status, "message": message}}).encode()


def raw_response(status: int, reason: str, message: str) -> bytes:
    """A complete HTTP/1.1 JSON error response that closes the connection, written
    straight to a transport (outside the protocol's own response machinery)."""
    body = error_body(status, message)
    head = (f"HTTP/1.1 {status} {reason}\r\ncontent-type: application/json\r\n"
            f"content-length: {len(body)}\r\nconnection: close\r\n\r\n")
    return head.encode("ascii") + body


def client_key(host: str | None) -> str | None:
    """The address a connection is counted under: the peer's IP address, IPv4-mapped
    IPv6 addresses as IPv4; None (not counted) for a peer without an IP address."""
    if not host:
        return None
    try:
        ip = ipaddress.ip_address(host.split("%", 1)[0])
    except ValueError:
        return None
    if isinstance(ip, ipaddress.IPv6Address) and ip.ipv4_mapped is not None:
        ip = ip.ipv4_mapped
    return str(ip)


class _Throttled:
    """Counts an event and logs a warning about it at most every ``_WARN_EVERY_S``."""

    def __init__(self, what: str) -> None:
        self.what = what
        self.count = 0
        self._since = 0
        self._last = -float("inf")

    def note(self, addr: str | None) -> None:
        self.count += 1
        self._since += 1
        now = time.monotonic()
        if now - self._last >= _WARN_EVERY_S:
            log.warning("connection guard: %s (%d since the last warning, last from %s)",
                        self.what, self._since, addr or "?")
            self._last, self._since = now, 0


class ConnectionGuard:
    """Per-address connection counts and the header deadline, for one server."""

    def __init__(self, header_timeout_s: float, max_client_connections: int,
                 max_lingering: int = 256) -> None:
        if not header_timeout_s > 0:
            raise ValueError("header_timeout_s must be > 0")
        if max_client_connections < 1:
            raise ValueError("max_client_connections must be >= 1")
        self.header_timeout_s = header_timeout_s
        self.max_client_connections = max_client_connections
        self.max_lingering = max_lingering
        self.open: dict[str, int] = {}  # address -> connections counted
        self.lingering = 0  # refused connections whose answer is still leaving
        self.refused = _Throttled(f"connection(s) over the cap of {max_client_connections} "
                                  f"per client address refused")
        self.header_timeouts = _Throttled(
            f"connection(s) closed: no complete request headers within {header_timeout_s:g} s")
        self.refusal = raw_response(
            429, "Too Many Requests",
            f"too many open connections from this address (limit "
            f"{max_client_connections}); close some and retry")
        self.timeout_answer = raw_response(
            408, "Request Timeout",
            f"the request headers did not arrive within {header_timeout_s:g} s")

    def acquire(self, key: str) -> bool:
        """Count a new connection from ``key``; False (not counted) when over the cap."""
        n = self.open.get(key, 0)
        if n >= self.max_client_connections:
            return False
        self.open[key] = n + 1
        return True

    def release(self, key: str) -> None:
        n = self.open.get(key, 0) - 1
        if n > 0:
            self.open[key] = n
        else:
            self.open.pop(key, None)

    def protocol(self, base: type[asyncio.Protocol] = AutoHTTPProtocol) -> type[asyncio.Protocol]:
        """A subclass of uvicorn's HTTP protocol class ``base`` (h11 or httptools; the one
        uvicorn would pick by default) that applies this guard; pass it as
        ``uvicorn.Config(http=...)``."""
        guard = self
        return type(f"Guarded{base.__name__}", (_GuardedMixin, base), {"guard": guard})


class _GuardedMixin:
    """Mixed in before uvicorn's H11Protocol or HttpToolsProtocol (both keep ``app``,
    ``transport``, ``loop``, ``cycle`` and call ``on_response_complete``)."""

    guard: ConnectionGuard
    # provided by the uvicorn protocol class this is mixed into
    app: ASGIApp
    loop: asyncio.AbstractEventLoop
    transport: asyncio.Transport

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._key: str | None = None
        self._refused = False
        self._linger: asyncio.TimerHandle | None = None
        self._deadline: asyncio.TimerHandle | None = None
        self._cycle_at_arm: object = None
        self._in_request = False
        self._partial = False  # bytes of a request arrived since the deadline was armed
        inner = self.app

        async def entered(scope: Scope, receive: Receive, send: Send) -> None:
            self._request_started()
            await inner(scope, receive, send)

        self.app = entered  # uvicorn runs self.app once a request's headers are complete

    # ------------------------------------------------------------ asyncio.Protocol
    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        guard = self.guard
        peer = get_remote_addr(transport)
        key = client_key(peer[0] if peer else None)
        if key is not None and not guard.acquire(key):
            self._refuse(transport, key)
            return
        self._key = key
        super().connection_made(transport)  # type: ignore[misc]
        self._arm()

    def data_received(self, data: bytes) -> None:
        if self._refused:
            return  # read and dropped while the refusal leaves
        if not self._in_request:
            self._partial = True
        super().data_received(data)  # type: ignore[misc]

    def eof_received(self) -> bool | None:
        if self._refused:
            return None  # close
        return super().eof_received()  # type: ignore[misc]

    def connection_lost(self, exc: Exception | None) -> None:
        self._disarm()
        if self._refused:
            if self._linger is not None:
                self._linger.cancel()
                self._linger = None
                self.guard.lingering -= 1
            return
        if self._key is not None:
            self.guard.release(self._key)
            self._key = None
        super().connection_lost(exc)  # type: ignore[misc]

    # ------------------------------------------------------------ uvicorn hooks
    def on_response_complete(self) -> None:
        cycle = getattr(self, "cycle", None)  # before a pipelined request replaces it
        super().on_response_complete()  # type: ignore[misc]
        if self.transport is not None and not self.transport.is_closing():
            self._in_request = False
            self._arm(cycle)  # the next request's headers are due from now

    # ------------------------------------------------------------ the guard
    def _refuse(self, transport: asyncio.Transport, key: str) -> None:
        """Answer 429 and close, without becoming one of uvicorn's connections."""
        self._refused = True
        self.transport = transport
        self.guard.refused.note(key)
        try:
            transport.write(self.guard.refusal)
            if self.guard.lingering < self.guard.max_lingering and transport.can_write_eof():
                # half-close and read until the client closes (or LINGER_S): closing with
                # its request unread would reset the connection before it read the 429
                transport.write_eof()
                self.guard.lingering += 1
                self._linger = self.loop.call_later(LINGER_S, self._linger_over)
                return
        except (OSError, RuntimeError):
            pass
        transport.close()

    def _linger_over(self) -> None:
        self._linger = None
        self.guard.lingering -= 1
        self.transport.abort()

    def _request_started(self) -> None:
        self._in_request = True
        self._partial = False
        self._disarm()

    def _arm(self, cycle: object = None) -> None:
        self._disarm()
        self._partial = False
        self._cycle_at_arm = cycle
        self._deadline = self.loop.call_later(self.guard.header_timeout_s, self._expired)

    def _disarm(self) -> None:
        if self._deadline is not None:
            self._deadline.cancel()
            self._deadline = None

    def _expired(self) -> None:
        self._deadline = None
        transport = self.transport
        if self._in_request or transport is None or transport.is_closing():
            return
        if transport.get_protocol() is not self:
            return  # handed over (an upgrade): no longer ours to time
        cycle = getattr(self, "cycle", None)
        if cycle is not None and cycle is not self._cycle_at_arm:
            return  # the headers are complete; the application is about to be entered
        self.guard.header_timeouts.note(self._key)
        if self._partial:
            try:
                transport.write(self.guard.timeout_answer)
            except (OSError, RuntimeError):
                pass
        transport.close()


class BodyTimeoutError(Exception):
    """A request body stalled for longer than the body timeout."""


class BodyTimeout:
    """Pure ASGI middleware (the outermost): while a request body is still expected,
    each ``receive()`` may wait at most ``timeout_s`` for the next chunk. A stall gets a
    JSON 408 with ``Connection: close`` (the application's own answer to the failed read
    is dropped); when the response had already started, the connection is closed."""

    def __init__(self, app: ASGIApp, timeout_s: float) -> None:
        if not timeout_s > 0:
            raise ValueError("timeout_s must be > 0")
        self.app = app
        self.timeout_s = timeout_s

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        more = True
        timed_out = False
        started = False
        message = (f"the request body stalled: no data for {self.timeout_s:g} s "
                   f"(this service's body timeout)")

        async def timed_receive() -> Message:
            nonlocal more, timed_out
            if timed_out:
                raise BodyTimeoutError(message)
            if not more:  # the body is complete: what is left is http.disconnect
                return await receive()
            try:
                msg = await asyncio.wait_for(receive(), self.timeout_s)
            except asyncio.TimeoutError:
                timed_out = True
                raise BodyTimeoutError(message) from None
            more = msg["type"] == "http.request" and bool(msg.get("more_body"))
            return msg

        async def guarded_send(msg: Message) -> None:
            nonlocal started
            if timed_out and not started:
                return  # the 408 below answers instead
            if msg["type"] == "http.response.start":
                started = True
            await send(msg)

        try:
            await self.app(scope, timed_receive, guarded_send)
        except Exception:
            if not timed_out or started:
                raise
        if timed_out and not started:
            log.info("request body stalled for %g s: %s %s from %s", self.timeout_s,
                     scope.get("method"), scope.get("path"),
                     (scope.get("client") or ("?",))[0])
            body = error_body(408, message)
            await send({"type": "http.response.start", "status": 408,
                        "headers": [(b"content-type", b"application/json"),
                                    (b"content-length", str(len(body)).encode()),
                                    (b"connection", b"close")]})
            await send({"type": "http.response.body", "body": body, "more_body": False})
