"""The arm as a description: ``arms/<name>.toml`` (schema ``br2lab-arm/1``) and the ``Arm`` it
resolves to, which every layer reads its channels, limits, exclusivity, lattice and parameters
from. ``docs/arms.md`` specifies the format; ``arms/br2.toml`` is the paper's arm.

    arm = load_arm("br2")                       # a name in the arm folders, or a path
    arm.channel_names                           # ('bend', 'rot1', 'rot2'): the file's order
    arm.vector({"bend": 120.0, "rot1": 40.0, "rot2": 0.0})     # (C,) in that order
    arm.with_params({"bend_stiffness_nm2": 0.018})             # a new Arm, validated

The file is read by pydantic models (the ``*Spec`` classes: unknown keys refused, numbers
strict), then resolved by ``_resolve``, which checks what spans tables (names, groups, the
lattice, aliases) and the physical range of every number. Every refusal is an ``ArmError``
naming the file, the dotted field and the limit, e.g. ``arms/x.toml:
segments[0].actuators[1].limit_kpa = 900 exceeds 500 kPa``.

Numbers the physics uses are **leaves**, addressed by dotted paths (``bundle.length_m``,
``rot1.strain_at_ref``, ``tip.mass_g``, ``mount.tilt_x_rad``, ``registration.rz_rad``,
``registration.x_m``, ``gravity_m_s2``); a **parameter** is an alias of ``[parameters]`` (one
leaf, or several tied ones that are always equal) or an un-aliased leaf under its path. What a
leaf is (its unit, identity, physical range, plausible range, typical size, random spread)
follows from its kind (``LEAF_KINDS``), defined once here with the reason for each range; the
file's ``[plausible]`` narrows a parameter's plausible range for its arm (the one source of
what a real arm of the description is: rig files' ``[arm]`` and fits are held to it). Actuator
kinds (``ACTUATOR_KINDS``) are a small registry: each names its law and how its strain enters
the segment's rest strain and stretch, which is all the rod model needs of it.

May import: ``br2lab.units``, ``br2lab.resources``, ``br2lab.tomlfile`` (as the rest of
``physics``).
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import os
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, StrictInt, ValidationError

from br2lab.resources import ARMS_DIR
from br2lab.tomlfile import TomlFileError, load_toml

ARM_FORMAT = "br2lab-arm/1"
LEGACY_ARM = "br2"
"""The arm that predates arm files: a model file without an ``arm`` (``br2lab-model/1``) is
this arm's."""

LOAD_MAX_G = 50.0
"""Largest tip load the model accepts. Beyond this (almost the BR²'s own weight) the soft arm
folds over and one static branch no longer describes what a lab would see."""

LIMIT_MAX_KPA = 500.0
"""No channel's limit above this: the ITV0050 regulators deliver at most 500 kPa (0.5 MPa)."""

MAX_ARM_FILE_BYTES = 256 * 1024
"""An arm file is a few pages (the two-segment arm's is 6 KB): refused past this before it is
parsed, read as a regular file only (``br2lab.tomlfile``)."""

LATTICE_MAX_POINTS = 2_000_000
"""A lattice larger than this (sheets x product of counts) is a tip table of more than 48 MB
per load and minutes of solving: such an arm plans with the continuous planner."""

NAME_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
"""An arm's name: also its file's name (``arms/<name>.toml``), so no path separators."""

CHANNEL_PATTERN = re.compile(r"^[a-z][a-z0-9_]{0,31}$")
"""A channel's (and a segment's, an axis's, an alias's) name: the REST field ``<name>_kpa``,
a store key and a rig file table, so a plain lower-case identifier."""

RESERVED = ("tip", "mount", "registration", "gravity_m_s2")
PRESSURES_FIELD = "pressures"
"""No channel's name: a step's ``<channel>_kpa`` alias would be its ``pressures_kpa``."""
ALIAS_SUFFIX = "_kpa"
"""``<channel>_kpa``: the first waves' field of a channel's pressure (``bend_kpa`` of the BR²),
generated beside ``pressures_kpa`` for every channel wherever pressures are shown: plans, the
run store's setpoints, reports, exports (docs/formats.md)."""


def pressure_aliases(pressures_kpa: Mapping[str, float]) -> dict[str, float]:
    """``{"<channel>_kpa": kPa}`` for each channel of ``pressures_kpa``."""
    return {f"{c}{ALIAS_SUFFIX}": float(v) for c, v in pressures_kpa.items()}


def alias_pressures(fields: Mapping[str, Any]) -> dict[str, Any]:
    """The pressures a dict's ``<channel>_kpa`` fields give, ``{channel: kPa}``."""
    return {k.removesuffix(ALIAS_SUFFIX): v for k, v in fields.items()
            if k.endswith(ALIAS_SUFFIX) and k != f"{PRESSURES_FIELD}{ALIAS_SUFFIX}"}
"""Leaf prefixes of their own: no segment or channel may take these names."""

MOUNT_KEYS = ("tilt_x_rad", "tilt_y_rad")
REGISTRATION_KEYS = ("rx_rad", "ry_rad", "rz_rad", "x_m", "y_m", "z_m")
"""The registration's leaves: the file's ``offset_m = [x, y, z]`` is ``registration.x_m``,
``.y_m``, ``.z_m`` (a parameter name is one number)."""


class ArmError(ValueError):
    """An arm description br2lab refuses; the message names the file, the field and the limit."""


class ModelInputError(ValueError):
    """A pressure or load the model refuses; the message names the field, value and limit."""


# -- what a leaf is -------------------------------------------------------------------------

@dataclass(frozen=True)
class LeafKind:
    """What every leaf of one kind shares: unit, physical range (and why), the plausible range of
    a real arm by default (and why), identity, typical size, and how a random arm differs.

    Two ranges, for two questions. The **physical** range is what any arm could have: outside
    it, a unit mistake; ``Arm.with_params`` and the arm file refuse anything outside it (the
    analytical checks turn gravity off and take massless arms, so it is wide). The
    **plausible** range is where a real arm of this description lies: what a rig file's
    ``[arm]`` may set (``Arm.check_plausible``) and where a fit may go. The arm file's
    ``[plausible]`` table narrows it per parameter (the BR²'s, with their reasons); absent
    there, it is this kind's default, absolute or relative to the file's value."""

    name: str
    unit: str
    physical: tuple[float, float]
    why: str
    """The reason for the physical range, in words (it is in every refusal)."""
    identity: float | None = None
    """The value that leaves the model as without the term (None: no such value)."""
    extension: bool = False
    """An extension term (offsets, gains, plays, tilts, tip mass, stretch, end caps,
    registration): left out of the model hash at its identity, so adding one never changes a
    model's hash."""
    plausible: tuple[float, float] | None = None
    """The default plausible range, absolute (None, and no ``plausible_factor``: the physical
    range)."""
    plausible_factor: tuple[float, float] | None = None
    """The default plausible range relative to the arm file's own value (``plausible`` when
    that value is 0)."""
    plausible_why: str = ""
    """The reason for the default plausible range."""
    fittable: bool = True
    """A fit may free it, within its plausible range (a reference pressure trades off exactly
    against its strain, gravity is known)."""
    scale: float = 1.0
    """A typical size: a fit works in units of it."""
    scale_from_value: bool = False
    """The typical size is the arm file's own value (when it is not 0)."""
    random: tuple[str, float, float] | None = None
    """Generic spread of a random arm: ("scale", lo, hi) multiplies, ("value", lo, hi) sets."""
    free: bool = False
    """Freed by a fit when the arm file has no ``[fit].free``."""


def _kind(name, unit, physical, why, **kw) -> LeafKind:
    return LeafKind(name, unit, physical, why, **kw)


