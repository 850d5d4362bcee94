"""Calibration: learn the arm from the digitizer, and write what was learnt as a model file.

A calibration session is an ordinary run (``Calibration``, a controller) over designed
setpoints: poses spread over both halves of the workspace by a scrambled Sobol sequence, each
measured twice, once approached from below and once from above, so that the FREEs' play shows
in the data. ``fit`` then finds the rod parameters that best explain every tip the digitizer
measured, by least squares on the batched rod model (``scipy.optimize.least_squares``, its
Jacobian one batch of perturbed parameter sets), with one standard deviation per parameter, the
training rms and a k-fold held-out rms (each point predicted by a fit that did not see it).

What the fit sees: the pressures br2lab commanded, in order (the play depends on the path), and
the tips measured. Fitting against commanded pressures makes the model the whole chain from
command to tip, regulators included, which is what an open-loop plan needs; ``pressures =
"measured"`` fits against what the regulators reported reaching, the rod alone.
"""

from __future__ import annotations

import datetime as _dt
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from scipy.optimize import least_squares
from scipy.stats import qmc

from br2lab.control.controllers import Designed, Setpoint
from br2lab.errors import FieldError
from br2lab.physics.arm import LEGACY_ARM, Arm, alias_pressures, load_arm, pressure_aliases
from br2lab.physics.modelfile import NOMINAL, ModelFile, check_name

DEFAULT_POINTS = 36
"""Measured setpoints of a session by default: 18 poses, each from below and from above."""

MIN_POINTS = 6
MAX_FIT_POINTS = 2000
"""Measured tips one fit may use: 1 000 took 22 s and 360 MB without folds (four times that
with five), and nothing stops a fit once it runs."""
APPROACH_KPA = 15.0
"""How far below or above a pose its approach setpoint lies: wider than any play, so the
approach fixes the side the FREE holds from."""
DIGITIZER_NOISE_M = 3e-4
"""The digitizer's noise per axis by default (a MicroScribe's, the simulated digitizer's):
a fit that explains everything but that noise has a 3-D residual of about sqrt(3) times it."""
MAX_NOISE_M = 0.01
"""A digitizer noisier than a centimetre per axis is no digitizer for this work."""
MISSES_FACTOR = 2.0
"""A residual more than this many times the digitizer's (3-D) noise says the model family
misses something the arm does (``diagnose``)."""
PRESSURE_BINS = 4
"""Bins of each channel's pressures above 0 kPa in the residual map (vented points apart)."""
WORKSPACE_BINS = 4
"""Bins of the measured tips' reach and height in the residual map (by quantile)."""

class CalibrationError(FieldError):
    """A session or a fit br2lab refuses; ``field`` names what was wrong (HTTP 422)."""


# -- the session -----------------------------------------------------------------------------

def design(points: int = DEFAULT_POINTS, *, arm: Arm | None = None,
           limits_kpa: dict[str, float] | None = None, seed: int = 0) -> list[Setpoint]:
    """The setpoints of a session with ``points`` measured ones on ``arm`` (the BR² by
    default): the vented arm first (it shows the tilt and the tip's mass), then poses spread
    by a scrambled Sobol sequence over every choice of one channel per exclusive group (pose
    ``i`` takes each group's ``i``-th member in turn), each approached from below then from
    above; a group's other members are vented before its chosen one rises, so no group has two
    channels pressurised together. Every setpoint lies within ``limits_kpa``."""
    if isinstance(points, bool) or not isinstance(points, int) or not \
            MIN_POINTS <= points <= 200:
        raise CalibrationError("points", f"must be an integer from {MIN_POINTS} to 200, "
                                         f"got {points!r}")
    arm = load_arm(LEGACY_ARM) if arm is None else arm
    limits = {**arm.mapping(arm.limits_kpa), **(limits_kpa or {})}
    slots = _sobol_slots(arm)
    poses = points // 2           # the vented arm, then two sides a pose; cut at ``points``
    unit = qmc.Sobol(d=max(len(slots), 2), scramble=True, seed=seed).random(
        max(2, 1 << (poses - 1).bit_length()))[:poses]
    vented = dict.fromkeys(arm.channel_names, 0.0)
    out = [Setpoint(kpa=dict(vented), waypoint=0, kind="calibration", measure=True)]
    current = dict(vented)
    for i, u in enumerate(unit):
        leaving: dict[str, float] = {}
        pose = dict(vented)
        for column, channels in enumerate(slots):
            channel = channels[i % len(channels)]
            floor = 0.06 if arm.channels[arm.index(channel)].kind == "bending" else 0.0
            pose[channel] = round(float(limits[channel] * (floor + (0.9 if floor else 0.95)
                                                           * u[column])), 2)
            leaving.update({c: 0.0 for c in channels if c != channel and current[c] > 0.0})
        if leaving:                              # vent a group's other members first
            current = {**current, **leaving}
            out.append(Setpoint(kpa=dict(current), waypoint=i + 1, kind="approach"))
        for side in (-1.0, 1.0):
            approach = {k: (min(max(v + side * APPROACH_KPA, 0.0), limits[k]) if v > 0 else 0.0)
                        for k, v in pose.items()}
            out.append(Setpoint(kpa=approach, waypoint=i + 1, kind="approach"))
            out.append(Setpoint(kpa=dict(pose), waypoint=i + 1, kind="calibration",
                                measure=True))
        current = dict(pose)
    return out[:_length_for(points, out)]


