"""DQN on the paper's MDP: Algorithms 1 and 2 (the ``paper`` preset) and an ``improved`` preset.

One readable training loop, ``train(config, workspace)``, importable so the tests call it;
every hyperparameter lives in ``DQNConfig``; ``PRESETS`` holds the two named configurations.
``docs/policy.md`` lists every deviation from the paper and the ablation behind each choice of
the improved preset.

The loop, top to bottom (CleanRL's ``dqn.py`` shape, with a batched environment):

1. seed everything (``br2lab.learning.seeding``) and build ``num_envs`` copies of the environment
   (``BR2LatticeVectorEnv``, same-step autoreset; ``num_envs = 1`` is Algorithm 1 exactly);
2. act ε-greedily (ε per finished episode, linear from ``epsilon_start`` to ``epsilon_end``);
   with ``mask_invalid`` both the greedy argmax and the random draw use only the actions that
   keep the pressures within [0, P_max];
3. store the transition in the replay memory, folded into ``n_step`` returns; a truncated
   episode (step limit) is bootstrapped, a terminated one is not (Pardo et al. 2018);
4. every ``train_every`` vector steps, ``gradient_steps`` minibatch updates towards
   ``r + γ^n max_a' Q(s', a')`` (Algorithm 2), where Q(s', ·) is the online network (the paper:
   no target network) or a target network copied every ``target_update_every`` updates, with
   Double DQN's argmax from the online network when ``double``; MSE or Huber loss, optional
   gradient-norm clipping;
5. checkpoint every ``checkpoint_every`` episodes: networks, optimiser, replay memory, the
   pending n-step transitions, the environments' state and every RNG, so ``train(...,
   resume=path)`` continues bit for bit.

Determinism: CPU, ``torch.use_deterministic_algorithms(True)``, a fixed thread count (part of
the config), and one NumPy generator per role seeded from ``seed``.
"""

from __future__ import annotations

import copy
import dataclasses
import io
import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from br2lab.control.mdp import N_ACTIONS, OBS_DIM, MDPSpec, valid_actions
from br2lab.control.policy import ACTIVATIONS, QNetwork, greedy
from br2lab.errors import FieldError
from br2lab.learning.env import BR2LatticeVectorEnv
from br2lab.learning.seeding import SEED_MAX, rng_state, seed_everything, set_rng_state
from br2lab.physics.model import LOAD_MAX_G
from br2lab.physics.workspace import Workspace

CHECKPOINT_VERSION = 1

MAX_LAYERS, MAX_WIDTH = 8, 2048
"""The network: 8 layers of 2 048 are 29 M weights, 350 MB with Adam's moments (the presets:
3 x 512 and 3 x 128)."""

BOUNDS: dict[str, tuple[float | str, float | str]] = {
    "seed": (0, SEED_MAX),
    "episodes": (1, 10_000_000),            # the improved preset's 20 000 take a minute
    "num_envs": (1, 1024),                  # rows of one batch; the improved's 64 fill a core
    "max_episode_steps": (1, 10_000),       # a lattice path is at most about 80 actions
    "delta_unit_m": (1e-4, 1.0),            # metres, down to a tenth of a millimetre
    "boundary_penalty": (0.0, 1000.0),      # of the order of the rewards (100)
    "shaping_gamma": (0.0, 1.0),
    "learning_rate": (1e-7, 1.0),           # Adam diverges above 1; learns nothing below 1e-7
    "max_grad_norm": (1e-6, 1e6),
    "gamma": (1e-3, 1.0),
    "reward_scale": (1e-6, 1e6),
    "batch_size": (1, 65_536),
    "buffer_size": ("batch_size", 2_000_000),   # 68 bytes a transition: 136 MB at most
    "learning_starts": ("batch_size", "buffer_size"),   # more than it holds: never learns
    "train_every": (1, 10_000),
    "gradient_steps": (1, 1_000),
    "target_update_every": (0, 10_000_000),
    "n_step": (1, 100),
    "epsilon_start": (0.0, 1.0),
    "epsilon_end": (0.0, 1.0),
    "epsilon_decay_fraction": (0.0, 1.0),
    "threads": (1, 256),                    # more than the cores only slows torch
    "checkpoint_every": (0, 10_000_000),
    "arms": (0, 1024),                      # a tip table each: 1 024 are a few minutes
    "load_low_g": (0.0, LOAD_MAX_G),
    "load_high_g": ("load_low_g", LOAD_MAX_G),
}
"""Each number's range, inclusive; a bound may be another field's value. Wide around what
training can use: they refuse what would exhaust the machine or mean nothing."""


