"""The fit's card: it says when the residual is well above the digitizer's noise (the model
family misses something the arm does), maps the residual over the channels and the workspace,
and the terms a real arm adds (its length and stretch, an end cap, the registration) bring an
arm outside the family back to the noise."""

from __future__ import annotations

import math

import pytest

from br2lab.control.calibration import MISSES_FACTOR, CalibrationError, design, fit
from br2lab.physics.arm import load_arm
from br2lab.physics.modelfile import from_dict, load_model
from tests.control.test_any_arm import synthesize
from tests.control.test_calibration import _refused_by_the_model

NOISE_M = 3e-4
OUTSIDE = load_arm("br2").with_params({
    "bend_stiffness_nm2": 0.017, "kappa_max_per_m": 7.3, "bend.extension_per_kpa": 4e-4,
    "bundle.end_cap_m": 0.02, "registration.rz_rad": math.radians(1.0),
    "registration.rx_rad": math.radians(0.5), "registration.x_m": 0.002,
    "registration.y_m": -0.001, "tip_mass_g": 2.0, "bend_play_kpa": 2.0})
"""A BR² outside the model's family: it stretches as it bends, ends in a 2 cm cap that does
not bend, and the digitizer is registered a degree and two millimetres off."""
TERMS = ("length_m", "bend.extension_per_kpa", "bundle.end_cap_m", "registration.rx_rad",
         "registration.ry_rad", "registration.rz_rad", "registration.x_m", "registration.y_m",
         "registration.z_m")


@pytest.fixture(scope="module")
def runs():
    return [synthesize(OUTSIDE, design(24), noise_m=NOISE_M),
            synthesize(OUTSIDE, design(12, seed=9), load_g=12.0, noise_m=NOISE_M, seed=1,
                       run_id=2)]


@pytest.mark.slow
def test_the_card_says_the_family_misses_an_arm_outside_it_and_maps_where(runs):
    base = load_model()
    fitted = fit(base, runs, name="family", folds=0, noise_m=NOISE_M, acknowledge=True)
    card = from_dict(fitted.to_dict()).card()         # as GET /models shows it, read back
    diagnosis = card["fit"]["diagnosis"]
    assert diagnosis["misses"] and "misses something" in diagnosis["message"]
    assert diagnosis["rms_m"] > MISSES_FACTOR * diagnosis["expected_rms_m"]
    assert diagnosis["rms_of"] == "training" and diagnosis["noise_m"] == NOISE_M
    assert [c["channel"] for c in diagnosis["by_channel"]] == list(base.arm.channel_names)
    for entry in diagnosis["by_channel"] + diagnosis["along_workspace"]:
        assert sum(b["points"] for b in entry["bins"]) == fitted.fit["n_points"]
    assert {a["axis"] for a in diagnosis["along_workspace"]} == {"reach_m", "height_m"}
    bent = diagnosis["by_channel"][0]["bins"]        # the residual grows as the arm bends
    assert bent[-1]["rms_m"] > bent[0]["rms_m"]


@pytest.mark.slow
def test_the_terms_a_real_arm_adds_bring_it_back_to_the_digitizers_noise(runs):
    base = load_model()
    fitted = fit(base, runs, name="terms", params=base.arm.fit_free + TERMS, folds=0,
                 noise_m=NOISE_M)
    diagnosis = fitted.fit["diagnosis"]
    assert not diagnosis["misses"] and diagnosis["message"] is None
    assert diagnosis["rms_m"] <= MISSES_FACTOR * diagnosis["expected_rms_m"]
    found = fitted.arm.parameters
    assert found["length_m"] + found["bundle.end_cap_m"] == pytest.approx(0.33, abs=0.003)
    assert found["bend.extension_per_kpa"] == pytest.approx(4e-4, abs=1e-4)
    assert found["registration.x_m"] == pytest.approx(0.002, abs=5e-4)
    assert fitted.arm.parameters["registration.rz_rad"] == pytest.approx(math.radians(1.0),
                                                                         abs=math.radians(0.3))


@pytest.mark.parametrize("noise_m", [0.0, -1e-4, 0.5, True, "0.3"])
def test_a_digitizer_noise_that_is_not_one_is_refused_naming_it(noise_m):
    with pytest.raises(CalibrationError) as refused:
        fit(load_model(), _refused_by_the_model(2, 6), name="x", noise_m=noise_m)
    assert refused.value.field == "noise_m"
