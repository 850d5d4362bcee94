"""The second wave's routes attacked (issue 11): calibration sessions, fits, model files, load
estimates, backbones, reports and feedback runs, as an attacker and as a careless operator
would use them. Each test is a defect that was found and fixed, or an attack that held."""

from __future__ import annotations

import dataclasses
import io
import json
import math
import threading

import h5py
import pytest

from br2lab.physics.modelfile import nominal_model_file, save_model
from br2lab.runs.executor import RigBusy
from br2lab.service.schemas import PAPER_WAYPOINTS
from tests.service.svc import AUTH, fast_rig, make_client, wait_state


def no_digitizer_client(tmp_path):
    rig = fast_rig(tmp_path, "no-digitizer", digitizer="none", settle_s=0.01)
    return make_client(tmp_path, rig_path=str(rig))


def test_a_rig_without_a_digitizer_refuses_measuring_runs_before_pressurising(tmp_path):
    """A calibration session or a load estimate measures the tip at every point: on a rig with
    no digitizer they used to run their whole design (the arm pressurised for nothing) and
    the load estimate's report was a 500. Now a 422 naming the field, and no run."""
    with no_digitizer_client(tmp_path) as client:
        for path, body in (("/calibrations", {"load_g": 0, "points": 6}),
                           ("/load-estimates", {"points": 2})):
            reply = client.post(path, json=body, headers=AUTH)
            assert reply.status_code == 422, reply.text
            assert reply.json()["detail"][0]["loc"] == ["body", "points"]
            assert "digitizer" in reply.json()["detail"][0]["msg"]
        assert client.get("/runs").json() == []
        assert client.get("/rig").json()["vented"]


# -- model files in the data folder's models/, corrupt or edited by hand ---------------------

def _model_file(name: str, **changes) -> dict:
    data = nominal_model_file().to_dict() | {"name": name}
    for key, value in changes.items():
        data[key] = value
    return data


BROKEN_MODEL_FILES = {
    "prov-list": json.dumps(_model_file("prov-list", provenance=[1, 2])),
    "prov-text": json.dumps(_model_file("prov-text", provenance="by hand")),
    "fit-text": json.dumps(_model_file("fit-text", fit="hello")),
    "fit-nan": json.dumps(_model_file("fit-nan", fit={"rms_m": math.inf, "residuals": []})),
    "sd-text": json.dumps(_model_file("sd-text", params=nominal_model_file().to_dict()["params"]
                                      | {"length_m": {"value": 0.31, "unit": "m",
                                                      "sd": "big"}})),
    "nested": "[" * 100_000 + "]" * 100_000,
    "renamed": json.dumps(_model_file("another-name")),
    "bool-length": json.dumps({k: v for k, v in _model_file(
        "bool-length", params=nominal_model_file().to_dict()["params"]
        | {"length_m": {"value": True, "unit": "m"}}).items() if k != "hash"}),
}


@pytest.mark.parametrize("name", sorted(BROKEN_MODEL_FILES))
def test_a_broken_model_file_is_refused_by_name_and_breaks_nothing_else(tmp_path, name):
    """One hand-edited file in models/ (a provenance or fit that is not an object, numbers that
    are not finite, JSON nested past the parser) made GET /models a 500, and every route that
    looks through the models with it (reports of calibrations, fits, feedback on a fitted
    model). A file whose name is not its file's was listed under a name no plan could use,
    and planned under the file's name as the other model. Now the file is left out of GET
    /models, GET /models/{name} and plans that name it say why, naming the file, and the
    other models work."""
    (tmp_path / "models").mkdir()
    (tmp_path / "models" / f"{name}.json").write_text(BROKEN_MODEL_FILES[name])
    with make_client(tmp_path) as client:
        reply = client.get("/models")
        assert reply.status_code == 200, reply.text
        assert [m["name"] for m in reply.json()] == ["nominal"]
        reply = client.get(f"/models/{name}")
        assert reply.status_code == 404
        assert f"<data>/models/{name}.json" in reply.json()["detail"]
        reply = client.post("/plan", json={"waypoints": [PAPER_WAYPOINTS[0]], "load_g": 0,
                                           "method": "exact", "model": name})
        assert reply.status_code == 422, reply.text
        assert reply.json()["detail"][0]["loc"] == ["body", "model"]
        assert f"<data>/models/{name}.json" in reply.json()["detail"][0]["msg"]
        assert client.post("/plan", json={"waypoints": [PAPER_WAYPOINTS[0]], "load_g": 0,
                                          "method": "exact"}).status_code == 200


