"""Pressures for targets without a lattice: multi-start least squares on the batched model.

A lattice over six channels is far too large for the exact planner or a tabular MDP, so an arm
without one (or any arm, asked for ``method = "continuous"``) is planned here. For each target
the nearest tips of the arm's sampled workspace (``SampledWorkspace``: a Sobol sample of
feasible pressures per choice of one channel in every exclusive group) give ``STARTS`` starting
pressures; each start keeps its choice (the other members of its groups stay at 0) and is
refined by bounded Gauss-Newton on the model, every start of every target in one batch per
iteration: a forward-difference Jacobian first, then Broyden's rank-one updates (one model
solve per start per iteration); a target's starts stop once one of them lands within
``TIP_TOL_M``. The start whose tip lands nearest wins.

What the solution holds is the pressure the FREEs feel after their play; each channel's upper
bound is its limit less its play, so the command (the held pressure plus the play, reached
from below) never crosses a limit. ``Planner`` turns solutions into steps: venting the old
member of a group before its new one rises, an approach step below the command on an arm with
play, and predictions along the whole path.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from br2lab.physics.arm import Arm
from br2lab.physics.model import RodModel
from br2lab.physics.workspace import SampledWorkspace

STARTS = 3
"""Starting points per target (the nearest samples of distinct exclusivity choices first)."""
ITERATIONS = 12
"""Gauss-Newton iterations at most (a start stops early once its step is below ``STEP_TOL_KPA``
or a start of its target lands within ``TIP_TOL_M``)."""
FD_STEP_KPA = 0.5
STEP_TOL_KPA = 1e-3
TIP_TOL_M = 2e-6
DAMPING = 1e-9
"""Levenberg damping of the normal equations, in m²/kPa² (keeps a flat direction finite)."""


@dataclass(frozen=True)
class Solution:
    """The pressures held at one target, the model's tip there, and the choice they keep."""

    kpa: np.ndarray
    """(C,) held pressures (after play), within [0, limit - play]."""
    tip_m: np.ndarray
    error_m: float
    active: np.ndarray
    """(C,) bool: the channels this solution may raise (its exclusivity choice)."""


def choice_mask(arm: Arm, kpa: np.ndarray) -> np.ndarray:
    """(N, C) bool: the channels a start may raise: every channel of no group, and per group
    its member that is on (the first member when the whole group is vented)."""
    kpa = np.atleast_2d(kpa)
    mask = np.ones(kpa.shape, dtype=bool)
    for group in arm.exclusive:
        columns = [arm.index(c) for c in group]
        on = kpa[:, columns] > 0
        chosen = np.where(on.any(axis=1), np.argmax(on, axis=1), 0)
        for j, column in enumerate(columns):
            mask[:, column] = chosen == j
    return mask


def _starts(arm: Arm, sampled: SampledWorkspace, targets: np.ndarray, starts: int):
    """(T, S, C) starting pressures and masks: the nearest samples of each target, keeping
    at most one per exclusivity choice while others are as near (so a target near a group's
    boundary is tried on both sides)."""
    k = min(len(sampled.kpa), max(starts * 8, starts))
    if sampled._tree is None:
        sampled.nearest(targets[:1])                     # builds the tree
    _, index = sampled._tree.query(targets, k=k)
    index = np.atleast_2d(index)
    chosen = np.empty((len(targets), starts), dtype=np.int64)
    for t, row in enumerate(index):
        masks = choice_mask(arm, sampled.kpa[row])
        keys = [m.tobytes() for m in masks]
        picked = [i for n, i in enumerate(row) if keys[n] not in keys[:n]][:starts]
        picked += [i for i in row if i not in picked][:starts - len(picked)]
        chosen[t] = picked
    kpa = sampled.kpa[chosen]
    return kpa, choice_mask(arm, kpa.reshape(-1, kpa.shape[-1])).reshape(kpa.shape), chosen


