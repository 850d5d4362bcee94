"""Model files: one rod model in use, named, with its arm, units, provenance and hash.

A model file (``models/<name>.json``, format ``br2lab-model/2``) names its arm (``arm: {name,
hash}``: the arm file ``arms/<name>.toml`` and its structure hash) and holds the arm's
parameters with their units (those it leaves out are the arm file's values), the solver
settings, where the numbers came from (the documented defaults, or a fit to digitized runs with
its uncertainties and held-out error) and the hash of the model it defines. A
``br2lab-model/1`` file (no arm) is the BR²'s (``LEGACY_ARM``) and reads as it always did; the
writer writes ``br2lab-model/2``. ``models/nominal.json`` ships with br2lab and is the BR²'s
model in use unless a command is given ``--model`` (or the service ``BR2LAB_MODEL``); every
other arm's nominal model is its arm file's own values (``load_model(arm=...)``). Library code
never builds a default model of its own, so a fitted model reaches the planner, the simulated
digitizer, training and evaluation by the same road.

    mf = load_model("nominal")                  # a name in the model folders, or a path
    mf.model.tip_positions([120.0, 40.0, 0.0])  # the RodModel it defines
    save_model(mf, "models/mine.json")

A file whose ``hash`` does not match its parameters is refused: it was edited by hand after it
was written, and a policy or a cache keyed by that hash would describe another model.

Model files are shared between labs and dropped into folders, so every field is checked with
its type and bounds (``_ModelFileSchema``: a parameter in its own unit, an sd a finite number
>= 0, a residual's step an integer, strings of bounded length, no boolean taken for a number,
no field the format does not have), and a refusal names the file and the dotted field. A
file in a model folder is read only if it is a regular file (not a link, FIFO, device or
folder) within ``MAX_FILE_BYTES``, and once until it changes (``Shelf``).
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import json
import os
import re
import threading
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator
from typing_extensions import NotRequired, TypedDict

from br2lab.physics.arm import LEGACY_ARM, Arm, ArmError, load_arm
from br2lab.physics.model import RodModel
from br2lab.resources import MODELS_DIR, FileRefused, file_key, read_regular_file

MODEL_FORMAT = "br2lab-model/2"
MODEL_FORMAT_V1 = "br2lab-model/1"
"""The format before arm files: the BR²'s parameters, no ``arm``."""
NOMINAL = "nominal"
"""The shipped model: the documented default parameters (``docs/model.md``)."""

NAME_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
"""A model's name: also its file name, so no path separators and nothing hidden."""


class ModelFileError(ValueError):
    """A model file or name br2lab refuses; the message names the file and the field."""


class ModelNameTaken(ModelFileError, FileExistsError):
    """A model of that name, whatever its case, is in the folder already."""


def model_dirs() -> list[Path]:
    """Where model names are looked up: ``$BR2LAB_MODEL_DIR`` (read when called), then the
    shipped ``models/``."""
    env = os.environ.get("BR2LAB_MODEL_DIR")
    return ([Path(env)] if env else []) + [MODELS_DIR]


def check_name(name: str, field_name: str = "name") -> str:
    if not isinstance(name, str) or not NAME_PATTERN.match(name) or name.endswith(".json"):
        raise ModelFileError(f"{field_name} = {name!r} must be 1-64 letters, digits, '.', '_' "
                             "or '-', starting with a letter or digit (no path, no .json)")
    return name


