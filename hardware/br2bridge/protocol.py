"""The br2bridge wire protocol, version 1: the one definition both the bridge and the host use.

``hardware/PROTOCOL.md`` is the prose specification written from this module; when they
disagree, this module is the bug report and the page is the intent.

Two encodings of the same messages:

* **JSON** (ZeroMQ): one UTF-8 JSON object per ZeroMQ message, at most ``MAX_MESSAGE_BYTES``.
  Requests carry ``v`` (protocol version), ``id`` (echoed), ``op`` and the op's fields.
* **Line** (serial): ``OP key=value key=value ...`` terminated by LF (CR, CRLF accepted);
  one reply line per request line: ``OK <op> key=value ...`` or ``ERR <CODE> key=value ...``.
  Human-typeable: ``hello``, ``arm``, ``set seq=1 bend=20``, ``hb``, ``status``, ``vent``.

Nothing here imports anything outside the standard library (the bridge runs on NI Linux RT,
Python >= 3.7). No pickle: only JSON numbers, strings, booleans, lists and objects travel.
"""

from __future__ import annotations

import json
import math

PROTOCOL_VERSION = 1
"""Bumped on any change a peer of the previous version would misread."""

MAX_MESSAGE_BYTES = 4096
"""Largest request (JSON message or serial line, terminator excluded) the bridge accepts."""

MAX_REPLY_BYTES = 65536
"""Largest reply (or telemetry payload) a host must accept; the bridge never sends more. A
request is small and the bridge protects itself with MAX_MESSAGE_BYTES; a reply can carry 16
faults of 200 characters each (up to ~15 kB in JSON with escapes), so it has its own limit."""

MAX_DEADLINE_AHEAD_MS = 60000.0
"""A set's ``deadline_ms`` may lie at most this far ahead of the bridge's clock (with ``ttl_ms``
the tighter ttl_ms + 1000 ms applies): a deadline is a freshness bound, not "any time"."""

MAX_SEQ_STEP = 1000000
"""A set's ``seq`` may exceed the last applied one by at most this: a host cannot jump to the
end of the 2**53 range and lock every later set out (reaching it now takes 9e9 sets)."""

MAX_ID_CHARS = 64
"""Longest string request id; integer ids must be 0 <= id < 2**53."""

MAX_REASON_CHARS = 200
"""Longest free-text ``reason`` (estop)."""

STATES = ("SAFE", "ARMED", "FAULT")
"""SAFE: vented and disarmed (boot state). ARMED: setpoints accepted. FAULT: vented, latched."""

OPS = ("hello", "arm", "set", "heartbeat", "vent", "estop", "status", "clear")
"""Every operation of version 1."""

OP_ALIASES = {"hb": "heartbeat", "clear_fault": "clear", "stop": "vent"}
"""Short forms accepted in the line encoding (for people at a terminal)."""

WATCHDOG_OPS = ("arm", "set", "heartbeat")
"""Ops that prove the host's control loop is alive and so feed the bridge's watchdog.

``hello`` and ``status`` do not: a monitoring client must not keep a dead host's arm inflated.
"""


class ErrorCode:
    """Error codes of an ``ERR`` / ``"ok": false`` reply. Stable strings, never renumbered."""

    MALFORMED = "MALFORMED"        # not JSON / not a line of key=value tokens / wrong types
    OVERSIZE = "OVERSIZE"          # request longer than MAX_MESSAGE_BYTES
    VERSION = "VERSION"            # "v" missing (JSON) or not PROTOCOL_VERSION
    UNKNOWN_OP = "UNKNOWN_OP"      # op not in OPS
    BAD_FIELD = "BAD_FIELD"        # missing, unknown or ill-typed field; unknown channel; NaN
    NOT_ARMED = "NOT_ARMED"        # set while SAFE
    FAULTED = "FAULTED"            # arm/set while FAULT: send clear first
    LIMIT = "LIMIT"                # setpoint outside [0, limit] kPa, or its volts above the cap
    STALE = "STALE"                # set arrived after its deadline / ttl
    OUT_OF_ORDER = "OUT_OF_ORDER"  # set seq not greater than the last applied seq
    BACKEND = "BACKEND"            # the DAC refused the write; the bridge vented and latched
    INTERNAL = "INTERNAL"          # a bridge bug; the bridge vented and latched

    ALL = ("MALFORMED", "OVERSIZE", "VERSION", "UNKNOWN_OP", "BAD_FIELD", "NOT_ARMED", "FAULTED",
           "LIMIT", "STALE", "OUT_OF_ORDER", "BACKEND", "INTERNAL")


