"""Arm descriptions (``arms/<name>.toml``, ``br2lab.physics.arm``): every rule of the schema
refuses a file naming the file, the dotted field and the limit; the resolved Arm converts,
checks and sets what the layers above it rely on."""

from __future__ import annotations

import copy
import tomllib

import numpy as np
import pytest

from br2lab.physics.arm import (
    ACTUATOR_KINDS,
    LEAF_KINDS,
    LEGACY_STRUCTURE_DIGEST,
    ArmError,
    ModelInputError,
    load_arm,
    parse_arm,
)
from br2lab.resources import ARMS_DIR

BR2_FILE = tomllib.loads((ARMS_DIR / "br2.toml").read_text())
BR2 = load_arm("br2")


def br2(**changes):
    """A copy of br2.toml's tables with dotted-path changes applied (None deletes a key)."""
    data = copy.deepcopy(BR2_FILE)
    for path, value in changes.items():
        *parents, key = path.split("__")
        node = data
        for part in parents:
            node = node[int(part)] if part.isdigit() else node[part]
        if value is None:
            del node[int(key) if key.isdigit() else key]
        else:
            node[int(key) if key.isdigit() else key] = value
    return data


def refused(data, *words, source="arms/x.toml"):
    with pytest.raises(ArmError) as error:
        parse_arm(data, source=source)
    message = str(error.value)
    assert message.startswith(f"{source}: "), message
    for word in words:
        assert word in message, message
    return message


ACT = "segments__0__actuators"


@pytest.mark.parametrize("changes, words", [
    # the file
    ({"format": "br2lab-arm/9"}, ["format = 'br2lab-arm/9' must be 'br2lab-arm/1'"]),
    ({"name": "../etc"}, ["name = '../etc' must be"]),
    ({"colour": "red"}, ["colour is not a known field"]),
    ({"gravity_m_s2": True}, ["gravity_m_s2 = True must be a finite number"]),
    ({"gravity_m_s2": "9.81"}, ["gravity_m_s2 = '9.81' must be a finite number"]),
    ({"segments__0__length_m": None}, ["segments[0].length_m is required"]),
    ({f"{ACT}__1__stiffnes_per_kpa": 0.1},
     ["segments[0].actuators[1].stiffnes_per_kpa is not a known field"]),
    ({"segments__0__actuators": []}, ["segments have no actuators", "at least one channel"]),
    # names
    ({f"{ACT}__0__name": "Bend"}, ["segments[0].actuators[0].name = 'Bend' must be a lower-case"]),
    ({f"{ACT}__2__name": "rot1"}, ["segments[0].actuators[2].name = 'rot1' is already",
                                   "unique"]),
    ({"segments__0__name": "bend"}, ["segments[0].actuators[0].name = 'bend' is already "
                                     "segments[0].name"]),
    ({"segments__0__name": "mount"}, ["segments[0].name = 'mount' is reserved"]),
    ({f"{ACT}__0__name": "tip"}, ["segments[0].actuators[0].name = 'tip' is reserved"]),
    ({f"{ACT}__0__name": "pressures"}, ["segments[0].actuators[0].name = 'pressures' is "
                                        "reserved", "pressures_kpa"]),
    # kinds and their keys
    ({f"{ACT}__0__kind": "curling"}, ["segments[0].actuators[0].kind = 'curling' must be one "
                                      "of bending, twisting, extending"]),
    ({f"{ACT}__1__handedness": None}, ["segments[0].actuators[1].handedness is required for a "
                                       "twisting actuator"]),
    ({f"{ACT}__1__handedness": 2}, ["segments[0].actuators[1].handedness = 2 must be +1 or -1"]),
    ({f"{ACT}__0__handedness": 1}, ["segments[0].actuators[0].handedness is only for a "
                                    "twisting actuator"]),
    ({f"{ACT}__1__direction_deg": 90.0}, ["segments[0].actuators[1].direction_deg is only for a "
                                          "bending actuator"]),
    ({f"{ACT}__0__direction_deg": 400.0}, ["segments[0].actuators[0].direction_deg = 400",
                                           "[-360, 360]"]),
    # limits and wiring
    ({f"{ACT}__1__limit_kpa": 900.0}, ["segments[0].actuators[1].limit_kpa = 900 exceeds 500 kPa"]),
    ({f"{ACT}__1__limit_kpa": 0.0}, ["segments[0].actuators[1].limit_kpa = 0 must be > 0"]),
    ({f"{ACT}__2__ao": "A_1"}, ["segments[0].actuators[2].ao = 'A_1' is also rot1's"]),
    ({f"{ACT}__2__monitor": "A_0"}, ["segments[0].actuators[2].monitor = 'A_0' is also bend's"]),
    # exclusive groups
    ({"exclusive": [["rot1"]]}, ["exclusive[0] = ['rot1'] must name at least 2 channels"]),
    ({"exclusive": [["rot1", "rot3"]]}, ["exclusive[0] names 'rot3', not a channel"]),
    ({"exclusive": [["rot1", "rot2"], ["bend", "rot2"]]},
     ["exclusive[1] names 'rot2' again", "at most one group"]),
])
def test_every_rule_of_the_file_names_the_field_and_the_limit(changes, words):
    refused(br2(**changes), *words)


