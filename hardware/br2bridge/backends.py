"""What stands behind the bridge's DAC: the myRIO FPGA, or a simulated ITV0050 twin.

A backend takes volts per channel (already limit-checked in kPa and volts by the core) and
writes them; it refuses, once more, any value above its own per-channel volt cap, so even a bug
in the core cannot put more than the limit's voltage on a regulator's input.

* ``SimBackend``: a simulated DAC feeding simulated ITV0050-2 regulators. Time-based on the
  monotonic clock (a run on the sim rig takes as long as on the real one): first-order lag with
  time constant ``tau_s``, a hysteresis band (play operator of width ``hysteresis_kpa``), a
  static accuracy error within ``accuracy_fs`` of full scale (drawn once per channel from
  ``seed``, the +-1 % F.S. linearity of the catalogue), Gaussian output noise ``noise_kpa``,
  the 1 kPa set-pressure floor, and 0 V = vent (exhaust to atmosphere). The regulators share
  one air supply (``supply_kpa``): none regulates above it, and a supply sensor reads it.
  Injected faults, in the backend's clock, for rehearsing what a lab does to a run: a supply
  drop (``drop_supply``: from a time, for a duration, to a pressure) and a channel that stops
  following its input (``stick``: its regulator holds what it had reached).
* ``NiFpgaBackend``: the myRIO-1900 default FPGA personality through NI's ``nifpga`` Python
  API (imported only when this backend is chosen): 12-bit codes to ``AO.<ch>.VAL`` (U16),
  latched with ``AO.SYS.GO`` (Bool, which the FPGA clears itself); optional ITV monitor readback
  on ``AI.<ch>.VAL`` (1-5 V = 0-900 kPa); optional supply pressure sensor on one more AI
  (``supply``, 1-5 V = 0-``supply_full_scale_kpa``, the ISE/PSE sensors' analogue output).
  Volts and codes convert with NI's own scaling for the
  MXP connectors, 5 V / 4096 a code (``MYRIO_LSB_V``; the weight NI's C support for myRIO
  defines for personalities Fpga20-60, 1 220 703 nV, offset 0; no personality holds a
  per-board calibration this backend could read). So the end-to-end kPa table is the only
  calibration, and it belongs to one board: measure it again after swapping the myRIO.

``nifpga``'s ``write()`` hands its value to ctypes: a float raises, and an integer outside the
register's type wraps silently (-1 becomes 65535: full scale, 5 V, about 900 kPa through an
ITV0050). So only ``ao_code`` makes codes, always a Python int in [0, 4095].
"""

from __future__ import annotations

import math
import os
import random
import time

ITV_FULL_SCALE_KPA = 900.0
"""ITV0050: 0.9 MPa at 5 V."""

ITV_INPUT_FULL_SCALE_V = 5.0
"""ITV0050-2: 0-5 V input."""

ITV_FLOOR_KPA = 1.0
"""Smallest set pressure (0.001 MPa); any input above 0 V regulates to at least this."""

MYRIO_AO_CODE_MAX = 4095
"""12-bit MXP analog output: the largest code."""

MYRIO_LSB_V = 5.0 / 4096
"""Volts a code, on MXP AO and AI: NI's weight, 1 220 703 nV (offset 0)."""

SUPPLY_KPA = 600.0
"""The sim twin's air supply: a lab line of 0.6 MPa (the ITV0050 takes up to 1.0 MPa)."""

DEFAULT_BITFILE = "/var/local/natinst/bitfiles/NiFpga_MyRio1900Fpga60.lvbitx"
"""Where NI's C support for myRIO expects the default personality (FPGA v6.0); a stock myRIO
does not have it there (hardware/README.md, deployment step 3)."""


def ao_code(volts: float, floor: bool = False) -> int:
    """The 12-bit MXP AO code for ``volts``: ``volts / MYRIO_LSB_V``, rounded to the nearest code
    (``floor=True``: rounded down, for a cap), clamped to [0, 4095]; 0 V is code 0 (the vent)."""
    if not volts > 0.0:
        return 0
    exact = volts / MYRIO_LSB_V
    code = math.floor(exact) if floor else round(exact)
    return int(min(MYRIO_AO_CODE_MAX, max(0, code)))


