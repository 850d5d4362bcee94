"""What a real arm adds to the rod model (``docs/model.md``, "What a real arm adds"): each term
at its identity changes nothing, each against an independent solve or an exact equivalence."""

from __future__ import annotations

import json

import numpy as np
import pytest

from br2lab.physics.arm import ArmError, load_arm
from br2lab.physics.model import RodModel, play
from br2lab.resources import POLICIES_DIR
from tests.rod_reference import reference_tip

BR2 = load_arm("br2")
ARM = BR2.with_params(dict(
    bend_offset_kpa=8.0, rot1_offset_kpa=-3.0, rot2_offset_kpa=5.0, rot1_gain=0.9,
    rot2_gain=1.12, base_tilt_x_rad=0.025, base_tilt_y_rad=-0.015, tip_mass_g=2.5,
    stiffening_bend_per_kpa=0.001, bend_exponent=1.15))
"""An arm that uses every static term at once."""

EXTENSIONS = {name: info.identity for name, info in BR2.parameter_info.items() if info.extension}
"""The extension terms of the BR² and their identity values."""


def kpa(bend, rot1=0.0, rot2=0.0):
    return np.stack(np.broadcast_arrays(*(np.asarray(v, dtype=float)
                                          for v in (bend, rot1, rot2))), axis=-1)


def test_every_parameter_has_a_unit_and_identities_leave_hash_and_tips_unchanged():
    assert all(info.unit for info in BR2.parameter_info.values())
    card = json.loads((POLICIES_DIR / "improved" / "card.json").read_text())
    assert RodModel(BR2).hash() == card["model_hash"]   # trained before the extensions existed
    explicit = BR2.with_params(EXTENSIONS)
    assert RodModel(explicit).hash() == RodModel(BR2).hash()
    assert {"bend_offset_kpa", "rot2_gain", "base_tilt_x_rad", "tip_mass_g",
            "registration.rz_rad", "bundle.end_cap_m", "bend.extension_per_kpa"} <= set(EXTENSIONS)
    for name, identity in EXTENSIONS.items():
        moved = BR2.with_params({name: identity + 0.001})
        assert RodModel(moved).hash() != RodModel(BR2).hash(), name
    points = kpa([0.0, 60.0, 150.0], [0.0, 90.0, 0.0], [0, 0, 120.0])
    assert np.array_equal(RodModel(explicit).tip_positions(points, 6.0),
                          RodModel(BR2).tip_positions(points, 6.0))


@pytest.mark.parametrize("pressures", [(0.0, 0.0, 0.0), (60.0, 40.0, 0.0), (150.0, 0.0, 120.0),
                                       (120.0, 150.0, 0.0)])
def test_the_extended_arm_agrees_with_the_independent_solver(pressures):
    ours = RodModel(ARM).tip_positions(np.array(pressures), 6.0)[0]
    assert np.abs(ours - reference_tip(ARM, pressures, 6.0)).max() < 1e-4


def test_offsets_and_gains_are_the_pressure_the_free_feels():
    plain = RodModel(BR2)
    shifted = RodModel(BR2.with_params({"bend_offset_kpa": 10.0, "rot2_gain": 1.2}))
    assert np.allclose(shifted.tip_positions(kpa(50.0, 0.0, 100.0)),
                       plain.tip_positions(kpa(40.0, 0.0, 120.0)), atol=1e-12)
    below = shifted.tip_positions(kpa(9.0))[0]            # inside the dead zone: straight
    assert np.allclose(below, [0.0, 0.0, -0.31], atol=1e-9)


def test_tip_mass_adds_to_the_load():
    heavy = RodModel(BR2.with_params({"tip_mass_g": 3.0})).tip_positions(kpa(120.0, 60.0), 6.0)
    assert np.allclose(heavy, RodModel(BR2).tip_positions(kpa(120.0, 60.0), 9.0), atol=1e-12)


def test_a_tilted_base_without_gravity_is_only_a_change_of_frame():
    for tilt in ((0.05, 0.0), (0.0, -0.08), (0.03, 0.04)):
        arm = BR2.with_params({"gravity_m_s2": 0.0})
        tilted = arm.with_params({"base_tilt_x_rad": tilt[0], "base_tilt_y_rad": tilt[1]})
        assert np.allclose(RodModel(tilted).tip_positions(kpa(100.0, 50.0)),
                           RodModel(arm).tip_positions(kpa(100.0, 50.0)), atol=1e-12)


