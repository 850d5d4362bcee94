"""Regulator drivers: the host's side of the bridge, over ZeroMQ, a serial line, or in-process.

All three implementations are one client (``BridgeClient``) over three links, speaking the
messages of ``br2bridge.protocol``:

* ``ZmqRegulator``: a DEALER to the bridge's ROUTER, Lazy Pirate (poll with a timeout; on
  timeout close with LINGER 0, reopen, resend; give up after ``retries`` with BridgeLostError,
  so a dead bridge is declared lost after at most ``request_timeout_s * (retries + 1)``);
* ``SerialRegulator``: the line encoding over pyserial, with the same timeout and retry rule
  (what is unread when a request goes out is stale, and dropped);
* ``SimRegulator``: the very bridge core the bridge process runs, with the simulated ITV0050
  backend, behind an in-process link that still encodes and decodes every message.

A reply without an id answers the request outstanding (the bridge sends one when it could not
read the request's id: ``ERR MALFORMED``), so it is a refusal at once, not a timeout. An
``estop`` a bridge refuses for its fields goes again without a reason.

While connected the driver sends heartbeats itself from a background thread (every
``heartbeat_interval_s`` <= 0.25 s unless a set did the job); all socket use goes through one
lock, since neither ZeroMQ sockets nor serial ports are thread-safe. Limits are checked on the
host before anything is sent (``LimitError``, a ValueError naming channel, value and limit).

Stale sets: each ``set`` carries ``deadline_ms`` in the *bridge's* monotonic clock. The driver
learns the offset between its clock and the bridge's from every reply (``t_ms``), keeping the
sample with the smallest round trip (error <= half that round trip), so a set delayed in a
network queue past its ``ttl_s`` is refused by the bridge rather than applied late, with no
synchronised clocks needed.
"""

from __future__ import annotations

import collections
import itertools
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from br2bridge import protocol as wire
from br2bridge.curve import ClientKeys, handshake_events, handshake_failure
from br2lab.rig.rigfile import SimSpec, TransportSpec
from br2lab.rig.safety import ChannelLimits, LimitError

_LINK = TransportSpec()
"""The link's defaults, as the rig file's ``[transport]`` table has them (one place)."""

__all__ = ["Applied", "BridgeClient", "BridgeError", "BridgeInfo", "BridgeLostError",
           "BridgeProtocolError", "BridgeRestartedError", "Fault", "LimitError",
           "PressureReading", "Regulator", "RegulatorStatus", "RigError", "SerialRegulator",
           "SIM_FAULTS", "SimRegulator", "VentFailedError", "ZmqRegulator"]


# -- errors -----------------------------------------------------------------------------------

class RigError(RuntimeError):
    """Base of the rig's run-time errors (not of bad input, which raises ValueError)."""


class BridgeLostError(RigError):
    """The bridge did not answer within the driver's bounded time; the run must stop.

    The bridge vents on its own after its heartbeat timeout; call ``connect()`` to start over.
    """


class BridgeRestartedError(BridgeLostError):
    """The bridge answered with a new boot id: it restarted (vented, disarmed) mid-session."""

    suspends = "bridge"
    """The suspender watch it trips (the executor asks the error, not the rig's classes)."""


class BridgeProtocolError(RigError):
    """The bridge's reply could not be read (not JSON, oversize, not a reply line): a bridge of
    another version or a bug. Not retried: the same request would get the same reply."""


class BridgeError(RigError):
    """The bridge refused a request; ``code`` is a ``br2bridge.protocol.ErrorCode``."""

    def __init__(self, code: str, message: str, reply: dict | None = None):
        super().__init__(f"bridge refused: {code}: {message}")
        self.code = code
        self.bridge_message = message
        self.reply = reply or {}


class VentFailedError(BridgeError):
    """The bridge could not write 0 V (``vent``, ``estop`` or ``clear`` answered ``BACKEND``).

    Pressure may still be on the regulators: never report the rig as vented after this. The
    bridge has latched BACKEND and retries the vent on every tick; ``status().vent_pending``
    says when it got through."""


VENT_OPS = ("vent", "estop", "clear")

SIM_FAULTS = ("supply_drop", "stuck_channel", "bridge_reboot", "link_stall")
"""The faults the simulated rig takes (``SimRegulator.inject``)."""

ESTOP_RETRY_BARE = (wire.ErrorCode.MALFORMED, wire.ErrorCode.BAD_FIELD, wire.ErrorCode.OVERSIZE)
"""Refusals of an ``estop`` that are about its fields: it is sent again with none."""


# -- what the drivers return --------------------------------------------------------------------

