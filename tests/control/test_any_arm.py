"""Calibration, closed loop and the load estimate on arms that are not the BR²: the designs
obey every group and limit of the arm, a fit recovers a two-segment twin, feedback closes on
it from a continuous plan, and the load comes back from its sag."""

from __future__ import annotations

import numpy as np
import pytest

from br2lab.control import load
from br2lab.control.calibration import APPROACH_KPA, CalibrationError, FitRun, design, fit
from br2lab.control.controllers import Measurement
from br2lab.control.feedback import Feedback, FeedbackSpec
from br2lab.control.planner import Planner
from br2lab.physics.arm import Arm, load_arm
from br2lab.physics.model import RodModel
from br2lab.physics.modelfile import ModelFile

TWO = load_arm("br2-two-segment")


def synthesize(arm: Arm, setpoints, load_g=0.0, noise_m=0.0, seed=0, run_id=1) -> FitRun:
    """A v4 run store's rows of a session on ``arm`` (pressures by channel name), its tips
    computed along the path."""
    path = np.array([arm.vector(sp.kpa) for sp in setpoints])
    tips = RodModel(arm).tip_path(path, load_g)
    tips = tips + np.random.default_rng(seed).normal(0.0, noise_m, tips.shape)
    rows = [{"step": i, "kind": sp.kind, "pressures_kpa": dict(sp.kpa)}
            for i, sp in enumerate(setpoints)]
    samples = [{"step": i, "x_m": t[0], "y_m": t[1], "z_m": t[2], "measured_kpa": {}}
               for i, t in enumerate(tips)]
    return FitRun.from_records({"id": run_id, "load_g": load_g}, rows, samples)


@pytest.mark.parametrize("name", ["br2-two-segment", "bend-twist"])
def test_the_designs_keep_every_group_and_limit_and_use_every_channel(name):
    arm = load_arm(name)
    for setpoints in (design(36, arm=arm), load.design(arm=arm)):
        kpa = np.array([arm.vector(sp.kpa) for sp in setpoints])
        arm.check_pressures(kpa)                  # limits and exclusivity, or it raises
        assert (kpa.max(axis=0) > 0).all()        # every channel, every group member, moves
        for before, after in zip(kpa, kpa[1:]):   # a group's member rises only once the
            for group in arm.exclusive:           # others were vented by an earlier setpoint
                columns = [arm.index(c) for c in group]
                rising = [j for j in columns if after[j] > 0 and before[j] == 0]
                assert not rising or all(before[j] == 0 for j in columns if j not in rising)
    setpoints = design(36, arm=arm)
    measured = [i for i, sp in enumerate(setpoints) if sp.measure]
    assert len(measured) == 36
    for i in measured[1:]:                        # each pose approached from one side
        before, pose = setpoints[i - 1].kpa, setpoints[i].kpa
        live = [c for c in arm.channel_names if pose[c] > 0]
        assert setpoints[i - 1].kind == "approach" and len(
            set(np.sign([before[c] - pose[c] for c in live]))) == 1
        assert all(abs(before[c] - pose[c]) <= APPROACH_KPA + 1e-9 for c in live)
    probes = load.design(arm=arm)
    for i, sp in enumerate(probes):
        if sp.measure:                            # from below, from the vented arm
            assert all(probes[i - 1].kpa[c] <= sp.kpa[c] for c in arm.channel_names)


def test_a_session_within_a_lower_rig_limit_stays_under_it():
    limits = {"dist_bend": 90.0, "prox_rot2": 60.0}
    for sp in design(40, arm=TWO, limits_kpa=limits) + load.design(arm=TWO, limits_kpa=limits):
        assert sp.kpa["dist_bend"] <= 90.0 and sp.kpa["prox_rot2"] <= 60.0


