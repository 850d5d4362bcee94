"""The paper's BR² for tests that were written for it: its arm, models of it and of random
BR² arms, and its pressures as the arm's (N, 3) arrays."""

from __future__ import annotations

import numpy as np

from br2lab.physics.arm import Arm, load_arm
from br2lab.physics.arms import random_arm
from br2lab.physics.model import RodModel

BR2 = load_arm("br2")

ACTUATORS = BR2.channel_names
"""The BR²'s channels by name (bend, rot1, rot2), from its arm file: core code reads them from
the arm in use; tests written for the BR² may name them."""
MAX_KPA = {c: float(k) for c, k in zip(BR2.channel_names, BR2.limits_kpa)}
"""The BR²'s limits by channel (the paper's 172.36 and 193.05 kPa)."""
BEND_MAX_KPA, ROT_MAX_KPA = MAX_KPA[ACTUATORS[0]], MAX_KPA[ACTUATORS[1]]


def br2_arm(seed: int | None = None, **params) -> Arm:
    """The BR² (or the random BR² arm ``seed``) with ``params`` (public names) set."""
    arm = BR2 if seed is None else random_arm(seed, BR2)
    return arm.with_params(params)


def br2_model(seed: int | None = None, **params) -> RodModel:
    return RodModel(br2_arm(seed, **params))


def kpa(bend, rot1=0.0, rot2=0.0) -> np.ndarray:
    """(..., 3) BR² pressures (bend, rot1, rot2) from arrays that broadcast."""
    return np.stack(np.broadcast_arrays(*(np.asarray(v, dtype=float)
                                          for v in (bend, rot1, rot2))), axis=-1)