@dataclass(frozen=True)
class BridgeInfo:
    """What ``connect()`` learnt from the bridge's hello: identity, channels, limits."""

    endpoint: str
    bridge: str
    protocol: int
    backend: str
    boot_id: str
    channels: tuple[str, ...]
    limits_kpa: dict[str, float]
    volts_max: dict[str, float]
    slew_kpa_s: dict[str, float]
    cal_id: str
    heartbeat_timeout_s: float
    max_message_bytes: int


@dataclass(frozen=True)
class Fault:
    """A latched fault on the bridge (cleared only by ``clear_fault``)."""

    code: str
    message: str
    t_bridge_s: float


@dataclass(frozen=True)
class Applied:
    """The bridge's answer to a set: what is on the DAC now, stamped in both clocks.

    ``applied_kpa`` differs from ``target_kpa`` only while a slew limit ramps the channel.
    ``duplicate`` is True when the bridge recognised a resend of a set it had already applied.
    """

    seq: int
    target_kpa: dict[str, float]
    applied_kpa: dict[str, float]
    volts: dict[str, float]
    t_bridge_s: float
    t_host_s: float
    rtt_s: float
    duplicate: bool = False


@dataclass(frozen=True)
class PressureReading:
    """Pressures the regulators reached (sim: the twin's output; real: the ITV monitor, if
    wired, else empty) next to what the DAC commands."""

    kpa: dict[str, float]
    commanded_kpa: dict[str, float]
    t_bridge_s: float
    t_host_s: float
    supply_kpa: float | None = None  # the air supply, where the bridge has a sensor on it


@dataclass(frozen=True)
class RegulatorStatus:
    """The bridge's state as the executor and the service need it."""

    state: str                       # SAFE | ARMED | FAULT
    armed: bool
    applied_kpa: dict[str, float]
    target_kpa: dict[str, float]
    measured_kpa: dict[str, float]
    volts: dict[str, float]
    faults: tuple[Fault, ...]
    heartbeat_age_s: float | None
    last_seq: int
    t_bridge_s: float
    t_host_s: float
    link_ok: bool = True
    vent_pending: bool = False       # a vent the DAC refused, being retried by the bridge
    supply_kpa: float | None = None  # the air supply (None: no sensor, or an older bridge)


@runtime_checkable
class Regulator(Protocol):
    """A set of pressure regulators behind a bridge. kPa on every method.

    ``set`` checks limits before sending and returns what the bridge applied; ``estop`` vents
    and latches a fault that only ``clear_fault`` releases.
    """

    channels: tuple[str, ...]
    limits: ChannelLimits

    def connect(self) -> BridgeInfo: ...
    def arm(self) -> RegulatorStatus: ...
    def set(self, setpoints_kpa: Mapping[str, float], *, ttl_s: float | None = None
            ) -> Applied: ...
    def read(self) -> PressureReading: ...
    def vent(self) -> RegulatorStatus: ...
    def estop(self, reason: str = "") -> RegulatorStatus: ...
    def clear_fault(self) -> RegulatorStatus: ...
    def status(self) -> RegulatorStatus: ...
    def close(self) -> None: ...


# -- links: how one request object reaches the bridge ---------------------------------------------

class _Link(Protocol):
    endpoint: str

    def open(self) -> None: ...
    def exchange(self, request: dict) -> dict: ...
    def close(self) -> None: ...


