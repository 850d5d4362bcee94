"""``POST /estop``: its own path through the service. It vents first and reads the body after.

Whatever the request holds (a JSON object with extra fields, a reason too long or not text,
a body that is not JSON, text, a form, ``?reason=`` in the query, nothing, a megabyte, a body
trickled byte by byte or cut off), it vents, latches and answers 200 ``vented``: an operator's
script, an old client, a foot-pedal box or a panic ``curl`` must stop the arm whatever it
sends. What can be read is the reason; what cannot is kept as the reason in words
(``unreadable e-stop body: ...``), and what was not understood is the reply's ``note``. Every
reason is cut to ``MAX_REASON_CHARS`` with its control characters escaped (``clean_reason``).

It begins where the request's head is parsed, not in the app: ``br2lab serve``'s connection
protocol (``guard.guarded_protocol``) calls ``begin_at_head`` in the very callback that read
the head, before the request's ASGI task is scheduled, so neither a flood of other requests on
the event loop (hundreds of 503s a second, each a task through the middlewares) nor a request
ahead of it on the same connection delays the vent. There, once it passes the app's own Host
and Origin checks (``allowed``: a page on another site cannot stop a run), ``Lab.estop_start``
sends the bridge ``estop`` on a ZeroMQ socket kept for nothing else (``EStopLine``: the vent
needs no other thread to be scheduled, nor the interpreter lock once more) and hands the first
half to the e-stop's single thread (latch, the run told, the vent over the driver); the
second half is a task of its own (``Begun``) that waits for the reason. The route (async, no
synchronous dependency, no body or query FastAPI validates, no token: venting is always safe;
the web UI's E-STOP works in every tab, token or not) reads the body (at most
``ESTOP_BODY_WAIT_S``), hands the reason over and answers with what the second half did:
the reason recorded, the bridge told, the fault stored and the run stopped. Should the route
not read it within ``ESTOP_READ_WAIT_S`` (the connection gone, a long request ahead of it),
the e-stop is recorded without it. A request that came through no such protocol (an
in-process test client) is begun by its route, the same way. ``guard.Admission`` admits it
before counting anything or looking at its length, so no limit of the service refuses it. The
caller's address is logged and stored with the fault event.
"""

from __future__ import annotations

import asyncio
import itertools
import json
import logging
import unicodedata
from dataclasses import dataclass
from urllib.parse import parse_qs

from fastapi import APIRouter, Request
from starlette.middleware.trustedhost import TrustedHostMiddleware

from br2bridge import protocol as wire
from br2lab.service.guard import SameOrigin
from br2lab.service.schemas import EStopReply

log = logging.getLogger("br2lab.service")

DEFAULT_REASON = "emergency stop"
"""The reason of an e-stop that gives none."""

PENDING_REASON = "emergency stop (POST /estop; its reason is being read)"
"""The reason of an e-stop made before its request's body was read (then replaced by it)."""

UNREADABLE = "unreadable e-stop body: "
"""What the reason of an e-stop whose body cannot be read begins with."""

ESTOP_BODY_WAIT_S = 1.0
"""How long after its vent an e-stop's body may take to arrive whole: a body trickled or held
longer is recorded in words. The arm is vented and latched meanwhile; only the record waits."""

ESTOP_READ_WAIT_S = 5.0
"""How long after its head an e-stop waits for its route to read the body (a request
pipelined behind a long one waits for it): then it is recorded without its reason."""

_BIDI = frozenset("\u061c\u200e\u200f\u202a\u202b\u202c\u202d\u202e\u2066\u2067\u2068\u2069")