def solve_targets(model: RodModel, targets, load_g: float, sampled: SampledWorkspace,
                  starts: int = STARTS, iterations: int = ITERATIONS,
                  moments_nm: np.ndarray | None = None) -> list[Solution]:
    """The held pressures whose model tip is nearest each target (T, 3), within every limit
    (less the play) and exclusive group. ``moments_nm`` (M, 2): the samples' base moments
    (``sample_moments``), so that even the first solve of each start is a warm one."""
    arm = model.arm
    targets = np.asarray(targets, dtype=float).reshape(-1, 3)
    n_channels = len(arm.channel_names)
    top = np.maximum(arm.limits_kpa - arm.plays_kpa, 0.0)
    u, mask, chosen = _starts(arm, sampled, targets, starts)     # (T, S, C)
    u = u.reshape(-1, n_channels)
    mask = mask.reshape(-1, n_channels)
    goal = np.repeat(targets, starts, axis=0)                     # (T*S, 3)
    u = np.clip(u, 0.0, top) * mask
    n = len(u)

    def tips(points, guess=None):
        """Tips and base moments: a solve from the moments of a pose nearby (``guess``) takes a
        few Newton iterations instead of a continuation from the straight arm."""
        solution = model.solve(points, load_g, guess_nm=guess)
        return solution.tip_m, solution.base_moment_nm

    # the forward-difference Jacobian at the starts, in one batch (a step down at the top)
    sign = np.where(u + FD_STEP_KPA <= top, 1.0, -1.0)            # (n, C)
    start_of, channel_of = np.nonzero(mask)                     # only the channels it may raise
    probes = u[start_of].copy()
    probes[np.arange(len(probes)), channel_of] += sign[start_of, channel_of] * FD_STEP_KPA
    tip, moments = tips(u, None if moments_nm is None else moments_nm[chosen.ravel()])
    probe_tips, _ = tips(probes, moments[start_of])
    jac = np.zeros((n, 3, n_channels))
    jac[start_of, :, channel_of] = (probe_tips - tip[start_of]) / (
        sign[start_of, channel_of] * FD_STEP_KPA)[:, None]
    live = np.ones(n, dtype=bool)
    for _ in range(iterations):
        residual = tip - goal
        landed = np.linalg.norm(residual, axis=1) <= TIP_TOL_M
        live &= ~np.repeat(landed.reshape(-1, starts).any(axis=1), starts)  # its target's done
        if not live.any():
            break
        idx = np.flatnonzero(live)
        step = np.zeros((len(idx), n_channels))
        for row, i in enumerate(idx):
            cols = np.flatnonzero(mask[i])
            j = jac[i][:, cols]
            step[row, cols] = np.linalg.solve(j.T @ j + DAMPING * np.eye(len(cols)),
                                              -j.T @ residual[i])
        new = np.clip(u[idx] + step, 0.0, top[None, :]) * mask[idx]
        moved = new - u[idx]
        new_tip, new_moments = tips(new, moments[idx])
        better = np.linalg.norm(new_tip - goal[idx], axis=1) < \
            np.linalg.norm(residual[idx], axis=1)
        for row, i in enumerate(idx):                             # Broyden's update
            du = moved[row]
            norm = du @ du
            if norm > 0:
                jac[i] += np.outer(new_tip[row] - tip[i] - jac[i] @ du, du) / norm
                jac[i] *= mask[i][None, :]
            if better[row]:
                u[i], tip[i], moments[i] = new[row], new_tip[row], new_moments[row]
            if norm ** 0.5 < STEP_TOL_KPA or not better[row]:
                live[i] = live[i] and better[row] and norm ** 0.5 >= STEP_TOL_KPA
    errors = np.linalg.norm(tip - goal, axis=1).reshape(-1, starts)
    best = np.argmin(errors, axis=1)
    out = []
    for t, s in enumerate(best):
        i = t * starts + s
        out.append(Solution(kpa=u[i].copy(), tip_m=tip[i].copy(), error_m=float(errors[t, s]),
                            active=mask[i].copy()))
    return out


def sample_moments(model: RodModel, sampled: SampledWorkspace) -> np.ndarray:
    """(M, 2) the base moments of the sampled workspace's poses (one batch, once per load: the
    cached tips do not keep them), the warm starts of ``solve_targets``."""
    return model.solve(sampled.kpa, sampled.load_g).base_moment_nm