class _ZmqLink:
    """DEALER with Lazy Pirate: poll, and on timeout close (LINGER 0), reopen and resend."""

    def __init__(self, endpoint: str, request_timeout_s: float, retries: int, context=None,
                 curve=None):
        import zmq
        self.zmq = zmq
        self.endpoint = endpoint
        self.request_timeout_s = request_timeout_s
        self.retries = retries
        self.ctx = context or zmq.Context.instance()
        self.curve = curve
        self.sock = None
        self._monitors = {}

    def _new_socket(self):
        """A DEALER to the bridge (a CURVE client with ``curve``), and a monitor of its failed
        handshakes, so a refused key is told apart from a bridge that does not answer."""
        zmq = self.zmq
        sock = self.ctx.socket(zmq.DEALER)
        sock.setsockopt(zmq.LINGER, 0)
        sock.setsockopt(zmq.RECONNECT_IVL, 50)
        sock.setsockopt(zmq.RECONNECT_IVL_MAX, 500)
        sock.setsockopt(zmq.SNDHWM, 100)
        if self.curve is not None:
            self.curve.secure(sock)
        self._monitors[sock] = sock.get_monitor_socket(handshake_events())
        sock.connect(self.endpoint)
        return sock

    def _close_socket(self, sock) -> str | None:
        """Close ``sock``; what its handshakes said, if one failed."""
        monitor = self._monitors.pop(sock, None)
        failure = handshake_failure(monitor) if monitor is not None else None
        if monitor is not None:
            sock.disable_monitor()
            monitor.close(0)
        sock.close(0)
        return failure

    def open(self) -> None:
        if self.sock is None:
            self.sock = self._new_socket()

    def close(self) -> None:
        if self.sock is not None:
            self._close_socket(self.sock)
            self.sock = None

    def exchange(self, request: dict) -> dict:
        return self._exchange(request, self)

    def exchange_fresh(self, request: dict) -> dict:
        """On a socket of its own (for e-stop: it does not wait for the shared socket's lock)."""
        holder = _SocketHolder(self)
        try:
            return self._exchange(request, holder)
        finally:
            holder.close()

    def _exchange(self, request: dict, holder) -> dict:
        zmq = self.zmq
        data = wire.encode_json(request)
        failure = None
        for _attempt in range(self.retries + 1):
            if holder.sock is None:
                holder.sock = self._new_socket()
            try:
                holder.sock.send(data, zmq.NOBLOCK)
            except zmq.Again:
                pass  # queue full: counts as a lost request
            end = time.monotonic() + self.request_timeout_s
            while True:
                remaining = end - time.monotonic()
                if remaining <= 0 or not holder.sock.poll(max(1, int(remaining * 1000)),
                                                          zmq.POLLIN):
                    break
                try:
                    reply = wire.decode_json(holder.sock.recv(zmq.NOBLOCK),
                                             max_bytes=wire.MAX_REPLY_BYTES)
                except zmq.Again:
                    continue
                except wire.ProtocolError as exc:
                    # a DEALER's only peer is the bridge: what it sent is unreadable
                    raise BridgeProtocolError(f"bridge at {self.endpoint} sent an unreadable "
                                              f"reply to {request.get('op')}: {exc.message}"
                                              ) from exc
                if _answers(reply, request):
                    return reply
                # a late reply to an earlier request: drop it
            failure = self._close_socket(holder.sock) or failure
            holder.sock = None
        total = self.request_timeout_s * (self.retries + 1)
        why = f": {failure}" if failure else ""
        raise BridgeLostError(f"bridge at {self.endpoint} did not answer within {total:.2f} s "
                              f"({self.retries + 1} attempts of {self.request_timeout_s:g} s, "
                              f"op {request.get('op')}){why}")


def _answers(reply: dict, request: dict) -> bool:
    """Whether ``reply`` answers ``request``: it echoes its id, or it has none, as when the
    bridge could not read the request well enough to find it (``ERR MALFORMED``); one request
    is outstanding on a link at a time, so an id-less reply is its answer, not a stranger's."""
    return reply.get("id") is None or reply.get("id") == request.get("id")


class _SocketHolder:
    def __init__(self, link: _ZmqLink):
        self.link = link
        self.sock = None

    def close(self) -> None:
        if self.sock is not None:
            self.link._close_socket(self.sock)
            self.sock = None


class _SerialLink:
    """The line protocol over pyserial; resends after a timeout, reopens a vanished port."""

    def __init__(self, port: str, baud: int, request_timeout_s: float, retries: int,
                 open_serial=None):
        self.endpoint = port
        self.baud = baud
        self.request_timeout_s = request_timeout_s
        self.retries = retries
        self._open_serial = open_serial
        self.ser = None

    def open(self) -> None:
        import serial
        if self.ser is None:
            try:
                if self._open_serial is not None:
                    self.ser = self._open_serial()
                else:
                    self.ser = serial.serial_for_url(self.endpoint, baudrate=self.baud,
                                                     timeout=self.request_timeout_s,
                                                     write_timeout=self.request_timeout_s)
                self.ser.reset_input_buffer()
            except (serial.SerialException, OSError) as exc:
                self.ser = None
                raise BridgeLostError(f"bridge at {self.endpoint}: cannot open the serial "
                                      f"port: {exc}") from exc

    def close(self) -> None:
        if self.ser is not None:
            try:
                self.ser.close()
            finally:
                self.ser = None

    def exchange(self, request: dict) -> dict:
        import serial
        line = wire.encode_request_line(request)
        for _attempt in range(self.retries + 1):
            try:
                if self.ser is None:
                    self.open()
                self.ser.reset_input_buffer()    # one reply a line: what is there is stale
                self.ser.write(line)
                end = time.monotonic() + self.request_timeout_s
                while True:
                    remaining = end - time.monotonic()
                    if remaining <= 0:
                        break
                    self.ser.timeout = remaining
                    raw = self.ser.read_until(b"\n")
                    if not raw.endswith(b"\n"):
                        break  # timed out mid-line
                    try:
                        reply = wire.decode_reply_line(raw)
                    except wire.ProtocolError as exc:
                        if raw.startswith((b"OK", b"ERR")):
                            raise BridgeProtocolError(
                                f"bridge at {self.endpoint} sent an unreadable reply line to "
                                f"{request.get('op')}: {exc.message}") from exc
                        continue  # not a reply line (PROTOCOL.md 4: skip it)
                    if _answers(reply, request):
                        return reply
            except (serial.SerialException, OSError, BridgeLostError):
                self.close()
                time.sleep(min(0.05, self.request_timeout_s))
        total = self.request_timeout_s * (self.retries + 1)
        raise BridgeLostError(f"bridge at {self.endpoint} did not answer within {total:.2f} s "
                              f"({self.retries + 1} attempts of {self.request_timeout_s:g} s, "
                              f"op {request.get('op')})")


