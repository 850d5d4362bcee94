"""Load estimation: the probe poses, and the load recovered from the sag they show."""

from __future__ import annotations

import numpy as np
import pytest

from br2lab.control.load import LoadEstimate, design, estimate_load
from br2lab.physics.model import RodModel
from tests.br2 import ACTUATORS, MAX_KPA, br2_arm
from tests.control.test_calibration import synthesize


def test_probes_are_bent_poses_on_both_halves_approached_from_below():
    setpoints = design()
    probes = [i for i, sp in enumerate(setpoints) if sp.measure]
    assert len(probes) == 7 and all(setpoints[i].kind == "probe" for i in probes)
    assert {k for i in probes for k in ("rot1", "rot2") if setpoints[i].kpa[k] > 0} == \
        {"rot1", "rot2"}
    for i in probes:
        assert all(setpoints[i - 1].kpa[k] <= setpoints[i].kpa[k] for k in ACTUATORS)
        assert setpoints[i].kpa["bend"] >= 0.7 * MAX_KPA["bend"]
    for sp in setpoints:
        assert not (sp.kpa["rot1"] > 0 and sp.kpa["rot2"] > 0)
    with pytest.raises(ValueError, match="points"):
        design(1)
    controller = LoadEstimate(3, model_name="nominal", model_hash="x")
    seen, sp = [], controller.first()
    while sp is not None:
        seen.append(sp)
        sp = controller.next(sp, None)
    assert seen == controller.setpoints and sum(s.measure for s in seen) == 3


@pytest.mark.parametrize("load_g", [0.0, 6.0, 12.5, 18.0])
def test_the_load_is_recovered_from_the_sag(load_g):
    arm = br2_arm(9)
    data = synthesize(arm, design(), load_g=load_g)
    result = estimate_load(RodModel(arm), data)
    assert result["load_estimate_g"] == pytest.approx(load_g, abs=0.05)
    assert result["rms_m"] < 2e-4 and result["n_points"] == 7     # 0.05 g is ~0.1 mm here


@pytest.mark.slow
def test_the_estimate_says_how_sure_it_is():
    arm = br2_arm(10)
    estimates = [estimate_load(RodModel(arm), synthesize(arm, design(), load_g=9.0,
                                                          noise_m=3e-4, seed=s))
                 for s in range(8)]
    values = np.array([e["load_estimate_g"] for e in estimates])
    sds = np.array([e["load_estimate_sd_g"] for e in estimates])
    assert np.all(np.abs(values - 9.0) < 3.0)
    assert 0.2 * values.std() < sds.mean() < 5 * values.std() + 0.05   # sd of the right size
    with pytest.raises(ValueError, match="at least 2"):
        estimate_load(RodModel(arm), synthesize(arm, design(2)[:3], load_g=6.0))


def test_the_sd_includes_the_models_error():
    """Issue 22: 0 g read "0.743 ± 0.096 g", 8 sd from the truth: the sd knew the digitizer's
    scatter, not the model's error. A model off from the arm (a bundle 10 % stiffer, a stylus
    0.5 g light) by its measured error: the truth is within 2 sd with that error, and the
    scatter alone says the estimate is surer than it is."""
    from br2lab.control.calibration import design as session_design

    truth = br2_arm(4)
    model = RodModel(truth.with_params({
        "bend_stiffness_nm2": 1.1 * truth.parameters["bend_stiffness_nm2"],
        "tip_mass_g": truth.parameters["tip_mass_g"] - 0.5}))
    poses = synthesize(truth, session_design(24, seed=3))           # the model's held-out error
    held = np.linalg.norm(model.tip_path(poses.path_kpa, 0.0)[poses.index] - poses.tips_m, axis=1)
    error_m = float(np.sqrt(np.mean(held ** 2)))
    for load_g in (0.0, 9.0):
        data = synthesize(truth, design(), load_g=load_g, noise_m=3e-4, seed=int(load_g))
        blind = estimate_load(model, data)
        honest = estimate_load(model, data, error_m)
        miss = abs(honest["load_estimate_g"] - load_g)
        assert miss > 3 * blind["load_estimate_sd_g"]          # the old sd: over-confident
        assert miss <= 2 * honest["load_estimate_sd_g"], (honest, error_m)
        assert honest["load_estimate_sd_g"] < 5 * max(miss, 0.1)   # and not uselessly wide
        assert honest["model_error_m"] == error_m and blind["model_error_m"] is None
        assert honest["load_estimate_scatter_sd_g"] == blind["load_estimate_sd_g"]