def lattice(*axes, mirror=None):
    return {"axes": list(axes), **({"mirror": mirror} if mirror else {})}


BEND = {"name": "bend", "channels": ["bend"], "count": 51, "max_kpa": 172.36}
ROT = {"name": "rot", "channels": ["rot1", "rot2"], "count": 29, "max_kpa": 193.05}


@pytest.mark.parametrize("table, words", [
    (lattice(BEND, {**ROT, "channels": ["rot1", "rot3"]}),
     ["lattice.axes[1].channels names 'rot3', not a channel"]),
    (lattice(BEND, {**ROT, "channels": ["bend", "rot1"]}),
     ["lattice.axes[1].channels names 'bend', already on axis bend"]),
    (lattice({**BEND, "channels": ["bend", "rot1"]}, {**ROT, "channels": ["rot2"]}),
     ["lattice.axes[0].channels = ['bend', 'rot1']", "exactly one exclusive group"]),
    (lattice({**BEND, "max_kpa": 180.0}, ROT),
     ["lattice.axes[0].max_kpa = 180 must be > 0 and at most 172.36 kPa"]),
    (lattice(BEND, {**ROT, "count": 1}), ["lattice.axes[1].count = 1 must be from 2 to 401"]),
    (lattice(BEND, {**ROT, "count": 402}), ["lattice.axes[1].count = 402 must be from 2 to 401"]),
    (lattice({**BEND, "count": 401}, {**ROT, "count": 401}, {"name": "x", "channels": ["bend"],
                                                               "count": 7, "max_kpa": 1.0}),
     ["lattice.axes[2].channels names 'bend', already on axis bend"]),
    (lattice(BEND, {**ROT, "name": "bend"}), ["lattice.axes[1].name = 'bend'", "unique"]),
    (lattice(BEND, ROT, mirror={"axis": "twist", "plane": "xz"}),
     ["lattice.mirror.axis = 'twist' is not an axis"]),
    (lattice(BEND, ROT, mirror={"axis": "bend", "plane": "xz"}),
     ["lattice.mirror.axis = 'bend' has 1 channel(s)", "exactly two"]),
    (lattice(BEND, ROT, mirror={"axis": "rot", "plane": "xy"}), ["lattice.mirror.plane"]),
])
def test_every_rule_of_the_lattice(table, words):
    refused(br2(lattice=table), *words)


def test_a_lattice_too_large_for_the_exact_planner_says_use_the_continuous_one():
    data = br2(lattice=lattice({**BEND, "count": 401}, {**ROT, "count": 401}))
    data["segments"][0]["actuators"].append({"name": "extra", "kind": "extending",
                                             "strain_at_ref": 0.01, "ref_kpa": 100.0,
                                             "limit_kpa": 100.0})
    data["lattice"]["axes"].append({"name": "extra", "channels": ["extra"], "count": 13,
                                    "max_kpa": 100.0})
    refused(data, "lattice has 4,180,826 points", "more than 2,000,000",
            "use the continuous planner")
    data["lattice"]["axes"][2]["count"] = 6                    # 2 x 401 x 401 x 6 < 2 000 000
    assert parse_arm(data).lattice_spec.axes[2].count == 6