class FaultCode:
    """Latched faults (cleared only by ``clear``)."""

    LINK_LOST = "LINK_LOST"      # no heartbeat/set/arm for heartbeat_timeout_s while ARMED
    ESTOP = "ESTOP"              # the host asked for an emergency stop
    BACKEND = "BACKEND"          # a DAC write or readback failed
    VOLTS_LIMIT = "VOLTS_LIMIT"  # kPa passed but volts did not: a calibration inconsistency
    INTERNAL = "INTERNAL"        # an unexpected exception in the bridge


class ProtocolError(Exception):
    """A request the bridge refuses; becomes an error reply with ``code`` and ``message``."""

    def __init__(self, code: str, message: str):
        super().__init__(message)
        self.code = code
        self.message = message


# -- field types ---------------------------------------------------------------------------
# One table for every field that can appear in a request or reply; the line encoding derives
# its text form from it, the JSON encoding its validation.

INT, FLOAT, BOOL, STR, MAP, LIST, FAULTS, OPT_FLOAT = (
    "int", "float", "bool", "str", "map", "list", "faults", "opt_float")

REQUEST_FIELDS = {
    # op -> {field: (type, required)}
    "hello": {},
    "arm": {},
    "set": {"seq": (INT, True), "kpa": (MAP, True), "ttl_ms": (FLOAT, False),
            "deadline_ms": (FLOAT, False)},
    "heartbeat": {},
    "vent": {},
    "estop": {"reason": (STR, False)},
    "status": {},
    "clear": {},
}

REPLY_FIELDS = {
    # present in every reply
    "state": STR, "armed": BOOL, "t_ms": FLOAT, "boot": STR, "message": STR, "error": STR,
    # hello
    "protocol": INT, "bridge": STR, "backend": STR, "channels": LIST, "limits_kpa": MAP,
    "volts_max": MAP, "slew_kpa_s": MAP, "cal_id": STR, "heartbeat_timeout_s": FLOAT,
    "max_message_bytes": INT, "max_reply_bytes": INT, "last_seq": INT,
    # set / status
    "seq": INT, "duplicate": BOOL, "target_kpa": MAP, "applied_kpa": MAP, "volts": MAP,
    "measured_kpa": MAP, "supply_kpa": OPT_FLOAT, "heartbeat_age_s": OPT_FLOAT,
    "faults": FAULTS,
    "vent_pending": BOOL, "log_errors": INT, "faults_truncated": BOOL,
}

COMMON_REPLY_FIELDS = ("state", "armed", "t_ms", "boot")


def canonical_op(op: str) -> str:
    """The op name for ``op`` (lower case, aliases resolved); unknown names pass through."""
    op = op.lower()
    return OP_ALIASES.get(op, op)


# -- request validation (shared by both encodings) ------------------------------------------

