"""The planner: limits on every step, halves and mirroring, venting before a switch,
reachability."""

from __future__ import annotations

import numpy as np
import pytest

from br2lab.control.oracle import min_actions
from br2lab.control.planner import PlanError, Planner, PressurePlan
from br2lab.physics.modelfile import load_model
from tests.br2 import MAX_KPA


@pytest.fixture(scope="module")
def planner():
    return Planner(load_model().model)


def lattice_tips(planner, load_g, picks, half=0):
    ws = planner.workspace(load_g)
    return [ws.tips_m[half][b, r] for b, r in picks]


PICKS = [(14, 8), (44, 0), (46, 15), (36, 18), (5, 27), (50, 28)]


@pytest.mark.parametrize("method", ["exact", "policy"])
@pytest.mark.parametrize("load_g", [0.0, 12.0])
def test_lattice_waypoints_are_reached_within_limits(planner, method, load_g):
    targets = lattice_tips(planner, load_g, PICKS)
    plan = planner.plan(targets, load_g, method=method)
    for s in plan.steps:
        assert 0.0 <= s.kpa["bend"] <= MAX_KPA["bend"] + 1e-9
        assert 0.0 <= s.kpa["rot1"] <= MAX_KPA["rot1"] + 1e-9
        assert 0.0 <= s.kpa["rot2"] <= MAX_KPA["rot2"] + 1e-9
        assert s.kpa["rot1"] == 0.0 or s.kpa["rot2"] == 0.0
    for w in plan.waypoints:
        assert w.reachable and w.nearest_distance_m < 1e-9
        assert w.predicted_error_m <= 0.01 + 1e-9
        assert w.n_steps >= 1
    assert [w.first_step for w in plan.waypoints] == sorted(w.first_step for w in plan.waypoints)
    assert sum(w.n_steps for w in plan.waypoints) == len(plan.steps)


def test_exact_plan_is_shortest_and_lands_on_the_waypoint(planner):
    targets = lattice_tips(planner, 0.0, PICKS)
    plan = planner.plan(targets, 0.0, method="exact")
    previous = (0, 0)
    for w, pick in zip(plan.waypoints, PICKS):
        assert w.predicted_error_m < 1e-9
        assert w.n_steps == max(1, int(min_actions(previous, pick)))
        previous = pick


def test_steps_move_by_the_papers_actions(planner):
    plan = planner.plan(lattice_tips(planner, 0.0, PICKS), 0.0, method="exact")
    lat = planner.lattice
    prev = np.zeros(3)
    for s in plan.steps:
        now = np.array([s.kpa["bend"], s.kpa["rot1"], s.kpa["rot2"]])
        delta = now - prev
        moved = np.flatnonzero(np.abs(delta) > 1e-9)
        if s.kind == "hold":
            assert moved.size == 0
        else:
            assert moved.size == 1
            unit = lat.axes[0].step_kpa if moved[0] == 0 else lat.axes[1].step_kpa
            assert round(abs(delta[moved[0]]) / unit, 6) in (1.0, 2.0, 4.0)
        prev = now


def test_other_half_is_planned_mirrored_on_rot2(planner):
    ws = planner.workspace(0.0)
    left = ws.tips_m[0][30, 20]
    right = ws.tips_m[1][30, 20]
    assert left[1] < 0 < right[1]
    a = planner.plan([left], 0.0, method="exact")
    b = planner.plan([right], 0.0, method="exact")
    assert a.waypoints[0].half == "rot1" and b.waypoints[0].half == "rot2"
    for sa, sb in zip(a.steps, b.steps, strict=True):
        a_kpa, b_kpa = sa.kpa, sb.kpa
        assert (a_kpa["bend"], a_kpa["rot1"], a_kpa["rot2"]) == \
            (b_kpa["bend"], b_kpa["rot2"], b_kpa["rot1"])
        assert np.allclose(sa.predicted_tip_m, np.array(sb.predicted_tip_m) * [1, -1, 1])
    assert b.waypoints[0].predicted_error_m < 1e-9


