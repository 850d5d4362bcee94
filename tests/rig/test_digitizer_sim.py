"""``SimDigitizer`` (the rod model at the pressures the twin reached) and ``ManualDigitizer``."""

from __future__ import annotations

import time

import numpy as np
import pytest

from br2lab.physics.model import RodModel
from br2lab.rig import Digitizer, ManualDigitizer, SimDigitizer, SimRegulator, fit_rigid
from tests.br2 import br2_arm, br2_model, kpa


@pytest.fixture(scope="module")
def model():
    return br2_model()


@pytest.fixture
def sim():
    reg = SimRegulator(noise_kpa=0.0, hysteresis_kpa=0.0, accuracy_fs=0.0)
    reg.connect()
    reg.arm()
    yield reg
    reg.shutdown()


def test_tip_follows_the_reached_pressure(sim, model):
    dig = SimDigitizer(sim, model, noise_m=0.0)
    assert isinstance(dig, Digitizer) and dig.connect().kind == "sim"
    rest = np.array(dig.read().tip_m)
    sim.set({"bend": 120.0, "rot1": 60.0})
    early = dig.read()  # the twin lags: not there yet
    time.sleep(1.0)
    late = dig.read()
    assert late.pressures_kpa["bend"] == pytest.approx(120.0, abs=0.5)
    expected = model.tip_positions(kpa(120.0, 60.0, 0.0), 0.0)[0]
    assert np.allclose(late.tip_m, expected, atol=1e-3)
    assert np.linalg.norm(np.subtract(early.tip_m, expected)) > \
        np.linalg.norm(np.subtract(late.tip_m, expected))
    assert np.linalg.norm(rest - expected) > 0.02
    assert late.seq == early.seq + 1 and late.frame == "base"


def test_true_load_offset_and_noise_open_a_sim_to_real_gap(sim, model):
    sim.set({"bend": 100.0})
    time.sleep(1.0)
    clean = np.array(SimDigitizer(sim, model, noise_m=0.0).read().tip_m)
    loaded = np.array(SimDigitizer(sim, model, noise_m=0.0, true_load_g=18.0).read().tip_m)
    assert np.linalg.norm(loaded - clean) > 0.005  # a heavier tip sags
    shifted = np.array(SimDigitizer(sim, model, noise_m=0.0, offset_m=(0.01, 0, 0)).read().tip_m)
    assert shifted - clean == pytest.approx([0.01, 0, 0], abs=1e-4)  # the twin still creeps
    noisy = SimDigitizer(sim, model, noise_m=0.001, seed=3)
    spread = np.std([noisy.read().tip_m for _ in range(200)], axis=0)
    assert np.all((spread > 0.0007) & (spread < 0.0013))


def test_stream_is_paced_and_bounded(sim, model):
    dig = SimDigitizer(sim, model)
    t0 = time.monotonic()
    samples = list(dig.stream(50.0, count=5))
    assert len(samples) == 5
    assert samples[-1].t_host_s - t0 >= 4 / 50.0  # the fifth is due 4 periods after the start
    with pytest.raises(ValueError, match="count or duration_s"):
        dig.stream(10.0)
    with pytest.raises(ValueError, match="rate_hz"):
        dig.stream(0.0, count=1)


def test_bad_sim_parameters_are_named(sim):
    with pytest.raises(ValueError, match="true_load_g"):
        SimDigitizer(sim, model, true_load_g=-1.0)
    with pytest.raises(ValueError, match="offset_m"):
        SimDigitizer(sim, model, offset_m=(0.0, 0.0))


def test_manual_digitizer_parses_units_and_retries():
    answers = iter(["12 x 3", "100, 20, -300"])
    dig = ManualDigitizer(input_fn=lambda prompt: next(answers))
    assert dig.connect().kind == "manual"
    sample = dig.read()
    assert sample.tip_m == pytest.approx((0.1, 0.02, -0.3)) and sample.frame == "digitizer"
    assert ManualDigitizer.parse("1 2 3", "cm") == pytest.approx((0.01, 0.02, 0.03))
    with pytest.raises(ValueError, match="3 numbers"):
        ManualDigitizer.parse("1 2", "mm")
    with pytest.raises(ValueError, match="finite"):
        ManualDigitizer.parse("1 nan 2", "mm")
    stubborn = ManualDigitizer(input_fn=lambda prompt: "?", max_attempts=2)
    with pytest.raises(ValueError, match="no valid reading after 2 attempts"):
        stubborn.read()