@dataclass(frozen=True)
class ModelFile:
    """One model: an arm with its parameter values, the solver settings, and what is known of
    them."""

    name: str
    arm: Arm
    n_steps: int = 20
    tol: float = 1e-9
    description: str = ""
    provenance: dict[str, Any] = field(default_factory=dict)
    """kind (nominal | fitted | edited), source, created_utc, and for a fit: base model hash,
    runs, points."""
    uncertainty: dict[str, float] = field(default_factory=dict)
    """One standard deviation per fitted parameter, in the parameter's unit."""
    fit: dict[str, Any] | None = None
    """A fitted model's report: training and held-out rms, residuals, iterations."""
    path: Path | None = field(default=None, compare=False)

    @cached_property
    def model(self) -> RodModel:
        return RodModel(self.arm, n_steps=self.n_steps, tol=self.tol)

    @property
    def hash(self) -> str:
        return self.model.hash()

    def to_dict(self) -> dict[str, Any]:
        params = {}
        values = self.arm.parameters
        for name, info in self.arm.parameter_info.items():
            if not info.named and values[name] == info.identity and \
                    name not in self.uncertainty:
                continue                  # a term this arm leaves at its identity
            entry: dict[str, Any] = {"value": values[name], "unit": info.unit}
            if name in self.uncertainty:
                entry["sd"] = self.uncertainty[name]
            params[name] = entry
        out = {"format": MODEL_FORMAT, "name": self.name, "description": self.description,
               "arm": {"name": self.arm.name, "hash": self.arm.structure_hash},
               "params": params, "solver": {"n_steps": self.n_steps, "tol": self.tol},
               "provenance": self.provenance, "hash": self.hash}
        if self.fit is not None:
            out["fit"] = self.fit
        return out

    def card(self) -> dict[str, Any]:
        """What ``GET /models`` shows: everything but the per-point residuals."""
        out = self.to_dict()
        if self.fit is not None:
            out["fit"] = {k: v for k, v in self.fit.items() if k != "residuals"}
        return out


# -- the file's schema: every field with its type and bounds ---------------------------------

Finite = Annotated[float, Field(strict=True, allow_inf_nan=False)]
"""A number that is finite (an integer is one; a boolean is not)."""
NonNegative = Annotated[float, Field(strict=True, allow_inf_nan=False, ge=0.0)]
Count = Annotated[int, Field(strict=True, ge=0, le=10**9)]
RunId = Annotated[int, Field(strict=True, ge=1, le=2**63 - 1)]
Text = Annotated[str, Field(strict=True, max_length=200)]
Hash = Annotated[str, Field(strict=True, pattern=r"^[0-9a-f]{16}$")]
Name = Annotated[str, Field(strict=True, max_length=64, pattern=NAME_PATTERN.pattern)]
ParamName = Annotated[str, Field(strict=True, max_length=65,
                                 pattern=r"^[a-z][a-z0-9_]{0,31}(\.[a-z][a-z0-9_]{0,31})?$")]
"""A parameter's public name as a fit lists it: an alias of the arm file's ``[parameters]``
or a leaf's path (which ones the arm has: ``_params``)."""
MAX_PARAMS = 256
"""Parameters a model file lists at most (the two-segment arm has 72)."""
MAX_RESIDUALS = 2000
"""A fit's points at most (``br2lab.control.calibration.MAX_FIT_POINTS``)."""


class _Schema(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)


class _Param(_Schema):
    """A parameter's entry; which parameters there are, and the unit of each, are checked
    against the rod model's (``_params``), not here."""

    value: Finite
    unit: Text
    sd: NonNegative | None = None


class _Solver(_Schema):
    n_steps: int = Field(20, strict=True, ge=2, le=1000)
    tol: float = Field(1e-9, strict=True, gt=0.0, lt=1e-3, allow_inf_nan=False)


class _Provenance(_Schema):
    kind: Literal["nominal", "fitted", "edited"] | None = None
    source: Text | None = None
    created_utc: Text | None = None
    base_model: Name | None = None
    base_hash: Hash | None = None
    runs: list[RunId] = Field(default_factory=list, max_length=MAX_RESIDUALS)
    """At most a fit's points (each run gives one at least; ``br2lab calibrate`` takes more
    runs than the service's 50)."""
    points: Count | None = None


class _Residual(TypedDict):
    """One fitted point (a typed dict, not a model: a fit has up to 2 000 of them)."""

    __pydantic_config__ = ConfigDict(extra="forbid", strict=True)
    run: RunId
    step: Count
    measured_m: NotRequired[Annotated[list[Finite], Field(min_length=3, max_length=3)] | None]
    before_m: NotRequired[NonNegative | None]
    after_m: NotRequired[NonNegative | None]
    held_out_m: NotRequired[NonNegative | None]


class _Bin(_Schema):
    """One bin of a fit's residual map: its range, its points, their rms and bias."""

    low: Finite
    high: Finite
    points: Count
    rms_m: NonNegative | None = None
    bias_m: NonNegative | None = None


class _ChannelResiduals(_Schema):
    channel: Annotated[str, Field(strict=True, max_length=32)]
    bins: list[_Bin] = Field(max_length=16)