def clean_reason(text: str) -> str:
    """``text`` fit to keep, log and show: every control character (C0, DEL, C1), lone
    surrogate, line or paragraph separator and bidirectional override written as its escape
    (``\\x0b``, ``\\u2028``), then cut to ``MAX_REASON_CHARS`` (the bridge's limit too)."""
    out = "".join(c.encode("unicode_escape").decode("ascii")
                  if unicodedata.category(c) in ("Cc", "Cs", "Zl", "Zp") or c in _BIDI else c
                  for c in text)
    limit = wire.MAX_REASON_CHARS
    return out if len(out) <= limit else out[:limit - 1] + "\u2026"


def _preview(text: str, limit: int = 60) -> str:
    return repr(text if len(text) <= limit else text[:limit] + "...")


def _kind(value) -> str:
    return {bool: "a boolean", int: "a number", float: "a number", list: "an array",
            dict: "an object", str: "text"}.get(type(value), "null")


def reason_from(body: bytes, content_type: str, query: dict[str, list[str]]
                ) -> tuple[str, list[str]]:
    """The reason an e-stop request gives (JSON ``{"reason": ...}``, a form's ``reason``, a
    text body, else ``?reason=``), or what made it unreadable in words; and notes of what in
    the request was not read."""
    notes = [f"query parameter(s) not read: {', '.join(sorted(set(query) - {'reason'}))}"] \
        if set(query) - {"reason"} else []
    if not body.strip():
        given = (query.get("reason") or [""])[0]
        return given or DEFAULT_REASON, notes
    if query.get("reason"):
        notes.append("the query's reason was not used: the body gives one")
    try:
        text = body.decode("utf-8")
    except UnicodeDecodeError:
        return UNREADABLE + f"not UTF-8: {body[:60]!r}", notes
    media = content_type.split(";")[0].strip().lower()
    if media.startswith("text/"):
        return text.strip(), notes
    if media == "application/x-www-form-urlencoded":
        fields = parse_qs(text, keep_blank_values=True)
        if set(fields) - {"reason"}:
            notes.append(f"form field(s) not read: {', '.join(sorted(set(fields) - {'reason'}))}")
        if "reason" in fields:
            return fields["reason"][0] or DEFAULT_REASON, notes
        return UNREADABLE + f"a form without a reason: {_preview(text)}", notes
    try:
        value = json.loads(text)
    except (ValueError, RecursionError):
        return UNREADABLE + f"not JSON: {_preview(text)}", notes
    if not isinstance(value, dict):
        return UNREADABLE + f"JSON {_kind(value)}, not an object: {_preview(text)}", notes
    if set(value) - {"reason"}:
        notes.append(f"field(s) not read: {', '.join(sorted(map(str, set(value) - {'reason'})))}")
    reason = value.get("reason")
    if reason is None:
        return DEFAULT_REASON, notes
    if not isinstance(reason, str):
        return UNREADABLE + f"reason is {_kind(reason)}, not text: " \
            f"{_preview(json.dumps(reason))}", notes
    return reason or DEFAULT_REASON, notes


async def read_reason(request: Request, cap: int) -> tuple[str, str | None]:
    """Read the e-stop's body (at most ``cap`` bytes, within ``ESTOP_BODY_WAIT_S``) and return
    its reason, clean, and a note of what was not read (None if all was)."""
    body = bytearray()
    declared = request.headers.get("content-length", "")

    async def whole() -> str | None:          # what stopped the reading, if anything did
        if declared.isdigit() and int(declared) > cap:
            return f"{int(declared)} bytes declared, more than the {cap} a request may hold"
        while True:
            message = await request.receive()
            if message["type"] == "http.disconnect":
                return f"the connection closed after {len(body)} bytes"
            body.extend(message.get("body", b""))
            if len(body) > cap:
                return f"more than the {cap} bytes a request may hold"
            if not message.get("more_body", False):
                return None
    try:
        problem = await asyncio.wait_for(whole(), ESTOP_BODY_WAIT_S)
    except TimeoutError:
        problem = f"not received whole within {ESTOP_BODY_WAIT_S:g} s ({len(body)} bytes came)"
    if problem is not None:
        reason, notes = UNREADABLE + problem, []
    else:
        reason, notes = reason_from(bytes(body), request.headers.get("content-type", ""),
                                    parse_qs(request.url.query, keep_blank_values=True))
    clean = clean_reason(reason)
    if len(clean) < len(reason) and clean.endswith("\u2026"):
        notes.append(f"reason cut to {wire.MAX_REASON_CHARS} characters")
    return clean, "; ".join(notes) or None


