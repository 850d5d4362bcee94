"""Reports and exports name the run's own channels (issue 20): a two-segment run's CSV, Markdown,
comparison and HDF5 list its six, a BR² run keeps the columns and keys scripts read, and a plan
stored before plans carried ``pressures_kpa`` still reports its pressures."""

from __future__ import annotations

import csv
import io

import h5py
import numpy as np
import pytest

from br2lab.control.planner import Planner
from br2lab.physics.arm import load_arm
from br2lab.physics.model import RodModel
from br2lab.runs.export import export_hdf5
from br2lab.runs.report import (
    build_report,
    compare_reports,
    render_comparison,
    render_csv,
    render_markdown,
)
from br2lab.runs.store import RunStore
from tests.runs.written import stored_run

TWO = "br2-two-segment"


@pytest.fixture(scope="module")
def two_plan():
    arm = load_arm(TWO)
    model = RodModel(arm)
    one = dict.fromkeys(arm.channel_names, 0.0) | {"prox_bend": 120.0, "prox_rot1": 90.0}
    other = dict.fromkeys(arm.channel_names, 0.0) | {"dist_bend": 100.0, "dist_rot2": 60.0}
    targets = model.tip_positions(np.array([arm.vector(one), arm.vector(other)]))
    return arm, Planner(model).plan(targets, 0.0, method="continuous").to_dict()


@pytest.fixture
def store(tmp_path):
    store = RunStore(tmp_path / "runs.sqlite3")
    yield store
    store.close()


def _report(store: RunStore, run_id: int) -> dict:
    return build_report(store.get_run(run_id), store.setpoints(run_id), store.samples(run_id))


def test_a_two_segment_runs_report_csv_and_markdown_list_its_six_channels(store, two_plan):
    arm, plan = two_plan
    channels = arm.channel_names
    assert len(channels) == 6
    report = _report(store, stored_run(store, plan))
    assert report["channels"] == list(channels)
    for row, w in zip(report["waypoints"], plan["waypoints"]):
        assert list(row["pressures_kpa"]) == list(channels)
        for c in channels:
            assert row["pressures_kpa"][c] == round(w["pressures_kpa"][c], 2)
            assert row[f"{c}_kpa"] == row["pressures_kpa"][c]
        assert row["measured_error_cm"] == pytest.approx(0.1, abs=1e-3)
    assert report["summary"]["n_measured"] == 2

    table = [r for r in csv.reader(io.StringIO(render_csv(report))) if not r[0].startswith("#")]
    head, rows = table[0], table[1:]
    assert head[5:11] == [f"{c}_kpa" for c in channels]
    assert len(rows) == 2 and all(len(r) == len(head) for r in rows)
    for r, w in zip(rows, report["waypoints"]):
        assert [float(x) for x in r[5:11]] == [w["pressures_kpa"][c] for c in channels]

    md = render_markdown(report)
    assert f"| {' / '.join(channels)} (kPa) |" in md
    first = report["waypoints"][0]["pressures_kpa"]
    assert " / ".join(f"{first[c]:.2f}" for c in channels) in md


def test_a_two_segment_comparison_and_hdf5_carry_every_channel(store, two_plan):
    arm, plan = two_plan
    channels = arm.channel_names
    ids = [stored_run(store, plan, "a"), stored_run(store, plan, "b")]
    reports = [_report(store, i) for i in ids]
    document = store.export_json(ids[0])
    table = compare_reports(reports)
    assert table["channels"] == list(channels)
    rows = list(csv.reader(io.StringIO(render_comparison(table, "csv"))))
    assert rows[0][4:10] == [f"{c}_kpa" for c in channels] and len(rows) == 1 + 2 * 2
    assert f"{' / '.join(channels)} (kPa)" in render_comparison(table, "md")

    with h5py.File(io.BytesIO(export_hdf5(document, reports[0])), "r") as f:
        kpa = f["setpoints/kpa"]
        assert kpa.shape == (len(plan["steps"]), 6)
        assert kpa.attrs["columns"] == ", ".join(channels)
        assert np.array_equal(kpa[:], [[s["pressures_kpa"][c] for c in channels]
                                       for s in plan["steps"]])
        applied = f["setpoints/applied_kpa"][:]
        assert np.allclose(applied[kpa[:] > 0], kpa[:][kpa[:] > 0] - 0.25)
        assert f["samples/measured_kpa"].shape == (2, 6)
        assert f["samples/measured_kpa"].attrs["columns"] == ", ".join(channels)
        planned = f["entry/report/pressures_kpa"]
        assert planned.attrs["columns"] == ", ".join(channels)
        assert np.allclose(planned[:], [[w["pressures_kpa"][c] for c in channels]
                                        for w in reports[0]["waypoints"]])


def test_a_br2_report_keeps_the_columns_and_keys_scripts_read(store):
    """The BR²'s CSV header is the one of every release before the arm files, word for word."""
    from br2lab.physics.modelfile import load_model
    from br2lab.service.schemas import PAPER_WAYPOINTS

    plan = Planner(load_model().model).plan(PAPER_WAYPOINTS[:2], 0.0, method="exact").to_dict()
    report = _report(store, stored_run(store, plan))
    assert report["channels"] == ["bend", "rot1", "rot2"]
    row = report["waypoints"][0]
    assert {"bend_kpa", "rot1_kpa", "rot2_kpa"} <= set(row)
    head = next(r for r in csv.reader(io.StringIO(render_csv(report))) if r[0] == "waypoint")
    assert head == ["waypoint", "target_x_cm", "target_y_cm", "target_z_cm", "half", "bend_kpa",
                    "rot1_kpa", "rot2_kpa", "steps", "predicted_error_cm", "measured_x_cm",
                    "measured_y_cm", "measured_z_cm", "measured_error_cm",
                    "measured_vs_predicted_cm", "open_loop_error_cm", "corrections",
                    "n_samples", "on_target", "reachable", "nearest_distance_cm"]
    assert "| bend / rot1 / rot2 (kPa) |" in render_markdown(report)


def test_a_plan_stored_with_aliases_only_reports_its_pressures(store):
    """A run store's plan from before ``pressures_kpa`` (its steps and waypoints carry only the
    ``<channel>_kpa`` fields) reports them, and its setpoints' channels are the same."""
    from br2lab.physics.modelfile import load_model
    from br2lab.service.schemas import PAPER_WAYPOINTS

    plan = Planner(load_model().model).plan(PAPER_WAYPOINTS[:1], 0.0, method="exact").to_dict()
    old = {**plan, "waypoints": [{k: v for k, v in w.items() if k != "pressures_kpa"}
                                 for w in plan["waypoints"]],
           "steps": [{k: v for k, v in s.items() if k != "pressures_kpa"} for s in plan["steps"]]}
    run_id = store.create_run(plan=old, load_g=0.0)
    report = build_report(store.get_run(run_id), [], [])
    assert report["channels"] == ["bend", "rot1", "rot2"]
    assert report["waypoints"][0]["pressures_kpa"] == pytest.approx(
        {c: round(v, 2) for c, v in plan["waypoints"][0]["pressures_kpa"].items()})
