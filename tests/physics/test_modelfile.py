"""Model files validated field by field with types (issue 18, items 2, 4 and 10): every field
has its type and bounds, every refusal names the file and the dotted field, a parameter's unit
is its parameter's, an sd is a finite number >= 0, a residual's step an integer, a boolean
is no number; a model file is read as a regular file of bounded size only, once until it
changes; and no writer puts a model beside one of the same name in another case."""

from __future__ import annotations

import dataclasses
import json
import os
import time

import pytest

from br2lab.physics.modelfile import (
    MAX_FILE_BYTES,
    ModelFileError,
    ModelNameTaken,
    Shelf,
    from_dict,
    from_json,
    list_models,
    load_model,
    nominal_model_file,
    read_model_files,
    save_model,
)
from tests.br2 import BR2

PARAM_UNITS = {name: p.unit for name, p in BR2.parameter_info.items() if p.named}
"""The BR²'s parameters by their first waves' names, and their units."""

HTML = '<img src=x onerror="fetch(\'/runs\', {method: \'POST\'})">'


def nominal() -> dict:
    return json.loads(json.dumps(nominal_model_file().to_dict()))


def fitted(**fit) -> dict:
    """A fitted model's file, as ``br2lab.control.calibration.fit`` writes one."""
    data = nominal() | {"name": "fitted"}
    data["provenance"] = {"kind": "fitted", "base_model": "nominal",
                          "base_hash": data["hash"], "runs": [1, 2], "points": 2,
                          "created_utc": "2026-12-15T10:00:00+00:00"}
    data["fit"] = {"params": ["bend_stiffness_nm2"], "pressures": "commanded", "n_points": 2,
                   "rms_before_m": 0.01, "rms_m": 0.001, "kfold_rms_m": None, "folds": 0,
                   "max_m": 0.002, "iterations": 12, "seconds": 1.5, "residuals": [
                       {"run": 1, "step": 0, "measured_m": [0.1, -0.01, -0.25],
                        "before_m": 0.01, "after_m": 0.001, "held_out_m": None},
                       {"run": 2, "step": 3, "measured_m": [0.2, 0.0, -0.2],
                        "before_m": 0.02, "after_m": 0.002, "held_out_m": None}]} | fit
    return data


def refusal(data, source="models/x.json") -> str:
    with pytest.raises(ModelFileError) as info:
        from_dict(data, source)
    return str(info.value)


def test_a_fitted_models_file_is_taken_and_written_back_the_same():
    data = fitted()
    mf = from_dict(data)
    assert mf.to_dict() == data
    assert from_json(json.dumps(data)).to_dict() == data


@pytest.mark.parametrize("param", sorted(PARAM_UNITS))
def test_a_parameter_in_another_unit_is_refused_naming_it(param):
    """``"unit": "mm"`` on a length was a mutant the tests let live (issue 18, item 10): a
    value in another unit would be read as if in the parameter's own."""
    data = nominal()
    data.pop("hash")
    data["params"][param] = {"value": 1.0, "unit": "mm" if PARAM_UNITS[param] != "mm" else "m"}
    message = refusal(data)
    assert message.startswith(f"models/x.json: params.{param}.unit: ")
    assert repr(PARAM_UNITS[param]) in message


def test_a_fit_of_many_runs_written_by_br2lab_calibrate_is_read_back():
    """``br2lab calibrate`` takes any number of runs (the service 50): a fit of 2 000 runs of
    one point each is a file its own reader must take, and one run more than a fit has points
    is refused."""
    runs = list(range(1, 2001))
    data = fitted(residuals=[{"run": r, "step": 0} for r in runs], n_points=len(runs))
    data["provenance"] |= {"runs": runs, "points": len(runs)}
    assert from_dict(data).provenance["runs"] == runs
    data["provenance"]["runs"] = [*runs, 2001]
    assert refusal(data).startswith("models/x.json: provenance.runs: ")


def test_a_parameter_the_rod_model_does_not_have_is_refused_naming_it():
    data = nominal()
    data.pop("hash")
    data["params"]["bend_stifness"] = {"value": 0.02, "unit": "N m^2"}
    assert refusal(data).startswith("models/x.json: params.bend_stifness is not a parameter "
                                    "of arm br2 (known: ")
    data = nominal()
    data["fit"] = {"params": ["bend_stifness"]}
    assert refusal(data) == ("models/x.json: fit.params.0 = 'bend_stifness' is not a parameter "
                             "of arm br2")


def test_a_length_in_mm_is_refused():
    data = nominal()
    data["params"]["length_m"] = {"value": 310.0, "unit": "mm"}
    assert refusal(data) == "models/x.json: params.length_m.unit: input should be 'm', got 'mm'"


