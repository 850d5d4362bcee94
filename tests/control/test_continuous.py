"""The continuous planner (``method = "continuous"``) on the two-segment arm, which has no
lattice: targets the model can reach are reached, within every limit and exclusive group,
a group's old member vented before its new one rises, and on an arm with play each command
approached from below."""

from __future__ import annotations

import numpy as np
import pytest

from br2lab.control.planner import PlanError, Planner
from br2lab.physics.arm import load_arm
from br2lab.physics.model import RodModel
from br2lab.physics.workspace import sample_pressures

pytestmark = pytest.mark.slow

TWO = "br2-two-segment"


@pytest.fixture(scope="module")
def two():
    arm = load_arm(TWO)
    return Planner(RodModel(arm)), arm


def _reachable(arm, count, seed):
    """Pressures the arm can hold (one member per group) and the model's tips there."""
    kpa = sample_pressures(arm, 64, seed=seed)[1:][::7][:count]
    return kpa, RodModel(arm).tip_positions(kpa)


def test_reachable_targets_are_reached_within_every_limit_and_group(two):
    planner, arm = two
    _, targets = _reachable(arm, 3, seed=11)
    plan = planner.plan(targets, 0.0, method="continuous", tolerance_m=0.001)
    assert plan.method == "continuous" and plan.lattice_hash == ""
    assert [w.on_target for w in plan.waypoints] == [True] * 3, plan.warnings
    assert max(w.predicted_error_m for w in plan.waypoints) < 1e-4
    kpa = np.array([arm.vector(s.kpa) for s in plan.steps])
    arm.check_pressures(kpa)                      # limits and exclusive groups, every step
    assert np.allclose(RodModel(arm).tip_positions(kpa[[w.last_step for w in plan.waypoints]]),
                       [w.predicted_tip_m for w in plan.waypoints], atol=1e-9)
    for w in plan.waypoints:
        assert w.pressures_kpa == plan.steps[w.last_step].kpa
    assert planner.plan(targets[:1], 0.0, method="continuous").to_dict()["meta"] == {
        "planner": "continuous"}


def test_a_group_switch_vents_the_old_member_first(two):
    planner, arm = two
    one = dict.fromkeys(arm.channel_names, 0.0) | {"prox_bend": 120.0, "prox_rot1": 90.0}
    other = dict.fromkeys(arm.channel_names, 0.0) | {"prox_bend": 120.0, "prox_rot2": 90.0}
    targets = RodModel(arm).tip_positions(np.array([arm.vector(one), arm.vector(other)]))
    plan = planner.plan(targets, 0.0, method="continuous")
    second = [s for s in plan.steps if s.waypoint == 1]
    assert second[0].kind == "vent" and second[0].kpa["prox_rot1"] == 0.0
    assert second[0].kpa["prox_rot2"] == 0.0                 # nothing of the new one yet
    assert plan.waypoints[1].half.startswith("prox_rot2")
    assert plan.waypoints[1].predicted_error_m < 1e-4


def test_with_play_every_command_is_approached_from_below(two):
    _, arm = two
    played = arm.with_params({"prox_bend.play_kpa": 3.0, "dist_bend.play_kpa": 3.0})
    planner = Planner(RodModel(played))
    _, targets = _reachable(played, 2, seed=5)
    plan = planner.plan(targets, 0.0, method="continuous")
    for w in plan.waypoints:
        steps = plan.steps[w.first_step:w.last_step + 1]
        approach, move = steps[-2], steps[-1]
        assert approach.kind == "approach" and move.kind == "move"
        for c in arm.channel_names:
            assert approach.kpa[c] <= move.kpa[c]
            assert move.kpa[c] <= played.channels[played.index(c)].limit_kpa
        assert w.predicted_error_m < 1e-3                  # the path's own prediction


def test_lattice_methods_are_refused_without_a_lattice(two):
    planner, arm = two
    with pytest.raises(PlanError, match="needs a pressure lattice.*use method continuous") as e:
        planner.plan([[0.1, 0.0, -0.5]], 0.0, method="exact")
    assert e.value.field == "method"