def _sobol_slots(arm: Arm) -> list[tuple[str, ...]]:
    """One Sobol coordinate per channel of no group and per exclusive group (its members
    take turns), in channel order: a bending channel is never vented in a pose (a straight
    segment does not show what its twist does), the others span from 0."""
    slots: list[tuple[str, ...]] = []
    for name in arm.channel_names:
        group = next((g for g in arm.exclusive if name in g), (name,))
        if group not in slots:
            slots.append(tuple(group))
    return slots


def _length_for(points: int, setpoints: list[Setpoint]) -> int:
    """Cut after the ``points``-th measured setpoint (an odd count ends on a pose's first
    side)."""
    seen = 0
    for i, sp in enumerate(setpoints):
        seen += sp.measure
        if seen == points:
            return i + 1
    return len(setpoints)


class Calibration(Designed):
    """A calibration session: the designed setpoints in order, each measured one measured."""

    kind = "calibration"

    def __init__(self, points: int = DEFAULT_POINTS, *, arm: Arm | None = None,
                 limits_kpa: dict | None = None, seed: int = 0):
        self.points, self.seed = points, seed
        self.setpoints = design(points, arm=arm, limits_kpa=limits_kpa, seed=seed)

    def settings(self) -> dict[str, Any]:
        return {"points": self.points, "seed": self.seed, "approach_kpa": APPROACH_KPA,
                "setpoints": len(self.setpoints)}

    def plan_dict(self, load_g: float, model_hash: str) -> dict[str, Any]:
        """What the run store keeps as the run's plan: the designed setpoints."""
        return {"kind": "calibration", "load_g": load_g, "model_hash": model_hash,
                "steps": designed_steps(self.setpoints), "waypoints": []}


def designed_steps(setpoints: list[Setpoint]) -> list[dict[str, Any]]:
    """A designed run's setpoints as its stored plan's steps: ``pressures_kpa``, its
    ``<channel>_kpa`` aliases beside it (as a plan's steps)."""
    return [{"step": i, "waypoint": sp.waypoint, "kind": sp.kind, "measure": sp.measure,
             "pressures_kpa": dict(sp.kpa), **pressure_aliases(sp.kpa)}
            for i, sp in enumerate(setpoints)]


# -- the data a fit sees ---------------------------------------------------------------------