class _WorkspaceResiduals(_Schema):
    axis: Literal["reach_m", "height_m"]
    bins: list[_Bin] = Field(max_length=16)


class _Diagnosis(_Schema):
    """Whether a fit explains the arm down to the digitizer's noise, and where it does not
    (``br2lab.control.calibration.diagnose``; ``docs/formats.md``)."""

    noise_m: NonNegative
    expected_rms_m: NonNegative
    rms_m: NonNegative
    rms_of: Literal["held-out", "training"]
    ratio: NonNegative | None = None
    misses: bool
    message: Annotated[str, Field(strict=True, max_length=600)] | None = None
    by_channel: list[_ChannelResiduals] = Field(default_factory=list, max_length=MAX_PARAMS)
    along_workspace: list[_WorkspaceResiduals] = Field(default_factory=list, max_length=4)


class _Fit(_Schema):
    params: list[ParamName] = Field(default_factory=list, max_length=MAX_PARAMS)
    pressures: Literal["commanded", "measured"] | None = None
    n_points: Count | None = None
    rms_before_m: NonNegative | None = None
    rms_m: NonNegative | None = None
    kfold_rms_m: NonNegative | None = None
    folds: int | None = Field(None, strict=True, ge=0, le=20)
    max_m: NonNegative | None = None
    iterations: Count | None = None
    seconds: NonNegative | None = None
    warnings: list[Annotated[str, Field(strict=True, max_length=300)]] = Field(
        default_factory=list, max_length=40)
    """Why the fit is weak (one load only, a parameter within its sd of zero): kept only when
    acknowledged (``br2lab.control.calibration.weak_fit_warnings``)."""
    diagnosis: _Diagnosis | None = None
    residuals: list[_Residual] = Field(default_factory=list, max_length=MAX_RESIDUALS)


class _ArmRef(_Schema):
    """A version-2 file's arm: the arm file's name and its structure hash."""

    name: Name
    hash: Hash


class _ModelFileSchema(_Schema):
    format: Literal[MODEL_FORMAT, MODEL_FORMAT_V1]
    name: Name
    description: str = Field("", strict=True, max_length=2000)
    arm: _ArmRef | None = None
    """Version 2 names its arm (version 1 has none: it is the BR²'s, ``_arm_of``)."""
    params: dict[Annotated[str, Field(max_length=65)], _Param] = Field(max_length=MAX_PARAMS)
    solver: _Solver = _Solver()
    provenance: _Provenance | None = None
    fit: _Fit | None = None
    hash: Hash | None = None
    br2lab: Annotated[str, Field(strict=True, pattern=r"^[0-9A-Za-z.+_-]{1,40}$")] | None = None
    """The release that wrote the file (since 0.3.0)."""

    @field_validator("name")
    @classmethod
    def _not_a_file_name(cls, name: str) -> str:
        if name.endswith(".json"):
            raise ValueError("is a file's name; the model's is without .json")
        return name


def _problem(error: dict) -> str:
    """One pydantic error as this module says it: the dotted field, what is wrong, the value."""
    where = ".".join(str(part) for part in error["loc"]) or "the file"
    message = error["msg"]
    if error["type"] == "extra_forbidden":
        return f"{where} is not a field of a model file here"
    value = error.get("input")
    if isinstance(value, (str, int, float, bool)) and error["type"] != "missing":
        shown = repr(value)
        message += f", got {shown[:60]}{'…' if len(shown) > 60 else ''}"
    return f"{where}: {message[0].lower()}{message[1:]}"


def _refusal(exc: ValidationError, source: str) -> ModelFileError:
    errors = exc.errors(include_url=False)
    first = errors[0]
    if first["type"] == "json_invalid":
        return ModelFileError(f"{source}: not readable JSON ({first['msg']})")
    more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
    return ModelFileError(f"{source}: {_problem(first)}{more}")


