"""The oracle: the closed form against breadth-first search, shortest paths, nearest reachable
points against brute force, and the fair optimum (fewest actions to within a tolerance)."""

from __future__ import annotations

import numpy as np
import pytest

from br2lab.control.mdp import ACTION_STEPS
from br2lab.control.oracle import (
    axis_min_actions,
    bfs_min_actions,
    exact_plan,
    min_actions,
    min_actions_within,
    nearest_reachable,
    shortest_path,
)
from br2lab.physics.workspace import Lattice, compute_workspace
from tests.br2 import BR2, br2_model


@pytest.fixture(scope="module")
def ws():
    return compute_workspace(br2_model(), 6.0,
                             Lattice.from_arm(BR2).resized({"bend": 12, "rot": 7}))


@pytest.mark.parametrize("shape", [(5, 5), (9, 2), (21, 13), (51, 29)])
def test_closed_form_equals_bfs(shape):
    rng = np.random.default_rng(shape[0])
    ib, ir = np.meshgrid(np.arange(shape[0]), np.arange(shape[1]), indexing="ij")
    grid = np.stack([ib, ir], axis=-1)
    sources = [(0, 0), (shape[0] - 1, shape[1] - 1)]
    sources += [tuple(rng.integers(0, shape)) for _ in range(4)]
    for source in sources:
        np.testing.assert_array_equal(min_actions(np.array(source), grid),
                                      bfs_min_actions(shape, source))


def test_axis_formula_values():
    np.testing.assert_array_equal(axis_min_actions(np.arange(10)), [0, 1, 1, 2, 1, 2, 2, 3, 2, 3])
    assert axis_min_actions(-7) == 3


def test_shortest_path_is_shortest_and_stays_on_the_lattice():
    rng = np.random.default_rng(1)
    for _ in range(200):
        s, t = rng.integers(0, [51, 29], size=(2, 2))
        actions = shortest_path(s, t)
        assert len(actions) == min_actions(s, t)
        points = s + np.cumsum(ACTION_STEPS[actions], axis=0) if actions else s[None]
        assert np.all(points >= 0) and np.all(points < [51, 29])
        np.testing.assert_array_equal(points[-1], t)


def test_nearest_reachable_matches_brute_force(ws):
    rng = np.random.default_rng(2)
    targets = rng.uniform([0.0, -0.12, -0.32], [0.2, 0.0, -0.15], size=(50, 3))
    index, distance = nearest_reachable(ws, targets)
    tips = ws.tips_m[0]
    d = np.linalg.norm(tips[None] - targets[:, None, None], axis=-1).reshape(50, -1)
    np.testing.assert_allclose(distance, d.min(axis=1))
    np.testing.assert_allclose(np.linalg.norm(tips[index[:, 0], index[:, 1]] - targets, axis=1),
                               distance)


def test_min_actions_within_is_the_bfs_minimum_over_the_tolerance_ball(ws):
    rng = np.random.default_rng(3)
    tips = ws.tips_m[0]
    sources = rng.integers(0, ws.lattice.shape, size=(25, 2))
    targets = tips[rng.integers(0, 12, 25), rng.integers(0, 7, 25)] + rng.normal(0, 0.01, (25, 3))
    got = min_actions_within(ws, sources, targets, tol_m=0.02)
    for s, t, g in zip(sources, targets, got):
        dist = bfs_min_actions(ws.lattice, tuple(s))
        ok = np.linalg.norm(tips - t, axis=-1) <= 0.02
        if ok.any():
            assert g == dist[ok].min()
        else:
            nearest, _ = nearest_reachable(ws, t[None])
            assert g == dist[tuple(nearest[0])]


def test_exact_plan_reaches_the_nearest_point(ws):
    target = ws.tips_m[0][9, 5] + np.array([0.002, 0.0, 0.0])
    plan = exact_plan(ws, (0, 0), target)
    np.testing.assert_array_equal(plan.indices[0], (0, 0))
    np.testing.assert_array_equal(plan.indices[-1], (9, 5))
    assert len(plan.actions) == min_actions((0, 0), (9, 5)) == len(plan.indices) - 1
    assert plan.reachable and plan.error_m == pytest.approx(0.002, abs=1e-6)
    far = exact_plan(ws, (3, 3), (0.0, 0.0, 0.0))
    assert not far.reachable and far.error_m > 0.1
    with pytest.raises(ValueError, match="source"):
        exact_plan(ws, (12, 0), target)


def test_nearest_from_breaks_ties_by_fewest_actions(ws):
    from br2lab.control.oracle import nearest_reachable_from

    home = ws.tips_m[0][0, 0]  # every point at zero bending has this tip
    index, distance = nearest_reachable_from(ws, [(0, 5), (3, 6)], np.stack([home, home]))
    np.testing.assert_array_equal(index, [(0, 5), (0, 6)])
    np.testing.assert_allclose(distance, 0.0, atol=1e-12)
    plan = exact_plan(ws, (0, 5), home)
    assert len(plan.actions) == 0 and plan.reachable
