"""Calibration: the designed session, and a fit that recovers a twin arm from its tips."""

from __future__ import annotations

import numpy as np
import pytest

from br2lab.control.calibration import (
    APPROACH_KPA,
    MAX_FIT_POINTS,
    MIN_POINTS,
    Calibration,
    CalibrationError,
    FitRun,
    design,
    fit,
    weak_fit_warnings,
)
from br2lab.physics.arm import Arm
from br2lab.physics.model import RodModel
from br2lab.physics.modelfile import load_model
from tests.br2 import ACTUATORS, MAX_KPA, br2_arm, kpa

TWIN = br2_arm(bend_stiffness_nm2=0.018, kappa_max_per_m=7.1, tau_max_rad_per_m=4.8,
               bend_exponent=1.18, bend_offset_kpa=9.0, rot1_offset_kpa=4.0,
               rot2_offset_kpa=2.0, rot2_gain=1.08, stiffening_bend_per_kpa=0.0012,
               base_tilt_x_rad=0.012, base_tilt_y_rad=-0.02, bend_play_kpa=2.5,
               rot1_play_kpa=3.0, rot2_play_kpa=2.0, tip_mass_g=2.0)
"""A twin arm (rot1's gain at 1: the fit's tau_max is rot1's twist)."""

RECOVERED = ("bend_stiffness_nm2", "kappa_max_per_m", "tau_max_rad_per_m", "bend_exponent",
             "bend_offset_kpa", "rot2_gain", "base_tilt_x_rad", "base_tilt_y_rad",
             "bend_play_kpa", "rot1_play_kpa", "rot2_play_kpa")
"""What 36 noise-free points determine to a few per cent (the rest trade off against each
other without changing the tips: the held-out error says so)."""


def synthesize(arm: Arm, setpoints, load_g=0.0, noise_m=0.0, seed=0, run_id=1):
    """The run store's rows of a session on ``arm``, its tips computed along the path."""
    path = np.array([[sp.kpa[k] for k in ACTUATORS] for sp in setpoints])
    tips = RodModel(arm).tip_path(path, load_g)
    tips = tips + np.random.default_rng(seed).normal(0.0, noise_m, tips.shape)
    rows = [{"step": i, "kind": sp.kind, **{f"{k}_kpa": sp.kpa[k] for k in ACTUATORS}}
            for i, sp in enumerate(setpoints)]
    samples = [{"step": i, "x_m": t[0], "y_m": t[1], "z_m": t[2], "measured_kpa": {}}
               for i, t in enumerate(tips)]
    return FitRun.from_records({"id": run_id, "load_g": load_g}, rows, samples)


def test_the_design_covers_both_halves_from_both_sides_within_the_limits():
    setpoints = design(36)
    measured = [i for i, sp in enumerate(setpoints) if sp.measure]
    assert len(measured) == 36 and setpoints[0].kpa == {"bend": 0.0, "rot1": 0.0, "rot2": 0.0}
    for sp in setpoints:
        assert all(0.0 <= sp.kpa[k] <= MAX_KPA[k] for k in ACTUATORS)
        assert not (sp.kpa["rot1"] > 0 and sp.kpa["rot2"] > 0)
    halves = {("rot1" if sp.kpa["rot1"] else "rot2") for sp in setpoints if sp.measure and
              (sp.kpa["rot1"] or sp.kpa["rot2"])}
    assert halves == {"rot1", "rot2"}
    sides = {}
    for i in measured[1:]:
        before, pose = setpoints[i - 1].kpa, setpoints[i].kpa
        live = [k for k in ACTUATORS if pose[k] > 0]
        side = np.sign([before[k] - pose[k] for k in live])
        assert len(set(side)) == 1 and setpoints[i - 1].kind == "approach"
        assert all(abs(before[k] - pose[k]) <= APPROACH_KPA + 1e-9 for k in live)
        sides.setdefault(tuple(pose.values()), []).append(side[0])
    order = list(sides.values())         # each pose from below, then from above (36 is 1 + 35:
    assert all(s == [-1.0, 1.0] for s in order[:-1]) and order[-1][0] == -1.0   # the last once)
    assert len(design(9)) < len(design(36))
    with pytest.raises(CalibrationError, match="points"):
        design(3)


def test_the_controller_walks_the_design_in_order_even_through_repeated_poses():
    session = Calibration(12)
    seen, sp = [], session.first()
    while sp is not None:
        seen.append(sp)
        sp = session.next(sp, None)
    assert seen == session.setpoints


@pytest.fixture(scope="module")
def twin_fit():
    data = synthesize(TWIN, design(36))
    return data, fit(load_model(), [data], name="twin", acknowledge=True)


