"""Waypoints to an open-loop pressure plan, computed from the rod model alone.

A ``PressurePlan`` is what the service shows (``POST /plan``) and what the executor runs (``POST
/runs``): for each waypoint, the setpoints the greedy Q-network (or the exact planner of
``br2lab.control.oracle``) takes on the model's lattice at the given tip load, the predicted tip
after each, and whether the waypoint is reachable (a lattice tip within 1 cm; otherwise the nearest
reachable point and its distance, as the paper's Table III).

Rules the plan follows, and why:

- It starts vented, at (0, 0, 0) kPa: the rig boots vented and every run begins there.
- The policy is trained on the (bend, rot1) half, whose tips have y <= 0. A target with y > 0
  is mirrored (y -> -y), planned on that half, and its rot pressures go to rot2 (the rod model
  is mirror symmetric).
- rot1 and rot2 are never pressurised together. Switching halves first vents the old rotating
  actuator along the shortest action path to 0 (its own steps, with their predicted tips).
- Every waypoint has at least one step: a waypoint already reached holds the current setpoint, so
  the executor always samples the tip at each waypoint.
- Every setpoint is checked against the actuators' limits by the model's own validator before
  the plan leaves this module; a plan that would cross a limit is a bug and raises.
- ``continuous=True`` finishes each waypoint off the lattice: the pressures (within the limits)
  whose model tip is nearest the target, by least squares on the model from the lattice
  point. On a model with play (a fitted one) the FREEs are brought to them from below (an
  ``approach`` step first) and commanded their play above, so the held pressures are the ones
  solved for; predictions then follow the path of pressures (``RodModel.tip_path``).
"""

from __future__ import annotations

import copy
import dataclasses
import threading
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from br2lab.control.continuous import sample_moments, solve_targets
from br2lab.control.mdp import check_target_m, to_rot1_half
from br2lab.control.oracle import axis_path, exact_plan, min_actions_within, nearest_reachable
from br2lab.control.policy import (
    DEFAULT_POLICY,
    PolicyMismatchError,
    QPolicy,
    UnknownPolicyError,
    load_policy,
    read_card,
)
from br2lab.control.rollout import rollout
from br2lab.errors import FieldError
from br2lab.physics.arm import (
    ALIAS_SUFFIX,
    LEGACY_ARM,
    Arm,
    alias_pressures,
    load_arm,
    pressure_aliases,
)
from br2lab.physics.model import LOAD_MAX_G, RodModel
from br2lab.physics.splines import TipSplines
from br2lab.physics.workspace import (
    REACH_TOL_M,
    Lattice,
    SampledWorkspace,
    Workspace,
    load_workspace,
    sampled_workspace,
)

METHODS = ("policy", "exact", "continuous")
"""policy (the Q-network on the lattice), exact (the lattice's shortest paths), continuous (no
lattice: least squares on the model, ``br2lab.control.continuous``)."""
LATTICE_METHODS = ("policy", "exact")
SAMPLED_POINTS = 1024
"""Samples of the sampled workspace the continuous planner starts from."""
DEFAULT_TOLERANCE_M = 0.015
"""A waypoint is on target when its predicted error is within this (Table I's success)."""
STEP_KINDS = ("move", "vent", "hold", "approach")
FINISH_APPROACH_KPA = 15.0
"""How far below a continuous finish its approach step lies (wider than any play)."""
MAX_WAYPOINTS = 1000
LOAD_STEP_G = 0.1


class PlanError(FieldError):
    """Input the planner refuses; ``field`` names what was wrong (for the HTTP 422 body)."""


@dataclass(frozen=True)
class PlanStep:
    """One setpoint: the pressures sent to the regulators and the tip the model predicts."""

    step: int
    waypoint: int
    pressures_kpa: Mapping[str, float]
    """``{channel: kPa}`` for every channel of the arm, in its order."""
    predicted_tip_m: tuple[float, float, float]
    kind: str = "move"
    """move (toward the waypoint), vent (the old rot going to 0 before switching halves), hold
    (the waypoint was already reached: the current setpoint again, to sample it), or approach
    (below a continuous finish, so the FREEs hold it from below)."""

    @property
    def kpa(self) -> dict[str, float]:
        return dict(self.pressures_kpa)


