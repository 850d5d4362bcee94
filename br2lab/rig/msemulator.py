"""A MicroScribe-3D emulator on a pseudo-terminal, speaking the HCI protocol of ``hci.py``.

The twin of the real digitizer for tests and for developing without one: it holds joint angles
(set them with ``set_joints`` or ``set_tip_path``), answers the configuration queries with its
DH parameters and counts per revolution, streams on *respond to motion*, and only echoes
``IMMC`` at its own baud rate (read from the pty's termios, which the host's pyserial sets), so
the driver's auto-baud is exercised. ``unplug()`` closes the device end: the host sees what a
pulled cable does.

    python -m br2lab.rig.msemulator            # prints the pty path to point a driver at
"""

from __future__ import annotations

import math
import os
import select
import termios
import threading
import time
from collections.abc import Sequence

from br2lab.rig import hci

TERMIOS_BAUD = {getattr(termios, f"B{b}"): b for b in (9600, 19200, 38400, 57600, 115200)}

DEFAULT_DH = hci.DHParams(
    alpha_rad=(0.0, -math.pi / 2, 0.0, -math.pi / 2, math.pi / 2, -math.pi / 2),
    a_m=(0.0, 0.0, 0.2794, 0.0, 0.0, 0.0),            # upper arm 11 in
    d_m=(0.2108, 0.0, 0.0, 0.3239, 0.0, 0.1334),     # base 8.3 in, forearm 12.75 in, stylus 5.25 in
)
"""Plausible MicroScribe-3D-like geometry (not a real unit's calibration)."""

DEFAULT_COUNTS_PER_REV = (3600, 3600, 3600, 2400, 2400, 2400)


