"""Load estimation: what hangs on the tip, from how far the arm sags under it.

A short run over a few informative setpoints (``LoadEstimate``: strongly bent poses on every
choice of the exclusive groups, the BR²'s two halves, where a gram moves the tip most, each
approached from below), then a one-parameter least
squares of the measured tips against the model in use (``estimate_load``). The model's own
``tip_mass_g`` (a stylus) is part of the arm, so the estimate is the load on top of it.

Its standard deviation has two parts. The digitizer's scatter (the residuals) is one, and
averages down over the probes; the model's own error is the other, and does not: a model off by
its held-out error at a probe is off the same way every time that probe is measured. That error
is the fit's k-fold held-out rms (``fit.kfold_rms_m`` of the model file, each point predicted by
a fit that did not see it), taken as a tip error at every probe along the direction a gram
moves it (the worst case of one systematic error), so it reads as ``e / rms_i |dtip_i/dload|``
grams. A model with no held-out error (the nominal one, or a fit without folds) gets the
scatter alone, and says so (``model_error_m`` None).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.optimize import least_squares

from br2lab.control.calibration import FitRun, designed_steps, play_many
from br2lab.control.controllers import Designed, Setpoint
from br2lab.physics.arm import LEGACY_ARM, Arm, load_arm
from br2lab.physics.model import LOAD_MAX_G, RodModel

POSES = ((0.95, 0.0), (0.95, 0.5), (0.85, 0.9), (0.75, 0.3))
"""(bending, other) as fractions of their channels' limits: every bending channel at the
first, every other channel at the second (per exclusive group its members in turn: the BR²'s
two halves), each pose once per choice but the first (the others vented)."""

DEFAULT_POINTS = 7
MAX_POINTS = 7
APPROACH_KPA = 15.0


def design(points: int = DEFAULT_POINTS, *, arm: Arm | None = None,
           limits_kpa: dict[str, float] | None = None) -> list[Setpoint]:
    """``points`` measured poses (2 to 7) on ``arm`` (the BR² by default), each approached
    from below from the vented arm."""
    if isinstance(points, bool) or not isinstance(points, int) or \
            not 2 <= points <= MAX_POINTS:
        raise ValueError(f"points must be an integer from 2 to {MAX_POINTS}, got {points!r}")
    arm = load_arm(LEGACY_ARM) if arm is None else arm
    limits = {**arm.mapping(arm.limits_kpa), **(limits_kpa or {})}
    choices = max([len(g) for g in arm.exclusive] or [1])
    vented = dict.fromkeys(arm.channel_names, 0.0)
    poses = []
    for bent, other in POSES:
        for choice in range(choices if other else 1):
            idle = {c for g in arm.exclusive for j, c in enumerate(g) if j != choice % len(g)}
            poses.append({c: 0.0 if c in idle else round(
                (bent if arm.channels[arm.index(c)].kind == "bending" else other) * limits[c], 2)
                for c in arm.channel_names})
    out = []
    for i, pose in enumerate(poses[:points]):
        approach = {k: max(v - APPROACH_KPA, 0.0) if v > 0 else 0.0 for k, v in pose.items()}
        out.append(Setpoint(kpa=dict(vented), waypoint=i, kind="approach"))
        out.append(Setpoint(kpa=approach, waypoint=i, kind="approach"))
        out.append(Setpoint(kpa=pose, waypoint=i, kind="probe", measure=True))
    return out


class LoadEstimate(Designed):
    """The designed probe setpoints in order; the estimate is made from the stored run."""

    kind = "load_estimate"

    def __init__(self, points: int = DEFAULT_POINTS, *, model_name: str, model_hash: str,
                 arm: Arm | None = None, limits_kpa: dict[str, float] | None = None):
        self.points, self.model_name, self.model_hash = points, model_name, model_hash
        self.setpoints = design(points, arm=arm, limits_kpa=limits_kpa)

    def settings(self) -> dict[str, Any]:
        return {"points": self.points, "model": self.model_name, "model_hash": self.model_hash}

    def plan_dict(self) -> dict[str, Any]:
        return {"kind": "load_estimate", "model_hash": self.model_hash, "waypoints": [],
                "steps": designed_steps(self.setpoints)}


def estimate_load(model: RodModel, data: FitRun, model_error_m: float | None = None
                  ) -> dict[str, Any]:
    """The load (g) that best explains the measured tips on ``model``: the estimate, its
    standard deviation (the scatter's and ``model_error_m``'s, the model's held-out tip error
    in metres), and the rms of what remains. ValueError with fewer than 2 tips."""
    n = len(data.index)
    if n < 2:
        raise ValueError(f"tips: a load estimate needs at least 2 measured tips, the run has {n}")
    data = data.on(model.arm)
    held = play_many(data.path_kpa, np.array([model.arm.plays_kpa]))[0][data.index]
    held = np.clip(held, 0.0, model.arm.limits_kpa)

    def tips(load_g: float) -> np.ndarray:
        return model.tip_positions(held, float(np.clip(load_g, 0.0, LOAD_MAX_G)))

    def residuals(x):
        return (tips(x[0]) - data.tips_m).ravel()

    def jacobian(x):
        h = 0.05 if x[0] + 0.05 <= LOAD_MAX_G else -0.05
        batch = model.tip_positions(np.tile(held, (2, 1)),
                                    np.repeat([x[0], x[0] + h], n)).reshape(2, n, 3)
        return ((batch[1] - batch[0]) / h).reshape(-1, 1)

    solution = least_squares(residuals, [6.0], jac=jacobian, bounds=([0.0], [LOAD_MAX_G]),
                             method="trf", xtol=1e-10, ftol=1e-12)
    r = solution.fun
    j = jacobian(solution.x)
    dof = max(1, r.size - 1)
    jj = max(float(j[:, 0] @ j[:, 0]), 1e-300)
    scatter_sd = float(np.sqrt(float(r @ r) / dof / jj))
    model_sd = 0.0 if model_error_m is None else float(float(model_error_m) / np.sqrt(jj / n))
    sd = float(np.hypot(scatter_sd, model_sd))
    return {"load_estimate_g": round(float(solution.x[0]), 3), "load_estimate_sd_g": round(sd, 3),
            "load_estimate_scatter_sd_g": round(scatter_sd, 3),
            "load_estimate_model_sd_g": None if model_error_m is None else round(model_sd, 3),
            "model_error_m": None if model_error_m is None else float(model_error_m),
            "rms_m": float(np.sqrt(np.mean(np.sum(r.reshape(-1, 3) ** 2, axis=1)))),
            "n_points": n, "model_hash": model.hash()}


def model_error_m(model_file) -> float | None:
    """A model file's held-out tip error (its fit's k-fold rms), None when it has none."""
    value = (model_file.fit or {}).get("kfold_rms_m")
    return None if value is None else float(value)