@pytest.mark.parametrize("changes, words", [
    ({"parameters__kappa": "bend.strain"}, ["parameters.kappa names 'bend.strain', not a leaf"]),
    ({"parameters__kappa": "bend.strain_at_ref"},
     ["parameters.kappa names 'bend.strain_at_ref', already set by parameters.kappa_max_per_m",
      "at most one alias"]),
    ({"parameters__both": ["bend.gain", "rot1.exponent"]},
     ["parameters.both ties bend.gain (gain) and rot1.exponent (exponent)", "one kind"]),
    ({f"{ACT}__2__strain_at_ref": 5.0},
     ["parameters.tau_max_rad_per_m ties rot1.strain_at_ref = 5.2 and rot2.strain_at_ref = 5.0",
      "start equal"]),
    ({"parameters__Kappa": "bend.gain"}, ["parameters.Kappa must be a lower-case name"]),
    ({"parameters__arm": "bend.gain"}, ["parameters.arm", "reserved"]),
    ({"parameters__nothing": []}, ["parameters.nothing must name at least one leaf"]),
    ({"fit__free": ["kappa_max_per_m", "youngs_modulus"]},
     ["fit.free names 'youngs_modulus', not a parameter"]),
    ({"fit__free": ["gravity_m_s2"]}, ["fit.free names 'gravity_m_s2', a gravity a fit cannot"]),
    ({"fit__free": ["kappa_max_per_m", "kappa_max_per_m"]}, ["fit.free names a parameter twice"]),
    ({"plausible__kappa_max_per_m": {"low": 1.0, "high": 500.0}},
     ["plausible.kappa_max_per_m = [1, 500] must be an interval within [0, 100]"]),
    ({"plausible__kappa_max_per_m": {"low": 8.0, "high": 20.0}},
     ["plausible.kappa_max_per_m = [8, 20] must hold its value 7.7"]),
    ({"plausible__kappa_max_per_m": {"low": 20.0, "high": 8.0}},
     ["plausible.kappa_max_per_m = [20, 8] must be an interval"]),
    ({"plausible__youngs": {"low": 1.0, "high": 2.0}}, ["plausible.youngs is not a parameter"]),
    ({"plausible__length_m": {"low": 0.2, "high": 0.4, "reason": "x"}},
     ["plausible.length_m.reason is not a known field"]),
    ({"fit__bounds": {"length_m": [0.2, 0.4]}}, ["fit.bounds is not a known field"]),
    ({"random__youngs": ["scale", 0.9, 1.1]}, ["random.youngs is not a parameter"]),
    ({"random__tip_mass_g": ["value", 3.0, 0.5]}, ["random.tip_mass_g", "low > high"]),
    ({"random__tip_mass_g": ["value", 0.5, 80.0]},
     ["random.tip_mass_g = ['value', 0.5, 80] must draw within [0, 50]"]),
    ({"random__kappa_max_per_m": ["scale", 0.0, 1.1]}, ["a scale must be > 0"]),
    ({"random__kappa_max_per_m": ["times", 0.9, 1.1]}, ["random.kappa_max_per_m[0]"]),
])
def test_every_rule_of_the_parameters(changes, words):
    refused(br2(**changes), *words)


# one leaf of every kind, set past its plausible range
LEAF_OF_KIND = {
    "length": "segments__0__length_m", "bend_stiffness": "segments__0__bend_stiffness_nm2",
    "twist_stiffness": "segments__0__twist_stiffness_nm2",
    "mass_per_length": "segments__0__mass_per_length_kg_m", "coupling": "segments__0__coupling",
    "end_cap": "segments__0__end_cap_m", "end_cap_mass": "segments__0__end_cap_mass_g",
    "bending_strain": f"{ACT}__0__strain_at_ref", "twisting_strain": f"{ACT}__1__strain_at_ref",
    "ref": f"{ACT}__0__ref_kpa", "exponent": f"{ACT}__0__exponent",
    "saturation": f"{ACT}__0__saturation_per_kpa", "stiffening": f"{ACT}__0__stiffening_per_kpa",
    "offset": f"{ACT}__0__offset_kpa", "gain": f"{ACT}__0__gain", "play": f"{ACT}__0__play_kpa",
    "extension": f"{ACT}__0__extension_per_kpa", "tilt": "mount__tilt_x_rad",
    "registration_angle": "registration__rz_rad", "tip_mass": "tip__mass_g",
    "gravity": "gravity_m_s2",
}