_TILT = math.radians(1.5)
_NEAR = "within a factor of {} of the description's value"
LEAF_KINDS: dict[str, LeafKind] = {k.name: k for k in (
    _kind("length", "m", (0.005, 5.0), "a continuum arm's segment, half a centimetre to five "
          "metres", plausible_factor=(0.8, 1.25), plausible_why=_NEAR.format(1.25),
          scale=0.3, scale_from_value=True),
    _kind("bend_stiffness", "N m^2", (1e-6, 100.0), "from a silicone finger to a stiff hose; "
          "outside it, a unit mistake", plausible_factor=(0.2, 5.0),
          plausible_why=_NEAR.format(5), scale=0.015, scale_from_value=True,
          random=("scale", 0.8, 1.25), free=True),
    _kind("twist_stiffness", "N m^2", (1e-6, 100.0), "from a silicone finger to a stiff hose; "
          "outside it, a unit mistake", plausible_factor=(0.2, 5.0),
          plausible_why=_NEAR.format(5), scale=0.012, scale_from_value=True,
          random=("scale", 0.8, 1.25), free=True),
    _kind("mass_per_length", "kg/m", (0.0, 20.0), "0 is massless (the analytical checks); 20 "
          "kg/m is a water-filled hose", plausible_factor=(0.25, 3.0),
          plausible_why="weighed: within a factor of three of the description's value",
          scale=0.2, scale_from_value=True, random=("scale", 0.9, 1.1)),
    _kind("coupling", "1", (-1.0, 1.0), "twist cannot bend the bundle more than it twists it",
          identity=0.0, scale=0.1),
    _kind("end_cap", "m", (0.0, 1.0), "a rigid piece after the bending length, up to a metre",
          identity=0.0, extension=True, plausible=(0.0, 0.2),
          plausible_why="a connector or a tool of up to 20 cm", scale=0.01),
    _kind("end_cap_mass", "g", (0.0, 1000.0), "a connector, a valve block: up to a kilogram",
          identity=0.0, extension=True, plausible=(0.0, 200.0),
          plausible_why="a connector or a tool of up to 200 g", scale=5.0),
    _kind("bending_strain", "1/m", (0.0, 100.0), "rest curvature at the reference pressure, "
          "down to a 1 cm bend radius", plausible_factor=(0.2, 5.0), plausible=(0.0, 50.0),
          plausible_why=_NEAR.format(5), scale=5.0, scale_from_value=True,
          random=("scale", 0.85, 1.15), free=True),
    _kind("twisting_strain", "rad/m", (0.0, 100.0), "rest twist at the reference pressure, up "
          "to 16 turns a metre", plausible_factor=(0.2, 5.0), plausible=(0.0, 50.0),
          plausible_why=_NEAR.format(5), scale=5.0, scale_from_value=True,
          random=("scale", 0.85, 1.15), free=True),
    _kind("extending_strain", "1", (-0.5, 1.0), "stretch at the reference pressure: a muscle "
          "that contracts by half to a FREE that doubles", scale=0.1, scale_from_value=True,
          random=("scale", 0.85, 1.15), free=True),
    _kind("ref", "kPa", (1.0, LIMIT_MAX_KPA), "a pressure the regulators deliver",
          plausible_factor=(0.5, 2.0), plausible_why=_NEAR.format(2), fittable=False),
    _kind("exponent", "1", (0.2, 5.0), "a power law from strongly sub- to super-linear",
          identity=1.0, plausible=(0.7, 2.0),
          plausible_why="FREE strain is linear to slightly super-linear (1-1.3)", scale=1.0),
    _kind("saturation", "1/kPa", (0.0, 1.0), "tanh(k P): saturating within a kPa at most",
          identity=0.0, plausible=(0.0, 0.05),
          plausible_why="0 is linear; 0.05 /kPa saturates within the first 40 kPa", scale=0.01),
    _kind("stiffening", "1/kPa", (-0.05, 0.05), "a FREE that stiffens (or softens) the segment "
          "by at most 5 % per kPa (and the factor stays > 0 within the limits)", identity=0.0,
          plausible=(-0.002, 0.01), plausible_why="at most 2.7 times as stiff at a 172 kPa "
          "limit; softening by a third at most", scale=1e-3, random=("value", 0.0, 0.002)),
    _kind("offset", "kPa", (-30.0, 40.0), "a dead zone of a few tens of kPa, or a regulator "
          "that delivers a little more than it is told", identity=0.0, extension=True,
          scale=10.0, random=("value", 0.0, 8.0)),
    _kind("gain", "1", (0.5, 2.0), "FREEs within a factor of two of each other", identity=1.0,
          extension=True, scale=1.0, random=("value", 0.9, 1.1)),
    _kind("play", "kPa", (0.0, 30.0), "hysteresis of a few kPa, tens at worst", identity=0.0,
          extension=True, scale=3.0, random=("value", 1.0, 4.0)),
    _kind("extension", "1/kPa", (-0.005, 0.005), "a segment that stretches or shortens by at "
          "most half a percent per kPa (and stays longer than 0 within the limits)",
          identity=0.0, extension=True, scale=1e-4),
    _kind("tilt", "rad", (-0.2, 0.2), "a base mounted within about 11 degrees of level",
          identity=0.0, extension=True, scale=0.02, random=("value", -_TILT, _TILT)),
    _kind("registration_angle", "rad", (-0.2, 0.2), "a digitizer registered within about 11 "
          "degrees (a residual error, not a registration)", identity=0.0, extension=True,
          scale=0.02),
    _kind("registration_offset", "m", (-0.05, 0.05), "a digitizer registered within 5 cm (a "
          "residual error, not a registration)", identity=0.0, extension=True, scale=0.002),
    _kind("tip_mass", "g", (0.0, LOAD_MAX_G), "what hangs on the tip always (a stylus), "
          f"within the model's {LOAD_MAX_G:g} g", identity=0.0, extension=True, scale=2.0,
          random=("value", 0.5, 3.0)),
    _kind("gravity", "m/s^2", (0.0, 30.0), "0 turns it off (the analytical checks); 9.81 on "
          "Earth", plausible=(9.76, 9.84), plausible_why="Earth's surface, from the equator "
          "to the poles (9.78-9.83 m/s^2)", fittable=False),
)}
"""Every kind of leaf. A default plausible range is intersected with the physical one; a kind
without one is plausible over its whole physical range (its reason then the physical one)."""

MAX_SAG = 20.0
"""The largest weight a segment may hold up against its bending stiffness, (W + 50 g) g L² /
EI with W the mass from its base to the tip (the nominal BR²: 7): past 20 a long or soft arm
bent under a 50 g load needs thousands of solver iterations a point (seconds for a plan or a
simulated reading), past about 30 the solver finds no equilibrium (the arm folds over), though
each parameter alone is plausible (``Arm.check_plausible``)."""

MAX_BEND_RAD = 1.5 * math.pi
"""The largest bend of a segment at a bending actuator's limit, kappa L (the nominal BR²:
137°): past 270° its end curls back into its base."""

SEGMENT_LEAVES = {"length_m": "length", "bend_stiffness_nm2": "bend_stiffness",
                  "twist_stiffness_nm2": "twist_stiffness",
                  "mass_per_length_kg_m": "mass_per_length", "coupling": "coupling",
                  "end_cap_m": "end_cap", "end_cap_mass_g": "end_cap_mass"}
ACTUATOR_LEAVES = {"strain_at_ref": None, "ref_kpa": "ref", "exponent": "exponent",
                   "saturation_per_kpa": "saturation", "stiffening_per_kpa": "stiffening",
                   "offset_kpa": "offset", "gain": "gain", "play_kpa": "play",
                   "extension_per_kpa": "extension"}
"""The leaves of a segment and of an actuator, by key; an actuator's ``strain_at_ref`` is of
its actuator kind's strain kind."""


# -- actuator kinds -------------------------------------------------------------------------

class Strain:
    """One segment's rest strain and stretch, summed over its actuators' contributions
    (arrays over the batch's columns). A term absent stays None, so a sum starts from its
    first term and an arm without a term does no arithmetic for it."""

    def __init__(self):
        self.curvature_x: np.ndarray | None = None
        self.curvature_y: np.ndarray | None = None
        self.twist: np.ndarray | None = None
        self.stretch: np.ndarray | None = None

    @staticmethod
    def _add(total, term, sign: float = 1.0):
        if total is None:
            return term if sign > 0 else -term
        return total + term if sign > 0 else total - term

    def add_bending(self, curvature, direction_deg: float) -> None:
        """Bending about the cross-section axis at ``direction_deg`` from d1 towards d2."""
        c, s = _unit_direction(direction_deg)
        if c:
            self.curvature_x = self._add(self.curvature_x, curvature if c == 1.0 else
                                         c * curvature)
        if s:
            self.curvature_y = self._add(self.curvature_y, curvature if s == 1.0 else
                                         s * curvature)

    def add_twist(self, twist, handedness: int) -> None:
        self.twist = self._add(self.twist, twist, handedness)

    def add_stretch(self, stretch) -> None:
        self.stretch = self._add(self.stretch, stretch)