def test_switching_halves_vents_the_old_rot_first(planner):
    ws = planner.workspace(0.0)
    plan = planner.plan([ws.tips_m[0][30, 20], ws.tips_m[1][10, 12]], 0.0, method="exact")
    second = [s for s in plan.steps if s.waypoint == 1]
    vents = [s for s in second if s.kind == "vent"]
    assert vents and vents[-1].kpa["rot1"] == 0.0
    assert all(s.kpa["rot2"] == 0.0 for s in vents)
    first_rot2 = next(i for i, s in enumerate(second) if s.kpa["rot2"] > 0)
    assert all(s.kpa["rot1"] == 0.0 for s in second[first_rot2:])
    assert plan.waypoints[1].predicted_error_m < 1e-9


def test_unreachable_waypoint_reports_its_nearest_point(planner):
    far = [0.25, 0.0, -0.05]      # beside the arm, beyond its 137 degree bend
    plan = planner.plan([far], 0.0, method="exact")
    w = plan.waypoints[0]
    assert not w.reachable
    ws = planner.workspace(0.0)
    distance = np.min(np.linalg.norm(ws.points - np.array(far), axis=1))
    assert w.nearest_distance_m == pytest.approx(distance, abs=1e-9)
    assert np.linalg.norm(np.array(w.nearest_reachable_m) - far) == pytest.approx(distance)
    assert w.predicted_error_m == pytest.approx(distance, abs=1e-9)


def test_load_shrinks_what_is_reachable(planner):
    top = planner.workspace(0.0).tips_m[0][50, 28]   # the extreme corner at 0 g
    assert planner.plan([top], 0.0, method="exact").waypoints[0].reachable
    assert not planner.plan([top], 18.0, method="exact").waypoints[0].reachable


def test_plan_round_trips_and_rechecks_limits(planner):
    plan = planner.plan(lattice_tips(planner, 0.0, PICKS[:2]), 0.0, method="exact")
    again = PressurePlan.from_dict(plan.to_dict())
    assert again == plan
    data = plan.to_dict()
    data["steps"][0]["pressures_kpa"]["bend"] = MAX_KPA["bend"] + 0.01
    with pytest.raises(ValueError, match="bend"):
        PressurePlan.from_dict(data).check_limits()
    data = plan.to_dict()
    data["steps"][0]["pressures_kpa"].update(rot1=10.0, rot2=10.0)
    with pytest.raises(ValueError):
        PressurePlan.from_dict(data).check_limits()


def test_a_stored_plan_of_the_first_waves_reads_its_pressures_from_its_aliases(planner):
    plan = planner.plan(lattice_tips(planner, 0.0, PICKS[:2]), 0.0, method="exact")
    data = plan.to_dict()
    for row in [*data["steps"], *data["waypoints"]]:
        assert row["pressures_kpa"] == {c: row[f"{c}_kpa"] for c in ("bend", "rot1", "rot2")}
        del row["pressures_kpa"]                # as the run stores of the first waves hold it
    assert PressurePlan.from_dict(data) == plan
    data["steps"][0]["bend_kpa"] = MAX_KPA["bend"] + 0.01
    with pytest.raises(ValueError, match="bend"):
        PressurePlan.from_dict(data).check_limits()


@pytest.mark.parametrize("waypoints, load_g, method, field", [
    ([], 0.0, "exact", "waypoints"),
    ([[0.0, 0.0]], 0.0, "exact", "waypoints"),
    ([[0.0, 0.0, float("nan")]], 0.0, "exact", "waypoints[0]"),
    ([[0.1, 0.0, -0.2], [3.0, 0.0, 0.0]], 0.0, "exact", "waypoints[1]"),
    ([[0.1, 0.0, -0.2]] * 1001, 0.0, "exact", "waypoints"),
    ([[0.1, 0.0, -0.2]], -1.0, "exact", "load_g"),
    ([[0.1, 0.0, -0.2]], 51.0, "exact", "load_g"),
    ([[0.1, 0.0, -0.2]], 0.0, "magic", "method"),
])
def test_bad_input_names_the_field(planner, waypoints, load_g, method, field):
    with pytest.raises(PlanError) as info:
        planner.plan(waypoints, load_g, method=method)
    assert info.value.field == field


