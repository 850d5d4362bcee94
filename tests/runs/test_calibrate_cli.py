"""``br2lab calibrate``: a calibration session recorded on the simulated rig becomes a model
file, read from a store that a service may hold open."""

from __future__ import annotations

import pytest

from br2lab.cli import main
from br2lab.control.calibration import Calibration
from br2lab.physics.modelfile import load_model
from br2lab.rig import SimDigitizer, SimRegulator
from br2lab.runs.executor import Executor
from br2lab.runs.store import RunStore
from tests.br2 import br2_model


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A data folder whose store holds one 16-point session on a random arm."""
    folder = tmp_path_factory.mktemp("data")
    regulator = SimRegulator(tau_s=0.01, noise_kpa=0.0, hysteresis_kpa=0.0, accuracy_fs=0.0)
    regulator.connect()
    store = RunStore(folder / "runs.sqlite3", synchronous="NORMAL")
    digitizer = SimDigitizer(regulator, br2_model(6), noise_m=0.0)
    digitizer.connect()
    executor = Executor(regulator, digitizer, store, settle_s=0.06, samples_per_step=2,
                        sample_rate_hz=100.0)
    session = Calibration(16)
    run_id = store.create_run(plan=session.plan_dict(0.0, "x"), load_g=0.0, kind="calibration",
                              controller=session.settings())
    executor.start(run_id, session)
    assert executor.wait(120) and store.get_run(run_id)["state"] == "done"
    regulator.shutdown()
    yield folder, run_id, store                    # the store stays open, as a service's would
    store.close()


def test_calibrate_writes_a_model_file_from_a_recorded_session(recorded, tmp_path, capsys):
    folder, run_id, _ = recorded
    out = tmp_path / "arm6.json"
    code = main(["calibrate", "--runs", str(run_id), "--out", str(out), "--data-dir",
                 str(folder), "--fit", "bend_stiffness_nm2,kappa_max_per_m,tau_max_rad_per_m,"
                 "bend_offset_kpa,base_tilt_x_rad,base_tilt_y_rad", "--folds", "0"])
    assert code == 0
    fitted = load_model(out)
    assert fitted.name == "arm6" and fitted.provenance["runs"] == [run_id]
    assert fitted.fit["n_points"] == 16 and fitted.fit["rms_m"] < fitted.fit["rms_before_m"]
    printed = capsys.readouterr()
    assert "bend_stiffness_nm2" in printed.out and f"wrote {out}" in printed.out
    # issue 22: it printed nothing for the 40 s a fit takes; now each evaluation, on stderr
    progress = printed.err.splitlines()
    assert progress[0].startswith(f"fitting nominal to runs {run_id} (16 points, 0 folds)")
    evaluations = [line for line in progress if line.startswith("  fit: evaluation ")]
    assert len(evaluations) >= 2 and "(at most 100), rms " in evaluations[-1]
    assert fitted.fit["iterations"] == len(evaluations)


def test_calibrate_acknowledges_a_one_load_fit_only_when_told(recorded, tmp_path, capsys):
    """Issue 22: a fit of one session freeing the tip's mass was kept silently."""
    folder, run_id, _ = recorded
    args = ["calibrate", "--runs", str(run_id), "--data-dir", str(folder), "--fit",
            "bend_stiffness_nm2,kappa_max_per_m,tau_max_rad_per_m,tip_mass_g", "--folds", "0"]
    with pytest.raises(SystemExit) as refused:
        main([*args, "--out", str(tmp_path / "weak.json")])
    assert refused.value.code == 2
    assert "acknowledge: every session at 0 g" in capsys.readouterr().err
    assert not (tmp_path / "weak.json").exists()
    assert main([*args, "--acknowledge", "--out", str(tmp_path / "weak.json")]) == 0
    assert "warning (acknowledged): every session at 0 g" in capsys.readouterr().out
    assert load_model(tmp_path / "weak.json").fit["warnings"]


@pytest.mark.parametrize("args, message", [
    (["--runs", "99"], "runs: no run 99"),
    (["--runs", "1", "--fit", "gravity_m_s2"], "'gravity_m_s2' is not a parameter"),
    (["--runs", "1", "--folds", "1"], "folds"),
    (["--runs", "1", "--arm", "br2-two-segment"], "runs: run 1 drove channels bend, rot1, rot2; "
                                                  "model nominal's arm br2-two-segment has "
                                                  "prox_bend,"),
    (["--runs", "1", "--arm", "nope"], "arm 'nope' is not known"),
])
def test_calibrate_refusals_exit_2_naming_the_field(recorded, tmp_path, capsys, args, message):
    folder, _, _ = recorded
    with pytest.raises(SystemExit) as exc:
        main(["calibrate", *args, "--out", str(tmp_path / "m.json"), "--data-dir", str(folder)])
    assert exc.value.code == 2 and message in capsys.readouterr().err
    assert not (tmp_path / "m.json").exists()


def test_the_store_is_only_read(recorded):
    folder, run_id, store = recorded
    before = store.get_run(run_id)
    reader = RunStore(folder / "runs.sqlite3", read_only=True)
    with pytest.raises(Exception, match="readonly"):
        reader._db.execute("UPDATE runs SET label='x'")
    reader.close()
    assert store.get_run(run_id) == before


FEW = ["--fit", "bend_stiffness_nm2,kappa_max_per_m", "--folds", "0"]