def _shown(value) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def _check_field(config, name: str, kind: str) -> None:
    """``FieldError`` unless ``config.name`` is a ``kind`` (its annotation) within ``BOUNDS``."""
    value = getattr(config, name)
    if kind == "str":
        if not isinstance(value, str):
            raise FieldError(name, f"= {_shown(value)} must be a string")
        return
    if kind == "bool":
        if not isinstance(value, bool):
            raise FieldError(name, f"= {_shown(value)} must be true or false")
        return
    if kind == "tuple[int, ...]":                      # hidden: the network's widths
        if not (isinstance(value, tuple) and 1 <= len(value) <= MAX_LAYERS and all(
                isinstance(h, int) and not isinstance(h, bool) and 1 <= h <= MAX_WIDTH
                for h in value)):
            raise FieldError(name, f"= {_shown(value)} must be 1 to {MAX_LAYERS} layers of "
                                   f"integer widths in [1, {MAX_WIDTH}]")
        return
    if value is None and kind.endswith("| None"):
        return
    low, high = (getattr(config, b) if isinstance(b, str) else b for b in BOUNDS[name])
    shown_range = "[" + ", ".join(f"{b} ({getattr(config, b)})" if isinstance(b, str)
                                  else str(b) if isinstance(b, int) else f"{b:g}"
                                  for b in BOUNDS[name]) + "]"
    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
            raise FieldError(name, f"= {_shown(value)} must be an integer in {shown_range}")
    elif isinstance(value, bool) or not isinstance(value, (int, float)) or \
            not math.isfinite(value) or not low <= value <= high:
        raise FieldError(name, f"= {_shown(value)} must be a finite number in {shown_range}")


