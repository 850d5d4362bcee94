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
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import json
import math
import os
import re
import threading
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

from br2lab.physics.arm import LEGACY_ARM, Arm, ArmError, load_arm
from br2lab.physics.model import RodModel
from br2lab.resources import MODELS_DIR

MODEL_FORMAT = "br2lab-model/2"
MODEL_FORMAT_V1 = "br2lab-model/1"
"""The format before arm files: the BR²'s parameters, no ``arm``."""
NOMINAL = "nominal"
"""The shipped model: the documented default parameters (``docs/model.md``)."""

NAME_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
"""A model's name: also its file name, so no path separators and nothing hidden."""


class ModelFileError(ValueError):
    """A model file or name br2lab refuses; the message names the file and the field."""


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


def _arm_of(data: dict, bad) -> Arm:
    """The arm a model file names (``br2lab-model/1``: the BR²), its structure checked."""
    if data.get("format") == MODEL_FORMAT_V1:
        if "arm" in data:
            raise bad("arm", f"is not a field of {MODEL_FORMAT_V1} (a BR² model file)")
        return load_arm(LEGACY_ARM)
    named = data.get("arm")
    if not isinstance(named, dict) or set(named) != {"name", "hash"} or \
            not all(isinstance(v, str) for v in named.values()):
        raise bad("arm", "must be an object {name, hash}: the arm file's name and its "
                         "structure hash")
    try:
        arm = load_arm(named["name"])
    except ArmError as exc:
        raise bad("arm.name", f"= {named['name']!r}: {exc}") from None
    if arm.structure_hash != named["hash"]:
        raise bad("arm.hash", f"= {named['hash']!r} is not arm {arm.name}'s structure "
                  f"{arm.structure_hash}: the arm file's segments, channels or parameters "
                  "changed since this model was made")
    return arm


def from_dict(data: Any, source: str = "<model>") -> ModelFile:
    """Validate a decoded model file; ``ModelFileError`` names the source and the field."""
    def bad(where: str, message: str) -> ModelFileError:
        return ModelFileError(f"{source}: {where} {message}")

    if not isinstance(data, dict):
        raise bad("", "must be a JSON object")
    if data.get("format") not in (MODEL_FORMAT, MODEL_FORMAT_V1):
        raise bad("format", f"= {data.get('format')!r} must be {MODEL_FORMAT!r} (or "
                            f"{MODEL_FORMAT_V1!r}, the BR²'s before arm files)")
    arm = _arm_of(data, bad)
    name = data.get("name")
    try:
        check_name(name)
    except ModelFileError as exc:
        raise bad("name", str(exc).removeprefix("name ")) from None
    params_in = data.get("params")
    if not isinstance(params_in, dict):
        raise bad("params", "must be an object of {value, unit} entries")
    known = arm.parameter_info
    unknown = sorted(set(params_in) - set(known))
    if unknown:
        raise bad(f"params.{unknown[0]}", f"is not a parameter of arm {arm.name} (known: "
                                          f"{', '.join(sorted(known))})")
    values, sds = {}, {}
    for key, entry in params_in.items():
        if not isinstance(entry, dict) or "value" not in entry:
            raise bad(f"params.{key}", "must be an object with a value and its unit")
        if entry.get("unit") != known[key].unit:
            raise bad(f"params.{key}.unit", f"= {entry.get('unit')!r} must be "
                      f"{known[key].unit!r}")
        values[key] = entry["value"]
        if entry.get("sd") is not None:
            sd = entry["sd"]
            if isinstance(sd, bool) or not isinstance(sd, (int, float)) or \
                    not math.isfinite(sd) or sd < 0:
                raise bad(f"params.{key}.sd", f"= {sd!r} must be a finite number >= 0")
            sds[key] = sd
    try:
        arm = arm.with_params(values)
    except ArmError as exc:
        raise bad("params", str(exc)) from None
    solver = data.get("solver", {})
    if not isinstance(solver, dict):
        raise bad("solver", "must be an object {n_steps, tol}")
    n_steps, tol = solver.get("n_steps", 20), solver.get("tol", 1e-9)
    if isinstance(n_steps, bool) or not isinstance(n_steps, int) or not 2 <= n_steps <= 1000:
        raise bad("solver.n_steps", f"= {n_steps!r} must be an integer in [2, 1000]")
    if isinstance(tol, bool) or not isinstance(tol, (int, float)) or not 0 < tol < 1e-3:
        raise bad("solver.tol", f"= {tol!r} must be a number in (0, 1e-3) N m")
    provenance, fit = data.get("provenance") or {}, data.get("fit")
    if not isinstance(provenance, dict):
        raise bad("provenance", "must be an object")
    if fit is not None and not isinstance(fit, dict):
        raise bad("fit", "must be an object (a fit's report)")
    runs = provenance.get("runs", [])
    if not isinstance(runs, list) or not all(isinstance(r, int) and not isinstance(r, bool)
                                             for r in runs):
        raise bad("provenance.runs", "must be a list of run ids")
    residuals = (fit or {}).get("residuals", [])
    if not isinstance(residuals, list) or not all(
            isinstance(r, dict) and isinstance(r.get("run"), int) for r in residuals):
        raise bad("fit.residuals", "must be a list of points, each with the run it came from")
    for where, value in (("provenance", provenance), ("fit", fit)):
        try:                       # served as JSON: no NaN or infinity anywhere in it
            json.dumps(value, allow_nan=False)
        except ValueError:
            raise bad(where, "holds a number that is not finite") from None
    mf = ModelFile(name=name, arm=arm, n_steps=n_steps, tol=float(tol),
                   description=str(data.get("description", "")),
                   provenance=dict(provenance), uncertainty=sds, fit=fit)
    if "hash" in data and data["hash"] != mf.hash:
        raise bad("hash", f"= {data['hash']!r} does not match its parameters ({mf.hash}): the "
                  "file was edited after it was written. Remove the hash line to accept the "
                  "new parameters as another model.")
    return mf