@dataclass(frozen=True)
class FitRun:
    """One run's worth of data: the path of pressures (every setpoint, in order) and the tips
    measured along it."""

    run_id: int
    load_g: float
    path_kpa: np.ndarray
    """(T, C) commanded pressures of every setpoint in the arm's channel order, in the order
    applied."""
    reached_kpa: np.ndarray
    """(T, C) what the regulators reported at the sample of each setpoint (commanded where
    nothing was reported; 0 where 0 was commanded: a venting FREE's last kPa, or a reading a
    little below 0, is not a pressurised FREE)."""
    index: np.ndarray
    """(M,) the path position of each measured tip."""
    tips_m: np.ndarray
    """(M, 3) measured tips, base frame."""
    steps: np.ndarray
    """(M,) the run's step of each measured tip."""
    channels: tuple[str, ...] = ()
    """The channels of the pressures' columns (empty: the arm's, in its order)."""

    @classmethod
    def from_records(cls, run: dict, setpoints: list[dict], samples: list[dict],
                     channels: tuple[str, ...] | None = None) -> FitRun:
        """From the run store's rows (``RunStore.get_run``, ``.setpoints``, ``.samples``),
        its columns ``channels`` (by default the first setpoint's, which the store writes for
        every channel of the arm in its order). Tips at approach setpoints are not data: they
        only fix the side of the play."""
        pressures = [sp.get("pressures_kpa") or alias_pressures(sp) for sp in setpoints]
        if channels is None:
            channels = tuple(pressures[0]) if pressures else ()
        channels = tuple(channels)
        order = {sp["step"]: t for t, sp in enumerate(setpoints)}
        try:
            path = np.array([[p[c] for c in channels] for p in pressures],
                            dtype=float).reshape(len(pressures), len(channels))
        except KeyError as exc:
            raise CalibrationError("runs", f"run {run['id']}: a setpoint has no pressure of "
                                           f"channel {exc.args[0]}") from None
        reached = path.copy()
        kinds = {sp["step"]: sp.get("kind", "move") for sp in setpoints}
        index, tips, steps = [], [], []
        for s in samples:
            t = order.get(s["step"])
            if t is None:
                continue
            measured = s.get("measured_kpa") or {}
            if measured:             # a FREE commanded to 0 is vented, whatever it reads
                reached[t] = [max(float(measured.get(k, path[t, j])), 0.0) if path[t, j] > 0
                              else 0.0 for j, k in enumerate(channels)]
            if kinds.get(s["step"]) in ("approach", "vent"):
                continue
            index.append(t)
            tips.append([s["x_m"], s["y_m"], s["z_m"]])
            steps.append(s["step"])
        return cls(run_id=int(run["id"]), load_g=float(run["load_g"]), path_kpa=path,
                   reached_kpa=reached, index=np.array(index, dtype=np.int64),
                   tips_m=np.array(tips, dtype=float).reshape(-1, 3),
                   steps=np.array(steps, dtype=np.int64), channels=channels)

    def on(self, arm: Arm) -> FitRun:
        """This run with its columns in ``arm``'s channel order; ``CalibrationError`` at
        ``runs`` when its channels are not the arm's."""
        if not self.channels or self.channels == arm.channel_names:
            if self.path_kpa.shape[1:] != (len(arm.channel_names),):
                raise CalibrationError("runs", f"run {self.run_id} has {self.path_kpa.shape[-1]} "
                                               f"channels, arm {arm.name} has "
                                               f"{len(arm.channel_names)}")
            return self
        if sorted(self.channels) != sorted(arm.channel_names):
            raise CalibrationError("runs", f"run {self.run_id} drove channels "
                                           f"{', '.join(self.channels)}; arm {arm.name} has "
                                           f"{', '.join(arm.channel_names)}")
        columns = [self.channels.index(c) for c in arm.channel_names]
        return replace(self, path_kpa=self.path_kpa[:, columns],
                       reached_kpa=self.reached_kpa[:, columns], channels=arm.channel_names)


def play_many(path_kpa: np.ndarray, half_widths: np.ndarray) -> np.ndarray:
    """The play operator along one path (T, C) for S sets of half-widths (S, C): (S, T, C)."""
    r = np.asarray(half_widths, dtype=float).reshape(-1, path_kpa.shape[-1])
    out = np.empty((r.shape[0],) + path_kpa.shape)
    state = np.zeros_like(r)
    for t, x in enumerate(path_kpa):
        state = np.where(x > 0.0, np.clip(state, x - r, x + r), 0.0)
        out[:, t] = state
    return out