class _InProcessLink:
    """Encoded JSON bytes into an in-process bridge (no socket, same messages).

    It can stall like a network link (``stall``): a request sent meanwhile waits for the stall
    to end, within the ZeroMQ link's budget (``request_timeout_s`` x (``retries`` + 1)); past
    that budget it is lost (``BridgeLostError``), as the Lazy Pirate host declares it."""

    def __init__(self, server, endpoint: str = "inproc://sim", *,
                 request_timeout_s: float = _LINK.request_timeout_s, retries: int = _LINK.retries,
                 before=None):
        self.server = server
        self.endpoint = endpoint
        self.budget_s = request_timeout_s * (retries + 1)
        self.before = before          # called before each exchange (the twin's timed faults)
        self._stalls: list[tuple[float, float]] = []   # (start, end), host monotonic clock

    def stall(self, start: float, duration_s: float) -> None:
        """No message crosses the link over [start, start + duration_s) (monotonic clock)."""
        self._stalls.append((start, start + duration_s))

    def _wait_out_stall(self, request: dict) -> None:
        now = time.monotonic()
        end = max([e for s, e in self._stalls if s <= now < e], default=None)
        if end is None:
            return
        if end - now > self.budget_s:
            time.sleep(self.budget_s)
            raise BridgeLostError(f"bridge at {self.endpoint} did not answer within "
                                  f"{self.budget_s:.2f} s (link stalled, op {request.get('op')})")
        time.sleep(end - now)

    def open(self) -> None:
        pass

    def exchange(self, request: dict) -> dict:
        self._wait_out_stall(request)
        if self.before is not None:
            self.before()
        data = self.server.request_json(wire.encode_json(request))
        try:
            return wire.decode_json(data, max_bytes=wire.MAX_REPLY_BYTES)
        except wire.ProtocolError as exc:
            raise BridgeProtocolError(f"in-process bridge sent an unreadable reply to "
                                      f"{request.get('op')}: {exc.message}") from exc

    def close(self) -> None:
        pass


# -- the client ---------------------------------------------------------------------------------