class EStopLine:
    """A DEALER to the bridge used by the event loop's thread only, to send ``estop`` without
    waiting: ``ZMQ_IMMEDIATE`` queues it only on a live connection (never for a bridge that
    comes back later), and the replies are dropped (the driver's own e-stop confirms)."""

    def __init__(self, endpoint: str, curve=None):
        import zmq

        self.zmq = zmq
        self.sock = zmq.Context.instance().socket(zmq.DEALER)
        for option, value in ((zmq.LINGER, 0), (zmq.IMMEDIATE, 1), (zmq.SNDHWM, 8),
                              (zmq.RCVHWM, 8), (zmq.RECONNECT_IVL, 50),
                              (zmq.RECONNECT_IVL_MAX, 500)):
            self.sock.setsockopt(option, value)
        if curve is not None:                 # authenticated as the driver's link is
            curve.secure(self.sock)
        self.sock.connect(endpoint)
        self._ids = itertools.count(1)

    @classmethod
    def for_rig(cls, rig) -> EStopLine | None:
        transport = rig.transport
        if transport.kind != "zmq":
            return None
        return cls(transport.endpoint, transport.curve_keys())

    def fire(self, reason: str = PENDING_REASON) -> bool:
        """Send the e-stop now, never blocking; True if it was handed to a live connection."""
        zmq = self.zmq
        try:
            while True:                       # the replies of earlier ones: not read
                self.sock.recv(zmq.NOBLOCK)
        except zmq.Again:
            pass
        request = wire.request("estop", id=f"estop-line-{next(self._ids)}",
                               reason=reason[: wire.MAX_REASON_CHARS])
        try:
            self.sock.send(wire.encode_json(request), zmq.NOBLOCK)
            return True
        except zmq.ZMQError as exc:           # Again: no live connection; the driver tries
            log.debug("e-stop line: %s", exc)
            return False

    def close(self) -> None:
        self.sock.close(0)


BEGUN = "br2lab.estop_begun"
"""The key of a request's scope that holds the e-stop its connection began (``begin_at_head``)."""


def caller(scope) -> str:
    client = scope.get("client")
    return f"{client[0]}:{client[1]}" if client else "unknown"


async def _allowed(scope, receive, send) -> None:
    raise _Allowed


class _Allowed(Exception):
    """The request passed the checks (``allowed``)."""


async def _nowhere(message) -> None:
    pass


def request_checks(trusted_hosts: list[str]):
    """The app's own Host and Origin checks (the middlewares of ``app.py``) ending in
    ``_allowed``, for ``allowed``."""
    return TrustedHostMiddleware(SameOrigin(_allowed, trusted_hosts=trusted_hosts),
                                 allowed_hosts=trusted_hosts)


def allowed(checks, scope) -> bool:
    """Whether the request of ``scope`` passes ``checks``, the app's own Host and Origin
    middlewares around ``_allowed``, run at once: they decide on its headers without waiting
    for anything, so the coroutine ends or raises in its first step (a refusal is sent
    nowhere; the ASGI app sends the real one)."""
    step = checks(scope, None, _nowhere)
    try:
        step.send(None)
    except _Allowed:
        return True
    except StopIteration:
        return False
    step.close()                         # it waited for something: not judged here
    return False


@dataclass
class Begun:
    """An e-stop under way: ``reason`` is set to (reason, note) once its request's body is
    read; ``reply`` is its second half, which waits for that at most ``ESTOP_READ_WAIT_S``."""
    reason: asyncio.Future
    reply: asyncio.Task


