"""Host-side pressure limits: the check every regulator driver makes before anything is sent.

The limits are the arm's (``arms/<name>.toml``: each channel's ``limit_kpa`` and its
``exclusive`` groups), possibly lowered by the rig file and by the bridge; never raised. The
bridge checks again (in kPa and in volts) on its own; this layer exists so a bad setpoint
fails at the caller, with a message naming the channel, the value and the limit, and never
costs a round trip or a fault on the rig.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from br2lab.physics.arm import Arm


class LimitError(ValueError):
    """A setpoint refused by the host's limits; names the channel, the value and the limit."""


def default_arm() -> Arm:
    """The arm a rig drives when none is named: the paper's BR² (``arms/br2.toml``)."""
    from br2lab.physics.arm import LEGACY_ARM, load_arm

    return load_arm(LEGACY_ARM)


def _words(items) -> str:
    """``a, b and c``."""
    items = list(items)
    return ", ".join(items[:-1]) + " and " + items[-1] if len(items) > 1 else "".join(items)


@dataclass(frozen=True)
class ChannelLimits:
    """Upper pressure limit per channel in kPa (lower limit is 0: a FREE cannot pull), and the
    arm's exclusive groups (never two channels of a group above 0 kPa at once).

    ``limits_kpa`` names channels of ``arm`` (default the BR²), each at most the arm's limit;
    ``None`` takes the arm's own limits for all its channels."""

    limits_kpa: Mapping[str, float] | None = None
    arm: Arm | None = field(default=None, repr=False, compare=False)
    exclusive: tuple[tuple[str, ...], ...] = field(init=False)
    arm_name: str = field(init=False)

    def __post_init__(self) -> None:
        arm = self.arm if self.arm is not None else default_arm()
        ceiling = {c.name: c.limit_kpa for c in arm.channels}
        limits = dict(ceiling if self.limits_kpa is None else self.limits_kpa)
        for name, limit in limits.items():
            if name not in ceiling:
                raise LimitError(f"limits: {name!r} is not a channel of arm {arm.name} "
                                 f"(channels: {', '.join(ceiling)})")
            if isinstance(limit, bool) or not (isinstance(limit, (int, float))
                                               and math.isfinite(limit) and limit > 0):
                raise LimitError(f"limits: {name} limit must be a positive number, got {limit!r}")
            if limit > ceiling[name]:
                raise LimitError(f"limits: {name} limit {limit:g} kPa exceeds the arm's limit "
                                 f"{ceiling[name]} kPa (arm {arm.name})")
        object.__setattr__(self, "limits_kpa", {k: float(v) for k, v in limits.items()})
        object.__setattr__(self, "arm", arm)
        object.__setattr__(self, "arm_name", arm.name)
        object.__setattr__(self, "exclusive", tuple(tuple(g) for g in arm.exclusive))

    @property
    def channels(self) -> tuple[str, ...]:
        return tuple(self.limits_kpa)

    def tightened(self, other: Mapping[str, float]) -> ChannelLimits:
        """The stricter of these limits and ``other`` (e.g. the bridge's, learnt at hello)."""
        return ChannelLimits({ch: min(lim, float(other.get(ch, lim)))
                              for ch, lim in self.limits_kpa.items()}, self.arm)

    def check(self, setpoints_kpa: Mapping[str, float],
              held_kpa: Mapping[str, float] | None = None) -> dict[str, float]:
        """Validate a setpoint map; returns it as floats or raises LimitError. The exclusive
        groups are checked on the pressures after it: ``held_kpa`` (what the bridge holds now,
        for the channels the map leaves alone) updated by the map."""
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
        after = {**(held_kpa or {}), **out}
        for group in self.exclusive:
            on = [c for c in group if after.get(c, 0.0) > 0.0]
            if len(on) > 1:
                raise LimitError(f"{_words(f'{c}_kpa = {after[c]:g}' for c in on)}: "
                                 f"{_words(group)} are never pressurised at once (an exclusive "
                                 f"group of arm {self.arm_name})")
        return out