class BackendError(RuntimeError):
    """The DAC or its readback failed, or a value reached the backend above its volt cap."""


def _check_volts(name: str, volts: float, cap: float) -> None:
    ok = isinstance(volts, (int, float)) and not isinstance(volts, bool) and math.isfinite(volts)
    if not ok or volts < 0.0 or volts > cap:
        raise BackendError("channel %s: %r V is outside [0, %.4f] V; not written to the DAC"
                           % (name, volts, cap))


def monitor_kpa(volts: float, full_scale_kpa: float) -> float:
    """A 1-5 V analogue pressure output (ITV monitor, supply sensor) in kPa, >= 0."""
    return max(0.0, full_scale_kpa * (volts - 1.0) / 4.0)


class SimBackend:
    """Simulated DAC + ITV0050-2 regulators (see the module docstring for the physics)."""

    name = "sim"

    def __init__(self, channels, max_volts: dict, *, tau_s: float = 0.12,
                 hysteresis_kpa: float = 4.5, noise_kpa: float = 0.5,
                 accuracy_fs: float = 0.01, seed: int = 0, supply_kpa: float = SUPPLY_KPA,
                 clock=time.monotonic):
        for field, value in (("tau_s", tau_s), ("hysteresis_kpa", hysteresis_kpa),
                             ("noise_kpa", noise_kpa), ("accuracy_fs", accuracy_fs),
                             ("supply_kpa", supply_kpa)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError("sim %s must be a finite number >= 0, got %r" % (field, value))
        if tau_s <= 0:
            raise ValueError("sim tau_s must be > 0, got %r" % tau_s)
        self.channels = tuple(channels)
        self.max_volts = dict(max_volts)
        self.tau_s = float(tau_s)
        self.hysteresis_kpa = float(hysteresis_kpa)
        self.noise_kpa = float(noise_kpa)
        self.accuracy_fs = float(accuracy_fs)
        self.supply_kpa = float(supply_kpa)
        self.clock = clock
        self._rng = random.Random(seed)
        error_kpa = self.accuracy_fs * ITV_FULL_SCALE_KPA
        # static error err(V) = a + b V / 5 V, with |err| <= accuracy_fs * F.S. over 0-5 V
        self._error = {ch: (self._rng.uniform(-0.5, 0.5) * error_kpa,
                            self._rng.uniform(-0.5, 0.5) * error_kpa) for ch in self.channels}
        now = self.clock()
        self._volts = {ch: 0.0 for ch in self.channels}
        self._target = {ch: 0.0 for ch in self.channels}   # after accuracy error and hysteresis
        self._p = {ch: 0.0 for ch in self.channels}        # lag state, kPa
        self._t = {ch: now for ch in self.channels}
        self._drops = []       # (start, end, kPa): the supply held at kPa over [start, end)
        self._sticks = {}      # channel -> (start, end): its regulator stops following
        self.writes = 0

    def open(self) -> None:
        self.write_volts({ch: 0.0 for ch in self.channels})

    # -- injected faults ---------------------------------------------------------------------

    def drop_supply(self, start: float, duration_s: float, kpa: float) -> None:
        """The air supply falls to ``kpa`` from ``start`` (this backend's clock) for
        ``duration_s``; every regulator's output is capped by it meanwhile."""
        if not (math.isfinite(kpa) and 0.0 <= kpa and duration_s > 0):
            raise ValueError("a supply drop needs kpa >= 0 and duration_s > 0, got %r, %r"
                             % (kpa, duration_s))
        self._drops.append((float(start), float(start) + float(duration_s), float(kpa)))

    def stick(self, channel: str, start: float, duration_s: float = math.inf) -> None:
        """``channel``'s regulator stops following its input from ``start`` for
        ``duration_s``: it holds the pressure it had reached (a stuck valve, a pinched hose)."""
        if channel not in self._p:
            raise ValueError("no channel %r (channels: %s)" % (channel, ", ".join(self.channels)))
        if not duration_s > 0:
            raise ValueError("a stuck channel needs duration_s > 0, got %r" % duration_s)
        self._sticks[channel] = (float(start), float(start) + float(duration_s))

    def supply_at(self, t: float) -> float:
        """The supply pressure at time ``t`` (the lowest drop under way, else ``supply_kpa``)."""
        return min([kpa for start, end, kpa in self._drops if start <= t < end],
                   default=self.supply_kpa)

    def _stuck(self, ch: str, t: float) -> bool:
        start, end = self._sticks.get(ch, (math.inf, math.inf))
        return start <= t < end

    def _advance(self, ch: str, now: float) -> None:
        """The lag state from its last time to ``now``, piece by piece between the fault
        boundaries (the supply cap and a stuck valve change the target the output chases)."""
        t = self._t[ch]
        if now <= t:
            return
        edges = sorted({e for start, end, _ in self._drops for e in (start, end)}
                       | set(self._sticks.get(ch, ())))
        for edge in [e for e in edges if t < e < now] + [now]:
            if not self._stuck(ch, t):
                target = min(self._target[ch], self.supply_at(t))
                self._p[ch] = target + (self._p[ch] - target) * math.exp(-(edge - t) / self.tau_s)
            t = edge
        self._t[ch] = now

    def write_volts(self, volts: dict, now: float = None) -> None:
        now = self.clock() if now is None else now
        for ch, v in volts.items():
            _check_volts(ch, v, self.max_volts[ch])
        for ch, v in volts.items():
            self._advance(ch, now)
            self._volts[ch] = v
            if v <= 0.0:
                self._target[ch] = 0.0  # 0 V: the exhaust valve opens, output to atmosphere
                continue
            a, b = self._error[ch]
            nominal = ITV_FULL_SCALE_KPA * v / ITV_INPUT_FULL_SCALE_V
            raw = min(ITV_FULL_SCALE_KPA, max(ITV_FLOOR_KPA, nominal + a + b * v / 5.0))
            half = self.hysteresis_kpa / 2.0
            self._target[ch] = min(raw + half, max(raw - half, self._target[ch]))
        self.writes += 1

    def true_kpa(self, now: float = None) -> dict:
        """Output pressures without the noise term (for tests and the sim digitizer's truth)."""
        now = self.clock() if now is None else now
        for ch in self.channels:
            self._advance(ch, now)
        return dict(self._p)

    def read_kpa(self, now: float = None) -> dict:
        """The pressures the regulators reached, with output noise while regulating."""
        p = self.true_kpa(now)
        out = {}
        for ch in self.channels:
            noise = self._rng.gauss(0.0, self.noise_kpa) if self._target[ch] > 0 else 0.0
            out[ch] = max(0.0, p[ch] + noise)
        return out

    def read_supply_kpa(self, now: float = None) -> float:
        """The supply sensor's reading (with the output noise)."""
        now = self.clock() if now is None else now
        return max(0.0, self.supply_at(now) + self._rng.gauss(0.0, self.noise_kpa))

    def volts(self) -> dict:
        return dict(self._volts)

    def close(self) -> None:
        self.write_volts({ch: 0.0 for ch in self.channels})


class NiFpgaBackend:
    """The myRIO-1900 default FPGA personality via ``nifpga`` (needs NI-RIO on the target).

    ``ao`` maps channel -> MXP/MSP AO name (``"A_0"``, ``"A_1"``, ``"B_0"``, ``"B_1"``);
    ``monitor`` optionally maps channel -> AI name carrying the ITV monitor output (pin 4);
    ``supply`` optionally names the AI carrying a supply pressure sensor's 1-5 V output.
    """

    name = "nifpga"

    def __init__(self, channels, max_volts: dict, ao: dict, *, monitor: dict = None,
                 supply: str = None, supply_full_scale_kpa: float = 1000.0,
                 bitfile: str = DEFAULT_BITFILE, resource: str = "RIO0",
                 ready_timeout_s: float = 5.0):
        self.channels = tuple(channels)
        self.max_volts = dict(max_volts)
        missing = [ch for ch in self.channels if ch not in ao]
        if missing:
            raise ValueError("nifpga backend: no AO register given for channel(s) %s"
                             % ", ".join(missing))
        self.ao = dict(ao)
        self.monitor = dict(monitor or {})
        self.supply = supply
        if not (math.isfinite(supply_full_scale_kpa) and supply_full_scale_kpa > 0):
            raise ValueError("nifpga backend: supply_full_scale_kpa must be > 0, got %r"
                             % supply_full_scale_kpa)
        self.supply_full_scale_kpa = float(supply_full_scale_kpa)
        self.bitfile = bitfile
        self.resource = resource
        self.ready_timeout_s = ready_timeout_s
        self._session = None
        self._volts = {ch: 0.0 for ch in self.channels}
        # rounding never lifts a value over its cap: the cap's code is rounded down
        self.max_codes = {ch: ao_code(v, floor=True) for ch, v in self.max_volts.items()}

    def open(self) -> None:
        try:
            import nifpga  # imported only when this backend is chosen
        except ImportError as exc:
            raise BackendError("the nifpga backend needs NI's nifpga package "
                               "(pip install nifpga on the myRIO): %s" % exc)
        if not os.path.isfile(self.bitfile):
            raise BackendError("FPGA bitfile %s not found: copy NiFpga_MyRio1900Fpga60.lvbitx "
                               "(from NI's C Support for myRIO) into /var/local/natinst/bitfiles/ "
                               "on the myRIO, or give its path with --bitfile (hardware/README.md, "
                               "'Deploying the bridge alone on the myRIO', step 3)" % self.bitfile)
        try:
            self._session = nifpga.Session(self.bitfile, self.resource)
            ready = self._session.registers["SYS.RDY"]
            deadline = time.monotonic() + self.ready_timeout_s
            while not ready.read():
                if time.monotonic() > deadline:
                    raise BackendError("FPGA personality did not report SYS.RDY within %.1f s"
                                       % self.ready_timeout_s)
                time.sleep(0.01)
        except BackendError:
            self.write_volts_raw_zero()
            raise
        except Exception as exc:
            raise BackendError("could not open the FPGA session %s on %s: %s"
                               % (self.bitfile, self.resource, exc))
        self.write_volts({ch: 0.0 for ch in self.channels})

    def write_volts_raw_zero(self) -> None:
        """Code 0 on every channel and latch (best effort), before refusing to open."""
        try:
            regs = self._session.registers
            for ch in self.channels:
                regs["AO.%s.VAL" % self.ao[ch]].write(0)
            regs["AO.SYS.GO"].write(True)
        except Exception:
            pass

    def write_volts(self, volts: dict, now: float = None) -> None:
        if self._session is None:
            raise BackendError("nifpga backend is not open")
        for ch, v in volts.items():
            _check_volts(ch, v, self.max_volts[ch])
        try:
            regs = self._session.registers
            for ch, v in volts.items():
                regs["AO.%s.VAL" % self.ao[ch]].write(min(ao_code(v), self.max_codes[ch]))
            regs["AO.SYS.GO"].write(True)
        except Exception as exc:
            raise BackendError("FPGA write failed: %s" % exc)
        self._volts.update(volts)

    def read_kpa(self, now: float = None):
        if not self.monitor or self._session is None:
            return None
        out = {}
        try:
            for ch, ai in self.monitor.items():
                v = self._session.registers["AI.%s.VAL" % ai].read() * MYRIO_LSB_V
                out[ch] = monitor_kpa(v, ITV_FULL_SCALE_KPA)
        except Exception as exc:
            raise BackendError("monitor readback failed: %s" % exc)
        return out

    def read_supply_kpa(self, now: float = None):
        """The supply sensor's pressure, or None when no sensor is wired (``supply``)."""
        if not self.supply or self._session is None:
            return None
        try:
            v = self._session.registers["AI.%s.VAL" % self.supply].read() * MYRIO_LSB_V
        except Exception as exc:
            raise BackendError("supply readback failed: %s" % exc)
        return monitor_kpa(v, self.supply_full_scale_kpa)

    def volts(self) -> dict:
        return dict(self._volts)

    def close(self) -> None:
        """0 V on every channel, then close without resetting the FPGA (nifpga's default, made
        explicit): the personality keeps running and holds those 0 V after the bridge exits."""
        if self._session is None:
            return
        try:
            self.write_volts({ch: 0.0 for ch in self.channels})
        finally:
            try:
                self._session.close(reset_if_last_session=False)
            finally:
                self._session = None