@pytest.mark.parametrize("kind", sorted(LEAF_KINDS))
def test_every_kind_of_leaf_has_a_physical_range_with_its_reason(kind):
    info = LEAF_KINDS[kind]
    assert info.why and info.physical[0] < info.physical[1]
    assert (info.plausible is None and info.plausible_factor is None) or info.plausible_why
    low, high = info.physical
    if kind == "registration_offset":
        data = br2(registration__offset_m=[0.0, high * 2 + 1, 0.0])
        refused(data, "registration.offset_m[1] = ", f"is outside [{low}, {high}]", info.why)
        return
    if kind == "extending_strain":
        data = br2()
        data["segments"][0]["actuators"].append({"name": "ext", "kind": "extending",
                                                 "strain_at_ref": high * 2 + 1,
                                                 "ref_kpa": 100.0, "limit_kpa": 100.0})
        refused(data, "segments[0].actuators[3].strain_at_ref = ", f"[{low}, {high}]")
        return
    path = LEAF_OF_KIND[kind]
    data = br2(**{path: high * 2 + 1.0})
    for leaf in ("kappa_max_per_m", "tau_max_rad_per_m", "rot_ref_kpa",
                 "twist_saturation_per_kpa", "stiffening_rot_per_kpa"):
        data["parameters"].pop(leaf)           # let the tied leaves differ
    field = path.replace("__", ".").replace(".0.", "[0].").replace("actuators.1", "actuators[1]")
    field = field.replace("actuators.0", "actuators[0]").replace("[0].actuators", "[0].actuators")
    refused(data, f"{field} = {high * 2 + 1.0!r} is outside [{low}, {high}]", info.why)


def test_the_stiffness_factor_and_the_stretch_stay_positive_within_the_limits():
    refused(br2(**{f"{ACT}__0__stiffening_per_kpa": -0.006}),
            "arms/x.toml: segments[0].actuators[0].stiffening_per_kpa: make the stiffness factor",
            "<= 0 within the channels' limits", "bend 172.36")
    # exclusive channels count one at a time: both at -0.004 is fine (1 - 0.77 > 0 alone)
    ok = br2(**{f"{ACT}__1__stiffening_per_kpa": -0.004, f"{ACT}__2__stiffening_per_kpa": -0.004})
    parse_arm(ok)
    refused(br2(**{f"{ACT}__0__extension_per_kpa": -0.004, f"{ACT}__1__extension_per_kpa": -0.004}),
            "segments[0].actuators[0].extension_per_kpa, segments[0].actuators[1]."
            "extension_per_kpa: make the stretch 1 + sum x e of segment bundle")
    with pytest.raises(ArmError, match="stiffening_bend_per_kpa"):
        BR2.with_params({"stiffening_bend_per_kpa": -0.006})


def test_a_file_found_by_name_carries_its_name(tmp_path, monkeypatch):
    text = (ARMS_DIR / "br2.toml").read_text()
    (tmp_path / "mine.toml").write_text(text)
    monkeypatch.setenv("BR2LAB_ARM_DIR", str(tmp_path))
    with pytest.raises(ArmError, match="name = 'br2' is not its file's name 'mine'"):
        load_arm("mine")
    (tmp_path / "br2.toml").write_text(text.replace("bend_stiffness_nm2 = 0.015",
                                                    "bend_stiffness_nm2 = 0.02", 1))
    assert load_arm("br2").parameters["bend_stiffness_nm2"] == 0.02   # $BR2LAB_ARM_DIR first
    assert load_arm(str(tmp_path / "mine.toml")).name == "br2"          # a path: any name
    with pytest.raises(ArmError, match="arm 'nope' is not known; known arms: .*bend-twist"):
        load_arm("nope")
    (tmp_path / "bad.toml").write_text("format = ")
    with pytest.raises(ArmError, match="not valid TOML"):
        load_arm(str(tmp_path / "bad.toml"))


