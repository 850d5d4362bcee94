"""Model files name their arm (``br2lab-model/2``); a ``br2lab-model/1`` file is the BR²'s."""

from __future__ import annotations

import json

import pytest

from br2lab.physics.arm import load_arm
from br2lab.physics.modelfile import (
    MODEL_FORMAT,
    ModelFileError,
    from_dict,
    load_model,
    nominal_model_file,
    save_model,
)
from br2lab.resources import MODELS_DIR


def test_the_shipped_v1_nominal_is_the_br2s_with_its_hash():
    data = json.loads((MODELS_DIR / "nominal.json").read_text())
    assert data["format"] == "br2lab-model/1" and "arm" not in data
    mf = load_model("nominal")
    assert mf.arm == load_arm("br2") and mf.hash == "d5ddb5809bef6460"


def test_the_writer_writes_v2_naming_the_arm_and_it_reads_back(tmp_path):
    mf = load_model("nominal")
    mf = type(mf)(name="stiff", arm=mf.arm.with_params({"bend_stiffness_nm2": 0.02}),
                  uncertainty={"bend_stiffness_nm2": 0.001})
    path = save_model(mf, tmp_path / "stiff.json")
    data = json.loads(path.read_text())
    assert data["format"] == MODEL_FORMAT == "br2lab-model/2"
    assert data["arm"] == {"name": "br2", "hash": load_arm("br2").structure_hash}
    assert data["params"]["bend_stiffness_nm2"] == {"value": 0.02, "unit": "N m^2", "sd": 0.001}
    assert "bend.gain" not in data["params"]           # a term the BR² leaves at its identity
    again = load_model(path)
    assert again.arm == mf.arm and again.hash == mf.hash != load_model("nominal").hash


def v2(**changes):
    data = nominal_model_file(load_arm("br2-two-segment")).to_dict()
    data.update(changes)
    return data


def test_a_v2_file_may_list_a_subset_the_rest_are_the_arm_files_values():
    arm = load_arm("br2-two-segment")
    data = v2(name="mine", params={"dist_kappa_max_per_m": {"value": 7.0, "unit": "1/m"}})
    data.pop("hash")
    mf = from_dict(data)
    assert mf.arm.parameters == {**arm.parameters, "dist_kappa_max_per_m": 7.0}


@pytest.mark.parametrize("changes, words", [
    ({"arm": {"name": "br2-two-segment", "hash": "0123456789abcdef"}},
     ["arm.hash = '0123456789abcdef' is not arm br2-two-segment's structure"]),
    ({"arm": {"name": "nope", "hash": "0123456789abcdef"}}, ["arm.name = 'nope'", "not known"]),
    ({"arm": "br2"}, ["arm: input should be a valid dictionary"]),
    ({"params": {"kappa_max_per_m": {"value": 7.0, "unit": "1/m"}}},
     ["params.kappa_max_per_m is not a parameter of arm br2-two-segment"]),
    ({"params": {"prox_kappa_max_per_m": {"value": 7.0, "unit": "rad/m"}}},
     ["params.prox_kappa_max_per_m.unit: input should be '1/m', got 'rad/m'"]),
    ({"params": {"prox_kappa_max_per_m": {"value": 700.0, "unit": "1/m"}}},
     ["params.prox_kappa_max_per_m.value: 700.0 is outside [0.0, 100.0] 1/m"]),
    ({"format": "br2lab-model/1"}, ["arm is not a field of br2lab-model/1"]),
    ({"arm": None}, ["arm: field required (br2lab-model/2 names its arm"]),
    ({"fit": {"params": ["kappa_max_per_m"]}},
     ["fit.params.0 = 'kappa_max_per_m' is not a parameter of arm br2-two-segment"]),
    ({"format": "br2lab-model/3"},
     ["format: input should be 'br2lab-model/2' or 'br2lab-model/1'"]),
])
def test_a_v2_file_is_refused_naming_the_field(changes, words):
    with pytest.raises(ModelFileError) as error:
        from_dict(v2(**changes), source="models/x.json")
    assert str(error.value).startswith("models/x.json: ")
    for word in words:
        assert word in str(error.value), str(error.value)


def test_every_arm_has_a_nominal_model_and_a_model_must_be_of_the_arm_asked_for(tmp_path):
    two = load_model(arm="br2-two-segment")
    assert two.name == "nominal" and two.arm == load_arm("br2-two-segment")
    assert two.hash != load_model("nominal").hash
    assert load_model(arm="br2").path.name == "nominal.json"
    with pytest.raises(ModelFileError, match="model nominal is a model of arm br2 .* not of arm "
                                             "bend-twist"):
        load_model(MODELS_DIR / "nominal.json", arm="bend-twist")
    with pytest.raises(ModelFileError, match="arm 'nope' is not known"):
        load_model(arm="nope")
    path = save_model(two, tmp_path / "nominal.json")
    assert load_model(path, arm="br2-two-segment").hash == two.hash
