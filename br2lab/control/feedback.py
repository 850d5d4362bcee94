"""Closed loop on the measured tip: correct each waypoint until the digitizer says it is there.

``Feedback`` runs a plan's open-loop steps to a waypoint, measures the tip, and while it misses
by more than ``tolerance_m`` corrects with continuous pressures (off the lattice, always within
every limit), measuring after each, up to ``max_corrections``; then it goes on to the next
waypoint. Two ways to correct:

- ``newton`` (the default): a Gauss-Newton step with the model's Jacobian of the tip in the
  pressures of the waypoint's channels (every channel of no exclusive group, and of each group
  the member the plan chose: the BR²'s bend and one rotating FREE), refined from each
  measurement by Broyden's update, so a model that is off still converges. Hysteresis is
  compensated twice over: every correction holds its FREEs from below (a FREE to be lowered,
  or last moved down, is first taken below the new value by an unmeasured ``approach``
  setpoint and brought up), and the step is solved in the pressures the FREEs hold, the
  command minus the model's play from below, plus it from above (a fitted model knows its
  play; the nominal one has none and the update absorbs what the arm has).
- ``policy``: the paper's future work, the Q-network driven by the measured tip instead of the
  model's table: each correction is one lattice action chosen from the measured error. Its
  accuracy is the lattice's (a few millimetres): it reaches 1 cm where the model misses, not a
  millimetre.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from br2lab.control.controllers import Measurement, OpenLoop, Setpoint
from br2lab.control.mdp import ACTION_STEPS, transition, valid_actions
from br2lab.control.planner import PressurePlan
from br2lab.control.policy import QPolicy
from br2lab.physics.model import RodModel
from br2lab.physics.workspace import Workspace

APPROACH_KPA = 15.0
"""How far below its new value a FREE is taken before a correction brings it up: wider than
any play, so the correction holds from below."""

MAX_STEP_KPA = 40.0
"""Largest change of one pressure in one Newton correction at first: the trust region halves
after a correction that made things worse (the next one starts again from the best point) and
grows back after one that helped; the model is only a guide far from where it was measured."""

METHODS = ("newton", "policy")


@dataclass(frozen=True)
class FeedbackSpec:
    """What ``POST /runs {feedback: ...}`` sets."""

    tolerance_m: float = 0.002
    max_corrections: int = 3
    method: str = "newton"

    def __post_init__(self) -> None:
        if not (isinstance(self.tolerance_m, (int, float)) and 1e-4 <= self.tolerance_m <= 0.05):
            raise ValueError(f"tolerance_m must be in [0.0001, 0.05] m, got {self.tolerance_m!r}")
        if isinstance(self.max_corrections, bool) or not isinstance(self.max_corrections, int) \
                or not 0 <= self.max_corrections <= 20:
            raise ValueError(f"max_corrections must be an integer from 0 to 20, got "
                             f"{self.max_corrections!r}")
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {', '.join(METHODS)}, got {self.method!r}")


class Feedback:
    """The plan's open-loop steps, then corrections on the measured tip at every waypoint."""

    kind = "feedback"

    def __init__(self, plan: PressurePlan, model: RodModel, spec: FeedbackSpec | None = None, *,
                 limits_kpa: dict[str, float] | None = None, policy: QPolicy | None = None,
                 workspace: Workspace | None = None):
        self.spec = spec or FeedbackSpec()
        if self.spec.method == "policy" and (policy is None or workspace is None):
            raise ValueError("method 'policy' needs the policy and the plan's workspace")
        self.plan, self.model = plan, model
        arm = model.arm
        self.channels = arm.channel_names
        self.limits = {**arm.mapping(arm.limits_kpa), **(limits_kpa or {})}
        self.plays = arm.mapping(arm.plays_kpa)
        self.policy, self.workspace = policy, workspace
        self._open = OpenLoop(plan, model.arm)
        self._last_plan_step = {w.index: w.last_step for w in plan.waypoints}

    def settings(self) -> dict[str, Any]:
        return {"tolerance_m": self.spec.tolerance_m,
                "max_corrections": self.spec.max_corrections, "method": self.spec.method}

    def first(self) -> Setpoint | None:
        self._pending: list[Setpoint] = []
        self._waypoint: dict[str, Any] | None = None
        self._last = dict.fromkeys(self.channels, 0.0)
        self._rising = dict.fromkeys(self.channels, True)       # from vented: from below
        return self._track(self._open.first())

    def next(self, done: Setpoint, measurement: Measurement | None) -> Setpoint | None:
        return self._track(self._next(done, measurement))

    def _track(self, setpoint: Setpoint | None) -> Setpoint | None:
        """Remember which side each FREE was last approached from (the play's side)."""
        if setpoint is not None:
            for k, v in setpoint.kpa.items():
                if v != self._last[k]:
                    self._rising[k] = v > self._last[k] or v == 0.0
                self._last[k] = v
        return setpoint

    def _held(self, kpa: dict[str, float], active: tuple[str, ...]) -> np.ndarray:
        """The pressures the ``active`` channels hold after the command ``kpa``: minus the
        model's play when approached from below, plus it from above."""
        return np.array([kpa[k] - self.plays[k] if self._rising[k] else kpa[k] + self.plays[k]
                         if kpa[k] > 0 else 0.0 for k in active])

    def _next(self, done: Setpoint, measurement: Measurement | None) -> Setpoint | None:
        if self._pending:                                    # an approach before a correction
            return self._pending.pop(0)
        if done.kind == "approach" and done.plan_step is None:
            raise RuntimeError("a correction's approach setpoint was not followed by it")
        w = done.waypoint
        at_waypoint = done.kind == "correction" or done.plan_step == self._last_plan_step[w]
        if not at_waypoint:
            return self._open.next(done, measurement)
        if measurement is None:
            raise RuntimeError("feedback needs a digitizer: the rig has none (or it was not "
                               "read at the waypoint)")
        if not np.all(np.isfinite(measurement.tip_m)):
            raise RuntimeError(f"the digitizer's tip {measurement.tip_m} at step "
                               f"{measurement.step} is not finite: no correction is made of it")
        state = self._waypoint_state(w, done, measurement)
        error = float(np.linalg.norm(state["tip"] - state["target"]))
        state["errors_m"].append(error)
        if error <= self.spec.tolerance_m or state["corrections"] >= self.spec.max_corrections:
            return self._leave(done)
        state["corrections"] += 1
        steps = (self._newton(state, done) if self.spec.method == "newton"
                 else self._policy_step(state, done))
        if not steps:                                        # nothing left to correct with
            return self._leave(done)
        self._pending = steps[1:]
        return steps[0]

    # -- bookkeeping ---------------------------------------------------------------------------

    def _waypoint_state(self, w: int, done: Setpoint, m: Measurement) -> dict[str, Any]:
        tip = np.asarray(m.tip_m, dtype=float)
        if self._waypoint is None or self._waypoint["index"] != w:
            wp = self.plan.waypoints[w]
            active = self._active(wp)
            self._waypoint = {"index": w, "target": np.asarray(wp.target_m), "active": active,
                              "corrections": 0, "errors_m": [], "jacobian": None,
                              "previous": None, "best": None, "radius": MAX_STEP_KPA,
                              "sheet": self._sheet(wp)}
            self._waypoint["lattice"] = self._lattice_index(done.kpa, self._waypoint["sheet"])
        state = self._waypoint
        held = self._held(done.kpa, state["active"])
        if state["previous"] is not None and state["jacobian"] is not None:
            du = held - state["previous"][0]
            dy = tip - state["previous"][1]
            if np.dot(du, du) > 1e-12:                       # Broyden's good update
                j = state["jacobian"]
                state["jacobian"] = j + np.outer(dy - j @ du, du) / np.dot(du, du)
        state["tip"] = tip
        state["previous"] = (held, tip)
        error = float(np.linalg.norm(tip - state["target"]))
        if state["best"] is None or error < state["best"][2]:
            if state["best"] is not None:
                state["radius"] = min(MAX_STEP_KPA, 1.5 * state["radius"])
            state["best"] = (held, tip, error)
        else:
            state["radius"] /= 2.0
        return state

    def _active(self, wp) -> tuple[str, ...]:
        """The channels corrections at a waypoint move, in channel order: every channel of no
        exclusive group, and of each group the member the plan chose (named in the waypoint's
        ``half``, else the one it pressurises, else the first); the others stay vented."""
        named = set(wp.half.split("+"))
        idle: set[str] = set()
        for group in self.model.arm.exclusive:
            chosen = ([c for c in group if c in named]
                      or [c for c in group if wp.pressures_kpa.get(c, 0.0) > 0] or [group[0]])
            idle |= set(group) - {chosen[0]}
        return tuple(c for c in self.channels if c not in idle)

    def _leave(self, done: Setpoint) -> Setpoint | None:
        """On to the next waypoint's open-loop steps (from the pressures we are at)."""
        return self._open.setpoint(self._last_plan_step[done.waypoint] + 1)

    def _kpa(self, u: np.ndarray, active: tuple[str, ...]) -> dict[str, float]:
        """Every channel's setpoint: the active ones at ``u``, the others vented."""
        values = dict(zip(active, (float(v) for v in u)))
        return {c: values.get(c, 0.0) for c in self.channels}

    # -- Newton --------------------------------------------------------------------------------

    def _model_jacobian(self, held: np.ndarray, active: tuple[str, ...]) -> np.ndarray:
        """d tip / d (active pressures) of the model at the held pressures, central
        differences in one batch."""
        h = 1.0
        top = np.array([self.limits[k] for k in active])
        lo, hi = np.maximum(held - h, 0.0), np.minimum(held + h, top)
        arm = self.model.arm
        columns = [arm.index(k) for k in active]
        kpa = np.zeros((2 * len(active), len(self.channels)))
        kpa[:, columns] = held
        for j, column in enumerate(columns):
            kpa[2 * j, column], kpa[2 * j + 1, column] = lo[j], hi[j]
        tips = self.model.tip_positions(kpa, self.plan.load_g)
        width = np.maximum(hi - lo, 1e-9)
        return np.stack([(tips[2 * j + 1] - tips[2 * j]) / width[j]
                         for j in range(len(active))], axis=1)

    def _newton(self, state: dict[str, Any], done: Setpoint) -> list[Setpoint]:
        """A step in the held pressures, commanded so it is held from below: command = the
        held pressure plus the model's play, each FREE approached from under it."""
        active, w = state["active"], state["index"]
        held, tip, _ = state["best"]                         # from the best point so far
        if state["jacobian"] is None:
            state["jacobian"] = self._model_jacobian(np.maximum(held, 0.0), active)
        dh, *_ = np.linalg.lstsq(state["jacobian"], state["target"] - tip, rcond=None)
        dh = dh * min(1.0, state["radius"] / max(float(np.abs(dh).max()), 1e-12))
        play = np.array([self.plays[k] for k in active])
        top = np.array([self.limits[k] for k in active])
        command = np.clip(np.round(held + dh + play, 3), 0.0, top)
        current = np.array([done.kpa[k] for k in active])
        if np.allclose(command, current, atol=1e-3):
            return []                       # at a limit, or no step the model can suggest
        correction = Setpoint(kpa=self._kpa(command, active), waypoint=w, kind="correction",
                              measure=True)
        lower = [command[i] < current[i] or not self._rising[k] for i, k in enumerate(active)]
        if not any(lower):
            return [correction]
        below = np.array([max(command[i] - APPROACH_KPA, 0.0) if lower[i] else
                          min(command[i], current[i]) for i in range(len(active))])
        return [Setpoint(kpa=self._kpa(np.round(below, 3), active), waypoint=w,
                         kind="approach"), correction]

    # -- the Q-network on the measured tip -----------------------------------------------------

    def _sheet(self, wp) -> int:
        """The lattice sheet a waypoint was planned on (the policy method's), 0 without one."""
        if self.workspace is None:
            return 0
        lat = self.workspace.lattice
        labels = [lat.sheet_label(s) for s in range(lat.n_sheets)]
        return labels.index(wp.half) if wp.half in labels else 0

    def _lattice_index(self, kpa: dict[str, float], sheet: int) -> tuple[int, ...]:
        """The lattice point nearest a setpoint on ``sheet`` (the policy method's state)."""
        if self.workspace is None:
            return (0, 0)
        lat = self.workspace.lattice
        return tuple(int(round(kpa[c] / axis.step_kpa))
                     for c, axis in zip(lat.sheet_channels(sheet), lat.axes))

    def _policy_step(self, state: dict[str, Any], done: Setpoint) -> list[Setpoint]:
        """One greedy action of the Q-network, observing the measured tip minus the target (on
        the policy's sheet: a target of a mirrored sheet is mirrored, as the planner does)."""
        lat, sheet = self.workspace.lattice, state["sheet"]
        ib, ir = state["lattice"]
        target, tip = state["target"].copy(), state["tip"].copy()
        if sheet and lat.mirror is not None:
            axis = 1 if lat.mirror.plane == "xz" else 0
            target[axis], tip[axis] = -target[axis], -tip[axis]
        table = self.workspace.tips_m[0].copy()
        table[ib, ir] = tip                  # observe the measured tip, not the model's
        obs = self.policy.observe(table, np.array([ib]), np.array([ir]), target[None])
        mask = valid_actions(np.array([ib]), np.array([ir]), lat)
        # and within this rig's limits, which may be below the lattice's (the arm's)
        first, second = lat.sheet_channels(sheet)
        mask &= ((ib + ACTION_STEPS[:, 0]) * lat.axes[0].step_kpa <= self.limits[first] + 1e-9) \
            & ((ir + ACTION_STEPS[:, 1]) * lat.axes[1].step_kpa <= self.limits[second] + 1e-9)
        if not mask.any():
            return []
        action = self.policy.greedy_actions(obs, mask)
        nb, nr, valid = transition(np.array([ib]), np.array([ir]), action, lat)
        if not valid[0]:
            return []
        state["lattice"] = (int(nb[0]), int(nr[0]))
        kpa = lat.pressures(np.stack([nb, nr], axis=-1), sheet)[0]
        return [Setpoint(kpa=self.model.arm.mapping(kpa), waypoint=state["index"],
                         kind="correction", measure=True)]