@dataclass(frozen=True)
class WaypointPlan:
    """What the plan does for one waypoint, and what the model predicts it will achieve."""

    index: int
    target_m: tuple[float, float, float]
    half: str
    first_step: int
    n_steps: int
    pressures_kpa: Mapping[str, float]
    """The setpoint the waypoint ends at (its last step's), ``{channel: kPa}``."""
    predicted_tip_m: tuple[float, float, float]
    predicted_error_m: float
    reachable: bool
    nearest_reachable_m: tuple[float, float, float]
    nearest_distance_m: float
    optimal_steps: int
    """The optimum (one meaning everywhere, as Table I's): the fewest actions from where the
    leg starts to any lattice point within 1 cm of the target (to the nearest point when none
    is that close); venting steps excluded."""
    exact_steps: int = 0
    """The actions of the exact planner's path to the nearest lattice point (often more than
    the optimum: it goes all the way, not to 1 cm)."""
    on_target: bool = True
    """The plan's predicted error is within the plan's ``tolerance_m``: unlike ``reachable``
    (there is a lattice point near the target), this says whether this plan gets there."""

    @property
    def kpa(self) -> dict[str, float]:
        return dict(self.pressures_kpa)

    @property
    def last_step(self) -> int:
        return self.first_step + self.n_steps - 1


@dataclass(frozen=True)
class PressurePlan:
    """A whole plan: its inputs, every step in order, and the per-waypoint summary."""

    load_g: float
    method: str
    policy: str
    model_hash: str
    lattice_hash: str
    waypoints: tuple[WaypointPlan, ...]
    steps: tuple[PlanStep, ...]
    policy_hash: str = ""
    meta: dict[str, Any] = field(default_factory=dict)
    tolerance_m: float = DEFAULT_TOLERANCE_M
    """What counts as on target (the paper's success: 1.5 cm)."""
    warnings: tuple[str, ...] = ()
    """In words, for the operator: waypoints the plan misses, or that are out of reach."""

    def to_dict(self) -> dict[str, Any]:
        """``dataclasses.asdict(self)``, built directly (asdict's generic recursion was a tenth
        of a plan's time: its steps and waypoints hold only numbers, text and tuples)."""
        out = dict(self.__dict__)
        out["waypoints"] = tuple(_with_aliases(w) for w in self.waypoints)
        out["steps"] = tuple(_with_aliases(s) for s in self.steps)
        out["meta"] = copy.deepcopy(self.meta)
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> PressurePlan:
        """Rebuild a plan (from the run store or a client); the executor re-checks its limits.
        A step or waypoint written before plans carried ``pressures_kpa`` (the run stores of
        the first waves) has only its ``<channel>_kpa`` fields: they are its pressures."""
        steps = tuple(PlanStep(**{**_without_aliases(s),
                                  "predicted_tip_m": tuple(s["predicted_tip_m"])})
                      for s in data["steps"])
        waypoints = tuple(WaypointPlan(**{**_without_aliases(w), **{k: tuple(w[k]) for k in (
            "target_m", "predicted_tip_m", "nearest_reachable_m")}}) for w in data["waypoints"])
        return cls(load_g=float(data["load_g"]), method=data["method"], policy=data["policy"],
                   model_hash=data["model_hash"], lattice_hash=data["lattice_hash"],
                   waypoints=waypoints, steps=steps, policy_hash=data.get("policy_hash", ""),
                   meta=dict(data.get("meta", {})),
                   tolerance_m=float(data.get("tolerance_m", DEFAULT_TOLERANCE_M)),
                   warnings=tuple(data.get("warnings", ())))

    def check_limits(self, arm: Arm | None = None) -> None:
        """Raise ``ValueError`` if any setpoint crosses a limit of ``arm`` or pressurises two
        channels of an exclusive group (``Arm.check_pressures``); ``arm`` defaults to the
        BR²'s until plans carry their arm."""
        if not self.steps:
            raise ValueError("steps: a plan needs at least one step")
        arm = arm if arm is not None else load_arm(LEGACY_ARM)
        arm.check_pressures(np.array([arm.vector(s.kpa) for s in self.steps]))


def _off_lattice(arm, w: int, target, idx, pressures, tips) -> WaypointPlan:
    """A handed-in waypoint on an arm without a lattice, summarised as the continuous planner
    summarises its own (its sheet: the exclusive channels it holds up; no optimum to count)."""
    last = idx[-1]
    error = float(np.linalg.norm(tips[last] - target))
    chosen = [c for group in arm.exclusive for c in group if pressures[last][arm.index(c)] > 0]
    return WaypointPlan(
        index=w, target_m=_tuple3(target), half="+".join(chosen) or "all",
        first_step=int(idx[0]), n_steps=int(idx.size), **_kpa_fields(arm, pressures[last]),
        predicted_tip_m=_tuple3(tips[last]), predicted_error_m=error,
        reachable=error <= REACH_TOL_M, nearest_reachable_m=_tuple3(tips[last]),
        nearest_distance_m=error, optimal_steps=0, exact_steps=0)