def _unit_direction(direction_deg: float) -> tuple[float, float]:
    """(cos, sin) of a direction, exact at multiples of 90 degrees."""
    quarter, rest = divmod(float(direction_deg), 90.0)
    if rest == 0.0:
        return ((1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0))[int(quarter) % 4]
    rad = math.radians(direction_deg)
    return math.cos(rad), math.sin(rad)


def power_law(strain: float, ref: float, exponent: float, saturation: float, e: np.ndarray):
    """strain (e / ref)^exponent, or strain tanh(k e) / tanh(k ref) when saturating."""
    if saturation:
        return strain * np.tanh(saturation * e) / math.tanh(saturation * ref)
    return strain * (e / ref) ** exponent


def linear_first_law(strain: float, ref: float, exponent: float, saturation: float,
                     e: np.ndarray):
    """``power_law``, evaluated as strain e / ref when linear (the BR²'s twisting FREEs were
    always computed so, and their tips must stay bit for bit)."""
    if not saturation and exponent == 1.0:
        return strain * e / ref
    return power_law(strain, ref, exponent, saturation, e)


@dataclass(frozen=True)
class ActuatorKind:
    """An actuator kind: its strain's leaf kind, its law, and how its strain enters the
    segment (``contribute(strain_sum, channel, strain)``); ``keys`` are the file keys only this
    kind takes, with their default (``...``: required)."""

    name: str
    strain_kind: str
    law: Callable
    contribute: Callable[[Strain, Channel, np.ndarray], None]
    keys: dict[str, Any]


ACTUATOR_KINDS: dict[str, ActuatorKind] = {k.name: k for k in (
    ActuatorKind("bending", "bending_strain", power_law,
                 lambda total, ch, s: total.add_bending(s, ch.direction_deg),
                 {"direction_deg": 0.0}),
    ActuatorKind("twisting", "twisting_strain", linear_first_law,
                 lambda total, ch, s: total.add_twist(s, ch.handedness),
                 {"handedness": ...}),
    ActuatorKind("extending", "extending_strain", linear_first_law,
                 lambda total, ch, s: total.add_stretch(s), {}),
)}
"""bending: rest curvature k(e) about its direction; twisting: rest twist h tau(e);
extending: stretch of the segment. A new kind is one entry here (and its docs)."""


# -- the file's tables (pydantic) -----------------------------------------------------------

Finite = Annotated[float, Field(strict=True, allow_inf_nan=False)]
"""A finite number: an integer is taken, a string or a boolean is not."""
Name = Annotated[str, Field(strict=True)]


