"""Training: a short seeded run on a small lattice beats a random policy by a wide margin and
reaches targets; runs are deterministic; a checkpoint resumes bit for bit."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from br2lab.control.oracle import min_actions_within
from br2lab.control.rollout import rollout
from br2lab.errors import FieldError
from br2lab.learning.artifact import policy_from_result
from br2lab.learning.dqn import PRESETS, DQNConfig, epsilon_at, train
from br2lab.learning.evaluation import draw_pairs
from br2lab.physics.workspace import Lattice, compute_workspace
from tests.br2 import BR2, br2_model

SMALL = Lattice.from_arm(BR2).resized({"bend": 11, "rot": 9}, {"bend": 70.0, "rot": 120.0})


@pytest.fixture(scope="module")
def ws():
    return compute_workspace(br2_model(), 0.0, SMALL)


def small_config(**changes) -> DQNConfig:
    base = PRESETS["improved"].replace(
        episodes=1000, num_envs=8, hidden=(64, 64), learning_starts=256, buffer_size=20_000,
        batch_size=64, target_update_every=100, max_episode_steps=40, learning_rate=1e-3,
        gradient_steps=2)
    return base.replace(**changes)


class RandomPolicy:
    """A ``Policy`` that picks uniformly among the valid actions."""

    name = "random"
    mask_invalid = True
    lattice = SMALL
    forced = False

    def __init__(self, seed: int = 0):
        self.rng = np.random.default_rng(seed)

    def observe(self, tips_m, i_bend, i_rot, target_m):
        return np.zeros((len(i_bend), 5), dtype=np.float32)

    def greedy_actions(self, obs, valid_mask=None):
        u = self.rng.random((len(obs), 12))
        return np.where(valid_mask, u, -1.0).argmax(axis=1) if valid_mask is not None else \
            u.argmax(axis=1)


def _states_equal(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


@pytest.mark.slow
def test_short_training_beats_random_and_reaches_targets(ws):
    result = train(small_config(seed=3), ws)
    assert result.episodes >= 1000 and result.updates > 1000
    policy = policy_from_result(result, ws.lattice)
    sources, target_idx = draw_pairs(ws, 400, seed=11)
    targets = ws.tips_m[0][target_idx[:, 0], target_idx[:, 1]]
    trained = rollout(policy, ws, sources, targets, max_steps=40)
    random = rollout(RandomPolicy(), ws, sources, targets, max_steps=40)
    optimum = min_actions_within(ws, sources, targets).mean()
    assert trained.reached.mean() >= 0.75
    assert trained.reached.mean() >= random.reached.mean() + 0.25
    assert trained.steps[trained.reached].mean() <= 2.0 * optimum
    assert result.history[-1]["success_rate"] > result.history[0]["success_rate"]


@pytest.mark.slow
def test_same_seed_same_network_other_seed_differs(ws):
    config = small_config(episodes=150, hidden=(32,), learning_starts=64, batch_size=32)
    a, b = train(config, ws), train(config, ws)
    c = train(config.replace(seed=1), ws)
    assert _states_equal(a.q_network.state_dict(), b.q_network.state_dict())
    assert (a.env_steps, a.updates) == (b.env_steps, b.updates)
    assert not _states_equal(a.q_network.state_dict(), c.q_network.state_dict())


@pytest.mark.parametrize("preset", ["improved", "paper"])
def test_checkpoint_resume_is_exact(ws, tmp_path, preset):
    config = PRESETS[preset].replace(episodes=160, num_envs=min(4, PRESETS[preset].num_envs),
                                     hidden=(32,), learning_starts=64, batch_size=32,
                                     buffer_size=500, max_episode_steps=30, checkpoint_every=50)
    if config.target_update_every:
        config = config.replace(target_update_every=20)
    straight = train(config, ws)
    ckpt = tmp_path / "run.pt"
    first = train(config, ws, checkpoint=ckpt, stop_after_episodes=80)
    assert first.stopped_early and ckpt.is_file()
    resumed = train(config, ws, checkpoint=ckpt, resume=ckpt)
    assert _states_equal(straight.q_network.state_dict(), resumed.q_network.state_dict())
    assert (straight.episodes, straight.env_steps, straight.updates) == (
        resumed.episodes, resumed.env_steps, resumed.updates)
    with pytest.raises(ValueError, match="differs"):
        train(config.replace(learning_rate=1e-2), ws, resume=ckpt)


def test_config_is_validated_and_round_trips():
    with pytest.raises(ValueError, match="gamma"):
        DQNConfig(gamma=1.5)
    with pytest.raises(ValueError, match="double"):
        DQNConfig(double=True, target_update_every=0)
    with pytest.raises(ValueError, match="mask_invalid"):
        DQNConfig(mask_invalid=True, limit_rule="terminate")
    for config in PRESETS.values():
        assert DQNConfig.from_dict(config.to_dict()) == config
    improved = PRESETS["improved"]
    assert epsilon_at(improved, 0) == improved.epsilon_start
    assert epsilon_at(improved, improved.episodes) == pytest.approx(improved.epsilon_end)


@pytest.mark.parametrize("changes, expected", [
    ({"num_envs": 10**9}, "num_envs: = 1000000000 must be an integer in [1, 1024]"),
    ({"buffer_size": 10**15}, "buffer_size: = 1000000000000000 must be an integer in "
                              "[batch_size (32), 2000000]"),
    ({"threads": 100_000}, "threads: = 100000 must be an integer in [1, 256]"),
    ({"learning_rate": float("inf")}, "learning_rate: = inf must be a finite number"),
    ({"hidden": (10**9, 10**9)}, "hidden: = (1000000000, 1000000000) must be 1 to 8 layers"),
    ({"hidden": (True, 64)}, "hidden: = (True, 64) must be 1 to 8 layers"),
    ({"hidden": ()}, "hidden: = () must be 1 to 8 layers"),
    ({"episodes": True}, "episodes: = True must be an integer"),
    ({"seed": 2**40}, "seed: = 1099511627776 must be an integer in [0, 2147483647]"),
    ({"normalise_inputs": 1}, "normalise_inputs: = 1 must be true or false"),
    ({"shaping_gamma": float("nan")}, "shaping_gamma: = nan must be a finite number"),
])
def test_every_hyperparameter_is_typed_and_bounded(changes, expected):
    """The config's own validation, so ``br2lab train``, a sweep's variants and a trial read
    back from JSON are held to the same ranges (a bool is never a number)."""
    with pytest.raises(FieldError) as info:
        PRESETS["paper"].replace(**changes)
    assert expected in str(info.value) and info.value.field == next(iter(changes))
    with pytest.raises(FieldError, match="hidden"):         # no silent int(1.5) any more
        DQNConfig.from_dict(PRESETS["paper"].to_dict() | {"hidden": [64.5, 64]})


def test_train_refuses_an_episode_count_past_the_bound_naming_it(capsys):
    """Refused from the config, before the model is read: with the bound broken, the unknown
    model would be the refusal (not a hundred million episodes of training)."""
    from br2lab.cli import main

    with pytest.raises(SystemExit) as info:
        main(["train", "--preset", "paper", "--episodes", "100000000", "--no-evaluate",
              "--model", "no-such-model"])
    assert info.value.code == 2
    assert "episodes: = 100000000 must be an integer in [1, 10000000]" in capsys.readouterr().err


def test_paper_preset_is_the_paper():
    paper = PRESETS["paper"]
    assert paper.hidden == (512, 512, 512) and paper.activation == "tanh"
    assert (paper.learning_rate, paper.loss, paper.episodes) == (0.002, "mse", 5000)
    assert paper.epsilon_start == paper.epsilon_end == 0.1
    assert paper.target_update_every == 0 and not paper.double and paper.n_step == 1
    assert paper.limit_rule == "terminate" and paper.observation == "quantised"
    # the state is read in grid cells (docs/policy.md, deviation "State")
    assert paper.delta_unit_m == paper.mdp_spec().state_grid_m == 0.01


def test_input_normalisation_is_the_same_map_in_any_delta_unit():
    from br2lab.control.policy import QNetwork

    metres = QNetwork((8,), normalise_inputs=True)
    cells = QNetwork((8,), normalise_inputs=True, delta_unit_m=0.01)
    cells.body.load_state_dict(metres.body.state_dict())
    obs_m = torch.tensor([[0.03, -0.05, 0.12, 0.2, 0.9]])
    obs_cells = obs_m * torch.tensor([100.0, 100.0, 100.0, 1.0, 1.0])
    torch.testing.assert_close(cells(obs_cells), metres(obs_m))
    torch.testing.assert_close(metres.input_scale, torch.tensor([10.0, 10.0, 10.0, 2.0, 2.0]))


def _folded_by_queues(steps, num_envs, n, gamma):
    """The n-step folding written the plain way, one Python queue per environment: what
    ``NStepFolder`` must give, transition for transition and bit for bit."""
    queues = [[] for _ in range(num_envs)]
    out = []
    for obs, actions, rewards, next_obs, terminated, truncated, masks in steps:
        batch = []
        for e, queue in enumerate(queues):
            queue.append((obs[e], int(actions[e]), float(rewards[e])))
            ended = terminated[e] or truncated[e]
            while queue and (ended or len(queue) == n):
                ret = sum(gamma ** k * r for k, (_, _, r) in enumerate(queue))
                discount = 0.0 if terminated[e] else gamma ** len(queue)
                batch.append((queue[0][0], queue[0][1], ret, next_obs[e], discount, masks[e]))
                queue.pop(0)
                if not ended:
                    break
        out.append(batch)
    return out


@pytest.mark.parametrize("n", [1, 3])
def test_nstep_folding_matches_per_environment_queues(n):
    from br2lab.learning.dqn import NStepFolder

    rng = np.random.default_rng(5)
    num_envs, gamma = 6, 0.97
    steps = []
    for _ in range(200):
        ends = rng.random((2, num_envs)) < 0.15
        steps.append((rng.standard_normal((num_envs, 5)).astype(np.float32),
                      rng.integers(0, 12, num_envs), rng.standard_normal(num_envs) * 50,
                      rng.standard_normal((num_envs, 5)).astype(np.float32),
                      ends[0], ends[1] & ~ends[0], rng.random((num_envs, 12)) < 0.8))
    folder = NStepFolder(num_envs, n, gamma)
    expected = _folded_by_queues(steps, num_envs, n, gamma)
    for step, want in zip(steps, expected):
        got = folder.push(*step)
        if not want:
            assert got is None
            continue
        o, a, r, no, d, m = got
        assert len(a) == len(want)
        for i, (wo, wa, wr, wno, wd, wm) in enumerate(want):
            np.testing.assert_array_equal(o[i], wo)
            np.testing.assert_array_equal(no[i], wno)
            np.testing.assert_array_equal(m[i], wm)
            assert a[i] == wa and r[i] == np.float32(wr) and d[i] == np.float32(wd)
    restored = NStepFolder(num_envs, n, gamma)
    restored.load_state(folder.state())
    assert restored.state().__repr__() == folder.state().__repr__()