def test_manual_digitizer_applies_the_registration():
    fit = fit_rigid([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[1, 1, 1], [2, 1, 1], [1, 2, 1]])
    dig = ManualDigitizer(registration=fit, unit="m", input_fn=lambda prompt: "0.5 0.5 0")
    sample = dig.read()
    assert sample.frame == "base" and sample.tip_m == pytest.approx((1.5, 1.5, 1.0))


@pytest.mark.slow
@pytest.mark.parametrize("true_load_g", [0.0, 7.5])
def test_tabulated_tip_matches_a_direct_solve_of_the_rod_model(sim, model, true_load_g):
    dig = SimDigitizer(sim, model, noise_m=0.0, true_load_g=true_load_g)
    rng = np.random.default_rng(3)
    for bend, rot in zip(rng.uniform(0, 172.36, 20).round(2), rng.uniform(0, 193.05, 20).round(2)):
        direct = model.tip_positions(kpa(bend, rot, 0.0), true_load_g)[0]
        assert dig.tip_at({"bend": bend, "rot1": rot}) == pytest.approx(direct, abs=1e-6)
        mirrored = model.tip_positions(kpa(bend, 0.0, rot), true_load_g)[0]
        assert dig.tip_at({"bend": bend, "rot2": rot}) == pytest.approx(mirrored, abs=1e-6)


ARM = br2_arm(bend_offset_kpa=9.0, rot1_offset_kpa=4.0, rot2_offset_kpa=6.0, rot1_gain=0.93,
              rot2_gain=1.1, base_tilt_x_rad=0.02, tip_mass_g=2.0, bend_exponent=1.2,
              bend_play_kpa=3.0, rot1_play_kpa=2.5, rot2_play_kpa=2.0)
"""An arm that is not the model: offsets, unequal gains, a tilt, a stylus, play."""


def test_a_true_arm_is_tabulated_with_its_offsets_and_gains(sim):
    arm = RodModel(ARM)
    dig = SimDigitizer(sim, arm, noise_m=0.0, true_load_g=6.0)
    rng = np.random.default_rng(4)
    for bend, rot in zip(rng.uniform(0, 172.36, 12).round(2), rng.uniform(0, 193.05, 12).round(2)):
        for half in ("rot1", "rot2"):
            setpoint = {"bend": bend, "rot1": rot if half == "rot1" else 0.0,
                        "rot2": rot if half == "rot2" else 0.0}
            direct = arm.tip_positions(arm.arm.vector(setpoint), 6.0)[0]
            # a bending law P^1.2 is not smooth at 0: the spline is within microns, not 1e-6
            assert dig.tip_at(setpoint) == pytest.approx(direct, abs=2e-5)


def test_the_simulated_tip_follows_the_path_of_pressures(model):
    reg = SimRegulator(noise_kpa=0.0, hysteresis_kpa=0.0, accuracy_fs=0.0, tau_s=0.005)
    reg.connect()
    reg.arm()
    try:
        arm = RodModel(ARM)
        dig = SimDigitizer(reg, arm, noise_m=0.0, true_load_g=0.0)
        tips = {}
        for label, path in (("below", (60.0, 100.0)), ("above", (150.0, 100.0))):
            for bend in path:
                reg.set({"bend": bend, "rot1": 50.0})
                time.sleep(0.08)
                sample = dig.read()
            tips[label] = np.array(sample.tip_m)
        # from below the FREE holds 100 - r, from above 100 + r: the arm's own hysteresis
        below, above = arm.tip_positions(kpa([97.0, 103.0], 50.0 - 2.5))
        assert tips["below"] == pytest.approx(below, abs=2e-5)
        assert tips["above"] == pytest.approx(above, abs=2e-5)
        assert np.linalg.norm(tips["above"] - tips["below"]) > 0.003
    finally:
        reg.shutdown()


def test_the_arm_carries_the_planned_load_unless_the_rig_file_pins_one(sim, model):
    free = SimDigitizer(sim, model, noise_m=0.0)
    assert free.true_load_g == 0.0 and free.carry(12.0) == 12.0
    assert free.tip_at({"bend": 120.0, "rot1": 40.0}) == pytest.approx(
        model.tip_positions(kpa(120.0, 40.0, 0.0), 12.0)[0], abs=1e-6)
    pinned = SimDigitizer(sim, model, noise_m=0.0, true_load_g=6.0)
    assert pinned.carry(12.0) == 6.0 and pinned.true_load_g == 6.0
    with pytest.raises(ValueError, match="load_g"):
        free.carry(80.0)