def test_backbones_are_computed_where_plans_are(client):
    """GET /backbone ran the rod solver in the service's interpreter, ungated: 24 clients of
    it held the e-stop up to 0.7 s (3 s on a model file of 1 000 steps; bench/
    estop_second_wave.py). Now it goes to the planning workers like a plan."""
    planning = client.app.state.lab.planning
    calls = []
    call = planning._call
    planning._call = lambda fn, *args, **kw: calls.append(fn.__name__) or call(fn, *args, **kw)
    reply = client.get("/backbone?bend_kpa=100&rot1_kpa=50&load_g=6")
    assert reply.status_code == 200, reply.text
    assert calls == ["_backbone"]
    points = reply.json()["points_m"]
    assert points[0] == [0.0, 0.0, 0.0] and len(points) > 10
    reply = client.get("/backbone?rot1_kpa=1&rot2_kpa=1")
    assert reply.status_code == 422 and "rot1_kpa and rot2_kpa: both pressurised" in \
        reply.json()["detail"][0]["msg"]


def test_two_fits_of_one_name_at_once_keep_the_first_and_refuse_the_second(client, tmp_path):
    """Both fits passed the name check before either was written, then both wrote the file
    (through one temporary file name): the second replaced the first (a model file is never to
    be overwritten: policies and plans are bound to its hash), or the two writes tore it. Now
    the name is taken by the first and the write refuses to replace a file."""
    lab = client.app.state.lab
    run_id = lab.store.create_run(plan={}, load_g=0.0, kind="calibration")
    lab.store.set_state(run_id, "done")
    state = threading.Condition()
    fitting, ended = [], []

    def fake_fit(base, data, *, name, **kwargs):
        with state:                # both fitting at once, unless the other was refused
            fitting.append(name)
            state.notify_all()
            state.wait_for(lambda: len(fitting) == 2 or ended, timeout=60)
        return dataclasses.replace(nominal_model_file(), name=name,
                                   description=threading.current_thread().name)

    lab.planning.fit = fake_fit
    outcomes = {}

    def fit(who):
        try:
            outcomes[who] = lab.fit_model(name="twice", runs=[run_id], params=None,
                                          pressures="commanded", folds=0, base=None).description
        except RigBusy as exc:
            outcomes[who] = f"409 {exc}"
        finally:
            with state:
                ended.append(who)
                state.notify_all()

    threads = [threading.Thread(target=fit, args=(who,), name=who) for who in ("a", "b")]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    kept = [o for o in outcomes.values() if not o.startswith("409")]
    refused = [o for o in outcomes.values() if o.startswith("409")]
    assert len(kept) == 1 and len(refused) == 1, outcomes
    assert "twice" in refused[0]
    saved = json.loads((tmp_path / "models" / "twice.json").read_text())
    assert saved["description"] == kept[0]
    assert sorted(p.name for p in (tmp_path / "models").iterdir()) == ["twice.json"]


def test_save_model_exclusive_never_replaces_a_file(tmp_path):
    path = tmp_path / "m.json"
    save_model(nominal_model_file(), path, exclusive=True)
    first = path.read_text()
    with pytest.raises(FileExistsError):
        save_model(dataclasses.replace(nominal_model_file(), description="other"), path,
                   exclusive=True)
    assert path.read_text() == first and sorted(p.name for p in tmp_path.iterdir()) == [
        "m.json"]


def _done_run(lab, kind: str = "calibration") -> int:
    run_id = lab.store.create_run(plan={}, load_g=0.0, kind=kind)
    lab.store.set_state(run_id, "done")
    return run_id


def test_a_fit_counts_each_run_once(client):
    """``runs: [3, 3, 3, 3, 3]`` fitted the same points five times over: the same parameters,
    with standard deviations √5 smaller than the data supports."""
    run_id = _done_run(client.app.state.lab)
    reply = client.post("/models", json={"name": "dup", "runs": [run_id, run_id]}, headers=AUTH)
    assert reply.status_code == 422, reply.text
    assert reply.json()["detail"][0]["loc"] == ["body", "runs"]
    assert f"run {run_id} more than once" in reply.json()["detail"][0]["msg"]