@dataclass(frozen=True)
class DQNConfig:
    """Every hyperparameter of a training run. Defaults are the paper's (§III.A) where it gives
    them; where it is silent the choice is ours and ``docs/policy.md`` says so."""

    preset: str = "paper"
    """Name of the preset this config came from (recorded in the card)."""
    seed: int = 0
    episodes: int = 5000
    """Training episodes (the paper: 5 000). Counted as they finish, over all envs."""
    num_envs: int = 1
    """Environments stepped together. 1 is Algorithm 1; more collect faster (not in the paper)."""
    max_episode_steps: int = 100
    """Step limit (the paper's iter_max, value not given). Truncation, not termination."""

    # -- the MDP (br2lab.control.mdp.MDPSpec) --
    observation: str = "quantised"
    """'quantised' (the paper's 1 cm state grid) or 'continuous'."""
    delta_unit_m: float = 1.0
    """Unit of the observed tip - target (``MDPSpec.delta_unit_m``): 1.0 metres, 0.01 grid cells
    (the ``paper`` preset). 1.0 is the default so that cards written before the field existed
    mean what they meant."""
    limit_rule: str = "terminate"
    """'terminate' (the paper's -100 rule) or 'mask' (invalid actions masked, no -100)."""
    boundary_penalty: float = 1.0
    """|zeta| of eq. (1) (value not given in the paper)."""
    shaping_gamma: float | None = 1.0
    """gamma in err_prev - gamma * err_curr; None uses ``gamma`` (exact potential shaping)."""

    # -- the network --
    hidden: tuple[int, ...] = (512, 512, 512)
    activation: str = "tanh"
    normalise_inputs: bool = False
    """Scale tip - target by 1/0.1 m (whatever ``delta_unit_m``) and pressures to [-1, 1] inside
    the network."""

    # -- learning --
    learning_rate: float = 2e-3
    loss: str = "mse"
    """'mse' (the paper) or 'huber'."""
    max_grad_norm: float | None = None
    gamma: float = 0.95
    """Discount (not given in the paper)."""
    reward_scale: float = 1.0
    """Rewards are multiplied by this before learning (the policy is unchanged by it)."""
    batch_size: int = 64
    buffer_size: int = 50_000
    learning_starts: int = 64
    """Transitions in memory before the first update (Algorithm 1: iter > size(memory))."""
    train_every: int = 1
    """Vector steps between updates."""
    gradient_steps: int = 1
    target_update_every: int = 0
    """Updates between hard copies to a target network; 0 = no target network (the paper)."""
    double: bool = False
    n_step: int = 1
    mask_invalid: bool = False
    """Mask invalid actions in the argmax, the random draw and the bootstrap max."""

    # -- exploration --
    epsilon_start: float = 0.1
    epsilon_end: float = 0.1
    epsilon_decay_fraction: float = 0.0
    """Fraction of the episodes over which epsilon decays linearly."""

    # -- the arms (br2lab.learning.family) --
    arms: int = 0
    """Arms of the model's family in the training pool (the model and random arms around it),
    every episode on one of them; 0: the model alone at 0 g, as the paper. The card of a policy
    trained with arms says it is valid for the family (``br2lab.control.policy.check_family``)."""
    load_low_g: float = 0.0
    load_high_g: float = 0.0
    """Each pool arm's tip load is drawn from U(load_low_g, load_high_g): the card's load
    range."""

    # -- bookkeeping --
    threads: int = 1
    """torch threads (part of the seed: CPU results are reproducible for a fixed count)."""
    checkpoint_every: int = 0
    """Episodes between checkpoints (0: only at the end)."""

    def __post_init__(self) -> None:
        """Every field of its type (a bool is never a number) and within ``BOUNDS``: a config
        is checked here, so ``br2lab train``, a sweep's variants and a trial read back from
        JSON are held to the same ranges. A ``FieldError`` names the field."""
        for f in dataclasses.fields(self):
            _check_field(self, f.name, f.type)
        self.mdp_spec()  # validates observation and limit_rule
        checks = {
            "activation": self.activation in ACTIVATIONS, "loss": self.loss in ("mse", "huber"),
        }
        for name, ok in checks.items():
            if not ok:
                raise FieldError(name, f"invalid value {getattr(self, name)!r}")
        if self.double and self.target_update_every == 0:
            raise FieldError("double", "needs a target network (target_update_every > 0)")
        if self.mask_invalid and self.limit_rule != "mask":
            raise FieldError("mask_invalid", "needs limit_rule='mask'")
        if self.arms == 0 and self.load_high_g > 0:
            raise FieldError("load_high_g", "needs arms > 0 (the model alone trains at 0 g)")

    def mdp_spec(self) -> MDPSpec:
        return MDPSpec(observation=self.observation, delta_unit_m=self.delta_unit_m,
                       limit_rule=self.limit_rule,
                       boundary_penalty=self.boundary_penalty,
                       shaping_gamma=self.gamma if self.shaping_gamma is None
                       else self.shaping_gamma)

    def to_dict(self) -> dict:
        data = dataclasses.asdict(self)
        data["hidden"] = list(self.hidden)
        return data

    @classmethod
    def from_dict(cls, data: dict) -> DQNConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"DQNConfig: unknown field(s) {sorted(unknown)}")
        data = dict(data)
        if isinstance(data.get("hidden"), list):     # JSON has no tuples; no int() either
            data["hidden"] = tuple(data["hidden"])
        return cls(**data)

    def replace(self, **changes) -> DQNConfig:
        return dataclasses.replace(self, **changes)


