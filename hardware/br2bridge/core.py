"""The bridge's state machine and its safety, independent of any transport.

Every transport (ZeroMQ, serial, the in-process link the host's ``SimRegulator`` uses) feeds
requests to one ``BridgeCore`` and calls ``tick()`` at least every few milliseconds; the core
alone decides what reaches the DAC. Its rules, in the order a ``set`` meets them:

1. state: ``set`` only while ARMED (the bridge boots SAFE: vented and disarmed; FAULT is latched
   until ``clear``);
2. sequence: ``seq`` must exceed the last applied one (a resend of the last set with the same
   ``seq`` and values is answered as a duplicate, applying nothing twice, with what is on the
   DAC now);
   and it may exceed it by at most MAX_SEQ_STEP (BAD_FIELD otherwise);
3. freshness: a ``deadline_ms`` (bridge clock) in the past is STALE; one more than
   MAX_DEADLINE_AHEAD_MS (60 s) ahead, or ttl_ms + 1 s when ttl_ms is given, is BAD_FIELD;
4. every channel named, every value finite and within [0, limit_kpa];
5. calibration to volts, and the volts again within [0, volts_max] (the limit's voltage);
   a failure here means the calibration is inconsistent: vent and latch VOLTS_LIMIT;
6. the backend checks the volts against its own cap before the DAC.

An ``estop`` is obeyed however malformed it is (a reason too long or not a string, an unknown
field, a line that does not tokenise): it vents and latches ESTOP, and its fault says what was
not read; venting is always safe. The watchdog vents every channel and latches LINK_LOST when
ARMED and no ``arm``, ``set`` or ``heartbeat`` has arrived for ``heartbeat_timeout_s``. Every
value written to the DAC is logged with its monotonic timestamp.

A vent is a DAC write like any other and can fail (a transient FPGA error). A failed vent is not
reported as a vent: ``_applied`` and ``_volts`` always hold what was last *actually* written,
the bridge latches BACKEND, sets ``vent_pending`` (reported by ``status``) and retries the vent on
every tick and every request until a write succeeds; ``vent``, ``estop`` and ``clear`` whose
vent failed reply ``BACKEND``. A failure to write the setpoint log (a full disk) is not a failed
vent: it is counted (``log_errors`` in ``status``) and the vent stands.
"""

from __future__ import annotations

import binascii
import collections
import json
import math
import os
import time

from . import __version__
from .calibration import CalibrationError
from .protocol import (
    MAX_DEADLINE_AHEAD_MS,
    MAX_MESSAGE_BYTES,
    MAX_REPLY_BYTES,
    MAX_SEQ_STEP,
    PROTOCOL_VERSION,
    ErrorCode,
    FaultCode,
    ProtocolError,
    canonical_op,
    decode_json,
    decode_request_line,
    encode_json,
    encode_reply_line,
    fit_reply,
    validate_request,
)

MAX_FAULTS = 16


def _first_word(line) -> str:
    """The op a request line names, however broken the rest of it is."""
    words = bytes(line).split(None, 1) if isinstance(line, (bytes, bytearray)) else \
        str(line).split(None, 1)
    word = words[0] if words else b""
    if isinstance(word, bytes):
        word = word.decode("ascii", "replace")
    return canonical_op(word)
"""Latched faults kept (oldest dropped first); the state stays FAULT while any is latched."""