def test_a_base_model_the_service_does_not_have_is_refused_at_base(client):
    """It was refused at ``model``, a field POST /models does not have."""
    run_id = _done_run(client.app.state.lab)
    reply = client.post("/models", json={"name": "b", "runs": [run_id], "base": "nope"},
                        headers=AUTH)
    assert reply.status_code == 422, reply.text
    assert reply.json()["detail"][0]["loc"] == ["body", "base"]
    assert "'nope' is not known" in reply.json()["detail"][0]["msg"]
    assert not (client.app.state.settings.folder() / "models").exists()


def test_a_model_file_the_rod_solver_cannot_solve_is_a_422_naming_the_model(tmp_path):
    """A hand-edited model within every bound of a model file (a bundle 15 000 times softer,
    100 times heavier: the ends of the arm file's plausible ranges) that the rod solver cannot
    solve: GET /backbone, GET /workspace and POST /plan on it were 500s (after up to minutes
    of continuation stages for a plan)."""
    params = nominal_model_file().to_dict()["params"]
    params["bend_stiffness_nm2"]["value"] = 1e-6
    params["mass_per_length_kg_m"]["value"] = 20.0
    data = _model_file("limp", params=params)
    del data["hash"]
    (tmp_path / "models").mkdir()
    (tmp_path / "models" / "limp.json").write_text(json.dumps(data))
    with make_client(tmp_path) as client:
        reply = client.get("/backbone?bend_kpa=100&model=limp")
        assert reply.status_code == 422, reply.text
        assert reply.json()["detail"][0]["loc"][-1] == "model"
        assert "limp" in reply.json()["detail"][0]["msg"]
        assert "did not converge" in reply.json()["detail"][0]["msg"]


def test_runs_keep_to_the_bridges_limits_when_they_are_below_the_rig_files(client):
    """The driver takes the stricter of the rig file's limits and those the bridge reports at
    hello; plans, calibration designs, probes and corrections were checked against the rig
    file's alone, so on a bridge with lower limits a run was refused by the driver half-way
    (the arm pressurised, the run failed). Now they are made and checked within the limits
    the driver enforces."""
    lab = client.app.state.lab
    lab.regulator.limits = lab.regulator.limits.tightened({"bend": 100.0, "rot1": 120.0,
                                                          "rot2": 120.0})
    high = client.post("/runs", json={"waypoints": [PAPER_WAYPOINTS[1]], "load_g": 0,
                                      "settle_s": 0.0}, headers=AUTH)
    assert high.status_code == 422, high.text
    assert "bend_kpa" in high.json()["detail"][0]["msg"] and "100" in high.text
    for path, body in (("/calibrations", {"load_g": 0, "points": 6, "settle_s": 0.0}),
                       ("/load-estimates", {"points": 2, "settle_s": 0.0})):
        reply = client.post(path, json=body, headers=AUTH)
        assert reply.status_code == 202, reply.text
        run = wait_state(client, reply.json()["id"], ("done", "failed"))
        assert run["state"] == "done", run["reason"]
        steps = client.get(f"/runs/{run['id']}/export").json()["setpoints"]
        assert max(s["bend_kpa"] for s in steps) <= 100.0
        assert max(max(s["rot1_kpa"], s["rot2_kpa"]) for s in steps) <= 120.0


def test_messages_about_model_files_in_br2lab_model_dir_do_not_show_its_path(
        tmp_path, monkeypatch):
    """A broken file in $BR2LAB_MODEL_DIR was named with the folder's full path in the 422
    and the 404 (the data folder, the policies and the home folder read <data>, <policies>,
    ~); now <models>."""
    folder = tmp_path / "lab-models" / "secret-place"
    folder.mkdir(parents=True)
    (folder / "edited.json").write_text(json.dumps(_model_file("edited", hash="0" * 16)))
    monkeypatch.setenv("BR2LAB_MODEL_DIR", str(folder))
    with make_client(tmp_path / "data") as client:
        for reply in (client.post("/plan", json={"waypoints": [PAPER_WAYPOINTS[0]],
                                                 "load_g": 0, "model": "edited"}),
                      client.get("/models/edited"), client.get("/backbone?model=edited")):
            assert reply.status_code in (404, 422), reply.text
            assert "edited.json" in reply.text and "hash" in reply.text
            assert str(tmp_path) not in reply.text and "secret-place" not in reply.text
            assert "<models>/edited.json" in reply.text


