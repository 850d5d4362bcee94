"""The rig file (TOML): channels, limits, calibration, transport, digitizer, the simulated arm.

A rig file says what this lab's rig is, so the same run can go to the simulator, to a myRIO
over the USB LAN, or over a serial cable by changing one file. With no file the simulated rig
is used (``default_rig()``, the same as ``rigs/sim.toml``); a shipped rig file may be named
alone (``--rig compose-sim``).

A rig file drives one arm (``arms/<name>.toml``, the model's: ``load_rig(path, arm)``, the
BR²'s when none is given). Its ``[channels.<name>]`` tables name that arm's channels; each
channel's limit, AO and monitor default to the arm's, and a limit may be lowered, never
raised; a rig file without ``[channels]`` drives every channel of the arm at the arm's limits.
The arm's exclusive groups come with it into the limits (``ChannelLimits``).

Each table is a pydantic model: bounds stand in ``Field``, unknown keys are refused, and every
default stands here and nowhere else (the drivers and the executor take their defaults from
these models). Every problem is a ``RigFileError`` naming the file and the dotted field, e.g.
``rigs/x.toml: channels.prox_bend.limit_kpa = 200 exceeds the arm's limit 172.36 kPa (arm
br2-two-segment)``.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    PrivateAttr,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)

from br2bridge.curve import ClientKeys, CurveError, check_public_key, load_key_pair
from br2lab.resources import RIGS_DIR, FileRefused, read_regular_file
from br2lab.rig.registration import RigidTransform
from br2lab.rig.safety import ChannelLimits, default_arm
from br2lab.tomlfile import TomlFileError, load_toml

RIG_FORMAT = "br2lab-rig/1"
"""A rig file's ``format`` (optional: a file without one is of this format; docs/formats.md)."""
MAX_CALIBRATION_BYTES = 1 << 20
"""A calibration table at most (the shipped ones are under 2 KB)."""

TRANSPORTS = ("sim", "zmq", "serial")
_HCI_BAUD_RATES = (9600, 14400, 19200, 28800, 38400, 57600, 115200)
"""The MicroScribe's rates (``br2lab.rig.hci.BAUD_RATES``; tests/rig checks they agree)."""
DIGITIZERS = ("sim", "microscribe", "manual", "none")
STYLUS_TIPS = ("point", "ball", "custom")
"""The MicroScribe's tips (``br2lab.rig.hci``): the standard point and ball tips, or a custom one
given by the three deltas of an ``MSTIP.DAT``."""
MSTIP_MAX_IN = 2.0
"""A tip further than this from the point tip is a unit mistake (mm typed for inches)."""


class RigFileError(ValueError):
    """A rig file the host refuses; the message names the file and the field."""