class ChannelConfig:
    """One regulator channel: its limit, its calibration, its optional slew limit."""

    def __init__(self, name: str, limit_kpa: float, calibration, *, slew_kpa_s: float = None,
                 ao: str = None, monitor: str = None, dac_max_volts: float = 5.0):
        if not (isinstance(limit_kpa, (int, float)) and math.isfinite(limit_kpa)
                and limit_kpa > 0):
            raise ValueError("channel %s: limit_kpa must be a positive number, got %r"
                             % (name, limit_kpa))
        if slew_kpa_s is not None and not (math.isfinite(slew_kpa_s) and slew_kpa_s > 0):
            raise ValueError("channel %s: slew_kpa_s must be a positive number or absent, got %r"
                             % (name, slew_kpa_s))
        if limit_kpa > calibration.max_kpa:
            raise ValueError("channel %s: calibration %s ends at %g kPa, below the limit %g kPa"
                             % (name, calibration.id, calibration.max_kpa, limit_kpa))
        self.name = name
        self.limit_kpa = float(limit_kpa)
        self.calibration = calibration
        self.slew_kpa_s = slew_kpa_s
        self.ao = ao
        self.monitor = monitor
        self.volts_max = calibration.kpa_to_volts(self.limit_kpa)
        if not 0 < self.volts_max <= dac_max_volts:
            raise ValueError("channel %s: the limit %g kPa calibrates to %g V, outside the "
                             "DAC's (0, %g] V" % (name, limit_kpa, self.volts_max, dac_max_volts))


class BridgeConfig:
    """Channels (ordered) and the watchdog timeout."""

    def __init__(self, channels, heartbeat_timeout_s: float = 1.0):
        channels = list(channels)
        if not channels:
            raise ValueError("a bridge needs at least one channel")
        names = [c.name for c in channels]
        if len(set(names)) != len(names):
            raise ValueError("channel names must be unique, got %s" % names)
        if not (math.isfinite(heartbeat_timeout_s) and 0.05 <= heartbeat_timeout_s <= 60):
            raise ValueError("heartbeat_timeout_s must be in [0.05, 60] s, got %r"
                             % heartbeat_timeout_s)
        self.channels = channels
        self.heartbeat_timeout_s = float(heartbeat_timeout_s)
        self.by_name = {c.name: c for c in channels}

    @property
    def cal_id(self) -> str:
        return ";".join("%s=%s" % (c.name, c.calibration.id) for c in self.channels)


class SetpointLog:
    """Every value written to the DAC, with the bridge's monotonic time (JSON lines).

    Kept in memory (the last ``keep`` records) and, when ``path`` is given, appended to a file
    flushed after every line, so a crash loses nothing that was acknowledged.
    """

    def __init__(self, path: str = None, keep: int = 20000):
        self.records = collections.deque(maxlen=keep)
        self._file = open(path, "a", buffering=1) if path else None

    def record(self, t_mono: float, cause: str, seq, kpa: dict, volts: dict) -> None:
        rec = {"t_mono": round(t_mono, 6), "cause": cause, "seq": seq,
               "kpa": {k: round(v, 4) for k, v in kpa.items()},
               "volts": {k: round(v, 6) for k, v in volts.items()}}
        self.records.append(rec)
        if self._file is not None:
            self._file.write(json.dumps(rec, separators=(",", ":")) + "\n")
            self._file.flush()

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


