"""The environment's specification: spaces, rewards of eq. (1), termination against truncation,
limits, reset options, determinism, and the batched twin equal to the single env step by step."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from br2lab.control.mdp import ACTION_STEPS, MDPSpec, observe, to_rot1_half
from br2lab.learning.env import BR2LatticeEnv, BR2LatticeVectorEnv
from br2lab.physics.workspace import Lattice, compute_workspace
from tests.br2 import BR2, br2_model


@pytest.fixture(scope="module")
def ws():
    return compute_workspace(br2_model(), 0.0,
                             Lattice.from_arm(BR2).resized({"bend": 11, "rot": 9}))


def _action(db, dr):
    return int(np.flatnonzero((ACTION_STEPS[:, 0] == db) & (ACTION_STEPS[:, 1] == dr))[0])


PAPER_SPEC = MDPSpec(observation="quantised", delta_unit_m=0.01)
"""The paper preset's observation: the quantised tip - target in whole grid cells."""


@pytest.mark.parametrize("spec", [MDPSpec(), MDPSpec(observation="quantised"),
                                  MDPSpec(limit_rule="mask"), PAPER_SPEC,
                                  MDPSpec(delta_unit_m=0.01)])
def test_check_env_passes_with_warnings_as_errors(ws, spec):
    env = gym.make("BR2Lattice-v0", workspace=ws, spec=spec).unwrapped
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env)


def test_step_reward_is_eq_1(ws):
    env = BR2LatticeEnv(ws)
    far = ws.tips_m[0][10, 8]
    env.reset(seed=0, options={"source": (2, 2), "target_m": far})
    e0 = np.linalg.norm(ws.tips_m[0][2, 2] - far)
    _, reward, terminated, truncated, info = env.step(_action(1, 0))
    e1 = np.linalg.norm(ws.tips_m[0][3, 2] - far)
    assert not terminated and not truncated
    assert reward == pytest.approx(-2.0 + (e0 - e1) / 0.01)
    assert info["error_m"] == pytest.approx(e1)


def test_boundary_penalty_near_upper_limit(ws):
    env = BR2LatticeEnv(ws)
    target = ws.tips_m[0][0, 0] + np.array([0.0, 0.0, 0.2])  # unreachable, never terminates
    env.reset(options={"source": (8, 3), "target_m": target})
    e0 = info_error = np.linalg.norm(ws.tips_m[0][8, 3] - target)
    _, reward, *_ = env.step(_action(1, 0))  # to i_bend 9 = bend_count - 2: within 1 step
    e1 = np.linalg.norm(ws.tips_m[0][9, 3] - target)
    assert reward == pytest.approx(-2.0 + (e0 - e1) / 0.01 - 1.0)
    assert info_error > 0


def test_success_terminates_with_plus_100(ws):
    env = BR2LatticeEnv(ws)
    env.reset(options={"source": (4, 4), "target": (5, 4)})
    _, reward, terminated, truncated, info = env.step(_action(1, 0))
    assert (reward, terminated, truncated, info["reached"]) == (100.0, True, False, True)


def test_limit_terminates_with_minus_100_and_keeps_pressures(ws):
    env = BR2LatticeEnv(ws)
    env.reset(options={"source": (9, 0), "target": (0, 0)})
    _, reward, terminated, truncated, info = env.step(_action(4, 0))
    assert (reward, terminated, truncated) == (-100.0, True, False)
    assert tuple(info["index"]) == (9, 0)
    assert not info["action_mask"][_action(4, 0)] and info["action_mask"][_action(1, 0)]


def test_mask_rule_makes_invalid_actions_a_costly_no_op(ws):
    env = BR2LatticeEnv(ws, spec=MDPSpec(limit_rule="mask", boundary_penalty=0.0))
    env.reset(options={"source": (0, 0), "target": (10, 8)})
    _, reward, terminated, _, info = env.step(_action(-1, 0))
    assert not terminated and reward == pytest.approx(-2.0)
    assert tuple(info["index"]) == (0, 0)


def test_truncation_comes_from_the_time_limit_not_the_env(ws):
    env = gym.make("BR2Lattice-v0", workspace=ws, spec=MDPSpec(limit_rule="mask"),
                   max_episode_steps=5)
    env.reset(options={"source": (0, 0), "target_m": (0.0, 0.0, 0.0)})  # unreachable
    flags = [env.step(_action(-1, 0))[2:4] for _ in range(5)]
    assert flags[:4] == [(False, False)] * 4 and flags[4] == (False, True)