PRESETS: dict[str, DQNConfig] = {
    "paper": DQNConfig(preset="paper", num_envs=4, max_episode_steps=50, batch_size=32,
                       delta_unit_m=0.01),
    # 64 envs and one update of 1024 per vector step: the 16 replayed samples per transition
    # of the first improved preset (16 envs, 256) in a quarter of the updates, with the learning
    # rate scaled with the batch (4 x 5e-4) and the target copied every 8 000 transitions as
    # before; 3 x 128 makes a sample 2.5 x cheaper. docs/policy.md has the ablation.
    "improved": DQNConfig(
        preset="improved", episodes=20_000, num_envs=64, observation="continuous",
        limit_rule="mask", mask_invalid=True, shaping_gamma=None, hidden=(128, 128, 128),
        normalise_inputs=True, learning_rate=2e-3, loss="huber", max_grad_norm=10.0,
        gamma=0.97, reward_scale=0.01, batch_size=1024, buffer_size=200_000,
        learning_starts=2_000, train_every=1, gradient_steps=1, target_update_every=125,
        double=True, n_step=3, epsilon_start=1.0, epsilon_end=0.02,
        epsilon_decay_fraction=0.4),
}
# the improved recipe over a pool of the model and random arms of its family, each at a load
# of 0-20 g (br2lab.learning.family says why 64); the observation is the improved one
PRESETS["family"] = PRESETS["improved"].replace(preset="family", arms=64, load_high_g=20.0)
"""The named configurations: ``paper`` (Algorithms 1-2), ``improved``, and ``family`` (the
improved one over random arms and loads)."""


# -- the network -------------------------------------------------------------------------------


def build_network(config: DQNConfig) -> QNetwork:
    return QNetwork(config.hidden, config.activation, config.normalise_inputs,
                    config.delta_unit_m)


# -- replay memory with n-step folding --------------------------------------------------------


class ReplayMemory:
    """A ring buffer of (obs, action, n-step reward, next obs, discount, next mask).

    ``discount`` is γ^k for a bootstrapped transition of k steps and 0 after termination, so
    the target is simply ``r + discount · max Q(s', ·)``.
    """

    def __init__(self, capacity: int):
        self.capacity = int(capacity)
        self.obs = np.zeros((capacity, OBS_DIM), dtype=np.float32)
        self.next_obs = np.zeros((capacity, OBS_DIM), dtype=np.float32)
        self.actions = np.zeros(capacity, dtype=np.int64)
        self.rewards = np.zeros(capacity, dtype=np.float32)
        self.discounts = np.zeros(capacity, dtype=np.float32)
        self.next_masks = np.zeros((capacity, N_ACTIONS), dtype=bool)
        self.size = 0
        self.pos = 0

    def add(self, obs, actions, rewards, next_obs, discounts, next_masks) -> None:
        for start in range(0, len(actions), self.capacity):
            sl = slice(start, start + self.capacity)
            self._add(obs[sl], actions[sl], rewards[sl], next_obs[sl], discounts[sl],
                      next_masks[sl])

    def _add(self, obs, actions, rewards, next_obs, discounts, next_masks) -> None:
        idx = (self.pos + np.arange(len(actions))) % self.capacity
        self.obs[idx], self.actions[idx], self.rewards[idx] = obs, actions, rewards
        self.next_obs[idx], self.discounts[idx], self.next_masks[idx] = (next_obs, discounts,
                                                                         next_masks)
        self.pos = int((self.pos + len(actions)) % self.capacity)
        self.size = int(min(self.size + len(actions), self.capacity))

    def sample(self, rng: np.random.Generator, batch_size: int):
        idx = rng.integers(0, self.size, size=batch_size)
        return (torch.from_numpy(self.obs[idx]), torch.from_numpy(self.actions[idx]),
                torch.from_numpy(self.rewards[idx]), torch.from_numpy(self.next_obs[idx]),
                torch.from_numpy(self.discounts[idx]), torch.from_numpy(self.next_masks[idx]))

    def state_dict(self) -> dict:
        n = self.size
        order = (np.arange(n) + (self.pos if n == self.capacity else 0)) % self.capacity
        return {"obs": self.obs[order], "next_obs": self.next_obs[order],
                "actions": self.actions[order], "rewards": self.rewards[order],
                "discounts": self.discounts[order], "next_masks": self.next_masks[order],
                "pos": self.pos, "capacity": self.capacity}

    def load_state_dict(self, state: dict) -> None:
        n = len(state["actions"])
        self.__init__(state["capacity"])
        self.add(state["obs"], state["actions"], state["rewards"], state["next_obs"],
                 state["discounts"], state["next_masks"])
        # put the write pointer back where it was (the order above starts at the oldest entry)
        if n == self.capacity:
            for name in ("obs", "next_obs", "actions", "rewards", "discounts", "next_masks"):
                arr = getattr(self, name)
                setattr(self, name, np.roll(arr, state["pos"], axis=0))
        self.pos = int(state["pos"])


