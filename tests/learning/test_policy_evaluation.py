"""Evaluation: the rollout's contract (paths, steps, errors, stop rule for unreachable targets),
the baselines against the oracle, Table I's bins, and the `evaluate` command's JSON schema."""

from __future__ import annotations

import json

import numpy as np
import pytest

from br2lab.cli import main
from br2lab.control.mdp import ACTION_STEPS, valid_actions
from br2lab.control.oracle import min_actions, nearest_reachable
from br2lab.control.rollout import rollout
from br2lab.learning.artifact import policy_from_result, save_policy
from br2lab.learning.dqn import PRESETS, train
from br2lab.learning.evaluation import (
    draw_pairs,
    exact_rollouts,
    greedy_lookahead,
    summarise,
    wilson_interval,
)
from br2lab.physics.modelfile import load_model
from br2lab.physics.workspace import Lattice, compute_workspace
from tests.br2 import BR2, br2_model

SMALL = Lattice.from_arm(BR2).resized({"bend": 11, "rot": 9}, {"bend": 70.0, "rot": 120.0})

NOMINAL = load_model().model
"""The shipped model file's model: what the shipped policies were trained on."""


@pytest.fixture(scope="module")
def setup():
    model = br2_model()
    ws = compute_workspace(model, 0.0, SMALL)
    config = PRESETS["improved"].replace(episodes=300, num_envs=8, hidden=(32, 32),
                                         learning_starts=128, batch_size=64, buffer_size=5000,
                                         max_episode_steps=30, target_update_every=50)
    result = train(config, ws)
    return model, ws, result, policy_from_result(result, SMALL, "small")


def _check_paths(ws, r, sources, targets):
    for path, steps, err, src, tgt in zip(r.paths, r.steps, r.final_error_m, sources, targets):
        assert path.shape == (steps + 1, 2)
        np.testing.assert_array_equal(path[0], src)
        moves = np.diff(path, axis=0)
        for (b, rr), move in zip(path[:-1], moves):
            ok = np.flatnonzero((ACTION_STEPS == move).all(axis=1))
            assert ok.size == 1 and valid_actions(b, rr, ws.lattice)[ok[0]]
        tip = ws.tips_m[0][path[-1][0], path[-1][1]]
        assert err == pytest.approx(np.linalg.norm(tip - tgt))
    np.testing.assert_array_equal(r.reached, r.final_error_m <= 0.01)


def test_rollout_contract_on_lattice_and_unreachable_targets(setup):
    _, ws, _, policy = setup
    sources, target_idx = draw_pairs(ws, 200, seed=5)
    targets = ws.tips_m[0][target_idx[:, 0], target_idx[:, 1]]
    r = rollout(policy, ws, sources, targets, max_steps=30)
    _check_paths(ws, r, sources, targets)
    far = np.tile([0.0, 0.05, -0.1], (20, 1))  # nowhere near the arm
    u = rollout(policy, ws, sources[:20], far, max_steps=60)
    _check_paths(ws, u, sources[:20], far)
    _, floor = nearest_reachable(ws, far)
    assert not u.reached.any() and (u.final_error_m >= floor - 1e-12).all()
    assert (u.steps < 60).all()  # stops when the error stops improving, not at the limit
    with pytest.raises(ValueError, match="sources"):
        rollout(policy, ws, np.array([[11, 0]]), targets[:1])
    with pytest.raises(ValueError, match="targets_m"):
        rollout(policy, ws, sources[:2], targets[:1])