class _Table(BaseModel):
    """A TOML table: unknown keys refused, scalars strict (no "1" for 1, no true for 1)."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class ActuatorSpec(_Table):
    """``[[segments.actuators]]``: one actuator, its law, its limit and its wiring."""

    name: Name
    kind: Name
    direction_deg: Finite | None = None
    handedness: StrictInt | None = None
    strain_at_ref: Finite
    ref_kpa: Finite
    exponent: Finite = 1.0
    saturation_per_kpa: Finite = 0.0
    stiffening_per_kpa: Finite = 0.0
    offset_kpa: Finite = 0.0
    gain: Finite = 1.0
    play_kpa: Finite = 0.0
    extension_per_kpa: Finite = 0.0
    limit_kpa: Finite
    ao: Name | None = Field(None, min_length=1)
    monitor: Name | None = Field(None, min_length=1)


class SegmentSpec(_Table):
    """``[[segments]]``: one segment from the base, with its actuators."""

    name: Name
    length_m: Finite
    bend_stiffness_nm2: Finite
    twist_stiffness_nm2: Finite
    mass_per_length_kg_m: Finite
    coupling: Finite = 0.0
    end_cap_m: Finite = 0.0
    end_cap_mass_g: Finite = 0.0
    actuators: tuple[ActuatorSpec, ...] = ()


class TipSpec(_Table):
    mass_g: Finite = 0.0


class MountSpec(_Table):
    tilt_x_rad: Finite = 0.0
    tilt_y_rad: Finite = 0.0


class RegistrationSpec(_Table):
    rx_rad: Finite = 0.0
    ry_rad: Finite = 0.0
    rz_rad: Finite = 0.0
    offset_m: tuple[Finite, Finite, Finite] = (0.0, 0.0, 0.0)


class AxisSpec(_Table):
    name: Name
    channels: tuple[Name, ...] = Field(min_length=1)
    count: StrictInt
    max_kpa: Finite


class MirrorSpec(_Table):
    axis: Name
    plane: Literal["xz", "yz"]


class LatticeSpec(_Table):
    """``[lattice]``: the pressure lattice (exact planner, MDP, DQN)."""

    axes: tuple[AxisSpec, ...] = Field(min_length=1)
    mirror: MirrorSpec | None = None


class FitSpec(_Table):
    free: tuple[Name, ...] | None = None


class PlausibleSpec(_Table):
    """One entry of ``[plausible]``: where a real arm of this description has the parameter."""

    low: Finite
    high: Finite
    why: Name = ""


class ArmSpec(_Table):
    """The whole file."""

    format: Name
    name: Name
    description: Name = ""
    gravity_m_s2: Finite = 9.81
    segments: tuple[SegmentSpec, ...] = Field(min_length=1)
    exclusive: tuple[tuple[Name, ...], ...] = ()
    tip: TipSpec = Field(default_factory=TipSpec)
    mount: MountSpec = Field(default_factory=MountSpec)
    registration: RegistrationSpec = Field(default_factory=RegistrationSpec)
    lattice: LatticeSpec | None = None
    parameters: dict[Name, Name | tuple[Name, ...]] | None = None
    fit: FitSpec = Field(default_factory=FitSpec)
    plausible: dict[Name, PlausibleSpec] = Field(default_factory=dict)
    random: dict[Name, tuple[Literal["scale", "value"], Finite, Finite]] | None = None


# -- the resolved arm -----------------------------------------------------------------------

@dataclass(frozen=True)
class Channel:
    """One actuator's channel: what is structure about it (its law's numbers are leaves)."""

    name: str
    index: int
    """Its column in every pressure array (the file's order)."""
    kind: str
    segment: str
    segment_index: int
    limit_kpa: float
    direction_deg: float = 0.0
    handedness: int = 1
    ao: str | None = None
    monitor: str | None = None


@dataclass(frozen=True)
class Segment:
    """One segment: its name and its channels, base first."""

    name: str
    index: int
    channels: tuple[str, ...]


@dataclass(frozen=True)
class Parameter:
    """One parameter: its public name, the leaves it sets (tied when several), and what its
    kind says of it."""

    name: str
    leaves: tuple[str, ...]
    kind: str
    unit: str
    identity: float | None
    extension: bool
    physical: tuple[float, float]
    """What any arm could have (``with_params`` refuses the rest)."""
    plausible: tuple[float, float]
    """Where a real arm of this description lies (the file's ``[plausible]``, or its kind's
    default): what a rig file's ``[arm]`` may set, and a fit's bounds."""
    why: str
    """The reason for the plausible range."""
    fit_bounds: tuple[float, float] | None
    """The plausible range, or None: a fit cannot free it."""
    scale: float
    named: bool
    """Named by the file's ``[parameters]`` (always in the hash), or a leaf under its path
    (left out of the hash at its identity)."""

    @property
    def in_hash_at_identity(self) -> bool:
        return self.named and not self.extension

    def check_plausible(self, value: float) -> None:
        """``ArmError`` unless ``value`` is within the plausible range (naming it, the range,
        the unit and the reason)."""
        low, high = self.plausible
        if not low <= value <= high:
            unit = "" if self.unit == "1" else f" {self.unit}"
            raise ArmError(f"{self.name} = {value:g} is outside the plausible range [{low:g}, "
                           f"{high:g}]{unit}: {self.why}")


@dataclass(frozen=True)
class _Structure:
    """Everything of an arm that is not a parameter value: shared by ``with_params``."""

    spec: ArmSpec
    source: str
    channels: tuple[Channel, ...]
    segments: tuple[Segment, ...]
    exclusive: tuple[tuple[str, ...], ...]
    parameters: Mapping[str, Parameter]
    leaf_parameter: Mapping[str, str]
    fit_free: tuple[str, ...]
    random: Mapping[str, tuple[str, float, float]]
    digest: str


class Arm:
    """An arm resolved from its description, with one value per parameter (immutable).

    Channels are an ordered tuple (base segment first, each segment's actuators in file
    order); inside numerics pressures are arrays ``(..., C)`` in that order, at interfaces
    mappings ``{channel: kPa}`` (``vector`` / ``mapping`` convert)."""

    __slots__ = ("_s", "_leaves", "__dict__")

    def __init__(self, structure: _Structure, leaves: Mapping[str, float]):
        self._s = structure
        self._leaves = MappingProxyType(dict(leaves))

    # -- what the arm is ---------------------------------------------------------------------

    @property
    def name(self) -> str:
        return self._s.spec.name

    @property
    def description(self) -> str:
        return self._s.spec.description

    @property
    def source(self) -> str:
        """Where it was read from, as errors name it (``arms/br2.toml``)."""
        return self._s.source

    @property
    def spec(self) -> ArmSpec:
        """The file as read (its tables, before any ``with_params``)."""
        return self._s.spec

    @property
    def channels(self) -> tuple[Channel, ...]:
        return self._s.channels

    @functools.cached_property
    def channel_names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self._s.channels)

    def index(self, channel: str) -> int:
        """The column of a channel; ``ArmError`` naming the known ones."""
        try:
            return self.channel_names.index(channel)
        except ValueError:
            raise ArmError(f"{channel!r} is not a channel of arm {self.name} (channels: "
                           f"{', '.join(self.channel_names)})") from None

    @property
    def segments(self) -> tuple[Segment, ...]:
        return self._s.segments

    @property
    def exclusive(self) -> tuple[tuple[str, ...], ...]:
        """Groups of channels of which never more than one is above 0 kPa."""
        return self._s.exclusive

    @property
    def lattice_spec(self) -> LatticeSpec | None:
        """The file's ``[lattice]`` (``br2lab.physics.workspace.Lattice.from_arm`` builds it)."""
        return self._s.spec.lattice

    @functools.cached_property
    def limits_kpa(self) -> np.ndarray:
        """(C,) every channel's pressure limit (a read-only array)."""
        out = np.array([c.limit_kpa for c in self._s.channels])
        out.flags.writeable = False
        return out

    @property
    def structure_hash(self) -> str:
        """The structure digest: segments (names, order), actuators (name, kind, segment,
        direction, handedness), exclusivity and the aliases and ties. A model file records it
        (``arm.hash``) and is refused on an arm whose structure differs."""
        return self._s.digest

    @property
    def is_legacy(self) -> bool:
        """The BR²'s structure, the one arm that predates arm files (its hash has no digest)."""
        return self._s.digest == LEGACY_STRUCTURE_DIGEST

    # -- parameters --------------------------------------------------------------------------

    @property
    def leaves(self) -> Mapping[str, float]:
        """Every leaf (dotted path) and its value."""
        return self._leaves

    @property
    def parameter_info(self) -> Mapping[str, Parameter]:
        """Public name -> what it is (unit, identity, ranges, fit bounds and scale)."""
        return self._s.parameters

    @property
    def parameters(self) -> dict[str, float]:
        """Public name -> value, in the file's order (a fresh dict)."""
        return {name: self._leaves[p.leaves[0]] for name, p in self._s.parameters.items()}

    def parameter_of(self, leaf: str) -> str:
        """The public name of the parameter that sets a leaf."""
        return self._s.leaf_parameter[leaf]

    @property
    def fit_free(self) -> tuple[str, ...]:
        """What a fit frees by default (``[fit].free``, or every stiffness and strain)."""
        return self._s.fit_free

    @property
    def random_spreads(self) -> Mapping[str, tuple[str, float, float]]:
        """How a random arm of this kind differs: public name -> (scale | value, lo, hi), in
        draw order (``[random]``, or the generic spreads of the leaves' kinds)."""
        return self._s.random

    @property
    def nominal(self) -> Arm:
        """This arm with its description's own values (what ``with_params`` started from)."""
        return Arm(self._s, {path: float(v) for path, (_, v) in _leaf_values(self.spec).items()})

    def with_params(self, values: Mapping[str, float]) -> Arm:
        """A new Arm with these parameters (public names) set, ties together; ``ArmError``
        (a ValueError) naming a name it does not know, a value that is not a finite number or
        one outside its plausible range."""
        if not values:
            return self
        leaves = dict(self._leaves)
        for name, value in values.items():
            info = self._s.parameters.get(name)
            if info is None:
                raise ArmError(f"{name} is not a parameter of arm {self.name} (known: "
                               f"{', '.join(self._s.parameters)})")
            value = _number(value, name)
            _check_range(name, value, info)
            for leaf in info.leaves:
                leaves[leaf] = value
        arm = Arm(self._s, leaves)
        arm._check_factors(lambda leaf: self._s.leaf_parameter[leaf])
        return arm

    def check_plausible(self) -> None:
        """``ArmError`` naming the first parameter outside its plausible range (a real arm of
        this description: ``Parameter.plausible``), or the parameters of a combination that
        each alone is plausible but together no real arm is: a segment holding more weight
        against its stiffness than ``MAX_SAG``, or bending further than ``MAX_BEND_RAD`` at a
        bending actuator's limit. What a rig file's ``[arm]`` is held to (``with_params``
        only refuses what is not physical: the analytical checks turn gravity off)."""
        for name, info in self._s.parameters.items():
            info.check_plausible(self._leaves[info.leaves[0]])
        nominal = self.nominal
        one = len(self._s.segments) == 1
        for seg in self._s.segments:
            what = "the arm" if one else f"segment {seg.name}"
            sag, sag_nominal = self._sag(seg), nominal._sag(seg)
            if sag > MAX_SAG:
                names = self._names(f"{seg.name}.{k}" for k in (
                    "length_m", "mass_per_length_kg_m", "bend_stiffness_nm2"))
                beyond = "mu L" if one else "the mass beyond its base"
                raise ArmError(f"{names}: the weight {what} holds against its stiffness, "
                               f"({beyond} + {LOAD_MAX_G:g} g) g L² / EI = {sag:.0f}, is more "
                               f"than {MAX_SAG:g} (the nominal arm: {sag_nominal:.0f}): a "
                               f"{LOAD_MAX_G:g} g load folds it over")
            for channel in seg.channels:
                i = self.index(channel)
                if self.channels[i].kind != "bending":
                    continue
                angle, nominal_angle = self._bend(seg, i), nominal._bend(seg, i)
                if angle > MAX_BEND_RAD:
                    names = self._names([f"{channel}.strain_at_ref", f"{channel}.ref_kpa",
                                         f"{channel}.exponent", f"{seg.name}.length_m"])
                    raise ArmError(f"{names}: {what} bends {math.degrees(angle):.0f}° at "
                                   f"{channel}'s limit, more than "
                                   f"{math.degrees(MAX_BEND_RAD):.0f}° (the nominal "
                                   f"{math.degrees(nominal_angle):.0f}°): its tip would curl "
                                   "back into the base")

    def _names(self, leaves) -> str:
        names = list(dict.fromkeys(self._s.leaf_parameter[leaf] for leaf in leaves))
        return ", ".join(names[:-1]) + " and " + names[-1] if len(names) > 1 else names[0]

    def _sag(self, seg: Segment) -> float:
        """(W + LOAD_MAX_G) g L² / EI of a segment, W the mass from its base to the tip."""
        leaves = self._leaves
        carried = LOAD_MAX_G * 1e-3 + sum(
            leaves[f"{s.name}.mass_per_length_kg_m"] * leaves[f"{s.name}.length_m"]
            + leaves[f"{s.name}.end_cap_mass_g"] * 1e-3
            for s in self._s.segments[seg.index:])
        length = leaves[f"{seg.name}.length_m"]
        return (carried * leaves["gravity_m_s2"] * length ** 2
                / leaves[f"{seg.name}.bend_stiffness_nm2"])

    def _bend(self, seg: Segment, channel: int) -> float:
        """A segment's bend (rad) at a bending channel's limit, the others vented."""
        felt = self.felt(channel, np.array([self.channels[channel].limit_kpa]))
        return float(self.strain(channel, felt)[0]) * self._leaves[f"{seg.name}.length_m"]

    # -- pressures ---------------------------------------------------------------------------

    def vector(self, kpa: Mapping[str, float], fill: float | None = None) -> np.ndarray:
        """(C,) pressures in channel order from ``{channel: kPa}``; ``ArmError`` for an unknown
        channel, and for a missing one unless ``fill`` (e.g. 0.0: vented) is given."""
        unknown = [k for k in kpa if k not in self.channel_names]
        if unknown:
            raise ArmError(f"{unknown[0]!r} is not a channel of arm {self.name} (channels: "
                           f"{', '.join(self.channel_names)})")
        missing = [c for c in self.channel_names if c not in kpa]
        if missing and fill is None:
            raise ArmError(f"pressures: {', '.join(missing)} missing (arm {self.name} has "
                           f"channels {', '.join(self.channel_names)})")
        return np.array([float(kpa.get(c, fill)) for c in self.channel_names])

    def mapping(self, kpa) -> dict[str, Any]:
        """``{channel: kPa}`` from pressures ``(..., C)`` in channel order (floats for (C,))."""
        values = np.asarray(kpa, dtype=float)
        if values.shape[-1:] != (len(self.channel_names),):
            raise ArmError(f"pressures: the last axis must have the arm's "
                           f"{len(self.channel_names)} channels, got shape {values.shape}")
        if values.ndim == 1:
            return {c: float(v) for c, v in zip(self.channel_names, values)}
        return {c: values[..., i] for i, c in enumerate(self.channel_names)}

    def check_pressures(self, kpa, load_g=0.0) -> tuple[np.ndarray, np.ndarray]:
        """(kpa (N, C), load (N,)) as flat float arrays, broadcast together; ``ModelInputError``
        naming the first bad value: not finite, outside [0, limit] (``<channel>_kpa``), a load
        outside [0, LOAD_MAX_G] (``load_g``), or an exclusive group with two channels above
        0 kPa at once."""
        kpa = np.asarray(kpa, dtype=float)
        n = len(self.channel_names)
        if kpa.shape[-1:] != (n,):
            raise ModelInputError(f"pressures: the last axis must have the arm's {n} channels "
                                  f"({', '.join(self.channel_names)}), got shape {kpa.shape}")
        load = np.asarray(load_g, dtype=float)
        shape = np.broadcast_shapes(kpa.shape[:-1], load.shape)
        kpa = np.broadcast_to(kpa, (*shape, n)).reshape(-1, n)
        load = np.broadcast_to(load, shape).reshape(-1)
        for i, channel in enumerate(self._s.channels):
            _check_values(f"{channel.name}_kpa", kpa[:, i], 0.0, channel.limit_kpa, "kPa")
        _check_values("load_g", load, 0.0, LOAD_MAX_G, "g")
        for group in self._s.exclusive:
            columns = [self.channel_names.index(c) for c in group]
            on = kpa[:, columns] > 0
            both = on.sum(axis=1) > 1
            if both.any():
                i = int(np.argmax(both))
                a, b = (columns[j] for j in np.flatnonzero(on[i])[:2])
                na, nb = self.channel_names[a], self.channel_names[b]
                raise ModelInputError(
                    f"{na}_kpa and {nb}_kpa: both pressurised at once ({na} = {kpa[i, a]} kPa, "
                    f"{nb} = {kpa[i, b]} kPa at index {i}); {', '.join(group)} are exclusive: "
                    "use one per point, the others at 0")
        return kpa, load

    # -- what the physics reads --------------------------------------------------------------

    @functools.cached_property
    def plays_kpa(self) -> np.ndarray:
        """(C,) play half-widths: nonzero means the tip depends on the path of pressures."""
        return np.array([self._leaves[f"{c}.play_kpa"] for c in self.channel_names])

    @functools.cached_property
    def base_tilt(self) -> np.ndarray:
        """The rotation from the base mount's frame to the gravity-aligned frame the rod is
        solved in: Rx(tilt_x) Ry(tilt_y)."""
        tx, ty = self._leaves["mount.tilt_x_rad"], self._leaves["mount.tilt_y_rad"]
        cx, sx = math.cos(tx), math.sin(tx)
        cy, sy = math.cos(ty), math.sin(ty)
        rx = np.array([[1.0, 0.0, 0.0], [0.0, cx, -sx], [0.0, sx, cx]])
        ry = np.array([[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]])
        return rx @ ry

    @property
    def tilted(self) -> bool:
        return bool(self._leaves["mount.tilt_x_rad"] or self._leaves["mount.tilt_y_rad"])

    @functools.cached_property
    def registration(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(R, t) of the digitizer's frame relative to the base frame, tip_digitizer = R tip +
        t with R = Rz(rz) Ry(ry) Rx(rx); None at identity."""
        v = [self._leaves[f"registration.{k}"] for k in REGISTRATION_KEYS]
        if not any(v):
            return None
        rx, ry, rz = v[:3]
        cx, sx, cy, sy, cz, sz = (math.cos(rx), math.sin(rx), math.cos(ry), math.sin(ry),
                                  math.cos(rz), math.sin(rz))
        r_x = np.array([[1.0, 0.0, 0.0], [0.0, cx, -sx], [0.0, sx, cx]])
        r_y = np.array([[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]])
        r_z = np.array([[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]])
        return r_z @ r_y @ r_x, np.array(v[3:])

    def felt_kpa(self, kpa: np.ndarray) -> np.ndarray:
        """(..., C) the pressures the actuators feel, g (P - P0) above P0 (0 below it, and 0
        when vented), for pressures already through the play."""
        kpa = np.asarray(kpa, dtype=float)
        out = np.empty_like(kpa)
        for i, c in enumerate(self.channel_names):
            out[..., i] = self.felt(i, kpa[..., i])
        return out

    def felt(self, channel: int, p: np.ndarray) -> np.ndarray:
        """What one channel feels at held pressures ``p`` (see ``felt_kpa``)."""
        name = self.channel_names[channel]
        offset, gain = self._leaves[f"{name}.offset_kpa"], self._leaves[f"{name}.gain"]
        p = np.asarray(p, dtype=float)
        if offset == 0.0 and gain == 1.0:
            return p
        return np.where(p > 0.0, gain * np.maximum(p - offset, 0.0), 0.0)

    def strain(self, channel: int, e: np.ndarray) -> np.ndarray:
        """One actuator's strain (its kind's unit) at felt pressures ``e``, by its kind's law."""
        c = self._s.channels[channel]
        leaves = self._leaves
        return ACTUATOR_KINDS[c.kind].law(
            leaves[f"{c.name}.strain_at_ref"], leaves[f"{c.name}.ref_kpa"],
            leaves[f"{c.name}.exponent"], leaves[f"{c.name}.saturation_per_kpa"], e)

    def stiffening_groups(self, segment: int) -> tuple[tuple[float, tuple[int, ...]], ...]:
        """A segment's stiffening as (beta, channel indices) per stiffening parameter, in
        channel order: tied actuators share one beta applied to the sum of what they feel,
        K = K0 (1 + sum beta sum e)."""
        groups: dict[str, list] = {}
        for name in self._s.segments[segment].channels:
            leaf = f"{name}.stiffening_per_kpa"
            entry = groups.setdefault(self._s.leaf_parameter[leaf], [self._leaves[leaf], []])
            entry[1].append(self.channel_names.index(name))
        return tuple((beta, tuple(idx)) for beta, idx in groups.values())

    def segment_value(self, segment: int, key: str) -> float:
        return self._leaves[f"{self._s.segments[segment].name}.{key}"]

    # -- views -------------------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """What ``GET /arm`` shows: the arm's shape, its channels and groups, its lattice."""
        spec = self._s.spec.lattice
        return {
            "name": self.name, "hash": self.structure_hash, "description": self.description,
            "segments": [{"name": s.name, "length_m": self.segment_value(s.index, "length_m"),
                          "end_cap_m": self.segment_value(s.index, "end_cap_m"),
                          "channels": list(s.channels)} for s in self._s.segments],
            "channels": [{"name": c.name, "kind": c.kind, "segment": c.segment,
                          "limit_kpa": c.limit_kpa} for c in self._s.channels],
            "exclusive": [list(g) for g in self._s.exclusive],
            "lattice": None if spec is None else {
                "axes": [{"name": a.name, "channels": list(a.channels), "count": a.count,
                          "max_kpa": a.max_kpa} for a in spec.axes],
                "mirror": None if spec.mirror is None else spec.mirror.model_dump()},
        }

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Arm) and self._s.digest == other._s.digest and \
            self.name == other.name and dict(self._leaves) == dict(other._leaves)

    def __hash__(self) -> int:
        return hash((self._s.digest, self.name, tuple(sorted(self._leaves.items()))))

    def __repr__(self) -> str:
        return f"Arm({self.name!r}, channels={self.channel_names})"

    def __reduce__(self):
        """Pickled as its file's tables and its values (planning workers receive arms): the
        structure is resolved again on the other side, once per process."""
        return _unpickle_arm, (self._s.spec.model_dump_json(), self._s.source,
                               dict(self._leaves))

    def _check_factors(self, name_of: Callable[[str], str]) -> None:
        """Every segment's stiffness factor and stretch stay > 0 within the channels' limits
        (exclusive channels one at a time): the rod would have no stiffness, or no length."""
        for seg in self._s.segments:
            for key, what in (("stiffening_per_kpa", "stiffness factor 1 + sum beta e"),
                              ("extension_per_kpa", "stretch 1 + sum x e")):
                worst = 1.0 + self._worst(seg, key)
                if worst <= 0:
                    names = sorted({name_of(f"{c}.{key}") for c in seg.channels
                                    if self._leaves[f"{c}.{key}"]})
                    limits = ", ".join(f"{c} {self.channels[self.index(c)].limit_kpa:g}"
                                       for c in seg.channels)
                    raise ArmError(f"{', '.join(names)}: make the {what} of segment {seg.name} "
                                   f"= {worst:.3g} <= 0 within the channels' limits ({limits} "
                                   "kPa)")

    def _worst(self, seg: Segment, key: str) -> float:
        """The smallest sum of ``key`` x felt pressure over the limits' box, one channel of
        each exclusive group at a time (extending actuators count their strain too)."""
        terms: dict[int | str, float] = {}
        for name in seg.channels:
            i = self.index(name)
            e = float(self.felt(i, np.array(self.channels[i].limit_kpa)))
            value = self._leaves[f"{name}.{key}"] * e
            if key == "extension_per_kpa" and self.channels[i].kind == "extending":
                value += min(0.0, float(self.strain(i, np.array(e))))
            group = next((g for g, members in enumerate(self._s.exclusive)
                          if name in members), name)
            terms[group] = min(terms.get(group, 0.0), value)
        return sum(min(0.0, v) for v in terms.values())


