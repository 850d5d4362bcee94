"""The static Cosserat (Kirchhoff) rod model of the BR² arm, solved for many pressures at once.

Specification: ``docs/model.md``. The arm is an inextensible, unshearable rod clamped at the
origin, hanging along -Z. Pressure enters only as a body-frame rest strain
``u* = (kappa(P_b), c * u*_z, +tau(P_r1) or -tau(P_r2))``; gravity and the tip load are dead
loads, so the internal force is closed form, ``n(s) = (0, 0, -(m_load + mu (L - s)) g)``.

Why it is fast: with a vertical internal force, ``m' = -(R e3) x n`` has no z component, so
``m_z`` is zero along the whole arm and the shooting problem has two unknowns, ``m_x(0)`` and
``m_y(0)``. Every point of a batch is integrated together with fixed-step RK4 (directors stored
as separate (3, N) arrays, so each arithmetic operation is one vectorised NumPy call), and
Newton's method uses a finite-difference Jacobian stacked into the same batch. Points are solved
along a loading path (continuation in pressure from the straight hanging arm), which follows the
physical branch on soft parameter sets.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from br2lab.units import BEND_MAX_KPA, KPA_PER_PSI, ROT_MAX_KPA

MODEL_VERSION = "br2-kirchhoff-rod/1"
"""Bumped whenever the equations or the solver change what a tip position is."""

LOAD_MAX_G = 50.0
"""Largest tip load the model accepts. Beyond this (almost the arm's own weight) the soft arm
folds over and one static branch no longer describes what a lab would see."""

E3 = np.array([0.0, 0.0, 1.0])
R0 = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
"""Body frame at the base, columns d1, d2, d3 (``docs/model.md``): d3 = -Z is the centreline
tangent."""


class ModelInputError(ValueError):
    """A pressure or load the model refuses; the message names the field, value and limit."""


class RodSolverError(RuntimeError):
    """The rod solver did not converge at these parameters (a model it cannot solve)."""


PARAM_UNITS = {
    "length_m": "m", "bend_stiffness_nm2": "N m^2", "twist_stiffness_nm2": "N m^2",
    "mass_per_length_kg_m": "kg/m", "kappa_max_per_m": "1/m", "tau_max_rad_per_m": "rad/m",
    "bend_ref_kpa": "kPa", "rot_ref_kpa": "kPa", "bend_exponent": "1",
    "twist_saturation_per_kpa": "1/kPa", "stiffening_bend_per_kpa": "1/kPa",
    "stiffening_rot_per_kpa": "1/kPa", "coupling": "1", "gravity_m_s2": "m/s^2",
    "bend_offset_kpa": "kPa", "rot1_offset_kpa": "kPa", "rot2_offset_kpa": "kPa",
    "rot1_gain": "1", "rot2_gain": "1", "bend_play_kpa": "kPa", "rot1_play_kpa": "kPa",
    "rot2_play_kpa": "kPa", "base_tilt_x_rad": "rad", "base_tilt_y_rad": "rad",
    "tip_mass_g": "g",
}
"""The unit of every ``RodParams`` field, as model files write it (``tests/physics`` checks
that every field has one)."""

EXTENSIONS = {
    "bend_offset_kpa": 0.0, "rot1_offset_kpa": 0.0, "rot2_offset_kpa": 0.0, "rot1_gain": 1.0,
    "rot2_gain": 1.0, "bend_play_kpa": 0.0, "rot1_play_kpa": 0.0, "rot2_play_kpa": 0.0,
    "base_tilt_x_rad": 0.0, "base_tilt_y_rad": 0.0, "tip_mass_g": 0.0,
}
"""The extended family's fields and their identity values."""

EXTENSION_RANGES = {
    "bend_offset_kpa": (-30.0, 40.0), "rot1_offset_kpa": (-30.0, 40.0),
    "rot2_offset_kpa": (-30.0, 40.0), "rot1_gain": (0.5, 2.0), "rot2_gain": (0.5, 2.0),
    "bend_play_kpa": (0.0, 30.0), "rot1_play_kpa": (0.0, 30.0), "rot2_play_kpa": (0.0, 30.0),
    "base_tilt_x_rad": (-0.2, 0.2), "base_tilt_y_rad": (-0.2, 0.2), "tip_mass_g": (0.0, 50.0),
}
"""What a fit or a rig file may set them to: a dead zone of a few tens of kPa, FREEs within a
factor of two of each other, a base within about 11 degrees of level."""


class Plausible(NamedTuple):
    low: float
    high: float
    why: str


PLAUSIBLE: dict[str, Plausible] = {
    "length_m": Plausible(0.2, 0.45, "the BR² is 0.31 m; an arm of another length is another "
                                     "design, and past 0.45 m a 50 g load folds it over"),
    "bend_stiffness_nm2": Plausible(0.006, 0.06, "0.01-0.04 N m² for a bundle of three FREEs "
                                                 "(docs/model.md); below 0.006 a 50 g load folds "
                                                 "the arm over and the solver finds no "
                                                 "equilibrium"),
    "twist_stiffness_nm2": Plausible(0.004, 0.06, "0.008-0.03 N m² for the bundle, with a "
                                                  "factor of two of margin"),
    "mass_per_length_kg_m": Plausible(0.08, 0.45, "weighed: 0.15-0.30 kg/m for a 0.31 m arm of "
                                                  "40-90 g, with margin"),
    "kappa_max_per_m": Plausible(2.0, 15.0, "a FREE that bends 35° to 270° over the arm at its "
                                            "reference pressure (the nominal 137°)"),
    "tau_max_rad_per_m": Plausible(1.0, 12.0, "a tip twist of 18° to 210° at the reference "
                                              "pressure (the nominal 92°)"),
    "bend_ref_kpa": Plausible(85.0, 345.0, "within a factor of two of the bending FREE's limit "
                                           "(25 psi), where kappa_max is measured"),
    "rot_ref_kpa": Plausible(95.0, 390.0, "within a factor of two of the rotating FREEs' limit "
                                          "(28 psi)"),
    "bend_exponent": Plausible(0.7, 2.0, "FREE bending is linear to slightly super-linear "
                                         "(1-1.3)"),
    "twist_saturation_per_kpa": Plausible(0.0, 0.05, "0 is linear; 0.05 /kPa saturates within "
                                                     "the first 40 kPa"),
    "stiffening_bend_per_kpa": Plausible(-0.002, 0.01, "at most 2.7 times as stiff at the limit; "
                                                       "softening by a third at most"),
    "stiffening_rot_per_kpa": Plausible(-0.002, 0.01, "the same for the rotating FREEs"),
    "coupling": Plausible(-1.0, 1.0, "twist bends the arm about d2 no more than it twists it"),
    "gravity_m_s2": Plausible(9.76, 9.84, "Earth's surface, from the equator to the poles "
                                          "(9.78-9.83 m/s²)"),
    **{name: Plausible(low, high, "a dead zone of a few tens of kPa, FREEs within a factor of "
                                  "two of each other, a base within about 11° of level, a tip "
                                  "mass within the model's loads")
       for name, (low, high) in EXTENSION_RANGES.items()},
}
"""Where each rod parameter of a real BR² arm lies, and why: what a rig file's ``[arm]`` may
set (``check_plausible``) and where a fit may go (``br2lab.control.calibration.BOUNDS``). Wide
around what an arm is measured to be, narrow enough that the model solves what a lab would do
(``RodParams`` itself only refuses what is not physical: the analytical checks turn gravity
off)."""

MAX_SAG = 20.0
"""The largest weight an arm may hold up against its bending stiffness, (mu L + 50 g) g L² / EI
(the nominal arm: 7): past 20 a long or soft arm bent under a 50 g load needs thousands of
solver iterations a point (seconds for a plan or a simulated reading), past about 30 the solver
finds no equilibrium (the arm folds over), though each parameter alone is plausible."""
MAX_BEND_RAD = 1.5 * math.pi
"""The largest bend of the whole arm at the bending FREE's limit, kappa L (the nominal 137°):
past 270° the tip curls back into the base."""


def check_plausible(params: RodParams) -> None:
    """``ValueError`` naming the first parameter of ``params`` outside ``PLAUSIBLE`` (or the
    parameters of a combination past ``MAX_SAG`` or ``MAX_BEND_RAD``)."""
    for name, (low, high, why) in PLAUSIBLE.items():
        value = getattr(params, name)
        if not low <= value <= high:
            raise ValueError(f"{name} = {value:g} is outside the plausible range [{low:g}, "
                             f"{high:g}] {PARAM_UNITS[name]}: {why}")
    p = params
    sag = ((p.mass_per_length_kg_m * p.length_m + LOAD_MAX_G * 1e-3) * p.gravity_m_s2
           * p.length_m ** 2 / p.bend_stiffness_nm2)
    if sag > MAX_SAG:
        raise ValueError(f"length_m, mass_per_length_kg_m and bend_stiffness_nm2: the weight "
                         f"the arm holds against its stiffness, (mu L + {LOAD_MAX_G:g} g) g L² "
                         f"/ EI = {sag:.0f}, is more than {MAX_SAG:g} (the nominal arm: 7): a "
                         f"{LOAD_MAX_G:g} g load folds it over")
    bend_eff = float(p.effective_kpa(np.array([BEND_MAX_KPA]), np.zeros(1), np.zeros(1))[0][0])
    bend = float(p.rest_curvature(np.array([bend_eff]))[0]) * p.length_m
    if bend > MAX_BEND_RAD:
        raise ValueError(f"kappa_max_per_m, bend_ref_kpa, bend_exponent and length_m: the arm "
                         f"bends {math.degrees(bend):.0f}° at the bending limit, more than "
                         f"{math.degrees(MAX_BEND_RAD):.0f}° (the nominal 137°): its tip would "
                         "curl back into the base")


@dataclass(frozen=True)
class RodParams:
    """Every physical parameter of the arm, with its unit. Defaults: ``docs/model.md``'s table.

    Validated when built: a non-physical value raises ``ValueError`` naming the field.
    """

    length_m: float = 0.31
    """Arm length L."""
    bend_stiffness_nm2: float = 0.015
    """Bundle bending stiffness EI (N m^2)."""
    twist_stiffness_nm2: float = 0.012
    """Bundle torsional stiffness GJ (N m^2)."""
    mass_per_length_kg_m: float = 0.20
    """Mass per length mu (kg/m)."""
    kappa_max_per_m: float = 7.7
    """Rest curvature at the reference bending pressure (1/m)."""
    tau_max_rad_per_m: float = 5.2
    """Rest twist at the reference rotating pressure (rad/m)."""
    bend_ref_kpa: float = 25.0 * KPA_PER_PSI
    """Bending pressure at which the rest curvature is kappa_max (25 psi)."""
    rot_ref_kpa: float = 28.0 * KPA_PER_PSI
    """Rotating pressure at which the rest twist is tau_max (28 psi)."""
    bend_exponent: float = 1.0
    """a in kappa(P) = kappa_max (P / P_ref)^a; FREE bending is linear to slightly super-linear."""
    twist_saturation_per_kpa: float = 0.0
    """k in tau(P) = tau_max tanh(k P) / tanh(k P_ref); 0 means linear."""
    stiffening_bend_per_kpa: float = 0.0
    """beta_b in K(P) = K0 (1 + beta_b P_b + beta_r P_r)."""
    stiffening_rot_per_kpa: float = 0.0
    """beta_r in K(P) = K0 (1 + beta_b P_b + beta_r P_r)."""
    coupling: float = 0.0
    """c in u*_y = c u*_z: bending about d2 induced by twist."""
    gravity_m_s2: float = 9.81
    """Magnitude of gravity; 0 turns it off (the analytical checks use that)."""

    # -- what a real arm adds (docs/model.md, "What a real arm adds"). Each at its identity
    #    value leaves the model, and its hash, exactly as without it. --
    bend_offset_kpa: float = 0.0
    """P0 of the bending FREE: it feels g (P - P0) above P0 and nothing below (a dead zone
    when > 0; < 0 for a regulator that delivers more than it is told)."""
    rot1_offset_kpa: float = 0.0
    """P0 of the first rotating FREE."""
    rot2_offset_kpa: float = 0.0
    """P0 of the second rotating FREE."""
    rot1_gain: float = 1.0
    """g of the first rotating FREE: unequal rotating FREEs twist unequally."""
    rot2_gain: float = 1.0
    """g of the second rotating FREE."""
    bend_play_kpa: float = 0.0
    """Hysteresis of the bending FREE: half-width of a play operator on its pressure."""
    rot1_play_kpa: float = 0.0
    """Hysteresis of the first rotating FREE."""
    rot2_play_kpa: float = 0.0
    """Hysteresis of the second rotating FREE."""
    base_tilt_x_rad: float = 0.0
    """The base mount's rotation about X relative to gravity (a base mounted a degree off)."""
    base_tilt_y_rad: float = 0.0
    """The base mount's rotation about Y relative to gravity."""
    tip_mass_g: float = 0.0
    """A mass always at the tip besides the load (the digitizer's stylus, a marker)."""

    def __post_init__(self) -> None:
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or \
                    not math.isfinite(value):
                raise ValueError(f"RodParams.{field.name} must be a finite number, got {value!r}")
        positive = ("length_m", "bend_stiffness_nm2", "twist_stiffness_nm2", "bend_ref_kpa",
                    "rot_ref_kpa", "bend_exponent")
        for name in positive:
            if getattr(self, name) <= 0:
                raise ValueError(f"RodParams.{name} must be > 0, got {getattr(self, name)}")
        non_negative = ("mass_per_length_kg_m", "kappa_max_per_m", "tau_max_rad_per_m",
                        "twist_saturation_per_kpa", "gravity_m_s2")
        for name in non_negative:
            if getattr(self, name) < 0:
                raise ValueError(f"RodParams.{name} must be >= 0, got {getattr(self, name)}")
        for name, (low, high) in EXTENSION_RANGES.items():
            if not low <= getattr(self, name) <= high:
                raise ValueError(f"RodParams.{name} = {getattr(self, name)!r} is outside "
                                 f"[{low}, {high}]")
        bend_eff, rot1_eff, rot2_eff = (float(v[0]) for v in self.effective_kpa(
            np.array([BEND_MAX_KPA]), np.array([ROT_MAX_KPA]), np.array([ROT_MAX_KPA])))
        rot_eff = max(rot1_eff, rot2_eff)
        stiffness_factor = min(1.0,
                               1.0 + self.stiffening_bend_per_kpa * bend_eff,
                               1.0 + self.stiffening_rot_per_kpa * rot_eff,
                               1.0 + self.stiffening_bend_per_kpa * bend_eff
                               + self.stiffening_rot_per_kpa * rot_eff)
        if stiffness_factor <= 0:
            raise ValueError(
                "RodParams.stiffening_bend_per_kpa / stiffening_rot_per_kpa make the stiffness "
                f"factor 1 + beta_b P_b + beta_r P_r = {stiffness_factor:.3g} <= 0 within the "
                f"pressure limits ({BEND_MAX_KPA} / {ROT_MAX_KPA} kPa)")

    def to_dict(self) -> dict[str, float]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> RodParams:
        unknown = set(data) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise ValueError(f"RodParams: unknown field(s) {sorted(unknown)}")
        return cls(**data)

    def hash(self) -> str:
        """A short stable digest of the parameters and model version (cache keys, policy cards).

        Extensions at their identity value are left out, so a model that does not use them
        keeps the hash it had before they existed (and its caches and policies with it)."""
        values = {k: v for k, v in self.to_dict().items()
                  if not (k in EXTENSIONS and v == EXTENSIONS[k])}
        payload = json.dumps({"model": MODEL_VERSION, **values}, sort_keys=True)
        return hashlib.sha256(payload.encode()).hexdigest()[:16]

    @property
    def plays_kpa(self) -> tuple[float, float, float]:
        """The play half-widths (bend, rot1, rot2): nonzero means the tip depends on the path."""
        return (self.bend_play_kpa, self.rot1_play_kpa, self.rot2_play_kpa)

    @property
    def base_tilt(self) -> np.ndarray:
        """The rotation from the base mount's frame to the gravity-aligned frame the rod is
        solved in: Rx(tilt_x) Ry(tilt_y)."""
        cx, sx = math.cos(self.base_tilt_x_rad), math.sin(self.base_tilt_x_rad)
        cy, sy = math.cos(self.base_tilt_y_rad), math.sin(self.base_tilt_y_rad)
        rx = np.array([[1.0, 0.0, 0.0], [0.0, cx, -sx], [0.0, sx, cx]])
        ry = np.array([[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]])
        return rx @ ry

    def effective_kpa(self, bend_kpa, rot1_kpa, rot2_kpa):
        """The pressures the FREEs feel, g (P - P0) above P0 (0 below, and 0 when vented), for
        pressures already through the play (``play``)."""
        out = []
        for p, offset, gain in ((bend_kpa, self.bend_offset_kpa, 1.0),
                                (rot1_kpa, self.rot1_offset_kpa, self.rot1_gain),
                                (rot2_kpa, self.rot2_offset_kpa, self.rot2_gain)):
            p = np.asarray(p, dtype=float)
            if offset == 0.0 and gain == 1.0:
                out.append(p)
            else:
                out.append(np.where(p > 0.0, gain * np.maximum(p - offset, 0.0), 0.0))
        return tuple(out)

    # -- constitutive laws -------------------------------------------------------------------

    def rest_curvature(self, bend_kpa: np.ndarray) -> np.ndarray:
        """kappa(P_b) in 1/m."""
        ratio = np.asarray(bend_kpa) / self.bend_ref_kpa
        return self.kappa_max_per_m * ratio ** self.bend_exponent

    def rest_twist(self, rot_kpa: np.ndarray) -> np.ndarray:
        """tau(P_r) in rad/m, for one rotating FREE (positive: the rot1 handedness)."""
        p = np.asarray(rot_kpa, dtype=float)
        k = self.twist_saturation_per_kpa
        if k == 0.0:
            return self.tau_max_rad_per_m * p / self.rot_ref_kpa
        return self.tau_max_rad_per_m * np.tanh(k * p) / math.tanh(k * self.rot_ref_kpa)

    def stiffness_factor(self, bend_kpa: np.ndarray, rot_kpa: np.ndarray) -> np.ndarray:
        """1 + beta_b P_b + beta_r P_r, the pressure stiffening of both EI and GJ."""
        return (1.0 + self.stiffening_bend_per_kpa * np.asarray(bend_kpa)
                + self.stiffening_rot_per_kpa * np.asarray(rot_kpa))


@dataclass(frozen=True)
class Solution:
    """Equilibria of a batch: tips, base moments and how well each was solved."""

    tip_m: np.ndarray
    """(N, 3) tip positions in the world frame."""
    base_moment_nm: np.ndarray
    """(N, 2) the shooting unknowns m_x(0), m_y(0)."""
    residual_nm: np.ndarray
    """(N,) |m(L)| at the solution."""
    iterations: int
    """Newton iterations taken, summed over continuation stages."""


def validate_pressures(bend_kpa, rot1_kpa, rot2_kpa=0.0, load_g=0.0):
    """Broadcast inputs to flat float arrays; raise ModelInputError naming any bad value.

    The rotating FREEs are opposite-handed: pressurising both at once twists the arm against
    itself, which the paper never does and which the model has not been fitted for, so it is
    refused (a point with rot1 > 0 and rot2 > 0).
    """
    arrays = np.broadcast_arrays(*(np.asarray(v, dtype=float)
                                   for v in (bend_kpa, rot1_kpa, rot2_kpa, load_g)))
    bend, rot1, rot2, load = (a.reshape(-1) for a in arrays)
    for name, values, limit in (("bend", bend, BEND_MAX_KPA), ("rot1", rot1, ROT_MAX_KPA),
                                ("rot2", rot2, ROT_MAX_KPA)):
        _check_range(f"{name}_kpa", values, 0.0, limit, "kPa")
    _check_range("load_g", load, 0.0, LOAD_MAX_G, "g")
    both = (rot1 > 0) & (rot2 > 0)
    if both.any():
        i = int(np.argmax(both))
        raise ModelInputError(
            f"rot1_kpa and rot2_kpa: both rotating FREEs pressurised at once (rot1 = {rot1[i]} "
            f"kPa, rot2 = {rot2[i]} kPa at index {i}); use one rotating FREE per point, the "
            "other at 0")
    return bend, rot1, rot2, load


def _check_range(field: str, values: np.ndarray, low: float, high: float, unit: str) -> None:
    bad = ~np.isfinite(values) | (values < low) | (values > high)
    if bad.any():
        i = int(np.argmax(bad))
        raise ModelInputError(
            f"{field} = {float(values[i])!r} at index {i} is outside [{low}, {high}] {unit}"
            if np.isfinite(values[i])
            else f"{field} = {float(values[i])!r} at index {i} is not finite")


class BR2Model:
    """The arm's statics: pressures (kPa) and tip load (g) in, tip positions (m) out.

    ``n_steps`` RK4 steps along the arm (20 is accurate to micrometres), Newton to ``tol`` N m on
    |m(L)| in at most ``max_iterations`` per stage; points that do not converge from the rigid
    guess are re-solved by continuation in pressure with up to ``max_stages`` stages.
    ``first_stages`` > 1 forces continuation from the start (the tests check it changes nothing).
    """

    def __init__(self, params: RodParams | None = None, *, n_steps: int = 20, tol: float = 1e-9,
                 first_stages: int = 1, max_stages: int = 64, max_iterations: int = 30):
        if n_steps < 2:
            raise ValueError(f"n_steps must be >= 2, got {n_steps}")
        self.params = params or RodParams()
        self.n_steps = n_steps
        self.tol = tol
        self.first_stages = first_stages
        self.max_stages = max_stages
        self.max_iterations = max_iterations

    def hash(self) -> str:
        """Digest of the parameters and of the discretisation (what a tip table depends on)."""
        payload = f"{self.params.hash()}:{self.n_steps}:{self.tol}"
        return hashlib.sha256(payload.encode()).hexdigest()[:16]

    # -- public API ------------------------------------------------------------------------

    def tip_positions(self, bend_kpa, rot1_kpa, rot2_kpa=0.0, load_g=0.0) -> np.ndarray:
        """(N, 3) tip positions in metres, in the base mount's frame; inputs are scalars or
        arrays that broadcast. Pressures are taken as the FREEs hold them after their play:
        for a model with hysteresis and a sequence of pressures, use ``tip_path``."""
        return self.solve(bend_kpa, rot1_kpa, rot2_kpa, load_g).tip_m

    def tip_path(self, bend_kpa, rot1_kpa, rot2_kpa, load_g=0.0, start_kpa=None) -> np.ndarray:
        """(N, 3) tips along a sequence of pressures applied in order (from vented, or from
        ``start_kpa``, the play's state): hysteresis makes each tip depend on the path."""
        bend, rot1, rot2 = (np.broadcast_to(np.asarray(v, dtype=float), np.shape(bend_kpa))
                            for v in (bend_kpa, rot1_kpa, rot2_kpa))
        held = play(np.stack([bend, rot1, rot2], axis=-1).reshape(-1, 3), self.params.plays_kpa,
                    start_kpa)
        return self.tip_positions(held[:, 0], held[:, 1], held[:, 2], load_g)

    def backbone(self, bend_kpa, rot1_kpa, rot2_kpa=0.0, load_g=0.0) -> np.ndarray:
        """(N, n_steps + 1, 3) positions along the arm, base first, for plotting."""
        cols = self._columns([self.params], *validate_pressures(bend_kpa, rot1_kpa, rot2_kpa,
                                                                 load_g))
        solution = self._solve(cols)
        return self._to_base(self._integrate(solution.base_moment_nm, cols, keep_path=True)[1],
                             cols)

    def solve(self, bend_kpa, rot1_kpa, rot2_kpa=0.0, load_g=0.0) -> Solution:
        """Validate, then solve every point of the batch; raises RodSolverError (a RuntimeError)
        if Newton fails."""
        return self._solve(self._columns([self.params], *validate_pressures(
            bend_kpa, rot1_kpa, rot2_kpa, load_g)))

    def tips_for_params(self, params: list[RodParams], bend_kpa, rot1_kpa, rot2_kpa,
                        load_g) -> np.ndarray:
        """(len(params), N, 3): the tips of N points under each parameter set, solved as one
        batch (a fit's finite-difference Jacobian is one call). Pressures and loads are (N,),
        shared by every set, or (len(params), N), one row per set (a set's own play). The sets
        must share the arm's length (the integration step)."""
        n = np.shape(bend_kpa)[-1] if np.ndim(bend_kpa) else 1
        return self.solve_for_params(params, bend_kpa, rot1_kpa, rot2_kpa,
                                     load_g).tip_m.reshape(len(params), n, 3)

    def solve_for_params(self, params: list[RodParams], bend_kpa, rot1_kpa, rot2_kpa, load_g,
                         guess_nm: np.ndarray | None = None) -> Solution:
        """``tips_for_params`` with the whole solution (columns set-major); ``guess_nm``
        (len(params) * N, 2) base moments to start Newton from instead of the rigid guess
        (points that do not converge from it are solved the usual way)."""
        if len({q.length_m for q in params}) != 1:
            raise ValueError("params: every parameter set of a batch needs the same length_m")
        s = len(params)
        rows = [np.broadcast_to(np.asarray(v, dtype=float), np.broadcast_shapes(
            *(np.shape(x) for x in (bend_kpa, rot1_kpa, rot2_kpa, load_g)))) for v in
            (bend_kpa, rot1_kpa, rot2_kpa, load_g)]
        rows = [np.broadcast_to(r, (s, r.shape[-1])) if r.ndim == 1 else r for r in rows]
        if any(r.shape[0] != s for r in rows):
            raise ValueError(f"pressures: (N,) or ({s}, N) arrays, got {rows[0].shape}")
        n = rows[0].shape[1]
        bend, rot1, rot2, load = validate_pressures(*(r.reshape(-1) for r in rows))
        cols = self._columns(params, bend, rot1, rot2, load, group=np.repeat(np.arange(s), n))
        return self._solve(cols, guess_nm)

    # -- internals ---------------------------------------------------------------------------

    def _columns(self, params: list[RodParams], bend, rot1, rot2, load,
                 group: np.ndarray | None = None) -> _Columns:
        """Everything the integration needs per column (point): the rest strain and compliance
        at the effective pressures, the total tip load, the arm's weight per length and the
        initial directors of the tilted base. Column i uses ``params[group[i]]``."""
        n = bend.size
        group = np.zeros(n, dtype=np.int64) if group is None else group
        rest, kinv = np.empty((3, n)), np.empty((3, n))
        load_n, weight_arm, r0 = np.empty(n), np.empty(n), np.empty((9, n))
        for g, p in enumerate(params):
            i = np.flatnonzero(group == g)
            if i.size == 0:
                continue
            eb, e1, e2 = p.effective_kpa(bend[i], rot1[i], rot2[i])
            twist = p.rest_twist(e1) - p.rest_twist(e2)
            rest[:, i] = np.stack([p.rest_curvature(eb), p.coupling * twist, twist])
            factor = p.stiffness_factor(eb, e1 + e2)
            kinv[:, i] = np.stack([1.0 / (p.bend_stiffness_nm2 * factor),
                                   1.0 / (p.bend_stiffness_nm2 * factor),
                                   1.0 / (p.twist_stiffness_nm2 * factor)])
            load_n[i] = (load[i] + p.tip_mass_g) * 1e-3 * p.gravity_m_s2
            weight_arm[i] = p.mass_per_length_kg_m * p.gravity_m_s2
            r0[:, i] = (p.base_tilt @ R0).T.reshape(9, 1)   # rows d1, d2, d3 = columns
        tilted = [g for g, p in enumerate(params) if p.base_tilt_x_rad or p.base_tilt_y_rad]
        return _Columns(rest, kinv, load_n, weight_arm, r0,
                        np.asarray([p.base_tilt for p in params])[group] if tilted else None)

    @staticmethod
    def _to_base(positions: np.ndarray, cols: _Columns) -> np.ndarray:
        """Positions (N, ..., 3) from the gravity frame the rod is solved in to the base
        mount's frame (the frame the digitizer is registered to): p_base = T^T p."""
        if cols.tilt is None:
            return positions
        return np.einsum("nji,n...j->n...i", cols.tilt, positions)

    def _solve(self, cols: _Columns, guess_nm: np.ndarray | None = None) -> Solution:
        """Newton from the rigid guess (or from ``guess_nm``); points that fail are re-solved
        by continuation in pressure (u* -> s u*, s = 1/k .. 1) with k doubling up to
        ``max_stages``."""
        n = cols.size
        m0 = np.zeros((n, 2))
        residual = np.full(n, np.inf)
        todo = np.arange(n)
        iterations = 0
        stages = self.first_stages
        if guess_nm is not None:
            m0, residual, converged, iterations = self._newton(
                np.asarray(guess_nm, dtype=float).reshape(n, 2), cols)
            todo = np.flatnonzero(~converged)
        while todo.size:
            if stages > self.max_stages:
                worst = int(todo[np.argmax(residual[todo])])
                raise RodSolverError(
                    f"rod solver did not converge for {todo.size} point(s) even with "
                    f"{self.max_stages} continuation stages (worst |m(L)| = "
                    f"{residual[worst]:.3g} N m at index {worst})")
            sub = cols.take(todo)
            guess = self._rigid_guess(sub.scaled(1.0 / stages))
            ok = np.ones(todo.size, dtype=bool)
            for stage in range(1, stages + 1):
                guess, res, converged, its = self._newton(guess, sub.scaled(stage / stages))
                iterations += its
                ok &= converged
            m0[todo], residual[todo] = guess, res
            todo = todo[~ok]
            stages *= 2
        tips = self._to_base(self._integrate(m0, cols)[0], cols)
        return Solution(tip_m=tips, base_moment_nm=m0, residual_nm=residual,
                        iterations=iterations)

    def _rigid_guess(self, cols: _Columns) -> np.ndarray:
        """m(0) that holds the unloaded rest shape (the helix of u*) against its dead loads.

        m(0) = p(L) x F_tip + mu g-weighted integral of p ds: the moment balance of the whole arm.
        """
        p = self.params
        n = cols.size
        _, path, _ = self._integrate(np.zeros((n, 2)), cols.rigid(), keep_path=True)
        h = p.length_m / self.n_steps
        w = np.full(self.n_steps + 1, h)
        w[[0, -1]] = h / 2
        first_moment = np.einsum("s,nsk->nk", w, path)          # integral of p ds
        force = -cols.load_n                                      # F_tip z component
        arm = -cols.weight_arm                                    # distributed f z component
        tip = path[:, -1]
        # (a x (0,0,fz))_xy = (a_y fz, -a_x fz)
        mx = tip[:, 1] * force + first_moment[:, 1] * arm
        my = -tip[:, 0] * force - first_moment[:, 0] * arm
        return np.stack([mx, my], axis=1)

    def _newton(self, m0, cols: _Columns):
        """Solve m(L)(m0) = 0 for every column: one finite-difference Jacobian stacked into the
        batch, then Broyden updates of each 2 x 2 Jacobian (one integration per iteration).
        Returns the moments, residuals, a converged mask and the iterations taken."""
        n = m0.shape[0]
        h = 1e-7
        m0 = m0.copy()
        trial = np.concatenate([m0, m0 + [h, 0.0], m0 + [0.0, h]])
        tile = np.concatenate([np.arange(n)] * 3)
        end_moment = self._integrate(trial, cols.take(tile))[2]
        r = end_moment[:n]
        jac = np.stack([(end_moment[n:2 * n] - r) / h, (end_moment[2 * n:] - r) / h], axis=2)
        residual = np.hypot(r[:, 0], r[:, 1])
        active = np.flatnonzero(residual > self.tol)
        r_active = r[active]
        iterations = 1
        while active.size and iterations < self.max_iterations:
            iterations += 1
            step = -np.linalg.solve(jac[active], r_active[:, :, None])[:, :, 0]
            size = np.hypot(step[:, 0], step[:, 1])
            cap = 0.05  # N m: about half the largest gravity moment; keeps Newton on its branch
            step *= np.minimum(1.0, cap / np.maximum(size, 1e-300))[:, None]
            m0[active] += step
            r_new = self._integrate(m0[active], cols.take(active))[2]
            # Broyden's good update: J += (dr - J dx) dx^T / (dx^T dx)
            dr = r_new - r_active
            jdx = np.einsum("nij,nj->ni", jac[active], step)
            denom = np.maximum(np.einsum("ni,ni->n", step, step), 1e-300)
            jac[active] += np.einsum("ni,nj->nij", dr - jdx, step) / denom[:, None, None]
            norm = np.hypot(r_new[:, 0], r_new[:, 1])
            residual[active] = norm
            keep = norm > self.tol
            active, r_active = active[keep], r_new[keep]
        converged = residual <= self.tol
        return m0, residual, converged, iterations

    def _integrate(self, m0, cols: _Columns, keep_path: bool = False):
        """RK4 from the base to the tip for every column, in the gravity frame. Returns tips
        (N, 3), the path (N, n_steps + 1, 3) when asked, and m(L) (N, 2)."""
        p = self.params
        n = m0.shape[0]
        length = p.length_m
        h = length / self.n_steps
        weight_tip, weight_arm = cols.load_n, cols.weight_arm     # N, N/m per column
        us1, us2, us3 = cols.rest
        k1inv, k2inv, k3inv = cols.kinv

        def derivative(s, y):
            # y rows: p(3) d1(3) d2(3) d3(3) m_xy(2); n(s) = (0, 0, nz)
            d1x, d1y, d1z, d2x, d2y, d2z, d3x, d3y, d3z, mx, my = y[3:]
            u1 = us1 + (d1x * mx + d1y * my) * k1inv
            u2 = us2 + (d2x * mx + d2y * my) * k2inv
            u3 = us3 + (d3x * mx + d3y * my) * k3inv
            nz = -(weight_tip + weight_arm * (length - s))
            return np.stack([
                d3x, d3y, d3z,
                u3 * d2x - u2 * d3x, u3 * d2y - u2 * d3y, u3 * d2z - u2 * d3z,
                u1 * d3x - u3 * d1x, u1 * d3y - u3 * d1y, u1 * d3z - u3 * d1z,
                u2 * d1x - u1 * d2x, u2 * d1y - u1 * d2y, u2 * d1z - u1 * d2z,
                -d3y * nz, d3x * nz,
            ])

        y = np.zeros((14, n))
        y[3:12] = cols.r0
        y[12:14] = m0.T
        path = [y[0:3].T.copy()] if keep_path else None
        s = 0.0
        for _ in range(self.n_steps):
            k1 = derivative(s, y)
            k2 = derivative(s + h / 2, y + (h / 2) * k1)
            k3 = derivative(s + h / 2, y + (h / 2) * k2)
            k4 = derivative(s + h, y + h * k3)
            y = y + (h / 6) * (k1 + 2 * k2 + 2 * k3 + k4)
            s += h
            if keep_path:
                path.append(y[0:3].T.copy())
        return y[0:3].T.copy(), (np.stack(path, axis=1) if keep_path else None), y[12:14].T.copy()


@dataclass(frozen=True)
class _Columns:
    """Per-column inputs of the batched integration (see ``BR2Model._columns``)."""

    rest: np.ndarray         # (3, N) rest strain u*
    kinv: np.ndarray         # (3, N) compliance 1/EI, 1/EI, 1/GJ
    load_n: np.ndarray       # (N,) tip weight, N
    weight_arm: np.ndarray   # (N,) arm weight per length, N/m
    r0: np.ndarray           # (9, N) initial directors d1, d2, d3 (tilted base)
    tilt: np.ndarray | None  # (N, 3, 3) base tilt per column, None when no column is tilted

    @property
    def size(self) -> int:
        return self.rest.shape[1]

    def take(self, index: np.ndarray) -> _Columns:
        return _Columns(self.rest[:, index], self.kinv[:, index], self.load_n[index],
                        self.weight_arm[index], self.r0[:, index],
                        None if self.tilt is None else self.tilt[index])

    def scaled(self, factor: float) -> _Columns:
        """The rest strain scaled (continuation in pressure)."""
        return dataclasses.replace(self, rest=self.rest * factor)

    def rigid(self) -> _Columns:
        """No compliance: the unloaded rest shape (the rigid guess's helix)."""
        return dataclasses.replace(self, kinv=np.zeros_like(self.kinv))


def play(pressures_kpa: np.ndarray, half_widths_kpa, start_kpa=None) -> np.ndarray:
    """The play (backlash) operator along a sequence of pressures (T, 3), per actuator: the
    output follows the input only once it has moved a half-width away, so a FREE approached
    from below holds P - r and from above P + r. Vented (P = 0) is exact: the output is 0.
    ``start_kpa`` is the state before the first row (default vented)."""
    seq = np.asarray(pressures_kpa, dtype=float).reshape(-1, 3)
    r = np.asarray(half_widths_kpa, dtype=float).reshape(3)
    if not np.any(r):
        return seq.copy()
    out = np.empty_like(seq)
    state = np.zeros(3) if start_kpa is None else np.asarray(start_kpa, dtype=float).copy()
    for t, x in enumerate(seq):
        state = np.where(x > 0.0, np.clip(state, x - r, x + r), 0.0)
        out[t] = state
    return out
