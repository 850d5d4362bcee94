"""Arms that are not the model: seeded random arms, for rehearsing the sim-to-real gap.

A real arm differs from its description the way ``random_arm`` draws it, by the arm file's
``[random]`` table: for the BR² (``arms/br2.toml``) a bundle a fifth softer or stiffer, FREEs
that bend and twist up to 15 % more or less than nominal, bending that starts late and is not
linear, unequal rotating FREEs, FREEs that stiffen when pressurised, a base mounted up to 1.5
degrees off, a few kPa of play in every FREE, and a stylus of a few grams on the tip. An arm
file without ``[random]`` draws the generic spreads of its leaves' kinds
(``br2lab.physics.arm.LEAF_KINDS``). The simulated rig wears such an arm (``[arm] random =
SEED`` in a rig file), and tests and ``bench/sim2real.py`` rehearse on many of them.
"""

from __future__ import annotations

import numpy as np

from br2lab.physics.arm import Arm


def random_arm(seed: int, arm: Arm) -> Arm:
    """A seeded random arm around ``arm`` (its own values); the same seed is the same arm on
    every machine (NumPy's PCG64, drawn in ``arm.random_spreads`` order: ("scale", lo, hi)
    multiplies the value by U(lo, hi), ("value", lo, hi) sets it to U(lo, hi))."""
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    rng = np.random.default_rng([seed, 0xB2A])
    base = arm.parameters
    values = {}
    for name, (kind, low, high) in arm.random_spreads.items():
        draw = float(rng.uniform(low, high))
        values[name] = base[name] * draw if kind == "scale" else draw
    return arm.with_params(values)


def random_ranges(arm: Arm) -> dict[str, tuple[float, float]]:
    """The range of each parameter ``random_arm`` draws around ``arm``, with ``arm``'s own value
    (a BR² draws 1-4 kPa of play around the model's none): public name -> (low, high), in
    ``arm.random_spreads`` order. The family a policy trained over random arms is valid for
    (``br2lab.control.policy.check_family``)."""
    base = arm.parameters
    ranges = {}
    for name, (kind, low, high) in arm.random_spreads.items():
        ends = (base[name] * low, base[name] * high) if kind == "scale" else (low, high)
        ranges[name] = (float(min(*ends, base[name])), float(max(*ends, base[name])))
    return ranges