@functools.lru_cache(maxsize=32)
def _structure_of(spec_json: str, source: str) -> _Structure:
    return _resolve(ArmSpec.model_validate_json(spec_json), source)._s


def _unpickle_arm(spec_json: str, source: str, leaves: dict) -> Arm:
    return Arm(_structure_of(spec_json, source), leaves)


def _check_values(field: str, values: np.ndarray, low: float, high: float, unit: str) -> None:
    bad = ~np.isfinite(values) | (values < low) | (values > high)
    if bad.any():
        i = int(np.argmax(bad))
        raise ModelInputError(
            f"{field} = {float(values[i])!r} at index {i} is outside [{low}, {high}] {unit}"
            if np.isfinite(values[i])
            else f"{field} = {float(values[i])!r} at index {i} is not finite")


def _number(value: Any, field: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)) \
            or not math.isfinite(value):
        raise ArmError(f"{field} = {value!r} must be a finite number")
    return float(value)


def _check_range(field: str, value: float, info: Parameter | LeafKind) -> None:
    kind = LEAF_KINDS[info.kind] if isinstance(info, Parameter) else info
    low, high = kind.physical
    if not low <= value <= high:
        unit = "" if kind.unit == "1" else f" {kind.unit}"
        raise ArmError(f"{field} = {value!r} is outside [{low}, {high}]{unit} ({kind.why})")