class NStepFolder:
    """Per-environment queues that turn 1-step transitions into n-step ones, on arrays.

    A transition leaves its queue when it has n successors, or when its episode ends: all of a
    terminated episode's pending transitions get discount 0, a truncated one's are bootstrapped
    from the final observation with γ^k. Folded transitions come out ordered by environment,
    oldest first, and their returns are summed left to right in float64 (the order of a plain
    Python sum), so the replay memory's contents do not depend on how the folding is written.
    """

    def __init__(self, num_envs: int, n: int, gamma: float):
        self.n, self.gamma = n, gamma
        self.powers = np.array([gamma ** k for k in range(n + 1)])
        self.obs = np.zeros((num_envs, n, OBS_DIM), dtype=np.float32)
        self.actions = np.zeros((num_envs, n), dtype=np.int64)
        self.rewards = np.zeros((num_envs, n))
        self.count = np.zeros(num_envs, dtype=np.int64)

    def push(self, obs, actions, rewards, next_obs, terminated, truncated, next_masks):
        envs = np.arange(len(self.count))
        self.obs[envs, self.count] = obs
        self.actions[envs, self.count] = actions
        self.rewards[envs, self.count] = rewards
        self.count += 1
        ended = terminated | truncated
        full = ~ended & (self.count == self.n)
        leaving = np.where(ended, self.count, full.astype(np.int64))
        if not leaving.any():
            return None
        env = np.repeat(envs, leaving)
        start = np.arange(len(env)) - np.repeat(np.cumsum(leaving) - leaving, leaving)
        length = self.count[env] - start
        ret = np.zeros(len(env))
        for k in range(self.n):
            take = k < length
            ret[take] += self.powers[k] * self.rewards[env[take], start[take] + k]
        discount = np.where(terminated[env], 0.0, self.powers[length])
        batch = (self.obs[env, start], self.actions[env, start], ret.astype(np.float32),
                 next_obs[env], discount.astype(np.float32), next_masks[env])
        self.count[ended] = 0
        if self.n > 1 and full.any():
            for array in (self.obs, self.actions, self.rewards):
                array[full, :-1] = array[full, 1:]
        self.count[full] = self.n - 1
        return batch

    def state(self) -> list:
        """The pending transitions per environment: [(obs, action, reward), ...], oldest first."""
        return [[(self.obs[e, k].copy(), int(self.actions[e, k]), float(self.rewards[e, k]))
                 for k in range(c)] for e, c in enumerate(self.count)]

    def load_state(self, state: list) -> None:
        self.count[:] = 0
        for e, queue in enumerate(state):
            for k, (o, a, r) in enumerate(queue):
                self.obs[e, k], self.actions[e, k], self.rewards[e, k] = o, a, r
            self.count[e] = len(queue)


# -- training -----------------------------------------------------------------------------------


@dataclass
class TrainResult:
    """What ``train`` returns: the network, its config and a compact training log."""

    config: DQNConfig
    q_network: QNetwork
    episodes: int
    env_steps: int
    updates: int
    seconds: float
    """Wall-clock training time (the machine is shared: see ``cpu_seconds`` too)."""
    cpu_seconds: float = 0.0
    """CPU time of the training process."""
    history: list[dict] = field(default_factory=list)
    """One row per logging interval: episodes, epsilon, success rate, mean return, loss."""
    stopped_early: bool = False
    """True when ``stop_after_episodes`` ended the run before ``config.episodes``."""


def epsilon_at(config: DQNConfig, episode: int) -> float:
    """Linear decay from epsilon_start to epsilon_end over epsilon_decay_fraction of episodes."""
    duration = config.epsilon_decay_fraction * config.episodes
    if duration <= 0:
        return config.epsilon_end
    frac = min(1.0, episode / duration)
    return config.epsilon_start + frac * (config.epsilon_end - config.epsilon_start)


