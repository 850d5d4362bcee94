"""Policies trained over a family of arms: the pool of tip tables and its draws, the card that
says which arms and loads the policy is valid for, and the acceptance of a model (with its
fit's sd's) or its refusal naming the parameter outside and by how much."""

from __future__ import annotations

import json

import numpy as np
import pytest

from br2lab.control.mdp import observe
from br2lab.control.planner import PlanError, Planner
from br2lab.control.policy import FAMILY_SD, PolicyMismatchError, load_policy
from br2lab.errors import FieldError
from br2lab.learning.artifact import save_policy
from br2lab.learning.dqn import PRESETS, DQNConfig, train
from br2lab.learning.env import BR2LatticeVectorEnv
from br2lab.learning.family import TRAIN_SEED_BASE, arm_model, training_arms, training_pool
from br2lab.physics.arm import load_arm
from br2lab.physics.arms import random_arm, random_ranges
from br2lab.physics.modelfile import load_model
from tests.br2 import BR2

NOMINAL = load_model().model
TINY = PRESETS["family"].replace(arms=3, episodes=40, num_envs=4, hidden=(16,),
                                 learning_starts=32, batch_size=32, buffer_size=1000,
                                 max_episode_steps=20)


@pytest.fixture(scope="module")
def family_dir(tmp_path_factory):
    """A tiny family policy ``fam`` in a policy folder of its own."""
    directory = tmp_path_factory.mktemp("policies")
    pool = training_pool(TINY, NOMINAL)
    save_policy(directory / "fam", train(TINY, pool), pool, NOMINAL)
    return directory


def test_the_pool_is_the_model_and_random_arms_at_drawn_loads_reproducibly():
    entries = training_arms(TINY, BR2)
    assert [seed for seed, _, _ in entries] == [None, TRAIN_SEED_BASE + 1, TRAIN_SEED_BASE + 2]
    assert entries[0][1] == BR2
    assert all(0.0 <= load <= 20.0 for _, _, load in entries)
    assert len({load for _, _, load in entries}) == 3
    again = training_arms(TINY, BR2)
    assert [(a.parameters, g) for _, a, g in again] == [(a.parameters, g) for _, a, g in entries]
    other = training_arms(TINY.replace(seed=1), BR2)
    assert other[1][1].parameters != entries[1][1].parameters
    assert [ws.load_g for ws in training_pool(TINY, NOMINAL)] == [g for _, _, g in entries]
    assert training_pool(PRESETS["improved"], NOMINAL).load_g == 0.0   # the model alone


def test_a_load_range_needs_arms():
    with pytest.raises(FieldError, match="load_high_g.*needs arms"):
        DQNConfig(load_high_g=10.0)
    with pytest.raises(FieldError, match="load_high_g"):
        PRESETS["family"].replace(load_low_g=12.0, load_high_g=6.0)


def test_every_episode_of_a_pool_is_on_its_own_arms_table():
    pool = training_pool(TINY, NOMINAL)
    env = BR2LatticeVectorEnv(64, pool, spec=TINY.mdp_spec())
    obs, _ = env.reset(seed=3)
    assert set(env.table) == {0, 1, 2}
    for table, ws in enumerate(pool):
        rows = env.table == table
        tips = ws.tips_m[0]
        # a target is a tip of the row's own table, not of another's
        on_own = np.linalg.norm(tips[None] - env.target_m[rows][:, None, None], axis=-1)
        assert (on_own.reshape(rows.sum(), -1).min(axis=1) < 1e-12).all()
        np.testing.assert_array_equal(
            obs[rows], observe(tips, env.i_bend[rows], env.i_rot[rows], env.target_m[rows],
                               env.lattice, env.spec_mdp))


def test_the_card_names_the_family(family_dir):
    card = json.loads((family_dir / "fam" / "card.json").read_text())
    family = card["family"]
    assert family["arm"] == {"name": "br2", "hash": BR2.structure_hash}
    assert family["load_g"] == [0.0, 20.0]
    assert family["observation"] == ["tip_minus_target", "pressures"]
    assert family["params"]["bend_stiffness_nm2"] == pytest.approx([0.012, 0.01875])
    assert family["params"]["bend_play_kpa"] == [0.0, 4.0]   # the model's own 0 with 1-4
    assert card["trained_load_g"] is None and card["preset"] == "family"


def test_a_family_policy_is_accepted_on_its_arms(family_dir):
    for arm in (BR2, random_arm(0, BR2), random_arm(7, BR2)):
        policy = load_policy("fam", model=arm_model(NOMINAL, arm), directory=family_dir)
        assert policy.load_range_g == (0.0, 20.0)


