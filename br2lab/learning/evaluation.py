"""The paper's evaluation protocol (§III.B), batched, against the exact limits of the lattice.

- ``rollout``: greedy rollouts of a policy on one load's (bend, rot1) lattice, many at once.
- ``greedy_lookahead`` and ``exact_rollouts``: the two baselines run on the same pairs.
- ``table_one``: Table I for one load: N source-target pairs drawn from that load's lattice
  (seeded, shared by every method), the policy (trained without load) rolled out greedily on
  the loaded lattice; counts by the plan's error (its closest point to the target, the stop
  rule below), success rate with a Wilson 95 % interval, mean transitions and their ratio to
  the exact optimum.
- ``waypoint_tables``: Tables II and III in simulation (the paper's four waypoints).
- ``trajectory_legs``: the legs behind Figs. 3 and 4.

The stop rule of a rollout (the same for the policy and the greedy baseline): a rollout ends
when the tip is within ``tol_m`` (1 cm, the MDP's success), when the best error has not improved
for ``patience`` steps, at ``max_steps``, or (for a policy trained with the paper's -100 rule and
no masking) when it picks an action that would leave [0, P_max]. The plan is the path up to
the closest point it visited: an open-loop planner knows the model's error at every point, so
it never ends on a worse point than one it has passed. ``docs/policy.md`` discusses the rule.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence

import numpy as np

from br2lab import paper
from br2lab.control.mdp import ACTION_STEPS, check_target_m, valid_actions
from br2lab.control.oracle import (
    min_actions,
    min_actions_within,
    nearest_reachable_from,
    shortest_path,
)
from br2lab.control.rollout import (
    DEFAULT_MAX_STEPS,
    Rollouts,
    check_sources,
    rollout,
    run_rollouts,
)
from br2lab.learning.env import sample_pairs
from br2lab.physics.workspace import REACH_TOL_M, Workspace

PAPER_WAYPOINTS_KPA = ((48.26, 55.15), (151.68, 0.0), (158.58, 103.42), (124.1, 124.1))
"""Table II: the four waypoints are the tips at these 0 g pressures (bend, rot1) in kPa."""

SMALLEST_STEP_ACTIONS = np.array([abs(db) + abs(dr) == 1 for db, dr in ACTION_STEPS])
"""The four actions of one lattice step (the 'fixed steps' of Fig. 4)."""


def greedy_lookahead(workspace: Workspace, sources, targets_m, max_steps: int | None = None, *,
                     tol_m: float = REACH_TOL_M) -> Rollouts:
    """Baseline: the valid action whose next tip (on this load's model) is nearest the target;
    stops at a local minimum (no action improves) or within ``tol_m``."""
    tips = workspace.tips_m[0]
    lattice = workspace.lattice

    def choose(ib, ir, target, allowed):
        nb = ib[:, None] + ACTION_STEPS[:, 0]
        nr = ir[:, None] + ACTION_STEPS[:, 1]
        valid = valid_actions(ib, ir, lattice) & allowed
        nb, nr = np.clip(nb, 0, lattice.shape[0] - 1), np.clip(nr, 0, lattice.shape[1] - 1)
        e = np.linalg.norm(tips[nb, nr] - target[:, None, :], axis=2)
        e = np.where(valid, e, np.inf)
        now = np.linalg.norm(tips[ib, ir] - target, axis=1)
        best = e.argmin(axis=1)
        return np.where(e[np.arange(len(ib)), best] < now, best, -1)

    return run_rollouts(choose, workspace, sources, targets_m,
                DEFAULT_MAX_STEPS if max_steps is None else max_steps, tol_m, 1, None,
                stop_on_invalid=False, stop_when_stuck=True)


def exact_rollouts(workspace: Workspace, sources, targets_m, *,
                   tol_m: float = REACH_TOL_M) -> Rollouts:
    """The exact planner (``br2lab.control.oracle.exact_plan``) for many pairs: a shortest
    action path to the lattice point nearest each target."""
    src = check_sources(workspace, sources)
    goal, distance = nearest_reachable_from(workspace, src, np.asarray(targets_m).reshape(-1, 3))
    paths = []
    for s, g in zip(src, goal):
        actions = shortest_path(s, g)
        moves = ACTION_STEPS[np.array(actions, dtype=np.int64)] if actions else np.zeros((0, 2),
                                                                                        np.int64)
        paths.append(np.concatenate([s[None], s + np.cumsum(moves, axis=0)]).astype(np.int64))
    steps = min_actions(src, goal)
    return Rollouts(paths=paths, steps=np.asarray(steps), final_error_m=np.asarray(distance),
                    reached=np.asarray(distance) <= tol_m, hit_limit=np.zeros(len(src), bool))


# -- Table I ------------------------------------------------------------------------------------


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """95 % Wilson score interval of a binomial proportion."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def draw_pairs(workspace: Workspace, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The fixed, seeded test set of one load: n (source, target) index pairs of its lattice."""
    rng = np.random.default_rng([int(seed), int(round(workspace.load_g * 1000))])
    return sample_pairs(rng, n, workspace.tips_m[0], REACH_TOL_M)


def summarise(r: Rollouts, optimal_steps: np.ndarray) -> dict:
    """Table I's figures for one method on one load."""
    e_cm = r.final_error_m * 100.0
    n = len(e_cm)
    le = int(np.sum(e_cm <= 1.5))
    ge = int(np.sum(e_cm >= 3.0))
    lo, hi = wilson_interval(le, n)
    mean_steps = float(np.mean(r.steps)) if n else 0.0
    mean_opt = float(np.mean(optimal_steps)) if n else 0.0
    return {"n": n, "le_1_5cm": le, "between_1_5_and_3cm": n - le - ge, "ge_3cm": ge,
            "success_rate": le / n if n else 0.0, "success_ci95": [lo, hi],
            "reached_1cm_rate": float(np.mean(r.reached)) if n else 0.0,
            "mean_error_cm": float(np.mean(e_cm)) if n else 0.0,
            "max_error_cm": float(np.max(e_cm)) if n else 0.0,
            "mean_steps": mean_steps, "mean_optimal_steps": mean_opt,
            "steps_ratio": mean_steps / mean_opt if mean_opt else float("nan"),
            "hit_limit": int(np.sum(r.hit_limit))}


def table_one(policy, workspace: Workspace, n: int = 10_000, seed: int = 0,
              baselines: bool = True) -> dict:
    """Table I for one load: the policy, and beside it the exact planner, the greedy
    one-step-lookahead baseline and the paper's row, on one shared seeded set of pairs."""
    start = time.perf_counter()
    sources, target_idx = draw_pairs(workspace, n, seed)
    targets = workspace.tips_m[0][target_idx[:, 0], target_idx[:, 1]]
    optimal = min_actions_within(workspace, sources, targets, REACH_TOL_M)
    row = summarise(rollout(policy, workspace, sources, targets), optimal)
    row["load_g"] = workspace.load_g
    row["seed"] = seed
    row["policy"] = policy.name
    if baselines:
        row["exact"] = summarise(exact_rollouts(workspace, sources, targets), optimal)
        row["greedy"] = summarise(greedy_lookahead(workspace, sources, targets), optimal)
    row["paper"] = paper.table_one_row(workspace.load_g)
    row["seconds"] = round(time.perf_counter() - start, 3)
    return row


def load_key(load_g: float) -> str:
    return f"{float(load_g):g}"


def evaluate(policy, workspaces: dict[float, Workspace], n: int = 10_000, seed: int = 0,
             baselines: bool = True, progress: Callable[[float, dict], None] | None = None
             ) -> dict[str, dict]:
    """Table I at every load: ``{"0": row, "6": row, ...}`` (``table_one`` rows)."""
    result = {}
    for load in sorted(workspaces):
        result[load_key(load)] = table_one(policy, workspaces[load], n, seed, baselines)
        if progress is not None:
            progress(load, result[load_key(load)])
    return result


# -- Tables II and III ------------------------------------------------------------------------


def paper_waypoints_m(workspace_0g: Workspace) -> np.ndarray:
    """(4, 3) the tips at the paper's 0 g pressures of Table II."""
    lattice = workspace_0g.lattice
    kpa = np.zeros((len(PAPER_WAYPOINTS_KPA), len(lattice.channels)))
    kpa[:, [lattice.channels.index(c) for c in lattice.sheet_channels(0)]] = PAPER_WAYPOINTS_KPA
    index, _ = lattice.indices(kpa)
    return workspace_0g.tip(index, 0)


def waypoint_tables(policy, model, workspaces: dict[float, Workspace],
                    waypoints_m: np.ndarray) -> dict[str, dict]:
    """Tables II and III in simulation: the waypoints planned per load by the service's own
    planner (``Planner.plan``, with this policy and with the exact planner), so ``evaluate``
    and a run's report are one computation.

    Per load and waypoint: the pressures (bend, rot1 kPa) its leg ends at, its error (cm), the
    moves taken, whether the waypoint is reachable on that load's lattice (a tip within 1 cm),
    the distance to the nearest reachable point (cm, Table III) and the exact planner's error
    and moves for comparison.
    """
    from br2lab.control.planner import Planner

    waypoints = check_target_m(waypoints_m, "waypoints_m").reshape(-1, 3)
    planner = Planner(model, policy.lattice, policies=(policy,),
                      workspaces=tuple(workspaces.values()))
    out = {}
    for load in sorted(workspaces):
        plans = [planner.plan(waypoints, load, method=method, policy=policy.name)
                 for method in ("policy", "exact")]
        legs = []
        for w, exact in zip(*(p.waypoints for p in plans)):
            moves = [s for p, wp in ((plans[0], w), (plans[1], exact))
                     for s in [sum(st.kind == "move" for st in
                                   p.steps[wp.first_step:wp.first_step + wp.n_steps])]]
            sheet = [planner.lattice.sheet_label(i)
                     for i in range(planner.lattice.n_sheets)].index(w.half)
            legs.append({"pressures_kpa": [round(w.pressures_kpa[c], 2)
                                           for c in planner.lattice.sheet_channels(sheet)],
                         "error_cm": round(w.predicted_error_m * 100, 3),
                         "steps": moves[0],
                         "exact_error_cm": round(exact.predicted_error_m * 100, 3),
                         "exact_steps": moves[1],
                         "reachable": w.reachable,
                         "closest_reachable_cm": round(w.nearest_distance_m * 100, 3)})
        out[load_key(load)] = {"waypoints": legs}
    return out


# -- Figs. 3 and 4 ------------------------------------------------------------------------------

FIG3_TRAJECTORIES = (
    ((1.0, 0.0), (1.0, 1.0), (0.0, 0.0), (0.52, 1.0), (1.0, 0.5)),
    ((0.6, 0.0), (0.6, 0.25), (0.6, 0.5), (0.6, 0.75), (0.6, 1.0)),
)
"""Two five-waypoint trajectories as fractions of each pressure range: extremal points (as the
paper's first), and a lateral sweep at constant bending (its second)."""


def fig3_waypoints(lattice) -> list[list[tuple[int, int]]]:
    """``FIG3_TRAJECTORIES`` as lattice indices (on the paper's lattice (50, 0), (50, 28), ...)."""
    scale = np.array([lattice.shape[0] - 1, lattice.shape[1] - 1])
    return [[tuple(int(v) for v in np.rint(np.array(f) * scale)) for f in traj]
            for traj in FIG3_TRAJECTORIES]


def trajectory_legs(policy, workspace: Workspace, waypoints: Sequence[tuple[int, int]],
                    start: tuple[int, int] = (0, 0)) -> list[dict]:
    """Legs from ``start`` through each waypoint (lattice indices of ``workspace``).

    Per leg: the policy's path and transitions with the 12 adaptive actions, the exact optimum
    with those actions (to within 1 cm), and the exact optimum with fixed smallest steps only
    (one lattice step per action: the fewest transitions any fixed-step controller needs).
    """
    tips = workspace.tips_m[0]
    ib, ir = np.arange(tips.shape[0])[:, None], np.arange(tips.shape[1])[None, :]
    legs = []
    current = np.array([start], dtype=np.int64)
    for wp in waypoints:
        target = tips[wp[0], wp[1]][None]
        adaptive = rollout(policy, workspace, current, target)
        optimal = int(min_actions_within(workspace, current, target, REACH_TOL_M)[0])
        near = np.linalg.norm(tips - target[0], axis=-1) <= REACH_TOL_M
        unit = np.abs(ib - current[0, 0]) + np.abs(ir - current[0, 1])
        legs.append({"waypoint": [int(v) for v in wp], "path": adaptive.paths[0].tolist(),
                     "steps": int(adaptive.steps[0]),
                     "error_cm": float(adaptive.final_error_m[0] * 100),
                     "optimal_steps": optimal,
                     "fixed_optimal_steps": int(unit[near].min())})
        current = adaptive.paths[0][-1][None].astype(np.int64)
    return legs