def _finite_number(field: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ProtocolError(ErrorCode.BAD_FIELD, "%s must be a number, got %s"
                            % (field, _short(value)))
    value = float(value)
    if not math.isfinite(value):
        raise ProtocolError(ErrorCode.BAD_FIELD, "%s must be finite, got %r" % (field, value))
    return value


def _short(value, limit: int = 40) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[:limit] + "..."


def check_id(value):
    """Validate a request id (int in [0, 2**53) or short string) and return it."""
    if value is None:
        return None
    if isinstance(value, bool):
        raise ProtocolError(ErrorCode.BAD_FIELD, "id must be an integer or a string")
    if isinstance(value, int):
        if 0 <= value < 2 ** 53:
            return value
        raise ProtocolError(ErrorCode.BAD_FIELD, "id must be in [0, 2**53), got %s" % value)
    if isinstance(value, str):
        if len(value) <= MAX_ID_CHARS:
            return value
        raise ProtocolError(ErrorCode.BAD_FIELD, "id longer than %d characters" % MAX_ID_CHARS)
    raise ProtocolError(ErrorCode.BAD_FIELD, "id must be an integer or a string, got %s"
                        % type(value).__name__)


def validate_request(obj) -> dict:
    """Check a decoded request and return ``{"id", "op", **fields}`` with typed values.

    Raises ProtocolError (code and a message naming the field) for anything that is not a
    well-formed version-1 request. Channel names and limits are the bridge's business.
    """
    if not isinstance(obj, dict):
        raise ProtocolError(ErrorCode.MALFORMED, "a request must be a JSON object")
    if "v" not in obj:
        raise ProtocolError(ErrorCode.VERSION, "missing protocol version field v (this bridge "
                            "speaks v=%d)" % PROTOCOL_VERSION)
    v = obj["v"]
    if isinstance(v, bool) or not isinstance(v, int) or v != PROTOCOL_VERSION:
        raise ProtocolError(ErrorCode.VERSION, "protocol version v=%s not supported (this "
                            "bridge speaks v=%d)" % (_short(v), PROTOCOL_VERSION))
    op = obj.get("op")
    if not isinstance(op, str):
        raise ProtocolError(ErrorCode.MALFORMED, "missing or non-string op")
    op = canonical_op(op)
    if op not in REQUEST_FIELDS:
        raise ProtocolError(ErrorCode.UNKNOWN_OP, "unknown op %s (known: %s)"
                            % (_short(obj["op"]), ", ".join(OPS)))
    spec = REQUEST_FIELDS[op]
    out = {"id": check_id(obj.get("id")), "op": op}
    for key in obj:
        if key not in ("v", "id", "op") and key not in spec:
            raise ProtocolError(ErrorCode.BAD_FIELD, "unknown field %s for op %s"
                                % (_short(key), op))
    for field, (kind, required) in spec.items():
        if field not in obj or obj[field] is None:
            if required:
                raise ProtocolError(ErrorCode.BAD_FIELD, "op %s needs field %s" % (op, field))
            continue
        value = obj[field]
        if kind == INT:
            if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < 2 ** 53:
                raise ProtocolError(ErrorCode.BAD_FIELD, "%s must be an integer in [0, 2**53), "
                                    "got %s" % (field, _short(value)))
            out[field] = value
        elif kind == FLOAT:
            out[field] = _finite_number(field, value)
        elif kind == STR:
            if not isinstance(value, str) or len(value) > MAX_REASON_CHARS:
                raise ProtocolError(ErrorCode.BAD_FIELD, "%s must be a string of at most %d "
                                    "characters" % (field, MAX_REASON_CHARS))
            out[field] = value
        elif kind == MAP:
            if not isinstance(value, dict) or not value:
                raise ProtocolError(ErrorCode.BAD_FIELD, "%s must be a non-empty object of "
                                    "channel: number" % field)
            out[field] = {str(k): _finite_number("%s.%s" % (field, _short(k, 20)), x)
                          for k, x in value.items()}
    if op == "set" and "ttl_ms" in out and out["ttl_ms"] <= 0:
        raise ProtocolError(ErrorCode.BAD_FIELD, "ttl_ms must be > 0, got %r" % out["ttl_ms"])
    return out


# -- JSON encoding ---------------------------------------------------------------------------

def encode_json(obj: dict) -> bytes:
    """One message as compact UTF-8 JSON. NaN/inf are refused rather than sent as non-JSON."""
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode("utf-8")


def _reject_constant(name):
    raise ValueError("non-JSON constant %s" % name)


def decode_json(data: bytes, max_bytes: int = MAX_MESSAGE_BYTES) -> dict:
    """Parse one JSON message; ProtocolError for anything else. ``max_bytes`` is the request
    limit by default; a host decoding replies passes ``MAX_REPLY_BYTES``."""
    if len(data) > max_bytes:
        raise ProtocolError(ErrorCode.OVERSIZE, "message of %d bytes exceeds %d bytes"
                            % (len(data), max_bytes))
    try:
        obj = json.loads(data.decode("utf-8"), parse_constant=_reject_constant)
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise ProtocolError(ErrorCode.MALFORMED, "not a UTF-8 JSON object: %s"
                            % _short(str(exc), 80))
    if not isinstance(obj, dict):
        raise ProtocolError(ErrorCode.MALFORMED, "a message must be a JSON object")
    return obj


def request(op: str, id=None, **fields) -> dict:
    """Build a request object (JSON form) with the version field filled in."""
    obj = {"v": PROTOCOL_VERSION, "op": op}
    if id is not None:
        obj["id"] = id
    obj.update({k: v for k, v in fields.items() if v is not None})
    return obj


# -- line encoding ---------------------------------------------------------------------------
# A line is tokens separated by spaces or tabs. A token is a bare word (no space, tab or '"')
# or key=value, where value is a bare word or a double-quoted string with \" and \\ escapes,
# and \uXXXX / \UXXXXXXXX (hex) for any character that is not printable ASCII: a line is
# printable ASCII whatever text it carries, and every string decodes back to itself.

_HEX = frozenset("0123456789abcdefABCDEF")
_ESCAPE_DIGITS = {"u": 4, "U": 8}


def _tokenize(line: str) -> list:
    tokens, i, n = [], 0, len(line)
    while i < n:
        if line[i] in " \t":
            i += 1
            continue
        j = i
        buf = []
        while j < n and line[j] not in " \t":
            c = line[j]
            if c == '"':
                j += 1
                while True:
                    if j >= n:
                        raise ProtocolError(ErrorCode.MALFORMED, "unterminated quoted string")
                    c = line[j]
                    escaped = _unescape(line, j) if c == "\\" else None
                    if escaped is not None:
                        buf.append(escaped[0])
                        j += escaped[1]
                    elif c == '"':
                        j += 1
                        break
                    else:
                        buf.append(c)
                        j += 1
            else:
                buf.append(c)
                j += 1
        tokens.append("".join(buf))
        i = j
    return tokens


def _unescape(line: str, j: int):
    """(character, length) of the escape at ``line[j]`` (a backslash): ``\\"``, ``\\\\``,
    ``\\uXXXX``, ``\\UXXXXXXXX``; None for a backslash before anything else, which stays."""
    mark = line[j + 1:j + 2]
    if mark in ('"', "\\"):
        return mark, 2
    digits = _ESCAPE_DIGITS.get(mark)
    text = line[j + 2:j + 2 + digits] if digits else ""
    if not digits or len(text) != digits or not set(text) <= _HEX or int(text, 16) > 0x10FFFF:
        return None
    return chr(int(text, 16)), 2 + digits


def _escape(c: str) -> str:
    if c in '"\\':
        return "\\" + c
    if " " <= c <= "~":
        return c
    code = ord(c)
    return "\\u%04x" % code if code <= 0xFFFF else "\\U%08x" % code


def _quote(text: str) -> str:
    """A string as one token: bare when it is printable ASCII without space, ``"``, ``\\`` or
    ``=``; else double-quoted, with every other character (control characters, DEL, CR, LF,
    non-ASCII) escaped, so nothing can end the line, split the token or be refused."""
    if text and all("!" <= c <= "~" and c not in '"\\=' for c in text):
        return text
    return '"%s"' % "".join(_escape(c) for c in text)


_DECIMAL_CHARS = frozenset("0123456789+-.eE")


def _parse_number(field: str, text: str) -> float:
    if not text or not set(text) <= _DECIMAL_CHARS:  # no "1_0", "inf", "0x1p3"
        raise ProtocolError(ErrorCode.BAD_FIELD, "%s=%s is not a decimal number"
                            % (field, _short(text)))
    try:
        value = float(text)
    except ValueError:
        raise ProtocolError(ErrorCode.BAD_FIELD, "%s=%s is not a number" % (field, _short(text)))
    if not math.isfinite(value):
        raise ProtocolError(ErrorCode.BAD_FIELD, "%s must be finite, got %s" % (field, text))
    return value


def _parse_int(field: str, text: str) -> int:
    digits = text[1:] if text[:1] in "+-" else text
    if not digits.isdigit() or not digits.isascii():  # no "1_0", no spaces
        raise ProtocolError(ErrorCode.BAD_FIELD, "%s=%s is not a decimal integer"
                            % (field, _short(text)))
    try:
        return int(text, 10)
    except ValueError:
        raise ProtocolError(ErrorCode.BAD_FIELD, "%s=%s is not an integer"
                            % (field, _short(text)))


def decode_request_line(line) -> dict:
    """Parse one request line (bytes or str, terminator removed) into the JSON request form.

    ``set`` takes its setpoints as ``<channel>=<kPa>`` tokens; every other key is a field of
    the op. ``v=`` is optional on the line (assumed current). The result still goes through
    ``validate_request``.
    """
    if isinstance(line, (bytes, bytearray)):
        if len(line) > MAX_MESSAGE_BYTES:
            raise ProtocolError(ErrorCode.OVERSIZE, "line of %d bytes exceeds %d bytes"
                                % (len(line), MAX_MESSAGE_BYTES))
        try:
            line = bytes(line).decode("ascii")
        except UnicodeDecodeError:
            raise ProtocolError(ErrorCode.MALFORMED, "request lines must be ASCII")
    if any(c != "\t" and not c.isprintable() for c in line):
        raise ProtocolError(ErrorCode.MALFORMED, "control character in request line")
    tokens = _tokenize(line)
    if not tokens:
        raise ProtocolError(ErrorCode.MALFORMED, "empty request")
    op = canonical_op(tokens[0])
    if op not in REQUEST_FIELDS:
        raise ProtocolError(ErrorCode.UNKNOWN_OP, "unknown op %s (known: %s)"
                            % (_short(tokens[0]), ", ".join(OPS)))
    spec = REQUEST_FIELDS[op]
    obj = {"v": PROTOCOL_VERSION, "op": op}  # v=1 assumed unless the line gives v=
    kpa = {}
    given = set()
    for token in tokens[1:]:
        key, sep, value = token.partition("=")
        if not sep or not key:
            raise ProtocolError(ErrorCode.MALFORMED, "expected key=value, got %s" % _short(token))
        if key in given:
            raise ProtocolError(ErrorCode.BAD_FIELD, "field %s given twice" % _short(key, 20))
        given.add(key)
        if key == "op":
            raise ProtocolError(ErrorCode.BAD_FIELD, "op is the first word of the line, not "
                                "a key=value field")
        if key == "v":
            obj["v"] = _parse_int("v", value)
        elif key == "id":
            obj["id"] = _parse_int("id", value) if value.isdigit() else value
        elif key in spec:
            kind = spec[key][0]
            if kind == INT:
                obj[key] = _parse_int(key, value)
            elif kind == FLOAT:
                obj[key] = _parse_number(key, value)
            elif kind == STR:
                obj[key] = value
            else:  # a map field cannot be written as one token in the line form
                raise ProtocolError(ErrorCode.BAD_FIELD, "field %s is given as <channel>=<kPa> "
                                    "tokens in the line form" % key)
        elif op == "set":
            kpa[key] = _parse_number(key, value)
        else:
            raise ProtocolError(ErrorCode.BAD_FIELD, "unknown field %s for op %s" % (key, op))
    if kpa:
        obj["kpa"] = kpa
    return obj


def encode_request_line(obj: dict) -> bytes:
    """A request object (JSON form) as one line: ``op id=.. field=.. <channel>=<kPa> ..\\n``."""
    op = obj["op"]
    parts = [op]
    if obj.get("id") is not None:
        parts.append("id=%s" % _quote(str(obj["id"])))
    for key, value in obj.items():
        if key in ("v", "op", "id") or value is None:
            continue
        if key == "kpa":
            parts.extend("%s=%s" % (ch, _format_number(x)) for ch, x in value.items())
        elif isinstance(value, (int, float)) and not isinstance(value, bool):
            text = str(value) if isinstance(value, int) else _format_number(value)
            parts.append("%s=%s" % (key, text))
        else:
            parts.append("%s=%s" % (key, _quote(str(value))))
    return (" ".join(parts) + "\n").encode("ascii", "replace")


def _format_number(x: float) -> str:
    return repr(round(float(x), 6))


def _format_value(kind: str, value) -> str:
    if value is None:
        return "-"
    if kind == BOOL:
        return "1" if value else "0"
    if kind == INT:
        return str(int(value))
    if kind in (FLOAT, OPT_FLOAT):
        return _format_number(value)
    if kind == MAP:
        return ",".join("%s:%s" % (k, _format_number(v)) for k, v in value.items()) or "-"
    if kind == LIST:
        return ",".join(str(x) for x in value) or "-"
    if kind == FAULTS:
        return ",".join("%s@%s" % (f["code"], _format_number(f["t_ms"])) for f in value) or "-"
    return _quote(str(value))


def encode_reply_line(reply: dict) -> bytes:
    """A reply object as one line: ``OK <op> k=v ...\\n`` or ``ERR <CODE> k=v ...\\n``."""
    if reply.get("ok"):
        parts = ["OK", str(reply.get("op", "-"))]
    else:
        parts = ["ERR", str(reply.get("error", ErrorCode.INTERNAL))]
    if reply.get("id") is not None:
        parts.append("id=%s" % _quote(str(reply["id"])))
    for key, value in reply.items():
        if key in ("ok", "op", "error", "id", "v"):
            continue
        kind = REPLY_FIELDS.get(key, STR)
        parts.append("%s=%s" % (key, _format_value(kind, value)))
    return (" ".join(parts) + "\n").encode("ascii", "replace")


def _parse_value(kind: str, key: str, text: str):
    if kind == BOOL:
        return text in ("1", "true", "True")
    if kind == INT:
        return int(text)
    if kind == FLOAT:
        return float(text)
    if kind == OPT_FLOAT:
        return None if text == "-" else float(text)
    if kind == MAP:
        if text == "-":
            return {}
        out = {}
        for item in text.split(","):
            name, _, number = item.partition(":")
            out[name] = float(number)
        return out
    if kind == LIST:
        return [] if text == "-" else text.split(",")
    if kind == FAULTS:
        if text == "-":
            return []
        faults = []
        for item in text.split(","):
            code, _, t_ms = item.partition("@")
            faults.append({"code": code, "message": code, "t_ms": float(t_ms)})
        return faults
    return text


def decode_reply_line(line) -> dict:
    """Parse one reply line back into the JSON reply form (used by the host's serial driver)."""
    if isinstance(line, (bytes, bytearray)):
        line = bytes(line).decode("ascii", "replace")
    tokens = _tokenize(line.strip())
    if len(tokens) < 2 or tokens[0] not in ("OK", "ERR"):
        raise ProtocolError(ErrorCode.MALFORMED, "not a reply line: %s" % _short(line, 80))
    reply = {"v": PROTOCOL_VERSION, "ok": tokens[0] == "OK"}
    if reply["ok"]:
        reply["op"] = tokens[1]
    else:
        reply["error"] = tokens[1]
    for token in tokens[2:]:
        key, sep, value = token.partition("=")
        if not sep:
            raise ProtocolError(ErrorCode.MALFORMED, "expected key=value in reply, got %s"
                                % _short(token))
        if key == "id":
            reply["id"] = int(value) if value.isdigit() else value
            continue
        try:
            reply[key] = _parse_value(REPLY_FIELDS.get(key, STR), key, value)
        except ValueError:
            raise ProtocolError(ErrorCode.MALFORMED, "bad value for %s in reply: %s"
                                % (key, _short(value)))
    return reply


# -- telemetry -------------------------------------------------------------------------------

TELEMETRY_TOPIC = b"status "
"""PUB frames are this prefix followed by a status reply object in JSON (single frame, so a
subscriber may use ZMQ_CONFLATE and subscribe to the prefix)."""


def encode_telemetry(status: dict) -> bytes:
    return TELEMETRY_TOPIC + encode_json(status)


def decode_telemetry(frame: bytes) -> dict:
    if not frame.startswith(TELEMETRY_TOPIC):
        raise ProtocolError(ErrorCode.MALFORMED, "telemetry frame without the status topic")
    return decode_json(frame[len(TELEMETRY_TOPIC):], max_bytes=MAX_REPLY_BYTES)


def fit_reply(reply: dict) -> bytes:
    """Encode a reply, guaranteed within MAX_REPLY_BYTES: if it is larger, fault messages are
    dropped (codes and times kept) and ``faults_truncated`` is set."""
    out = encode_json(reply)
    if len(out) <= MAX_REPLY_BYTES or not reply.get("faults"):
        return out
    slim = dict(reply)
    slim["faults"] = [{"code": f.get("code"), "message": "", "t_ms": f.get("t_ms")}
                      for f in reply["faults"]]
    slim["faults_truncated"] = True
    return encode_json(slim)