class _Table(BaseModel):
    """A TOML table: unknown keys refused, numbers strict (no "1" for 1, no true for 1)."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


def _vec3(value: Any) -> tuple[float, float, float]:
    ok = isinstance(value, (list, tuple)) and len(value) == 3 and all(
        isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
        for x in value)
    if not ok:
        raise ValueError(f"= {value!r} must be a list of 3 finite numbers")
    return tuple(float(x) for x in value)


Vec3 = Annotated[tuple[float, float, float], BeforeValidator(_vec3)]
Seconds = Annotated[float, Field(allow_inf_nan=False)]


def _context_arm(info: ValidationInfo):
    """The arm the rig file is read for (``load_rig``'s ``arm``), the BR²'s by default."""
    arm = (info.context or {}).get("arm")
    return arm if arm is not None else default_arm()


class ChannelSpec(_Table):
    """One actuator's channel: its limit, calibration (for the sim bridge), slew, myRIO AO."""

    name: str
    limit_kpa: float = Field(allow_inf_nan=False, ge=0.0)
    calibration: str | list = "nominal"
    """"nominal", "nominal:<kPa/V>", a CSV path (relative to the rig file), or [[V, kPa], ...]."""
    slew_kpa_s: float | None = Field(None, allow_inf_nan=False, ge=0.0)
    ao: str | None = Field(None, min_length=1)
    monitor: str | None = Field(None, min_length=1)

    @field_validator("limit_kpa")
    @classmethod
    def _within_the_arm(cls, limit: float, info: ValidationInfo) -> float:
        if limit <= 0:
            raise ValueError("must be > 0")
        arm = _context_arm(info)
        ceiling = arm.channels[arm.index(info.data["name"])].limit_kpa
        if limit > ceiling:
            raise ValueError(f"= {limit:g} exceeds the arm's limit {ceiling:g} kPa "
                             f"(arm {arm.name})")
        return limit

    @field_validator("slew_kpa_s")
    @classmethod
    def _zero_is_none(cls, slew: float | None) -> float | None:
        return slew or None

    @field_validator("calibration")
    @classmethod
    def _calibration(cls, cal: Any, info: ValidationInfo) -> Any:
        base_dir = (info.context or {}).get("base_dir")
        if isinstance(cal, str):
            if cal == "nominal" or cal.startswith("nominal:"):
                return cal
            path = Path(cal)
            if not path.is_absolute() and base_dir is not None:
                path = Path(base_dir) / path
            if not path.exists():
                raise ValueError(f"= {cal!r}: no such file ({path})")
            try:                          # the bridge reads it: a FIFO would hold it for ever
                read_regular_file(path, limit=MAX_CALIBRATION_BYTES, follow_symlinks=True)
            except OSError as exc:
                why = exc if isinstance(exc, FileRefused) else exc.strerror
                raise ValueError(f"= {cal!r}: {why} ({path})") from None
            return str(path)
        if all(isinstance(p, list) and len(p) == 2 for p in cal):
            try:
                pairs = [[float(v), float(p)] for v, p in cal]
            except (TypeError, ValueError):
                raise ValueError(f"= {cal!r}: every [volts, kPa] pair must be two numbers") \
                    from None
            if not all(math.isfinite(x) for pair in pairs for x in pair):
                raise ValueError(f"= {cal!r}: volts and kPa must be finite")
            return pairs
        raise ValueError(f"= {cal!r} must be \"nominal\", \"nominal:<kPa/V>\", a CSV path or a "
                         "list of [volts, kPa] pairs")


def _arm_channel(channel) -> dict:
    """A channel's rig-file defaults from its arm: the arm's limit, AO and monitor."""
    return {"name": channel.name, "limit_kpa": channel.limit_kpa,
            **{k: v for k in ("ao", "monitor") if (v := getattr(channel, k)) is not None}}


def _default_channels() -> tuple[ChannelSpec, ...]:
    return tuple(ChannelSpec(**_arm_channel(c)) for c in default_arm().channels)


class CurveSpec(_Table):
    """ZeroMQ CURVE on the link (``[transport.curve]``): the bridge's public key pinned, the
    host's own key pair; both made by ``br2bridge keys`` (hardware/PROTOCOL.md section 11)."""

    bridge_key: str
    """the bridge's public key, 40 Z85 characters (what ``br2bridge keys --name bridge`` printed)"""
    host_key_file: str
    """the host's ``.key_secret`` (relative to the rig file), mode 0600"""

    @field_validator("bridge_key")
    @classmethod
    def _z85(cls, key: str) -> str:
        try:
            check_public_key(key, "bridge_key")
        except CurveError as exc:
            raise ValueError(str(exc).removeprefix("bridge_key ")) from None
        return key

    @field_validator("host_key_file")
    @classmethod
    def _key_pair(cls, name: str, info: ValidationInfo) -> str:
        path = Path(name)
        base_dir = (info.context or {}).get("base_dir")
        if not path.is_absolute() and base_dir is not None:
            path = Path(base_dir) / path
        try:
            load_key_pair(str(path), "host_key_file")
        except CurveError as exc:
            raise ValueError(str(exc).removeprefix("host_key_file ")) from None
        return str(path)

    def keys(self) -> ClientKeys:
        """The keys the host's sockets use (read from the key file now)."""
        public, secret = load_key_pair(self.host_key_file, "transport.curve.host_key_file")
        return ClientKeys(self.bridge_key.encode("ascii"), public, secret)


class TransportSpec(_Table):
    """How the host reaches the bridge, and its timing rules (Lazy Pirate, heartbeat, TTL)."""

    kind: Literal["sim", "zmq", "serial"] = "sim"
    endpoint: str | None = Field(None, min_length=1, validate_default=True)
    """zmq: e.g. tcp://172.22.11.2:5555"""
    port: str | None = Field(None, min_length=1, validate_default=True)
    """serial: /dev/ttyUSB0 or a pyserial URL"""
    baud: int = Field(115200, ge=300, le=4_000_000)
    request_timeout_s: Seconds = Field(0.25, ge=0.005, le=10)
    retries: int = Field(3, ge=0, le=20)
    heartbeat_interval_s: Seconds = Field(0.2, ge=0.01, le=0.25)
    ttl_s: Seconds = Field(0.5, ge=0.001, le=60)
    expected_cal_id: str | None = Field(None, min_length=1)
    curve: CurveSpec | None = None
    """zmq: CURVE keys; without them the link is open to whoever reaches the port"""

    @field_validator("curve")
    @classmethod
    def _curve_for_zmq(cls, curve: CurveSpec | None, info: ValidationInfo) -> CurveSpec | None:
        if curve is not None and info.data.get("kind") != "zmq":
            raise ValueError("applies to transport.kind = \"zmq\" only (a serial link is a "
                             "cable; the sim rig has no link)")
        return curve

    def curve_keys(self) -> ClientKeys | None:
        return self.curve.keys() if self.curve is not None else None

    @field_validator("endpoint")
    @classmethod
    def _endpoint_for_zmq(cls, endpoint: str | None, info: ValidationInfo) -> str | None:
        if info.data.get("kind") == "zmq" and not endpoint:
            raise ValueError("is required when transport.kind = \"zmq\" "
                             "(e.g. \"tcp://172.22.11.2:5555\")")
        return endpoint

    @field_validator("port")
    @classmethod
    def _port_for_serial(cls, port: str | None, info: ValidationInfo) -> str | None:
        if info.data.get("kind") == "serial" and not port:
            raise ValueError("is required when transport.kind = \"serial\" "
                             "(e.g. \"/dev/ttyUSB0\")")
        return port


class SimSpec(_Table):
    """The simulated bridge's ITV0050 twin (only for transport.kind = "sim"). The bridge's own
    ``SimBackend`` has the same defaults: it runs alone on a myRIO, without br2lab."""

    tau_s: Seconds = Field(0.12, ge=0.001, le=10)
    """first-order time constant"""
    hysteresis_kpa: float = Field(4.5, allow_inf_nan=False, ge=0, le=50)
    """0.5 % F.S."""
    noise_kpa: float = Field(0.5, allow_inf_nan=False, ge=0, le=50)
    """output noise sigma"""
    accuracy_fs: float = Field(0.01, allow_inf_nan=False, ge=0, le=0.1)
    """static error bound, +-1 % F.S. (drawn once per channel)"""
    seed: int = Field(0, ge=0)
    heartbeat_timeout_s: Seconds = Field(1.0, ge=0.05, le=60)
    """the in-process bridge's watchdog"""
    supply_kpa: float = Field(600.0, allow_inf_nan=False, ge=0, le=1000)
    """the air supply the regulators share (the ITV0050 takes up to 1.0 MPa)"""


def _mstip(d: Any) -> tuple[float, float, float]:
    return (d.D5Delta, d.D4Delta, d.A5Delta)


class MstipDeltas(_Table):
    """``tip_deltas_in = { D5Delta = ..., D4Delta = ..., A5Delta = ... }``: the numbers of an
    MSTIP.DAT (inches; a missing one is 0)."""

    D5Delta: float = Field(0.0, allow_inf_nan=False, ge=-MSTIP_MAX_IN, le=MSTIP_MAX_IN)
    D4Delta: float = Field(0.0, allow_inf_nan=False, ge=-MSTIP_MAX_IN, le=MSTIP_MAX_IN)
    A5Delta: float = Field(0.0, allow_inf_nan=False, ge=-MSTIP_MAX_IN, le=MSTIP_MAX_IN)


class DigitizerSpec(_Table):
    """Which digitizer records the tip, and for the sim one, the truth it hides."""

    kind: Literal["sim", "microscribe", "manual", "none"] = "sim"
    port: str | None = Field(None, min_length=1, validate_default=True)
    """microscribe: serial device"""
    baud: int | None = None
    """microscribe: None = auto-baud"""
    timeout_s: Seconds = Field(1.0, ge=0.01, le=60)
    true_load_g: float | None = Field(None, allow_inf_nan=False, ge=0.0, le=50.0)
    """sim: the load really on the tip; None (the default): the load each run plans for"""
    noise_m: float = Field(0.0003, allow_inf_nan=False, ge=0.0, le=0.1)
    """sim: Gaussian noise per axis, metres"""
    offset_m: Vec3 = (0.0, 0.0, 0.0)
    """sim: a constant bias (a registration error)"""
    seed: int = Field(0, ge=0)
    unit: Literal["m", "cm", "mm"] = "mm"
    """manual: the unit the operator types in"""
    far_reading_m: float = Field(0.05, allow_inf_nan=False, ge=0.005, le=0.5)
    """manual: a typed reading further than this from the tip the model predicts at the step's
    pressures is refused unless the operator confirms it. 5 cm: the paper's prototype missed its
    model by 3.05 ± 0.97 cm (two sd past the mean), the rehearsal's random arms by 5.7 cm at
    worst; a unit slip (cm typed as mm) or a stylus off the tip misses by far more."""
    tip: Literal["point", "ball", "custom"] = "point"
    """microscribe: the stylus tip it wears"""
    tip_deltas_in: Annotated[MstipDeltas, AfterValidator(_mstip)] | None = Field(
        None, validate_default=True)
    """custom: MSTIP.DAT's D5, D4, A5 deltas"""

    @field_validator("port")
    @classmethod
    def _port_for_microscribe(cls, port: str | None, info: ValidationInfo) -> str | None:
        if info.data.get("kind") == "microscribe" and not port:
            raise ValueError("is required when digitizer.kind = \"microscribe\"")
        return port

    @field_validator("baud")
    @classmethod
    def _a_microscribe_rate(cls, baud: int | None) -> int | None:
        if baud is not None and baud not in _HCI_BAUD_RATES:
            raise ValueError(f"= {baud} must be one of {', '.join(map(str, _HCI_BAUD_RATES))}, "
                             "or absent to auto-baud")
        return baud

    @field_validator("tip_deltas_in")
    @classmethod
    def _deltas_for_custom(cls, deltas, info: ValidationInfo):
        custom = info.data.get("tip") == "custom"
        if deltas is None and custom:
            raise ValueError("is required when digitizer.tip = \"custom\" (e.g. "
                             "{ D5Delta = 0.242, D4Delta = 0.0, A5Delta = 0.0 }, inches)")
        if deltas is not None and not custom:
            raise ValueError("is only for digitizer.tip = \"custom\"")
        return deltas


class RunSpec(_Table):
    """How the executor samples each step: apply, wait ``settle_s``, then take
    ``samples_per_step`` tip samples at ``sample_rate_hz`` (the paper's apply-wait-digitize)."""

    settle_s: Seconds = Field(0.3, ge=0.0, le=60.0)
    samples_per_step: int = Field(5, ge=1, le=1000)
    sample_rate_hz: float = Field(50.0, allow_inf_nan=False, ge=0.1, le=1000.0)


SUSPENDER_WATCHES = ("setpoint", "supply", "digitizer", "bridge")
"""What a suspender can watch: a channel short of its setpoint (kPa), the supply (kPa), the
digitizer's tip distance from the base (m; silent counts as infinitely far), a bridge reboot."""

FLOOR_WATCHES = ("supply",)
"""Watches whose reading is bad when *below* ``suspend`` (the others: above it)."""


class SuspenderSpec(_Table):
    """One ``[[suspenders]]`` entry (bluesky's SuspendFloor/SuspendCeil): a run is suspended
    once ``watch`` is past ``suspend`` for ``hold_s``, and resumes by itself once it is back past
    ``resume`` (hysteresis: on the safe side of ``suspend``) for ``sleep_s``, from the start of
    the waypoint it was taking, approached from below. ``bridge`` takes no thresholds."""

    watch: Literal["setpoint", "supply", "digitizer", "bridge"]
    suspend: float | None = Field(None, allow_inf_nan=False, ge=0)
    """setpoint: kPa short of the command (above); supply: kPa (below); digitizer: m (above)"""
    resume: float | None = Field(None, allow_inf_nan=False, ge=0)
    """the band's other edge; default ``suspend``"""
    hold_s: Seconds = Field(0.0, ge=0.0, le=60.0)
    sleep_s: Seconds = Field(1.0, ge=0.0, le=600.0)
    while_suspended: Literal["hold", "vent"] = "hold"

    @model_validator(mode="after")
    def _band(self) -> SuspenderSpec:
        if self.watch == "bridge":
            if self.suspend is not None or self.resume is not None:
                raise ValueError("a bridge suspender watches the boot id: no suspend or resume")
            return self
        if self.suspend is None:
            raise ValueError(f"suspend: a {self.watch} suspender needs its threshold")
        resume = self.suspend if self.resume is None else self.resume
        floor = self.watch in FLOOR_WATCHES
        if (resume < self.suspend) if floor else (resume > self.suspend):
            raise ValueError(f"resume = {resume:g} must be {'>=' if floor else '<='} suspend = "
                             f"{self.suspend:g} (a {self.watch} suspender suspends "
                             f"{'below' if floor else 'above'} it)")
        return self

    @property
    def floor(self) -> bool:
        """True when the reading is bad below ``suspend`` (the others: above it)."""
        return self.watch in FLOOR_WATCHES

    @property
    def resume_at(self) -> float | None:
        """The band's resume edge: ``resume``, or ``suspend`` when none is given."""
        return self.suspend if self.resume is None else self.resume


class ArmSpec(BaseModel):
    """The simulated arm's truth (the sim digitizer only): ``random = SEED`` draws an arm
    (``br2lab.physics.arms``) around the model's arm's own description, and any of its
    parameters set here overrides it, within the arm's plausible ranges (its file's
    ``[plausible]``, ``Arm.check_plausible``: an arm outside them loaded, then failed every
    simulated reading); checked against the rig's arm when the file is read, against the
    model's arm when the digitizer is made. Without an ``[arm]`` table the simulated arm is
    the model in use."""

    model_config = ConfigDict(extra="allow", frozen=True)

    random: int | None = Field(None, ge=0, strict=True)

    @model_validator(mode="after")
    def _known_parameters(self, info: ValidationInfo) -> ArmSpec:
        self.arm(_context_arm(info))
        return self

    @property
    def overrides(self) -> dict[str, float]:
        return dict(self.model_extra or {})

    def arm(self, model_arm=None):
        """The arm: ``model_arm``'s description (default the BR²'s), randomised when asked,
        then the overrides."""
        from br2lab.physics.arm import LEGACY_ARM, ArmError, load_arm
        from br2lab.physics.arms import random_arm

        base = (model_arm if model_arm is not None else load_arm(LEGACY_ARM)).nominal
        fields = base.parameter_info
        for key, value in self.overrides.items():
            if key not in fields:
                raise ValueError(f"arm.{key} is not a rod parameter (known: random, "
                                 f"{', '.join(sorted(fields))})")
            if isinstance(value, bool) or not isinstance(value, (int, float)) or \
                    not math.isfinite(value):
                raise ValueError(f"arm.{key} = {value!r} must be a finite number")
        try:
            for key, value in self.overrides.items():
                fields[key].check_plausible(float(value))
            base = random_arm(self.random, base) if self.random is not None else base
            arm = base.with_params({k: float(v) for k, v in self.overrides.items()})
            arm.check_plausible()
        except ArmError as exc:
            raise ValueError(f"arm.{exc}") from None
        return arm


class CalibrationSpec(_Table):
    """``[calibration]``: the bridge's expected calibration id and the digitizer registration."""

    id: str | None = Field(None, min_length=1)
    registration: RigidTransform | None = None

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True,
                              arbitrary_types_allowed=True)

    @field_validator("registration", mode="before")
    @classmethod
    def _registration(cls, table: Any) -> RigidTransform | None:
        if table is None or isinstance(table, RigidTransform):
            return table
        try:
            return RigidTransform.from_dict(table)
        except (ValueError, TypeError) as exc:
            raise ValueError(str(exc)) from None


