"""Where the service's plans are computed: in the request's thread, or in worker processes.

A plan is CPU work in Python; in the service's own interpreter it holds the GIL that the event
loop and the e-stop's thread need, so under many planning clients they wait their turn with it.
``br2lab serve`` therefore plans in ``workers`` processes of their own (``workers.WorkerPool``:
spawned, each with its own Planners, at a lower priority, nice +5, than the service): planning
can neither hold the service's GIL nor take a core from the e-stop's path. ``POST /plan``'s
reply is encoded there too (``plan_json``). ``workers=0`` plans in the calling
thread (in-process test clients, scripts). ``guard.Admission`` bounds how many plans are asked
for at once either way.

Every call returns what the route needs (a PressurePlan, the workspace as JSON-ready lists, a
fitted model file, a load estimate); a PlanError or CalibrationError raised in a worker is
raised again here, with its field. A request may name another model than the one in use: each
planner process keeps planners for the few models asked for last (``Planners``). Fits run here
too: seconds of least squares must not hold the service's interpreter; and backbones (a rod
solve each, seconds on a model file of 1 000 RK4 steps).
"""

from __future__ import annotations

import dataclasses
import logging
import threading
from pathlib import Path

import numpy as np

from br2lab.control.planner import DEFAULT_TOLERANCE_M, PlanError, Planner, PressurePlan
from br2lab.physics.arm import ALIAS_SUFFIX
from br2lab.service.workers import WorkerDied, WorkerPool

log = logging.getLogger("br2lab.service")

PlanningUnavailable = WorkerDied
"""A planning worker died during the call (it is restarted): HTTP 503, retry."""


def make_planner(model, policy: str | None, force_policy: bool,
                 directories: list[str] | None = None) -> Planner:
    """A planner on ``model`` (a ModelFile already loaded, or a name or path to load), its
    tip table at 0 g and its default policy loaded."""
    import torch

    from br2lab.physics.modelfile import ModelFile, load_model

    # One state at a time through the Q-network: one thread is an order of magnitude faster
    # than torch's intra-op threads fighting over the cores.
    torch.set_num_threads(1)
    if not isinstance(model, ModelFile):
        dirs = [Path(d) for d in directories] if directories else None
        model = load_model(model, directories=dirs)
    planner = Planner(model.model, default_policy=policy, force_policy=force_policy,
                      model_warnings=tuple(f"model {model.name}: {w}"
                                           for w in (model.fit or {}).get("warnings", ())),
                      model_uncertainty=model.uncertainty)
    if planner.lattice is None:            # continuous plans only: their starts at 0 g
        planner.sampled(0.0)
        return planner
    planner.workspace(0.0)                 # the first plan is fast
    try:
        planner.policy()
    except PlanError as exc:               # plans with method "exact" still work
        log.warning("default policy not loaded: %s", exc.message)
    return planner


class Planners:
    """A process's planners: the model in use, and the last few others a request named."""

    KEEP = 4

    def __init__(self, model, policy: str | None, force_policy: bool, directories: list[str]):
        """``model``: the model in use (a ModelFile, or a name or path to load)."""
        self.spec = (policy, force_policy, directories)
        self.default = make_planner(model, policy, force_policy, directories)
        self._others: dict[str, Planner] = {}
        self._lock = threading.Lock()

    def get(self, model: str | None) -> Planner:
        if model is None:
            return self.default
        with self._lock:
            planner = self._others.pop(model, None)
        if planner is None:
            from br2lab.physics.modelfile import ModelFileError

            try:
                planner = make_planner(model, *self.spec[:2], self.spec[2])
            except ModelFileError as exc:
                raise PlanError("model", str(exc).removeprefix("model ")) from None
        with self._lock:
            self._others[model] = planner              # most recently used last
            while len(self._others) > self.KEEP:
                self._others.pop(next(iter(self._others)))
        return planner


# -- what runs on a planner (here or in a worker) -------------------------------------------

def _plan(planners: Planners, waypoints, load_g, method, policy, model=None,
          continuous=False, tolerance_m=DEFAULT_TOLERANCE_M) -> PressurePlan:
    planner = planners.get(model)
    return planner.plan(waypoints, load_g, method=method or default_method(planner),
                        policy=policy, continuous=continuous, tolerance_m=tolerance_m)


def default_method(planner) -> str:
    """A plan's method when the request names none: the policy on an arm with a lattice (the
    paper's), the continuous planner on one without."""
    return "continuous" if planner.lattice is None else "policy"


def _plan_json(planners: Planners, *args) -> bytes:
    """The plan as ``POST /plan`` answers it: ``PressurePlanOut``'s JSON, encoded by the same
    pydantic serializer FastAPI would use on the reply (so the bytes are those it sent)."""
    from br2lab.service.schemas import PressurePlanOut

    return PressurePlanOut.model_validate(_plan(planners, *args).to_dict()).model_dump_json()\
        .encode()


def _adopt(planners: Planners, data: dict, model=None) -> PressurePlan:
    return planners.get(model).adopt(data)


def _tip_table(planners: Planners, load_g: float, model=None):
    return planners.get(model).workspace(load_g)