class MicroScribeEmulator:
    """One emulated arm on a fresh pty; ``port`` is the path a driver opens."""

    def __init__(self, *, dh: hci.DHParams = DEFAULT_DH,
                 counts_per_rev: Sequence[int] = DEFAULT_COUNTS_PER_REV, baud: int | None = 38400,
                 model: str = "DX", serial_number: str = "EMU-0001", comment: str = "Standard",
                 firmware: str = "MSCR1-1 (br2lab emulator)", joints_rad: Sequence[float] = (
                     0.0, 0.3, -0.6, 0.0, 0.5)):
        self.dh = dh
        self.counts_per_rev = tuple(counts_per_rev)
        self.baud = baud
        self.strings = {hci.GET_PRODUCT_NAME: b"MicroScribe-3D", hci.GET_PRODUCT_ID: hci.PRODUCT_ID,
                        hci.GET_MODEL: model.encode(), hci.GET_SERIAL: serial_number.encode(),
                        hci.GET_COMMENT: comment.encode(), hci.GET_PARAM_FORMAT: b"Format DH0.5",
                        hci.GET_VERSION: firmware.encode()}
        self._lock = threading.Lock()
        self._joints = tuple(float(x) for x in joints_rad)
        self._path = None
        self.buttons = 0
        self.master, self._slave = os.openpty()
        self.port = os.ttyname(self._slave)
        self._t0 = time.monotonic()
        self._stop = threading.Event()
        self._motion: tuple[float, int] | None = None  # (period s, command)
        self._next_motion = 0.0
        self.commands: list[int] = []
        self.sessions = 0
        self.muted = False   # True: the device hears nothing and says nothing (a hung unit)
        self._thread = threading.Thread(target=self._run, daemon=True, name="msemulator")
        self._thread.start()

    # -- the arm ------------------------------------------------------------------------------

    def set_joints(self, joints_rad: Sequence[float]) -> None:
        with self._lock:
            self._joints = tuple(float(x) for x in joints_rad)
            self._path = None

    def set_joint_path(self, fn) -> None:
        """Joints as a function of time since now (for streaming tests)."""
        with self._lock:
            self._path = (time.monotonic(), fn)

    def joints(self) -> tuple[float, ...]:
        with self._lock:
            if self._path is not None:
                t0, fn = self._path
                return tuple(fn(time.monotonic() - t0))
            return self._joints

    def true_tip_m(self) -> tuple[float, float, float]:
        """The tip the emulated arm is at (the same chain the driver uses)."""
        return hci.tip_position(self.dh, self.joints())

    # -- the device ---------------------------------------------------------------------------

    def _baud_ok(self) -> bool:
        if self.baud is None:
            return True
        try:
            speed = termios.tcgetattr(self.master)[5]
        except termios.error:
            return False
        return TERMIOS_BAUD.get(speed) == self.baud

    def _write(self, data: bytes) -> None:
        if self.muted:
            return
        try:
            os.write(self.master, data)
        except OSError:
            self._stop.set()

    def _packet(self, cmd: int) -> bytes:
        counts = hci.radians_to_counts(self.joints(), self.counts_per_rev)
        ticks = int((time.monotonic() - self._t0) / hci.TICK_S)
        return hci.encode_packet(cmd, self.buttons, ticks, list(counts) + [0, 0])

    def _run(self) -> None:
        mode = "autobaud"
        text = b""
        pending = b""     # a configuration command waiting for its argument bytes
        while not self._stop.is_set():
            timeout = 0.05
            if self._motion is not None:
                timeout = max(0.0, min(timeout, self._next_motion - time.monotonic()))
            try:
                ready, _, _ = select.select([self.master], [], [], timeout)
            except (OSError, ValueError):
                return
            if self._motion is not None and time.monotonic() >= self._next_motion:
                period, cmd = self._motion
                self._write(self._packet(cmd))
                self._next_motion += period
                if self._next_motion < time.monotonic():
                    self._next_motion = time.monotonic() + period
            if not ready:
                continue
            try:
                data = os.read(self.master, 256)
            except OSError:
                return  # no host on the other end any more (or unplugged)
            if self.muted:
                continue
            for byte in data:
                if mode in ("autobaud", "sync"):
                    text = (text + bytes((byte,)))[-8:]
                    if text.endswith(hci.AUTOBAUD) and self._baud_ok():
                        self._write(hci.AUTOBAUD)
                        mode, text = "sync", b""
                    elif mode == "sync" and text.endswith(hci.BEGIN):
                        self._write(hci.PRODUCT_ID + b"\0")
                        mode, text = "session", b""
                        self.sessions += 1
                    continue
                if pending:
                    pending += bytes((byte,))
                    need = hci.CONFIG_ARG_BYTES[pending[0]]
                    if len(pending) == need + 1:
                        self._config(pending[0], pending[1:])
                        pending = b""
                    continue
                cmd = byte | hci.PACKET_MARKER
                self.commands.append(cmd)
                self._motion = None   # any new command ends motion mode
                if cmd & hci.CONFIG_FLAG:
                    if cmd == hci.END_SESSION:
                        self._write(bytes((hci.END_SESSION,)))
                        mode, text = "autobaud", b""
                    elif cmd in hci.CONFIG_ARG_BYTES:
                        pending = bytes((cmd,))
                    else:
                        self._config(cmd, b"")
                else:
                    self._write(self._packet(cmd))

    def _config(self, cmd: int, args: bytes) -> None:
        if cmd == hci.GET_PARAMS:
            self._write(hci.encode_dh(self.dh))
        elif cmd == hci.GET_EXT_PARAMS:
            if self.dh.beta_rad is not None:
                self._write(hci.encode_beta(self.dh.beta_rad))
            # else: no answer (the manual: an hci timeout)
        elif cmd == hci.GET_MAXES:
            self._write(hci.encode_maxes(self.counts_per_rev))
        elif cmd in self.strings:
            self._write(bytes((cmd,)) + self.strings[cmd] + b"\0")
        elif cmd in (hci.HOME, hci.GET_HOME_REF, hci.SET_BAUD):
            self._write(bytes((cmd,)))
        elif cmd == hci.INSERT_MARKER:
            self._write(bytes((cmd,)) + args[:1])
        elif cmd == hci.RESPOND_TO_MOTION:
            delay_ticks, response = hci.parse_motion_args(args)
            self._write(bytes((cmd,)))
            period = max(delay_ticks, 1) * 1e-3
            self._motion = (period, response & ~hci.CONFIG_FLAG)
            self._next_motion = time.monotonic() + period

    def unplug(self) -> None:
        """Close the device end of the pty, as a pulled cable (the host's reads fail)."""
        self._stop.set()
        self._thread.join(timeout=1.0)
        for fd in (self.master,):
            try:
                os.close(fd)
            except OSError:
                pass
        self.master = -1

    def close(self) -> None:
        if self.master != -1:
            self.unplug()
        try:
            os.close(self._slave)
        except OSError:
            pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def main() -> None:
    emu = MicroScribeEmulator()
    print(f"MicroScribe emulator on {emu.port} (baud {emu.baud}); Ctrl-C to stop", flush=True)
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        emu.close()


if __name__ == "__main__":
    main()