class BridgeCore:
    """The transport-independent bridge: feed it requests, tick it, it guards the DAC."""

    def __init__(self, config: BridgeConfig, backend, *, clock=time.monotonic,
                 log: SetpointLog = None):
        self.config = config
        self.backend = backend
        self.clock = clock
        self.log = log or SetpointLog()
        self.names = [c.name for c in config.channels]
        self.boot_id = binascii.hexlify(os.urandom(4)).decode()
        self.state = "SAFE"
        self.faults = []
        self.last_seq = 0
        self.last_hb = None
        self._last_set = None        # (seq, kpa dict, reply) for duplicate detection
        self._target = {n: 0.0 for n in self.names}
        self._applied = {n: 0.0 for n in self.names}
        self._volts = {n: 0.0 for n in self.names}
        self._last_ramp = None
        self.vent_pending = False    # a vent was asked for and the DAC write failed: retry
        self.log_errors = 0          # setpoint-log writes that failed (the DAC write stood)
        self.started = False

    # -- lifecycle ---------------------------------------------------------------------------

    def start(self) -> None:
        """Open the backend vented (0 V on every channel): SAFE, disarmed."""
        self.backend.open()
        now = self.clock()
        self._write({n: 0.0 for n in self.names}, now, "boot", None)
        self.started = True

    def shutdown(self, cause: str = "exit", attempts: int = 20) -> None:
        """Vent and close the backend (on exit, signal, or exception).

        A failed vent is retried up to ``attempts`` times, 10 ms apart, before the backend is
        closed (whose own close writes 0 V once more)."""
        try:
            for attempt in range(attempts):
                if self._vent(self.clock(), cause):
                    break
                time.sleep(0.01)
        finally:
            try:
                self.backend.close()
            finally:
                self.log.close()

    # -- entry points for transports ------------------------------------------------------------

    def handle_json(self, data: bytes, now: float = None) -> bytes:
        """One JSON request message in, one JSON reply out; never raises."""
        now = self.clock() if now is None else now
        try:
            obj = decode_json(data)
        except ProtocolError as exc:
            return encode_json(self._error(None, None, exc.code, exc.message, now))
        return fit_reply(self.handle(obj, now))

    def handle_line(self, line: bytes, now: float = None) -> bytes:
        """One request line (terminator removed) in, one reply line out; never raises."""
        now = self.clock() if now is None else now
        try:
            obj = decode_request_line(line)
        except ProtocolError as exc:
            if _first_word(line) == "estop":
                return encode_reply_line(self._estop_unread(None, exc, now))
            return encode_reply_line(self._error(None, None, exc.code, exc.message, now))
        return encode_reply_line(self.handle(obj, now))

    def oversize_reply(self, size: int, now: float = None) -> dict:
        now = self.clock() if now is None else now
        return self._error(None, None, ErrorCode.OVERSIZE, "request of %d bytes exceeds %d bytes"
                           % (size, MAX_MESSAGE_BYTES), now)

    def handle(self, obj, now: float = None) -> dict:
        """Validate and execute one decoded request; returns the reply object."""
        now = self.clock() if now is None else now
        req_id = obj.get("id") if isinstance(obj, dict) else None
        if isinstance(req_id, bool) or not isinstance(req_id, (int, str)) or (
                isinstance(req_id, str) and len(req_id) > 64) or (
                isinstance(req_id, int) and not 0 <= req_id < 2 ** 53):
            req_id = None
        op = None
        try:
            req = validate_request(obj)
            op = req["op"]
            return getattr(self, "_op_" + op)(req, now)
        except ProtocolError as exc:
            if op is None and isinstance(obj, dict) and isinstance(obj.get("op"), str) \
                    and canonical_op(obj["op"]) == "estop":
                return self._estop_unread(req_id, exc, now)
            return self._error(req_id, op, exc.code, exc.message, now)
        except Exception as exc:  # a backend failure or a bridge bug: make safe, latch, report
            from .backends import BackendError
            code = FaultCode.BACKEND if isinstance(exc, BackendError) else FaultCode.INTERNAL
            self._fault(code, "%s: %s" % (type(exc).__name__, exc), now)
            done = ("the vent failed too and is retried every tick" if self.vent_pending
                    else "the bridge vented")
            return self._error(req_id, op, code, "%s; %s and latched a fault" % (exc, done),
                               now)

    def tick(self, now: float = None) -> bool:
        """Run the watchdog and any slew ramps; True when the state changed (publish it)."""
        now = self.clock() if now is None else now
        changed = False
        if self.vent_pending:
            if self._vent(now, "vent-retry"):
                changed = True
        if self.state == "ARMED" and self.last_hb is not None:
            silence = now - self.last_hb
            if silence > self.config.heartbeat_timeout_s:
                self._fault(FaultCode.LINK_LOST, "no heartbeat for %.3f s (timeout %.3f s)"
                            % (silence, self.config.heartbeat_timeout_s), now)
                changed = True
        if self.state == "ARMED" and self._target != self._applied:
            try:
                self._ramp(now)
            except Exception as exc:
                self._fault(FaultCode.BACKEND, "ramp write failed: %s" % exc, now)
                changed = True
        else:
            self._last_ramp = now
        return changed

    # -- ops --------------------------------------------------------------------------------------

    def _op_hello(self, req, now):
        cfg = self.config
        return self._ok(req, now, protocol=PROTOCOL_VERSION, bridge="br2bridge/%s" % __version__,
                        backend=self.backend.name, channels=list(self.names),
                        limits_kpa={c.name: c.limit_kpa for c in cfg.channels},
                        volts_max={c.name: round(c.volts_max, 6) for c in cfg.channels},
                        slew_kpa_s={c.name: c.slew_kpa_s or 0.0 for c in cfg.channels},
                        cal_id=cfg.cal_id, heartbeat_timeout_s=cfg.heartbeat_timeout_s,
                        max_message_bytes=MAX_MESSAGE_BYTES, max_reply_bytes=MAX_REPLY_BYTES,
                        last_seq=self.last_seq,
                        faults=list(self.faults))

    def _op_status(self, req, now):
        measured = self.backend.read_kpa(now)
        read_supply = getattr(self.backend, "read_supply_kpa", None)
        supply = None if read_supply is None else read_supply(now)
        age = None if self.last_hb is None else round(now - self.last_hb, 6)
        return self._ok(req, now, last_seq=self.last_seq, target_kpa=dict(self._target),
                        applied_kpa=dict(self._applied), volts=dict(self._volts),
                        measured_kpa=measured if measured is not None else {},
                        supply_kpa=None if supply is None else round(supply, 3),
                        heartbeat_age_s=age, faults=list(self.faults),
                        vent_pending=self.vent_pending, log_errors=self.log_errors)

    def _op_arm(self, req, now):
        if self.state == "FAULT":
            raise ProtocolError(ErrorCode.FAULTED, "latched fault(s) %s: send clear before arm"
                                % ",".join(f["code"] for f in self.faults))
        self.state = "ARMED"
        self.last_hb = now
        return self._ok(req, now)

    def _op_heartbeat(self, req, now):
        if self.state != "FAULT":
            self.last_hb = now
        return self._ok(req, now)

    def _op_vent(self, req, now):
        if not self._vent(now, "vent"):
            return self._vent_failed(req, now)
        if self.state == "ARMED":
            self.state = "SAFE"
        return self._ok(req, now)

    def _op_estop(self, req, now):
        reason = req.get("reason") or "emergency stop from host"
        self._fault(FaultCode.ESTOP, reason, now)
        if self.vent_pending:
            return self._vent_failed(req, now)
        return self._ok(req, now)

    def _estop_unread(self, req_id, exc: ProtocolError, now) -> dict:
        """An ``estop`` whose fields cannot be read (a reason too long or not a string, an
        unknown field, a broken line typed at a terminal) still e-stops: venting is always
        safe, and whoever sent it wants the arm stopped. The fault says what was wrong."""
        self._fault(FaultCode.ESTOP, "estop, its fields unread (%s: %s)"
                    % (exc.code, exc.message), now)
        req = {"id": req_id, "op": "estop"}
        if self.vent_pending:
            return self._vent_failed(req, now)
        return self._ok(req, now, message="vented and latched ESTOP; the request's fields were "
                                          "not read (%s: %s)" % (exc.code, exc.message))

    def _op_clear(self, req, now):
        if self.state == "FAULT":
            if not self._vent(now, "clear"):  # already vented; make sure
                return self._vent_failed(req, now)
            self.faults = []
            self.state = "SAFE"
            self.last_hb = None
        return self._ok(req, now)

    def _op_set(self, req, now):
        if self.state == "FAULT":
            raise ProtocolError(ErrorCode.FAULTED, "latched fault(s) %s: set refused"
                                % ",".join(f["code"] for f in self.faults))
        if self.state != "ARMED":
            raise ProtocolError(ErrorCode.NOT_ARMED, "bridge is %s: arm before set" % self.state)
        seq, kpa = req["seq"], req["kpa"]
        if self._last_set is not None and seq == self._last_set[0]:
            if kpa == self._last_set[1]:
                self.last_hb = now
                reply = dict(self._last_set[2])
                # what is on the DAC now (a vent may have come since), not what was then
                reply.update(self._common(now), id=req["id"], duplicate=True,
                             target_kpa=dict(self._target), applied_kpa=dict(self._applied),
                             volts=dict(self._volts))
                return reply
        if seq <= self.last_seq:
            raise ProtocolError(ErrorCode.OUT_OF_ORDER, "seq %d is not greater than the last "
                                "applied seq %d" % (seq, self.last_seq))
        if seq - self.last_seq > MAX_SEQ_STEP:
            raise ProtocolError(ErrorCode.BAD_FIELD, "seq %d jumps more than %d past the last "
                                "applied seq %d" % (seq, MAX_SEQ_STEP, self.last_seq))
        now_ms = now * 1000.0
        deadline = req.get("deadline_ms")
        if deadline is not None:
            if now_ms > deadline:
                raise ProtocolError(ErrorCode.STALE, "set seq %d arrived %.1f ms after its "
                                    "deadline" % (seq, now_ms - deadline))
            if deadline - now_ms > MAX_DEADLINE_AHEAD_MS:
                raise ProtocolError(ErrorCode.BAD_FIELD, "deadline_ms is %.6g ms ahead, more "
                                    "than %.0f ms" % (deadline - now_ms, MAX_DEADLINE_AHEAD_MS))
            ttl = req.get("ttl_ms")
            if ttl is not None and deadline - now_ms > ttl + 1000.0:
                raise ProtocolError(ErrorCode.BAD_FIELD, "deadline_ms is %.0f ms ahead, more "
                                    "than ttl_ms %.0f ms + 1 s: the host's clock-offset estimate "
                                    "is wrong" % (deadline - now_ms, ttl))
        volts_new = {}
        for name, value in kpa.items():
            ch = self.config.by_name.get(name)
            if ch is None:
                raise ProtocolError(ErrorCode.BAD_FIELD, "unknown channel %s (channels: %s)"
                                    % (name[:20], ", ".join(self.names)))
            if value < 0.0 or value > ch.limit_kpa:
                raise ProtocolError(ErrorCode.LIMIT, "%s = %g kPa is outside the bridge's limit "
                                    "[0, %g] kPa" % (name, value, ch.limit_kpa))
        for name, value in kpa.items():
            ch = self.config.by_name[name]
            try:
                volts = 0.0 if value == 0.0 else float(ch.calibration.kpa_to_volts(value))
            except CalibrationError as exc:
                raise ProtocolError(ErrorCode.LIMIT, "%s = %g kPa: %s" % (name, value, exc))
            if not (math.isfinite(volts) and 0.0 <= volts <= ch.volts_max):
                self._fault(FaultCode.VOLTS_LIMIT, "%s = %g kPa calibrated to %r V, outside "
                            "[0, %.4f] V" % (name, value, volts, ch.volts_max), now)
                raise ProtocolError(ErrorCode.LIMIT, "%s = %g kPa calibrated to %r V, above the "
                                    "channel's %.4f V: refused, vented, fault latched"
                                    % (name, value, volts, ch.volts_max))
            volts_new[name] = volts
        self._target.update(kpa)
        ramped = [n for n in kpa if self.config.by_name[n].slew_kpa_s]
        direct = {n: v for n, v in kpa.items() if n not in ramped}
        if direct:
            applied = dict(self._applied)
            applied.update(direct)
            volts_all = dict(self._volts)
            volts_all.update({n: volts_new[n] for n in direct})
            self._write(volts_all, now, "set", seq, applied)
        if ramped:
            self._ramp(now, seq)
        self.last_seq = seq
        self.last_hb = now
        reply = self._ok(req, now, seq=seq, duplicate=False, target_kpa=dict(self._target),
                         applied_kpa=dict(self._applied), volts=dict(self._volts))
        self._last_set = (seq, dict(kpa), reply)
        return reply

    # -- internals --------------------------------------------------------------------------------

    def _ramp(self, now: float, seq=None) -> None:
        dt = 0.0 if self._last_ramp is None else max(0.0, now - self._last_ramp)
        self._last_ramp = now
        applied = dict(self._applied)
        for ch in self.config.channels:
            target, current = self._target[ch.name], self._applied[ch.name]
            if target == current or not ch.slew_kpa_s:
                continue
            step = ch.slew_kpa_s * dt
            applied[ch.name] = (min(target, current + step) if target > current
                                else max(target, current - step))
        if applied == self._applied:
            return
        volts = {}
        for ch in self.config.channels:
            value = applied[ch.name]
            v = 0.0 if value == 0.0 else float(ch.calibration.kpa_to_volts(value))
            if not (math.isfinite(v) and 0.0 <= v <= ch.volts_max):
                raise RuntimeError("ramp value %s = %g kPa calibrated to %r V"
                                   % (ch.name, value, v))
            volts[ch.name] = v
        self._write(volts, now, "ramp" if seq is None else "set", seq, applied)

    def _write(self, volts: dict, now: float, cause: str, seq, kpa: dict = None,
               log_failure_ok: bool = False) -> None:
        """Write the DAC, then (only once it took the values) record them and log them.

        A log failure raises (a set that cannot be logged is an INTERNAL fault, which vents),
        except with ``log_failure_ok`` (a vent: the DAC write stands; the failure is counted)."""
        self.backend.write_volts(volts, now)
        self._volts = dict(volts)
        if kpa is not None:
            self._applied = dict(kpa)
        try:
            self.log.record(now, cause, seq, self._applied, self._volts)
        except Exception:
            self.log_errors += 1
            if not log_failure_ok:
                raise

    def _vent(self, now: float, cause: str) -> bool:
        """0 V on every channel; True when the DAC took it. On failure: BACKEND latched (once
        per episode), ``vent_pending`` set (``tick`` retries), state FAULT, and ``_applied`` /
        ``_volts`` left at what the DAC still holds."""
        self._target = {n: 0.0 for n in self.names}
        zeros = {n: 0.0 for n in self.names}
        try:
            self._write(zeros, now, cause, None, dict(zeros), log_failure_ok=True)
        except Exception as exc:
            if not self.vent_pending:
                self._add_fault(FaultCode.BACKEND, "vent failed (retried every tick): %s"
                                % exc, now)
            self.vent_pending = True
            self.state = "FAULT"
            return False
        self.vent_pending = False
        return True

    def _vent_failed(self, req, now) -> dict:
        return self._error(req["id"], req["op"], ErrorCode.BACKEND, "the DAC refused the vent "
                           "write: volts may still be on the regulators (status shows them); "
                           "BACKEND latched, the bridge retries the vent every tick", now)

    def _add_fault(self, code: str, message: str, now: float) -> None:
        self.faults.append({"code": code, "message": message[:200],
                            "t_ms": round(now * 1000.0, 3)})
        del self.faults[:-MAX_FAULTS]

    def _fault(self, code: str, message: str, now: float) -> None:
        self._vent(now, "fault:" + code)
        self._add_fault(code, message, now)
        self.state = "FAULT"

    def _common(self, now: float) -> dict:
        return {"state": self.state, "armed": self.state == "ARMED",
                "t_ms": round(now * 1000.0, 3), "boot": self.boot_id}

    def _ok(self, req, now, **fields) -> dict:
        reply = {"v": PROTOCOL_VERSION, "id": req["id"], "ok": True, "op": req["op"]}
        reply.update(self._common(now))
        reply.update(fields)
        return reply

    def _error(self, req_id, op, code, message, now) -> dict:
        reply = {"v": PROTOCOL_VERSION, "id": req_id, "ok": False, "error": code}
        if op is not None:
            reply["op"] = op
        reply.update(self._common(now))
        reply["message"] = message
        return reply

