"""Units and the paper's loads: the constants every layer shares.

Pressures cross every public interface in kPa (the paper's unit); the paper's lattice is laid
out in psi, so conversions live here and nowhere else. The channels and their limits are the
arm's (``arms/<name>.toml``, ``br2lab.physics.arm``), never constants here.
"""

from __future__ import annotations

KPA_PER_PSI = 6.894757
"""1 psi in kPa."""

def psi_to_kpa(psi):
    """Convert psi to kPa (works on scalars and arrays)."""
    return psi * KPA_PER_PSI


def kpa_to_psi(kpa):
    """Convert kPa to psi (works on scalars and arrays)."""
    return kpa / KPA_PER_PSI


PAPER_LOADS_G = (0.0, 6.0, 9.0, 12.0, 18.0)
"""The paper's tip loads in grams (Table I)."""