def test_a_fit_recovers_the_parameters_of_a_twin_arm(twin_fit):
    data, fitted = twin_fit
    report = fitted.fit
    assert report["rms_before_m"] > 0.01 and report["rms_m"] < 1e-4
    assert report["kfold_rms_m"] < 5e-4 and report["n_points"] == 36
    for name in RECOVERED:
        assert fitted.arm.parameters[name] == pytest.approx(TWIN.parameters[name], rel=0.05,
                                                            abs=5e-4), name
    assert fitted.provenance["kind"] == "fitted" and fitted.provenance["runs"] == [1]
    assert set(fitted.uncertainty) == set(report["params"])
    assert len(report["residuals"]) == 36


def test_the_fitted_model_predicts_poses_it_never_saw(twin_fit):
    _, fitted = twin_fit
    rng = np.random.default_rng(7)
    bend, rot = rng.uniform(20, 170, 30), rng.uniform(0, 190, 30)
    for half in ("rot1", "rot2"):
        r1, r2 = (rot, 0 * rot) if half == "rot1" else (0 * rot, rot)
        no_play = {"bend_play_kpa": 0, "rot1_play_kpa": 0, "rot2_play_kpa": 0}
        arm = RodModel(TWIN.with_params(no_play)).tip_positions(kpa(bend, r1, r2), 6.0)
        ours = RodModel(fitted.arm.with_params(no_play)).tip_positions(kpa(bend, r1, r2), 6.0)
        assert np.linalg.norm(arm - ours, axis=1).max() < 1e-3, half


@pytest.mark.slow
def test_a_fit_on_noisy_data_reports_its_scatter(twin_fit):
    noisy = synthesize(TWIN, design(36), noise_m=3e-4, seed=2)
    fitted = fit(load_model(), [noisy], name="noisy", folds=4, acknowledge=True)
    report = fitted.fit
    assert 2e-4 < report["rms_m"] < 8e-4 and report["kfold_rms_m"] >= report["rms_m"]
    assert all(v > 0 for v in fitted.uncertainty.values())


def test_bad_fits_are_refused_naming_the_field():
    data = synthesize(TWIN, design(36))
    few = synthesize(TWIN, design(6))
    with pytest.raises(CalibrationError, match="runs: have 6 measured tips"):
        fit(load_model(), [few], name="few")
    with pytest.raises(CalibrationError, match="fit: 'gravity_m_s2' is not a parameter"):
        fit(load_model(), [data], name="x", params=["gravity_m_s2"])
    with pytest.raises(CalibrationError, match="fit: 'youngs_modulus' is not a parameter"):
        fit(load_model(), [data], name="x", params=["youngs_modulus"])
    with pytest.raises(CalibrationError, match="name"):
        fit(load_model(), [data], name="../escape")
    with pytest.raises(CalibrationError, match="pressures"):
        fit(load_model(), [data], name="x", pressures="guessed")
    one_half = [sp for sp in design(36) if sp.kpa["rot2"] == 0.0]
    with pytest.raises(CalibrationError, match="do not depend on rot2_"):
        fit(load_model(), [synthesize(TWIN, one_half)], name="half", folds=0)
    with pytest.raises(CalibrationError, match="runs: give at least one run"):
        fit(load_model(), [], name="none")


@pytest.mark.slow
def test_a_fit_against_measured_pressures_takes_a_vented_free_as_vented():
    """``pressures = "measured"`` put the regulators' readings into the rod model as they
    came: a rotating FREE commanded to 0 still reads a kPa or two while it vents (or a little
    below 0), so the first pose after a switch of halves had both rotating FREEs pressurised
    and every such fit was refused ('did not converge ... both rotating FREEs'). A FREE
    commanded to 0 is vented; the others read what they read."""
    setpoints = design(16)
    rows = [{"step": i, "kind": sp.kind, **{f"{k}_kpa": sp.kpa[k] for k in ACTUATORS}}
            for i, sp in enumerate(setpoints)]
    path = np.array([[sp.kpa[k] for k in ACTUATORS] for sp in setpoints])
    reached = path + np.where(path > 0, 0.4, 1.8)          # every vented FREE still reads
    reached[::3] -= 2.0                                     # and some read below 0
    tips = RodModel(TWIN).tip_path(np.clip(np.where(path > 0, reached, 0.0), 0, None), 0.0)
    samples = [{"step": i, "x_m": t[0], "y_m": t[1], "z_m": t[2],
                "measured_kpa": dict(zip(ACTUATORS, r))} for i, (t, r) in
               enumerate(zip(tips, reached.tolist()))]
    data = FitRun.from_records({"id": 1, "load_g": 0.0}, rows, samples)
    fitted = fit(load_model(), [data], name="measured", pressures="measured", folds=0,
                 params=("bend_stiffness_nm2", "kappa_max_per_m", "tau_max_rad_per_m"))
    assert fitted.fit["rms_m"] < fitted.fit["rms_before_m"]


