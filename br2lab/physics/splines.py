"""The tip as smooth functions of pressure: bicubic splines of a model's tip table, for arms
whose lattice has two axes.

A model's tips on the lattice (the cached workspace) are interpolated by bicubic splines in
the pressures the actuators feel past their offsets, per sheet: within 1e-5 mm of a direct
solve for the BR²'s nominal laws (microns for a bending exponent above 1, which is not smooth
at 0), at microseconds a point instead of milliseconds, with the Jacobian for free. The offsets
and the play stay outside the table (a kink at an offset would spoil a spline): callers put
pressures through ``felt`` first. The simulated digitizer reads its arm this way, and the
planner solves continuous finishes on it.

Only a lattice of two axes makes a bicubic table: for an arm without a lattice, or whose
lattice has another number of axes, callers solve the rod model directly
(``RodModel.tip_positions``), which is slower but exact; ``TipSplines`` refuses such an arm.
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import RectBivariateSpline

from br2lab.physics.arm import Arm
from br2lab.physics.model import RodModel
from br2lab.physics.workspace import Lattice, load_workspace

SMOOTH_OUT = ("offset", "play")
"""The kinds of parameter the table is made without (they are applied to its inputs)."""


def core(arm: Arm) -> Arm:
    """The arm without offsets and play: what the spline table is made of."""
    return arm.with_params({name: info.identity for name, info in arm.parameter_info.items()
                            if info.kind in SMOOTH_OUT})


class TipSplines:
    """A model's tip at one load as splines in the two axes' pressures felt past the offsets,
    per sheet."""

    def __init__(self, model: RodModel, load_g: float, lattice: Lattice | None = None):
        self.arm = model.arm
        self.load_g = float(load_g)
        lattice = lattice if lattice is not None else Lattice.from_arm(model.arm)
        if lattice is None or lattice.dims != 2:
            raise ValueError(f"arm {model.arm.name}: tip splines need a lattice of two axes "
                             f"({'none' if lattice is None else lattice.dims}); solve the "
                             "model directly instead")
        self.lattice = lattice
        table = load_workspace(model.with_arm(core(model.arm)), load_g, lattice).tips_m
        first, second = (a.values_kpa for a in lattice.axes)
        self._splines = [[RectBivariateSpline(first, second, table[sheet][..., k], kx=3, ky=3)
                          for k in range(3)] for sheet in range(lattice.n_sheets)]

    def felt(self, first_kpa, second_kpa, sheet: int) -> tuple[np.ndarray, np.ndarray]:
        """Held pressures (after the play) of the sheet's two channels, past their offsets,
        P - P0 (0 below it or vented), clamped to the table."""
        out = []
        for value, axis, channel in zip((first_kpa, second_kpa), self.lattice.axes,
                                        self.lattice.sheet_channels(sheet)):
            offset = self.arm.leaves[f"{channel}.offset_kpa"]
            value = np.asarray(value, dtype=float)
            out.append(np.clip(np.where(value > 0.0, value - offset, 0.0), 0.0, axis.max_kpa))
        return out[0], out[1]

    def tip(self, first_felt, second_felt, sheet: int) -> np.ndarray:
        """(N, 3) tips at felt pressures."""
        a, b = np.atleast_1d(first_felt), np.atleast_1d(second_felt)
        return np.stack([s.ev(a, b) for s in self._splines[sheet]], axis=-1)

    def jacobian(self, first_felt, second_felt, sheet: int) -> np.ndarray:
        """(N, 3, 2) d tip / d (first, second) at felt pressures."""
        a, b = np.atleast_1d(first_felt), np.atleast_1d(second_felt)
        return np.stack([np.stack([s.ev(a, b, dx=1), s.ev(a, b, dy=1)], axis=-1)
                         for s in self._splines[sheet]], axis=-2)