@pytest.mark.parametrize("sd", [-0.001, -1e-300, float("nan"), float("inf"), True, "big"])
def test_an_sd_that_is_not_a_finite_number_at_least_zero_is_refused(sd):
    """A negative sd was accepted when its check was removed, and no test said so."""
    data = nominal()
    data["params"]["bend_stiffness_nm2"]["sd"] = sd
    assert refusal(data).startswith("models/x.json: params.bend_stiffness_nm2.sd: ")


def test_an_sd_of_zero_or_more_is_kept():
    data = nominal()
    data["params"]["bend_stiffness_nm2"]["sd"] = 0.0
    data["params"]["length_m"]["sd"] = 0.002
    assert from_dict(data).uncertainty == {"bend_stiffness_nm2": 0.0, "length_m": 0.002}


@pytest.mark.parametrize("where, value", [
    (("fit", "residuals", 0, "step"), HTML),               # the stored XSS of issue 18
    (("fit", "residuals", 0, "step"), True),
    (("fit", "residuals", 0, "step"), 1.5),
    (("fit", "residuals", 0, "step"), -1),
    (("fit", "residuals", 0, "run"), HTML),
    (("fit", "residuals", 0, "run"), True),
    (("fit", "residuals", 0, "run"), 0),
    (("fit", "residuals", 0, "after_m"), "0.001"),
    (("fit", "residuals", 0, "after_m"), -0.001),
    (("fit", "residuals", 0, "measured_m"), [0.1, 0.2]),
    (("fit", "residuals", 0, "measured_m", 1), HTML),
    (("fit", "residuals", 0, "extra"), HTML),
    (("fit", "rms_m"), HTML),
    (("fit", "rms_m"), float("inf")),
    (("fit", "n_points"), False),
    (("fit", "pressures"), HTML),
    (("fit", "params", 0), HTML),
    (("fit", "folds"), 99),
    (("fit", "iterations"), 2.5),
    (("fit", "note"), HTML),
    (("provenance", "runs", 0), HTML),
    (("provenance", "runs", 0), True),
    (("provenance", "kind"), HTML),
    (("provenance", "base_model"), HTML),
    (("provenance", "base_hash"), HTML),
    (("provenance", "source"), "x" * 201),
    (("provenance", "created_utc"), 20261215),
    (("provenance", "points"), "2"),
    (("provenance", "by"), HTML),
    (("description",), "x" * 2001),
    (("description",), 3),
    (("name",), HTML),
    (("params", "length_m", "value"), True),
    (("params", "length_m", "value"), "0.31"),
    (("solver", "n_steps"), 20.0),
    (("solver", "n_steps"), True),
    (("hash",), HTML),
])
def test_every_field_has_its_type_and_the_refusal_names_it(where, value):
    data = fitted()
    target = data
    for part in where[:-1]:
        target = target[part]
    target[where[-1]] = value
    if where[0] == "params":
        data.pop("hash")
    message = refusal(data, "<data>/models/fitted.json")
    dotted = ".".join(str(p) for p in where)
    assert message.startswith(f"<data>/models/fitted.json: {dotted}"), message


def test_a_text_field_holds_any_text_as_text():
    data = fitted()
    data["description"] = HTML
    data["provenance"]["source"] = HTML
    data["provenance"]["created_utc"] = HTML
    mf = from_dict(data)
    assert mf.description == HTML and mf.provenance["source"] == HTML


def test_json_that_is_not_json_or_nested_too_deep_is_named_not_raised():
    for text in ("{", "[" * 100_000 + "]" * 100_000, '{"format": NaN}', ""):
        with pytest.raises(ModelFileError, match="^f.json: "):
            from_json(text, "f.json")


# -- reading from a folder: regular files only, bounded, read once ---------------------------

def write(folder, name, data=None, text=None):
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{name}.json"
    path.write_text(text if text is not None else json.dumps(data or (nominal() | {"name": name})))
    return path


def reason(folder, name) -> str:
    with pytest.raises(ModelFileError) as info:
        load_model(name, directories=[folder], shelf=Shelf())
    return str(info.value)


@pytest.mark.timeout(60)
def test_a_file_over_the_cap_is_refused_before_a_byte_of_it_is_read(tmp_path):
    """Its size is looked at first (``fstat``): a 50 MB file costs no read at all (this
    process's read(2) bytes, /proc/self/io's rchar, stay where they were), not the 2 MiB the
    reading loop would take before it saw the cap crossed."""
    from br2lab.resources import FileRefused, read_regular_file

    huge = tmp_path / "huge.json"
    with open(huge, "wb") as f:
        f.truncate(50 << 20)

    def bytes_read() -> int:
        with open("/proc/self/io") as f:
            return int(next(line for line in f if line.startswith("rchar:")).split()[1])

    before = bytes_read()
    with pytest.raises(FileRefused, match=f"larger than {MAX_FILE_BYTES} bytes.*holds "
                                          f"{50 << 20}"):
        read_regular_file(huge, limit=MAX_FILE_BYTES)
    assert bytes_read() - before < MAX_FILE_BYTES // 4