class _Problem:
    """Residuals of a parameter vector (in units of each parameter's typical size, its
    ``scale``) against the measured tips."""

    def __init__(self, base: ModelFile, runs: list[FitRun], names: tuple[str, ...],
                 pressures: str, mask: np.ndarray | None = None):
        self.base, self.runs, self.names, self.pressures = base, runs, names, pressures
        self.info = [base.arm.parameter_info[n] for n in names]
        self.scale = np.array([p.scale for p in self.info])
        self.measured = np.concatenate([r.tips_m for r in runs])
        self.loads = np.concatenate([np.full(len(r.index), r.load_g) for r in runs])
        self.mask = np.ones(len(self.measured), dtype=bool) if mask is None else mask
        self._moments: np.ndarray | None = None

    def arm(self, x: np.ndarray) -> Arm:
        return self.base.arm.with_params({
            n: float(v) for n, v in zip(self.names, np.asarray(x) * self.scale)})

    def predict(self, sets: list[Arm], warm: bool = False) -> np.ndarray:
        """(S, M, 3) tips of every measured point under each set of parameters; ``warm``
        starts every set's solve from the first set's equilibria (the Jacobian's sets are
        small perturbations of it)."""
        plays = np.array([a.plays_kpa for a in sets])
        held = []
        for run in self.runs:
            path = run.path_kpa if self.pressures == "commanded" else run.reached_kpa
            held.append(play_many(path, plays)[:, run.index])
        held = np.concatenate(held, axis=1)
        held = np.clip(held, 0.0, self.base.arm.limits_kpa)
        guess = np.tile(self._moments, (len(sets), 1)) if warm and self._moments is not None \
            else None
        solution = self.base.model.solve_for_arms(sets, held, self.loads, guess_nm=guess)
        self._moments = solution.base_moment_nm[:len(self.measured)]
        return solution.tip_m.reshape(len(sets), -1, 3)

    def residuals(self, x: np.ndarray) -> np.ndarray:
        return self._residuals(self.predict([self.arm(x)])[0])

    def _residuals(self, tips: np.ndarray) -> np.ndarray:
        return (tips - self.measured)[self.mask].ravel()

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """Forward differences, every perturbed set in one batch."""
        step = 1e-4 * np.maximum(1.0, np.abs(x))
        lower, upper = self.bounds()
        step = np.where(x + step > upper, -step, step)     # stay inside the bounds
        xs = [x] + [x + np.eye(len(x))[i] * step[i] for i in range(len(x))]
        self.predict([self.arm(x)])                          # the equilibria to start from
        tips = self.predict([self.arm(v) for v in xs], warm=True)
        f0 = self._residuals(tips[0])
        return np.stack([(self._residuals(tips[i + 1]) - f0) / step[i]
                         for i in range(len(x))], axis=1)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        low = np.array([p.fit_bounds[0] for p in self.info]) / self.scale
        high = np.array([p.fit_bounds[1] for p in self.info]) / self.scale
        return low, high


