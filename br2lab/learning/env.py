"""The paper's MDP (§II.B) over the pressure lattice of one tip load, as Gymnasium environments.

``BR2LatticeEnv`` is the single environment (its docstring is the specification);
``BR2LatticeVectorEnv`` is its batched NumPy twin for training and evaluation. Both call the same
kernels (``observe``, ``transition`` and ``valid_actions`` from ``br2lab.control.mdp``, which the
planner rolls policies out with, and ``step_reward``, ``sample_pairs`` here), so the physics of a
step is written once; ``tests/learning/test_env_spec.py`` still checks the two step by step.

Only the paper's half workspace (bend, rot1), whose tips have y <= 0, is an environment. A target
with y > 0 belongs to the (bend, rot2) half: ``to_rot1_half`` mirrors it (y -> -y) and the same
policy's pressures are then applied to rot2 (the rod model is mirror symmetric, ``docs/model.md``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from br2lab.control.mdp import (
    N_ACTIONS,
    OBS_DELTA_BOUND_M,
    MDPSpec,
    check_target_m,
    observe,
    observe_at,
    transition,
    valid_actions,
)
from br2lab.physics.workspace import Lattice, Workspace

DEFAULT_MAX_EPISODE_STEPS = 100
"""Step limit of the registered environment (``max_episode_steps``): five times the longest
shortest path of the paper's lattice (20 actions from (0, 0) to (50, 28))."""


def step_reward(error_prev_m, error_next_m, i_bend_next, i_rot_next, valid, lattice: Lattice,
                spec: MDPSpec):
    """Eq. (1): (reward, terminated, reached) for a batch of transitions.

    reached takes precedence over the shaped reward; an invalid action under the 'terminate' rule
    gets -limit_penalty and ends the episode.
    """
    error_prev_m, error_next_m = np.asarray(error_prev_m), np.asarray(error_next_m)
    margin = spec.boundary_margin_steps
    near_limit = ((np.asarray(i_bend_next) >= lattice.shape[0] - 1 - margin)
                  | (np.asarray(i_rot_next) >= lattice.shape[1] - 1 - margin))
    zeta = np.where(near_limit, -spec.boundary_penalty, 0.0)
    shaped = (-spec.step_cost + (error_prev_m - spec.shaping_gamma * error_next_m)
              / spec.error_unit_m + zeta)
    reached = error_next_m <= spec.target_tol_m
    if spec.limit_rule == "terminate":
        reached = reached & valid
        failed = ~np.asarray(valid)
    else:
        failed = np.zeros_like(reached)
    reward = np.where(failed, -spec.limit_penalty, np.where(reached, spec.success_reward, shaped))
    return reward, reached | failed, reached


def sample_pairs(rng: np.random.Generator, n: int, tips_m: np.ndarray, tol_m: float,
                 max_tries: int = 100) -> tuple[np.ndarray, np.ndarray]:
    """n (source, target) lattice index pairs, uniform, with the source farther than tol_m from
    the target's tip (a pair that starts reached is no episode). Returns two (n, 2) int arrays."""
    nb, nr = tips_m.shape[:2]
    sources = np.empty((n, 2), dtype=np.int64)
    targets = np.empty((n, 2), dtype=np.int64)
    todo = np.arange(n)
    for _ in range(max_tries):
        flat = rng.integers(0, nb * nr, size=(todo.size, 2))
        s = np.stack(np.divmod(flat[:, 0], nr), axis=1)
        t = np.stack(np.divmod(flat[:, 1], nr), axis=1)
        sources[todo], targets[todo] = s, t
        far = np.linalg.norm(tips_m[s[:, 0], s[:, 1]] - tips_m[t[:, 0], t[:, 1]], axis=1) > tol_m
        todo = todo[~far]
        if todo.size == 0:
            return sources, targets
    raise RuntimeError(f"could not draw pairs farther apart than {tol_m} m in {max_tries} tries")


