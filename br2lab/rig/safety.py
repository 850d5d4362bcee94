"""Host-side pressure limits: the check every regulator driver makes before anything is sent.

The bridge checks again (in kPa and in volts) on its own; this layer exists so a bad setpoint
fails at the caller, with a message naming the channel, the value and the limit, and never
costs a round trip or a fault on the rig.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

from br2lab.units import ACTUATORS, MAX_KPA


class LimitError(ValueError):
    """A setpoint refused by the host's limits; names the channel, the value and the limit."""


@dataclass(frozen=True)
class ChannelLimits:
    """Upper pressure limit per channel in kPa (lower limit is 0: a FREE cannot pull)."""

    limits_kpa: Mapping[str, float] = field(default_factory=lambda: dict(MAX_KPA))

    def __post_init__(self) -> None:
        limits = dict(self.limits_kpa)
        for name, limit in limits.items():
            if name not in ACTUATORS:
                raise LimitError(f"limits: unknown channel {name!r} (channels: "
                                 f"{', '.join(ACTUATORS)})")
            if not (isinstance(limit, (int, float)) and math.isfinite(limit) and limit > 0):
                raise LimitError(f"limits: {name} limit must be a positive number, got {limit!r}")
            if limit > MAX_KPA[name]:
                raise LimitError(f"limits: {name} limit {limit} kPa exceeds the arm's limit "
                                 f"{MAX_KPA[name]} kPa")
        object.__setattr__(self, "limits_kpa", limits)

    @property
    def channels(self) -> tuple[str, ...]:
        return tuple(self.limits_kpa)

    def tightened(self, other: Mapping[str, float]) -> ChannelLimits:
        """The stricter of these limits and ``other`` (e.g. the bridge's, learnt at hello)."""
        return ChannelLimits({ch: min(lim, float(other.get(ch, lim)))
                              for ch, lim in self.limits_kpa.items()})

    def check(self, setpoints_kpa: Mapping[str, float]) -> dict[str, float]:
        """Validate a setpoint map; returns it as floats or raises LimitError."""
        if not isinstance(setpoints_kpa, Mapping) or not setpoints_kpa:
            raise LimitError("setpoints_kpa must be a non-empty mapping of channel -> kPa, "
                             f"got {setpoints_kpa!r}")
        out = {}
        for name, value in setpoints_kpa.items():
            if name not in self.limits_kpa:
                raise LimitError(f"unknown channel {name!r} (channels: "
                                 f"{', '.join(self.limits_kpa)})")
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise LimitError(f"{name}_kpa must be a number, got {value!r}")
            value = float(value)
            limit = self.limits_kpa[name]
            if not math.isfinite(value):
                raise LimitError(f"{name}_kpa = {value!r} is not finite")
            if value < 0.0 or value > limit:
                raise LimitError(f"{name}_kpa = {value:g} kPa is outside the limit "
                                 f"[0, {limit:g}] kPa")
            out[name] = value
        return out