# -- resolving a file -----------------------------------------------------------------------

def _leaf_kinds(spec: ArmSpec) -> dict[str, str]:
    """Every leaf path of the file -> its kind, in the file's order."""
    out = {"gravity_m_s2": "gravity"}
    for seg in spec.segments:
        for key, kind in SEGMENT_LEAVES.items():
            out[f"{seg.name}.{key}"] = kind
        for act in seg.actuators:
            for key, kind in ACTUATOR_LEAVES.items():
                out[f"{act.name}.{key}"] = kind or ACTUATOR_KINDS[act.kind].strain_kind
    out["tip.mass_g"] = "tip_mass"
    for key in MOUNT_KEYS:
        out[f"mount.{key}"] = "tilt"
    for key in REGISTRATION_KEYS:
        out[f"registration.{key}"] = ("registration_angle" if key.endswith("_rad")
                                      else "registration_offset")
    return out


def _leaf_values(spec: ArmSpec) -> dict[str, tuple[str, float]]:
    """Every leaf path -> (the file's dotted field, its value)."""
    out = {"gravity_m_s2": ("gravity_m_s2", spec.gravity_m_s2)}
    for i, seg in enumerate(spec.segments):
        for key in SEGMENT_LEAVES:
            out[f"{seg.name}.{key}"] = (f"segments[{i}].{key}", getattr(seg, key))
        for j, act in enumerate(seg.actuators):
            for key in ACTUATOR_LEAVES:
                out[f"{act.name}.{key}"] = (f"segments[{i}].actuators[{j}].{key}",
                                            getattr(act, key))
    out["tip.mass_g"] = ("tip.mass_g", spec.tip.mass_g)
    for key in MOUNT_KEYS:
        out[f"mount.{key}"] = (f"mount.{key}", getattr(spec.mount, key))
    reg = spec.registration
    for key in REGISTRATION_KEYS[:3]:
        out[f"registration.{key}"] = (f"registration.{key}", getattr(reg, key))
    for k, key in enumerate(REGISTRATION_KEYS[3:]):
        out[f"registration.{key}"] = (f"registration.offset_m[{k}]", reg.offset_m[k])
    return out