def _arm_of(schema: _ModelFileSchema, source: str) -> Arm:
    """The arm a model file names (``br2lab-model/1``: the BR²), its structure checked."""
    if schema.format == MODEL_FORMAT_V1:
        if schema.arm is not None:
            raise ModelFileError(f"{source}: arm is not a field of {MODEL_FORMAT_V1} (a BR² "
                                 "model file)")
        return load_arm(LEGACY_ARM)
    if schema.arm is None:
        raise ModelFileError(f"{source}: arm: field required ({MODEL_FORMAT} names its arm: "
                             "{name, hash}, the arm file's name and its structure hash)")
    try:
        arm = load_arm(schema.arm.name)
    except ArmError as exc:
        raise ModelFileError(f"{source}: arm.name = {schema.arm.name!r}: {exc}") from None
    if arm.structure_hash != schema.arm.hash:
        raise ModelFileError(
            f"{source}: arm.hash = {schema.arm.hash!r} is not arm {arm.name}'s structure "
            f"{arm.structure_hash}: the arm file's segments, channels or parameters changed "
            "since this model was made")
    return arm


def _params(arm: Arm, entries: dict[str, _Param], fitted: list[str], source: str
            ) -> tuple[dict, dict]:
    """The values and sds of a file's parameters, each a parameter of its arm in its own unit
    (``"unit": "mm"`` on a length is a length in another unit: refused, never converted or
    taken as metres); ``fitted``, a fit's parameters, the arm's too."""
    known = arm.parameter_info
    for i, key in enumerate(fitted):
        if key not in known:
            raise ModelFileError(f"{source}: fit.params.{i} = {key!r} is not a parameter of arm "
                                 f"{arm.name}")
    values, sds = {}, {}
    for key, entry in entries.items():
        if key not in known:
            raise ModelFileError(f"{source}: params.{key[:65]} is not a parameter of arm "
                                 f"{arm.name} (known: {', '.join(sorted(known))})")
        if entry.unit != known[key].unit:
            raise ModelFileError(f"{source}: params.{key}.unit: input should be "
                                 f"{known[key].unit!r}, got {entry.unit[:60]!r}")
        values[key] = entry.value
        if entry.sd is not None:
            sds[key] = entry.sd
    return values, sds


def _model_file(schema: _ModelFileSchema, source: str) -> ModelFile:
    """The validated file as a ``ModelFile``: its arm, the parameters by the arm, the arm's own
    checks of their values (``Arm.with_params``), then the hash."""
    arm = _arm_of(schema, source)
    values, sds = _params(arm, schema.params, schema.fit.params if schema.fit else [], source)
    try:
        arm = arm.with_params(values)
    except ArmError as exc:
        text = str(exc)
        named = next((k for k in values if text.startswith(f"{k} = ")), None)
        where, text = ((f"params.{named}.value", text.removeprefix(f"{named} = "))
                       if named else ("params", text))
        raise ModelFileError(f"{source}: {where}: {text}") from None
    provenance = (schema.provenance.model_dump(exclude_unset=True)
                  if schema.provenance is not None else {})
    mf = ModelFile(name=schema.name, arm=arm, n_steps=schema.solver.n_steps,
                   tol=float(schema.solver.tol), description=schema.description,
                   provenance=provenance, uncertainty=sds,
                   fit=None if schema.fit is None else schema.fit.model_dump(exclude_unset=True))
    if schema.hash is not None and schema.hash != mf.hash:
        raise ModelFileError(
            f"{source}: hash = {schema.hash!r} does not match its parameters ({mf.hash}): the "
            "file was edited after it was written. Remove the hash line to accept the new "
            "parameters as another model.")
    return mf


def from_dict(data: Any, source: str = "<model>") -> ModelFile:
    """Validate a decoded model file; ``ModelFileError`` names the source and the field."""
    try:
        schema = _ModelFileSchema.model_validate(data)
    except ValidationError as exc:
        raise _refusal(exc, source) from None
    return _model_file(schema, source)


def from_json(text: bytes | str, source: str = "<model>") -> ModelFile:
    """Parse and validate a model file's text in one pass (pydantic's own parser: no depth
    or number it cannot take gets past it as an exception of another kind)."""
    try:
        schema = _ModelFileSchema.model_validate_json(text)
    except ValidationError as exc:
        raise _refusal(exc, source) from None
    return _model_file(schema, source)


