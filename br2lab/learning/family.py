"""Training over a family of arms: the pool of tip tables a ``family`` run draws its episodes
from, what its card says the policy is valid for, and its evaluation on held-out arms (Table I
per arm against that arm's exact optimum, ``br2lab evaluate --arms N``).

A real arm differs from its model the way ``br2lab.physics.arms.random_arm`` draws it, so a
policy trained over such arms plans on a calibrated arm without retraining. Every pool entry is
one random arm at one tip load drawn from the config's load range. The pool is cached, not
drawn per episode: a random arm's tip table takes 0.2-4 s here (its play, stiffening and stylus
make the rod solve slower than the nominal's 0.1 s), so the ``family`` preset's 64 are a minute
or two (and then on disk, ``load_workspace``'s cache), where a table per episode would be hours
for 20 000 episodes. 64 arms of one load each put a draw of every spread near each end of its
range several times over (the 19 spreads are independent).

The observation is the improved one (tip minus target and the two pressures), not the arm's
parameters: the policy acts on the model's own tips at every step, so what differs between arms
is already in what it sees, and a plan never needs parameters a fit knows only to an sd. The
improved policy trained on the nominal arm alone already plans 99.8-100 % of pairs within
1.5 cm on random arms (``bench/policy_arms.py``); training over the family makes its steps fit
them. The card records this (``family.observation``).

Training arms are drawn with seeds from ``TRAIN_SEED_BASE`` up, disjoint from the small seeds
(0, 1, ...) of the held-out arms, of rig files' ``[arm] random = SEED`` and of
``bench/sim2real.py``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from br2lab.control.policy import PolicyMismatchError, check_family
from br2lab.learning.dqn import DQNConfig
from br2lab.learning.evaluation import load_key, table_one
from br2lab.physics.arm import Arm
from br2lab.physics.arms import random_arm, random_ranges
from br2lab.physics.model import RodModel
from br2lab.physics.workspace import Workspace, load_workspace, load_workspaces

TRAIN_SEED_BASE = 1 << 31
"""The first training arm's seed; run seed s draws arms TRAIN_SEED_BASE + s * 4096 + i."""
OBSERVATION = ("tip_minus_target", "pressures")
"""What a family policy observes (the improved observation; the module docstring says why)."""


def arm_model(model: RodModel, arm: Arm) -> RodModel:
    """``model``'s solver on another arm."""
    return RodModel(arm, n_steps=model.n_steps, tol=model.tol)


def training_arms(config: DQNConfig, arm: Arm) -> list[tuple[int | None, Arm, float]]:
    """(arm seed, arm, load in g) of every pool entry, reproducible from ``config.seed``: ``arm``
    itself (seed None: the family's ranges hold its values too) and ``config.arms - 1`` random
    arms around it, each at a load drawn from the config's range (to 0.1 g)."""
    rng = np.random.default_rng([config.seed, 0xFA])
    loads = [round(float(g), 1)
             for g in rng.uniform(config.load_low_g, config.load_high_g, size=config.arms)]
    seeds = [TRAIN_SEED_BASE + config.seed * 4096 + i for i in range(1, config.arms)]
    return [(None, arm, loads[0])] + [(s, random_arm(s, arm), g)
                                      for s, g in zip(seeds, loads[1:])]


def training_pool(config: DQNConfig, model: RodModel, cache_dir: str | Path | None = None,
                  ) -> Workspace | list[Workspace]:
    """What ``train(config, ...)`` trains on: ``model``'s 0 g tip table when ``config.arms``
    is 0, else a tip table per training arm at its load."""
    if config.arms == 0:
        return load_workspace(model, 0.0, cache_dir=cache_dir)
    return [load_workspace(arm_model(model, arm), load, cache_dir=cache_dir)
            for _, arm, load in training_arms(config, model.arm)]


def family_of(config: DQNConfig, arm: Arm) -> dict | None:
    """The card's ``family``: the arm (name, structure hash), each drawn parameter's range, the
    load range and the observation; None for a policy of the model alone."""
    if config.arms == 0:
        return None
    return {"arm": {"name": arm.name, "hash": arm.structure_hash},
            "params": {k: list(v) for k, v in random_ranges(arm).items()},
            "load_g": [config.load_low_g, config.load_high_g],
            "arms": config.arms, "observation": list(OBSERVATION)}


def heldout_arms(arm: Arm, count: int, first: int = 0) -> list[tuple[int, Arm]]:
    """(seed, arm) of ``count`` held-out random arms, seeds ``first`` on (never a training
    arm's)."""
    return [(s, random_arm(s, arm)) for s in range(first, first + count)]


def accepts(policy, model: RodModel, uncertainty: Mapping[str, float] | None = None) -> bool:
    """Whether ``policy`` would be loaded for ``model`` unforced (its family holds the model, or
    it was trained on the model itself)."""
    if "family" not in policy.card:
        return policy.card.get("model_hash") == model.hash()
    try:
        check_family(policy.card, model, uncertainty)
    except PolicyMismatchError:
        return False
    return True


def evaluate_arms(policy, model: RodModel, arms: Sequence[tuple[int | None, Arm]],
                  loads_g: Sequence[float], n: int, seed: int = 0,
                  cache_dir: str | Path | None = None) -> dict:
    """Table I of ``policy`` on every arm at every load, each against that arm's own exact
    optimum and beside the exact planner on the same seeded pairs; and the figures over all
    arms (``summarise_arms``). ``arms``: (seed or None, arm), e.g. ``heldout_arms``."""
    rows = []
    for arm_seed, arm in arms:
        on_arm = arm_model(model, arm)
        workspaces = load_workspaces(on_arm, sorted(set(loads_g)), policy.lattice,
                                     cache_dir=cache_dir)
        rows.append({"seed": arm_seed, "model_hash": on_arm.hash(),
                     "accepted": accepts(policy, on_arm),
                     "loads": {load_key(g): table_one(policy, ws, n, seed, baselines=True)
                               for g, ws in workspaces.items()}})
    return {"policy": policy.name, "trajectories": n, "seed": seed, "arms": rows,
            "summary": summarise_arms(rows)}


def summarise_arms(rows: list[dict]) -> dict:
    """Per load over all arms: the success rate and the steps over the optimum (pooled over
    every arm's pairs), the exact planner's steps over the optimum, and the worst arm's success;
    ``per_arm_success_min`` is the worst arm at any load."""
    loads = {}
    for key in rows[0]["loads"]:
        table = [row["loads"][key] for row in rows]
        pairs = sum(r["n"] for r in table)
        optimal = sum(r["mean_optimal_steps"] * r["n"] for r in table)
        loads[key] = {
            "success_rate": sum(r["le_1_5cm"] for r in table) / pairs,
            "steps_over_optimal": sum(r["mean_steps"] * r["n"] for r in table) / optimal,
            "exact_steps_over_optimal": sum(r["exact"]["mean_steps"] * r["n"]
                                            for r in table) / optimal,
            "exact_success_rate": sum(r["exact"]["le_1_5cm"] for r in table) / pairs,
            "per_arm_success_min": min(r["success_rate"] for r in table)}
    return {"arms": len(rows), "accepted": sum(row["accepted"] for row in rows),
            "loads": loads,
            "per_arm_success_min": min(v["per_arm_success_min"] for v in loads.values())}