REGULATOR_SETTLE_S = 0.3
"""An ITV0050 step settles in about 0.1-0.4 s, depending on the volume downstream (the FREE):
a tip measured sooner is measured moving."""


class RigConfig(_Table):
    """A whole rig. ``make_regulator()`` / ``make_digitizer()`` build the drivers it names."""

    format: str = RIG_FORMAT
    name: str = Field("sim", min_length=1)
    for_arm: str | None = Field(None, min_length=1)
    """The arm this rig is wired for (an arm's name, ``arms/<name>.toml``); absent: the arm
    in use (the model's), whichever it is."""
    channels: tuple[ChannelSpec, ...] = Field(default_factory=_default_channels)
    transport: TransportSpec = Field(default_factory=TransportSpec)
    sim: SimSpec = Field(default_factory=SimSpec)
    digitizer: DigitizerSpec = Field(default_factory=DigitizerSpec)
    run: RunSpec = Field(default_factory=RunSpec)
    arm: ArmSpec | None = None
    calibration: CalibrationSpec = Field(default_factory=CalibrationSpec)
    suspenders: tuple[SuspenderSpec, ...] = ()
    source: str = "<default sim rig>"
    _driven_arm: Any = PrivateAttr(None)

    @model_validator(mode="before")
    @classmethod
    def _channels_by_name(cls, data: Any, info: ValidationInfo) -> Any:
        """``[channels.<name>]`` tables become ChannelSpecs named by their key, each with the
        arm's limit, AO and monitor unless the table sets them; no ``[channels]``: every
        channel of the arm."""
        arm = _context_arm(info)
        if not isinstance(data, dict):
            return data
        if "channels" not in data:
            return data | {"channels": tuple(_arm_channel(c) for c in arm.channels)}
        table = data["channels"]
        if isinstance(table, tuple):
            return data
        if not isinstance(table, dict) or not table:
            raise ValueError("channels must be a table of [channels.<name>] tables")
        for name in table:
            if name not in arm.channel_names:
                raise ValueError(f"channels.{name} is not a channel of arm {arm.name} "
                                 f"(channels: {', '.join(arm.channel_names)}): a rig file of "
                                 "another arm, or choose its arm (--arm, --model)")
        channels = [(_arm_channel(arm.channels[arm.index(name)]) | ch) if isinstance(ch, dict)
                    else ch for name, ch in table.items()]
        return data | {"channels": tuple(channels)}

    @model_validator(mode="after")
    def _remember_the_arm(self, info: ValidationInfo) -> RigConfig:
        self._driven_arm = _context_arm(info)
        return self

    @field_validator("suspenders", mode="before")
    @classmethod
    def _suspender_list(cls, value: Any) -> Any:
        """``[[suspenders]]`` is a TOML array of tables."""
        if isinstance(value, list):
            return tuple(value)
        if not isinstance(value, tuple):
            raise ValueError("must be an array of [[suspenders]] tables")
        return value

    @field_validator("format")
    @classmethod
    def _this_format(cls, value: str) -> str:
        if value != RIG_FORMAT:
            raise ValueError(f"= {value!r} is not {RIG_FORMAT!r}: a rig file of another br2lab "
                             "release (docs/formats.md says how to bring it to this one)")
        return value

    @model_validator(mode="after")
    def _arm_needs_the_sim_digitizer(self) -> RigConfig:
        if self.arm is not None and self.digitizer.kind != "sim":
            raise ValueError(f"arm: the simulated arm is what the sim digitizer measures; with "
                             f"digitizer.kind = \"{self.digitizer.kind}\" nothing would wear "
                             "it (remove [arm], or set digitizer.kind = \"sim\")")
        return self

    @property
    def registration(self) -> RigidTransform | None:
        return self.calibration.registration

    @property
    def calibration_id(self) -> str | None:
        return self.calibration.id

    @property
    def driven_arm(self):
        """The arm this rig file was read for (its channels, limits and exclusive groups)."""
        return self._driven_arm if self._driven_arm is not None else default_arm()

    def limits(self) -> ChannelLimits:
        """The rig's limits per channel with the arm's exclusive groups."""
        return ChannelLimits({c.name: c.limit_kpa for c in self.channels}, self.driven_arm)

    def bridge_config(self, out_dir: str | Path | None = None) -> dict:
        """The bridge's configuration (``br2bridge-config/1``, hardware/README.md) that drives
        this rig's channels: their names, limits (the rig file's, never above the arm's),
        outputs and monitors, slews and calibrations; a calibration CSV is named relative to
        ``out_dir``, the folder of the written file (the bridge reads it from there)."""
        from br2bridge.__main__ import CONFIG_FORMAT

        def calibration(spec):
            if isinstance(spec, str) and not spec.startswith("nominal") and out_dir is not None:
                return os.path.relpath(spec, out_dir)
            return spec

        channels = [{"name": c.name, "limit_kpa": c.limit_kpa,
                     **({"calibration": calibration(c.calibration)}
                        if c.calibration != "nominal" else {}),
                     **{k: v for k in ("slew_kpa_s", "ao", "monitor")
                        if (v := getattr(c, k)) is not None}} for c in self.channels]
        return {"format": CONFIG_FORMAT, "channels": channels}

    def check_arm(self, arm) -> None:
        """RigFileError unless this rig drives exactly the arm's channels (in any order): a
        model of another arm would plan pressures for regulators this rig does not have, or
        leave some of its FREEs uncommanded. The message names both."""
        rig = sorted(c.name for c in self.channels)
        if rig != sorted(arm.channel_names):
            raise RigFileError(
                f"{self.source}: rig {self.name} drives channels {', '.join(rig)}, but arm "
                f"{arm.name} has channels {', '.join(arm.channel_names)}: choose a rig file "
                "of this arm, or a model (--model, --arm) of the rig's arm")

    @property
    def settle_floor_s(self) -> float:
        """The shortest settle time after which a measured tip is at rest: the twin's 2.5 time
        constants (92 % of a step), or ``REGULATOR_SETTLE_S`` for real regulators."""
        if self.transport.kind == "sim":
            return round(2.5 * self.sim.tau_s, 3)
        return REGULATOR_SETTLE_S

    def make_regulator(self):
        """The Regulator this rig file describes (not yet connected)."""
        from br2lab.rig.regulator import SerialRegulator, SimRegulator, ZmqRegulator
        t = self.transport
        common = dict(limits=self.limits(), heartbeat_interval_s=t.heartbeat_interval_s,
                      ttl_s=t.ttl_s, expected_cal_id=t.expected_cal_id)
        if t.kind == "sim":
            return SimRegulator(
                twin=self.sim, calibration={c.name: c.calibration for c in self.channels},
                slew_kpa_s={c.name: c.slew_kpa_s for c in self.channels if c.slew_kpa_s},
                **common)
        if t.kind == "zmq":
            return ZmqRegulator(t.endpoint, request_timeout_s=t.request_timeout_s,
                                retries=t.retries, curve=t.curve_keys(), **common)
        return SerialRegulator(t.port, baud=t.baud, request_timeout_s=t.request_timeout_s,
                               retries=t.retries, **common)

    def make_digitizer(self, regulator=None, model=None):
        """The Digitizer this rig file describes; the sim one needs the regulator it watches and
        the model in use (the simulated arm, unless ``[arm]`` gives the arm's own truth). None
        when ``digitizer.kind = "none"``."""
        from br2lab.rig.digitizer import ManualDigitizer, MicroScribeDigitizer, SimDigitizer
        d = self.digitizer
        if d.kind == "none":
            return None
        if d.kind == "sim":
            if regulator is None or model is None:
                raise ValueError("the sim digitizer needs the regulator whose pressures it reads "
                                 "and the rod model of the simulated arm")
            if self.arm is not None:
                model = model.with_arm(self.arm.arm(model.arm))
            return SimDigitizer(regulator, model, true_load_g=d.true_load_g, noise_m=d.noise_m,
                                offset_m=d.offset_m, seed=d.seed)
        if d.kind == "microscribe":
            from br2lab.rig import hci
            tip = hci.custom_tip(*d.tip_deltas_in) if d.tip == "custom" else hci.TIPS[d.tip]
            return MicroScribeDigitizer(d.port, baud=d.baud, timeout_s=d.timeout_s,
                                        registration=self.registration, tip=tip)
        return ManualDigitizer(registration=self.registration, unit=d.unit)


