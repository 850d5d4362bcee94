"""What stands between a socket and a route, so the e-stop always gets through.

* ``guarded_protocol(limits, on_estop)``: uvicorn's httptools protocol with three additions
  uvicorn lacks: a deadline for each whole request (from the connection opening, or the
  previous response, to the last byte of the body: held and trickling connections are closed),
  a cap on open connections that closes the longest-idle ones when a new one arrives, so file
  descriptors never run out and a new connection (an e-stop) is always accepted; and the
  e-stop begun by the connection as soon as its head is parsed, before the ASGI app. uvicorn's own
  ``limit_concurrency`` answers 503 to everyone past it, the e-stop included: not used.
* ``Admission``: a body larger than the limit is refused (413 naming the limit: at the door when
  its length is declared, when the limit is passed otherwise; FastAPI's own ``max_body_size``
  would answer a plain "Content Too Large" over any other reply); then bounded work per kind
  of request (planning, reading, event streams) and in all, 503 past each bound (a bound's
  503 held ``refusal_hold_s``, so a flood retrying at once is slowed to a trickle); ``POST
  /estop`` is admitted before anything is counted or its length looked at (it reads at most
  the limit of its body itself, after it has vented, and vents whatever the body is).
* ``SameOrigin``: a state-changing request that a browser sent from another site is refused
  (403). The Host check is Starlette's ``TrustedHostMiddleware``.
* ``RedactTokens``: a logging filter that blanks ``token=...`` in the access log, in case an
  old address with the token in its query string is opened.
"""

from __future__ import annotations

import asyncio
import json
import logging
import re
import time
from urllib.parse import urlsplit

from starlette.exceptions import HTTPException
from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol

from br2lab.service.settings import Limits

log = logging.getLogger("br2lab.service")

ESTOP_PATH = "/estop"


def is_estop(scope) -> bool:
    return scope["type"] == "http" and scope["method"] == "POST" and scope["path"] == ESTOP_PATH


async def _reply(send, status: int, detail: str, headers: dict[str, str] | None = None) -> None:
    body = json.dumps({"detail": detail}).encode()
    extra = [(k.lower().encode(), v.encode()) for k, v in (headers or {}).items()]
    await send({"type": "http.response.start", "status": status, "headers": [
        (b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
        *extra]})
    await send({"type": "http.response.body", "body": body})


# -- admission -----------------------------------------------------------------------------------

def _limited(receive, limit: int):
    """``receive`` that raises 413 once more than ``limit`` body bytes have come in."""
    received = 0

    async def receive_limited():
        nonlocal received
        message = await receive()
        received += len(message.get("body", b""))
        if received > limit:
            raise HTTPException(413, f"the request body is more than the {limit} bytes this "
                                     "service takes")
        return message
    return receive_limited


class _Gate:
    """``slots`` at once, ``queue`` more waiting at most ``wait_s``; ``None`` means refused."""

    def __init__(self, kind: str, slots: int, queue: int, wait_s: float):
        self.kind, self.slots, self.queue, self.wait_s = kind, slots, queue, wait_s
        self.waiting = 0
        self._sem: asyncio.Semaphore | None = None
        self._loop = None

    def _semaphore(self) -> asyncio.Semaphore:
        loop = asyncio.get_running_loop()
        if self._loop is not loop:       # a test client may run each request on a new loop
            self._sem, self._loop = asyncio.Semaphore(self.slots), loop
        return self._sem

    async def enter(self) -> bool:
        sem = self._semaphore()
        if sem.locked() and self.waiting >= self.queue:
            return False
        self.waiting += 1
        try:
            await asyncio.wait_for(sem.acquire(), self.wait_s)
            return True
        except TimeoutError:
            return False
        finally:
            self.waiting -= 1

    def leave(self) -> None:
        self._sem.release()

    def refusal(self) -> str:
        return (f"the service is busy: at most {self.slots} {self.kind} requests at once "
                f"({self.queue} more may wait {self.wait_s:g} s); retry shortly")


ROUTE_KINDS = (
    ("POST", re.compile(r"/plan|/runs|/tips"), "planning"),
    ("POST", re.compile(r"/models"), "fitting"),
    ("GET", re.compile(r"/workspace|/backbone"), "planning"),
    ("GET", re.compile(r"/runs/[^/]+/events"), "streams"),
    ("GET", re.compile(r"/runs(/[^/]+(/export|/report)?)?|/reports|/models(/[^/]+)?"),
     "reading"),
)
"""Which requests take which bounded resource (the rest only count in ``in_flight``)."""


class Admission:
    """503 (with Retry-After) past the bounds of ``Limits``; the e-stop is never counted."""

    def __init__(self, app, limits: Limits):
        self.app = app
        self.limits = limits
        self.in_flight = 0
        self.gates = {
            "planning": _Gate("planning", limits.planning, limits.planning_queue,
                              limits.queue_wait_s),
            "reading": _Gate("reading", limits.reading, limits.reading_queue,
                             limits.queue_wait_s),
            "fitting": _Gate("fitting", limits.fitting, limits.fitting_queue,
                             limits.queue_wait_s),
            "streams": _Gate("streams", limits.streams, 0, limits.queue_wait_s),
        }

    def _gate(self, scope) -> _Gate | None:
        for method, pattern, kind in ROUTE_KINDS:
            if scope["method"] == method and pattern.fullmatch(scope["path"]):
                return self.gates[kind]
        return None

    async def _entered(self, gate: _Gate) -> bool:
        """Whether ``gate`` let the request in; a refusal no sooner than ``refusal_hold_s``
        after it came (the request counts in ``in_flight`` meanwhile)."""
        came = time.monotonic()
        if await gate.enter():
            return True
        await asyncio.sleep(self.limits.refusal_hold_s - (time.monotonic() - came))
        return False

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] != "http" or is_estop(scope):   # the e-stop reads at most the limit
            await self.app(scope, receive, send)
            return
        limit = self.limits.max_body_bytes
        length = dict(scope["headers"]).get(b"content-length", b"0")
        if length.isdigit() and int(length) > limit:
            await _reply(send, 413, f"the request body is {int(length)} bytes, more than the "
                                    f"{limit} this service takes")
            return
        receive = _limited(receive, limit)
        if self.in_flight >= self.limits.in_flight:
            await _reply(send, 503, f"the service is busy: {self.limits.in_flight} requests "
                                    "in progress; retry shortly", {"Retry-After": "1"})
            return
        gate = self._gate(scope)
        self.in_flight += 1
        try:
            if gate is None:
                await self.app(scope, receive, send)
            elif not await self._entered(gate):
                await _reply(send, 503, gate.refusal(), {"Retry-After": "1"})
            else:
                try:
                    await self.app(scope, receive, send)
                finally:
                    gate.leave()
        finally:
            self.in_flight -= 1