def test_the_shipped_arms_resolve():
    assert BR2.structure_hash == LEGACY_STRUCTURE_DIGEST
    two = load_arm("br2-two-segment")
    assert two.channel_names == ("prox_bend", "prox_rot1", "prox_rot2", "dist_bend",
                                 "dist_rot1", "dist_rot2")
    assert two.exclusive == (("prox_rot1", "prox_rot2"), ("dist_rot1", "dist_rot2"))
    assert [s.channels for s in two.segments] == [two.channel_names[:3], two.channel_names[3:]]
    assert two.lattice_spec is None and not two.is_legacy
    small = load_arm("bend-twist")
    assert [c.kind for c in small.channels] == ["bending", "twisting"] and not small.exclusive
    assert set(ACTUATOR_KINDS) == {"bending", "twisting", "extending"}


def test_the_br2_keeps_the_first_waves_plausible_ranges_fit_bounds_and_scales():
    """The ranges i18 gave the BR² (``br2lab.physics.model.PLAUSIBLE`` then, each with its
    reason): a rig file's ``[arm]`` is held to them and a fit stays within them."""
    plausible = {"length_m": (0.2, 0.45), "bend_stiffness_nm2": (0.006, 0.06),
                 "twist_stiffness_nm2": (0.004, 0.06), "mass_per_length_kg_m": (0.08, 0.45),
                 "kappa_max_per_m": (2.0, 15.0), "tau_max_rad_per_m": (1.0, 12.0),
                 "bend_ref_kpa": (85.0, 345.0), "rot_ref_kpa": (95.0, 390.0),
                 "bend_exponent": (0.7, 2.0), "twist_saturation_per_kpa": (0.0, 0.05),
                 "stiffening_bend_per_kpa": (-0.002, 0.01),
                 "stiffening_rot_per_kpa": (-0.002, 0.01), "coupling": (-1.0, 1.0),
                 "gravity_m_s2": (9.76, 9.84), "bend_offset_kpa": (-30.0, 40.0),
                 "rot1_offset_kpa": (-30.0, 40.0), "rot2_offset_kpa": (-30.0, 40.0),
                 "rot1_gain": (0.5, 2.0), "rot2_gain": (0.5, 2.0), "bend_play_kpa": (0, 30),
                 "rot1_play_kpa": (0, 30), "rot2_play_kpa": (0, 30),
                 "base_tilt_x_rad": (-0.2, 0.2), "base_tilt_y_rad": (-0.2, 0.2),
                 "tip_mass_g": (0.0, 50.0)}
    info = BR2.parameter_info
    assert {k: info[k].plausible for k in plausible} == plausible
    assert all(info[k].why for k in plausible)
    bounds = {k: v for k, v in plausible.items()
              if k not in ("bend_ref_kpa", "rot_ref_kpa", "gravity_m_s2")}
    assert {k: info[k].fit_bounds for k in bounds} == bounds
    scales = {"bend_stiffness_nm2": 0.015, "twist_stiffness_nm2": 0.012, "kappa_max_per_m": 7.7,
              "tau_max_rad_per_m": 5.2, "bend_exponent": 1.0, "twist_saturation_per_kpa": 0.01,
              "stiffening_bend_per_kpa": 1e-3, "coupling": 0.1, "mass_per_length_kg_m": 0.2,
              "rot1_offset_kpa": 10.0, "rot2_gain": 1.0, "bend_play_kpa": 3.0,
              "base_tilt_x_rad": 0.02, "tip_mass_g": 2.0}
    info = BR2.parameter_info
    assert {k: info[k].fit_bounds for k in bounds} == bounds
    assert {k: info[k].scale for k in scales} == scales
    assert info["gravity_m_s2"].fit_bounds is None and info["bend_ref_kpa"].fit_bounds is None
    assert BR2.fit_free[:4] == ("bend_stiffness_nm2", "twist_stiffness_nm2", "kappa_max_per_m",
                                "tau_max_rad_per_m") and len(BR2.fit_free) == 17
    assert info["tau_max_rad_per_m"].leaves == ("rot1.strain_at_ref", "rot2.strain_at_ref")
    assert info["kappa_max_per_m"].unit == "1/m" and info["tau_max_rad_per_m"].unit == "rad/m"