class BridgeClient:
    """A Regulator over any link: limits, sequence numbers, deadlines, heartbeats, errors."""

    def __init__(self, link: _Link, *, limits: ChannelLimits | None = None,
                 heartbeat_interval_s: float = _LINK.heartbeat_interval_s,
                 ttl_s: float = _LINK.ttl_s,
                 expected_cal_id: str | None = None):
        if not 0.01 <= heartbeat_interval_s <= 0.25:
            raise ValueError(f"heartbeat_interval_s must be in [0.01, 0.25] s (the bridge "
                             f"vents after ~1 s of silence), got {heartbeat_interval_s}")
        if not ttl_s > 0:
            raise ValueError(f"ttl_s must be > 0, got {ttl_s}")
        self._link = link
        self.rig_limits = limits or ChannelLimits()
        self.limits = self.rig_limits
        self.channels: tuple[str, ...] = self.limits.channels
        self.heartbeat_interval_s = heartbeat_interval_s
        self.ttl_s = ttl_s
        self.expected_cal_id = expected_cal_id
        self.info: BridgeInfo | None = None
        self._lock = threading.RLock()
        self._ids = itertools.count(1)
        self._seq = 0
        self._offsets: collections.deque = collections.deque(maxlen=32)  # (rtt_s, offset_s)
        self._last_feed = 0.0
        self._lost: BridgeLostError | None = None
        self._held_kpa: dict[str, float] = {}
        """What the bridge applied at the last set (the exclusive groups are checked on the
        pressures after the next one: a set leaves the channels it does not name alone)."""
        self._hb_thread: threading.Thread | None = None
        self._hb_stop = threading.Event()

    @property
    def endpoint(self) -> str:
        return self._link.endpoint

    @property
    def lost(self) -> BridgeLostError | None:
        """The error that ended the session (heartbeat or request), or None while it lives."""
        return self._lost

    # -- lifecycle ------------------------------------------------------------------------------

    def connect(self) -> BridgeInfo:
        """Open the link, say hello, check protocol and channels, start heartbeats."""
        self._stop_heartbeats()
        with self._lock:
            self._lost = None
            self.info = None
            self._offsets.clear()
            self._link.open()
            reply, _ = self._call_locked("hello")
            if reply.get("protocol") != wire.PROTOCOL_VERSION:
                raise RigError(f"bridge at {self.endpoint} speaks protocol "
                               f"{reply.get('protocol')}, this host speaks "
                               f"{wire.PROTOCOL_VERSION}")
            channels = tuple(reply.get("channels", ()))
            missing = [ch for ch in self.rig_limits.channels if ch not in channels]
            if missing:
                raise RigError(f"bridge at {self.endpoint} has no channel(s) {missing} "
                               f"(it has {list(channels)})")
            if self.expected_cal_id and reply.get("cal_id") != self.expected_cal_id:
                raise RigError(f"bridge at {self.endpoint} runs calibration "
                               f"{reply.get('cal_id')!r}, the rig file expects "
                               f"{self.expected_cal_id!r}")
            self.info = BridgeInfo(
                endpoint=self.endpoint, bridge=reply["bridge"], protocol=reply["protocol"],
                backend=reply["backend"], boot_id=reply["boot"], channels=channels,
                limits_kpa=dict(reply["limits_kpa"]), volts_max=dict(reply["volts_max"]),
                slew_kpa_s=dict(reply.get("slew_kpa_s", {})), cal_id=reply["cal_id"],
                heartbeat_timeout_s=float(reply["heartbeat_timeout_s"]),
                max_message_bytes=int(reply["max_message_bytes"]))
            self.limits = self.rig_limits.tightened(self.info.limits_kpa)
            self._seq = int(reply.get("last_seq", 0))
        self._hb_stop.clear()
        self._hb_thread = threading.Thread(target=self._heartbeat_loop, daemon=True,
                                           name=f"br2lab-heartbeat {self.endpoint}")
        self._hb_thread.start()
        return self.info

    def probe(self) -> tuple[dict, dict]:
        """The bridge's ``hello`` and ``status`` replies, on the link opened for them and closed
        after: a monitor's look (``br2lab doctor``) that arms, vents, clears and feeds nothing,
        so a host driving a run is not disturbed (PROTOCOL.md section 5). Not while connected."""
        with self._lock:
            if self.info is not None:
                raise RigError(f"regulator at {self.endpoint} is connected: probe before "
                               "connect() or after close()")
            self._link.open()
            try:
                hello, _ = self._call_locked("hello")
                status, _ = self._call_locked("status")
            finally:
                self._link.close()
        return hello, status

    def close(self, vent: bool = True) -> None:
        """Stop heartbeats, vent (unless told not to, best effort), close the link."""
        self._stop_heartbeats()
        with self._lock:
            if vent and self.info is not None and self._lost is None:
                try:
                    self._call_locked("vent")
                except RigError:
                    pass
            self._link.close()
            self.info = None

    def __enter__(self):
        self.connect()
        return self

    def __exit__(self, *exc):
        self.close()

    # -- operations -------------------------------------------------------------------------------

    def arm(self) -> RegulatorStatus:
        self._call("arm")
        return self.status()

    def set(self, setpoints_kpa: Mapping[str, float], *, ttl_s: float | None = None) -> Applied:
        """Send setpoints (kPa per channel; unnamed channels keep theirs); returns what the
        bridge applied. LimitError before sending; BridgeError if the bridge refuses."""
        kpa = self.limits.check(setpoints_kpa, self._held_kpa)
        ttl = self.ttl_s if ttl_s is None else float(ttl_s)
        if not ttl > 0:
            raise ValueError(f"ttl_s must be > 0, got {ttl_s}")
        with self._lock:
            self._require_session()
            self._seq += 1
            seq = self._seq
            deadline_ms = (time.monotonic() + self._offset_s() + ttl) * 1000.0
            reply, (t0, t1) = self._call_locked("set", seq=seq, kpa=kpa, ttl_ms=ttl * 1000.0,
                                                deadline_ms=round(deadline_ms, 3))
        self._held_kpa = dict(reply["applied_kpa"])
        return Applied(seq=reply["seq"], target_kpa=dict(reply["target_kpa"]),
                       applied_kpa=dict(reply["applied_kpa"]), volts=dict(reply["volts"]),
                       t_bridge_s=reply["t_ms"] / 1000.0, t_host_s=t1, rtt_s=t1 - t0,
                       duplicate=bool(reply.get("duplicate", False)))

    def read(self) -> PressureReading:
        s = self.status()
        return PressureReading(kpa=s.measured_kpa, commanded_kpa=s.applied_kpa,
                               t_bridge_s=s.t_bridge_s, t_host_s=s.t_host_s,
                               supply_kpa=s.supply_kpa)

    def heartbeat(self) -> None:
        self._call("heartbeat")

    def vent(self) -> RegulatorStatus:
        self._call("vent")
        return self.status()

    def estop(self, reason: str = "") -> RegulatorStatus:
        """Vent every channel and latch ESTOP. On ZeroMQ it uses a socket of its own, so it
        does not wait behind a request that is timing out; it needs no session (a bridge that
        restarted or was never connected is e-stopped all the same). Raises BridgeLostError
        only when the bridge cannot be reached, and BridgeError if it refused."""
        reason = (reason or "emergency stop from host")[: wire.MAX_REASON_CHARS]
        reply = self._send_estop(reason)
        if not reply.get("ok") and reply.get("error") in ESTOP_RETRY_BARE:
            # a bridge that could not read the reason (one of an older release may refuse what
            # this one sends): the e-stop goes again without it
            reply = self._send_estop(None)
        t1 = time.monotonic()
        if not reply.get("ok"):
            raise _refusal("estop", reply)
        # the status after it only if no other request holds the link (the e-stop's reply
        # never waits behind a set that is timing out)
        if self.info is not None and self._lost is None and self._lock.acquire(blocking=False):
            try:
                return self.status()
            except RigError:
                pass
            finally:
                self._lock.release()
        return RegulatorStatus(
            state=str(reply.get("state", "FAULT")), armed=bool(reply.get("armed", False)),
            applied_kpa={}, target_kpa={}, measured_kpa={}, volts={},
            faults=(Fault("ESTOP", reason, float(reply.get("t_ms", 0.0)) / 1000.0),),
            heartbeat_age_s=None, last_seq=0, t_bridge_s=float(reply.get("t_ms", 0.0)) / 1000.0,
            t_host_s=t1, link_ok=self._lost is None)

    def _send_estop(self, reason: str | None) -> dict:
        request = wire.request("estop", id=f"estop-{next(self._ids)}", reason=reason)
        fresh = getattr(self._link, "exchange_fresh", None)
        if fresh is not None:
            return fresh(request)
        with self._lock:
            self._link.open()
            return self._link.exchange(request)

    def clear_fault(self) -> RegulatorStatus:
        self._call("clear")
        return self.status()

    def status(self) -> RegulatorStatus:
        reply, (_, t1) = self._call("status")
        self._held_kpa = dict(reply.get("applied_kpa") or {})
        faults = tuple(Fault(f.get("code", "?"), f.get("message", ""),
                             float(f.get("t_ms", 0.0)) / 1000.0) for f in reply.get("faults", []))
        return RegulatorStatus(
            state=reply["state"], armed=bool(reply["armed"]),
            applied_kpa=dict(reply.get("applied_kpa", {})),
            target_kpa=dict(reply.get("target_kpa", {})),
            measured_kpa=dict(reply.get("measured_kpa") or {}), volts=dict(reply.get("volts", {})),
            faults=faults, heartbeat_age_s=reply.get("heartbeat_age_s"),
            last_seq=int(reply.get("last_seq", 0)), t_bridge_s=reply["t_ms"] / 1000.0,
            t_host_s=t1, link_ok=self._lost is None,
            vent_pending=bool(reply.get("vent_pending", False)),
            supply_kpa=None if reply.get("supply_kpa") is None else float(reply["supply_kpa"]))

    def bridge_time_s(self) -> float:
        """The host's estimate of the bridge's monotonic clock now."""
        return time.monotonic() + self._offset_s()

    # -- internals ----------------------------------------------------------------------------

    def _require_session(self) -> None:
        if self._lost is not None:
            # same type as the loss (a restart stays a BridgeRestartedError), whichever thread
            # (a heartbeat or a request) noticed it first
            raise type(self._lost)(f"{self._lost} (the session is over: call connect() again)")
        if self.info is None:
            raise RigError(f"regulator at {self.endpoint} is not connected: call connect()")

    def _call(self, op: str, **fields):
        with self._lock:
            self._require_session()
            return self._call_locked(op, **fields)

    def _call_locked(self, op: str, **fields):
        request = wire.request(op, id=next(self._ids), **fields)
        t0 = time.monotonic()
        try:
            reply = self._link.exchange(request)
        except BridgeLostError as exc:
            if self.info is not None:
                self._lost = exc
            raise
        t1 = time.monotonic()
        self._check_reply(reply, t0, t1)
        if op in wire.WATCHDOG_OPS:
            self._last_feed = t1
        return reply, (t0, t1)

    def _check_reply(self, reply: dict, t0: float, t1: float) -> None:
        t_ms = reply.get("t_ms")
        if isinstance(t_ms, (int, float)):
            self._offsets.append((t1 - t0, t_ms / 1000.0 - (t0 + t1) / 2.0))
        if self.info is not None and reply.get("boot") not in (None, self.info.boot_id):
            err = BridgeRestartedError(
                f"bridge at {self.endpoint} restarted (boot {self.info.boot_id} -> "
                f"{reply.get('boot')}): it is vented and disarmed; connect() again")
            self._lost = err
            raise err
        if not reply.get("ok"):
            raise _refusal(reply.get("op"), reply)

    def _offset_s(self) -> float:
        if not self._offsets:
            return 0.0
        return min(self._offsets)[1]

    def _heartbeat_loop(self) -> None:
        while not self._hb_stop.wait(self.heartbeat_interval_s / 2):
            if time.monotonic() - self._last_feed < self.heartbeat_interval_s * 0.75:
                continue
            try:
                self._call("heartbeat")
            except BridgeLostError:
                return
            except RigError:
                continue  # e.g. a refused heartbeat; the next try decides

    def _stop_heartbeats(self) -> None:
        self._hb_stop.set()
        thread, self._hb_thread = self._hb_thread, None
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout=5.0)


