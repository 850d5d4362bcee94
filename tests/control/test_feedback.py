"""Closed loop on the measured tip: it converges on an arm that is not the model, holds every
correction from below, and never leaves the limits, whatever the arm and the target."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from br2lab.control.controllers import Measurement
from br2lab.control.feedback import Feedback, FeedbackSpec
from br2lab.control.planner import Planner
from br2lab.physics.model import RodModel
from br2lab.physics.modelfile import load_model
from tests.br2 import ACTUATORS, MAX_KPA, br2_model, kpa


@pytest.fixture(scope="module")
def nominal():
    return load_model().model


@pytest.fixture(scope="module")
def planner(nominal):
    return Planner(nominal)


def drive(controller, arm: RodModel, load_g: float, noise_m: float = 0.0, seed: int = 0):
    """Run a controller against an arm without a rig: each setpoint's tip is the arm's along
    the whole path of commands so far (its play included). Returns the setpoints."""
    rng = np.random.default_rng(seed)
    issued, sp = [], controller.first()
    while sp is not None:
        issued.append(sp)
        path = np.array([[s.kpa[k] for k in ACTUATORS] for s in issued])
        tip = arm.tip_path(path, load_g)[-1]
        tip = tip + rng.normal(0.0, noise_m, 3)
        m = Measurement(step=len(issued) - 1, tip_m=tuple(tip), samples_m=(tuple(tip),),
                        source="test")
        sp = controller.next(sp, m if sp.measure or sp.kind == "correction" else None)
        assert len(issued) < 500
    return issued


def errors_by_waypoint(setpoints, plan, arm, load_g):
    out = {w.index: [] for w in plan.waypoints}
    path = np.array([[s.kpa[k] for k in ACTUATORS] for s in setpoints])
    tips = arm.tip_path(path, load_g)
    for i, s in enumerate(setpoints):
        if s.measure:
            out[s.waypoint].append(float(np.linalg.norm(tips[i] - plan.waypoints[s.waypoint]
                                                        .target_m)))
    return out


def reachable_targets(arm: RodModel, n: int, load_g: float, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    bend, rot = rng.uniform(40, 165, n), rng.uniform(20, 180, n)
    half = np.arange(n) % 2
    return arm.tip_positions(kpa(bend, rot * (half == 0), rot * (half == 1)), load_g)


@pytest.mark.slow
def test_closed_loop_reaches_tolerance_on_a_calibrated_model_of_an_arm_with_hysteresis():
    truth = br2_model(11)
    plan = Planner(truth).plan(reachable_targets(truth, 6, 6.0, 1), 6.0, method="exact")
    controller = Feedback(plan, truth, FeedbackSpec(tolerance_m=0.001, max_corrections=3))
    errors = errors_by_waypoint(drive(controller, truth, 6.0), plan, truth, 6.0)
    for w, e in errors.items():
        assert e[-1] <= 0.001, (w, e)             # on the model of the arm: one or two steps
        assert len(e) - 1 <= 3


def test_closed_loop_corrects_centimetres_on_the_nominal_model(nominal, planner):
    truth = br2_model(13)
    plan = planner.plan(reachable_targets(truth, 6, 6.0, 2), 6.0, method="exact")
    controller = Feedback(plan, nominal, FeedbackSpec(tolerance_m=0.002, max_corrections=6))
    errors = errors_by_waypoint(drive(controller, truth, 6.0), plan, truth, 6.0)
    open_loop = np.mean([e[0] for e in errors.values()])
    final = np.mean([e[-1] for e in errors.values()])
    assert open_loop > 0.01 and final < 0.003          # centimetres to a few millimetres


def test_every_measured_correction_holds_its_frees_from_below(nominal, planner):
    truth = br2_model(5)
    plan = planner.plan(reachable_targets(truth, 5, 0.0, 3), 0.0, method="exact")
    setpoints = drive(Feedback(plan, nominal, FeedbackSpec(max_corrections=5)), truth, 0.0)
    corrections = [i for i, s in enumerate(setpoints) if s.kind == "correction"]
    assert corrections
    for i in corrections:
        before, now = setpoints[i - 1].kpa, setpoints[i].kpa
        assert all(before[k] <= now[k] + 1e-9 for k in ACTUATORS), (before, now)
        if setpoints[i - 1].kind == "approach":
            assert any(before[k] < now[k] - 1.0 for k in ACTUATORS)


@pytest.mark.slow
@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), load=st.sampled_from([0.0, 6.0, 18.0]),
       far=st.booleans())
def test_no_correction_ever_leaves_the_limits(nominal, planner, seed, load, far):
    truth = br2_model(seed % 50)
    rng = np.random.default_rng(seed)
    targets = reachable_targets(truth, 3, load, seed)
    if far:                                        # off the workspace: corrections push limits
        targets = targets + rng.normal(0.0, 0.03, targets.shape)
        targets = targets * min(1.0, 0.6 / float(np.linalg.norm(targets, axis=1).max()))
    plan = planner.plan(targets, load, method="exact")
    spec = FeedbackSpec(tolerance_m=0.0005, max_corrections=6)
    for s in drive(Feedback(plan, nominal, spec), truth, load, noise_m=3e-4, seed=seed):
        assert all(0.0 <= s.kpa[k] <= MAX_KPA[k] for k in ACTUATORS), s
        assert not (s.kpa["rot1"] > 0 and s.kpa["rot2"] > 0), s


@pytest.mark.slow
def test_lower_rig_limits_bound_the_corrections_too(nominal, planner):
    truth = br2_model(7, kappa_max_per_m=5.0)                 # needs more bend
    plan = planner.plan(reachable_targets(br2_model(7), 3, 0.0, 4), 0.0,
                        method="exact")
    limits = {"bend": 120.0, "rot1": 150.0, "rot2": 150.0}
    spec = FeedbackSpec(max_corrections=6)
    issued = drive(Feedback(plan, nominal, spec, limits_kpa=limits), truth, 0.0)
    corrections = [s for s in issued if s.kind in ("correction", "approach")]
    assert corrections and all(s.kpa[k] <= limits[k] for s in corrections for k in limits)


def test_the_policy_on_the_measured_tip_moves_on_the_lattice(nominal, planner):
    truth = br2_model(8)
    plan = planner.plan(reachable_targets(truth, 4, 0.0, 5), 0.0, method="policy")
    controller = Feedback(plan, nominal, FeedbackSpec(method="policy", tolerance_m=0.004,
                                                      max_corrections=6),
                          policy=planner.policy(), workspace=planner.workspace(0.0))
    setpoints = drive(controller, truth, 0.0)
    lat = planner.lattice
    for s in setpoints:
        if s.kind == "correction":                 # one lattice action each: lattice pressures
            assert s.kpa["bend"] / lat.axes[0].step_kpa == pytest.approx(
                round(s.kpa["bend"] / lat.axes[0].step_kpa), abs=1e-6)
    errors = errors_by_waypoint(setpoints, plan, truth, 0.0)
    assert np.mean([e[-1] for e in errors.values()]) < np.mean([e[0] for e in errors.values()])


def test_bad_feedback_settings_are_refused_naming_the_field():
    for kwargs, field in (({"tolerance_m": 0.0}, "tolerance_m"), ({"max_corrections": -1},
                          "max_corrections"), ({"method": "magic"}, "method")):
        with pytest.raises(ValueError, match=field):
            FeedbackSpec(**kwargs)


@pytest.mark.slow
def test_closed_loop_runs_a_continuous_plan_with_its_approach_steps():
    truth = br2_model(12)
    plan = Planner(truth).plan(reachable_targets(truth, 4, 6.0, 6), 6.0, method="exact",
                               continuous=True)
    assert any(s.kind == "approach" for s in plan.steps)       # the arm has play: approached
    errors = errors_by_waypoint(drive(Feedback(plan, truth, FeedbackSpec(tolerance_m=0.001)),
                                      truth, 6.0), plan, truth, 6.0)
    assert all(e[0] < 1e-4 and len(e) == 1 for e in errors.values())   # on target, no correction


@pytest.mark.parametrize("seed", [7, 11, 19, 23])
def test_the_policys_corrections_keep_to_lower_rig_limits_too(nominal, planner, seed):
    """A lattice action of the Q-network could take a FREE past a rig file's lowered limit
    (arms 7, 11, 19, 23 with a truthful digitizer): the driver refused that setpoint and the
    run failed in the middle of a correction. Actions past a limit are not taken."""
    truth = br2_model(seed)
    rng = np.random.default_rng(seed)
    limits = {k: round(MAX_KPA[k] * f, 2) for k, f in zip(ACTUATORS, rng.uniform(0.6, 1.0, 3))}
    plan = planner.plan(reachable_targets(truth, 3, 0.0, seed), 0.0, method="policy")
    assert all(s.kpa[k] <= limits[k] for s in plan.steps for k in ACTUATORS)  # runnable
    controller = Feedback(plan, nominal, FeedbackSpec(method="policy", tolerance_m=0.0002,
                                                      max_corrections=8),
                          limits_kpa=limits, policy=planner.policy(),
                          workspace=planner.workspace(0.0))
    issued = drive(controller, truth, 0.0)
    assert any(s.kind == "correction" for s in issued)
    for s in issued:
        assert all(0.0 <= s.kpa[k] <= limits[k] for k in ACTUATORS), (s, limits)
        assert not (s.kpa["rot1"] > 0 and s.kpa["rot2"] > 0), s


@pytest.mark.parametrize("method", ["newton", "policy"])
def test_a_tip_that_is_not_finite_stops_the_run_before_any_setpoint_is_made_of_it(
        nominal, planner, method):
    """A digitizer reading of NaN went into the Newton step: the next correction's pressures
    were NaN (stored as the run's setpoint before the driver refused it) or least squares
    failed with an SVD error. Now the controller refuses the reading, naming it, and the
    executor vents and fails the run."""
    truth = br2_model(5)
    plan = planner.plan(reachable_targets(truth, 2, 0.0, 5), 0.0, method="policy")
    controller = Feedback(plan, nominal, FeedbackSpec(method=method),
                          policy=planner.policy(), workspace=planner.workspace(0.0))
    issued, sp = [], controller.first()
    with pytest.raises(RuntimeError, match="not finite"):
        while sp is not None:
            issued.append(sp)
            tip = (float("nan"), 0.0, -0.3)
            m = Measurement(step=len(issued) - 1, tip_m=tip, samples_m=(tip,), source="test")
            sp = controller.next(sp, m)
    assert all(np.isfinite(s.kpa[k]) for s in issued for k in ACTUATORS)


@pytest.mark.slow
@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 10_000), method=st.sampled_from(["newton", "policy"]),
       lie=st.sampled_from(["truth", "far", "constant", "random"]),
       play=st.sampled_from([0.0, 12.0, 30.0]))
def test_no_correction_leaves_lowered_limits_whatever_the_digitizer_says(
        nominal, planner, seed, method, lie, play):
    """Either method, a rig's lowered limits, a model with up to the largest play a model
    file may hold, and a digitizer that tells the truth, reads centimetres to decimetres off,
    always reads the same point, or reads anything within a metre: every setpoint stays
    within the limits, one rotating FREE at a time."""
    rng = np.random.default_rng(seed)
    truth = br2_model(seed % 50)
    model = nominal.with_arm(nominal.arm.with_params(
        {"bend_play_kpa": play, "rot1_play_kpa": play, "rot2_play_kpa": play}))
    limits = {k: round(MAX_KPA[k] * f, 2) for k, f in zip(ACTUATORS, rng.uniform(0.6, 1.0, 3))}
    plan = planner.plan(reachable_targets(truth, 2, 0.0, seed), 0.0,
                        method="exact" if method == "newton" else "policy")
    if any(s.kpa[k] > limits[k] for s in plan.steps for k in ACTUATORS):
        return                                    # start_run refuses such a plan
    controller = Feedback(plan, model, FeedbackSpec(method=method, tolerance_m=1e-4,
                                                    max_corrections=8), limits_kpa=limits,
                          policy=planner.policy() if method == "policy" else None,
                          workspace=planner.workspace(0.0) if method == "policy" else None)
    issued, sp = [], controller.first()
    while sp is not None:
        issued.append(sp)
        assert all(0.0 <= sp.kpa[k] <= limits[k] for k in ACTUATORS), (sp, limits)
        assert not (sp.kpa["rot1"] > 0 and sp.kpa["rot2"] > 0), sp
        path = np.array([[s.kpa[k] for k in ACTUATORS] for s in issued])
        tip = truth.tip_path(path, 0.0)[-1]
        tip = {"truth": tip, "far": tip + rng.normal(0.0, 0.1, 3),
               "constant": np.array([0.1, 0.05, -0.2]),
               "random": rng.uniform(-0.55, 0.55, 3)}[lie]
        m = Measurement(step=len(issued) - 1, tip_m=tuple(tip), samples_m=(tuple(tip),),
                        source="test")
        sp = controller.next(sp, m)
        assert len(issued) < 500
