"""The rod model against the checks of ``docs/model.md``: analytical shapes, invariances, an
independent solver."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import cumulative_trapezoid
from scipy.linalg import expm

from br2lab.physics.arm import ArmError, load_arm
from br2lab.physics.model import LOAD_MAX_G, R0, ModelInputError, RodModel
from tests.br2 import BEND_MAX_KPA, ROT_MAX_KPA
from tests.rod_reference import reference_tip

LOADS = (0.0, 6.0, 9.0, 12.0, 18.0)
BR2 = load_arm("br2")
NO_GRAVITY = BR2.with_params({"gravity_m_s2": 0.0})


def kpa(bend, rot1=0.0, rot2=0.0):
    """(N, 3) BR² pressures from broadcastable bend, rot1, rot2."""
    return np.stack(np.broadcast_arrays(*(np.asarray(v, dtype=float)
                                          for v in (bend, rot1, rot2))), axis=-1)


def rest_curvature(arm, bend_kpa):
    return arm.strain(arm.index("bend"), np.asarray(bend_kpa, dtype=float))


def rest_twist(arm, rot_kpa):
    return arm.strain(arm.index("rot1"), np.asarray(rot_kpa, dtype=float))


@pytest.fixture(scope="module")
def model():
    return RodModel(BR2)


@pytest.mark.parametrize("bend_kpa", [10.0, 60.0, 120.0, BEND_MAX_KPA])
def test_gravity_off_pure_bending_is_a_circular_arc(bend_kpa):
    model = RodModel(NO_GRAVITY)
    kappa = rest_curvature(NO_GRAVITY, bend_kpa)
    length = NO_GRAVITY.parameters["length_m"]
    tip = model.tip_positions(kpa(bend_kpa))[0]
    expected = [(1 - math.cos(kappa * length)) / kappa, 0.0, -math.sin(kappa * length) / kappa]
    np.testing.assert_allclose(tip, expected, atol=1e-6)
    # the whole backbone lies on the circle of radius 1/kappa centred at (1/kappa, 0, 0)
    path = model.backbone(kpa(bend_kpa))[0]
    radius = np.hypot(path[:, 0] - 1 / kappa, path[:, 2])
    np.testing.assert_allclose(radius, 1 / kappa, atol=1e-6)


@pytest.mark.slow
@pytest.mark.parametrize("bend_kpa, rot1_kpa, rot2_kpa",
                         [(80.0, 40.0, 0.0), (BEND_MAX_KPA, ROT_MAX_KPA, 0.0), (30.0, 0.0, 150.0)])
def test_gravity_off_general_rest_strain_is_an_exact_helix(bend_kpa, rot1_kpa, rot2_kpa):
    model = RodModel(NO_GRAVITY)
    twist = rest_twist(NO_GRAVITY, rot1_kpa) - rest_twist(NO_GRAVITY, rot2_kpa)
    u = np.array([rest_curvature(NO_GRAVITY, bend_kpa), 0.0, twist])
    u_hat = np.array([[0, -u[2], u[1]], [u[2], 0, -u[0]], [-u[1], u[0], 0]])
    s = np.linspace(0.0, NO_GRAVITY.parameters["length_m"], 4001)
    tangents = np.array([(R0 @ expm(si * u_hat))[:, 2] for si in s])
    helix = cumulative_trapezoid(tangents, s, axis=0, initial=0.0)
    path = model.backbone(kpa(bend_kpa, rot1_kpa, rot2_kpa))[0]
    nodes = np.linspace(0, len(s) - 1, model.n_steps + 1).astype(int)
    np.testing.assert_allclose(path, helix[nodes], atol=2e-6)


@pytest.mark.parametrize("load_g", [0.0, 9.0, 18.0, LOAD_MAX_G])
def test_zero_bending_pressure_leaves_the_tip_hanging_straight(model, load_g):
    rot = np.linspace(0.0, ROT_MAX_KPA, 15)
    tips = np.concatenate([model.tip_positions(kpa(0.0, rot, 0.0), load_g),
                           model.tip_positions(kpa(0.0, 0.0, rot), load_g)])
    np.testing.assert_allclose(tips, np.tile([0.0, 0.0, -BR2.parameters["length_m"]], (30, 1)),
                               atol=1e-9)


def test_second_rotating_free_is_the_exact_mirror(model):
    rng = np.random.default_rng(1)
    bend = rng.uniform(0, BEND_MAX_KPA, 50)
    rot = rng.uniform(0, ROT_MAX_KPA, 50)
    load = rng.choice(LOADS, 50)
    first = model.tip_positions(kpa(bend, rot, 0.0), load)
    second = model.tip_positions(kpa(bend, 0.0, rot), load)
    np.testing.assert_allclose(second, first * [1, -1, 1], atol=1e-10)
    assert np.all(first[bend > 5, 1][rot[bend > 5] > 5] < 0), "rot1 sweeps the tip towards -Y"


def test_bending_moves_the_tip_towards_plus_x(model):
    tips = model.tip_positions(kpa(np.linspace(10, BEND_MAX_KPA, 10)))
    assert np.all(tips[:, 0] > 0)
    np.testing.assert_allclose(tips[:, 1], 0.0, atol=1e-12)


def test_tip_within_arm_length_and_residual_at_tolerance(model):
    rng = np.random.default_rng(2)
    bend = rng.uniform(0, BEND_MAX_KPA, 400)
    rot = rng.uniform(0, ROT_MAX_KPA, 400)
    load = rng.uniform(0, LOAD_MAX_G, 400)
    solution = model.solve(kpa(bend, rot, 0.0), load)
    assert np.all(np.linalg.norm(solution.tip_m, axis=1) <= BR2.parameters["length_m"] + 1e-9)
    assert np.all(solution.residual_nm <= model.tol)


def test_halving_the_step_changes_the_tip_by_far_less_than_a_millimetre():
    rng = np.random.default_rng(3)
    args = (kpa(rng.uniform(0, BEND_MAX_KPA, 100), rng.uniform(0, ROT_MAX_KPA, 100), 0.0),
            rng.choice(LOADS, 100))
    coarse = RodModel(BR2, n_steps=20).tip_positions(*args)
    fine = RodModel(BR2, n_steps=40).tip_positions(*args)
    assert np.abs(coarse - fine).max() < 1e-5  # 10 micrometres


def test_forced_continuation_finds_the_same_equilibria():
    rng = np.random.default_rng(4)
    args = (kpa(rng.uniform(0, BEND_MAX_KPA, 200), rng.uniform(0, ROT_MAX_KPA, 200), 0.0),
            rng.choice(LOADS, 200))
    direct = RodModel(BR2).tip_positions(*args)
    continued = RodModel(BR2, first_stages=16).tip_positions(*args)
    np.testing.assert_allclose(direct, continued, atol=1e-8)


@pytest.mark.slow
@pytest.mark.parametrize("load_g", LOADS)
def test_agrees_with_an_independent_adaptive_solver(model, load_g):
    points = [(0.0, 0.0), (40.0, 150.0), (90.0, 60.0), (130.0, 190.0), (BEND_MAX_KPA, 0.0),
              (BEND_MAX_KPA, ROT_MAX_KPA), (160.0, 100.0)]
    ours = model.tip_positions(kpa([p[0] for p in points], [p[1] for p in points]), load_g)
    reference = np.array([reference_tip(BR2, [b, r, 0.0], load_g) for b, r in points])
    assert np.abs(ours - reference).max() < 1e-4  # 0.1 mm


def test_agrees_with_the_independent_solver_on_a_soft_arm_with_every_knob():
    arm = BR2.with_params(dict(bend_stiffness_nm2=0.01, twist_stiffness_nm2=0.008,
                               mass_per_length_kg_m=0.3, bend_exponent=1.2,
                               twist_saturation_per_kpa=0.01, stiffening_bend_per_kpa=0.002,
                               stiffening_rot_per_kpa=0.001, coupling=0.1))
    model = RodModel(arm)
    points = [(50.0, 100.0, 0.0, 18.0), (BEND_MAX_KPA, 0.0, 120.0, 12.0), (120.0, 60.0, 0.0, 6.0)]
    for bend, rot1, rot2, load in points:
        ours = model.tip_positions(kpa(bend, rot1, rot2), load)[0]
        assert np.abs(ours - reference_tip(arm, [bend, rot1, rot2], load)).max() < 1e-4


def test_knobs_change_the_tip():
    base = RodModel(BR2).tip_positions(kpa(120.0, 100.0, 0.0), 6.0)[0]
    for knob in ({"bend_exponent": 1.3}, {"twist_saturation_per_kpa": 0.02},
                 {"stiffening_bend_per_kpa": 0.003}, {"coupling": 0.2}):
        tip = RodModel(BR2.with_params(knob)).tip_positions(kpa(120.0, 100.0, 0.0), 6.0)[0]
        assert np.linalg.norm(tip - base) > 1e-3, knob


def test_tip_load_lowers_the_tip_and_shrinks_the_reach(model):
    bend = np.repeat(np.linspace(20, BEND_MAX_KPA, 8), 5)
    rot = np.tile(np.linspace(0, ROT_MAX_KPA, 5), 8)
    tips = np.stack([model.tip_positions(kpa(bend, rot, 0.0), load) for load in LOADS])
    assert np.all(np.diff(tips[:, :, 2], axis=0) < 0), "each added gram lowers the tip"
    radial = np.hypot(tips[:, :, 0], tips[:, :, 1])
    assert np.all(np.diff(radial.max(axis=1)) < 0), "the reach shrinks with load"
    # the paper's loads move the tip by centimetres, i.e. several 1 cm state-grid cells
    assert np.abs(tips[-1] - tips[0]).max() > 0.02


@pytest.mark.parametrize("kwargs, words", [
    ({"bend_kpa": -1.0}, ["bend_kpa", "-1.0", "172.36"]),
    ({"bend_kpa": 172.5}, ["bend_kpa", "172.5", "172.36"]),
    ({"bend_kpa": float("nan")}, ["bend_kpa", "not finite"]),
    ({"rot1_kpa": 200.0}, ["rot1_kpa", "200.0", "193.05"]),
    ({"rot1_kpa": float("inf")}, ["rot1_kpa", "not finite"]),
    ({"rot2_kpa": -0.5}, ["rot2_kpa", "-0.5", "193.05"]),
    ({"load_g": -2.0}, ["load_g", "-2.0", f"{LOAD_MAX_G}"]),
    ({"load_g": float("nan")}, ["load_g", "not finite"]),
    ({"load_g": LOAD_MAX_G + 1}, ["load_g", f"{LOAD_MAX_G}"]),
    ({"rot1_kpa": 10.0, "rot2_kpa": 10.0}, ["rot1_kpa", "rot2_kpa", "both"]),
])
def test_bad_inputs_are_refused_naming_the_field_and_limit(model, kwargs, words):
    args = {"bend_kpa": 50.0, "rot1_kpa": 0.0, "rot2_kpa": 0.0, "load_g": 0.0, **kwargs}
    with pytest.raises(ModelInputError) as error:
        model.tip_positions(kpa(args["bend_kpa"], args["rot1_kpa"], args["rot2_kpa"]),
                            args["load_g"])
    for word in words:
        assert word in str(error.value)


def test_bad_input_in_a_batch_names_its_index(model):
    with pytest.raises(ModelInputError, match="index 2"):
        model.tip_positions(kpa([10.0, 20.0, 999.0]))


def test_broadcasting_and_shapes(model):
    assert model.tip_positions([50.0, 20.0, 0.0]).shape == (1, 3)
    assert model.tip_positions(kpa([50.0, 60.0, 70.0], 20.0), [0.0, 6.0, 9.0]).shape == (3, 3)
    assert model.backbone(kpa([50.0, 60.0], 20.0)).shape == (2, model.n_steps + 1, 3)
    with pytest.raises(ModelInputError, match="3 channels"):
        model.tip_positions([50.0, 20.0])


@pytest.mark.parametrize("field, value", [
    ("length_m", 0.0), ("bend_stiffness_nm2", -0.01), ("twist_stiffness_nm2", float("nan")),
    ("mass_per_length_kg_m", -0.1), ("bend_exponent", 0.0), ("kappa_max_per_m", float("inf")),
    ("stiffening_bend_per_kpa", -0.01),
])
def test_non_physical_parameters_are_refused(field, value):
    with pytest.raises(ArmError, match=field):
        BR2.with_params({field: value})


def test_parameter_hash_tracks_every_parameter():
    nominal = RodModel(BR2).hash()
    assert RodModel(load_arm("br2")).hash() == nominal
    for name, value in BR2.parameters.items():
        info = BR2.parameter_info[name]
        moved = value * 1.01 if value else 0.01 * max(info.plausible, key=abs)
        assert RodModel(BR2.with_params({name: moved})).hash() != nominal, name
    assert BR2.with_params(BR2.parameters) == BR2
    with pytest.raises(ArmError, match="youngs_modulus is not a parameter"):
        BR2.with_params({"youngs_modulus": 1.0})
