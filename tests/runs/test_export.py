"""A run's HDF5 export holds what its JSON export holds, in arrays h5py reads back."""

from __future__ import annotations

import io
import json

import h5py
import numpy as np

from br2lab.control.controllers import OpenLoop
from br2lab.control.planner import Planner
from br2lab.runs.executor import Executor
from br2lab.runs.export import FORMAT, export_hdf5
from br2lab.service.schemas import PAPER_WAYPOINTS


def test_the_hdf5_export_holds_the_whole_run(rig, model):
    regulator, digitizer, store = rig
    plan = Planner(model).plan(PAPER_WAYPOINTS[:2], 6.0, method="exact")
    executor = Executor(regulator, digitizer, store, settle_s=0.03, samples_per_step=3,
                        sample_rate_hz=100.0)
    run_id = store.create_run(plan=plan.to_dict(), load_g=6.0, label="h5", meta={"rig": "sim"})
    executor.start(run_id, OpenLoop(plan))
    assert executor.wait(60)
    document = store.export_json(run_id)
    with h5py.File(io.BytesIO(export_hdf5(document)), "r") as f:
        run = document["run"]
        assert f.attrs["format"] == FORMAT and f.attrs["id"] == run_id
        assert f.attrs["label"] == "h5" and f.attrs["state"] == "done" and f.attrs["load_g"] == 6
        assert json.loads(f.attrs["plan"]) == run["plan"]
        assert json.loads(f.attrs["meta"]) == run["meta"]
        setpoints, samples = document["setpoints"], document["samples"]
        assert f["setpoints/step"][:].tolist() == [s["step"] for s in setpoints]
        assert f["setpoints/kind"].asstr()[:].tolist() == [s["kind"] for s in setpoints]
        assert np.array_equal(f["setpoints/kpa"][:], [[s["bend_kpa"], s["rot1_kpa"],
                                                       s["rot2_kpa"]] for s in setpoints])
        assert np.allclose(f["setpoints/applied_kpa"][:, 0],
                           [s["applied"]["applied_kpa"]["bend"] for s in setpoints])
        assert np.array_equal(f["samples/tip_m"][:], [[s["x_m"], s["y_m"], s["z_m"]]
                                                      for s in samples])
        first, count, raw = f["samples/raw_first"][:], f["samples/raw_count"][:], \
            f["samples/raw_m"][:]
        for i, s in enumerate(samples):
            assert np.array_equal(raw[first[i]:first[i] + count[i]], s["raw"])
        assert np.allclose(f["samples/measured_kpa"][:, 0],
                           [s["measured_kpa"]["bend"] for s in samples])
        assert [json.loads(d) for d in f["events/data"].asstr()[:]] == \
            [e["data"] for e in document["events"]]


def test_an_operators_text_cannot_become_a_formula_or_break_a_table():
    from br2lab.runs.report import _cell, _md, render_comparison

    assert _cell("=HYPERLINK(\"http://x\")") == "'=HYPERLINK(\"http://x\")"
    assert _cell("+1") == "'+1" and _cell("pilot, 6 g") == "pilot, 6 g"
    assert _cell(-1.5) == "-1.50"                                  # numbers stay numbers
    assert _cell("two\nlines") == "two lines"                      # the # header stays a line
    assert _md("a | b\nc") == "a \\| b c"
    table = {"runs": [{"run_id": 1, "label": "x | y", "load_g": 0.0,
                       "predicted_error_mean_cm": None, "predicted_error_std_cm": None,
                       "measured_error_mean_cm": None, "measured_error_std_cm": None}],
             "waypoints": []}
    assert "run 1 (x \\| y)" in render_comparison(table, "md")


def test_the_hdf5_export_describes_itself_to_a_reader_with_h5py_alone(rig, model):
    """Issue 22: no dataset had an attribute; units only in names, the columns of (N, 3)
    arrays and the epoch of t_wall only in export.py's docstring, no report in the file.
    Read here with h5py only, by the names NeXus gives."""
    from br2lab import __version__
    from br2lab.runs.report import build_report

    regulator, digitizer, store = rig
    plan = Planner(model).plan(PAPER_WAYPOINTS[:2], 6.0, method="exact")
    executor = Executor(regulator, digitizer, store, settle_s=0.03, samples_per_step=2,
                        sample_rate_hz=100.0)
    run_id = store.create_run(plan=plan.to_dict(), load_g=6.0, label="nexus", method="exact",
                              meta={"rig": "sim", "bridge": "twin", "cal_id": "c1"})
    executor.start(run_id, OpenLoop(plan))
    assert executor.wait(60)
    document = store.export_json(run_id)
    report = build_report(document["run"], document["setpoints"], document["samples"])
    with h5py.File(io.BytesIO(export_hdf5(document, report)), "r") as f:
        assert f.attrs["NX_class"] == "NXroot" and f.attrs["default"] == "entry"
        entry = f[f.attrs["default"]]
        assert entry.attrs["NX_class"] == "NXentry"
        assert entry["program_name"].asstr()[()] == "br2lab"
        assert entry["program_name"].attrs["version"] == __version__
        assert entry["definition"].asstr()[()] == FORMAT
        data = entry[entry.attrs["default"]]
        assert data.attrs["NX_class"] == "NXdata"
        signal = data[data.attrs["signal"]]
        assert signal.attrs["units"] == "m" and signal.attrs["columns"] == "x, y, z"
        assert "base frame" in signal.attrs["frame"]
        axis = data[data.attrs["axes"][0]]
        assert axis.shape[0] == signal.shape[0] and data.attrs["step_indices"] == 0
        assert np.array_equal(signal[:], f["samples/tip_m"][:])       # a link, not a copy
        every = []
        f.visititems(lambda name, obj: every.append((name, obj))
                     if isinstance(obj, h5py.Dataset) else None)
        for name, dataset in every:
            if name.startswith(("setpoints/", "samples/", "events/")):
                assert "units" in dataset.attrs and dataset.attrs["long_name"], name
                if dataset.ndim == 2:
                    assert dataset.attrs["columns"], name
        assert f["setpoints/kpa"].attrs["units"] == "kPa"
        assert f["setpoints/kpa"].attrs["columns"] == "bend, rot1, rot2"
        assert f["samples/t_wall"].attrs["units"] == "s"
        assert f["samples/t_wall"].attrs["epoch"].startswith("1970-01-01T00:00:00Z")
        source = entry["provenance"].attrs
        assert source["NX_class"] == "NXcollection" and source["br2lab"] == __version__
        assert (source["rig"], source["bridge"], source["bridge_calibration"]) == \
            ("sim", "twin", "c1")
        assert source["model_hash"] == model.hash() and source["method"] == "exact"
        assert source["lattice_hash"] == plan.lattice_hash and source["digitizer"] == "sim"
        table = entry["report"]
        assert table.attrs["NX_class"] == "NXcollection"
        assert json.loads(table.attrs["json"]) == report
        assert table["number"][:].tolist() == [1, 2]
        assert table["predicted_error_m"].attrs["units"] == "m"
        assert np.allclose(table["predicted_error_m"][:],
                           [w.predicted_error_m for w in plan.waypoints], atol=1e-5)
        assert table["measured_tip_m"].shape == (2, 3)