def train(config: DQNConfig, workspace: Workspace | Sequence[Workspace], *,
          checkpoint: str | Path | None = None,
          resume: str | Path | None = None, stop_after_episodes: int | None = None,
          progress: bool = False, log: Callable[[dict], None] | None = None) -> TrainResult:
    """Train a Q-network on ``workspace``'s (bend, rot1) lattice with ``config``; a pool of
    workspaces (``br2lab.learning.family.training_pool``) puts every episode on one of them.

    ``checkpoint``: file written every ``config.checkpoint_every`` episodes and at the end.
    ``resume``: a checkpoint to continue from (its config must equal ``config``).
    ``stop_after_episodes``: end early (after the step that completes that many episodes),
    writing the checkpoint; resuming then reproduces an uninterrupted run exactly.
    """
    # TRY NOT TO MODIFY: seeding
    seed_everything(config.seed, threads=config.threads)
    rng_act = np.random.default_rng([config.seed, 1])
    rng_replay = np.random.default_rng([config.seed, 2])

    env = BR2LatticeVectorEnv(config.num_envs, workspace, spec=config.mdp_spec(),
                              max_episode_steps=config.max_episode_steps)
    q_net = build_network(config)
    target_net = copy.deepcopy(q_net) if config.target_update_every else None
    optimizer = torch.optim.Adam(q_net.parameters(), lr=config.learning_rate)
    memory = ReplayMemory(config.buffer_size)
    folder = NStepFolder(config.num_envs, config.n_step, config.gamma)
    counters = {"episodes": 0, "env_steps": 0, "vector_steps": 0, "updates": 0,
                "seconds": 0.0, "cpu_seconds": 0.0, "successes": 0, "returns": 0.0,
                "losses": 0.0, "n_loss": 0,
                "log_episodes": 0}
    history: list[dict] = []
    episode_return = np.zeros(config.num_envs)

    obs, info = env.reset(seed=config.seed)
    mask = info["action_mask"].astype(bool)
    if resume is not None:
        state = _load_checkpoint(resume, config)
        q_net.load_state_dict(state["q_net"])
        if target_net is not None:
            target_net.load_state_dict(state["target_net"])
        optimizer.load_state_dict(state["optimizer"])
        memory.load_state_dict(state["memory"])
        folder.load_state(state["folder"])
        counters.update(state["counters"])
        history = state["history"]
        episode_return = state["episode_return"]
        _set_env_state(env, state["env"])
        obs, mask = state["obs"], state["mask"]
        set_rng_state(state["rng"])
        rng_act.bit_generator.state = state["rng_act"]
        rng_replay.bit_generator.state = state["rng_replay"]

    limit = config.episodes if stop_after_episodes is None else min(config.episodes,
                                                                    stop_after_episodes)
    next_checkpoint = _next_multiple(counters["episodes"], config.checkpoint_every)
    bar = _progress_bar(progress, config.episodes, counters["episodes"], config.preset)
    clock = _Clock(counters)
    log_every = max(1, config.episodes // 50)

    while counters["episodes"] < limit:
        # ALGO LOGIC: act epsilon-greedily (masked when mask_invalid)
        eps = epsilon_at(config, counters["episodes"])
        with torch.no_grad():
            q = q_net(torch.from_numpy(obs))
        actions = greedy(q, torch.from_numpy(mask) if config.mask_invalid else None).numpy()
        explore = rng_act.random(config.num_envs) < eps
        if explore.any():
            u = rng_act.random((config.num_envs, N_ACTIONS))
            if config.mask_invalid:
                u = np.where(mask, u, -1.0)
            actions = np.where(explore, u.argmax(axis=1), actions)
        next_obs, reward, terminated, truncated, info = env.step(actions)

        # TRY NOT TO MODIFY: the observation an ended episode ended on, and its action mask
        ended = terminated | truncated
        next_mask = info["action_mask"].astype(bool)
        real_next, real_mask = next_obs, next_mask
        if ended.any():
            real_next, real_mask = next_obs.copy(), next_mask.copy()
            real_next[ended] = info["final_obs"][ended]
            index = info["next_index"][ended]
            real_mask[ended] = valid_actions(index[:, 0], index[:, 1], env.lattice)
        batch = folder.push(obs, actions, reward * config.reward_scale, real_next, terminated,
                            truncated, real_mask)
        if batch is not None:
            memory.add(*batch)
        episode_return += reward
        counters["env_steps"] += config.num_envs
        counters["vector_steps"] += 1
        if ended.any():
            n_ended = int(ended.sum())
            counters["episodes"] += n_ended
            counters["log_episodes"] += n_ended
            counters["successes"] += int((terminated & (reward > 0)).sum())
            counters["returns"] += float(episode_return[ended].sum())
            episode_return[ended] = 0.0
            if bar is not None:
                bar.update(min(n_ended, config.episodes - bar.n))
        obs, mask = next_obs, next_mask

        # ALGO LOGIC: experience replay (Algorithm 2)
        if (memory.size >= config.learning_starts
                and counters["vector_steps"] % config.train_every == 0):
            for _ in range(config.gradient_steps):
                loss = _update(config, q_net, target_net, optimizer, memory, rng_replay)
                counters["updates"] += 1
                counters["losses"] += loss
                counters["n_loss"] += 1
                if target_net is not None and counters["updates"] % config.target_update_every == 0:
                    target_net.load_state_dict(q_net.state_dict())

        if counters["log_episodes"] >= log_every:
            clock.update(counters)
            row = _log_row(counters, eps)
            history.append(row)
            if log is not None:
                log(row)
            if bar is not None:
                bar.set_postfix(eps=f"{eps:.2f}", success=f"{row['success_rate']:.2f}",
                                loss=f"{row['loss']:.3g}")
        if checkpoint is not None and next_checkpoint and counters["episodes"] >= next_checkpoint:
            clock.update(counters)
            _save_checkpoint(checkpoint, config, q_net, target_net, optimizer, memory, folder,
                             counters, history, episode_return, env, obs, mask, rng_act,
                             rng_replay)
            next_checkpoint = _next_multiple(counters["episodes"], config.checkpoint_every)
    if bar is not None:
        bar.close()
    clock.update(counters)
    if checkpoint is not None:
        _save_checkpoint(checkpoint, config, q_net, target_net, optimizer, memory, folder,
                         counters, history, episode_return, env, obs, mask, rng_act, rng_replay)
    return TrainResult(config=config, q_network=q_net, episodes=counters["episodes"],
                       env_steps=counters["env_steps"], updates=counters["updates"],
                       seconds=counters["seconds"], cpu_seconds=counters["cpu_seconds"],
                       history=history,
                       stopped_early=counters["episodes"] < config.episodes)


def _update(config, q_net, target_net, optimizer, memory, rng) -> float:
    obs, actions, rewards, next_obs, discounts, next_masks = memory.sample(rng, config.batch_size)
    with torch.no_grad():
        mask = next_masks if config.mask_invalid else None
        q_next_online = q_net(next_obs)
        if target_net is None:
            q_next = q_next_online
            best = greedy(q_next, mask)
        else:
            q_next = target_net(next_obs)
            best = greedy(q_next_online if config.double else q_next, mask)
        bootstrap = q_next.gather(1, best[:, None]).squeeze(1)
        target = rewards + discounts * bootstrap
    q = q_net(obs).gather(1, actions[:, None]).squeeze(1)
    loss = F.mse_loss(q, target) if config.loss == "mse" else F.smooth_l1_loss(q, target)
    optimizer.zero_grad()
    loss.backward()
    if config.max_grad_norm is not None:
        nn.utils.clip_grad_norm_(q_net.parameters(), config.max_grad_norm)
    optimizer.step()
    return float(loss.detach())


class _Clock:
    """Wall and CPU seconds of a run, continued across a resume. Read only when logging or
    checkpointing: a clock read costs up to a millisecond on a loaded virtual machine, as much
    as a vector step."""

    def __init__(self, counters: dict):
        self.wall = time.perf_counter() - counters["seconds"]
        self.cpu = time.process_time() - counters["cpu_seconds"]

    def update(self, counters: dict) -> None:
        counters["seconds"] = time.perf_counter() - self.wall
        counters["cpu_seconds"] = time.process_time() - self.cpu


def _log_row(counters: dict, eps: float) -> dict:
    n = max(1, counters["log_episodes"])
    row = {"episodes": counters["episodes"], "env_steps": counters["env_steps"],
           "updates": counters["updates"], "epsilon": eps,
           "success_rate": counters["successes"] / n, "mean_return": counters["returns"] / n,
           "loss": counters["losses"] / max(1, counters["n_loss"]),
           "seconds": round(counters["seconds"], 2)}
    counters.update(successes=0, returns=0.0, losses=0.0, n_loss=0, log_episodes=0)
    return row


def _next_multiple(value: int, every: int) -> int:
    return (value // every + 1) * every if every else 0


def _progress_bar(enabled: bool, total: int, initial: int, desc: str):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, desc=f"train {desc}", unit="ep", file=sys.stderr,
                mininterval=1.0)


# -- checkpoints --------------------------------------------------------------------------------


def _env_state(env: BR2LatticeVectorEnv) -> dict:
    return {"i_bend": env.i_bend.copy(), "i_rot": env.i_rot.copy(),
            "target_m": env.target_m.copy(), "steps": env.steps.copy(), "done": env.done.copy(),
            "table": env.table.copy(), "np_random": env.np_random.bit_generator.state}


def _set_env_state(env: BR2LatticeVectorEnv, state: dict) -> None:
    env.i_bend, env.i_rot = state["i_bend"].copy(), state["i_rot"].copy()
    env.target_m, env.steps = state["target_m"].copy(), state["steps"].copy()
    env.done = state["done"].copy()
    env.table = state.get("table", env.table).copy()
    env.np_random.bit_generator.state = state["np_random"]


def _save_checkpoint(path, config, q_net, target_net, optimizer, memory, folder, counters,
                     history, episode_return, env, obs, mask, rng_act, rng_replay) -> None:
    state = {"version": CHECKPOINT_VERSION, "config": config.to_dict(),
             "q_net": q_net.state_dict(),
             "target_net": target_net.state_dict() if target_net is not None else None,
             "optimizer": optimizer.state_dict(), "memory": memory.state_dict(),
             "folder": folder.state(), "counters": dict(counters), "history": list(history),
             "episode_return": episode_return.copy(), "env": _env_state(env), "obs": obs.copy(),
             "mask": mask.copy(), "rng": rng_state(),
             "rng_act": rng_act.bit_generator.state, "rng_replay": rng_replay.bit_generator.state}
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    buffer = io.BytesIO()
    torch.save(state, buffer)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(buffer.getvalue())
    tmp.replace(path)


def _load_checkpoint(path, config: DQNConfig) -> dict:
    state = torch.load(Path(path), map_location="cpu", weights_only=False)
    if state.get("version") != CHECKPOINT_VERSION:
        raise ValueError(f"resume: {path} is not a br2lab checkpoint of version "
                         f"{CHECKPOINT_VERSION}")
    saved = DQNConfig.from_dict(state["config"])
    if saved.replace(episodes=config.episodes) != config:
        diff = {k: (v, getattr(config, k)) for k, v in saved.to_dict().items()
                if k != "episodes" and v != config.to_dict()[k]}
        raise ValueError(f"resume: the checkpoint's config differs from this run's: {diff}")
    return state


def load_checkpoint_network(path: str | Path) -> tuple[DQNConfig, QNetwork, dict]:
    """The config, online network and counters stored in a checkpoint."""
    state = torch.load(Path(path), map_location="cpu", weights_only=False)
    config = DQNConfig.from_dict(state["config"])
    net = build_network(config)
    net.load_state_dict(state["q_net"])
    return config, net, state["counters"]


def config_json(config: DQNConfig) -> str:
    return json.dumps(config.to_dict(), indent=2, sort_keys=True)