def fit(base: ModelFile, runs: list[FitRun], *, name: str,
        params: tuple[str, ...] | list[str] | None = None, pressures: str = "commanded",
        folds: int = 5, seed: int = 0, acknowledge: bool = False,
        noise_m: float = DIGITIZER_NOISE_M,
        progress: Callable[[str], None] | None = None) -> ModelFile:
    """The model that best explains the runs' measured tips, as a model file (``name``).

    ``params``: the parameters to free (public names), by default the arm's ``[fit].free``.
    Raises ``CalibrationError`` naming the field when the data cannot determine the model (too
    few points, parameters the points do not tell apart) or the fit does not converge: nothing
    is made of a fit that failed. A weak fit (``weak_fit_warnings``: one load only, or a
    parameter less than one sd from zero) is kept only with ``acknowledge``, its warnings in
    ``fit.warnings`` (the card, the UI, every plan on it); without, ``CalibrationError`` at
    ``acknowledge`` says why. The report's ``diagnosis`` judges the residual against the
    digitizer's noise ``noise_m`` (per axis) and maps it over the channels and the workspace
    (``diagnose``). ``progress`` is told each solver evaluation and fold in words
    (``br2lab calibrate`` prints them)."""
    start = time.perf_counter()
    names, n_points = _check_fit_input(base, runs, name, params, pressures, folds)
    if isinstance(noise_m, bool) or not isinstance(noise_m, (int, float)) or \
            not 0.0 < noise_m <= MAX_NOISE_M:
        raise CalibrationError("noise_m", f"must be a number in (0, {MAX_NOISE_M}] m (the "
                                          f"digitizer's noise per axis), got {noise_m!r}")
    runs = [r.on(base.arm) for r in runs]
    problem = _Problem(base, runs, names, pressures)
    low, high = problem.bounds()
    x0 = np.clip(np.array([base.arm.parameters[n] for n in names]) / problem.scale, low, high)
    solution = _solve(problem, x0, progress=_stage(progress, "fit", start))
    jac = problem.jacobian(solution.x)
    _check_identifiable(jac, names)
    residual = solution.fun.reshape(-1, 3)
    dof = max(1, residual.size - len(names))
    sigma2 = float(np.sum(residual ** 2)) / dof
    cov = sigma2 * np.linalg.pinv(jac.T @ jac)
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0)) * problem.scale
    fitted = problem.arm(solution.x)
    warnings = weak_fit_warnings(base.arm, names, fitted, sd, runs)
    if warnings and not acknowledge:
        raise CalibrationError("acknowledge", f"{'; '.join(warnings)}: nothing was kept; keep "
                                              "it anyway only by acknowledging this")
    before = np.linalg.norm(_base_predictions(problem) - problem.measured, axis=1)
    after = np.linalg.norm(residual, axis=1)
    held_out = _cross_validate(problem, solution.x, folds, seed, progress, start)
    seconds = time.perf_counter() - start
    points = []
    offset = 0
    for run in runs:
        for j, step in enumerate(run.steps):
            k = offset + j
            points.append({"run": run.run_id, "step": int(step),
                           "measured_m": [round(float(v), 6) for v in problem.measured[k]],
                           "before_m": round(float(before[k]), 6),
                           "after_m": round(float(after[k]), 6),
                           "held_out_m": None if held_out is None else
                           round(float(held_out[k]), 6)})
        offset += len(run.steps)
    report = {
        "params": list(names), "pressures": pressures, "n_points": n_points,
        "rms_before_m": _rms(before), "rms_m": _rms(after),
        "kfold_rms_m": None if held_out is None else _rms(held_out),
        "folds": folds if held_out is not None else 0, "max_m": float(after.max()),
        "iterations": int(solution.nfev), "seconds": round(seconds, 2),
        "warnings": warnings,
        "diagnosis": diagnose(problem, residual, held_out, noise_m), "residuals": points}
    return ModelFile(
        name=name, arm=fitted, n_steps=base.n_steps, tol=base.tol,
        description=f"{base.name} fitted to runs {', '.join(str(r.run_id) for r in runs)} "
                    f"({n_points} points): rms {100 * report['rms_m']:.2f} cm, held out "
                    + (f"{100 * report['kfold_rms_m']:.2f} cm" if held_out is not None else "-"),
        provenance={"kind": "fitted", "base_model": base.name, "base_hash": base.hash,
                    "runs": [r.run_id for r in runs], "points": n_points,
                    "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(
                        timespec="seconds")},
        uncertainty={n: float(v) for n, v in zip(names, sd)}, fit=report)


def weak_fit_warnings(arm: Arm, names, fitted: Arm, sd, runs: list[FitRun]) -> list[str]:
    """What makes a fit too weak to trust silently, in words: every session at one load (the
    bundle's stiffness and the tip's mass then sag the arm alike: ``docs/sim-to-real.md`` asks
    for a second session with a known load), and a scale parameter (one whose range excludes
    zero) whose sd exceeds its value."""
    out = []
    loads = sorted({round(r.load_g, 1) for r in runs})
    if len(loads) < 2 and "tip_mass_g" in names:
        out.append(f"every session at {loads[0]:g} g: the fit cannot tell the bundle's "
                   "stiffness from the tip's mass (add a session with a known load)")
    for n, value in zip(names, sd):
        low = arm.parameter_info[n].fit_bounds[0]
        if low > 0 and value > abs(fitted.parameters[n]):
            out.append(f"{n} = {fitted.parameters[n]:.3g} ± {value:.3g}: its sd exceeds its "
                       "value")
    return out