def test_a_model_outside_the_family_is_refused_naming_the_parameter_and_by_how_much(
        family_dir):
    stiff = arm_model(NOMINAL, BR2.with_params({"bend_stiffness_nm2": 0.02}))
    with pytest.raises(PolicyMismatchError) as info:
        load_policy("fam", model=stiff, directory=family_dir)
    message = str(info.value)
    assert "bend_stiffness_nm2 = 0.02" in message and "0.00125" in message
    assert "above the family's 0.012 to 0.01875" in message and "method 'exact'" in message
    assert "/" not in message.split("br2lab train --model FILE")[0]   # no path
    assert load_policy("fam", model=stiff, directory=family_dir, force=True).forced
    longer = arm_model(NOMINAL, BR2.with_params({"length_m": 0.32}))
    with pytest.raises(PolicyMismatchError, match="length_m = 0.32 m is 0.01 m above the 0.31 m"):
        load_policy("fam", model=longer, directory=family_dir)
    other = load_arm("bend-twist")
    with pytest.raises(PolicyMismatchError, match="trained over arms br2"):
        load_policy("fam", model=arm_model(NOMINAL, other), directory=family_dir)


def test_a_fits_sd_decides_a_value_just_outside(family_dir):
    high = random_ranges(BR2)["bend_offset_kpa"][1]
    model = arm_model(NOMINAL, BR2.with_params({"bend_offset_kpa": high + 1.0}))
    sure = {"bend_offset_kpa": 0.9 / FAMILY_SD}
    loose = {"bend_offset_kpa": 1.1 / FAMILY_SD}
    with pytest.raises(PolicyMismatchError, match=r"bend_offset_kpa = 16 ± 0.45 kPa is 1 kPa"):
        load_policy("fam", model=model, directory=family_dir, uncertainty=sure)
    load_policy("fam", model=model, directory=family_dir, uncertainty=loose)


def test_the_planner_accepts_refuses_and_keeps_to_the_load_range(family_dir, monkeypatch):
    monkeypatch.setenv("BR2LAB_POLICY_DIR", str(family_dir))
    targets = [[0.1, -0.05, 0.25]]
    arm = random_arm(3, BR2)
    planner = Planner(arm_model(NOMINAL, arm), default_policy="fam")
    plan = planner.plan(targets, 18.0)
    assert plan.policy == "fam" and plan.method == "policy"
    with pytest.raises(PlanError) as info:
        planner.plan(targets, 25.0)
    assert info.value.field == "load_g" and "0 to 20 g" in info.value.message
    assert planner.plan(targets, 25.0, method="exact").method == "exact"
    out = BR2.with_params({"kappa_max_per_m": 10.0})
    with pytest.raises(PlanError) as info:
        Planner(arm_model(NOMINAL, out)).plan(targets, 0.0, policy="fam")
    assert info.value.field == "policy" and "kappa_max_per_m = 10" in info.value.message
    # the fit's sd reaches the planner
    near = BR2.with_params({"kappa_max_per_m": 8.9})
    with pytest.raises(PlanError):
        Planner(arm_model(NOMINAL, near)).plan(targets, 0.0, policy="fam")
    Planner(arm_model(NOMINAL, near), model_uncertainty={"kappa_max_per_m": 0.05}).plan(
        targets, 0.0, policy="fam")


def test_training_over_a_family_is_reproducible_from_its_seed():
    pool = training_pool(TINY, NOMINAL)
    first, again = train(TINY, pool), train(TINY, training_pool(TINY, NOMINAL))
    for a, b in zip(first.q_network.state_dict().values(), again.q_network.state_dict().values()):
        assert (a == b).all()
    other = train(TINY.replace(seed=1), training_pool(TINY.replace(seed=1), NOMINAL))
    assert any((a != b).any() for a, b in zip(first.q_network.state_dict().values(),
                                              other.q_network.state_dict().values()))