def resolve(name_or_path: str | os.PathLike | None = None,
            directories: list[Path] | None = None) -> Path:
    """The file behind a model name (looked up in ``directories``, default ``model_dirs()``) or
    a path (anything with a separator or ending in .json)."""
    text = NOMINAL if name_or_path is None else os.fspath(name_or_path)
    if os.sep in text or text.endswith(".json") or (os.altsep and os.altsep in text):
        path = Path(text)
        if not path.is_file():
            raise ModelFileError(f"model file {text}: no such file")
        return path
    check_name(text, "model")
    dirs = model_dirs() if directories is None else directories
    for directory in dirs:
        candidate = Path(directory) / f"{text}.json"
        if candidate.is_file():
            return candidate
    known = sorted({p.stem for d in dirs for p in Path(d).glob("*.json")})
    raise ModelFileError(f"model {text!r} is not known; known models: "
                         f"{', '.join(known) or '(none)'}")


def load_model(name_or_path: str | os.PathLike | None = None, *,
               arm: Arm | str | os.PathLike | None = None,
               directories: list[Path] | None = None) -> ModelFile:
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
    mf = _load(path, by_name=path != Path(os.fspath(name_or_path or NOMINAL)))
    if wanted is not None and (mf.arm.name != wanted.name or
                               mf.arm.structure_hash != wanted.structure_hash):
        raise ModelFileError(f"model {mf.name} is a model of arm {mf.arm.name} "
                             f"({mf.arm.structure_hash}), not of arm {wanted.name} "
                             f"({wanted.structure_hash}): choose a model of that arm, or "
                             "leave the arm out (a model names its arm)")
    return mf


def _load(path: Path, *, by_name: bool) -> ModelFile:
    """The model file at ``path``; ``by_name``: found in a model folder, where a file is its
    model's name (``<name>.json``), so one named otherwise is refused."""
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ModelFileError(f"model file {path}: not readable JSON ({exc})") from None
    except RecursionError:
        raise ModelFileError(f"model file {path}: not readable JSON (nested too deep)") \
            from None
    mf = from_dict(data, source=str(path))
    if by_name and mf.name != path.stem:
        raise ModelFileError(f"{path}: name = {mf.name!r} is not its file's name "
                             f"{path.stem!r} (a model in a model folder is <name>.json)")
    return dataclasses.replace(mf, path=path)


def save_model(model_file: ModelFile, path: str | os.PathLike, *,
               exclusive: bool = False) -> Path:
    """Write atomically (a crash leaves the old file or the new one, never half of one), through
    a temporary file of this writer's own (two writers at once never share one). ``exclusive``:
    never replace a file, FileExistsError if ``path`` exists (even one written a moment ago by
    another writer)."""
    from br2lab import __version__

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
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


def list_models(directories: list[Path] | None = None) -> list[ModelFile]:
    """Every readable model in the folders, by name; the first folder wins a name twice."""
    seen: dict[str, ModelFile] = {}
    for directory in (model_dirs() if directories is None else directories):
        for path in sorted(Path(directory).glob("*.json")):
            if path.stem in seen:
                continue
            try:
                seen[path.stem] = _load(path, by_name=True)
            except ModelFileError:
                continue
    return [seen[k] for k in sorted(seen)]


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