def _refused_by_the_model(n_runs: int, per_run: int) -> list[FitRun]:
    """Runs of ``n_runs * per_run`` measured tips at pressures the rod model refuses (both
    rotating FREEs at once): any fitting work fails at its first model evaluation, in
    milliseconds, so a test of a check made before the fit runs in milliseconds too, whether
    or not the check is there (the tip cap's test, on tips the model takes, fitted for 212 s
    when the cap was broken)."""
    path = np.tile([[50.0, 20.0, 20.0]], (per_run, 1))
    return [FitRun(run_id=i + 1, load_g=0.0, path_kpa=path, reached_kpa=path,
                   index=np.arange(per_run), tips_m=np.zeros((per_run, 3)),
                   steps=np.arange(per_run)) for i in range(n_runs)]


def test_a_fit_of_more_points_than_a_worker_can_fit_in_minutes_is_refused_first():
    """Nothing bounded the points of a fit: ``runs`` naming every run of a long history
    (50 runs of 1 000 measured waypoints) held a planning worker for the better part of an
    hour (1 000 points: 22 s and 360 MB without folds, four times that with five) and could
    run it out of memory, with no way to stop it. Now refused before any solving: these tips
    would fail the first model evaluation with another field (``fit``)."""
    n = MAX_FIT_POINTS // 4 + 1
    with pytest.raises(CalibrationError, match=f"runs: have {4 * n} measured tips, more "
                                               f"than the {MAX_FIT_POINTS}"):
        fit(load_model(), _refused_by_the_model(4, n), name="all")


def test_a_fit_of_exactly_the_cap_is_not_refused_by_it():
    """The cap is ``MAX_FIT_POINTS`` tips, included: exactly 2 000 go on to the fit (which
    refuses these at its first model evaluation, naming ``fit``), and not one more."""
    assert MAX_FIT_POINTS % 4 == 0
    with pytest.raises(CalibrationError, match="both pressurised at once") as info:
        fit(load_model(), _refused_by_the_model(4, MAX_FIT_POINTS // 4), name="all", folds=0)
    assert info.value.field == "fit"
    with pytest.raises(CalibrationError, match=f"more than the {MAX_FIT_POINTS}"):
        fit(load_model(), _refused_by_the_model(1, MAX_FIT_POINTS + 1), name="all", folds=0)


def test_a_fit_needs_six_points_even_of_one_parameter():
    """``MIN_POINTS`` (6) is a floor whatever the parameter count: one parameter and 5 tips
    is refused (three coordinates a tip would allow 2), 6 tips fit."""
    setpoints = design(6)
    sixth = [i for i, sp in enumerate(setpoints) if sp.measure][5]
    five, six = synthesize(TWIN, setpoints[:sixth]), synthesize(TWIN, setpoints)
    assert (len(five.index), len(six.index)) == (MIN_POINTS - 1, MIN_POINTS)
    one = ("bend_stiffness_nm2",)
    with pytest.raises(CalibrationError, match=f"runs: have 5 measured tips; fitting 1 "
                                               f"parameters needs at least {MIN_POINTS}"):
        fit(load_model(), [five], name="five", params=one, folds=0)
    fitted = fit(load_model(), [six], name="six", params=one, folds=0, acknowledge=True)
    assert fitted.fit["n_points"] == MIN_POINTS and fitted.fit["params"] == list(one)


def test_a_one_load_fit_is_kept_only_when_acknowledged_and_says_why():
    """Issue 22: a one-session fit was accepted silently (bend stiffness 0.059 ± 0.063 N m²,
    where two sessions give 0.019), though one load cannot tell the stiffness from the tip's
    mass. It is refused at ``acknowledge`` naming why; acknowledged, its warnings stay in the
    fit; two loads give none."""
    one = synthesize(TWIN, design(24), noise_m=3e-4, seed=5)
    with pytest.raises(CalibrationError) as info:
        fit(load_model(), [one], name="one", folds=0)
    assert info.value.field == "acknowledge" and "0 g" in info.value.message
    assert "stiffness from the tip's mass" in info.value.message
    kept = fit(load_model(), [one], name="one", folds=0, acknowledge=True)
    assert any("0 g" in w for w in kept.fit["warnings"])
    loaded = synthesize(TWIN, design(12, seed=1000), load_g=12.0, noise_m=3e-4, seed=6, run_id=2)
    both = fit(load_model(), [one, loaded], name="two", folds=0)
    assert both.fit["warnings"] == []


def test_a_parameter_within_its_sd_of_zero_is_a_weak_fit():
    arm = load_model().arm
    fitted = arm.with_params({"bend_stiffness_nm2": 0.059})
    two = [FitRun(1, 0.0, *([np.zeros((1, 3))] * 2), *[np.zeros(0)] * 3),
           FitRun(2, 12.0, *([np.zeros((1, 3))] * 2), *[np.zeros(0)] * 3)]
    names = ("bend_stiffness_nm2", "bend_offset_kpa")
    assert weak_fit_warnings(arm, names, fitted, [0.063, 5.0], two) == [
        "bend_stiffness_nm2 = 0.059 ± 0.063: its sd exceeds its value"]    # an offset may be 0
    assert weak_fit_warnings(arm, names, fitted, [0.005, 5.0], two) == []