def test_reset_options_are_validated(ws):
    env = BR2LatticeEnv(ws)
    with pytest.raises(ValueError, match="source"):
        env.reset(options={"source": (11, 0)})
    with pytest.raises(ValueError, match="unknown"):
        env.reset(options={"goal": (1, 1)})
    with pytest.raises(ValueError, match="within"):
        env.reset(options={"target_m": (1.0, 0.0, 0.0)})
    with pytest.raises(ValueError, match="action"):
        env.reset(seed=0)
        env.step(12)


def test_random_pairs_start_apart_and_are_seeded(ws):
    a, b = BR2LatticeEnv(ws), BR2LatticeEnv(ws)
    for seed in range(20):
        oa, ia = a.reset(seed=seed)
        ob, ib = b.reset(seed=seed)
        np.testing.assert_array_equal(oa, ob)
        assert ia["error_m"] > 0.01 and not ia["reached"]


def test_two_envs_same_seed_are_identical_for_50_steps(ws):
    a, b = BR2LatticeEnv(ws), BR2LatticeEnv(ws)
    a.reset(seed=7)
    b.reset(seed=7)
    a.action_space.seed(3)
    b.action_space.seed(3)
    for _ in range(50):
        act = a.action_space.sample()
        assert act == b.action_space.sample()
        ra, rb = a.step(act), b.step(act)
        np.testing.assert_array_equal(ra[0], rb[0])
        assert ra[1:4] == rb[1:4]
        if ra[2]:
            a.reset(seed=int(act))
            b.reset(seed=int(act))


def test_quantised_observation_is_on_the_1cm_grid(ws):
    spec = MDPSpec(observation="quantised")
    obs = observe(ws.tips_m[0], np.arange(11), np.full(11, 4), np.array([0.05, -0.013, -0.2]),
                  ws.lattice, spec)
    np.testing.assert_allclose(obs[:, :3] / 0.01, np.rint(obs[:, :3] / 0.01), atol=1e-4)
    np.testing.assert_allclose(obs[:, 3], np.arange(11) / 10)


def test_delta_unit_divides_tip_minus_target(ws):
    target = np.array([0.05, -0.013, -0.2])
    ib, ir = np.arange(11), np.full(11, 4)
    delta_m = ws.tips_m[0][ib, ir] - target
    metres = observe(ws.tips_m[0], ib, ir, target, ws.lattice, MDPSpec(observation="quantised"))
    cells = observe(ws.tips_m[0], ib, ir, target, ws.lattice, PAPER_SPEC)
    # the paper preset observes whole grid cells, exactly integers, the old observation x 100
    np.testing.assert_array_equal(cells[:, :3], np.rint(delta_m / 0.01))
    np.testing.assert_allclose(cells[:, :3], metres[:, :3] * 100, atol=1e-4)
    np.testing.assert_array_equal(cells[:, 3:], metres[:, 3:])
    # the default is metres, unchanged; the continuous state is divided too
    continuous = observe(ws.tips_m[0], ib, ir, target, ws.lattice, MDPSpec(delta_unit_m=0.01))
    np.testing.assert_allclose(continuous[:, :3], delta_m / 0.01, rtol=1e-6)
    assert MDPSpec().delta_unit_m == 1.0
    with pytest.raises(ValueError, match="delta_unit_m"):
        MDPSpec(delta_unit_m=0.0)


def test_paper_preset_observes_grid_cells(ws):
    from br2lab.learning.dqn import PRESETS

    spec = PRESETS["paper"].mdp_spec()
    assert spec.observation == "quantised" and spec.delta_unit_m == 0.01 == spec.state_grid_m
    assert PRESETS["improved"].mdp_spec().delta_unit_m == 1.0
    env = BR2LatticeEnv(ws, spec=spec)
    obs, info = env.reset(seed=3)
    delta_cells = (ws.tips_m[0][tuple(info["index"])] - info["target_m"]) / 0.01
    np.testing.assert_array_equal(obs[:3], np.rint(delta_cells).astype(np.float32))
    assert env.observation_space.contains(obs) and env.observation_space.high[0] == 100.0


@pytest.mark.parametrize("spec", [MDPSpec(), MDPSpec(limit_rule="mask", observation="quantised"),
                                  PAPER_SPEC])
