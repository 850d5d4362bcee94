"""How requests reach the core: ZeroMQ (ROUTER + PUB), a serial line, or in-process.

Each loop is single-threaded around the core: it waits for input at most ``tick_s`` (5 ms),
handles what arrived, then ticks the core's watchdog, so the vent after host silence is late by
at most one tick plus one request's handling. pyzmq / pyserial are imported only by the loop
that needs them.
"""

from __future__ import annotations

import threading
import time

from .protocol import (
    MAX_MESSAGE_BYTES,
    TELEMETRY_TOPIC,
    ErrorCode,
    encode_json,
    encode_reply_line,
    fit_reply,
)

SERIAL_WRITE_TIMEOUT_S = 0.05
"""A reply write that cannot complete within this (the peer stopped reading, flow control
stuck) is abandoned: the port is closed and reopened later, and the watchdog keeps ticking
meanwhile. So a blocked write delays a vent by at most 50 ms (a 1 s timeout delayed it 1 s)."""

HARD_MAX_MESSAGE_BYTES = 64 * 1024
"""ZMQ_MAXMSGSIZE: a peer sending more than this is disconnected by libzmq (no reply); between
MAX_MESSAGE_BYTES and this, the bridge replies OVERSIZE."""


class ZmqServer:
    """ROUTER for commands (DEALER or REQ peers), optional PUB for status telemetry; with
    ``curve`` (a ``curve.CurveServer``) both are CURVE servers letting in the allowed hosts."""

    def __init__(self, core, endpoint: str, pub_endpoint: str = None, *, tick_s: float = 0.005,
                 telemetry_hz: float = 20.0, context=None, curve=None):
        import zmq
        self.zmq = zmq
        self.core = core
        self.tick_s = tick_s
        self.telemetry_period = 1.0 / telemetry_hz if telemetry_hz > 0 else None
        self.ctx = context or zmq.Context.instance()
        self.curve = curve
        self.router = self.ctx.socket(zmq.ROUTER)
        self.monitor = None
        if curve is not None:
            curve.start(self.ctx)         # the ZAP handler, before the ROUTER binds
            curve.secure(self.router)
            self.monitor = curve.watch(self.router)
        self.router.setsockopt(zmq.LINGER, 0)
        self.router.setsockopt(zmq.MAXMSGSIZE, HARD_MAX_MESSAGE_BYTES)
        self.router.setsockopt(zmq.SNDHWM, 1000)
        self.router.bind(endpoint)
        self.endpoint = self.router.getsockopt_string(zmq.LAST_ENDPOINT)
        self.pub = None
        self.pub_endpoint = None
        if pub_endpoint:
            self.pub = self.ctx.socket(zmq.PUB)
            if curve is not None:
                curve.secure(self.pub)
            self.pub.setsockopt(zmq.LINGER, 0)
            self.pub.setsockopt(zmq.SNDHWM, 100)
            self.pub.bind(pub_endpoint)
            self.pub_endpoint = self.pub.getsockopt_string(zmq.LAST_ENDPOINT)

    def _handle(self, frames) -> None:
        zmq = self.zmq
        identity = frames[0]
        if len(frames) == 2:
            envelope, payload = [identity], frames[1]
        elif len(frames) == 3 and frames[1] == b"":
            envelope, payload = [identity, b""], frames[2]
        else:
            reply = self.core._error(None, None, ErrorCode.MALFORMED, "expected exactly one "
                                     "payload frame, got %d" % (len(frames) - 1),
                                     self.core.clock())
            envelope, payload = [identity], None
            out = encode_json(reply)
        if payload is not None:
            if len(payload) > MAX_MESSAGE_BYTES:
                out = encode_json(self.core.oversize_reply(len(payload)))
            else:
                out = self.core.handle_json(payload)
        try:
            self.router.send_multipart(envelope + [out], zmq.NOBLOCK)
        except zmq.Again:
            pass  # the peer is not reading; its reply is dropped, as a lost packet would be

    def publish(self) -> None:
        if self.pub is None:
            return
        status = self.core.handle({"v": 1, "op": "status"})
        try:
            self.pub.send(TELEMETRY_TOPIC + fit_reply(status), self.zmq.NOBLOCK)
        except self.zmq.Again:
            pass

    def serve(self, stop: threading.Event) -> None:
        zmq = self.zmq
        poller = zmq.Poller()
        poller.register(self.router, zmq.POLLIN)
        monitor = self.monitor
        if monitor is not None:
            poller.register(monitor, zmq.POLLIN)
        next_pub = time.monotonic()
        timeout_ms = max(1, int(self.tick_s * 1000))
        while not stop.is_set():
            ready = dict(poller.poll(timeout_ms))
            if monitor is not None and monitor in ready:
                self.curve.read()
            if self.router in ready:
                for _ in range(64):  # drain, but keep ticking under a flood
                    try:
                        frames = self.router.recv_multipart(zmq.NOBLOCK)
                    except zmq.Again:
                        break
                    self._handle(frames)
            changed = self.core.tick()
            now = time.monotonic()
            if self.telemetry_period is not None and (changed or now >= next_pub):
                self.publish()
                next_pub = now + self.telemetry_period

    def close(self) -> None:
        if self.curve is not None:
            self.curve.close()
        self.router.close(0)
        if self.pub is not None:
            self.pub.close(0)