def _resolve(spec: ArmSpec, source: str) -> Arm:
    """Check every rule that spans tables and every physical range; build the Arm."""
    def bad(where: str, message: str) -> ArmError:
        return ArmError(f"{source}: {where} {message}" if where else f"{source}: {message}")

    if spec.format != ARM_FORMAT:
        raise bad("format", f"= {spec.format!r} must be {ARM_FORMAT!r}")
    if not NAME_PATTERN.match(spec.name):
        raise bad("name", f"= {spec.name!r} must be 1-64 letters, digits, '.', '_' or '-', "
                          "starting with a letter or digit")
    # names
    channels: list[Channel] = []
    segments: list[Segment] = []
    seen: dict[str, str] = {}
    for i, seg in enumerate(spec.segments):
        where = f"segments[{i}].name"
        _check_identifier(seg.name, where, seen, bad)
        seen[seg.name] = where
        for j, act in enumerate(seg.actuators):
            at = f"segments[{i}].actuators[{j}]"
            _check_identifier(act.name, f"{at}.name", seen, bad)
            if act.name == PRESSURES_FIELD:
                raise bad(f"{at}.name", f"= {act.name!r} is reserved: its alias "
                                        f"{act.name}_kpa is the field of every channel's "
                                        "pressures (docs/formats.md)")
            seen[act.name] = f"{at}.name"
            kind = ACTUATOR_KINDS.get(act.kind)
            if kind is None:
                raise bad(f"{at}.kind", f"= {act.kind!r} must be one of "
                                        f"{', '.join(ACTUATOR_KINDS)}")
            extra = {}
            for key in ("direction_deg", "handedness"):
                value = getattr(act, key)
                if key not in kind.keys:
                    if value is not None:
                        raise bad(f"{at}.{key}", f"is only for a "
                                  f"{_kind_with(key)} actuator, not a {act.kind} one")
                    continue
                if value is None:
                    if kind.keys[key] is ...:
                        raise bad(f"{at}.{key}", f"is required for a {act.kind} actuator "
                                                 "(+1 or -1: the sign of its twist)")
                    value = kind.keys[key]
                extra[key] = value
            if "handedness" in extra and extra["handedness"] not in (1, -1):
                raise bad(f"{at}.handedness", f"= {extra['handedness']!r} must be +1 or -1")
            if "direction_deg" in extra and not -360.0 <= extra["direction_deg"] <= 360.0:
                raise bad(f"{at}.direction_deg", f"= {extra['direction_deg']:g} must be within "
                                                 "[-360, 360] degrees")
            if not 0.0 < act.limit_kpa <= LIMIT_MAX_KPA:
                raise bad(f"{at}.limit_kpa", f"= {act.limit_kpa:g} " + (
                    f"exceeds {LIMIT_MAX_KPA:g} kPa (the regulators' range)"
                    if act.limit_kpa > 0 else "must be > 0 kPa"))
            channels.append(Channel(act.name, len(channels), act.kind, seg.name, i,
                                    float(act.limit_kpa), ao=act.ao, monitor=act.monitor,
                                    **{k: (float(v) if k == "direction_deg" else int(v))
                                       for k, v in extra.items()}))
        segments.append(Segment(seg.name, i, tuple(a.name for a in seg.actuators)))
    if not channels:
        raise bad("segments", "have no actuators: an arm needs at least one channel")
    names = [c.name for c in channels]
    for key in ("ao", "monitor"):
        wired = [(c.name, getattr(c, key)) for c in channels if getattr(c, key) is not None]
        for k, (name, out) in enumerate(wired):
            other = next((n for n, o in wired[:k] if o == out), None)
            if other is not None:
                i, j = _position(spec, name)
                raise bad(f"segments[{i}].actuators[{j}].{key}",
                          f"= {out!r} is also {other}'s: one {key} drives one channel")
    # exclusive groups
    grouped: dict[str, int] = {}
    for g, group in enumerate(spec.exclusive):
        if len(group) < 2:
            raise bad(f"exclusive[{g}]", f"= {list(group)} must name at least 2 channels")
        for channel in group:
            if channel not in names:
                raise bad(f"exclusive[{g}]", f"names {channel!r}, not a channel (channels: "
                                             f"{', '.join(names)})")
            if channel in grouped:
                raise bad(f"exclusive[{g}]", f"names {channel!r} again: a channel is in at "
                          f"most one group (it is in exclusive[{grouped[channel]}])")
            grouped[channel] = g
    exclusive = tuple(tuple(g) for g in spec.exclusive)
    if spec.lattice is not None:
        _check_lattice(spec.lattice, channels, exclusive, bad)
    # leaves and parameters
    kinds = _leaf_kinds(spec)
    values = _leaf_values(spec)
    for path, (where, value) in values.items():
        try:
            _check_range(where, float(value), LEAF_KINDS[kinds[path]])
        except ArmError as exc:
            raise ArmError(f"{source}: {exc}") from None
    aliases = spec.parameters
    named = aliases is not None
    aliases = dict(aliases or {})
    leaf_parameter: dict[str, str] = {}
    parameters: dict[str, tuple[str, ...]] = {}
    for alias, target in aliases.items():
        where = f"parameters.{alias}"
        if not CHANNEL_PATTERN.match(alias) and alias not in kinds:
            raise bad(where, "must be a lower-case name (letters, digits, '_'), or a leaf's "
                             "own path")
        if alias in ("arm", "model"):
            raise bad(where, "is reserved (the model hash's own keys)")
        leaves = (target,) if isinstance(target, str) else tuple(target)
        if not leaves:
            raise bad(where, "must name at least one leaf")
        for leaf in leaves:
            if leaf not in kinds:
                raise bad(where, f"names {leaf!r}, not a leaf of this arm (leaves are "
                                 "<segment>.<key>, <channel>.<key>, tip.mass_g, mount.*, "
                                 "registration.*, gravity_m_s2)")
            if leaf in leaf_parameter:
                raise bad(where, f"names {leaf!r}, already set by parameters."
                                 f"{leaf_parameter[leaf]}: a leaf is in at most one alias")
            leaf_parameter[leaf] = alias
        first = leaves[0]
        for leaf in leaves[1:]:
            if kinds[leaf] != kinds[first]:
                raise bad(where, f"ties {first} ({kinds[first]}) and {leaf} ({kinds[leaf]}): "
                                 "tied leaves must be of one kind")
            if values[leaf][1] != values[first][1]:
                raise bad(where, f"ties {first} = {values[first][1]!r} and {leaf} = "
                                 f"{values[leaf][1]!r}: tied leaves must start equal")
        parameters[alias] = leaves
    for leaf in kinds:
        if leaf not in leaf_parameter:
            if leaf in parameters:
                raise bad(f"parameters.{leaf}", "is a leaf's path, but names another leaf")
            parameters[leaf] = (leaf,)
            leaf_parameter[leaf] = leaf
    info: dict[str, Parameter] = {}
    plausible_override = dict(spec.plausible)
    for name, leaves in parameters.items():
        kind = LEAF_KINDS[kinds[leaves[0]]]
        value = float(values[leaves[0]][1])
        plausible, why = _default_plausible(kind, value)
        if name in plausible_override:
            given = plausible_override.pop(name)
            low, high = given.low, given.high
            if not kind.physical[0] <= low < high <= kind.physical[1]:
                raise bad(f"plausible.{name}", f"= [{low:g}, {high:g}] must be an interval "
                          f"within [{kind.physical[0]:g}, {kind.physical[1]:g}]")
            if not low <= value <= high:
                raise bad(f"plausible.{name}", f"= [{low:g}, {high:g}] must hold its value "
                                               f"{value:g}")
            plausible, why = (float(low), float(high)), given.why or why
        scale = abs(value) if kind.scale_from_value and value else kind.scale
        info[name] = Parameter(name=name, leaves=leaves, kind=kind.name, unit=kind.unit,
                               identity=kind.identity, extension=kind.extension,
                               physical=kind.physical, plausible=plausible, why=why,
                               fit_bounds=plausible if kind.fittable else None, scale=scale,
                               named=named and name in aliases)
    if plausible_override:
        raise bad(f"plausible.{next(iter(plausible_override))}", "is not a parameter")
    # what a fit frees, how a random arm differs
    if spec.fit.free is None:
        fit_free = tuple(n for n, p in info.items() if LEAF_KINDS[p.kind].free)
    else:
        for name in spec.fit.free:
            if name not in info:
                raise bad("fit.free", f"names {name!r}, not a parameter")
            if info[name].fit_bounds is None:
                raise bad("fit.free", f"names {name!r}, a {info[name].kind} a fit cannot free")
        if len(set(spec.fit.free)) != len(spec.fit.free):
            raise bad("fit.free", "names a parameter twice")
        fit_free = tuple(spec.fit.free)
    if spec.random is None:
        random = {n: LEAF_KINDS[p.kind].random for n, p in info.items()
                  if LEAF_KINDS[p.kind].random is not None}
    else:
        random = {}
        for name, (mode, low, high) in spec.random.items():
            where = f"random.{name}"
            if name not in info:
                raise bad(where, "is not a parameter")
            plausible = info[name].plausible
            if low > high:
                raise bad(where, f"= [{mode!r}, {low:g}, {high:g}]: low > high")
            if mode == "scale" and low <= 0:
                raise bad(where, f"= [{mode!r}, {low:g}, {high:g}]: a scale must be > 0")
            if mode == "value" and not plausible[0] <= low <= high <= plausible[1]:
                raise bad(where, f"= [{mode!r}, {low:g}, {high:g}] must draw within "
                                 f"[{plausible[0]:g}, {plausible[1]:g}]")
            random[name] = (mode, float(low), float(high))
    structure = _Structure(
        spec=spec, source=source, channels=tuple(channels), segments=tuple(segments),
        exclusive=exclusive, parameters=MappingProxyType(info),
        leaf_parameter=MappingProxyType(leaf_parameter), fit_free=fit_free,
        random=MappingProxyType(random),
        digest=_digest(spec, channels, exclusive, parameters))
    arm = Arm(structure, {path: float(v) for path, (_, v) in values.items()})

    def where_of(leaf: str) -> str:
        return values[leaf][0]
    try:
        arm._check_factors(where_of)
    except ArmError as exc:
        raise ArmError(f"{source}: {exc}") from None
    return arm


def _kind_with(key: str) -> str:
    return next(k for k, v in ACTUATOR_KINDS.items() if key in v.keys)


def _position(spec: ArmSpec, channel: str) -> tuple[int, int]:
    for i, seg in enumerate(spec.segments):
        for j, act in enumerate(seg.actuators):
            if act.name == channel:
                return i, j
    raise KeyError(channel)


def _check_identifier(name: str, where: str, seen: dict[str, str], bad) -> None:
    if not CHANNEL_PATTERN.match(name):
        raise bad(where, f"= {name!r} must be a lower-case letter, then up to 31 letters, "
                         "digits or '_'")
    if name in RESERVED:
        raise bad(where, f"= {name!r} is reserved ({', '.join(RESERVED)} are leaves of their "
                         "own)")
    if name in seen:
        raise bad(where, f"= {name!r} is already {seen[name]}: segment and channel names are "
                         "unique across the arm")


