"""The exact limits a policy is measured against on the pressure lattice.

Each of the 12 actions moves one actuator by 1, 2 or 4 lattice steps, so the minimum number of
actions between two lattice points separates into the two axes and has a closed form per axis:

    f(d) = d // 4 + (0, 1, 1, 2)[d % 4]          (d = |index difference|)

(a remainder of 3 is +2 +1, monotone, so the lattice bounds never bind; ``tests/policy`` checks
the formula against breadth-first search over the bounded action graph).

On top of it:

- ``nearest_reachable``: the lattice point whose tip is nearest any target and its distance, the
  floor of every open-loop controller on this lattice;
- ``min_actions_within``: the fewest actions from a source to any lattice point within a
  tolerance of the target (the optimum a policy that stops at 1 cm is compared with);
- ``exact_plan``: the exact planner, a shortest action path to the nearest reachable point
  (among equally near points, the one fewest actions away).

Everything works on the policy's (bend, rot1) half (``Workspace.tips_m[0]``); mirror targets
with ``br2lab.control.mdp.to_rot1_half`` first.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from br2lab.control.mdp import ACTION_STEPS, check_target_m
from br2lab.physics.workspace import Lattice, Workspace

_REMAINDER_COST = np.array([0, 1, 1, 2])


def axis_min_actions(d) -> np.ndarray:
    """Fewest strides of 1, 2 or 4 (either sign) that cover ``d`` lattice steps on one axis."""
    d = np.abs(np.asarray(d, dtype=np.int64))
    return d // 4 + _REMAINDER_COST[d % 4]


def min_actions(source, target) -> np.ndarray:
    """Closed-form minimum number of actions between lattice points ``(..., 2)`` (i_bend, i_rot)."""
    source, target = np.asarray(source), np.asarray(target)
    return (axis_min_actions(target[..., 0] - source[..., 0])
            + axis_min_actions(target[..., 1] - source[..., 1]))


def bfs_min_actions(lattice: Lattice | tuple[int, int], source: tuple[int, int]) -> np.ndarray:
    """(bend_count, rot_count) action distances from ``source`` by breadth-first search.

    The reference the closed form is tested against: it knows nothing but the 12 actions and
    the bounds [0, count - 1] of each axis.
    """
    shape = lattice.shape if isinstance(lattice, Lattice) else tuple(lattice)
    distance = np.full(shape, -1, dtype=np.int64)
    distance[source] = 0
    queue = deque([tuple(source)])
    while queue:
        b, r = queue.popleft()
        for db, dr in ACTION_STEPS:
            nb, nr = b + db, r + dr
            if 0 <= nb < shape[0] and 0 <= nr < shape[1] and distance[nb, nr] < 0:
                distance[nb, nr] = distance[b, r] + 1
                queue.append((nb, nr))
    return distance


def axis_path(d: int) -> list[int]:
    """A shortest list of signed strides covering ``d`` steps on one axis, longest first."""
    sign = 1 if d >= 0 else -1
    d = abs(int(d))
    strides = [4] * (d // 4) + {0: [], 1: [1], 2: [2], 3: [2, 1]}[d % 4]
    return [sign * s for s in strides]


def shortest_path(source, target) -> list[int]:
    """Action indices of a shortest path between two lattice points: bend strides, then rot.

    Every partial sum is between source and target, so no step leaves the lattice.
    """
    (sb, sr), (tb, tr) = (tuple(int(v) for v in p) for p in (source, target))
    lookup = {(int(db), int(dr)): a for a, (db, dr) in enumerate(ACTION_STEPS)}
    return ([lookup[(s, 0)] for s in axis_path(tb - sb)]
            + [lookup[(0, s)] for s in axis_path(tr - sr)])


def nearest_reachable(workspace: Workspace, target_m) -> tuple[np.ndarray, np.ndarray]:
    """Nearest (bend, rot1) lattice point of each target and its distance (m).

    Returns ((..., 2) indices (i_bend, i_rot), (...) distances). Half 0 only: mirror first.
    """
    return workspace.nearest_on_sheet(check_target_m(target_m), sheet=0)


def nearest_reachable_from(workspace: Workspace, source, target_m,
                           tie_m: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
    """Like ``nearest_reachable``, but among lattice points whose tips are equally near (within
    ``tie_m``; e.g. every point at zero bending has the same tip) the one fewest actions from
    each source. ``source`` (n, 2), ``target_m`` (n, 3); returns ((n, 2), (n,))."""
    source = np.asarray(source, dtype=np.int64).reshape(-1, 2)
    target = check_target_m(target_m).reshape(-1, 3)
    tips = workspace.tips_m[0]
    lattice = workspace.lattice
    fb = axis_min_actions(np.arange(lattice.shape[0]))
    fr = axis_min_actions(np.arange(lattice.shape[1]))
    ib, ir = np.arange(lattice.shape[0]), np.arange(lattice.shape[1])
    index = np.empty((source.shape[0], 2), dtype=np.int64)
    distance = np.empty(source.shape[0])
    for start in range(0, source.shape[0], 2048):
        s, t = source[start:start + 2048], target[start:start + 2048]
        d = np.sqrt(np.sum((tips[None] - t[:, None, None]) ** 2, axis=-1))
        dmin = d.min(axis=(1, 2))
        cost = (fb[np.abs(ib[None, :] - s[:, :1])][:, :, None]
                + fr[np.abs(ir[None, :] - s[:, 1:])][:, None, :])
        cost = np.where(d <= dmin[:, None, None] + tie_m, cost, np.iinfo(np.int64).max)
        flat = cost.reshape(len(s), -1).argmin(axis=1)
        index[start:start + 2048] = np.stack(np.divmod(flat, lattice.shape[1]), axis=1)
        distance[start:start + 2048] = dmin
    return index, distance


def within_mask(workspace: Workspace, target_m, tol_m: float) -> np.ndarray:
    """(n, bend_count, rot_count) bool: lattice tips within ``tol_m`` of each of n targets."""
    target = check_target_m(target_m).reshape(-1, 3)
    tips = workspace.tips_m[0]
    out = np.empty((target.shape[0], *tips.shape[:2]), dtype=bool)
    for start in range(0, target.shape[0], 2048):  # bounded memory for large batches
        chunk = target[start:start + 2048]
        d2 = np.sum((tips[None] - chunk[:, None, None]) ** 2, axis=-1)
        out[start:start + 2048] = d2 <= tol_m ** 2
    return out


def min_actions_within(workspace: Workspace, source, target_m, tol_m: float = 0.01) -> np.ndarray:
    """Fewest actions from each source to any lattice point whose tip is within ``tol_m`` of its
    target; where no tip is that close, the actions to the nearest reachable point instead.

    This is the optimum of a policy that stops at ``tol_m`` (the ``mean_optimal_steps`` of the
    evaluation). ``source`` (n, 2), ``target_m`` (n, 3); returns (n,) ints.
    """
    source = np.asarray(source, dtype=np.int64).reshape(-1, 2)
    target = check_target_m(target_m).reshape(-1, 3)
    lattice = workspace.lattice
    fb = axis_min_actions(np.arange(lattice.shape[0]))
    fr = axis_min_actions(np.arange(lattice.shape[1]))
    ib, ir = np.arange(lattice.shape[0]), np.arange(lattice.shape[1])
    big = np.iinfo(np.int64).max // 4
    result = np.empty(source.shape[0], dtype=np.int64)
    for start in range(0, source.shape[0], 2048):
        s, t = source[start:start + 2048], target[start:start + 2048]
        cost = (fb[np.abs(ib[None, :] - s[:, :1])][:, :, None]
                + fr[np.abs(ir[None, :] - s[:, 1:])][:, None, :])
        best = np.where(within_mask(workspace, t, tol_m), cost, big).min(axis=(1, 2))
        nearest, _ = nearest_reachable(workspace, t)
        result[start:start + 2048] = np.where(best < big, best, min_actions(s, nearest))
    return result


@dataclass(frozen=True)
class Plan:
    """An open-loop plan on the (bend, rot1) lattice: the actions and every point they visit."""

    actions: np.ndarray
    """(T,) action indices (``br2lab.control.mdp.ACTION_STEPS``)."""
    indices: np.ndarray
    """(T + 1, 2) lattice points (i_bend, i_rot), source first."""
    tips_m: np.ndarray
    """(T + 1, 3) their tips at the workspace's load."""
    error_m: float
    """Distance from the last tip to the target."""
    reachable: bool
    """Whether a lattice tip lies within the tolerance of the target."""


def exact_plan(workspace: Workspace, source, target_m, tol_m: float = 0.01) -> Plan:
    """The exact planner: a shortest action path to the lattice point nearest the target (the
    fewest actions away among equally near points, e.g. all points of zero bending)."""
    lattice = workspace.lattice
    source = tuple(int(v) for v in source)
    if not (0 <= source[0] < lattice.shape[0] and 0 <= source[1] < lattice.shape[1]):
        raise ValueError(f"source = {source} is outside the lattice "
                         f"[0, {lattice.shape[0] - 1}] x [0, {lattice.shape[1] - 1}]")
    goal, distance = nearest_reachable_from(workspace, [source], np.reshape(target_m, (1, 3)))
    goal, distance = goal[0], distance[0]
    actions = np.array(shortest_path(source, goal), dtype=np.int64)
    indices = np.concatenate([[source], source + np.cumsum(ACTION_STEPS[actions], axis=0)]
                             ) if actions.size else np.array([source])
    indices = indices.astype(np.int64)
    tips = workspace.tips_m[0][indices[:, 0], indices[:, 1]]
    return Plan(actions=actions, indices=indices, tips_m=tips, error_m=float(distance),
                reachable=bool(distance <= tol_m))