def test_unknown_policy_is_refused_with_the_known_names(planner):
    from br2lab.control.policy import list_policies

    with pytest.raises(PlanError) as info:
        planner.plan([[0.1, 0.0, -0.2]], 0.0, policy="no-such-policy")
    assert info.value.field == "policy"
    assert list_policies()[0]["name"] in info.value.message


def test_a_continuous_finish_reaches_targets_between_the_lattice_points(planner):
    from tests.br2 import br2_model, kpa

    rng = np.random.default_rng(8)
    bend, rot = rng.uniform(30, 170, 6), rng.uniform(5, 190, 6)
    half = np.arange(6) % 2
    for model in (planner.model, br2_model(2)):                  # nominal, and one with play
        targets = model.tip_positions(kpa(bend, rot * (half == 0), rot * (half == 1)), 6.0)
        lattice = Planner(model).plan(targets, 6.0, method="exact")
        plan = Planner(model).plan(targets, 6.0, method="exact", continuous=True)
        assert plan.meta == {"continuous": True}
        assert max(w.predicted_error_m for w in plan.waypoints) < 5e-5
        assert max(w.predicted_error_m for w in lattice.waypoints) > 1e-3
        for s in plan.steps:
            assert all(0.0 <= s.kpa[k] <= MAX_KPA[k] for k in MAX_KPA)
            assert not (s.kpa["rot1"] > 0 and s.kpa["rot2"] > 0)
        plays = bool(np.any(model.arm.plays_kpa))
        kinds = [s.kind for s in plan.steps]
        assert ("approach" in kinds) == plays
        if plays:           # every finish is approached from below: the play holds it low
            for w in plan.waypoints:
                approach, finish = plan.steps[w.last_step - 1], plan.steps[w.last_step]
                assert approach.kind == "approach" and all(
                    approach.kpa[k] < finish.kpa[k] or finish.kpa[k] == 0 for k in MAX_KPA)


@pytest.mark.parametrize("seed", [None, 2])            # nominal, and a fitted-like arm with play
def test_an_adopted_plan_keeps_what_it_was_planned_with_and_its_predictions(seed):
    """Issue 22: ``POST /runs {plan: <the /plan reply>}`` re-predicted a continuous plan without
    its path (``tip_positions`` where ``plan`` used ``tip_path``) and set its meta to
    ``{'adopted': True}``: the report's predicted column was not the plan's (Table II at 12 g,
    waypoint 4: 0.02 cm planned, 0.81 cm reported)."""
    from br2lab.service.schemas import PAPER_WAYPOINTS
    from tests.br2 import br2_model

    model = load_model().model if seed is None else br2_model(seed)
    planner = Planner(model)
    plan = planner.plan(PAPER_WAYPOINTS, 12.0, method="exact", continuous=True,
                        tolerance_m=0.02)
    adopted = planner.adopt(plan.to_dict())
    assert adopted.meta == {"continuous": True, "adopted": True}
    assert adopted.tolerance_m == 0.02 and adopted.model_hash == plan.model_hash
    for ours, theirs in zip(adopted.steps, plan.steps):
        assert ours.predicted_tip_m == pytest.approx(theirs.predicted_tip_m, abs=1e-7)
    for ours, theirs in zip(adopted.waypoints, plan.waypoints):
        assert ours.predicted_error_m == pytest.approx(theirs.predicted_error_m, abs=1e-7)
        assert ours.on_target == theirs.on_target
    assert adopted.warnings == plan.warnings