def test_a_load_estimate_that_cannot_be_made_is_said_in_its_report_not_a_500(client):
    """A finished load-estimate run whose tips do not make an estimate (fewer than two: such
    runs were made on rigs without a digitizer), or whose model the service no longer has:
    GET /runs/{id}/report was a 500 (or a 422 telling to plan again), and GET /reports of any
    set of runs holding it failed with it."""
    lab = client.app.state.lab
    tipless = lab.store.create_run(plan={}, load_g=0.0, kind="load_estimate",
                                   controller={"model_hash": lab.model_file.hash})
    lab.store.set_state(tipless, "done")
    gone = lab.store.create_run(plan={}, load_g=0.0, kind="load_estimate",
                                controller={"model_hash": "0123456789abcdef"})
    lab.store.set_state(gone, "done")
    for run_id, why in ((tipless, "at least 2 measured tips"), (gone, "0123456789abcdef")):
        reply = client.get(f"/runs/{run_id}/report")
        assert reply.status_code == 200, reply.text
        report = reply.json()
        assert report["load_estimate_g"] is None and why in report["load_estimate_error"]
    reply = client.get(f"/reports?runs={tipless},{gone}")
    assert reply.status_code == 200 and len(reply.json()["runs"]) == 2


def test_a_fit_may_not_take_a_name_that_differs_from_another_only_in_case(client):
    """``NOMINAL`` was a new name on Linux; in a data folder on a file system that ignores
    case (a Docker volume on macOS) its file is also ``nominal.json``, found first, and the
    service's own model would no longer load. Names are unique whatever their case."""
    run_id = _done_run(client.app.state.lab)
    for name in ("NOMINAL", "Nominal"):
        reply = client.post("/models", json={"name": name, "runs": [run_id]}, headers=AUTH)
        assert reply.status_code == 409, reply.text
        assert "'nominal'" in reply.json()["detail"]


def test_a_nul_in_a_label_or_an_estop_reason_does_not_make_the_run_unexportable(client):
    """HDF5 strings cannot hold a NUL: a label with one, or an e-stop reason with one (POST
    /estop needs no token), made the run's HDF5 export a 500 for good. The text is kept with
    U+FFFD for each NUL (the JSON export keeps it exactly); an e-stop's reason keeps its NUL
    escaped (``\\x00``), as every control character in it is."""
    run_id = client.post("/runs", json={"waypoints": PAPER_WAYPOINTS, "load_g": 0,
                                        "settle_s": 0.2, "label": "cal\x00ibration"},
                         headers=AUTH).json()["id"]
    wait_state(client, run_id, "running")
    assert client.post("/estop", json={"reason": "stop\x00now"}).status_code == 200
    wait_state(client, run_id, "estopped")
    reply = client.get(f"/runs/{run_id}/export?format=hdf5")
    assert reply.status_code == 200, reply.text
    with h5py.File(io.BytesIO(reply.content), "r") as f:
        assert f.attrs["label"] == "cal\ufffdibration"
        assert "stop\\x00now" in f.attrs["reason"]
    assert client.get(f"/runs/{run_id}").json()["label"] == "cal\x00ibration"


@pytest.mark.parametrize("provenance, fit", [
    ({"kind": "fitted", "runs": 1}, {}),
    ({"kind": "fitted", "runs": [1]}, {"residuals": [1, "x"]}),
    ({"kind": "fitted", "runs": [1]}, {"residuals": [{"step": 0}]}),
    ({"kind": "fitted", "runs": [1]}, {"residuals": "all good"}),
])
def test_a_hand_edited_fit_report_does_not_break_the_report_of_its_calibration(
        tmp_path, provenance, fit):
    """A calibration's report lists the fits made from it, from the model files' provenance
    and residuals: a model file whose runs or residuals were edited into another shape made
    GET /runs/{id}/report of that calibration (and any GET /reports with it) a 500."""
    (tmp_path / "models").mkdir()
    (tmp_path / "models" / "edited.json").write_text(json.dumps(
        _model_file("edited", provenance=provenance, fit=fit)))
    with make_client(tmp_path) as client:
        run_id = _done_run(client.app.state.lab)
        assert run_id == 1
        reply = client.get(f"/runs/{run_id}/report")
        assert reply.status_code == 200, reply.text
        fits = reply.json()["fits"]
        assert [f["model"] for f in fits] in ([], ["edited"])
        assert all(f["residuals"] == [] for f in fits)
        assert client.get(f"/reports?runs={run_id}").status_code == 200