def resolve(name_or_path: str | os.PathLike | None = None,
            directories: list[Path] | None = None) -> Path:
    """The file behind a model name (looked up in ``directories``, default ``model_dirs()``) or
    a path (anything with a separator or ending in .json). In a folder, whatever has the
    name is returned, file or not, so that loading it says why it cannot be used."""
    text = NOMINAL if name_or_path is None else os.fspath(name_or_path)
    if os.sep in text or text.endswith(".json") or (os.altsep and os.altsep in text):
        path = Path(text)
        if not path.exists():
            raise ModelFileError(f"model file {text}: no such file")
        return path
    check_name(text, "model")
    dirs = model_dirs() if directories is None else directories
    for directory in dirs:
        candidate = Path(directory) / f"{text}.json"
        if os.path.lexists(candidate):
            return candidate
    known = sorted({p.stem for d in dirs for p in Path(d).glob("*.json")})
    raise ModelFileError(f"model {text!r} is not known; known models: "
                         f"{', '.join(known) or '(none)'}")


def load_model(name_or_path: str | os.PathLike | None = None, *,
               arm: Arm | str | os.PathLike | None = None,
               directories: list[Path] | None = None, shelf: Shelf | None = None) -> ModelFile:
    """Load and validate a model file by name or path; the nominal model by default.

    ``arm`` (an Arm, or an arm's name or file): the model must be of that arm (else
    ``ModelFileError`` naming both); with no model named, that arm's nominal model
    (``models/nominal.json`` for the BR², the arm file's own values for any other arm)."""
    wanted = None
    if arm is not None:
        try:
            wanted = load_arm(arm)
        except ArmError as exc:
            raise ModelFileError(str(exc)) from None
        if name_or_path in (None, NOMINAL) and wanted.name != LEGACY_ARM:
            return nominal_model_file(wanted)
    path = resolve(name_or_path, directories)
    by_name = path != Path(os.fspath(name_or_path or NOMINAL))
    mf = (shelf or _shelf).load(path, by_name=by_name)
    if wanted is not None and (mf.arm.name != wanted.name or
                               mf.arm.structure_hash != wanted.structure_hash):
        raise ModelFileError(f"model {mf.name} is a model of arm {mf.arm.name} "
                             f"({mf.arm.structure_hash}), not of arm {wanted.name} "
                             f"({wanted.structure_hash}): choose a model of that arm, or "
                             "leave the arm out (a model names its arm)")
    return mf


MAX_FILE_BYTES = 2 << 20
"""A model file's size at most: a fit of the most points a fit takes is about 0.5 MB."""


def read_model_files(requests: list[tuple[str, bool]]
                     ) -> list[tuple[tuple, ModelFile | ModelFileError]]:
    """For each (path, by_name): the key of what was read (``file_key``) and the model, or
    why it was refused. ``by_name``: found in a model folder, where a file is its model's name
    (``<name>.json``), so one named otherwise is refused, and so is anything but a regular
    file (a link, a FIFO, a device, a folder); a path an operator named may be a link.

    Pure work on bytes from the disk: the service runs it in a reading worker (``Shelf``'s
    ``read``), so a file of junk is never parsed where the e-stop waits for the interpreter."""
    return [_read(Path(path), by_name=by_name) for path, by_name in requests]


def _read(path: Path, *, by_name: bool) -> tuple[tuple, ModelFile | ModelFileError]:
    try:
        text, info = read_regular_file(path, limit=MAX_FILE_BYTES, follow_symlinks=not by_name)
    except FileRefused as exc:
        return _key(path, by_name), ModelFileError(f"model file {path}: {exc}")
    except OSError as exc:
        return (), ModelFileError(f"model file {path}: not readable ({exc.strerror})")
    try:
        mf = from_json(text, source=str(path))
        if by_name and mf.name != path.stem:
            raise ModelFileError(f"{path}: name = {mf.name!r} is not its file's name "
                                 f"{path.stem!r} (a model in a model folder is <name>.json)")
    except ModelFileError as exc:
        return file_key(info), exc
    return file_key(info), dataclasses.replace(mf, path=path)


def _key(path: Path, by_name: bool) -> tuple:
    try:
        return file_key(os.stat(path, follow_symlinks=not by_name))
    except OSError:
        return ()


