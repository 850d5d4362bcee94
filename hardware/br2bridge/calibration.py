"""Per-channel calibration between kPa at the actuator and volts at the regulator's input.

The ITV0050-2 is nominally 180 kPa per volt (0-5 V for 0-900 kPa), but the myRIO's MXP AO is
only accurate to +-200 mV (+-36 kPa), so a lab measures each channel end to end against a gauge
and gives the bridge a table (``hardware/calibration/*.csv``: ``volts,kpa`` rows). Both maps
send 0 kPa to exactly 0 V, the regulator's vent command.
"""

from __future__ import annotations

import bisect
import csv
import hashlib
import io
import math
import os
import stat

NOMINAL_KPA_PER_VOLT = 180.0
"""ITV0050-2: 900 kPa full scale over 5 V."""


class CalibrationError(ValueError):
    """A calibration table or request the bridge cannot use; the message names the problem."""


MAX_TABLE_BYTES = 1 << 20


def _read_table(path: str) -> bytes:
    """A calibration table's bytes: a regular file of at most ``MAX_TABLE_BYTES`` (opened
    without blocking: a FIFO named as a table would hold the bridge's start for ever)."""
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise CalibrationError("%s: a calibration table must be a regular file" % path)
        if info.st_size > MAX_TABLE_BYTES:
            raise CalibrationError("%s: %d bytes, more than the %d a calibration table may "
                                   "hold" % (path, info.st_size, MAX_TABLE_BYTES))
        return os.read(fd, MAX_TABLE_BYTES + 1)[:MAX_TABLE_BYTES]
    finally:
        os.close(fd)


class NominalCalibration:
    """kPa = kpa_per_volt * volts (the catalogue line): for the simulator and a first bring-up."""

    def __init__(self, kpa_per_volt: float = NOMINAL_KPA_PER_VOLT):
        if not (isinstance(kpa_per_volt, (int, float)) and math.isfinite(kpa_per_volt)
                and kpa_per_volt > 0):
            raise CalibrationError("kpa_per_volt must be a positive number, got %r"
                                   % (kpa_per_volt,))
        self.kpa_per_volt = float(kpa_per_volt)
        self.id = "nominal-%g" % self.kpa_per_volt
        self.max_kpa = math.inf

    def kpa_to_volts(self, kpa: float) -> float:
        return kpa / self.kpa_per_volt

    def volts_to_kpa(self, volts: float) -> float:
        return volts * self.kpa_per_volt


class TableCalibration:
    """Piecewise-linear through measured (volts, kPa) points, both strictly increasing.

    Below the first point the line runs to (0 V, 0 kPa); above the last point the table refuses
    (the bridge checks at start-up that the table covers the channel's limit).
    """

    def __init__(self, points, id: str = "table"):
        pts = sorted((float(v), float(p)) for v, p in points)
        if len(pts) < 2:
            raise CalibrationError("a calibration table needs at least 2 (volts, kPa) points")
        for v, p in pts:
            if not (math.isfinite(v) and math.isfinite(p)) or v < 0 or p < 0:
                raise CalibrationError("calibration point (%r V, %r kPa) is not finite and >= 0"
                                       % (v, p))
        if pts[0][0] > 0 and pts[0][1] > 0:
            pts.insert(0, (0.0, 0.0))
        for (v0, p0), (v1, p1) in zip(pts, pts[1:]):
            if not (v1 > v0 and p1 > p0):
                raise CalibrationError(
                    "calibration table must be strictly increasing in volts and kPa; "
                    "(%g V, %g kPa) -> (%g V, %g kPa) is not" % (v0, p0, v1, p1))
        self.volts = [v for v, _ in pts]
        self.kpa = [p for _, p in pts]
        self.id = id
        self.max_kpa = self.kpa[-1]

    @classmethod
    def from_csv(cls, path: str) -> "TableCalibration":
        """Read ``volts,kpa`` rows (a header row and ``#`` comments allowed)."""
        points = []
        seen_row = False
        data = _read_table(path)
        with io.StringIO(data.decode("utf-8", "replace"), newline="") as f:
            for row_no, row in enumerate(csv.reader(f), start=1):
                if not row or not "".join(row).strip() or row[0].strip().startswith("#"):
                    continue
                try:
                    points.append((float(row[0]), float(row[1])))
                except (ValueError, IndexError):
                    if not seen_row:  # the header row
                        seen_row = True
                        continue
                    raise CalibrationError("%s line %d: expected 'volts,kpa', got %r"
                                           % (path, row_no, ",".join(row)))
                seen_row = True
        digest = hashlib.sha256(data).hexdigest()[:8]
        name = os.path.splitext(os.path.basename(path))[0]
        return cls(points, id="%s-%s" % (name, digest))

    def kpa_to_volts(self, kpa: float) -> float:
        if kpa > self.max_kpa:
            raise CalibrationError("%g kPa is above the calibration table's last point %g kPa"
                                   % (kpa, self.max_kpa))
        return _interp(kpa, self.kpa, self.volts)

    def volts_to_kpa(self, volts: float) -> float:
        if volts > self.volts[-1]:
            # beyond the table: extend the last segment (only used for reporting)
            (v0, v1), (p0, p1) = self.volts[-2:], self.kpa[-2:]
            return p1 + (volts - v1) * (p1 - p0) / (v1 - v0)
        return _interp(volts, self.volts, self.kpa)


def _interp(x: float, xs, ys) -> float:
    if x <= xs[0]:
        return ys[0] * (x / xs[0]) if xs[0] > 0 else ys[0]
    i = bisect.bisect_right(xs, x) - 1
    i = min(i, len(xs) - 2)
    x0, x1, y0, y1 = xs[i], xs[i + 1], ys[i], ys[i + 1]
    return y0 + (x - x0) * (y1 - y0) / (x1 - x0)


def load_calibration(spec) -> object:
    """``"nominal"``, ``"nominal:<kPa per V>"``, a CSV path, or a list of (volts, kPa) pairs."""
    if spec is None or spec == "nominal":
        return NominalCalibration()
    if isinstance(spec, (list, tuple)):
        return TableCalibration(spec, id="inline-%s" % hashlib.sha256(
            repr([tuple(map(float, p)) for p in spec]).encode()).hexdigest()[:8])
    if isinstance(spec, str) and spec.startswith("nominal:"):
        try:
            return NominalCalibration(float(spec.split(":", 1)[1]))
        except ValueError:
            raise CalibrationError("calibration %r: expected nominal:<kPa per volt>" % spec)
    if isinstance(spec, str):
        if not os.path.exists(spec):
            raise CalibrationError("calibration file %s does not exist: measure the channel "
                                   "against a gauge and write its volts,kpa table there "
                                   "(hardware/README.md, 'Calibrating a channel')" % spec)
        return TableCalibration.from_csv(spec)
    raise CalibrationError("calibration must be 'nominal', 'nominal:<kPa/V>', a CSV path or a "
                           "list of [volts, kPa] pairs, got %r" % (spec,))
