"""Digitizers: where the tip went. A small protocol, three implementations.

* ``SimDigitizer``: the simulated arm's tip. It reads the pressures the regulators actually
  reached (``regulator.read()``: on the sim rig the ITV0050 twin's output, lag, hysteresis and
  static error included), puts them through the rod model with a *true* tip load that may
  differ from the one the planner assumed, and adds a constant offset and Gaussian noise: the
  sim-to-real gap, rehearsable.
* ``MicroScribeDigitizer``: the MicroScribe-3D over its HCI serial protocol (``hci.py``) with
  pyserial: the SDK's sign-on (which also recovers a session a crashed host left open),
  DH parameters and counts per revolution read from the device, and from the joint angles the
  tip of the stylus it wears (point, ball or custom). ``stream`` uses the device's *respond to
  motion* mode.
* ``ManualDigitizer``: readings typed by the operator (a ruler, a camera, another tracker).

Samples are in the arm's base frame when a registration is given (``frame = "base"``), else
in the digitizer's own frame (``frame = "digitizer"``): the executor should refuse to score
unregistered samples.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from br2lab.physics.model import play
from br2lab.rig import hci
from br2lab.rig.registration import RigidTransform

__all__ = ["Digitizer", "DigitizerDisconnected", "DigitizerError", "DigitizerInfo",
           "ManualDigitizer", "MicroScribeDigitizer", "SimDigitizer", "TipSample"]


DIGITIZER_FAULTS = ("silent", "garbage")
"""The faults the simulated digitizer takes (``SimDigitizer.inject``)."""

GARBAGE_M = 5.0
"""A garbage reading lies anywhere within this many metres of the base, per axis."""


class DigitizerError(RuntimeError):
    """A digitizer that answered wrongly (bad packet, wrong product, protocol breach)."""

    suspends = "digitizer"
    """The suspender watch it trips (the executor asks the error, not the rig's classes)."""


class DigitizerDisconnected(DigitizerError):
    """The digitizer is gone: port closed / unplugged, or no answer within the timeout."""


@dataclass(frozen=True)
class TipSample:
    """One tip position with the host's monotonic time of receipt."""

    tip_m: tuple[float, float, float]
    t_host_s: float
    seq: int
    frame: str                                  # "base" or "digitizer"
    source: str
    t_device_s: float | None = None             # device clock, unwrapped (MicroScribe)
    joints_rad: tuple[float, ...] | None = None
    buttons: int = 0
    pressures_kpa: dict[str, float] | None = None  # sim: the reached pressures used


@dataclass(frozen=True)
class DigitizerInfo:
    """What ``connect()`` learnt about the device."""

    kind: str
    model: str
    serial: str = ""
    firmware: str = ""
    details: dict = field(default_factory=dict)


@runtime_checkable
class Digitizer(Protocol):
    """A source of tip samples."""

    def connect(self) -> DigitizerInfo: ...
    def read(self) -> TipSample: ...
    def stream(self, rate_hz: float, *, count: int | None = None,
               duration_s: float | None = None) -> Iterator[TipSample]: ...
    def close(self) -> None: ...


def _check_stream_args(rate_hz: float, count: int | None, duration_s: float | None) -> None:
    if not (isinstance(rate_hz, (int, float)) and 0 < rate_hz <= 1000):
        raise ValueError(f"rate_hz must be in (0, 1000], got {rate_hz!r}")
    if count is None and duration_s is None:
        raise ValueError("stream needs count or duration_s (an endless stream is a bug)")
    if count is not None and count < 1:
        raise ValueError(f"count must be >= 1, got {count}")


def _paced(read: Callable[[], TipSample], rate_hz: float, count: int | None,
           duration_s: float | None) -> Iterator[TipSample]:
    period = 1.0 / rate_hz
    start = time.monotonic()
    n = 0
    while (count is None or n < count) and (duration_s is None
                                            or time.monotonic() - start < duration_s):
        due = start + n * period
        delay = due - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        yield read()
        n += 1


# -- sim ---------------------------------------------------------------------------------------

def _check_load(load_g: float, name: str) -> float:
    from br2lab.physics.model import LOAD_MAX_G
    if not (isinstance(load_g, (int, float)) and math.isfinite(load_g)
            and 0 <= load_g <= LOAD_MAX_G):
        raise ValueError(f"{name} must be in [0, {LOAD_MAX_G}] g, got {load_g}")
    return float(load_g)


class SimDigitizer:
    """The simulated arm's tip at the pressures the regulators reached (see module docstring).

    The arm is ``model``: the model in use, or the rig file's ``[arm]`` (an arm that is not the
    model, to rehearse the sim-to-real gap). Each read puts the reached pressures through the
    arm's play (the FREEs' hysteresis; its state is kept from read to read, so the tip follows
    the path of pressures the executor samples through every settle window), then its offsets,
    and looks the tip up in a table of the arm at the load it carries (the tip splines of a
    two-axis lattice; an arm without one is solved directly, slower).

    The rod model refuses pressures outside the limits and both rotating FREEs at once; the
    regulators can briefly reach either (static error, or one FREE still venting while the
    other fills), so reached pressures are clamped to the limits and opposite twists are netted
    (the FREE that twists more wins, by the difference) before the look-up.

    The load: ``true_load_g`` pins what really hangs on the tip; None (the default) carries the
    load each run plans for (``carry``), so a 6 g run is measured on an arm carrying 6 g.

    ``inject`` rehearses a knocked cable (``silent``: each read waits ``timeout_s`` and raises
    ``DigitizerDisconnected``, as the MicroScribe driver does) or a corrupted stream
    (``garbage``: tips metres away from any arm, ``GARBAGE_M``) for a while.
    """

    def __init__(self, regulator, model, *, true_load_g: float | None = None,
                 noise_m: float = 0.0003, offset_m: Sequence[float] = (0.0, 0.0, 0.0),
                 seed: int = 0, timeout_s: float = 1.0):
        if true_load_g is not None:
            _check_load(true_load_g, "true_load_g")
        if not (math.isfinite(noise_m) and noise_m >= 0):
            raise ValueError(f"noise_m must be >= 0, got {noise_m}")
        offset = np.asarray(offset_m, dtype=float)
        if offset.shape != (3,) or not np.all(np.isfinite(offset)):
            raise ValueError(f"offset_m must be 3 finite numbers, got {offset_m!r}")
        self.regulator = regulator
        self.model = model
        self.pinned_load_g = None if true_load_g is None else float(true_load_g)
        self.true_load_g = self.pinned_load_g or 0.0
        """The load the arm carries now."""
        self.noise_m = float(noise_m)
        self.offset_m = offset
        self._rng = np.random.default_rng(seed)
        self._seq = 0
        self._held = np.zeros(len(model.arm.channel_names))   # the play's state (kPa)
        self._tables: dict = {}
        self.timeout_s = float(timeout_s)
        self._faults: list[tuple[str, float, float]] = []     # (kind, start, end), monotonic

    def inject(self, kind: str, *, after_s: float = 0.0, duration_s: float = 1.0) -> None:
        """From ``after_s`` from now, for ``duration_s``: ``silent`` or ``garbage`` reads."""
        if kind not in DIGITIZER_FAULTS:
            raise ValueError(f"kind: {kind!r} is not a simulated digitizer fault (one of "
                             f"{', '.join(DIGITIZER_FAULTS)})")
        if not (after_s >= 0 and duration_s > 0):
            raise ValueError(f"after_s must be >= 0 and duration_s > 0, got {after_s}, "
                             f"{duration_s}")
        start = time.monotonic() + after_s
        self._faults.append((kind, start, start + duration_s))

    def _fault_now(self) -> str | None:
        now = time.monotonic()
        return next((kind for kind, start, end in self._faults if start <= now < end), None)

    def connect(self) -> DigitizerInfo:
        self._splines(self.true_load_g)   # tabulate now, not during the first run's first step
        return DigitizerInfo(kind="sim", model=f"RodModel rod ({self.model.arm.name})", details={
            "true_load_g": self.pinned_load_g, "noise_m": self.noise_m,
            "offset_m": self.offset_m.tolist(), "model_hash": self.model.hash(),
            "hysteresis": bool(np.any(self.model.arm.plays_kpa))})

    def carry(self, load_g: float) -> float:
        """The load the arm carries from now on, unless the rig file pins one; returns the load
        it carries (tabulated now, so a run's first reading is not slow)."""
        if self.pinned_load_g is None:
            self.true_load_g = _check_load(load_g, "load_g")
        self._splines(self.true_load_g)
        return self.true_load_g

    def tip_at(self, kpa: dict[str, float]) -> np.ndarray:
        """The noiseless tip (m) at pressures the FREEs hold (after the play; clamped and
        netted as documented), from the arm's tip splines (``br2lab.physics.splines``: within
        1e-5 mm of a direct solve for the nominal laws, ``tests/rig/test_digitizer_sim.py``, at
        about 10 µs a reading instead of ~30 ms)."""
        splines = self._splines(self.true_load_g)
        arm = self.model.arm
        if splines is None:                  # no two-axis lattice: the rod model itself
            return self.model.tip_positions(_netted(arm, kpa), self.true_load_g)[0]
        first, second = (axis.channels for axis in splines.lattice.axes)
        felt = {}
        for sheet, name in enumerate(second):
            along, felt[name] = splines.felt(kpa.get(first[0], 0.0), kpa.get(name, 0.0), sheet)
        along = round(float(along), 2)                             # 0.01 kPa, as a gauge reads
        if len(second) == 1:
            return splines.tip(along, round(float(felt[second[0]]), 2), 0)[0]
        gain = [arm.leaves[f"{name}.gain"] for name in second]
        twist1, twist2 = gain[0] * float(felt[second[0]]), gain[1] * float(felt[second[1]])
        half = 0 if twist1 >= twist2 else 1
        rot = (twist1 - twist2) / gain[0] if half == 0 else (twist2 - twist1) / gain[1]
        rot = round(min(rot, arm.limits_kpa[arm.index(second[half])]), 2)
        return splines.tip(along, rot, half)[0]

    def _true_kpa(self) -> dict[str, float] | None:
        """The twin's output without its sensor noise, when the twin is in this process: the
        arm feels the pressure, the bridge reports it with noise. Over a wire (a sim bridge in
        its own process) only the reported pressure is known."""
        from br2lab.rig.regulator import SimRegulator

        return self.regulator.backend.true_kpa() if isinstance(self.regulator, SimRegulator) \
            else None

    def _splines(self, load_g: float):
        """The arm's tip splines at ``load_g`` (one load at a time: runs change it rarely)."""
        if self._tables.get("load") != load_g:
            from br2lab.physics.splines import TipSplines
            from br2lab.physics.workspace import Lattice

            lattice = Lattice.from_arm(self.model.arm)
            two_axes = lattice is not None and lattice.dims == 2 and \
                len(lattice.axes[0].channels) == 1
            self._tables = {"load": load_g, "splines": TipSplines(self.model, load_g, lattice)
                            if two_axes else None}
        return self._tables["splines"]

    def read(self) -> TipSample:
        fault = self._fault_now()
        if fault == "silent":
            time.sleep(self.timeout_s)
            raise DigitizerDisconnected(f"simulated digitizer: no answer within "
                                        f"{self.timeout_s:g} s")
        reading = self.regulator.read()
        truth = self._true_kpa() or reading.kpa
        names = self.model.arm.channel_names
        reached = np.array([truth.get(name, 0.0) for name in names])
        self._held = play(reached[None], self.model.arm.plays_kpa, self._held)[0]
        tip = self.tip_at(dict(zip(names, self._held))) + self.offset_m
        if self.noise_m:
            tip = tip + self._rng.normal(0.0, self.noise_m, 3)
        if fault == "garbage":
            tip = self._rng.uniform(-GARBAGE_M, GARBAGE_M, 3)
        self._seq += 1
        return TipSample(tip_m=tuple(float(x) for x in tip), t_host_s=time.monotonic(),
                         seq=self._seq, frame="base", source="sim",
                         pressures_kpa=dict(reading.kpa))

    def stream(self, rate_hz: float, *, count: int | None = None,
               duration_s: float | None = None) -> Iterator[TipSample]:
        _check_stream_args(rate_hz, count, duration_s)
        return _paced(self.read, rate_hz, count, duration_s)

    def close(self) -> None:
        pass


def _netted(arm, kpa: dict[str, float]) -> np.ndarray:
    """Held pressures (C,) clamped to the limits, each exclusive group netted to its channel
    held highest (what the rod model accepts; a twin's regulators briefly reach more)."""
    held = np.clip(np.array([kpa.get(c, 0.0) for c in arm.channel_names]), 0.0, arm.limits_kpa)
    for group in arm.exclusive:
        columns = [arm.index(c) for c in group]
        top = columns[int(np.argmax(held[columns]))]
        held[[c for c in columns if c != top]] = 0.0
    return held


# -- MicroScribe --------------------------------------------------------------------------------

class MicroScribeDigitizer:
    """A MicroScribe-3D on a serial port, via the HCI protocol (``hci.py``).

    ``tip`` is the stylus tip on the arm (``hci.POINT_TIP``, ``hci.BALL_TIP`` or
    ``hci.custom_tip(...)``); the arm must have been powered up with the standard point tip in
    its home holder whatever tip it wears now. ``signon_window_s`` is how long sign-on tries at
    each rate (the SDK's 3 s: a unit can take over a second to find the rate).
    """

    def __init__(self, port: str, *, baud: int | None = None, timeout_s: float = 1.0,
                 registration: RigidTransform | None = None, tip: hci.StylusTip = hci.POINT_TIP,
                 signon_window_s: float = hci.SIGNON_WINDOW_S):
        if baud is not None and baud not in hci.BAUD_RATES:
            raise ValueError(f"baud must be one of {hci.BAUD_RATES} or None (auto), got {baud}")
        if not (math.isfinite(signon_window_s) and signon_window_s > 0):
            raise ValueError(f"signon_window_s must be > 0, got {signon_window_s!r}")
        self.port = port
        self.baud = baud
        self.timeout_s = timeout_s
        self.registration = registration
        self.tip = tip
        self.signon_window_s = signon_window_s
        self.ser = None
        self.dh: hci.DHParams | None = None
        self.counts_per_rev: tuple[int, ...] = ()
        self.info: DigitizerInfo | None = None
        self._seq = 0
        self._last_ticks: int | None = None
        self._wraps = 0

    # -- low level -------------------------------------------------------------------------------

    def _io(self, fn, *args):
        """Every use of the port goes through here: a failure is the device gone."""
        import termios

        import serial
        if self.ser is None:
            raise DigitizerDisconnected(f"MicroScribe on {self.port} is not connected "
                                        "(call connect())")
        try:
            return fn(*args)
        except (serial.SerialException, OSError, termios.error) as exc:
            self._drop()
            raise DigitizerDisconnected(f"MicroScribe on {self.port} disconnected: {exc}") from exc

    def _set_timeout(self, seconds: float) -> None:
        # pyserial reconfigures the port to set it: after an unplug that fails too
        self._io(setattr, self.ser, "timeout", seconds)

    def _drop(self) -> None:
        """Forget the port (and the session on it): the next read needs connect() again."""
        try:
            if self.ser is not None:
                self.ser.close()
        except Exception:
            pass
        self.ser = None
        self.dh = None

    def _read_exact(self, n: int, what: str) -> bytes:
        data = bytearray()
        end = time.monotonic() + self.timeout_s
        while len(data) < n:
            remaining = end - time.monotonic()
            if remaining <= 0:
                raise DigitizerDisconnected(f"MicroScribe on {self.port}: no {what} within "
                                            f"{self.timeout_s:g} s (got {len(data)}/{n} bytes)")
            self._set_timeout(remaining)
            data += self._io(self.ser.read, n - len(data))
        return bytes(data)

    def _read_string(self, what: str) -> str:
        data = bytearray()
        while True:
            b = self._read_exact(1, what)
            if b == b"\0":
                return data.decode("ascii", "replace")
            data += b
            if len(data) > 255:
                raise DigitizerError(f"MicroScribe {what}: unterminated string")

    def _expect_echo(self, cmd: int) -> None:
        """Skip to the echoed command byte (stale packet bytes before it are dropped)."""
        end = time.monotonic() + self.timeout_s
        while True:
            if time.monotonic() > end:
                raise DigitizerDisconnected(f"MicroScribe on {self.port}: no echo of 0x{cmd:02X}")
            if self._read_exact(1, f"echo of 0x{cmd:02X}")[0] == cmd:
                return

    def _config(self, cmd: int, args: bytes = b"") -> None:
        self._io(self.ser.write, bytes((cmd,)) + args)
        self._expect_echo(cmd)

    def _query_string(self, cmd: int, what: str) -> str:
        self._config(cmd)
        return self._read_string(what)

    # -- protocol ----------------------------------------------------------------------------------

    def _open(self, baud: int) -> None:
        import serial
        try:
            self.ser = serial.serial_for_url(self.port, baudrate=baud, timeout=self.timeout_s,
                                             write_timeout=self.timeout_s)
        except (serial.SerialException, OSError) as exc:
            self.ser = None
            raise DigitizerDisconnected(f"cannot open MicroScribe port {self.port}: {exc}") from exc

    def _sign_on(self) -> int:
        """The SDK's sign-on: at each rate, for ``signon_window_s``, send END_SESSION (ending a
        session a crashed host left open, which would read IMMC as commands) then IMMC, pause
        15 ms, and look for the echo. Returns the rate the device answered at."""
        for baud in ([self.baud] if self.baud else list(hci.BAUD_RATES)):
            if self.ser is None:
                self._open(baud)
            else:
                self._io(setattr, self.ser, "baudrate", baud)
            self._io(self.ser.reset_input_buffer)
            heard = b""
            end = time.monotonic() + self.signon_window_s
            while time.monotonic() < end:
                self._io(self.ser.write, hci.END + hci.AUTOBAUD)
                self._set_timeout(hci.SIGNON_PAUSE_S)
                heard = (heard + self._io(self.ser.read, 256))[-64:]
                if hci.AUTOBAUD in heard:
                    time.sleep(hci.SIGNON_PAUSE_S)  # the echo of a try still under way
                    self._io(self.ser.reset_input_buffer)
                    return baud
        raise DigitizerDisconnected(f"no MicroScribe answered IMMC on {self.port} at "
                                    f"{self.baud or 'any of ' + str(hci.BAUD_RATES)} baud "
                                    f"({self.signon_window_s:g} s at each)")

    def connect(self) -> DigitizerInfo:
        """Sign on, BEGIN/MSCR, then read identity, DH parameters and counts per rev."""
        self.close()
        baud = self._sign_on()
        self._io(self.ser.write, hci.BEGIN)
        ident = self._read_string("product id after BEGIN")
        while ident.startswith(hci.AUTOBAUD.decode()):  # a late echo of the last try
            ident = ident[len(hci.AUTOBAUD):]
        if ident != hci.PRODUCT_ID.decode():
            raise DigitizerError(f"device on {self.port} answered BEGIN with {ident!r}, "
                                 "not MSCR: not a MicroScribe-3D")
        strings = {name: self._query_string(cmd, name) for name, cmd in (
            ("name", hci.GET_PRODUCT_NAME), ("model", hci.GET_MODEL),
            ("serial", hci.GET_SERIAL), ("comment", hci.GET_COMMENT),
            ("param_format", hci.GET_PARAM_FORMAT), ("firmware", hci.GET_VERSION))}
        if "DH" not in strings["param_format"] and "DH" not in strings["firmware"]:
            raise DigitizerError(f"MicroScribe parameter format {strings['param_format']!r} is "
                                 "not a Denavit-Hartenberg format this driver reads")
        self._config(hci.GET_PARAMS)
        dh = hci.decode_dh(self._read_exact(37, "DH parameters"))
        if "Beta" in strings["comment"]:
            self._config(hci.GET_EXT_PARAMS)
            beta = hci.decode_beta(self._read_exact(3, "extended parameters"))
            dh = hci.DHParams(dh.alpha_rad, dh.a_m, dh.d_m, beta)
        self.dh = self.tip.apply(dh)
        self._config(hci.GET_MAXES)
        self.counts_per_rev = hci.decode_maxes(self._read_exact(hci.MAXES_LEN - 1, "max values"))
        if any(c <= 0 for c in self.counts_per_rev[:5]):
            raise DigitizerError(f"MicroScribe reports no encoder for a joint: counts per rev "
                                 f"{self.counts_per_rev}")
        self.info = DigitizerInfo(kind="microscribe", model=f"{strings['name']} {strings['model']}",
                                  serial=strings["serial"], firmware=strings["firmware"],
                                  details={"baud": baud, "comment": strings["comment"],
                                           "param_format": strings["param_format"],
                                           "counts_per_rev": self.counts_per_rev,
                                           "dh": {"alpha_rad": dh.alpha_rad, "a_m": dh.a_m,
                                                  "d_m": dh.d_m, "beta_rad": dh.beta_rad},
                                           "tip": self.tip.name,
                                           "tip_delta_m": {"d5": self.tip.d5_delta_m,
                                                           "d4": self.tip.d4_delta_m,
                                                           "a5": self.tip.a5_delta_m}})
        return self.info

    def _read_packet(self, cmd: int) -> hci.Packet:
        n = hci.packet_length(cmd)
        end = time.monotonic() + self.timeout_s
        buf = bytearray()
        while True:
            if time.monotonic() > end:
                raise DigitizerDisconnected(f"MicroScribe on {self.port}: no packet within "
                                            f"{self.timeout_s:g} s")
            buf += self._read_exact(1 if not buf else n - len(buf), "packet")
            # resync: a packet starts at the header byte; a high byte inside restarts it
            starts = [i for i, b in enumerate(buf) if b & hci.PACKET_MARKER]
            if not starts:
                buf.clear()
                continue
            buf = buf[starts[-1]:]
            if buf[0] != cmd:
                buf.clear()
                continue
            if len(buf) == n:
                return hci.decode_packet(bytes(buf))

    def _sample(self, packet: hci.Packet) -> TipSample:
        joints = hci.counts_to_radians(packet.angles[:5], self.counts_per_rev)
        tip = np.asarray(hci.tip_position(self.dh, joints))
        frame = "digitizer"
        if self.registration is not None:
            tip = self.registration.apply(tip)
            frame = "base"
        t_device = None
        if packet.timestamp is not None:
            if self._last_ticks is not None and packet.timestamp < self._last_ticks:
                self._wraps += 1
            self._last_ticks = packet.timestamp
            t_device = (self._wraps * hci.TIMESTAMP_WRAP + packet.timestamp) * hci.TICK_S
        self._seq += 1
        return TipSample(tip_m=tuple(float(x) for x in tip), t_host_s=time.monotonic(),
                         seq=self._seq, frame=frame, source="microscribe", t_device_s=t_device,
                         joints_rad=joints, buttons=packet.buttons)

    def read(self) -> TipSample:
        """One foreground query (time-stamped angles 0-4) and its tip."""
        if self.dh is None:
            raise DigitizerDisconnected(f"MicroScribe on {self.port} is not connected "
                                        "(call connect())")
        self._io(self.ser.write, bytes((hci.CMD_TS_ANGLES_0_4,)))
        return self._sample(self._read_packet(hci.CMD_TS_ANGLES_0_4))

    def stream(self, rate_hz: float, *, count: int | None = None,
               duration_s: float | None = None) -> Iterator[TipSample]:
        """Fixed-rate packets from the device's respond-to-motion mode."""
        _check_stream_args(rate_hz, count, duration_s)
        if self.dh is None:
            raise DigitizerDisconnected(f"MicroScribe on {self.port} is not connected "
                                        "(call connect())")
        delay_ticks = max(1, int(round(1000.0 / rate_hz)))
        self._config(hci.RESPOND_TO_MOTION, hci.motion_args(delay_ticks, hci.CMD_TS_ANGLES_0_4))
        start = time.monotonic()
        n = 0
        try:
            while (count is None or n < count) and (duration_s is None
                                                    or time.monotonic() - start < duration_s):
                yield self._sample(self._read_packet(hci.CMD_TS_ANGLES_0_4))
                n += 1
        finally:
            if self.ser is not None:
                try:  # any command ends motion mode; the product id is a cheap one
                    self._io(self.ser.write, bytes((hci.GET_PRODUCT_ID,)))
                    self._expect_echo(hci.GET_PRODUCT_ID)
                    self._read_string("product id")
                except DigitizerError:
                    pass

    def close(self) -> None:
        if self.ser is not None:
            try:
                self.ser.write(hci.END)
                self.ser.flush()
                time.sleep(hci.SIGNON_PAUSE_S)  # as the SDK, before closing the port
            except Exception:
                pass
            self._drop()
        self.dh = None


# -- manual ------------------------------------------------------------------------------------

class ManualDigitizer:
    """Tip positions typed by the operator: ``x y z`` in ``unit`` (mm by default)."""

    UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}

    def __init__(self, *, registration: RigidTransform | None = None, unit: str = "mm",
                 input_fn: Callable[[str], str] = input, max_attempts: int = 3):
        if unit not in self.UNITS:
            raise ValueError(f"unit must be one of {sorted(self.UNITS)}, got {unit!r}")
        self.registration = registration
        self.unit = unit
        self.input_fn = input_fn
        self.max_attempts = max_attempts
        self._seq = 0

    def connect(self) -> DigitizerInfo:
        return DigitizerInfo(kind="manual", model="operator", details={"unit": self.unit})

    @classmethod
    def parse(cls, text: str, unit: str = "mm") -> tuple[float, float, float]:
        """``"x y z"`` (spaces or commas) in ``unit`` -> metres; ValueError naming the problem."""
        parts = text.replace(",", " ").split()
        if len(parts) != 3:
            raise ValueError(f"expected 3 numbers x y z in {unit}, got {text!r}")
        try:
            values = [float(p) for p in parts]
        except ValueError:
            raise ValueError(f"expected 3 numbers x y z in {unit}, got {text!r}") from None
        if not all(math.isfinite(v) for v in values):
            raise ValueError(f"tip coordinates must be finite, got {text!r}")
        scale = cls.UNITS[unit]
        return (values[0] * scale, values[1] * scale, values[2] * scale)

    def read(self) -> TipSample:
        last = None
        for _ in range(self.max_attempts):
            text = self.input_fn(f"tip x y z ({self.unit}): ")
            try:
                tip = np.asarray(self.parse(text, self.unit))
                break
            except ValueError as exc:
                last = exc
        else:
            raise ValueError(f"no valid reading after {self.max_attempts} attempts: {last}")
        frame = "digitizer"
        if self.registration is not None:
            tip = self.registration.apply(tip)
            frame = "base"
        self._seq += 1
        return TipSample(tip_m=tuple(float(x) for x in tip), t_host_s=time.monotonic(),
                         seq=self._seq, frame=frame, source="manual")

    def stream(self, rate_hz: float, *, count: int | None = None,
               duration_s: float | None = None) -> Iterator[TipSample]:
        _check_stream_args(rate_hz, count, duration_s)
        return _paced(self.read, rate_hz, count, duration_s)

    def close(self) -> None:
        pass
