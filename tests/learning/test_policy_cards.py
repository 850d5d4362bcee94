"""Frozen policies: save -> load round trip, the card's contents, refusal of a mismatched
model hash unless forced, unknown names, and the shipped policies."""

from __future__ import annotations

import json

import numpy as np
import pytest

from br2lab.control.policy import (
    DEFAULT_POLICY,
    PolicyMismatchError,
    UnknownPolicyError,
    list_policies,
    load_policy,
    policy_dir,
)
from br2lab.learning.artifact import save_policy
from br2lab.learning.dqn import PRESETS, train
from br2lab.physics.modelfile import load_model
from br2lab.physics.workspace import Lattice, compute_workspace
from tests.br2 import BR2, br2_model

PAPER = Lattice.from_arm(BR2)
SMALL = PAPER.resized({"bend": 9, "rot": 7}, {"bend": 70.0, "rot": 120.0})

NOMINAL = load_model().model
"""The shipped model file's model: what the shipped policies were trained on."""


@pytest.fixture(scope="module")
def trained():
    model = br2_model()
    ws = compute_workspace(model, 0.0, SMALL)
    config = PRESETS["improved"].replace(episodes=60, num_envs=4, hidden=(16,),
                                         learning_starts=32, batch_size=32, buffer_size=1000,
                                         max_episode_steps=20)
    return model, ws, train(config, ws)


def test_save_load_round_trip(trained, tmp_path):
    model, ws, result = trained
    save_policy(tmp_path / "tiny", result, ws, model)
    card = json.loads((tmp_path / "tiny" / "card.json").read_text())
    for key in ("preset", "config", "seed", "model_hash", "lattice_hash", "lattice", "mdp",
                "training", "versions", "weights_sha256"):
        assert key in card
    assert card["model_hash"] == model.hash() and card["lattice_hash"] == SMALL.hash()
    assert card["versions"]["torch"] and card["training"]["episodes"] >= 60
    policy = load_policy("tiny", model=NOMINAL, directory=tmp_path)
    assert policy.name == "tiny" and policy.card["preset"] == "improved"
    rng = np.random.default_rng(0)
    ib, ir = rng.integers(0, 9, 50), rng.integers(0, 7, 50)
    obs = policy.observe(ws.tips_m[0], ib, ir, ws.tips_m[0][3, 3])
    expected = result.q_network(__import__("torch").from_numpy(obs)).argmax(1).numpy()
    np.testing.assert_array_equal(policy.greedy_actions(obs), expected)
    mask = np.zeros((50, 12), dtype=bool)
    mask[:, 7] = True
    assert (policy.greedy_actions(obs, mask) == 7).all()
    with pytest.raises(ValueError, match="valid_mask"):
        policy.greedy_actions(obs, mask[:3])


def test_mismatched_model_is_refused_unless_forced(trained, tmp_path):
    model, ws, result = trained
    save_policy(tmp_path / "tiny", result, ws, model)
    other = br2_model(bend_stiffness_nm2=0.02)
    with pytest.raises(PolicyMismatchError, match="trained on model") as info:
        load_policy("tiny", model=other, directory=tmp_path)
    assert isinstance(info.value, ValueError)
    assert load_policy("tiny", model=other, force=True, directory=tmp_path).name == "tiny"


def test_unknown_policy_lists_the_known_ones(trained, tmp_path):
    model, ws, result = trained
    save_policy(tmp_path / "alpha", result, ws, model)
    save_policy(tmp_path / "beta", result, ws, model)
    assert [c["name"] for c in list_policies(tmp_path)] == ["alpha", "beta"]
    with pytest.raises(UnknownPolicyError, match="alpha, beta") as info:
        load_policy("gamma", model=NOMINAL, directory=tmp_path)
    assert isinstance(info.value, ValueError)


def test_shipped_policies_load_and_carry_their_figures():
    cards = {card["name"]: card for card in list_policies()}
    assert {"paper", DEFAULT_POLICY} <= set(cards), f"policies in {policy_dir()}: {sorted(cards)}"
    assert DEFAULT_POLICY == "improved" and cards[DEFAULT_POLICY]["default"]
    model = br2_model()
    for name in ("paper", DEFAULT_POLICY):
        card = cards[name]
        assert card["preset"] == name and card["model_hash"] == model.hash()
        table = card["evaluation"]["table_I"]
        assert set(table) == {"0", "6", "9", "12", "18"}
        for row in table.values():
            assert row["n"] == row["le_1_5cm"] + row["between_1_5_and_3cm"] + row["ge_3cm"]
    assert load_policy(model=NOMINAL).name == DEFAULT_POLICY
    # cards state their observation unit; a card without one (written before the field) is metres
    assert load_policy(DEFAULT_POLICY, model=NOMINAL).spec.delta_unit_m == 1.0
    assert (load_policy("paper", model=NOMINAL).spec.delta_unit_m
            == cards["paper"]["mdp"].get("delta_unit_m", 1.0))


