"""The paper's BR² as an arm file is the BR² br2lab had before arm files, bit for bit.

``tests/legacy_br2_model.py`` is a frozen copy of the solver and the random arms as they were
(``BR2Model``, ``RodParams``, ``random_arm``); ``RodModel(load_arm("br2").with_params(...))``
must give exactly its numbers (``np.array_equal``, not a tolerance) over random pressures,
loads, every random arm and every extension term alone, and every hash it keyed caches,
policies and model files with must stand."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from br2lab.physics.arm import LEGACY_STRUCTURE_DIGEST, load_arm
from br2lab.physics.arms import random_arm
from br2lab.physics.model import RodModel
from br2lab.physics.modelfile import load_model
from br2lab.physics.workspace import Lattice, compute_workspace
from tests import legacy_br2_model as legacy

BR2 = load_arm("br2")
SEEDS = tuple(range(24))
"""Random arms: the rig files', the tests' and the benchmarks' seeds are all below 24."""


def arm_of(params: legacy.RodParams):
    return BR2.with_params(dataclasses.asdict(params))


def points(seed: int, n: int = 160):
    """Random pressures on both halves (and some vented, some at the limits) and loads."""
    rng = np.random.default_rng([seed, 20])
    bend = rng.uniform(0, legacy.BEND_MAX_KPA, n)
    rot = rng.uniform(0, legacy.ROT_MAX_KPA, n)
    half = rng.integers(0, 2, n)
    bend[:4], rot[:4] = [0, legacy.BEND_MAX_KPA, 0, legacy.BEND_MAX_KPA], [0, 0, 190, 193.05]
    rot1, rot2 = np.where(half == 0, rot, 0.0), np.where(half == 1, rot, 0.0)
    load = rng.uniform(0, legacy.LOAD_MAX_G, n)
    return bend, rot1, rot2, load


def test_the_arm_files_structure_is_the_legacy_one():
    assert BR2.structure_hash == LEGACY_STRUCTURE_DIGEST and BR2.is_legacy
    assert BR2.parameters == {**dataclasses.asdict(legacy.RodParams()),
                              **{k: v for k, v in BR2.parameters.items()
                                 if k not in dataclasses.asdict(legacy.RodParams())}}
    assert BR2.channel_names == ("bend", "rot1", "rot2")
    assert list(BR2.limits_kpa) == [legacy.BEND_MAX_KPA, legacy.ROT_MAX_KPA, legacy.ROT_MAX_KPA]


def test_every_hash_stands():
    assert load_model("nominal").hash == "d5ddb5809bef6460"
    assert RodModel(BR2).hash() == legacy.BR2Model().hash() == "d5ddb5809bef6460"
    assert RodModel(BR2, n_steps=40, tol=1e-10).hash() == legacy.BR2Model(
        n_steps=40, tol=1e-10).hash()
    assert Lattice.from_arm(BR2).hash() == "e7b5a8ff191d447e"
    pinned = {0: "bbff25fafc973a68", 1: "022677084df03a6c", 2: "3af65e814e138ff0",
              3: "43d3a6a4e1195ed9", 4: "0cb7115264cbf39c"}   # before arm files
    for seed, digest in pinned.items():
        assert RodModel(random_arm(seed, BR2)).hash() == digest
    for seed in SEEDS:
        assert RodModel(random_arm(seed, BR2)).hash() == legacy.BR2Model(
            legacy.random_arm(seed)).hash()


@pytest.mark.parametrize("seed", SEEDS)
def test_random_arms_draw_what_they_always_drew(seed):
    drawn = random_arm(seed, BR2)
    assert drawn == arm_of(legacy.random_arm(seed))
    assert {k: drawn.parameters[k] for k in legacy.SPREADS} == {
        k: getattr(legacy.random_arm(seed), k) for k in legacy.SPREADS}


@pytest.mark.parametrize("seed", (None, *SEEDS))
def test_tips_backbones_and_moments_are_bit_for_bit(seed):
    params = legacy.RodParams() if seed is None else legacy.random_arm(seed)
    old, new = legacy.BR2Model(params), RodModel(arm_of(params))
    bend, rot1, rot2, load = points(seed or 0)
    kpa = np.stack([bend, rot1, rot2], axis=-1)
    a, b = old.solve(bend, rot1, rot2, load), new.solve(kpa, load)
    assert np.array_equal(a.tip_m, b.tip_m)
    assert np.array_equal(a.base_moment_nm, b.base_moment_nm)
    assert np.array_equal(a.residual_nm, b.residual_nm) and a.iterations == b.iterations
    assert np.array_equal(old.backbone(bend[:20], rot1[:20], rot2[:20], load[:20]),
                          new.backbone(kpa[:20], load[:20]))
    assert np.array_equal(old.tip_path(bend[:30], rot1[:30], rot2[:30], 6.0),
                          new.tip_path(kpa[:30], 6.0))


