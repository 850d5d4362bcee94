"""The rod model beyond the BR²: segments, end caps, stretch and other actuator kinds, against
exact shapes and the independent solver (``tests/rod_reference.py``)."""

from __future__ import annotations

import copy
import math
import tomllib

import numpy as np
import pytest

from br2lab.physics.arm import load_arm, parse_arm
from br2lab.physics.model import RodModel
from br2lab.resources import ARMS_DIR
from tests.rod_reference import reference_path, reference_tip

TWO = load_arm("br2-two-segment")
SMALL = load_arm("bend-twist")


def edited(name: str, edit) -> object:
    """An arm read from a shipped file's tables after ``edit(data)``."""
    data = copy.deepcopy(tomllib.loads((ARMS_DIR / f"{name}.toml").read_text()))
    edit(data)
    return parse_arm(data, source=f"<{name}, edited>")


def feasible(arm, n: int, seed: int) -> np.ndarray:
    """(n, C) random pressures within the limits, one channel of each exclusive group."""
    rng = np.random.default_rng(seed)
    kpa = rng.uniform(0, 1, (n, len(arm.channel_names))) * arm.limits_kpa
    for group in arm.exclusive:
        columns = np.array([arm.index(c) for c in group])
        off = columns[None, :] != columns[rng.integers(0, len(columns), n)][:, None]
        kpa[np.arange(n)[:, None], np.where(off, columns, -1)[:, :]] = np.where(
            off, 0.0, kpa[np.arange(n)[:, None], columns])
    return kpa


def test_feasible_pressures_pass_the_arms_own_check():
    TWO.check_pressures(feasible(TWO, 50, 0))


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(4))
def test_two_segment_arm_within_half_a_millimetre_of_the_independent_solver(seed):
    kpa = feasible(TWO, 1, seed)[0]
    load = float(np.random.default_rng(seed).uniform(0, 20))
    ours = RodModel(TWO).tip_positions(kpa, load)[0]
    assert np.linalg.norm(ours - reference_tip(TWO, kpa, load)) < 5e-4


@pytest.mark.parametrize("seed", range(3))
def test_the_small_arm_agrees_with_the_independent_solver(seed):
    kpa = feasible(SMALL, 1, seed)[0]
    ours = RodModel(SMALL).tip_positions(kpa, 9.0)[0]
    assert np.linalg.norm(ours - reference_tip(SMALL, kpa, 9.0)) < 1e-4


def no_gravity(data):
    data["gravity_m_s2"] = 0.0


def test_a_uniformly_curved_arm_without_gravity_is_one_circular_arc():
    arm = edited("br2-two-segment", no_gravity)
    kappa = 7.7 * 100.0 / 172.368925
    kpa = np.zeros(6)
    kpa[[arm.index("prox_bend"), arm.index("dist_bend")]] = 100.0
    length = 0.62
    path = RodModel(arm).backbone(kpa)[0]
    expected = [(1 - math.cos(kappa * length)) / kappa, 0.0, -math.sin(kappa * length) / kappa]
    np.testing.assert_allclose(path[-1], expected, atol=1e-5)    # 10 RK4 steps a segment
    radius = np.hypot(path[:, 0] - 1 / kappa, path[:, 2])
    np.testing.assert_allclose(radius, 1 / kappa, atol=1e-5)


def test_two_segments_of_opposite_curvature_make_an_s():
    def opposite(data):
        no_gravity(data)
        data["segments"][1]["actuators"][0]["direction_deg"] = 180.0
    arm = edited("br2-two-segment", opposite)
    kappa = 7.7 * 120.0 / 172.368925
    kpa = np.zeros(6)
    kpa[[arm.index("prox_bend"), arm.index("dist_bend")]] = 120.0
    tip = RodModel(arm).tip_positions(kpa)[0]
    half = 0.31
    np.testing.assert_allclose(tip, [2 * (1 - math.cos(kappa * half)) / kappa, 0.0,
                                     -2 * math.sin(kappa * half) / kappa], atol=1e-5)


def with_extending(strain: float, gravity: bool = True):
    def edit(data):
        if not gravity:
            no_gravity(data)
        data["segments"][0]["actuators"].append(
            {"name": "stretch", "kind": "extending", "strain_at_ref": strain, "ref_kpa": 100.0,
             "limit_kpa": 100.0})
    return edit


def test_pure_extension_scales_the_hanging_arm():
    arm = edited("bend-twist", with_extending(0.2))
    model = RodModel(arm)
    for p, load in ((0.0, 0.0), (50.0, 12.0), (100.0, 30.0)):
        tip = model.tip_positions([0.0, 80.0, p], load)[0]       # twisting a straight arm
        np.testing.assert_allclose(tip, [0.0, 0.0, -0.25 * (1 + 0.2 * p / 100.0)], atol=1e-12)
    # without gravity a stretched arm is its unstretched shape, scaled
    light = RodModel(edited("bend-twist", with_extending(0.2, gravity=False)))
    bent = light.tip_positions([[120.0, 90.0, 0.0], [120.0, 90.0, 75.0]])
    np.testing.assert_allclose(bent[1], bent[0] * 1.15, atol=1e-9)
    # and the extension per kPa of a FREE is the same term
    def per_kpa(data):
        no_gravity(data)
        data["segments"][0]["actuators"][0]["extension_per_kpa"] = 0.001
    scaled = RodModel(edited("bend-twist", per_kpa)).tip_positions([120.0, 90.0])[0]
    np.testing.assert_allclose(scaled, RodModel(edited("bend-twist", no_gravity)).tip_positions(
        [120.0, 90.0])[0] * 1.12, atol=1e-9)