# -- same origin ----------------------------------------------------------------------------------

class SameOrigin:
    """Refuse (403) a POST whose ``Origin`` is not this service: a page on another site may
    make a browser send one (no token needed for /estop and /plan), never read the reply."""

    def __init__(self, app, trusted_hosts: list[str]):
        self.app = app
        self.trusted = {h.strip("[]") for h in trusted_hosts}

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] == "http" and scope["method"] not in ("GET", "HEAD", "OPTIONS"):
            origin = dict(scope["headers"]).get(b"origin")
            if origin is not None:
                try:
                    parts = urlsplit(origin.decode("latin-1"))
                    parts.port                   # "http://127.0.0.1:1.evil" is no origin
                    host = parts.hostname
                except ValueError:
                    host = None
                if host is None or host not in self.trusted:
                    await _reply(send, 403, f"cross-site request refused: Origin "
                                            f"{origin.decode('latin-1')[:100]!r} is not this "
                                            "service")
                    return
        await self.app(scope, receive, send)


# -- the access log -------------------------------------------------------------------------------

TOKEN_IN_QUERY = re.compile(r"(?i)(token=)[^&\s\"]*")


class RedactTokens(logging.Filter):
    """Blank ``token=...`` in every log record's arguments (the path of the access log)."""

    def filter(self, record: logging.LogRecord) -> bool:
        if isinstance(record.args, tuple):
            record.args = tuple(TOKEN_IN_QUERY.sub(r"\1<redacted>", a) if isinstance(a, str)
                                else a for a in record.args)
        if isinstance(record.msg, str):
            record.msg = TOKEN_IN_QUERY.sub(r"\1<redacted>", record.msg)
        return True


# -- connections --------------------------------------------------------------------------------

def guarded_protocol(limits: Limits, on_estop=None) -> type[HttpToolsProtocol]:
    """uvicorn's httptools protocol with a whole-request deadline and a connection cap that
    evicts the longest-idle connection (one with no request being handled); and, once the
    head of a ``POST /estop`` has come, ``on_estop(scope)`` called at once, in the callback
    that parsed it (``estop.begin_at_head``: the vent does not wait for the ASGI app)."""

    class GuardedHttpToolsProtocol(HttpToolsProtocol):
        max_connections = limits.max_connections
        request_timeout_s = limits.request_timeout_s

        def _idle(self) -> dict:
            # per server: insertion order is idleness order (oldest first)
            return self.server_state.__dict__.setdefault("br2lab_idle", {})

        def _arm(self) -> None:
            self._disarm()
            self._deadline = self.loop.call_later(self.request_timeout_s, self._too_slow)

        def _disarm(self) -> None:
            timer = getattr(self, "_deadline", None)
            if timer is not None:
                timer.cancel()
            self._deadline = None

        def _too_slow(self) -> None:
            self._deadline = None
            if not self.transport.is_closing():
                self.transport.close()

        def connection_made(self, transport) -> None:
            super().connection_made(transport)
            idle = self._idle()
            idle[self] = None
            self._arm()
            while len(self.connections) > self.max_connections:
                oldest = next(iter(idle))
                if oldest is self:
                    break              # every other connection is busy: keep this one anyway
                idle.pop(oldest)
                oldest.transport.close()

        def on_headers_complete(self) -> None:
            self._idle().pop(self, None)        # a request is being handled: not evictable
            super().on_headers_complete()
            if on_estop is not None and "path" in self.scope and is_estop(self.scope):
                try:
                    on_estop(self.scope)
                except Exception:  # noqa: BLE001 - the route begins it then
                    log.exception("the e-stop could not begin at its connection")

        def on_message_complete(self) -> None:
            self._disarm()
            super().on_message_complete()

        def on_response_complete(self) -> None:
            super().on_response_complete()
            if not self.transport.is_closing() and not self.pipeline:
                self._idle()[self] = None
                self._arm()

        def connection_lost(self, exc) -> None:
            self._idle().pop(self, None)
            self._disarm()
            super().connection_lost(exc)

    return GuardedHttpToolsProtocol