def _check_index(index, lattice: Lattice, field: str) -> tuple[int, int]:
    try:
        i_bend, i_rot = (int(v) for v in index)
    except (TypeError, ValueError):
        raise ValueError(f"{field} must be a pair of lattice indices (i_bend, i_rot), "
                         f"got {index!r}") from None
    if not (0 <= i_bend < lattice.shape[0] and 0 <= i_rot < lattice.shape[1]):
        raise ValueError(f"{field} = ({i_bend}, {i_rot}) is outside the lattice "
                         f"[0, {lattice.shape[0] - 1}] x [0, {lattice.shape[1] - 1}]")
    return i_bend, i_rot


def _check_workspace(workspace: Workspace) -> Workspace:
    if not isinstance(workspace, Workspace):
        raise TypeError(f"workspace must be a Workspace (the tip table of the model in use), "
                        f"got {type(workspace).__name__}")
    return workspace


def _check_pool(workspaces) -> tuple[Workspace, ...]:
    """One workspace, or a pool of them on one lattice (a family's arms and loads)."""
    pool = (workspaces,) if isinstance(workspaces, Workspace) else tuple(workspaces)
    if not pool:
        raise ValueError("workspace: the pool of tip tables is empty")
    for ws in pool:
        _check_workspace(ws)
        if ws.lattice.hash() != pool[0].lattice.hash():
            raise ValueError("workspace: the pool's tip tables are on different lattices")
    return pool


def _observation_space(spec: MDPSpec) -> spaces.Box:
    bound = OBS_DELTA_BOUND_M / spec.delta_unit_m
    low = np.array([-bound] * 3 + [0.0, 0.0], dtype=np.float32)
    high = np.array([bound] * 3 + [1.0, 1.0], dtype=np.float32)
    return spaces.Box(low, high, dtype=np.float32)