def _refusal(op, reply: dict) -> BridgeError:
    code = str(reply.get("error", "?"))
    cls = VentFailedError if code == wire.ErrorCode.BACKEND and op in VENT_OPS else BridgeError
    return cls(code, str(reply.get("message", "")), reply)


# -- the three regulators ---------------------------------------------------------------------

class ZmqRegulator(BridgeClient):
    """The bridge over ZeroMQ (``tcp://host:5555``), Lazy Pirate on a DEALER socket; with
    ``curve`` (``br2bridge.curve.ClientKeys``) an authenticated, encrypted CURVE link."""

    def __init__(self, endpoint: str, *, limits: ChannelLimits | None = None,
                 request_timeout_s: float = _LINK.request_timeout_s, retries: int = _LINK.retries,
                 heartbeat_interval_s: float = _LINK.heartbeat_interval_s,
                 ttl_s: float = _LINK.ttl_s,
                 expected_cal_id: str | None = None, context=None,
                 curve: ClientKeys | None = None):
        _check_link_params(request_timeout_s, retries)
        super().__init__(_ZmqLink(endpoint, request_timeout_s, retries, context, curve),
                         limits=limits,
                         heartbeat_interval_s=heartbeat_interval_s, ttl_s=ttl_s,
                         expected_cal_id=expected_cal_id)