# -- loading -------------------------------------------------------------------------------------

MAX_RIG_FILE_BYTES = 256 * 1024
"""A rig file is a page; inline calibration tables of a few hundred [volts, kPa] pairs per
channel are a few KB: refused past this before it is parsed."""


def default_rig(arm=None) -> RigConfig:
    """The simulated rig of ``arm`` (default the BR²: what ``rigs/sim.toml`` spells out)."""
    arm = arm if arm is not None else default_arm()
    return RigConfig.model_validate({"for_arm": arm.name}, context={"arm": arm})


def shipped_rigs() -> list[str]:
    """The names of the rig files shipped with br2lab (``rigs/<name>.toml``)."""
    return sorted(p.stem for p in RIGS_DIR.glob("*.toml"))


def load_rig(path: str | Path | None = None, arm=None) -> RigConfig:
    """Read and validate a rig file for ``arm`` (an ``Arm``; default the BR²); ``None`` gives
    the arm's default simulated rig. A bare name with no such file here (``compose-sim``) is
    the shipped rig file of that name, so an installed br2lab finds its rigs from any folder."""
    if path is None:
        return default_rig(arm)
    path, source = Path(path), str(path)
    if not path.exists() and str(path) in shipped_rigs():
        path, source = RIGS_DIR / f"{path}.toml", f"rigs/{path}.toml"
    try:
        data = load_toml(path, MAX_RIG_FILE_BYTES)
    except TomlFileError as exc:
        message = source + str(exc).removeprefix(str(path))
        if message == f"{source}: no such file":
            message = (f"{source}: no such rig file (shipped rig files, by name: "
                       f"{', '.join(shipped_rigs())})")
        raise RigFileError(message) from None
    return parse_rig(data, source=source, base_dir=path.parent, arm=arm)