def test_a_fifo_a_device_a_link_a_folder_and_a_huge_file_are_refused_never_read(tmp_path):
    folder = tmp_path / "models"
    outside = write(tmp_path / "elsewhere", "outside")
    write(folder, "good")
    os.mkfifo(folder / "fifo.json")
    (folder / "zero.json").symlink_to("/dev/zero")
    (folder / "outside.json").symlink_to(outside)
    (folder / "dir.json").mkdir()
    with open(folder / "huge.json", "wb") as f:
        f.truncate(50 << 20)                      # 50 MB (sparse: nothing to read quickly)
    assert [m.name for m in list_models([folder], shelf=Shelf())] == ["good"]
    assert "not a regular file (a FIFO)" in reason(folder, "fifo")
    assert "a symbolic link" in reason(folder, "zero")
    assert "a symbolic link" in reason(folder, "outside")
    assert "not a regular file (a directory)" in reason(folder, "dir")
    assert f"larger than {MAX_FILE_BYTES} bytes" in reason(folder, "huge")
    for name in ("fifo", "zero", "outside", "dir", "huge"):
        assert reason(folder, name).startswith(f"model file {folder / name}.json: ")


def test_a_model_named_by_its_path_may_be_a_link_but_is_still_a_regular_file(tmp_path):
    """An operator's ``--model FILE`` is followed if it is a link (they named it), and still
    read as a regular file within the size."""
    target = write(tmp_path / "kept", "mine")
    (tmp_path / "mine.json").symlink_to(target)
    assert load_model(tmp_path / "mine.json", shelf=Shelf()).name == "mine"
    (tmp_path / "zero.json").symlink_to("/dev/zero")
    with pytest.raises(ModelFileError, match="not a regular file"):
        load_model(tmp_path / "zero.json", shelf=Shelf())


def test_a_file_is_read_once_until_it_changes_then_read_again(tmp_path):
    folder = tmp_path / "models"
    path = write(folder, "arm", fitted() | {"name": "arm"})
    reads = []
    shelf = Shelf(read=lambda requests: reads.extend(p for p, _ in requests)
                  or read_model_files(requests))
    for _ in range(3):
        assert [m.name for m in list_models([folder], shelf=shelf)] == ["arm"]
    assert reads == [str(path)]
    replaced = fitted() | {"name": "arm", "description": "replaced"}
    write(folder / "next", "arm", replaced)
    os.replace(folder / "next" / "arm.json", path)            # a new inode, maybe the same size
    assert [m.description for m in list_models([folder], shelf=shelf)] == ["replaced"]
    assert reads == [str(path)] * 2
    text = path.read_text()
    path.write_text(text.replace('"replaced"', '"rewritten in place"'))
    stat = path.stat()
    os.utime(path, ns=(stat.st_atime_ns, stat.st_mtime_ns + 1_000_000))
    assert load_model("arm", directories=[folder], shelf=shelf).description == \
        "rewritten in place"
    assert len(reads) == 3


def test_a_refusal_is_kept_too_and_a_fixed_file_is_taken(tmp_path):
    folder = tmp_path / "models"
    path = write(folder, "arm", text="junk")
    reads = []
    shelf = Shelf(read=lambda requests: reads.extend(requests) or read_model_files(requests))
    for _ in range(3):
        assert list_models([folder], shelf=shelf) == []
    assert len(reads) == 1
    time.sleep(0.01)
    write(folder, "arm")
    assert [m.name for m in list_models([folder], shelf=shelf)] == ["arm"]
    assert path.exists() and len(reads) == 2


# -- writers: one name whatever its case -----------------------------------------------------

def test_save_model_refuses_a_name_that_differs_only_in_case(tmp_path):
    mf = dataclasses.replace(nominal_model_file(), name="arm-a")
    save_model(mf, tmp_path / "arm-a.json")
    for path in (tmp_path / "ARM-A.json", tmp_path / "Arm-A.json"):
        with pytest.raises(ModelNameTaken, match="'arm-a'"):
            save_model(dataclasses.replace(mf, name=path.stem), path)
        with pytest.raises(FileExistsError):
            save_model(dataclasses.replace(mf, name=path.stem), path, exclusive=True)
        assert not path.exists()
    save_model(mf, tmp_path / "arm-a.json")                   # its own name: replaced
    assert sorted(p.name for p in tmp_path.iterdir()) == ["arm-a.json"]