EXTENSION_VALUES = {"bend_offset_kpa": 12.0, "rot1_offset_kpa": -7.0, "rot2_offset_kpa": 5.0,
                    "rot1_gain": 0.8, "rot2_gain": 1.3, "bend_play_kpa": 3.0,
                    "rot1_play_kpa": 2.0, "rot2_play_kpa": 6.0, "base_tilt_x_rad": 0.02,
                    "base_tilt_y_rad": -0.03, "tip_mass_g": 2.5, "bend_exponent": 1.2,
                    "twist_saturation_per_kpa": 0.01, "stiffening_bend_per_kpa": 0.002,
                    "stiffening_rot_per_kpa": -0.001, "coupling": 0.15, "length_m": 0.29,
                    "gravity_m_s2": 0.0}


@pytest.mark.parametrize("name", sorted(set(legacy.EXTENSIONS) | set(EXTENSION_VALUES)))
def test_each_term_alone_is_bit_for_bit(name):
    params = dataclasses.replace(legacy.RodParams(), **{name: EXTENSION_VALUES[name]})
    old, new = legacy.BR2Model(params), RodModel(arm_of(params))
    bend, rot1, rot2, load = points(7, 80)
    kpa = np.stack([bend, rot1, rot2], axis=-1)
    assert np.array_equal(old.tip_positions(bend, rot1, rot2, load), new.tip_positions(kpa, load))
    assert np.array_equal(old.tip_path(bend, rot1, rot2, 9.0), new.tip_path(kpa, 9.0))
    assert old.hash() == new.hash()


def test_batches_of_parameter_sets_are_bit_for_bit_warm_starts_included():
    sets = [legacy.RodParams(), legacy.random_arm(3), legacy.random_arm(11)]
    arms = [arm_of(p) for p in sets]
    bend, rot1, rot2, load = points(5, 40)
    rows = np.stack([bend, rot1, rot2], axis=-1)
    old, new = legacy.BR2Model(sets[0]), RodModel(arms[0])
    assert np.array_equal(old.tips_for_params(sets, bend, rot1, rot2, load),
                          new.tips_for_arms(arms, rows, load))
    # per-set pressures (a set's own play) and a warm start, as a fit's Jacobian does it
    per_set = np.stack([rows, rows * 0.9, rows * 0.8])
    first = old.solve_for_params(sets, per_set[..., 0], per_set[..., 1], per_set[..., 2], load)
    guess = first.base_moment_nm + 1e-3
    a = old.solve_for_params(sets, per_set[..., 0], per_set[..., 1], per_set[..., 2], load,
                             guess_nm=guess)
    b = new.solve_for_arms(arms, per_set, load, guess_nm=guess)
    assert np.array_equal(a.tip_m, b.tip_m) and np.array_equal(a.base_moment_nm,
                                                               b.base_moment_nm)


def test_the_papers_tip_table_is_bit_for_bit():
    lattice = Lattice.from_arm(BR2)
    new = compute_workspace(RodModel(BR2), 12.0, lattice).tips_m
    i_bend, i_rot, half = np.meshgrid(np.arange(51), np.arange(29), [0, 1], indexing="ij")
    step_b, step_r = legacy.BEND_MAX_KPA / 50, legacy.ROT_MAX_KPA / 28
    rot = i_rot.ravel() * step_r
    old = legacy.BR2Model().tip_positions(i_bend.ravel() * step_b,
                                          np.where(half.ravel() == 0, rot, 0.0),
                                          np.where(half.ravel() == 1, rot, 0.0), 12.0)
    assert np.array_equal(new, old.reshape(51, 29, 2, 3).transpose(2, 0, 1, 3))


def test_refusals_name_the_same_fields_and_limits():
    new = RodModel(BR2)
    for bad in ([200.0, 0.0, 0.0], [50.0, -1.0, 0.0], [50.0, 0.0, 200.0]):
        with pytest.raises(ValueError) as ours:
            new.tip_positions(bad)
        with pytest.raises(ValueError) as theirs:
            legacy.BR2Model().tip_positions(*bad)
        assert str(ours.value) == str(theirs.value)