def parse_rig(data: dict, *, source: str = "<rig>", base_dir: Path | None = None,
              arm=None) -> RigConfig:
    """Validate a decoded rig file for ``arm`` (default the BR²); the first problem is a
    RigFileError naming the field."""
    if isinstance(data, dict) and "source" in data:
        raise RigFileError(f"{source}: source is not a known field")
    arm = _arm_for(data, arm, source)
    try:
        return RigConfig.model_validate({**data, "source": source},
                                        context={"base_dir": base_dir, "arm": arm})
    except ValidationError as exc:
        channels = list(data.get("channels") or {}) if isinstance(data, dict) else []
        raise RigFileError(f"{source}: {_describe(exc.errors()[0], channels)}") from None


def _arm_for(data: Any, arm, source: str):
    """The arm a rig file is read for: ``arm`` (the one in use), which must be the file's
    ``for_arm`` when it names one; else the arm it names; else the BR²."""
    wanted = data.get("for_arm") if isinstance(data, dict) else None
    if not isinstance(wanted, str) or not wanted:
        return arm                                  # a bad for_arm: pydantic names it
    if arm is not None:
        if arm.name != wanted:
            raise RigFileError(f"{source}: for_arm = {wanted!r}: this rig is wired for arm "
                               f"{wanted}, but the arm in use is {arm.name} (channels "
                               f"{', '.join(arm.channel_names)}): use that arm (--arm "
                               f"{wanted}), or choose a rig file of {arm.name}")
        return arm
    from br2lab.physics.arm import ArmError, load_arm
    try:
        return load_arm(wanted)
    except ArmError as exc:
        raise RigFileError(f"{source}: for_arm = {wanted!r}: {exc}") from None