def test_a_tilted_base_sags_towards_gravity_in_its_own_frame():
    arm = BR2.with_params({"base_tilt_x_rad": 0.03})
    tip = RodModel(arm).tip_positions(kpa(0.0))[0]
    gravity = arm.base_tilt.T @ np.array([0.0, 0.0, -1.0])
    assert gravity[1] < 0 and tip[1] < 0   # gravity leans to -y in the base frame, and the tip
    assert abs(tip[1]) < 0.31 * np.sin(0.03)   # a soft arm sags less than a rigid one would swing


def test_the_registration_is_a_rigid_transform_of_every_point():
    moved = BR2.with_params({"registration.rz_rad": 0.02, "registration.rx_rad": -0.01,
                             "registration.x_m": 0.002, "registration.z_m": -0.001})
    rotation, offset = moved.registration
    assert np.allclose(rotation @ rotation.T, np.eye(3)) and np.linalg.det(rotation) > 0
    points = kpa([0.0, 90.0, 160.0], [0.0, 60.0, 0.0], [0.0, 0.0, 100.0])
    plain, registered = RodModel(BR2), RodModel(moved)
    assert np.allclose(registered.tip_positions(points, 6.0),
                       plain.tip_positions(points, 6.0) @ rotation.T + offset, atol=1e-12)
    assert np.allclose(registered.backbone(points, 6.0),
                       plain.backbone(points, 6.0) @ rotation.T + offset, atol=1e-12)
    assert np.abs(registered.tip_positions(points[1], 6.0)[0]
                  - reference_tip(moved, points[1], 6.0)).max() < 1e-4


def test_play_holds_within_its_band_and_follows_outside_it():
    seq = np.array([[50, 0, 0], [52, 0, 0], [40, 0, 0], [47, 0, 0], [30, 0, 0], [0, 0, 0],
                    [20, 0, 0]], dtype=float)
    out = play(seq, (5.0, 0.0, 0.0))
    assert out[:, 0].tolist() == [45, 47, 45, 45, 35, 0, 15]
    assert np.array_equal(play(seq, (0, 0, 0)), seq)


def test_the_tip_depends_on_the_path_with_hysteresis():
    model = RodModel(BR2.with_params({"bend_play_kpa": 4.0}))
    from_below = model.tip_path(kpa([60.0, 100.0]))[1]
    from_above = model.tip_path(kpa([140.0, 100.0]))[1]
    plain = RodModel(BR2)
    assert np.allclose(from_below, plain.tip_positions(kpa(96.0))[0], atol=1e-12)
    assert np.allclose(from_above, plain.tip_positions(kpa(104.0))[0], atol=1e-12)
    assert np.linalg.norm(from_above - from_below) > 0.005


def test_many_arms_in_one_batch_match_one_solve_each_whatever_their_length():
    sets = [BR2, ARM, ARM.with_params({"bend_stiffness_nm2": 0.02, "base_tilt_y_rad": 0.0}),
            BR2.with_params({"length_m": 0.27}), ARM.with_params({"length_m": 0.35})]
    points = kpa([30.0, 120.0, 160.0], [60.0, 0.0, 0.0], [0.0, 40.0, 150.0])
    batch = RodModel(BR2).tips_for_arms(sets, points, 6.0)
    for i, arm in enumerate(sets):
        assert np.allclose(batch[i], RodModel(arm).tip_positions(points, 6.0), atol=1e-12)
    assert np.allclose(RodModel(sets[3]).tip_positions(kpa(0.0)), [[0, 0, -0.27]], atol=1e-12)
    with pytest.raises(ValueError, match="structure"):
        RodModel(BR2).tips_for_arms([BR2, load_arm("bend-twist")], points, 0.0)
    with pytest.raises(ValueError, match=r"kpa: \(N, 3\) or \(2, N, 3\) pressures"):
        RodModel(BR2).tips_for_arms([BR2, ARM], np.stack([points] * 3), 0.0)


@pytest.mark.parametrize("field, value", [("rot2_gain", 3.0), ("bend_play_kpa", -1.0),
                                          ("base_tilt_x_rad", 0.5), ("tip_mass_g", 60.0),
                                          ("registration.x_m", 0.2), ("bundle.end_cap_m", -0.01),
                                          ("bend.extension_per_kpa", 0.01)])
def test_out_of_range_extensions_are_refused_naming_the_field(field, value):
    with pytest.raises(ArmError, match=field.replace(".", r"\.")):
        BR2.with_params({field: value})