def test_baselines_against_the_oracle(setup):
    _, ws, _, _ = setup
    sources, target_idx = draw_pairs(ws, 300, seed=6)
    targets = ws.tips_m[0][target_idx[:, 0], target_idx[:, 1]]
    exact = exact_rollouts(ws, sources, targets)
    _check_paths(ws, exact, sources, targets)
    assert exact.reached.all()
    assert (exact.steps <= min_actions(sources, target_idx)).all()
    np.testing.assert_array_equal(exact.steps, [len(p) - 1 for p in exact.paths])
    greedy = greedy_lookahead(ws, sources, targets)
    _check_paths(ws, greedy, sources, targets)
    for path, target in zip(greedy.paths, targets):      # every greedy step improves
        errors = [np.linalg.norm(ws.tips_m[0][b, r] - target) for b, r in path]
        assert (np.diff(errors) < 0).all()


def test_summary_bins_and_interval():
    from br2lab.control.rollout import Rollouts

    err = np.array([0.0, 0.014, 0.015, 0.02, 0.029, 0.03, 0.2])
    r = Rollouts(paths=[np.zeros((1, 2))] * 7, steps=np.arange(7), final_error_m=err,
                 reached=err <= 0.01, hit_limit=np.zeros(7, bool))
    s = summarise(r, np.full(7, 2))
    assert (s["le_1_5cm"], s["between_1_5_and_3cm"], s["ge_3cm"]) == (3, 2, 2)
    assert s["mean_steps"] == 3.0 and s["steps_ratio"] == 1.5
    lo, hi = wilson_interval(9730, 10000)
    assert lo < 0.973 < hi and hi - lo == pytest.approx(0.0064, abs=0.0005)


@pytest.mark.slow
def test_evaluate_command_writes_the_json_schema(setup, tmp_path, monkeypatch, capsys):
    model, ws, result, _ = setup
    save_policy(tmp_path / "pol" / "small", result, ws, model)
    monkeypatch.setenv("BR2LAB_POLICY_DIR", str(tmp_path / "pol"))
    out = tmp_path / "t1.json"
    assert main(["evaluate", "--policy", "small", "--loads", "0,18", "--trajectories", "300",
                 "--seed", "2", "--json", str(out), "--update-card",
                 "--plots", str(tmp_path / "figs")]) == 0
    assert (tmp_path / "figs" / "fig3.png").stat().st_size > 10_000
    assert (tmp_path / "figs" / "fig4.png").stat().st_size > 10_000
    data = json.loads(out.read_text())
    assert set(data) == {"0", "18"}
    for key, row in data.items():
        for field in ("n", "le_1_5cm", "between_1_5_and_3cm", "ge_3cm", "success_rate",
                      "mean_steps", "mean_optimal_steps"):
            assert field in row
        assert row["n"] == 300 == row["le_1_5cm"] + row["between_1_5_and_3cm"] + row["ge_3cm"]
        assert row["exact"]["success_rate"] == 1.0 and row["paper"]["n"] == 10000
        assert row["mean_optimal_steps"] <= row["exact"]["mean_steps"]
    card = json.loads((tmp_path / "pol" / "small" / "card.json").read_text())
    assert card["evaluation"]["table_I"]["18"] == data["18"]
    assert "Table I" in capsys.readouterr().out
    with pytest.raises(SystemExit) as exit_info:
        main(["evaluate", "--policy", "nope"])
    assert exit_info.value.code == 2
    assert "small" in capsys.readouterr().err


def test_trajectory_legs_chain_and_fixed_steps_cost_more(setup):
    from br2lab.learning.evaluation import fig3_waypoints, trajectory_legs

    _, ws, _, policy = setup
    for waypoints in fig3_waypoints(ws.lattice):
        legs = trajectory_legs(policy, ws, waypoints)
        assert [leg["waypoint"] for leg in legs] == [list(w) for w in waypoints]
        assert legs[0]["path"][0] == [0, 0]
        for before, after in zip(legs, legs[1:]):
            assert after["path"][0] == before["path"][-1]
        for leg in legs:
            assert leg["fixed_optimal_steps"] >= leg["optimal_steps"]
            assert leg["steps"] == len(leg["path"]) - 1