_BOUNDS = {"greater_than_equal": ">=", "greater_than": ">", "less_than_equal": "<=",
           "less_than": "<"}


def _describe(error: dict, channels: list[str]) -> str:
    """One pydantic error as the rig file's reader needs it: the dotted field, its value, the
    rule it broke. ``channels`` are the file's channel names, in order (the tuple's indices)."""
    loc = [str(p) for p in error["loc"]]
    if loc[:1] == ["channels"] and len(loc) >= 2 and loc[1].isdigit() and \
            int(loc[1]) < len(channels):
        loc[1] = channels[int(loc[1])]
    where = ".".join(p for p in loc if not p.startswith(("function-", "tagged-")))
    kind, value, ctx = error["type"], error.get("input"), error.get("ctx") or {}
    shown = f"{value:g}" if isinstance(value, float) else repr(value)
    if kind in _BOUNDS:
        bound = next(iter(ctx.values()))
        message = f"= {shown} must be {_BOUNDS[kind]} {bound:g}"
    elif kind in ("float_type", "float_parsing", "finite_number"):
        message = f"= {shown} must be a finite number"
    elif kind in ("int_type", "int_parsing", "int_from_float"):
        message = f"= {shown} must be an integer"
    elif kind in ("string_type", "string_too_short"):
        message = f"= {shown} must be a non-empty string"
    elif kind == "literal_error":
        choices = ctx.get("expected", "").replace("'", "").replace(" or ", ", ")
        message = f"= {shown} must be one of {choices}"
    elif kind == "extra_forbidden":
        message = "is not a known field" + _known(error["loc"][:-1])
    elif kind in ("model_type", "dict_type", "model_attributes_type"):
        message = "must be a table"
    elif kind == "value_error":
        message = str(ctx.get("error", error["msg"])).removeprefix("Value error, ")
        if message.startswith(("channels.", "arm")) or not where:
            return message
    else:
        message = error["msg"]
    return f"{where} {message}" if where else message


def _known(loc: tuple) -> str:
    """`` (known: a, b, c)`` for the table at ``loc``."""
    model: Any = RigConfig
    for part in loc:
        if isinstance(part, int) or model is None:
            continue
        field = model.model_fields.get(str(part))
        annotation = getattr(field, "annotation", None)
        model = next((a for a in getattr(annotation, "__args__", (annotation,))
                      if isinstance(a, type) and issubclass(a, BaseModel)), None)
        if model is None and part == "channels":
            model = ChannelSpec
    if model is None:
        return ""
    names = sorted(set(model.model_fields) - {"name", "source"})
    return f" (known: {', '.join(names)})"