def test_calibrate_refuses_a_run_that_is_still_live(recorded, tmp_path, capsys):
    """Beside a running service, a session still being recorded was fitted on the points it
    had so far (the service refuses that with a 422)."""
    folder, _, store = recorded
    live = store.create_run(plan={}, load_g=0.0, kind="calibration")
    store.set_state(live, "running")
    try:
        with pytest.raises(SystemExit) as exc:
            main(["calibrate", "--runs", str(live), *FEW, "--out", str(tmp_path / "m.json"),
                  "--data-dir", str(folder)])
        assert exc.value.code == 2
        assert f"runs: run {live} is still running" in capsys.readouterr().err
        assert not (tmp_path / "m.json").exists()
    finally:
        store.set_state(live, "aborted", "test")


def test_calibrate_never_replaces_a_model_file_unless_forced(recorded, tmp_path, capsys):
    """--out naming a file that exists replaced it without a word; a model file's hash is what
    policies, plans and runs are bound to, and the service never overwrites one."""
    folder, run_id, _ = recorded
    out = tmp_path / "mine.json"
    out.write_text("the operator's own\n")
    args = ["calibrate", "--runs", str(run_id), *FEW, "--out", str(out), "--data-dir",
            str(folder)]
    with pytest.raises(SystemExit) as exc:
        main(args)
    assert exc.value.code == 2 and "out: " in capsys.readouterr().err
    assert out.read_text() == "the operator's own\n"
    assert main([*args, "--force"]) == 0
    assert load_model(out).name == "mine"


def test_calibrate_says_what_it_cannot_read_or_write_without_a_traceback(recorded, tmp_path,
                                                                         capsys):
    """A data folder with no store, and an --out that cannot be written (a folder, a place
    that takes no files), ended in a Python traceback (exit 1)."""
    folder, run_id, _ = recorded
    with pytest.raises(SystemExit) as exc:
        main(["calibrate", "--runs", "1", *FEW, "--out", str(tmp_path / "m.json"),
              "--data-dir", str(tmp_path / "nothing-here")])
    assert exc.value.code == 2 and "data-dir: no run store at" in capsys.readouterr().err
    (tmp_path / "folder.json").mkdir()
    for out in (tmp_path / "folder.json", "/proc/m.json"):
        with pytest.raises(SystemExit) as exc:
            main(["calibrate", "--runs", str(run_id), *FEW, "--out", str(out), "--force",
                  "--data-dir", str(folder)])
        assert exc.value.code == 2 and f"out: cannot write {out}" in capsys.readouterr().err
    assert (tmp_path / "folder.json").is_dir() and list(tmp_path.glob(".*tmp")) == []


@pytest.mark.parametrize("name", ["nominal", "NOMINAL"])
def test_calibrate_refuses_the_shipped_models_name(recorded, tmp_path, capsys, name):
    """``--out <data>/models/nominal.json`` wrote a fitted model named nominal: found before
    the shipped one by name, it became the nominal model of the service's next start (and its
    policies, bound to the shipped model's hash, no longer loaded)."""
    folder, run_id, _ = recorded
    out = tmp_path / "models" / f"{name}.json"
    with pytest.raises(SystemExit) as exc:
        main(["calibrate", "--runs", str(run_id), *FEW, "--out", str(out), "--data-dir",
              str(folder)])
    assert exc.value.code == 2 and "name: " in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.parametrize("force", [[], ["--force"]])
def test_calibrate_refuses_a_name_another_model_has_in_another_case(recorded, tmp_path, capsys,
                                                                     force):
    """``--out <data>/models/ARM-A.json`` beside ``arm-a.json`` wrote it, and both were listed
    (on a file system that ignores case it replaced arm-a). One name whatever its case."""
    folder, run_id, _ = recorded
    models = tmp_path / "models"
    models.mkdir()
    (models / "arm-a.json").write_text("the lab's arm-a\n")
    for name in ("ARM-A", "Arm-a"):
        with pytest.raises(SystemExit) as exc:
            main(["calibrate", "--runs", str(run_id), *FEW, "--out", str(models / f"{name}.json"),
                  "--data-dir", str(folder), *force])
        printed = capsys.readouterr()
        assert exc.value.code == 2 and "out: a model named 'arm-a'" in printed.err
        assert "whatever their case" in printed.err
        assert "fitted" not in printed.out           # refused before seconds of fitting
    assert [p.name for p in models.iterdir()] == ["arm-a.json"]
    assert (models / "arm-a.json").read_text() == "the lab's arm-a\n"


def test_calibrate_names_a_run_whose_row_is_damaged(recorded, tmp_path, capsys):
    """A run whose JSON cannot be read is refused by name (exit 2), not a traceback."""
    import sqlite3

    folder, _, store = recorded
    bad = store.create_run(plan={}, load_g=0.0, kind="calibration")
    store.set_state(bad, "done")
    db = sqlite3.connect(folder / "runs.sqlite3")
    db.execute("UPDATE runs SET controller = '{oops' WHERE id = ?", (bad,))
    db.commit()
    db.close()
    with pytest.raises(SystemExit) as exc:
        main(["calibrate", "--runs", str(bad), *FEW, "--out", str(tmp_path / "m.json"),
              "--data-dir", str(folder)])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert f"run {bad} is damaged in the store: its controller is not JSON" in err, err
    assert "Traceback" not in err