def test_evaluate_over_held_out_arms_gives_table_one_per_arm(family_dir, tmp_path, capsys):
    from br2lab.cli import main

    out = tmp_path / "arms.json"
    assert main(["evaluate", "--policy", str(family_dir / "fam"), "--arms", "2", "--loads",
                 "0,18", "--trajectories", "60", "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "on 2 held-out arms" in printed and "worst arm" in printed
    result = json.loads(out.read_text())
    assert [row["seed"] for row in result["arms"]] == [0, 1]
    assert all(row["accepted"] for row in result["arms"])
    assert result["arms"][0]["model_hash"] != result["arms"][1]["model_hash"]
    for row in result["arms"]:
        for key in ("0", "18"):
            table = row["loads"][key]
            assert table["n"] == 60 and table["exact"]["success_rate"] == 1.0
            assert table["mean_optimal_steps"] > 0
    summary = result["summary"]
    assert summary["per_arm_success_min"] == min(
        row["loads"][k]["success_rate"] for row in result["arms"] for k in ("0", "18"))
    assert summary["loads"]["0"]["success_rate"] == pytest.approx(
        sum(row["loads"]["0"]["le_1_5cm"] for row in result["arms"]) / 120)


def test_a_family_run_resumes_exactly_with_every_rows_arm(tmp_path):
    config = TINY.replace(episodes=80, checkpoint_every=30, target_update_every=20)
    pool = training_pool(config, NOMINAL)
    straight = train(config, pool)
    checkpoint = tmp_path / "run.pt"
    first = train(config, pool, checkpoint=checkpoint, stop_after_episodes=40)
    assert first.stopped_early
    resumed = train(config, pool, checkpoint=checkpoint, resume=checkpoint)
    for a, b in zip(straight.q_network.state_dict().values(),
                    resumed.q_network.state_dict().values()):
        assert (a == b).all()
    assert (straight.env_steps, straight.updates) == (resumed.env_steps, resumed.updates)


def test_evaluate_on_a_fitted_model_file_takes_its_sds(family_dir, tmp_path, capsys):
    """A model file of an arm just outside the family: refused (exit 2, the parameter named)
    with a small sd, evaluated when its sd covers the miss."""
    import dataclasses

    from br2lab.cli import main
    from br2lab.physics.modelfile import save_model

    high = random_ranges(BR2)["kappa_max_per_m"][1]
    arm = random_arm(4, BR2).with_params({"kappa_max_per_m": high + 0.1})
    base = load_model()
    for name, sd, code in (("sure", 0.01, 2), ("loose", 0.1, 0)):
        path = tmp_path / f"{name}.json"
        save_model(dataclasses.replace(base, name=name, arm=arm,
                                       uncertainty={"kappa_max_per_m": sd}), path)
        argv = ["evaluate", "--policy", str(family_dir / "fam"), "--model", str(path),
                "--loads", "0", "--trajectories", "40"]
        if code:
            with pytest.raises(SystemExit) as info:
                main(argv)
            assert info.value.code == 2
            assert "kappa_max_per_m = 8.955 ± 0.01 1/m is 0.1 1/m above" in capsys.readouterr().err
        else:
            assert main(argv) == 0
            assert "Table I: fam" in capsys.readouterr().out


def test_a_sweep_trial_of_the_family_preset_trains_over_the_family():
    """What a Ray task of ``br2lab sweep --preset family`` runs (``train_trial``), cut to 64
    episodes: its card names the family, and it is the run ``train`` makes on the pool."""
    from br2lab.learning.sweep import parse_sweep, train_trial, trials

    sweep = parse_sweep({"presets": ["family"], "seeds": [0], "episodes": 64, "loads": [0],
                         "trajectories": 20})
    result = train_trial(trials(sweep)[0])
    card = json.loads(result["files"]["card.json"])
    assert card["family"]["arm"]["name"] == "br2" and card["family"]["arms"] == 64
    config = PRESETS["family"].replace(episodes=64)
    direct = train(config, training_pool(config, NOMINAL))
    assert (result["episodes"], result["env_steps"]) == (direct.episodes, direct.env_steps)


def test_a_sweep_trial_of_a_variant_loads_its_policy():
    """A variant's trial is named ``family+tiny-s0``, not a policy's name: its policy is
    still saved, loaded and evaluated."""
    from br2lab.learning.sweep import parse_sweep, train_trial, trials

    overrides = {"arms": 3, "num_envs": 4, "learning_starts": 32, "batch_size": 32,
                 "buffer_size": 1000, "max_episode_steps": 20}
    sweep = parse_sweep({"presets": ["family"], "seeds": [0], "episodes": 40, "loads": [0],
                         "trajectories": 20, "variants": {"tiny": overrides}})
    result = train_trial(trials(sweep)[0])
    assert result["trial"] == "family+tiny-s0" and result["loads"]["0"]["success_rate"] >= 0
    assert json.loads(result["files"]["card.json"])["family"]["arms"] == 3