def _tuple3(v) -> tuple[float, float, float]:
    return tuple(float(x) for x in np.asarray(v, dtype=float).reshape(3))


def _kpa_fields(arm: Arm, kpa) -> dict[str, dict[str, float]]:
    """A pressure vector (C,) as a step's or waypoint's ``pressures_kpa`` field."""
    return {"pressures_kpa": {c: float(v) for c, v in zip(arm.channel_names, kpa)}}


def _with_aliases(row) -> dict[str, Any]:
    """A step or waypoint as a dict: ``pressures_kpa``, then its generated aliases."""
    out = dict(row.__dict__)
    out["pressures_kpa"] = dict(row.pressures_kpa)
    return out | pressure_aliases(row.pressures_kpa)


def _without_aliases(fields: Mapping[str, Any]) -> dict[str, Any]:
    """A stored step or waypoint's fields with its pressures as ``pressures_kpa`` only."""
    pressures = fields.get("pressures_kpa")
    if pressures is None:
        pressures = alias_pressures(fields)
    rest = {k: v for k, v in fields.items()
            if not k.endswith(ALIAS_SUFFIX) or k == "pressures_kpa"}
    return rest | {"pressures_kpa": dict(pressures)}


class Planner:
    """Plans waypoints on the model. Keeps workspaces and policies loaded (thread safe)."""

    def __init__(self, model: RodModel, lattice: Lattice | None = None,
                 default_policy: str | None = None, force_policy: bool = False,
                 policies: tuple[QPolicy, ...] = (), workspaces: tuple[Workspace, ...] = (),
                 model_warnings: tuple[str, ...] = (),
                 model_uncertainty: dict[str, float] | None = None):
        """``policies`` and ``workspaces`` already loaded (evaluation plans with the policy it
        evaluates, on the workspaces it holds) are used as they are. ``model_warnings``: why
        the model is weak (an acknowledged fit's ``fit.warnings``), repeated in every plan.
        ``model_uncertainty``: the fit's sd per parameter, with which a family policy accepts
        the model (``check_family``)."""
        self.model = model
        self.model_warnings = tuple(model_warnings)
        self.model_uncertainty = dict(model_uncertainty or {})
        self.lattice = lattice or Lattice.from_arm(model.arm)
        """None for an arm without one: it plans with method continuous only."""
        self.default_policy = default_policy
        self.force_policy = force_policy
        self._workspaces: dict[float, Workspace] = {ws.load_g: ws for ws in workspaces}
        self._policies: dict[str, QPolicy] = {p.name: p for p in policies}
        self._splines: dict[float, TipSplines] = {}
        self._sampled: dict[float, tuple[SampledWorkspace, np.ndarray]] = {}
        self._lock = threading.Lock()

    # -- loaded artefacts --------------------------------------------------------------------

    def workspace(self, load_g: float) -> Workspace:
        """The tip table at ``load_g`` (rounded to ``LOAD_STEP_G``), kept for the 32 loads used
        last; a new load is solved (about 0.1 s) outside the lock, so other plans go on."""
        load_g = check_load_g(load_g)
        with self._lock:
            ws = self._workspaces.pop(load_g, None)
            if ws is not None:
                self._workspaces[load_g] = ws          # most recently used last
                return ws
        ws = load_workspace(self.model, load_g, self.lattice)
        with self._lock:
            self._workspaces[load_g] = ws
            while len(self._workspaces) > 32:
                self._workspaces.pop(next(iter(self._workspaces)))
        return ws

    def policy(self, name: str | None = None) -> QPolicy:
        """The loaded policy ``name`` (default policy when None); PlanError when unknown."""
        name = name or self.default_policy or DEFAULT_POLICY
        with self._lock:
            policy = self._policies.get(name)
            if policy is None:
                try:
                    policy = load_policy(name, model=self.model, lattice=self.lattice,
                                         force=self.force_policy,
                                         uncertainty=self.model_uncertainty)
                except (UnknownPolicyError, PolicyMismatchError) as exc:
                    raise PlanError("policy", str(exc)) from exc
                self._policies[name] = policy
            return policy

    # -- planning ----------------------------------------------------------------------------

    def plan(self, waypoints_m, load_g: float = 0.0, *, method: str = "policy",
             policy: str | None = None, continuous: bool = False,
             tolerance_m: float = DEFAULT_TOLERANCE_M) -> PressurePlan:
        targets = check_waypoints(waypoints_m)
        tolerance_m = check_tolerance_m(tolerance_m)
        if method not in METHODS:
            raise PlanError("method", f"must be one of {', '.join(METHODS)}, got {method!r}")
        if method == "continuous":
            return self._plan_continuous(targets, load_g, tolerance_m)
        if self.lattice is None:
            raise PlanError("method", f"= {method!r} needs a pressure lattice, and arm "
                                      f"{self.model.arm.name} has none: use method continuous")
        ws = self.workspace(load_g)
        pol = self.policy(policy) if method == "policy" else None
        loads = pol.load_range_g if pol is not None else None
        if loads is not None and not loads[0] <= ws.load_g <= loads[1] and not pol.forced:
            raise PlanError("load_g", f"= {ws.load_g:g} g is outside the tip loads policy "
                                      f"{pol.name!r} was trained over, {loads[0]:g} to "
                                      f"{loads[1]:g} g: plan with method 'exact'")
        mirrored, halves = to_rot1_half(targets)
        nearest_idx, nearest_dist = nearest_reachable(ws, mirrored)
        nearest_idx, nearest_dist = np.atleast_2d(nearest_idx), np.atleast_1d(nearest_dist)

        steps: list[PlanStep] = []
        summaries: list[WaypointPlan] = []
        current, half = (0, 0), 0
        for w, (target, mirror, h) in enumerate(zip(targets, mirrored, halves)):
            h = int(h)
            first = len(steps)
            if h != half and current[1] > 0:       # vent the old rot before switching halves
                path = [current]
                for stride in axis_path(-current[1]):
                    path.append((path[-1][0], path[-1][1] + stride))
                steps += self._steps(ws, path[1:], half, w, len(steps), "vent")
                current = path[-1]
            half = h
            exact = exact_plan(ws, current, mirror)
            if pol is not None:
                path = [tuple(int(v) for v in p)
                        for p in rollout(pol, ws, np.array([current]), mirror[None]).paths[0]]
            else:
                path = [tuple(int(v) for v in p) for p in exact.indices]
            optimal = int(min_actions_within(ws, [current], mirror[None], REACH_TOL_M)[0])
            moves = path[1:]
            steps += (self._steps(ws, moves, half, w, len(steps), "move") if moves
                      else self._steps(ws, [current], half, w, len(steps), "hold"))
            current = path[-1]
            tip = ws.tips_m[half][current]
            if continuous:
                finish, tip = self._finish(target, half, steps[-1], ws.load_g, w, len(steps))
                steps += finish
            near = ws.tips_m[half][tuple(nearest_idx[w])]
            last = steps[-1]
            summaries.append(WaypointPlan(
                index=w, target_m=_tuple3(target), half=self.lattice.sheet_label(half),
                first_step=first,
                n_steps=len(steps) - first, pressures_kpa=last.kpa, predicted_tip_m=_tuple3(tip),
                predicted_error_m=float(np.linalg.norm(tip - target)),
                reachable=bool(nearest_dist[w] <= REACH_TOL_M),
                nearest_reachable_m=_tuple3(near), nearest_distance_m=float(nearest_dist[w]),
                optimal_steps=optimal, exact_steps=len(exact.actions)))
        if np.any(self.model.arm.plays_kpa):
            steps, summaries = self._along_the_path(steps, summaries, targets, ws.load_g)
        summaries = _judged(summaries, tolerance_m)
        plan = PressurePlan(
            load_g=ws.load_g, method=method, policy=pol.name if pol is not None else "",
            policy_hash=str(pol.card.get("weights_sha256", "")) if pol is not None else "",
            model_hash=self.model.hash(), lattice_hash=self.lattice.hash(),
            waypoints=tuple(summaries), steps=tuple(steps),
            meta={"continuous": True} if continuous else {}, tolerance_m=tolerance_m,
            warnings=_warnings(summaries, tolerance_m) + self.model_warnings)
        plan.check_limits(self.model.arm)
        return plan

    def sampled(self, load_g: float) -> tuple[SampledWorkspace, np.ndarray]:
        """The sampled workspace at ``load_g`` (the continuous planner's starts) and its
        poses' base moments (its warm starts), kept like the tip tables."""
        load_g = check_load_g(load_g)
        with self._lock:
            found = self._sampled.get(load_g)
        if found is None:
            sampled = sampled_workspace(self.model, load_g, points=SAMPLED_POINTS)
            found = (sampled, sample_moments(self.model, sampled))
            with self._lock:
                self._sampled[load_g] = found
                while len(self._sampled) > 8:
                    self._sampled.pop(next(iter(self._sampled)))
        return found

    def _plan_continuous(self, targets, load_g: float, tolerance_m: float) -> PressurePlan:
        """Every waypoint by least squares on the model (``solve_targets``), in order from
        vented: a group's old member vented first when its new one is to rise, an approach
        step below each command on an arm with play (held from below), then the command."""
        arm = self.model.arm
        load_g = check_load_g(load_g)
        sampled, moments = self.sampled(load_g)
        solutions = solve_targets(self.model, targets, load_g, sampled, moments_nm=moments)
        limit, play = arm.limits_kpa, arm.plays_kpa
        steps: list[PlanStep] = []
        summaries: list[WaypointPlan] = []
        current = np.zeros(len(arm.channel_names))

        def add(kpa, w, kind, tip):
            steps.append(PlanStep(step=len(steps), waypoint=w, **_kpa_fields(arm, kpa),
                                  predicted_tip_m=_tuple3(tip), kind=kind))

        for w, (target, sol) in enumerate(zip(targets, solutions)):
            first = len(steps)
            command = np.where(sol.kpa > 0, np.minimum(np.round(sol.kpa + play, 3), limit), 0.0)
            leaving = (current > 0) & ~sol.active
            if leaving.any():                 # vent the old member before the new one rises
                current = np.where(leaving, 0.0, current)
                add(current, w, "vent", sol.tip_m)
            if np.any(play) and np.any(command > 0):
                add(np.where(command > 0, np.maximum(command - FINISH_APPROACH_KPA, 0.0), 0.0),
                    w, "approach", sol.tip_m)
            add(command, w, "move", sol.tip_m)
            current = command
            chosen = [c for group in arm.exclusive for c in group
                      if sol.active[arm.index(c)]]
            summaries.append(WaypointPlan(
                index=w, target_m=_tuple3(target), half="+".join(chosen) or "all",
                first_step=first, n_steps=len(steps) - first, **_kpa_fields(arm, command),
                predicted_tip_m=_tuple3(sol.tip_m), predicted_error_m=sol.error_m,
                reachable=sol.error_m <= REACH_TOL_M, nearest_reachable_m=_tuple3(sol.tip_m),
                nearest_distance_m=sol.error_m, optimal_steps=0, exact_steps=0))
        if np.any(play):
            steps, summaries = self._along_the_path(steps, summaries, targets, load_g)
        summaries = _judged(summaries, tolerance_m)
        plan = PressurePlan(
            load_g=load_g, method="continuous", policy="", model_hash=self.model.hash(),
            lattice_hash="", waypoints=tuple(summaries), steps=tuple(steps),
            meta={"planner": "continuous"}, tolerance_m=tolerance_m,
            warnings=_warnings(summaries, tolerance_m) + self.model_warnings)
        plan.check_limits(arm)
        return plan

    def _finish(self, target, half: int, last: PlanStep, load_g: float, waypoint: int,
                start: int) -> tuple[list[PlanStep], np.ndarray]:
        """The continuous finish of a waypoint: (its steps, the model's tip there).

        Gauss-Newton within the bounds on the model's tip splines, in the pressures the FREEs
        feel past their offsets; the command adds the offset and the play back (held from
        below), and never exceeds a limit."""
        splines = self.splines(load_g)
        arm = self.model.arm
        channels = self.lattice.sheet_channels(half)
        offset = np.array([arm.leaves[f"{c}.offset_kpa"] for c in channels])
        play = np.array([arm.leaves[f"{c}.play_kpa"] for c in channels])
        limit = np.array([arm.limits_kpa[arm.index(c)] for c in channels])
        top = limit - np.maximum(offset, 0.0) - play
        u = np.clip(np.array(splines.felt(last.kpa[channels[0]] - play[0],
                                          last.kpa[channels[1]] - play[1], half)).ravel(),
                    0.0, top)
        for _ in range(30):
            residual = splines.tip(u[0], u[1], half)[0] - target
            du, *_ = np.linalg.lstsq(splines.jacobian(u[0], u[1], half)[0], -residual,
                                     rcond=None)
            new = np.clip(u + du, 0.0, top)
            if np.abs(new - u).max() < 1e-6:
                break
            u = new
        command = np.where(u > 0.0, np.round(u + offset + play, 3), 0.0)
        command = np.clip(command, 0.0, limit)
        # the model's own tip there, not the splines' (a plan handed back in is predicted by
        # the model: its figures must be the ones it was planned with)
        tip = self.model.tip_positions(arm.vector(dict(zip(channels, command)), fill=0.0)[None],
                                       load_g)[0]

        def step(values, i, kind, predicted):
            kpa = arm.vector(dict(zip(channels, values)), fill=0.0)
            return PlanStep(step=i, waypoint=waypoint, **_kpa_fields(arm, kpa),
                            predicted_tip_m=_tuple3(predicted), kind=kind)

        out = []
        if np.any(play):                 # from below, whatever the path so far
            approach = np.where(command > 0, np.maximum(command - FINISH_APPROACH_KPA, 0.0), 0.0)
            out.append(step(approach, start, "approach", tip))   # (the path recomputes it)
        out.append(step(command, start + len(out), "move", tip))
        return out, tip

    def splines(self, load_g: float) -> TipSplines:
        """The model's tip splines at a load (for continuous finishes), kept like workspaces."""
        load_g = check_load_g(load_g)
        with self._lock:
            found = self._splines.get(load_g)
        if found is None:
            found = TipSplines(self.model, load_g, self.lattice)
            with self._lock:
                self._splines[load_g] = found
                while len(self._splines) > 8:
                    self._splines.pop(next(iter(self._splines)))
        return found

    def _along_the_path(self, steps, summaries, targets, load_g):
        """Predictions of a model with play: the tip after each step along the whole path."""
        path = np.array([self.model.arm.vector(s.kpa) for s in steps])
        tips = self.model.tip_path(path, load_g)
        steps = [dataclasses.replace(s, predicted_tip_m=_tuple3(t)) for s, t in zip(steps, tips)]
        summaries = [dataclasses.replace(w, predicted_tip_m=_tuple3(tips[w.last_step]),
                                         predicted_error_m=float(np.linalg.norm(
                                             tips[w.last_step] - targets[w.index])))
                     for w in summaries]
        return steps, summaries

    def adopt(self, data: dict[str, Any]) -> PressurePlan:
        """A plan handed in by a client (``POST /runs {plan}``), rebuilt on this model.

        Its load, targets and setpoints are kept once validated (any pressures within the
        limits, not only lattice points; steps numbered in order, every waypoint with at least
        one); every prediction (tips, errors, reachability) is recomputed here, the way ``plan``
        makes them (along the path on a model with play), so a report never scores a run
        against numbers the client made up, and a plan handed back keeps its figures and its
        ``continuous`` and ``tolerance_m``. Its policy is a policy's name
        from the policy folder (never a path: a feedback run would load its weights), and its
        ``policy_hash`` that policy's card's. PlanError names what is wrong.
        """
        def bad(message: str) -> PlanError:
            return PlanError("plan", message)

        try:
            load_g = check_load_g(data["load_g"])
            method, policy = str(data["method"]), str(data.get("policy") or "")
            model_hash = data["model_hash"]
            targets = check_waypoints([w["target_m"] for w in data["waypoints"]])
            steps = data["steps"]
            waypoint_of = np.array([int(s["waypoint"]) for s in steps], dtype=np.int64)
            numbers = [int(s["step"]) for s in steps]
            arm = self.model.arm
            pressures = np.array([self._step_pressures(i, s) for i, s in enumerate(steps)],
                                 dtype=float).reshape(-1, len(arm.channel_names))
            kinds = [str(s.get("kind", "move")) for s in steps]
        except PlanError as exc:
            raise bad(f"{exc.field.replace('waypoints', 'waypoints target_m')}: "
                      f"{exc.message}") from None
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise bad(f"not a PressurePlan from POST /plan ({type(exc).__name__}: {exc})") \
                from None
        if model_hash != self.model.hash():
            raise bad(f"was made on rod model {model_hash}, this service's is "
                      f"{self.model.hash()}: plan it again")
        if method not in METHODS:
            raise bad(f"method must be one of {', '.join(METHODS)}, got {method!r}")
        policy_hash = ""
        if policy:                 # a name in the policy folder, never a path: its card's hash
            try:
                policy_hash = str(read_card(policy)[1].get("weights_sha256", ""))
            except UnknownPolicyError as exc:
                raise bad(f"policy: {exc}") from None
        if not steps or numbers != list(range(len(steps))):
            raise bad("steps must be numbered 0, 1, 2, ... in order")
        if np.any(np.diff(waypoint_of) < 0) or set(waypoint_of.tolist()) != set(
                range(len(targets))):
            raise bad("steps must go through the waypoints in order, at least one step each")
        if any(k not in STEP_KINDS for k in kinds):
            raise bad(f"a step's kind must be one of {', '.join(STEP_KINDS)}")
        try:
            arm.check_pressures(pressures)
        except ValueError as exc:
            raise bad(str(exc)) from None
        tips = (self.model.tip_path(pressures, load_g) if np.any(arm.plays_kpa)  # as ``plan``
                else self.model.tip_positions(pressures, load_g))
        try:
            tolerance_m = check_tolerance_m(data.get("tolerance_m", DEFAULT_TOLERANCE_M))
        except PlanError as exc:
            raise bad(f"tolerance_m {exc.message}") from None
        plan_steps = tuple(
            PlanStep(step=i, waypoint=int(waypoint_of[i]), **_kpa_fields(arm, p),
                     predicted_tip_m=_tuple3(tips[i]), kind=kinds[i])
            for i, p in enumerate(pressures))
        if self.lattice is None:           # scored as the continuous planner scores its own
            summaries = _judged([_off_lattice(arm, w, target, np.flatnonzero(waypoint_of == w),
                                              pressures, tips)
                                 for w, target in enumerate(targets)], tolerance_m)
            return PressurePlan(load_g=load_g, method=method, policy=policy,
                                policy_hash=policy_hash, model_hash=self.model.hash(),
                                lattice_hash="", waypoints=tuple(summaries), steps=plan_steps,
                                meta=_adopted_meta(data.get("meta")), tolerance_m=tolerance_m,
                                warnings=_warnings(summaries, tolerance_m) + self.model_warnings)
        ws = self.workspace(load_g)
        mirrored, halves = to_rot1_half(targets)
        nearest_idx, nearest_dist = nearest_reachable(ws, mirrored)
        summaries = []
        previous, previous_half = (0, 0), 0
        for w, target in enumerate(targets):
            idx = np.flatnonzero(waypoint_of == w)
            last = idx[-1]
            half = int(halves[w])
            if half != previous_half:       # as ``plan``: the old rot is vented before a switch
                previous = (previous[0], 0)
            previous_half = half
            near = ws.tips_m[half][tuple(np.atleast_2d(nearest_idx)[w])]
            summaries.append(WaypointPlan(
                index=w, target_m=_tuple3(target), half=self.lattice.sheet_label(half),
                first_step=int(idx[0]),
                n_steps=int(idx.size), **_kpa_fields(arm, pressures[last]),
                predicted_tip_m=_tuple3(tips[last]),
                predicted_error_m=float(np.linalg.norm(tips[last] - target)),
                reachable=bool(np.atleast_1d(nearest_dist)[w] <= REACH_TOL_M),
                nearest_reachable_m=_tuple3(near),
                nearest_distance_m=float(np.atleast_1d(nearest_dist)[w]),
                optimal_steps=int(min_actions_within(ws, [previous], mirrored[w][None],
                                                     REACH_TOL_M)[0]),
                exact_steps=len(exact_plan(ws, previous, mirrored[w]).actions)))
            previous = self._nearest_index(pressures[last])
        summaries = _judged(summaries, tolerance_m)
        return PressurePlan(load_g=load_g, method=method, policy=policy,
                            policy_hash=policy_hash,
                            model_hash=self.model.hash(), lattice_hash=self.lattice.hash(),
                            waypoints=tuple(summaries), steps=plan_steps,
                            meta=_adopted_meta(data.get("meta")), tolerance_m=tolerance_m,
                            warnings=_warnings(summaries, tolerance_m) + self.model_warnings)

    def _step_pressures(self, i: int, step: Mapping[str, Any]) -> np.ndarray:
        """A handed-in step's pressures (C,): its ``pressures_kpa``, or (a plan of the first
        waves) its ``<channel>_kpa`` fields; both given, they must agree. PlanError naming the
        step and the channel (``adopt`` puts it under ``plan``)."""
        arm = self.model.arm
        given = step.get("pressures_kpa")
        aliases = alias_pressures(step)
        if given is None:
            given = aliases
        elif not isinstance(given, Mapping):
            raise PlanError(f"steps[{i}].pressures_kpa", "must be an object {channel: kPa}")
        try:
            kpa = arm.vector(given)
        except ValueError as exc:
            raise PlanError(f"steps[{i}].pressures_kpa", str(exc)) from None
        for channel, value in aliases.items():
            if channel in arm.channel_names and float(value) != kpa[arm.index(channel)]:
                raise PlanError(f"steps[{i}].{channel}_kpa",
                                f"= {value} disagrees with pressures_kpa.{channel} = "
                                f"{kpa[arm.index(channel)]}")
        return kpa

    def _nearest_index(self, kpa) -> tuple[int, ...]:
        """The lattice point nearest a setpoint (C,) on its sheet: per axis, the pressure of the
        one of its channels that is on, to the nearest step."""
        arm, lat = self.model.arm, self.lattice
        values = np.array([max(kpa[arm.index(c)] for c in axis.channels) for axis in lat.axes])
        return tuple(int(v) for v in np.clip(np.rint(values / lat.steps_kpa), 0,
                                             np.array(lat.shape) - 1))

    def _steps(self, ws: Workspace, path, half: int, waypoint: int, start: int, kind: str):
        idx = np.asarray(path, dtype=np.int64).reshape(-1, ws.lattice.dims)
        kpa = ws.lattice.pressures(idx, half)
        tips = ws.tip(idx, half)
        return [PlanStep(step=start + i, waypoint=waypoint, **_kpa_fields(self.model.arm, kpa[i]),
                         predicted_tip_m=_tuple3(tips[i]), kind=kind) for i in range(len(idx))]