def test_vector_twin_equals_single_env_step_by_step(ws, spec):
    n = 6
    vec = BR2LatticeVectorEnv(n, ws, spec=spec, max_episode_steps=1000, autoreset=False)
    singles = [BR2LatticeEnv(ws, spec=spec) for _ in range(n)]
    rng = np.random.default_rng(0)
    sources = rng.integers(0, [11, 9], size=(n, 2))
    targets = rng.integers(0, [11, 9], size=(n, 2))
    obs, _ = vec.reset(options={"source": sources, "target": targets})
    for env, s, t, o in zip(singles, sources, targets, obs):
        np.testing.assert_array_equal(env.reset(options={"source": s, "target": t})[0], o)
    done = np.zeros(n, dtype=bool)
    for _ in range(40):
        actions = rng.integers(0, 12, size=n)
        vo, vr, vterm, vtrunc, vinfo = vec.step(actions)
        for i, env in enumerate(singles):
            if done[i]:
                assert vr[i] == 0.0 and not vterm[i]
                continue
            so, sr, sterm, strunc, sinfo = env.step(actions[i])
            np.testing.assert_array_equal(vo[i], so)
            assert vr[i] == pytest.approx(sr, abs=1e-12)
            assert (vterm[i], vtrunc[i]) == (sterm, strunc)
            np.testing.assert_array_equal(vinfo["action_mask"][i], sinfo["action_mask"])
            done[i] = sterm
        if done.all():
            break


def test_vector_env_autoresets_and_truncates(ws):
    vec = BR2LatticeVectorEnv(4, ws, spec=MDPSpec(limit_rule="mask"), max_episode_steps=3)
    vec.reset(seed=1, options={"source": np.zeros((4, 2), int),
                               "target_m": np.tile([0.0, 0.0, 0.0], (4, 1))})
    for step in range(3):
        _, _, term, trunc, info = vec.step(np.full(4, 2))  # bend -1 at 0: a no-op
    assert trunc.all() and not term.any() and info["_final_obs"].all()
    assert (vec.steps == 0).all()


def test_mirror_to_rot1_half(ws):
    target, half = to_rot1_half(np.array([[0.1, 0.05, -0.2], [0.1, -0.05, -0.2]]))
    np.testing.assert_array_equal(half, [1, 0])
    np.testing.assert_allclose(target[:, 1], [-0.05, -0.05])
    assert ws.tips_m[0][..., 1].max() <= 1e-12 and ws.tips_m[1][..., 1].min() >= -1e-12
    np.testing.assert_allclose(ws.tips_m[1][..., 1], -ws.tips_m[0][..., 1], atol=1e-9)


@pytest.mark.parametrize("spec", [MDPSpec(), PAPER_SPEC])
def test_vector_twin_with_autoreset_replays_in_single_envs(ws, spec):
    """The training path: ended rows are replaced in the same step; each episode, replayed from
    the pair the vector env drew, gives the same rewards, ends and final observation."""
    n, limit = 5, 12
    vec = BR2LatticeVectorEnv(n, ws, spec=spec, max_episode_steps=limit)
    _, info = vec.reset(seed=4)
    from gymnasium.wrappers import TimeLimit

    singles = [TimeLimit(BR2LatticeEnv(ws, spec=spec), limit) for _ in range(n)]

    def restart(i, index, target_m):
        singles[i].reset(options={"source": tuple(int(v) for v in index),
                                  "target_m": np.asarray(target_m)})

    for i in range(n):
        restart(i, info["index"][i], info["target_m"][i])
    rng = np.random.default_rng(5)
    ended = 0
    for _ in range(80):
        actions = rng.integers(0, 12, size=n)
        vo, vr, vterm, vtrunc, vinfo = vec.step(actions)
        for i, env in enumerate(singles):
            so, sr, sterm, strunc, _ = env.step(actions[i])
            assert vr[i] == pytest.approx(sr, abs=1e-12)
            # TimeLimit also flags truncation on a terminating last step; the twin keeps them apart
            assert (bool(vterm[i]), bool(vtrunc[i])) == (sterm, strunc and not sterm)
            if sterm or strunc:
                ended += 1
                assert vinfo["_final_obs"][i]
                np.testing.assert_array_equal(vinfo["final_obs"][i], so)
                restart(i, vinfo["index"][i], vinfo["target_m"][i])
                np.testing.assert_array_equal(env.unwrapped._obs(), vo[i])
            else:
                np.testing.assert_array_equal(vo[i], so)
    assert ended >= n              # every row went through at least one reset
