"""Registration of digitizer coordinates to the arm's base frame: a least-squares rigid fit.

The operator touches three or more reference points whose base-frame coordinates are known
(marks on the mounting plate); ``fit_rigid`` finds the rotation R and translation t minimising
sum |R d_i + t - b_i|^2 (Kabsch: SVD of the cross-covariance, with the reflection fix), and the
result is stored in the rig file's ``[calibration.registration]`` table.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

MIN_SPREAD_M = 1e-3
"""Reference points must span at least this much in two directions (not collinear)."""


class RegistrationError(ValueError):
    """Reference points that cannot fix a rigid transform (too few, collinear, mismatched)."""


@dataclass(frozen=True)
class RigidTransform:
    """base = rotation @ digitizer + translation_m; ``rms_m`` is the fit's residual."""

    rotation: tuple[tuple[float, float, float], ...] = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0),
                                                        (0.0, 0.0, 1.0))
    translation_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rms_m: float = 0.0
    n_points: int = 0

    def __post_init__(self) -> None:
        r = np.asarray(self.rotation, dtype=float)
        t = np.asarray(self.translation_m, dtype=float)
        if r.shape != (3, 3) or not np.all(np.isfinite(r)):
            raise ValueError(f"rotation must be a finite 3x3 matrix, got {self.rotation!r}")
        if t.shape != (3,) or not np.all(np.isfinite(t)):
            raise ValueError(f"translation_m must be 3 finite numbers, got {self.translation_m!r}")
        if not np.allclose(r @ r.T, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0:
            raise ValueError("rotation must be a proper rotation (orthonormal, det +1)")
        object.__setattr__(self, "rotation", tuple(tuple(float(x) for x in row) for row in r))
        object.__setattr__(self, "translation_m", tuple(float(x) for x in t))

    @property
    def matrix(self) -> np.ndarray:
        """The 4x4 homogeneous transform."""
        m = np.eye(4)
        m[:3, :3] = self.rotation
        m[:3, 3] = self.translation_m
        return m

    def apply(self, points_m) -> np.ndarray:
        """Map (3,) or (N, 3) digitizer-frame points to the base frame."""
        p = np.asarray(points_m, dtype=float)
        return p @ np.asarray(self.rotation).T + np.asarray(self.translation_m)

    def inverse(self) -> RigidTransform:
        r = np.asarray(self.rotation).T
        return RigidTransform(tuple(map(tuple, r)), tuple(-r @ np.asarray(self.translation_m)),
                              self.rms_m, self.n_points)

    def to_dict(self) -> dict:
        return {"rotation": [list(row) for row in self.rotation],
                "translation_m": list(self.translation_m), "rms_m": self.rms_m,
                "n_points": self.n_points}

    @classmethod
    def from_dict(cls, data: dict) -> RigidTransform:
        if not isinstance(data, dict):
            raise ValueError("must be a table with rotation and translation_m")
        unknown = set(data) - {"rotation", "translation_m", "rms_m", "n_points"}
        if unknown:
            raise ValueError(f"unknown field(s) {sorted(unknown)}")
        if "rotation" not in data or "translation_m" not in data:
            raise ValueError("needs rotation (3x3) and translation_m (3)")
        return cls(tuple(tuple(row) for row in data["rotation"]), tuple(data["translation_m"]),
                   float(data.get("rms_m", 0.0)), int(data.get("n_points", 0)))

    def to_toml(self) -> str:
        """The ``[calibration.registration]`` table for a rig file."""
        rows = ", ".join("[" + ", ".join(f"{x:.9f}" for x in row) + "]" for row in self.rotation)
        t = ", ".join(f"{x:.6f}" for x in self.translation_m)
        return ("[calibration.registration]\n"
                f"rotation = [{rows}]\n"
                f"translation_m = [{t}]\n"
                f"rms_m = {self.rms_m:.6f}\n"
                f"n_points = {self.n_points}\n")


def fit_rigid(digitizer_points_m: Sequence, base_points_m: Sequence) -> RigidTransform:
    """Least-squares rotation + translation taking digitizer points onto base points.

    Needs >= 3 corresponding, non-collinear points; raises RegistrationError otherwise.
    """
    d = np.asarray(digitizer_points_m, dtype=float)
    b = np.asarray(base_points_m, dtype=float)
    if d.ndim != 2 or d.shape[1] != 3 or b.shape != d.shape:
        raise RegistrationError(f"need two (N, 3) arrays of corresponding points, got shapes "
                                f"{d.shape} and {b.shape}")
    if d.shape[0] < 3:
        raise RegistrationError(f"need at least 3 reference points, got {d.shape[0]}")
    if not (np.all(np.isfinite(d)) and np.all(np.isfinite(b))):
        raise RegistrationError("reference points must be finite")
    dc, bc = d.mean(axis=0), b.mean(axis=0)
    for name, pts in (("digitizer", d - dc), ("base", b - bc)):
        s = np.linalg.svd(pts, compute_uv=False)
        if s.size < 2 or s[1] < MIN_SPREAD_M:
            raise RegistrationError(
                f"{name} reference points are collinear or coincident (second singular value "
                f"{s[1] if s.size > 1 else 0:.2e} m < {MIN_SPREAD_M} m): touch points that span "
                "a plane")
    h = (d - dc).T @ (b - bc)
    u, _, vt = np.linalg.svd(h)
    fix = np.diag([1.0, 1.0, math.copysign(1.0, np.linalg.det(vt.T @ u.T))])
    r = vt.T @ fix @ u.T
    t = bc - r @ dc
    residual = d @ r.T + t - b
    rms = float(np.sqrt(np.mean(np.sum(residual ** 2, axis=1))))
    return RigidTransform(tuple(map(tuple, r)), tuple(t), rms, int(d.shape[0]))