def _check_fit_input(base, runs, name, params, pressures, folds):
    try:
        check_name(name)
    except ValueError as exc:
        raise CalibrationError("name", str(exc).removeprefix("name ")) from None
    if name.casefold() == NOMINAL:      # looked up by name, it would shadow the shipped one
        raise CalibrationError("name", f"= {name!r} is the shipped model's name: choose another")
    if pressures not in ("commanded", "measured"):
        raise CalibrationError("pressures", f"must be commanded or measured, got {pressures!r}")
    names = tuple(dict.fromkeys(base.arm.fit_free if params is None else params))
    if not names:
        raise CalibrationError("fit", "name at least one parameter to fit")
    info = base.arm.parameter_info
    free = sorted(n for n, p in info.items() if p.fit_bounds is not None)
    unknown = [n for n in names if n not in info or info[n].fit_bounds is None]
    if unknown:
        raise CalibrationError("fit", f"{unknown[0]!r} is not a parameter a fit can free "
                                      f"(these can: {', '.join(free)})")
    if not runs:
        raise CalibrationError("runs", "give at least one run with measured tips")
    ids = [r.run_id for r in runs]
    twice = sorted({i for i in ids if ids.count(i) > 1})
    if twice:                     # the same points again: standard deviations it has not earned
        raise CalibrationError("runs", f"name run {twice[0]} more than once: each run's "
                                       "points count once")
    if isinstance(folds, bool) or not isinstance(folds, int) or not 0 <= folds <= 20 or \
            folds == 1:
        raise CalibrationError("folds", f"must be 0 (no cross-validation) or 2 to 20, got "
                                        f"{folds!r}")
    n_points = sum(len(r.index) for r in runs)
    needed = math.ceil((len(names) + 3) / 3)
    if n_points < max(needed, MIN_POINTS):
        raise CalibrationError(
            "runs", f"have {n_points} measured tips; fitting {len(names)} parameters needs at "
                    f"least {max(needed, MIN_POINTS)} (run a calibration session, or fit fewer)")
    if n_points > MAX_FIT_POINTS:
        raise CalibrationError(
            "runs", f"have {n_points} measured tips, more than the {MAX_FIT_POINTS} a fit takes "
                    "(minutes of a planning worker): fit the calibration sessions, not every run")
    if folds and n_points < 2 * folds:
        raise CalibrationError("folds", f"{folds} folds need at least {2 * folds} points, the "
                                        f"runs have {n_points}")
    for name_ in names:
        value = base.arm.parameters[name_]
        low, high = info[name_].fit_bounds
        if not low <= value <= high:
            raise CalibrationError("model", f"{base.name}'s {name_} = {value} is outside the "
                                            f"fit's range [{low}, {high}]")
    return names, n_points


def _stage(progress, stage: str, start: float):
    """``_solve``'s progress for one stage of a fit: its words, with the time since ``start``."""
    if progress is None:
        return None
    return lambda n, most, rms: progress(
        f"{stage}: evaluation {n} (at most {most}), rms {1000 * rms:.2f} mm, "
        f"{time.perf_counter() - start:.0f} s")


def _solve(problem: _Problem, x0: np.ndarray, max_evaluations: int = 100, progress=None):
    """Trust-region least squares within the bounds (tight tolerances: looser ones stopped
    on worse optima of the same data); ``progress(n, most, rms)`` after each evaluation."""
    low, high = problem.bounds()
    evaluations = 0

    def fun(x):
        nonlocal evaluations
        evaluations += 1
        try:
            r = problem.residuals(x)
        except RuntimeError:       # the rod solver did not converge at these parameters
            return np.full(int(problem.mask.sum()) * 3, 1.0)
        if progress is not None:
            progress(evaluations, max_evaluations,
                     float(np.sqrt(np.mean(np.sum(r.reshape(-1, 3) ** 2, axis=1)))))
        return r

    try:
        solution = least_squares(fun, x0, jac=lambda x: problem.jacobian(x), bounds=(low, high),
                                 method="trf", x_scale=1.0, max_nfev=max_evaluations,
                                 ftol=1e-10, xtol=1e-10, gtol=1e-10)
    except (RuntimeError, ValueError) as exc:
        raise CalibrationError("fit", f"did not converge ({exc})") from None
    if solution.status <= 0 or not np.all(np.isfinite(solution.fun)):
        raise CalibrationError("fit", f"did not converge within {solution.nfev} evaluations "
                                      f"({solution.message})")
    return solution


def _check_identifiable(jac: np.ndarray, names: tuple[str, ...]) -> None:
    """Refuse a fit whose points cannot tell some parameters apart (a flat direction)."""
    norms = np.linalg.norm(jac, axis=0)
    flat = [n for n, v in zip(names, norms) if v < 1e-9]
    if flat:
        raise CalibrationError("fit", f"the points do not depend on {', '.join(flat)}: leave "
                                      "them out of the fit or add points that move them")
    _, s, vt = np.linalg.svd(jac / norms, full_matrices=False)
    if s[-1] < 1e-6 * s[0]:
        worst = np.argsort(-np.abs(vt[-1]))[:2]
        raise CalibrationError("fit", "the points cannot tell "
                                      f"{' and '.join(names[i] for i in worst)} apart: fix one "
                                      "of them, or add points (both halves, from both sides)")