class SerialServer:
    """The line protocol on a serial port (pyserial URL or device path)."""

    def __init__(self, core, port: str, baud: int = 115200, *, tick_s: float = 0.005,
                 reopen_s: float = 0.5):
        import serial
        self.serial = serial
        self.core = core
        self.port = port
        self.baud = baud
        self.tick_s = tick_s
        self.reopen_s = reopen_s
        self.ser = None
        self.lines_handled = 0
        self._open()

    def _open(self) -> None:
        self.ser = self.serial.serial_for_url(self.port, baudrate=self.baud, timeout=self.tick_s,
                                              write_timeout=SERIAL_WRITE_TIMEOUT_S)
        self.ser.reset_input_buffer()

    def _reply(self, data: bytes) -> None:
        self.ser.write(data)
        self.lines_handled += 1

    def serve(self, stop: threading.Event) -> None:
        serial = self.serial
        buf = bytearray()
        discarding = False
        while not stop.is_set():
            if self.ser is None:
                self.core.tick()
                time.sleep(self.tick_s)
                if time.monotonic() >= self._retry_at:
                    try:
                        self._open()
                        buf.clear()
                        discarding = False
                    except (serial.SerialException, OSError):
                        self._retry_at = time.monotonic() + self.reopen_s
                continue
            try:
                data = self.ser.read(max(1, self.ser.in_waiting))
                for byte in data:
                    if byte in (10, 13):  # LF or CR ends a line; empty lines are ignored
                        if discarding:
                            self._reply(encode_reply_line(
                                self.core.oversize_reply(MAX_MESSAGE_BYTES + 1)))
                            discarding = False
                        elif buf:
                            self._reply(self.core.handle_line(bytes(buf)))
                        buf.clear()
                    elif not discarding:
                        buf.append(byte)
                        if len(buf) > MAX_MESSAGE_BYTES:
                            buf.clear()
                            discarding = True
            except (serial.SerialException, OSError):
                # cable pulled / peer closed: keep the watchdog running, try to reopen
                try:
                    self.ser.close()
                except Exception:
                    pass
                self.ser = None
                self._retry_at = time.monotonic() + self.reopen_s
            self.core.tick()

    def close(self) -> None:
        if self.ser is not None:
            self.ser.close()
            self.ser = None


class InProcessServer:
    """The core behind a lock with its own ticker thread: the bridge without a socket.

    The host's ``SimRegulator`` talks to it in encoded JSON bytes, exactly what would cross a
    ZeroMQ socket, so everything but the socket is the code the bridge process runs.
    """

    def __init__(self, core, *, tick_s: float = 0.005):
        self.core = core
        self.tick_s = tick_s
        self.lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = None

    def start(self) -> None:
        """Boot the core (vented) if not yet booted, and run the ticker; idempotent."""
        with self.lock:
            if not self.core.started:
                self.core.start()
        if self._thread is not None and self._thread.is_alive():
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="br2bridge-inproc", daemon=True)
        self._thread.start()

    def pause(self) -> None:
        """Stop the ticker thread, keeping the core as it is (``start`` resumes it)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        self._thread = None

    def _run(self) -> None:
        while not self._stop.wait(self.tick_s):
            with self.lock:
                self.core.tick()

    def request_json(self, data: bytes) -> bytes:
        if len(data) > MAX_MESSAGE_BYTES:
            with self.lock:
                return encode_json(self.core.oversize_reply(len(data)))
        with self.lock:
            return self.core.handle_json(data)

    def stop(self) -> None:
        """Stop the ticker and shut the core down (vented), as the bridge process exits."""
        self.pause()
        with self.lock:
            if self.core.started:
                self.core.shutdown("exit")
                self.core.started = False