@pytest.mark.parametrize("name", ["improved", "paper", "family"])
def test_small_batch_numpy_forward_picks_the_networks_actions(name):
    import torch

    from br2lab.control.policy import SMALL_BATCH, load_policy

    policy = load_policy(name, model=NOMINAL)
    rng = np.random.default_rng(1)
    obs = np.concatenate([rng.normal(0, 0.08, (SMALL_BATCH, 3)),
                          rng.uniform(0, 1, (SMALL_BATCH, 2))], axis=1).astype(np.float32)
    mask = rng.uniform(size=(SMALL_BATCH, 12)) < 0.7
    mask[:, 0] = True
    with torch.no_grad():
        q = policy.network(torch.from_numpy(obs)).numpy()
    np.testing.assert_allclose(policy._numpy_q(obs), q, rtol=1e-4, atol=1e-4)
    assert np.array_equal(policy.greedy_actions(obs), q.argmax(axis=1))
    assert np.array_equal(policy.greedy_actions(obs, mask),
                          np.where(mask, q, -np.inf).argmax(axis=1))


def test_other_lattice_is_refused_unless_forced(trained, tmp_path):
    from br2lab.control.rollout import rollout

    model, ws, result = trained
    save_policy(tmp_path / "tiny", result, ws, model)
    assert load_policy("tiny", model=NOMINAL, directory=tmp_path, lattice=SMALL).lattice == SMALL
    with pytest.raises(PolicyMismatchError, match="trained on lattice"):
        load_policy("tiny", model=NOMINAL, directory=tmp_path, lattice=PAPER)
    assert load_policy("tiny", model=NOMINAL, directory=tmp_path, lattice=PAPER,
                       force=True).forced
    # the run-time check: a policy of one lattice is not rolled out on another's workspace
    other = compute_workspace(model, 0.0, PAPER.resized({"bend": 7, "rot": 7},
                                                        {"bend": 70.0, "rot": 120.0}))
    policy = load_policy("tiny", model=NOMINAL, directory=tmp_path)
    source, target = np.array([[0, 0]]), other.tips_m[0][6, 6][None]
    with pytest.raises(PolicyMismatchError, match="lattice"):
        rollout(policy, other, source, target)
    assert rollout(policy, ws, source, ws.tips_m[0][6, 6][None]).steps.shape == (1,)
    forced = load_policy("tiny", model=NOMINAL, directory=tmp_path, force=True)
    assert rollout(forced, other, source, target).steps.shape == (1,)


def test_inconsistent_card_lattice_is_refused(trained, tmp_path):
    model, ws, result = trained
    save_policy(tmp_path / "tiny", result, ws, model)
    card_path = tmp_path / "tiny" / "card.json"
    card = json.loads(card_path.read_text())
    card["lattice"]["bend_count"] = 11                   # edited by hand, hash left as it was
    card_path.write_text(json.dumps(card))
    with pytest.raises(PolicyMismatchError, match="inconsistent"):
        load_policy("tiny", model=NOMINAL, directory=tmp_path)


def test_weights_that_are_not_the_cards_are_refused_unless_forced(trained, tmp_path):
    import torch

    model, ws, result = trained
    save_policy(tmp_path / "tiny", result, ws, model)
    weights = tmp_path / "tiny" / "weights.pt"
    state = torch.load(weights, weights_only=True)
    state["body.0.bias"] = state["body.0.bias"] + 1.0
    torch.save(state, weights)
    with pytest.raises(PolicyMismatchError, match="SHA-256"):
        load_policy("tiny", model=NOMINAL, directory=tmp_path)
    policy = load_policy("tiny", model=NOMINAL, directory=tmp_path, force=True)
    assert torch.equal(policy.network.body[0].bias, state["body.0.bias"])


def test_shipped_weights_match_their_cards():
    import hashlib

    for card in list_policies():
        digest = hashlib.sha256((policy_dir() / card["name"] / "weights.pt").read_bytes())
        assert digest.hexdigest() == card["weights_sha256"], card["name"]
        assert PAPER.with_payload(card["lattice"]).hash() == card["lattice_hash"]
        assert load_policy(card["name"], model=NOMINAL, lattice=PAPER).name == card["name"]
