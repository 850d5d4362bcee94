"""Suspenders: watched readings that suspend a run while they are out of their band.

Each is one rig file ``[[suspenders]]`` entry (``SuspenderSpec``). A suspender trips once its
reading has been past ``suspend`` for ``hold_s``, and clears once it has been back past
``resume`` for ``sleep_s``; between the two edges nothing changes (hysteresis, so a reading
that hovers at a threshold does not toggle the run). The executor feeds the readings and acts.
"""

from __future__ import annotations

import math

UNITS = {"setpoint": "kPa short", "supply": "kPa", "digitizer": "m from the base",
         "bridge": "reboots"}


class Suspender:
    """One watched reading's band, hold and sleep (``observe`` it; read ``reason``)."""

    def __init__(self, spec):
        """``spec``: a rig file ``SuspenderSpec`` (handed in by the caller, as the drivers)."""
        self.spec = spec
        self.floor = spec.floor
        # a bridge suspender counts reboots not yet recovered from: 1 is bad, 0 is good
        self.suspend = 0.5 if spec.watch == "bridge" else spec.suspend
        self.resume = 0.5 if spec.watch == "bridge" else spec.resume_at
        self.reason: str | None = None      # why it tripped; None while in band
        self._bad_since: float | None = None
        self._good_since: float | None = None

    @property
    def watch(self) -> str:
        return self.spec.watch

    def observe(self, value: float, now: float) -> bool:
        """Take one reading (``math.inf`` for a digitizer that is silent); True if tripped."""
        bad = value < self.suspend if self.floor else value > self.suspend
        good = value > self.resume if self.floor else value < self.resume
        if self.reason is None:
            if not bad:
                self._bad_since = None
                return False
            if self._bad_since is None:
                self._bad_since = now
            if now - self._bad_since >= self.spec.hold_s:
                shown = "no reading" if math.isinf(value) else f"{value:.4g} {UNITS[self.watch]}"
                edge = "below" if self.floor else "above"
                self.reason = (f"{self.watch}: {shown}, {edge} {self.suspend:g}" if
                               self.watch != "bridge" else "bridge: it rebooted (new boot id)")
                self._good_since = None
            return self.reason is not None
        self._good_since = (self._good_since if self._good_since is not None else now) \
            if good else None
        return True

    def cleared(self, now: float) -> bool:
        """Tripped, and back in band for ``sleep_s``: the run may go on (then ``reset``)."""
        return self.reason is not None and self._good_since is not None and \
            now - self._good_since >= self.spec.sleep_s

    def reset(self) -> None:
        self.reason, self._bad_since, self._good_since = None, None, None