def test_defaults_without_parameters_fit_or_random():
    small = load_arm("bend-twist")
    assert "body.length_m" in small.parameters and "bend.strain_at_ref" in small.parameters
    assert small.fit_free == ("body.bend_stiffness_nm2", "body.twist_stiffness_nm2",
                              "bend.strain_at_ref", "twist.strain_at_ref")
    assert small.random_spreads["body.bend_stiffness_nm2"] == ("scale", 0.8, 1.25)
    assert small.random_spreads["twist.play_kpa"] == ("value", 1.0, 4.0)
    assert "body.length_m" not in small.random_spreads


def test_vector_and_mapping_refuse_unknown_and_missing_channels():
    assert list(BR2.vector({"rot2": 3.0, "bend": 1.0, "rot1": 0.0})) == [1.0, 0.0, 3.0]
    assert list(BR2.vector({"bend": 1.0}, fill=0.0)) == [1.0, 0.0, 0.0]
    with pytest.raises(ArmError, match="'elbow' is not a channel of arm br2"):
        BR2.vector({"elbow": 1.0, "bend": 0.0, "rot1": 0.0, "rot2": 0.0})
    with pytest.raises(ArmError, match="rot1, rot2 missing"):
        BR2.vector({"bend": 1.0})
    assert BR2.mapping([1.0, 2.0, 0.0]) == {"bend": 1.0, "rot1": 2.0, "rot2": 0.0}
    assert list(BR2.mapping(np.zeros((4, 3)))["rot2"]) == [0.0] * 4
    with pytest.raises(ArmError, match="3 channels"):
        BR2.mapping([1.0, 2.0])


def test_check_pressures_names_the_channel_the_index_and_the_limit():
    two = load_arm("br2-two-segment")
    kpa = np.zeros((5, 6))
    kpa[3, two.index("dist_bend")] = 180.0
    with pytest.raises(ModelInputError, match=r"dist_bend_kpa = 180.0 at index 3 is outside "
                                              r"\[0.0, 172.36\] kPa"):
        two.check_pressures(kpa)
    kpa[3] = 0.0
    kpa[2, [two.index("dist_rot1"), two.index("dist_rot2")]] = 5.0
    with pytest.raises(ModelInputError, match="dist_rot1_kpa and dist_rot2_kpa: both "
                                              "pressurised at once .* at index 2"):
        two.check_pressures(kpa)
    kpa[2, two.index("dist_rot2")] = 0.0
    kpa[2, two.index("prox_rot2")] = 5.0              # one of each group: fine
    flat, load = two.check_pressures(kpa, [0.0, 1.0, 2.0, 3.0, 4.0])
    assert flat.shape == (5, 6) and list(load) == [0.0, 1.0, 2.0, 3.0, 4.0]
    with pytest.raises(ModelInputError, match="load_g = 51.0 at index 0"):
        two.check_pressures(kpa[:1], 51.0)


def test_with_params_sets_ties_together_and_keeps_the_file_as_nominal():
    moved = BR2.with_params({"tau_max_rad_per_m": 6.0, "bend.gain": 1.1})
    assert moved.leaves["rot1.strain_at_ref"] == moved.leaves["rot2.strain_at_ref"] == 6.0
    assert moved.leaves["bend.gain"] == 1.1 and BR2.leaves["bend.gain"] == 1.0
    assert moved.nominal == BR2 and moved != BR2
    for bad, words in (({"youngs_modulus": 1.0}, "youngs_modulus is not a parameter of arm br2"),
                       ({"kappa_max_per_m": float("nan")}, "must be a finite number"),
                       ({"kappa_max_per_m": True}, "must be a finite number"),
                       ({"length_m": 9.0}, "length_m = 9.0 is outside [0.005, 5.0] m")):
        with pytest.raises(ArmError) as error:
            BR2.with_params(bad)
        assert words in str(error.value)


def test_get_arm_shows_the_arms_shape():
    shown = load_arm("br2-two-segment").to_dict()
    assert shown["name"] == "br2-two-segment" and shown["lattice"] is None
    assert shown["segments"][1] == {"name": "distal", "length_m": 0.31, "end_cap_m": 0.0,
                                    "channels": ["dist_bend", "dist_rot1", "dist_rot2"]}
    assert shown["channels"][4] == {"name": "dist_rot1", "kind": "twisting",
                                    "segment": "distal", "limit_kpa": 193.05}
    assert shown["exclusive"] == [["prox_rot1", "prox_rot2"], ["dist_rot1", "dist_rot2"]]
    assert BR2.to_dict()["lattice"]["mirror"] == {"axis": "rot", "plane": "xz"}