def test_stretch_agrees_with_the_independent_solver():
    arm = edited("bend-twist", with_extending(0.15))
    for kpa in ([120.0, 60.0, 80.0], [40.0, 170.0, 30.0]):
        ours = RodModel(arm).tip_positions(kpa, 6.0)[0]
        assert np.linalg.norm(ours - reference_tip(arm, kpa, 6.0)) < 1e-4


def capped(length: float, mass_g: float = 0.0, gravity: bool = True):
    def edit(data):
        if not gravity:
            no_gravity(data)
        data["segments"][0]["end_cap_m"] = length
        data["segments"][0]["end_cap_mass_g"] = mass_g
    return edit


def test_an_end_cap_is_a_straight_tangent_piece():
    arm = edited("bend-twist", capped(0.04, gravity=False))
    kappa = 8.0 * 90.0 / 150.0
    path = RodModel(arm).backbone([90.0, 0.0])[0]
    end = [(1 - math.cos(kappa * 0.25)) / kappa, 0.0, -math.sin(kappa * 0.25) / kappa]
    np.testing.assert_allclose(path[-2], end, atol=1e-6)                    # the bending length
    tangent = np.array([math.sin(kappa * 0.25), 0.0, -math.cos(kappa * 0.25)])
    np.testing.assert_allclose(path[-1] - path[-2], 0.04 * tangent, atol=1e-6)
    assert path.shape == (20 + 1 + 1, 3)                       # one exact step for the cap


@pytest.mark.parametrize("length, mass", [(0.05, 0.0), (0.03, 8.0), (0.0, 5.0)])
def test_end_caps_with_mass_agree_with_the_independent_solver(length, mass):
    arm = edited("bend-twist", capped(length, mass))
    for kpa in ([130.0, 60.0], [60.0, 150.0]):
        ours = RodModel(arm).tip_positions(kpa, 3.0)[0]
        assert np.linalg.norm(ours - reference_tip(arm, kpa, 3.0)) < 1e-4
    # a cap's mass is a load the segment carries: the heavier cap sags the segment more
    if mass:
        light = RodModel(edited("bend-twist", capped(length))).backbone([130.0, 60.0])[0]
        heavy = RodModel(arm).backbone([130.0, 60.0])[0]
        assert heavy[20, 2] < light[20, 2]


@pytest.mark.slow
def test_a_two_segment_arm_with_every_term_agrees_with_the_independent_solver():
    def everything(data):
        data["segments"][0]["end_cap_m"] = 0.02
        data["segments"][0]["end_cap_mass_g"] = 4.0
        data["segments"][1]["actuators"][0]["extension_per_kpa"] = 0.0005
        data["segments"][1]["actuators"][0]["direction_deg"] = 30.0
        data["mount"] = {"tilt_x_rad": 0.02, "tilt_y_rad": -0.01}
        data["registration"] = {"rz_rad": 0.015, "offset_m": [0.001, -0.002, 0.0]}
        data["tip"] = {"mass_g": 2.0}
    arm = edited("br2-two-segment", everything)
    kpa = np.array([90.0, 60.0, 0.0, 110.0, 0.0, 70.0])
    ours = RodModel(arm).tip_positions(kpa, 4.0)[0]
    assert np.linalg.norm(ours - reference_tip(arm, kpa, 4.0)) < 5e-4
    path = RodModel(arm).backbone(kpa, 4.0)[0]
    reference = reference_path(arm, kpa, 4.0)
    np.testing.assert_allclose(path[[0, 10, -1]], reference[[0, 20, -1]], atol=5e-4)


def test_a_batch_of_two_segment_arms_of_other_lengths():
    shorter = TWO.with_params({"dist_length_m": 0.25})
    longer = TWO.with_params({"prox_length_m": 0.35, "dist_bend_stiffness_nm2": 0.02})
    kpa = feasible(TWO, 6, 9) * 0.5
    model = RodModel(TWO)
    batch = model.tips_for_arms([TWO, shorter, longer], kpa, 3.0)
    for i, arm in enumerate((TWO, shorter, longer)):
        # the model's own steps per segment, whatever the arm's lengths
        np.testing.assert_allclose(batch[i], model.tips_for_arms([arm], kpa, 3.0)[0],
                                   atol=1e-12)
        # and an arm's own model (its steps shared in its own proportions) within microns
        np.testing.assert_allclose(batch[i], RodModel(arm).tip_positions(kpa, 3.0), atol=1e-6)
    hanging = RodModel(TWO).tips_for_arms([shorter], np.zeros((1, 6)), 0.0)[0, 0]
    np.testing.assert_allclose(hanging, [0.0, 0.0, -0.56], atol=1e-12)


def test_a_warm_start_converges_to_the_same_equilibrium():
    model = RodModel(TWO)
    kpa = feasible(TWO, 20, 4)
    cold = model.solve(kpa, 6.0)
    warm = model.solve(kpa * 1.001, 6.0, guess_nm=cold.base_moment_nm)
    np.testing.assert_allclose(warm.tip_m, model.tip_positions(kpa * 1.001, 6.0), atol=1e-8)
    assert warm.iterations < cold.iterations