def _workspace(planners: Planners, load_g: float, model=None) -> dict:
    ws = planners.get(model).workspace(load_g)
    low, high = ws.bounding_box()
    lattice = ws.lattice           # keys from the arm's lattice: its axes' pressures, by
    return {"load_g": ws.load_g, "shape": list(lattice.shape),     # name, and each sheet's
            "axes": [axis.name for axis in lattice.axes],      # (what the web UI draws by)
            "sheets": [lattice.sheet_label(s) for s in range(lattice.n_sheets)],
            **{f"{axis.name}{ALIAS_SUFFIX}": axis.values_kpa.round(3).tolist()   # tips, by label
               for axis in lattice.axes},
            **{lattice.sheet_label(s): np.round(ws.tips_m[s], 5).tolist()
               for s in range(lattice.n_sheets)},
            "bounding_box_m": [low.tolist(), high.tolist()]}


def _fit(planners: Planners, base, runs, kwargs):
    from br2lab.control.calibration import fit

    return fit(base, runs, **kwargs)


def _estimate_load(planners: Planners, model, data):
    from br2lab.control.load import estimate_load, model_error_m

    return estimate_load(model.model, data, model_error_m(model))


def _backbone(planners: Planners, model_file, kpa: dict, load_g: float) -> list:
    model = model_file.model
    path = model.backbone(model.arm.vector(kpa, fill=0.0), load_g)[0]
    return np.round(path, 5).tolist()


def _tips(planners: Planners, model_file, kpa, load_g: float) -> list:
    tips = model_file.model.tip_positions(np.asarray(kpa, dtype=float), load_g)
    return np.round(tips, 7).tolist()


# -- on the workers -----------------------------------------------------------------------

def _solving(fn, planners, args, model_name):
    """``fn`` on ``planners``; a model the rod solver cannot solve is the request's ``model``
    (a 422 naming it), not a server error."""
    from br2lab.physics.model import RodSolverError

    try:
        return fn(planners, *args)
    except RodSolverError as exc:
        raise PlanError("model", f"{model_name!r} cannot be solved by the rod solver ({exc}): "
                                 "check its model file's parameters") from None


def _answered(planners: Planners, fn, args, model_name="the model"):
    """Run ``fn`` on the planners; a PlanError or CalibrationError comes back as a value (they
    do not pickle: their constructors take two arguments)."""
    from br2lab.control.calibration import CalibrationError

    try:
        return "ok", _solving(fn, planners, args, model_name)
    except PlanError as exc:
        return "plan_error", (exc.field, exc.message)
    except CalibrationError as exc:
        return "calibration_error", (exc.field, exc.message)


class Planning:
    def __init__(self, *, model, policy: str | None, force_policy: bool, workers: int,
                 directories: list[Path]):
        """``model``: the model in use (the ModelFile the service loaded, or a name)."""
        self._spec = (model, policy, force_policy, [str(d) for d in directories])
        self.workers = workers
        self._pool = WorkerPool("planning", Planners, self._spec, workers)

    def _name(self, model) -> str:
        """A model's name for messages (the model in use: its name, never its path)."""
        if model is None:                        # the model in use: a ModelFile or a path
            model = self._spec[0]
            if model is None or isinstance(model, str):
                return Path(model or "nominal").stem
        return model if isinstance(model, str) else model.name

    def _call(self, fn, *args, model=None):
        kind, value = self._pool.call(_answered, fn, args, self._name(model))
        if kind == "plan_error":
            raise PlanError(*value)
        if kind == "calibration_error":
            from br2lab.control.calibration import CalibrationError

            raise CalibrationError(*value)
        return value

    def plan(self, waypoints, load_g: float, method: str | None, policy: str | None,
             model: str | None = None, continuous: bool = False,
             tolerance_m: float = DEFAULT_TOLERANCE_M) -> PressurePlan:
        return self._call(_plan, waypoints, load_g, method, policy, model, continuous,
                          tolerance_m, model=model)

    def plan_json(self, waypoints, load_g: float, method: str | None, policy: str | None,
                  model: str | None = None, continuous: bool = False,
                  tolerance_m: float = DEFAULT_TOLERANCE_M) -> bytes:
        """``plan``'s reply to ``POST /plan``, encoded where it is computed: the service's
        interpreter only passes the bytes on."""
        return self._call(_plan_json, waypoints, load_g, method, policy, model, continuous,
                          tolerance_m, model=model)

    def adopt(self, data: dict, model: str | None = None) -> PressurePlan:
        return self._call(_adopt, data, model, model=model)

    def workspace(self, load_g: float, model: str | None = None) -> dict:
        return self._call(_workspace, load_g, model, model=model)

    def tip_table(self, load_g: float, model: str | None = None):
        """The Workspace (tip table) at a load, as the planners hold it: made there, where
        the plan at that load was made, never in the service's interpreter."""
        return self._call(_tip_table, load_g, model, model=model)

    def fit(self, base, runs, **kwargs):
        """``br2lab.control.calibration.fit`` on a worker (seconds of CPU)."""
        return self._call(_fit, base, runs, kwargs, model=base)

    def backbone(self, model_file, kpa: dict, load_g: float) -> list:
        """The centreline at one setpoint (milliseconds, or seconds on a model file of 1 000
        RK4 steps: not in the service's interpreter either)."""
        bare = dataclasses.replace(model_file, fit=None, provenance={}, uncertainty={})
        return self._call(_backbone, bare, kpa, load_g, model=model_file)   # no residuals

    def tips(self, model_file, kpa, load_g: float) -> list:
        """The model's tips at setpoints (N, C) already checked, one batch on a worker."""
        bare = dataclasses.replace(model_file, fit=None, provenance={}, uncertainty={})
        return self._call(_tips, bare, kpa, load_g, model=model_file)

    def estimate_load(self, model, data) -> dict:
        return self._call(_estimate_load, model, data, model=model)

    def close(self) -> None:
        self._pool.close()