def test_an_arm_crosses_to_a_worker_process_whole():
    import pickle

    arm = load_arm("br2-two-segment").with_params({"dist_kappa_max_per_m": 7.0})
    again = pickle.loads(pickle.dumps(arm))
    assert again == arm and again.structure_hash == arm.structure_hash
    assert again.parameter_info == arm.parameter_info and again.source == arm.source
    assert pickle.loads(pickle.dumps(BR2)).is_legacy


def test_check_plausible_holds_an_arm_to_its_ranges_and_each_segments_combinations():
    """Every shipped arm is plausible as described; a parameter outside its plausible range
    (the file's ``[plausible]``, else its kind's default around the file's value) is named
    with the range and the reason; the sag and the bend are per segment, so two BR² modules
    in series (0.62 m, which as one segment would hold 44) are plausible."""
    for name in ("br2", "br2-two-segment", "bend-twist"):
        load_arm(name).check_plausible()
    two = load_arm("br2-two-segment")
    with pytest.raises(ArmError, match=r"prox_length_m = 0.4 is outside the plausible range "
                                       r"\[0.248, 0.3875\] m: within a factor of 1.25"):
        two.with_params({"prox_length_m": 0.4}).check_plausible()
    soft = two.with_params({"prox_bend_stiffness_nm2": 0.005})     # plausible alone
    soft.parameter_info["prox_bend_stiffness_nm2"].check_plausible(0.005)
    with pytest.raises(ArmError, match=r"^prox_length_m, prox_mass_per_length_kg_m and "
                                       r"prox_bend_stiffness_nm2: the weight segment proximal "
                                       r"holds .* = 33, is more than 20 \(the nominal arm: 11\)"):
        soft.check_plausible()
    curled = load_arm("bend-twist").with_params({"bend.strain_at_ref": 19.0})
    with pytest.raises(ArmError, match=r"^bend.strain_at_ref, bend.ref_kpa, bend.exponent and "
                                       r"body.length_m: the arm bends 272° at bend's limit"):
        curled.check_plausible()
    assert BR2.with_params({"gravity_m_s2": 0.0}).parameters["gravity_m_s2"] == 0.0  # physical
    with pytest.raises(ArmError, match="gravity_m_s2 = 0 is outside the plausible range"):
        BR2.with_params({"gravity_m_s2": 0.0}).check_plausible()


def test_an_arm_file_is_read_as_a_bounded_regular_file(tmp_path, monkeypatch):
    """Arm files are read by ``br2lab.tomlfile`` (no blocking open, regular files only, capped
    before parsing): a FIFO, a folder or /dev/zero behind a name is refused naming the file,
    not read for ever."""
    import os

    from br2lab.physics.arm import MAX_ARM_FILE_BYTES

    monkeypatch.setenv("BR2LAB_ARM_DIR", str(tmp_path))
    os.mkfifo(tmp_path / "fifo.toml")
    (tmp_path / "folder.toml").mkdir()
    (tmp_path / "zero.toml").symlink_to("/dev/zero")
    for name in ("fifo", "folder", "zero"):
        with pytest.raises(ArmError, match=f"^{tmp_path}/{name}.toml: not a regular file"):
            load_arm(name)
    big = tmp_path / "big.toml"
    big.write_text("# padding\n" * (MAX_ARM_FILE_BYTES // 10 + 1))
    with pytest.raises(ArmError, match=f"^{big}: larger than {MAX_ARM_FILE_BYTES} bytes"):
        load_arm(str(big))
    deep = tmp_path / "deep.toml"
    deep.write_text("x = " + "[" * 1000 + "]" * 1000 + "\n")
    with pytest.raises(ArmError, match="nested too deeply"):
        load_arm("deep")
    with pytest.raises(ArmError, match="arm file /nowhere/x.toml: no such file"):
        load_arm("/nowhere/x.toml")