def _adopted_meta(meta) -> dict[str, Any]:
    """A handed-in plan's meta: what it was planned with (``continuous``), and that it was
    handed in; nothing else a client wrote."""
    kept = {"continuous": True} if isinstance(meta, dict) and meta.get("continuous") is True \
        else {}
    return {**kept, "adopted": True}


def check_tolerance_m(tolerance_m) -> float:
    """A plan's on-target tolerance: 0.1 mm to 10 cm."""
    try:
        value = float(tolerance_m)
    except (TypeError, ValueError):
        raise PlanError("tolerance_m", f"must be a distance in metres, got {tolerance_m!r}") \
            from None
    if not (np.isfinite(value) and 1e-4 <= value <= 0.1):
        raise PlanError("tolerance_m", f"must be between 0.0001 and 0.1 m, got {tolerance_m!r}")
    return value


def _judged(summaries: list[WaypointPlan], tolerance_m: float) -> list[WaypointPlan]:
    return [dataclasses.replace(w, on_target=bool(w.predicted_error_m <= tolerance_m))
            for w in summaries]


def _warnings(summaries: list[WaypointPlan], tolerance_m: float) -> tuple[str, ...]:
    """The plan's misses in words, waypoints numbered from 1 as a person counts them."""
    out = []
    for w in summaries:
        if not w.on_target:
            why = ("out of reach: the nearest reachable point is "
                   f"{100 * w.nearest_distance_m:.2f} cm away" if not w.reachable else
                   "reachable, but this plan stops short (try method exact, or continuous)")
            out.append(f"waypoint {w.index + 1} misses by {100 * w.predicted_error_m:.2f} cm "
                       f"(tolerance {100 * tolerance_m:.2f} cm): {why}")
    return tuple(out)