class Shelf:
    """Model files read once each: what was read from a file (or why it was refused) is kept
    until the file changes (its device, inode, size or modification time), so listing the
    models opens nothing that has not changed. ``read`` is ``read_model_files`` or where the
    caller has it run (the service: a reading worker)."""

    SIZE = 256

    def __init__(self, read=read_model_files):
        self.read = read
        """Where files are read from now on (what is kept stays kept)."""
        self._kept: dict[Path, tuple[tuple, ModelFile | ModelFileError]] = {}
        self._lock = threading.Lock()

    def get(self, paths: list[Path], *, by_name: bool = True
            ) -> dict[Path, ModelFile | ModelFileError]:
        """Each path's model, or the ModelFileError saying why not."""
        keys = {path: _key(path, by_name) for path in paths}
        with self._lock:
            stale = [p for p in paths if p not in self._kept or self._kept[p][0] != keys[p]
                     or not keys[p]]
        if stale:
            fresh = self.read([(str(p), by_name) for p in stale])
            with self._lock:
                self._kept.update(zip(stale, fresh))
                while len(self._kept) > self.SIZE:
                    self._kept.pop(next(iter(self._kept)))
        with self._lock:
            return {p: self._kept[p][1] for p in paths if p in self._kept}

    def load(self, path: Path, *, by_name: bool) -> ModelFile:
        found = self.get([path], by_name=by_name).get(path)
        if isinstance(found, ModelFile):
            return found
        raise ModelFileError(str(found) if found is not None else f"model file {path}: gone")


_shelf = Shelf()
"""The process's own (commands, and the service's workers)."""


def save_model(model_file: ModelFile, path: str | os.PathLike, *,
               exclusive: bool = False) -> Path:
    """Write atomically (a crash leaves the old file or the new one, never half of one), through
    a temporary file of this writer's own (two writers at once never share one). ``exclusive``:
    never replace a file, FileExistsError if ``path`` exists (even one written a moment ago by
    another writer). A model of the same name in another case (``ARM-A`` beside ``arm-a``) is
    the same model on a file system that ignores case, and is a ``ModelNameTaken`` either way."""
    from br2lab import __version__

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    same = same_name(path.stem, [path.parent])
    if same and same != path.stem:
        raise ModelNameTaken(f"a model named {same!r} is in that folder already "
                             f"({same}.json): model names are unique whatever their case")
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{threading.get_ident()}.tmp")
    document = {**model_file.to_dict(), "br2lab": __version__}     # the release that wrote it
    try:
        tmp.write_text(json.dumps(document, indent=2, ensure_ascii=False) + "\n")
        if exclusive:
            os.link(tmp, path)             # atomic, and refuses an existing name
        else:
            tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def same_name(name: str, directories: list[Path]) -> str | None:
    """The name of a model file in ``directories`` that is ``name`` whatever its case (its
    exact spelling first), or None."""
    key, found = name.casefold(), []
    for directory in directories:
        found += [p.stem for p in Path(directory).glob("*.json") if p.stem.casefold() == key]
    return name if name in found else (found[0] if found else None)


def list_models(directories: list[Path] | None = None, *,
                shelf: Shelf | None = None) -> list[ModelFile]:
    """Every readable model in the folders, by name; the first folder wins a name twice."""
    first: dict[str, Path] = {}
    for directory in (model_dirs() if directories is None else directories):
        for path in sorted(Path(directory).glob("*.json")):
            first.setdefault(path.stem, path)
    found = (shelf or _shelf).get(list(first.values()))
    return [found[p] for _, p in sorted(first.items()) if isinstance(found.get(p), ModelFile)]


def nominal_model_file(arm: Arm | None = None) -> ModelFile:
    """An arm's nominal model, its arm file's own values (the BR², by default: the documented
    defaults, what ``models/nominal.json`` holds)."""
    arm = arm if arm is not None else load_arm(LEGACY_ARM)
    created = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    if arm.name == LEGACY_ARM:
        return ModelFile(
            name=NOMINAL, arm=arm,
            description="The documented default BR² rod model: a physically grounded "
                        "parameter set, not a fit to any one arm (docs/model.md). Calibrate "
                        "it from digitized runs to get a model of your arm.",
            provenance={"kind": "nominal", "source": "docs/model.md, default parameters",
                        "created_utc": created})
    return ModelFile(
        name=NOMINAL, arm=arm,
        description=f"The nominal model of arm {arm.name}: its description's own values "
                    f"({arm.source}), not a fit. Calibrate it from digitized runs to get a "
                    "model of your arm.",
        provenance={"kind": "nominal", "source": arm.source, "created_utc": created})