def test_train_command_evaluates_the_directory_it_wrote(setup, tmp_path, monkeypatch, capsys):
    """`br2lab train --out NAME` writes ./NAME and must evaluate that policy, not
    policies/NAME of the same name (a bare name given to load_policy is looked up there)."""
    import br2lab.physics.workspace

    model, ws, result, _ = setup
    shipped = tmp_path / "pol"
    save_policy(shipped / "fresh", result, ws, model)  # a decoy of the same name
    decoy = (shipped / "fresh" / "card.json").read_text()
    monkeypatch.setenv("BR2LAB_POLICY_DIR", str(shipped))
    monkeypatch.setattr(br2lab.physics.workspace, "load_workspace",
                        lambda model, load_g, lattice=None, cache_dir=None: ws)
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    assert main(["train", "--preset", "improved", "--episodes", "20", "--out", "fresh",
                 "--trajectories", "20", "--quiet",
                 "--checkpoint", str(tmp_path / "ck.pt")]) == 0
    card = json.loads((work / "fresh" / "card.json").read_text())
    assert card["training"]["episodes"] >= 20
    assert card["evaluation"]["table_I"]["0"]["n"] == 20
    assert (shipped / "fresh" / "card.json").read_text() == decoy
    assert str(work / "fresh") in capsys.readouterr().out


def test_tables_two_three_put_the_exact_planner_beside_the_policy():
    from br2lab.control.policy import load_policy
    from br2lab.learning.evaluation import paper_waypoints_m, waypoint_tables
    from br2lab.physics.workspace import load_workspaces

    policy = load_policy("improved", model=NOMINAL)
    workspaces = load_workspaces(br2_model(), [0.0, 12.0])
    tables = waypoint_tables(policy, br2_model(), workspaces, paper_waypoints_m(workspaces[0.0]))
    for key in ("0", "12"):
        legs = tables[key]["waypoints"]
        assert len(legs) == 4
        for leg in legs:      # the exact planner ends at the nearest reachable point
            assert leg["exact_error_cm"] == pytest.approx(leg["closest_reachable_cm"], abs=1e-3)
            assert leg["exact_steps"] >= 0
    assert all(leg["exact_error_cm"] < 1e-3 for leg in tables["0"]["waypoints"])
    assert [leg["reachable"] for leg in tables["12"]["waypoints"]].count(False) >= 1


def test_evaluates_table_two_is_the_services_plan():
    """One Table II computation: ``evaluate``'s and a plan of the service's published waypoints
    (what a run's report shows as predicted) agree at every load, for both methods."""
    from br2lab.control.planner import Planner
    from br2lab.control.policy import load_policy
    from br2lab.learning.evaluation import paper_waypoints_m, waypoint_tables
    from br2lab.physics.workspace import load_workspaces
    from br2lab.service.schemas import PAPER_WAYPOINTS

    model = br2_model()
    policy = load_policy("paper", model=NOMINAL)
    workspaces = load_workspaces(model, [0.0, 6.0, 12.0])
    assert np.allclose(paper_waypoints_m(workspaces[0.0]), PAPER_WAYPOINTS, atol=1e-6)
    tables = waypoint_tables(policy, model, workspaces, paper_waypoints_m(workspaces[0.0]))
    planner = Planner(model)
    for load, entry in tables.items():
        plans = {m: planner.plan(PAPER_WAYPOINTS, float(load), method=m, policy="paper")
                 for m in ("policy", "exact")}
        for leg, w, x in zip(entry["waypoints"], plans["policy"].waypoints,
                             plans["exact"].waypoints):
            # (legs rounded to 0.001 cm; the published waypoints are the tips to 1 um)
            assert leg["error_cm"] == pytest.approx(100 * w.predicted_error_m, abs=6e-4)
            assert leg["exact_error_cm"] == pytest.approx(100 * x.predicted_error_m, abs=6e-4)
            assert leg["pressures_kpa"] == [round(w.kpa["bend"], 2), round(w.kpa["rot1"], 2)]
            assert leg["reachable"] == w.reachable
