"""Greedy rollouts of a policy on one load's (bend, rot1) lattice, many at once.

The planner rolls one waypoint out at a time; evaluation (``br2lab.learning.evaluation``) rolls
out ten thousand, and runs its baselines through the same loop (``run_rollouts``), so every
method stops by the same rule.

The stop rule: a rollout ends when the tip is within ``tol_m`` (1 cm, the MDP's success), when
the best error has not improved for ``patience`` steps, at ``max_steps``, or (for a policy
trained with the paper's -100 rule and no masking) when it picks an action that would leave
[0, P_max]. The plan is the path up to the closest point it visited: an open-loop planner knows
the model's error at every point, so it never ends on a worse point than one it has passed.
``docs/policy.md`` discusses the rule.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from br2lab.control.mdp import N_ACTIONS, check_target_m, transition, valid_actions
from br2lab.control.policy import Policy, PolicyMismatchError
from br2lab.physics.workspace import REACH_TOL_M, Workspace

DEFAULT_MAX_STEPS = 100
"""Five times the longest shortest path of the paper's lattice (20 actions)."""

DEFAULT_PATIENCE = 8
"""Steps without a new best error after which a rollout stops."""


@dataclass
class Rollouts:
    """Greedy rollouts of N source-target pairs on one lattice."""

    paths: list[np.ndarray]
    """Per rollout, the (k + 1, 2) lattice indices (i_bend, i_rot) visited, source first."""
    steps: np.ndarray
    """(N,) transitions taken (k)."""
    final_error_m: np.ndarray
    """(N,) distance from the last tip of the path to the target."""
    reached: np.ndarray
    """(N,) bool: final error <= 1 cm."""
    hit_limit: np.ndarray
    """(N,) bool: the rollout ended by choosing an action past a pressure limit."""

    @property
    def final_index(self) -> np.ndarray:
        return np.array([p[-1] for p in self.paths], dtype=np.int64).reshape(-1, 2)


Chooser = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], np.ndarray]
"""(i_bend, i_rot, target_m, allowed (n, 12)) -> actions (n,) for the active rollouts."""


def check_sources(workspace: Workspace, sources) -> np.ndarray:
    src = np.asarray(sources)
    if src.ndim != 2 or src.shape[1] != 2 or not np.issubdtype(src.dtype, np.integer):
        raise ValueError(f"sources must be (N, 2) integer lattice indices, got {src.shape}")
    lat = workspace.lattice
    if np.any((src[:, 0] < 0) | (src[:, 0] >= lat.shape[0]) | (src[:, 1] < 0)
              | (src[:, 1] >= lat.shape[1])):
        raise ValueError(f"sources: indices outside the lattice [0, {lat.shape[0] - 1}] x "
                         f"[0, {lat.shape[1] - 1}]")
    return src.astype(np.int64)


def run_rollouts(choose: Chooser, workspace: Workspace, sources, targets_m, max_steps: int,
         tol_m: float, patience: int, allowed: np.ndarray | None, stop_on_invalid: bool,
         stop_when_stuck: bool = False) -> Rollouts:
    src = check_sources(workspace, sources)
    target = check_target_m(targets_m, "targets_m").reshape(-1, 3)
    if target.shape[0] != src.shape[0]:
        raise ValueError(f"targets_m has {target.shape[0]} rows, sources {src.shape[0]}")
    if int(max_steps) != max_steps or max_steps < 0:
        raise ValueError(f"max_steps must be a non-negative integer, got {max_steps!r}")
    tips = workspace.tips_m[0]
    lattice = workspace.lattice
    n = src.shape[0]
    ib, ir = src[:, 0].copy(), src[:, 1].copy()
    err = np.linalg.norm(tips[ib, ir] - target, axis=1)
    best_err, best_t = err.copy(), np.zeros(n, dtype=np.int64)
    hit = np.zeros(n, dtype=bool)
    active = err > tol_m
    hist_b, hist_r = [ib.copy()], [ir.copy()]
    allowed = np.ones(N_ACTIONS, dtype=bool) if allowed is None else np.asarray(allowed, bool)
    for t in range(1, int(max_steps) + 1):
        rows = np.flatnonzero(active)
        if rows.size == 0:
            break
        ok_mask = np.broadcast_to(allowed, (rows.size, N_ACTIONS))
        actions = choose(ib[rows], ir[rows], target[rows], ok_mask)
        nb, nr, valid = transition(ib[rows], ir[rows], actions, lattice)
        if stop_on_invalid:
            hit[rows[~valid]] = True
            active[rows[~valid]] = False
        if stop_when_stuck:
            stuck = np.asarray(actions) < 0
            active[rows[stuck]] = False
            valid = valid & ~stuck
        ib[rows] = np.where(valid, nb, ib[rows])
        ir[rows] = np.where(valid, nr, ir[rows])
        e = np.linalg.norm(tips[ib[rows], ir[rows]] - target[rows], axis=1)
        better = valid & (e < best_err[rows])
        best_err[rows[better]] = e[better]
        best_t[rows[better]] = t
        active[rows[e <= tol_m]] = False
        active[rows[t - best_t[rows] >= patience]] = False
        hist_b.append(ib.copy())
        hist_r.append(ir.copy())
    hb, hr = np.stack(hist_b, axis=1), np.stack(hist_r, axis=1)
    paths = [np.stack([hb[i, :k + 1], hr[i, :k + 1]], axis=1) for i, k in enumerate(best_t)]
    return Rollouts(paths=paths, steps=best_t, final_error_m=best_err,
                    reached=best_err <= tol_m, hit_limit=hit)


def rollout(policy: Policy, workspace: Workspace, sources, targets_m,
            max_steps: int | None = None, *, tol_m: float = REACH_TOL_M,
            patience: int = DEFAULT_PATIENCE, allowed_actions: np.ndarray | None = None,
            mask_invalid: bool | None = None) -> Rollouts:
    """Batched greedy rollouts of ``policy`` on the (bend, rot1) half of ``workspace``.

    ``sources`` (N, 2) lattice indices (i_bend, i_rot); ``targets_m`` (N, 3) any points in metres
    (mirror targets with y > 0 first: ``br2lab.control.mdp.to_rot1_half``). See the module docstring
    for the stop rule. ``allowed_actions`` (12,) bool restricts the actions (Fig. 4's fixed smallest
    steps). ``mask_invalid`` (default: as the policy was trained) masks actions past the pressure
    limits; without it a policy that picks one stops there (the -100 rule). A policy trained on
    another lattice than ``workspace``'s is refused (``PolicyMismatchError``) unless it was loaded
    with ``force``.
    """
    if mask_invalid is None:
        mask_invalid = policy.mask_invalid
    lattice = workspace.lattice
    trained = policy.lattice
    if trained != lattice and not policy.forced:
        raise PolicyMismatchError(
            f"policy {policy.name!r} was trained on lattice {trained.hash()}, "
            f"the workspace is on lattice {lattice.hash()}: its actions are steps of another "
            "lattice (load it with force=True to run it anyway)")

    def choose(ib, ir, target, allowed):
        obs = policy.observe(workspace.tips_m[0], ib, ir, target)
        mask = allowed & valid_actions(ib, ir, lattice) if mask_invalid else allowed
        if mask_invalid:
            mask = np.where(mask.any(axis=1, keepdims=True), mask, allowed)
        return policy.greedy_actions(obs, None if mask.all() else mask)

    return run_rollouts(choose, workspace, sources, targets_m,
                DEFAULT_MAX_STEPS if max_steps is None else max_steps, tol_m, patience,
                allowed_actions, stop_on_invalid=not mask_invalid)