class BR2LatticeEnv(gym.Env[np.ndarray, np.int64]):
    """
    ## Description

    The BR² soft arm's tip is moved between two points of its half workspace (bend, rot1) by
    stepping the two pressures along the paper's lattice (Satheeshbabu et al., ICRA 2019,
    §II.B). The tip of every lattice point at one tip load comes from the rod model's
    ``Workspace`` table, so a step is a table lookup. Episodes go from a source lattice point to
    a target: a lattice tip, or any point in space (possibly unreachable).

    ## Action Space

    ``Discrete(12)``: one actuator moves by ±1, ±2 or ±4 lattice steps.

    | Num | Action   | Paper's lattice (kPa) |   | Num | Action  | Paper's lattice (kPa) |
    |-----|----------|-----------------------|---|-----|---------|-----------------------|
    | 0   | bend −4  | −13.79                |   | 6   | rot −4  | −27.57                |
    | 1   | bend −2  | −6.89                 |   | 7   | rot −2  | −13.79                |
    | 2   | bend −1  | −3.45                 |   | 8   | rot −1  | −6.89                 |
    | 3   | bend +1  | +3.45                 |   | 9   | rot +1  | +6.89                 |
    | 4   | bend +2  | +6.89                 |   | 10  | rot +2  | +13.79                |
    | 5   | bend +4  | +13.79                |   | 11  | rot +4  | +27.57                |

    ``ACTION_STEPS`` holds (d_bend, d_rot) per action. ``info["action_mask"]`` (int8, 12) marks
    the actions that keep both pressures in [0, P_max]; it can be passed to
    ``action_space.sample(mask=...)``.

    ## Observation Space

    ``Box(5,)`` float32:

    | Num | Observation                            | Min   | Max  |
    |-----|----------------------------------------|-------|------|
    | 0   | (tip x − target x) / ``delta_unit_m``  | −1/u  | 1/u  |
    | 1   | (tip y − target y) / ``delta_unit_m``  | −1/u  | 1/u  |
    | 2   | (tip z − target z) / ``delta_unit_m``  | −1/u  | 1/u  |
    | 3   | bend pressure / bend limit             | 0     | 1    |
    | 4   | rot1 pressure / rot limit              | 0     | 1    |

    With ``observation="quantised"`` (the paper) components 0–2 are rounded to a grid of
    ``state_grid_m`` (0.01 m) centred on the target; with ``"continuous"`` they are exact. They
    are then divided by ``delta_unit_m`` (u, in m): 1.0 (the default) observes metres, 0.01
    observes centimetres, i.e. whole grid cells of the quantised state (the ``paper`` preset:
    the paper "discretizes [the workspace] into a 3D grid with a resolution of 0.01 m" and gives
    no unit for the state, so we feed the grid index, whose steps are of the order of the
    pressure inputs' range; in metres one cell is an input change of 0.01). Targets must lie
    within 0.65 m of the base, so the ±1 m (±1/u) bounds are never reached.

    ## Rewards

    Eq. (1) of the paper, with errors err = |tip − target| measured in ``error_unit_m`` (cm):

    - ``−limit_penalty`` (−100) if the action would leave [0, P_max] under
      ``limit_rule="terminate"`` (the pressures are not changed);
    - ``+success_reward`` (+100) if the new error is ≤ ``target_tol_m`` (1 cm);
    - otherwise ``−step_cost + err_prev − shaping_gamma · err_curr + ζ`` (−2 + Δerr + ζ), where
      ``ζ = −boundary_penalty`` (−1) when the new pressures are within ``boundary_margin_steps``
      (1) lattice steps of either upper limit, the workspace boundary where tip load warps the
      workspace most, and 0 elsewhere.

    Under ``limit_rule="mask"`` an invalid action is not a failure: it leaves the pressures as
    they are and earns the shaped reward of a step that did not move (−2 + ζ). Agents that use
    the mask never take it.

    ## Starting State

    Without options, a source and a target lattice point drawn uniformly from the lattice (with
    ``self.np_random``), the source's tip farther than ``target_tol_m`` from the target's.
    ``reset(options=...)`` can fix them: ``{"source": (i_bend, i_rot)}`` and either
    ``{"target": (i_bend, i_rot)}`` (a lattice tip) or ``{"target_m": (x, y, z)}`` (any point).
    A fixed pair may start within the tolerance (``info["reached"]`` is then True at reset).

    ## Episode End

    Termination:

    1. the tip is within ``target_tol_m`` of the target (success);
    2. under ``limit_rule="terminate"``, the action would have left [0, P_max] (failure).

    Truncation: the step limit, ``max_episode_steps`` (100) of the registration
    (``gym.make("BR2Lattice-v0")`` wraps the env in ``TimeLimit``). The environment itself never
    truncates, so a learner can bootstrap through the time limit (Pardo et al. 2018).

    ## Arguments

    | Argument      | Default         | Meaning                                                    |
    |---------------|-----------------|------------------------------------------------------------|
    | ``workspace`` | (required)      | the tip table of the model in use at one load              |
    | ``spec``      | ``MDPSpec()``   | observation, limit rule, reward constants (see above)      |

    >>> import gymnasium as gym, br2lab.learning.env
    >>> from br2lab.physics.modelfile import load_model
    >>> from br2lab.physics.workspace import load_workspace
    >>> env = gym.make("BR2Lattice-v0", workspace=load_workspace(load_model().model, 6.0))

    ## Info

    ``error_m`` (distance tip–target), ``reached``, ``action_mask``, ``index`` (i_bend, i_rot),
    ``pressures_kpa`` (bend, rot1), ``target_m``.

    ## Vectorized environment

    ``BR2LatticeVectorEnv(num_envs, ...)``: the same MDP on NumPy arrays, same-step autoreset,
    its own ``max_episode_steps``.

    ## Version History

    - v0: the paper's MDP with a continuous or quantised state, the −100 rule or action masking;
      the tip−target unit ``delta_unit_m`` (default metres, unchanged observations). The
      workspace is a required argument: the model in use is the caller's, never a default.
    """

    metadata = {"render_modes": []}

    def __init__(self, workspace: Workspace, *, spec: MDPSpec | None = None,
                 render_mode: str | None = None):
        if render_mode is not None:
            raise ValueError(f"render_mode: this environment does not render, got {render_mode!r}")
        self.workspace = _check_workspace(workspace)
        self.lattice = self.workspace.lattice
        self.tips_m = self.workspace.tips_m[0]
        self.spec_mdp = spec or MDPSpec()
        self.action_space = spaces.Discrete(N_ACTIONS)
        self.observation_space = _observation_space(self.spec_mdp)
        self.render_mode = None
        self._index: tuple[int, int] | None = None
        self._target_m: np.ndarray | None = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = dict(options or {})
        source, target, target_m = (options.pop(k, None) for k in ("source", "target", "target_m"))
        if options:
            raise ValueError(f"options: unknown key(s) {sorted(options)}; "
                             "expected 'source', 'target' or 'target_m'")
        if target is not None and target_m is not None:
            raise ValueError("options: give 'target' (lattice indices) or 'target_m', not both")
        drawn_s, drawn_t = sample_pairs(self.np_random, 1, self.tips_m, self.spec_mdp.target_tol_m)
        self._index = (_check_index(source, self.lattice, "options['source']")
                       if source is not None else tuple(int(v) for v in drawn_s[0]))
        if target_m is not None:
            self._target_m = check_target_m(target_m, "options['target_m']").copy()
        else:
            t = (_check_index(target, self.lattice, "options['target']") if target is not None
                 else tuple(drawn_t[0]))
            self._target_m = self.tips_m[t].copy()
        return self._obs(), self._info(self._error())

    def step(self, action):
        if self._index is None:
            raise RuntimeError("call reset() before step()")
        if not self.action_space.contains(action):
            raise ValueError(f"action must be an integer in [0, {N_ACTIONS - 1}], got {action!r}")
        error_prev = self._error()
        nb, nr, valid = transition(self._index[0], self._index[1], int(action), self.lattice)
        self._index = (int(nb), int(nr))
        error = self._error()
        reward, terminated, _ = step_reward(error_prev, error, nb, nr, valid, self.lattice,
                                            self.spec_mdp)
        return self._obs(), float(reward), bool(terminated), False, self._info(error)

    def _error(self) -> float:
        return float(np.linalg.norm(self.tips_m[self._index] - self._target_m))

    def _obs(self) -> np.ndarray:
        return observe(self.tips_m, self._index[0], self._index[1], self._target_m,
                       self.lattice, self.spec_mdp)

    def _info(self, error: float) -> dict[str, Any]:
        i_bend, i_rot = self._index
        return {"error_m": error, "reached": error <= self.spec_mdp.target_tol_m,
                "action_mask": valid_actions(i_bend, i_rot, self.lattice).astype(np.int8),
                "index": np.array(self._index, dtype=np.int64),
                "pressures_kpa": np.array([i_bend * self.lattice.axes[0].step_kpa,
                                           i_rot * self.lattice.axes[1].step_kpa]),
                "target_m": self._target_m.copy()}