def _check_lattice(lattice: LatticeSpec, channels: list[Channel], exclusive, bad) -> None:
    limits = {c.name: c.limit_kpa for c in channels}
    used: dict[str, str] = {}
    axis_names: list[str] = []
    size = 1
    sheets = 1
    for a, axis in enumerate(lattice.axes):
        where = f"lattice.axes[{a}]"
        if not CHANNEL_PATTERN.match(axis.name) or axis.name in axis_names:
            raise bad(f"{where}.name", f"= {axis.name!r} must be a lower-case name, unique "
                                       "among the axes")
        axis_names.append(axis.name)
        for channel in axis.channels:
            if channel not in limits:
                raise bad(f"{where}.channels", f"names {channel!r}, not a channel (channels: "
                                               f"{', '.join(limits)})")
            if channel in used:
                raise bad(f"{where}.channels", f"names {channel!r}, already on axis "
                                               f"{used[channel]}: a channel is on one axis")
            used[channel] = axis.name
        if len(axis.channels) > 1 and set(axis.channels) not in [set(g) for g in exclusive]:
            raise bad(f"{where}.channels", f"= {list(axis.channels)}: an axis of several "
                      "channels must be exactly one exclusive group (one channel at a time)")
        if not 2 <= axis.count <= 401:
            raise bad(f"{where}.count", f"= {axis.count} must be from 2 to 401")
        lowest = min(limits[c] for c in axis.channels)
        if not 0 < axis.max_kpa <= lowest:
            raise bad(f"{where}.max_kpa", f"= {axis.max_kpa:g} must be > 0 and at most "
                      f"{lowest:g} kPa (the limit of its channels)")
        size *= axis.count
        sheets *= len(axis.channels)
    if sheets * size > LATTICE_MAX_POINTS:
        raise bad("lattice", f"has {sheets * size:,} points (sheets x counts), more than "
                  f"{LATTICE_MAX_POINTS:,}: drop the lattice and use the continuous planner")
    if lattice.mirror is not None:
        mirror = lattice.mirror
        axis = next((ax for ax in lattice.axes if ax.name == mirror.axis), None)
        if axis is None:
            raise bad("lattice.mirror.axis", f"= {mirror.axis!r} is not an axis (axes: "
                                             f"{', '.join(axis_names)})")
        if len(axis.channels) != 2:
            raise bad("lattice.mirror.axis", f"= {mirror.axis!r} has {len(axis.channels)} "
                      "channel(s): a mirrored axis has exactly two, one the mirror of the "
                      "other")


def _default_plausible(kind: LeafKind, value: float) -> tuple[tuple[float, float], str]:
    """A kind's plausible range for a leaf of this value, and its reason."""
    if kind.plausible_factor is not None and value:
        lo, hi = sorted((value * kind.plausible_factor[0], value * kind.plausible_factor[1]))
    elif kind.plausible is not None:
        lo, hi = kind.plausible
    else:
        return kind.physical, kind.why
    return (max(lo, kind.physical[0]), min(hi, kind.physical[1])), kind.plausible_why


def _digest(spec: ArmSpec, channels: list[Channel], exclusive, parameters) -> str:
    payload = {
        "segments": [seg.name for seg in spec.segments],
        "actuators": [{"name": c.name, "kind": c.kind, "segment": c.segment,
                       **{k: getattr(c, k) for k in ACTUATOR_KINDS[c.kind].keys}}
                      for c in channels],
        "exclusive": [list(g) for g in exclusive],
        "parameters": {name: list(leaves) for name, leaves in parameters.items()
                       if leaves != (name,)},
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:16]


LEGACY_STRUCTURE_DIGEST = "02656f7736d4dbc8"
"""The structure digest of ``arms/br2.toml``: the BR²'s model hash has no ``arm`` term, so
every hash made before arm files stands (``tests/physics/test_arm.py`` checks the file)."""


# -- reading files --------------------------------------------------------------------------

def arm_dirs() -> list[Path]:
    """Where arm names are looked up: ``$BR2LAB_ARM_DIR`` (read when called), then the
    shipped ``arms/``."""
    env = os.environ.get("BR2LAB_ARM_DIR")
    return ([Path(env)] if env else []) + [ARMS_DIR]


def resolve_arm(name_or_path: str | os.PathLike) -> tuple[Path, str, bool]:
    """(the file, how errors name it, found by name) behind an arm name (looked up in
    ``arm_dirs()``) or a path (anything with a separator or ending in .toml)."""
    text = os.fspath(name_or_path)
    if os.sep in text or text.endswith(".toml") or (os.altsep and os.altsep in text):
        path = Path(text)
        if not path.exists():
            raise ArmError(f"arm file {text}: no such file")
        return path, text, False
    if not NAME_PATTERN.match(text):
        raise ArmError(f"arm = {text!r} must be 1-64 letters, digits, '.', '_' or '-' (a name "
                       "in the arm folders), or a path to a .toml file")
    for directory in arm_dirs():
        candidate = Path(directory) / f"{text}.toml"
        if os.path.lexists(candidate):            # file or not: reading it says why not
            shipped = Path(directory) == ARMS_DIR
            return candidate, f"arms/{text}.toml" if shipped else str(candidate), True
    raise ArmError(f"arm {text!r} is not known; known arms: {', '.join(arm_names()) or '(none)'}")


def load_arm(name_or_path: str | os.PathLike | Arm) -> Arm:
    """The arm of a name (``$BR2LAB_ARM_DIR``, then the shipped ``arms/``) or of a file; an Arm
    is returned as it is. ``ArmError`` names the file, the field and the limit."""
    if isinstance(name_or_path, Arm):
        return name_or_path
    path, label, by_name = resolve_arm(name_or_path)
    try:
        stat = path.stat()
    except OSError as exc:                        # a dangling link in an arm folder
        raise ArmError(f"{label}: not readable ({exc.strerror})") from None
    return _read(str(path.resolve()), stat.st_mtime_ns, stat.st_size, label, by_name)


@functools.lru_cache(maxsize=64)
def _read(path: str, mtime_ns: int, size: int, label: str, by_name: bool) -> Arm:
    """One file, read and resolved once per version of it (an Arm is immutable)."""
    try:
        data = load_toml(path, MAX_ARM_FILE_BYTES)
    except TomlFileError as exc:
        raise ArmError(label + str(exc).removeprefix(path)) from None
    arm = parse_arm(data, source=label)
    if by_name and arm.name != Path(path).stem:
        raise ArmError(f"{label}: name = {arm.name!r} is not its file's name "
                       f"{Path(path).stem!r} (an arm in an arm folder is <name>.toml)")
    return arm


def parse_arm(data: Any, *, source: str = "<arm>") -> Arm:
    """Validate a decoded arm file; the first problem is an ArmError naming the field."""
    if not isinstance(data, dict):
        raise ArmError(f"{source}: must be a TOML table")
    try:
        spec = ArmSpec.model_validate(data)
    except ValidationError as exc:
        raise ArmError(f"{source}: {_describe(exc.errors()[0])}") from None
    return _resolve(spec, source)


_BOUNDS = {"greater_than_equal": ">=", "greater_than": ">", "less_than_equal": "<=",
           "less_than": "<"}


def _describe(error: dict) -> str:
    """One pydantic error as the file's reader needs it: the dotted field (list items as
    ``[i]``), its value, the rule it broke."""
    where = ""
    for part in error["loc"]:
        if isinstance(part, int):
            where += f"[{part}]"
        elif not str(part).startswith(("function-", "tagged-")) and part not in (
                "str", "tuple[str, ...]", "tuple[...]"):
            where += f".{part}" if where else str(part)
    kind, value, ctx = error["type"], error.get("input"), error.get("ctx") or {}
    shown = f"{value:g}" if isinstance(value, float) else repr(value)
    if kind in _BOUNDS:
        message = f"= {shown} must be {_BOUNDS[kind]} {next(iter(ctx.values())):g}"
    elif kind in ("float_type", "float_parsing", "finite_number"):
        message = f"= {shown} must be a finite number"
    elif kind in ("int_type", "int_parsing", "int_from_float"):
        message = f"= {shown} must be an integer"
    elif kind in ("string_type", "string_too_short"):
        message = f"= {shown} must be a non-empty string"
    elif kind == "literal_error":
        message = f"= {shown} must be one of {ctx.get('expected', '')}"
    elif kind == "extra_forbidden":
        message = "is not a known field"
    elif kind == "missing":
        message = "is required"
    elif kind in ("too_short", "too_long"):
        message = f"= {shown} has the wrong number of entries ({error['msg']})"
    elif kind in ("model_type", "dict_type", "model_attributes_type"):
        message = "must be a table"
    elif kind in ("tuple_type", "list_type"):
        message = f"= {shown} must be a list"
    else:
        message = error["msg"]
    return f"{where} {message}" if where else message


def arm_names() -> list[str]:
    """Every arm in the arm folders, by name."""
    return sorted({p.stem for d in arm_dirs() for p in Path(d).glob("*.toml")})