async def _reason_within(reason: asyncio.Future) -> tuple[str, str | None]:
    try:
        return await asyncio.wait_for(reason, ESTOP_READ_WAIT_S)
    except TimeoutError:
        return UNREADABLE + f"its request was not read within {ESTOP_READ_WAIT_S:g} s", None


_replies: set[asyncio.Task] = set()


def begin(lab, scope) -> Begun:
    """Begin the e-stop of a request whose head has come (``Lab.estop_start``: the bridge sent
    ``estop``, the vent under way on the e-stop's thread), and its second half as a task of its
    own: it is recorded, and the latch can be cleared, whatever becomes of the request."""
    started = lab.estop_start(caller(scope))
    reason = asyncio.get_running_loop().create_future()
    reply = asyncio.ensure_future(lab.estop_soon(_reason_within(reason), started))
    _replies.add(reply)                 # held until done, whoever else lets it go
    reply.add_done_callback(_replies.discard)
    return Begun(reason, reply)


def begin_at_head(app, scope) -> None:
    """Begin the e-stop of a ``POST /estop`` whose head has come, in the connection's own
    callback (``guard.guarded_protocol``), before its ASGI task is even scheduled: a flood of
    other requests on the event loop (hundreds of 503s a second, each a task through the
    middlewares) is no longer ahead of the vent, nor a request before it on the connection. It
    must pass the same Host and Origin checks as any request (``allowed``). The route finds it
    in the scope (``BEGUN``), reads the body and answers; a request that came through no such
    connection (an in-process test client) is begun by the route itself."""
    lab = getattr(app.state, "lab", None)
    if lab is None or not allowed(app.state.estop_checks, scope):
        return                                     # not started yet, or refused: the route's
    scope[BEGUN] = begin(lab, scope)


ESTOP_OPENAPI = {
    "parameters": [{"name": "reason", "in": "query", "required": False,
                    "description": "the reason, when the body gives none",
                    "schema": {"type": "string"}}],
    "requestBody": {"required": False, "description": (
        "Anything: the e-stop vents before it reads the body. The reason is a JSON object's "
        "`reason`, a form's `reason` or a text body; anything else is kept as the reason in "
        "words (`unreadable e-stop body: ...`). A reason is cut to 200 characters and its "
        "control characters escaped."), "content": {
        "application/json": {"schema": {
            "description": "`reason`: text (anything else is kept in words); other fields "
                           "are not read", "properties": {"reason": {
                               "description": "why, at most 200 characters kept"}},
            "examples": [{"reason": "tip hit the table"}]}},
        "text/plain": {"schema": {"type": "string"}},
        "application/x-www-form-urlencoded": {"schema": {
            "type": "object", "properties": {"reason": {"type": "string"}}}}}},
}
"""What ``POST /estop`` takes, as the schema says it: any body and query at all."""


def add_estop_route(router: APIRouter, responses: dict) -> None:
    @router.post("/estop", response_model=EStopReply, responses=responses, tags=["rig"],
                 openapi_extra=ESTOP_OPENAPI)
    async def estop(request: Request):
        """Vent every channel now and latch a fault until ``POST /rig/clear`` names it.

        Needs no token, ignores the run lock and every limit of the service; takes any body
        (read after the vent). ``vented`` says whether the bridge confirmed the vent; when it
        cannot be reached the latch holds all the same and the bridge vents on its own
        watchdog. ``note`` says what in the request was not read."""
        lab = request.app.state.lab
        begun = request.scope.get(BEGUN) or begin(lab, request.scope)
        cap = request.app.state.settings.limits.max_body_bytes
        reason = UNREADABLE + "the request ended before it was read", None
        try:
            reason = await read_reason(request, cap)
        finally:                                  # the second half whatever became of the read
            if not begun.reason.done():
                begun.reason.set_result(reason)
        return await asyncio.shield(begun.reply)