def test_runs_are_read_in_the_arms_channel_order_and_other_channels_are_refused():
    setpoints = design(12, arm=TWO)
    data = synthesize(TWO, setpoints)
    shuffled = list(reversed(TWO.channel_names))
    rows = [{"step": i, "kind": sp.kind, "pressures_kpa": {c: sp.kpa[c] for c in shuffled}}
            for i, sp in enumerate(setpoints)]
    samples = [{"step": int(s), "x_m": t[0], "y_m": t[1], "z_m": t[2]}
               for s, t in zip(data.steps, data.tips_m)]
    other = FitRun.from_records({"id": 1, "load_g": 0.0}, rows, samples).on(TWO)
    assert np.array_equal(other.path_kpa, data.path_kpa)
    with pytest.raises(CalibrationError, match="channels") as refused:
        data.on(load_arm("br2"))
    assert refused.value.field == "runs"
    with pytest.raises(CalibrationError) as refused:
        fit(ModelFile(name="br2", arm=load_arm("br2")), [data], name="x", folds=0,
            params=("kappa_max_per_m",))
    assert refused.value.field == "runs"


FREED = ("prox_kappa_max_per_m", "dist_kappa_max_per_m", "prox_tau_max_rad_per_m",
         "dist_bend_stiffness_nm2")


@pytest.fixture(scope="module")
def twin() -> Arm:
    return TWO.with_params({"prox_kappa_max_per_m": 7.0, "dist_kappa_max_per_m": 8.3,
                            "prox_tau_max_rad_per_m": 5.6, "dist_bend_stiffness_nm2": 0.0135})


@pytest.mark.slow
def test_a_fit_recovers_a_two_segment_twin_from_its_tips(twin):
    data = [synthesize(twin, design(24, arm=TWO), noise_m=2e-4),
            synthesize(twin, design(12, arm=TWO, seed=7), load_g=12.0, noise_m=2e-4, seed=1,
                       run_id=2)]
    fitted = fit(ModelFile(name="two", arm=TWO), data, name="two-fit", params=FREED, folds=0)
    for name in FREED:
        assert fitted.arm.parameters[name] == pytest.approx(twin.parameters[name], rel=0.03)
    assert fitted.fit["rms_m"] < 5e-4 < fitted.fit["rms_before_m"]


def drive(controller, model: RodModel, load_g: float):
    """Run a controller against an arm without a rig (its tip along the whole path)."""
    issued, sp = [], controller.first()
    while sp is not None:
        issued.append(sp)
        tip = model.tip_path(np.array([model.arm.vector(s.kpa) for s in issued]), load_g)[-1]
        m = Measurement(step=len(issued) - 1, tip_m=tuple(tip), samples_m=(tuple(tip),),
                        source="test")
        sp = controller.next(sp, m if sp.measure or sp.kind == "correction" else None)
        assert len(issued) < 200
    return issued


@pytest.mark.slow
def test_feedback_closes_on_a_two_segment_twin_from_a_continuous_plan(twin):
    truth = RodModel(twin)
    rng = np.random.default_rng(3)
    kpa = np.zeros((3, 6))
    for row, cols in zip(kpa, ((0, 1, 3, 4), (0, 2, 3, 5), (0, 1, 3, 5))):
        row[list(cols)] = rng.uniform(0.3, 0.8, 4) * TWO.limits_kpa[list(cols)]
    targets = truth.tip_positions(kpa, 0.0)
    nominal = RodModel(TWO)
    plan = Planner(nominal).plan(targets, 0.0, method="continuous")
    issued = drive(Feedback(plan, nominal, FeedbackSpec(tolerance_m=0.001, max_corrections=4)),
                   truth, 0.0)
    path = np.array([TWO.vector(s.kpa) for s in issued])
    TWO.check_pressures(path)                              # every correction within the arm
    tips = truth.tip_path(path, 0.0)
    open_loop = [np.linalg.norm(tips[w.last_step] - w.target_m) for w in plan.waypoints]
    last = {s.waypoint: i for i, s in enumerate(issued) if s.measure}
    closed = [np.linalg.norm(tips[last[w.index]] - w.target_m) for w in plan.waypoints]
    assert max(open_loop) > 0.003                          # the model is off by millimetres
    assert max(closed) <= 0.001
    corrections = [sum(s.kind == "correction" and s.waypoint == w.index for s in issued)
                   for w in plan.waypoints]
    assert max(corrections) <= 4


def test_the_load_on_a_two_segment_arm_comes_back_from_its_sag(twin):
    data = synthesize(twin, load.design(arm=TWO), load_g=9.0)
    result = load.estimate_load(RodModel(twin), data)
    assert result["load_estimate_g"] == pytest.approx(9.0, abs=0.05)