class SerialRegulator(BridgeClient):
    """The bridge over a serial line (device path or pyserial URL), the line encoding."""

    def __init__(self, port: str, *, baud: int = _LINK.baud, limits: ChannelLimits | None = None,
                 request_timeout_s: float = _LINK.request_timeout_s, retries: int = _LINK.retries,
                 heartbeat_interval_s: float = _LINK.heartbeat_interval_s,
                 ttl_s: float = _LINK.ttl_s,
                 expected_cal_id: str | None = None):
        _check_link_params(request_timeout_s, retries)
        super().__init__(_SerialLink(port, baud, request_timeout_s, retries), limits=limits,
                         heartbeat_interval_s=heartbeat_interval_s, ttl_s=ttl_s,
                         expected_cal_id=expected_cal_id)


def _check_link_params(request_timeout_s: float, retries: int) -> None:
    if not 0.005 <= request_timeout_s <= 10:
        raise ValueError(f"request_timeout_s must be in [0.005, 10] s, got {request_timeout_s}")
    if not (isinstance(retries, int) and 0 <= retries <= 20):
        raise ValueError(f"retries must be an integer in [0, 20], got {retries!r}")


class SimRegulator(BridgeClient):
    """The simulated rig: the bridge's own core and SimBackend (the ITV0050 twin) in-process.

    ``limits`` per channel (default: the arm's limits); ``calibration`` maps channel -> bridge
    calibration spec (default nominal). ``twin`` is the rig file's ``[sim]`` table (a
    ``SimSpec``: time constant, hysteresis, noise, static error, seed, watchdog); keyword
    arguments named as its fields change those fields (``SimRegulator(noise_kpa=0.0)``).
    ``backend`` and ``core`` are exposed for tests; ``inject`` schedules the faults a lab
    brings (``SIM_FAULTS``).
    """

    def __init__(self, *, twin: SimSpec | None = None, limits: ChannelLimits | None = None,
                 calibration: Mapping[str, object] | None = None,
                 slew_kpa_s: Mapping[str, float] | None = None,
                 heartbeat_interval_s: float = _LINK.heartbeat_interval_s,
                 ttl_s: float = _LINK.ttl_s, expected_cal_id: str | None = None,
                 log_path: str | None = None, **twin_fields):
        from br2bridge.backends import SimBackend
        from br2bridge.calibration import load_calibration
        from br2bridge.core import BridgeConfig, BridgeCore, ChannelConfig, SetpointLog
        from br2bridge.transports import InProcessServer

        twin = (twin or SimSpec()).model_copy(update=twin_fields) if twin_fields else \
            (twin or SimSpec())
        limits = limits or ChannelLimits()
        calibration = dict(calibration or {})
        slew = dict(slew_kpa_s or {})
        channels = [ChannelConfig(name, limit, load_calibration(calibration.get(name)),
                                  slew_kpa_s=slew.get(name) or None)
                    for name, limit in limits.limits_kpa.items()]
        config = BridgeConfig(channels, twin.heartbeat_timeout_s)
        self.twin = twin
        self.backend = SimBackend([c.name for c in channels],
                                  {c.name: c.volts_max for c in channels}, tau_s=twin.tau_s,
                                  hysteresis_kpa=twin.hysteresis_kpa, noise_kpa=twin.noise_kpa,
                                  accuracy_fs=twin.accuracy_fs, seed=twin.seed,
                                  supply_kpa=twin.supply_kpa)
        self._log_path = log_path
        self.core = BridgeCore(config, self.backend, log=SetpointLog(log_path))
        self.server = InProcessServer(self.core)
        self.server.start()  # boots vented, as the bridge process does before it listens
        self.server.pause()  # the ticker (watchdog, ramps) runs while a host is connected
        self._reboots: list[float] = []                   # when the bridge restarts (monotonic)
        super().__init__(_InProcessLink(self.server, before=self._due_reboots), limits=limits,
                         heartbeat_interval_s=heartbeat_interval_s, ttl_s=ttl_s,
                         expected_cal_id=expected_cal_id)

    def connect(self) -> BridgeInfo:
        if not self.core.started:
            raise RigError("this simulated rig was shut down; make a new one")
        self.server.start()
        return super().connect()

    def close(self, vent: bool = True) -> None:
        """Close the session (venting unless told not to) and stop the in-process ticker."""
        super().close(vent=vent)
        self.server.pause()

    def shutdown(self) -> None:
        """Close and stop the in-process bridge (it vents, as the process does on exit)."""
        self.close()
        self.server.stop()

    def inject(self, kind: str, *, after_s: float = 0.0, duration_s: float = 1.0,
               channel: str | None = None, kpa: float = 0.0) -> None:
        """Schedule a fault ``after_s`` from now (``SIM_FAULTS``): ``supply_drop`` (the supply
        at ``kpa`` for ``duration_s``), ``stuck_channel`` (``channel`` stops following for
        ``duration_s``), ``bridge_reboot`` (a new bridge process: vented, disarmed, a new boot
        id), ``link_stall`` (no message crosses for ``duration_s``)."""
        if kind not in SIM_FAULTS:
            raise ValueError(f"kind: {kind!r} is not a simulated fault (one of "
                             f"{', '.join(SIM_FAULTS)})")
        if not (after_s >= 0 and duration_s > 0):
            raise ValueError(f"after_s must be >= 0 and duration_s > 0, got {after_s}, "
                             f"{duration_s}")
        start = time.monotonic() + after_s
        if kind == "supply_drop":
            self.backend.drop_supply(start, duration_s, kpa)
        elif kind == "stuck_channel":
            self.backend.stick(channel, start, duration_s)
        elif kind == "bridge_reboot":
            self._reboots.append(start)
        else:
            self._link.stall(start, duration_s)

    def _due_reboots(self) -> None:
        """Restart the in-process bridge if a reboot fell due: the old core shuts down (vents),
        a new one boots with a new boot id and sequence 0, as after a power cycle."""
        now = time.monotonic()
        if not any(t <= now for t in self._reboots):
            return
        from br2bridge.core import BridgeCore, SetpointLog

        self._reboots = [t for t in self._reboots if t > now]
        with self.server.lock:
            old = self.core
            old.shutdown("reboot")
            self.core = BridgeCore(old.config, self.backend, log=SetpointLog(self._log_path))
            self.core.start()
            self.server.core = self.core