class BR2LatticeVectorEnv(VectorEnv):
    """``num_envs`` copies of ``BR2LatticeEnv`` stepped together on NumPy arrays.

    Same MDP, same kernels. Differences from wrapping single envs: its own step limit
    (``max_episode_steps``, truncation), and same-step autoreset (``metadata["autoreset_mode"]``):
    an episode that ends is replaced by a freshly drawn pair within the same ``step``; the
    observation it ended on is in ``info["final_obs"]`` (rows where ``info["_final_obs"]``),
    ``info["next_index"]`` is the lattice point each action reached, before any reset, and the
    other info keys describe the returned (post-reset) observation.
    With ``autoreset=False`` ended episodes stay where they are until ``reset`` with
    ``options={"reset_mask": mask}`` (evaluation uses that).

    Reset options are batched: ``source`` (n, 2), ``target`` (n, 2) or ``target_m`` (n, 3), where
    n is the number of True rows of ``reset_mask`` (all envs when it is absent).

    ``workspace`` may be a pool of tip tables on one lattice (training over a family of arms and
    loads, ``br2lab.learning.family``): every episode is on one of them, drawn uniformly at its
    reset (``table``, per row). One table draws nothing more: the episodes are those it drew
    before pools existed.
    """

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, num_envs: int, workspace: Workspace | Sequence[Workspace], *,
                 spec: MDPSpec | None = None,
                 max_episode_steps: int = DEFAULT_MAX_EPISODE_STEPS, autoreset: bool = True):
        if int(num_envs) != num_envs or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        if int(max_episode_steps) != max_episode_steps or max_episode_steps < 1:
            raise ValueError(f"max_episode_steps must be a positive integer, "
                             f"got {max_episode_steps!r}")
        self.num_envs = int(num_envs)
        self.max_episode_steps = int(max_episode_steps)
        self.autoreset = autoreset
        if not autoreset:
            self.metadata = {**self.metadata, "autoreset_mode": AutoresetMode.DISABLED}
        pool = _check_pool(workspace)
        self.workspace = pool[0]
        self.lattice = self.workspace.lattice
        self.tips_m = self.workspace.tips_m[0]
        self.pool_tips_m = np.stack([ws.tips_m[0] for ws in pool])
        """(tables, *lattice.shape, 3): each table's (bend, rot1) sheet."""
        self.table = np.zeros(self.num_envs, dtype=np.int64)
        self.spec_mdp = spec or MDPSpec()
        self.single_action_space = spaces.Discrete(N_ACTIONS)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.single_observation_space = _observation_space(self.spec_mdp)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.render_mode = None
        self.i_bend = np.zeros(self.num_envs, dtype=np.int64)
        self.i_rot = np.zeros(self.num_envs, dtype=np.int64)
        self.target_m = np.zeros((self.num_envs, 3))
        self.steps = np.zeros(self.num_envs, dtype=np.int64)
        self.done = np.zeros(self.num_envs, dtype=bool)
        self._started = False

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        mask = np.ones(self.num_envs, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
        if mask.shape != (self.num_envs,):
            raise ValueError(f"options['reset_mask'] must have shape ({self.num_envs},)")
        self._reset_rows(np.flatnonzero(mask), options)
        self._started = True
        return self._obs(), self._info(self._error())

    def _reset_rows(self, rows: np.ndarray, options: dict[str, Any]) -> None:
        source, target, target_m = (options.pop(k, None) for k in ("source", "target", "target_m"))
        if options:
            raise ValueError(f"options: unknown key(s) {sorted(options)}; "
                             "expected 'source', 'target', 'target_m' or 'reset_mask'")
        if target is not None and target_m is not None:
            raise ValueError("options: give 'target' (lattice indices) or 'target_m', not both")
        tables = len(self.pool_tips_m)
        if tables == 1:
            drawn_s, drawn_t = sample_pairs(self.np_random, rows.size, self.tips_m,
                                            self.spec_mdp.target_tol_m)
        else:
            self.table[rows] = self.np_random.integers(0, tables, size=rows.size)
            drawn_s = np.empty((rows.size, 2), dtype=np.int64)
            drawn_t = np.empty((rows.size, 2), dtype=np.int64)
            for table in np.unique(self.table[rows]):
                on = self.table[rows] == table
                drawn_s[on], drawn_t[on] = sample_pairs(self.np_random, int(on.sum()),
                                                        self.pool_tips_m[table],
                                                        self.spec_mdp.target_tol_m)
        if source is not None:
            drawn_s = self._check_indices(source, rows.size, "options['source']")
        if target is not None:
            drawn_t = self._check_indices(target, rows.size, "options['target']")
        self.i_bend[rows], self.i_rot[rows] = drawn_s[:, 0], drawn_s[:, 1]
        if target_m is not None:
            target_m = check_target_m(target_m, "options['target_m']")
            self.target_m[rows] = np.broadcast_to(target_m, (rows.size, 3))
        else:
            tables = self.table[rows]
            self.target_m[rows] = self.pool_tips_m[tables, drawn_t[:, 0], drawn_t[:, 1]]
        self.steps[rows] = 0
        self.done[rows] = False

    def _check_indices(self, index, n: int, field: str) -> np.ndarray:
        index = np.broadcast_to(np.asarray(index, dtype=np.int64), (n, 2))
        bad = ((index[:, 0] < 0) | (index[:, 0] >= self.lattice.shape[0])
               | (index[:, 1] < 0) | (index[:, 1] >= self.lattice.shape[1]))
        if bad.any():
            raise ValueError(f"{field} has indices outside the lattice "
                             f"[0, {self.lattice.shape[0] - 1}] x "
                             f"[0, {self.lattice.shape[1] - 1}]")
        return index

    def step(self, actions):
        if not self._started:
            raise RuntimeError("call reset() before step()")
        actions = np.asarray(actions)
        if actions.shape != (self.num_envs,) or not np.all((actions >= 0) & (actions < N_ACTIONS)):
            raise ValueError(f"actions must be {self.num_envs} integers in [0, {N_ACTIONS - 1}]")
        live = ~self.done
        error_prev = self._error()
        nb, nr, valid = transition(self.i_bend, self.i_rot, actions.astype(np.int64), self.lattice)
        self.i_bend = np.where(live, nb, self.i_bend)
        self.i_rot = np.where(live, nr, self.i_rot)
        error = self._error()
        reward, terminated, _ = step_reward(error_prev, error, self.i_bend, self.i_rot, valid,
                                            self.lattice, self.spec_mdp)
        self.steps += live
        truncated = live & ~terminated & (self.steps >= self.max_episode_steps)
        terminated = live & terminated
        reward = np.where(live, reward, 0.0)
        ended = terminated | truncated
        extra = {"next_index": np.stack([self.i_bend, self.i_rot], axis=1)}
        if self.autoreset and ended.any():
            extra.update(final_obs=self._obs(), _final_obs=ended, final_error_m=error,
                         final_target_m=self.target_m.copy())
            self._reset_rows(np.flatnonzero(ended), {})
            error = self._error()
        else:
            self.done |= ended
        info = {**self._info(error), **extra}
        return self._obs(), reward.astype(np.float64), terminated, truncated, info

    def _tips(self) -> np.ndarray:
        return self.pool_tips_m[self.table, self.i_bend, self.i_rot]

    def _error(self) -> np.ndarray:
        return np.linalg.norm(self._tips() - self.target_m, axis=1)

    def _obs(self) -> np.ndarray:
        return observe_at(self._tips(), self.i_bend, self.i_rot, self.target_m, self.lattice,
                          self.spec_mdp)

    def _info(self, error: np.ndarray) -> dict[str, Any]:
        return {"error_m": error, "reached": error <= self.spec_mdp.target_tol_m,
                "action_mask": valid_actions(self.i_bend, self.i_rot, self.lattice).astype(np.int8),
                "index": np.stack([self.i_bend, self.i_rot], axis=1),
                "target_m": self.target_m.copy()}


gym.register(id="BR2Lattice-v0", entry_point="br2lab.learning.env:BR2LatticeEnv",
             vector_entry_point="br2lab.learning.env:BR2LatticeVectorEnv",
             max_episode_steps=DEFAULT_MAX_EPISODE_STEPS)