def _base_predictions(problem: _Problem) -> np.ndarray:
    return problem.predict([problem.base.arm])[0]


def _cross_validate(problem: _Problem, x: np.ndarray, folds: int, seed: int, progress=None,
                    start: float = 0.0) -> np.ndarray | None:
    """Each point's error under a fit that did not see it (k folds), or None without folds."""
    if not folds:
        return None
    n = len(problem.measured)
    fold = np.random.default_rng(seed).permutation(n) % folds
    held_out = np.empty(n)
    for k in range(folds):
        train = _Problem(problem.base, problem.runs, problem.names, problem.pressures,
                         mask=fold != k)
        try:
            solution = _solve(train, x, max_evaluations=30,    # from the full fit: near
                              progress=_stage(progress, f"held out, fold {k + 1} of {folds}",
                                              start))
        except CalibrationError:
            solution = None
        tips = train.predict([train.arm(solution.x if solution is not None else x)])[0]
        held_out[fold == k] = np.linalg.norm(tips - problem.measured, axis=1)[fold == k]
    return held_out


def diagnose(problem: _Problem, residual: np.ndarray, held_out: np.ndarray | None,
             noise_m: float) -> dict[str, Any]:
    """Whether the fit explains the arm down to the digitizer's noise, and where it does not:
    the residual (held out where there are folds) against each channel's pressure and along
    the workspace (the measured tips' reach from the base axis and their height). Per bin its
    points, rms and bias (the norm of the mean signed training residual: a bias well above
    the rms over the square root of the points is a systematic miss, not noise)."""
    errors = np.linalg.norm(residual, axis=1) if held_out is None else held_out
    rms = _rms(errors)
    expected = math.sqrt(3.0) * float(noise_m)
    misses = rms > MISSES_FACTOR * expected
    arm = problem.base.arm
    pressures = np.concatenate([
        (r.path_kpa if problem.pressures == "commanded" else r.reached_kpa)[r.index]
        for r in problem.runs])

    def summary(select: np.ndarray, low: float, high: float) -> dict[str, Any]:
        return {"low": round(float(low), 6), "high": round(float(high), 6),
                "points": int(select.sum()),
                "rms_m": round(_rms(errors[select]), 6) if select.any() else None,
                "bias_m": round(float(np.linalg.norm(residual[select].mean(axis=0))), 6)
                if select.any() else None}

    by_channel = []
    for j, channel in enumerate(arm.channel_names):
        p = pressures[:, j]
        top = float(arm.limits_kpa[j])
        bins = [summary(p <= 0.0, 0.0, 0.0)]
        edges = np.linspace(0.0, top, PRESSURE_BINS + 1)
        for k, (low, high) in enumerate(zip(edges[:-1], edges[1:])):
            last = k == PRESSURE_BINS - 1
            bins.append(summary((p > low) & ((p <= high) if last else (p < high)), low, high))
        by_channel.append({"channel": channel, "bins": bins})
    measured = problem.measured
    along = []
    for axis, value in (("reach_m", np.hypot(measured[:, 0], measured[:, 1])),
                        ("height_m", measured[:, 2])):
        edges = np.quantile(value, np.linspace(0.0, 1.0, WORKSPACE_BINS + 1))
        bins = []
        for k, (low, high) in enumerate(zip(edges[:-1], edges[1:])):
            last = k == WORKSPACE_BINS - 1
            bins.append(summary((value >= low) & ((value <= high) if last else (value < high)),
                                low, high))
        along.append({"axis": axis, "bins": bins})
    which = "held-out" if held_out is not None else "training"
    message = None
    if misses:
        message = (f"the {which} rms {1000 * rms:.2f} mm is {rms / expected:.1f} times the "
                   f"digitizer's noise ({1000 * expected:.2f} mm in 3-D): the model family "
                   "misses something this arm does; where the residual grows (by channel, "
                   "along the workspace) says what to add: an offset, a play, the arm's length "
                   "or stretch, an end cap, the registration (docs/sim-to-real.md)")
    return {"noise_m": float(noise_m), "expected_rms_m": round(expected, 6),
            "rms_m": round(rms, 6), "rms_of": which,
            "ratio": round(rms / expected, 3) if expected > 0 else None,
            "misses": bool(misses), "message": message, "by_channel": by_channel,
            "along_workspace": along}


def _rms(errors: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(errors))))
