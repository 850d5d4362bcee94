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