def check_load_g(load_g) -> float:
    """A valid tip load, rounded to ``LOAD_STEP_G`` (a lab weighs its loads to 0.1 g; it also
    bounds how many tip tables the service ever solves and caches)."""
    try:
        load = float(load_g)
    except (TypeError, ValueError):
        raise PlanError("load_g", f"must be a number of grams, got {load_g!r}") from None
    if not (np.isfinite(load) and 0.0 <= load <= LOAD_MAX_G):
        raise PlanError("load_g", f"must be between 0 and {LOAD_MAX_G} g, got {load_g!r}")
    return round(round(load / LOAD_STEP_G) * LOAD_STEP_G, 6)


def check_waypoints(waypoints_m) -> np.ndarray:
    """(n, 3) finite targets in metres within reach of the base; PlanError naming the waypoint."""
    try:
        targets = np.asarray(waypoints_m, dtype=float)
    except (TypeError, ValueError):
        raise PlanError("waypoints", "must be a list of [x, y, z] positions in metres") from None
    if targets.ndim != 2 or targets.shape[1] != 3:
        raise PlanError("waypoints", f"must be a list of [x, y, z] positions in metres, got "
                                     f"an array of shape {targets.shape}")
    if not 1 <= len(targets) <= MAX_WAYPOINTS:
        raise PlanError("waypoints", f"must hold 1 to {MAX_WAYPOINTS} waypoints, got "
                                     f"{len(targets)}")
    for i, target in enumerate(targets):
        try:
            check_target_m(target, field=f"waypoints[{i}]")
        except ValueError as exc:
            field = f"waypoints[{i}]"
            raise PlanError(field, str(exc).removeprefix(field).lstrip(" :")) from None
    return targets

