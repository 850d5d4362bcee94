"""A run store written by release 0.1.0 (``data/store-release-0.1.0.sqlite3``: a done run, an
aborted one, an e-stop and a clear, written by that release's own code) opens, upgrades to the
current schema and keeps every run, setpoint, sample and event."""

from __future__ import annotations

import json
import shutil
import sqlite3
from pathlib import Path

import pytest

from br2lab.runs.report import build_report
from br2lab.runs.store import SCHEMA_VERSION, RunStore, StoreVersionError

RELEASE_STORE = Path(__file__).parent / "data" / "store-release-0.1.0.sqlite3"
V3_STORE = Path(__file__).parent / "data" / "store-schema-3.sqlite3"
"""A store at schema 3 written by br2lab's own code of then (commit c23d17a, the in-process
service on the simulated rig): a Table II run, a policy run closed on the tip at 6 g with
continuous finishes, a calibration session, and an aborted run."""


def _counts(path: Path) -> dict[str, int]:
    db = sqlite3.connect(path)
    try:
        return {t: db.execute(f"SELECT COUNT(*) FROM {t}").fetchone()[0]
                for t in ("runs", "setpoints", "samples", "events")}
    finally:
        db.close()


@pytest.fixture
def old_store(tmp_path):
    path = tmp_path / "runs.sqlite3"
    shutil.copy(RELEASE_STORE, path)
    return path


def test_a_release_store_upgrades_and_keeps_everything(old_store):
    before = _counts(old_store)
    db = sqlite3.connect(old_store)
    old_runs = db.execute("SELECT id, state, reason, label, plan FROM runs ORDER BY id").fetchall()
    old_setpoints = db.execute("SELECT run_id, step, bend_kpa, rot1_kpa, rot2_kpa, applied "
                               "FROM setpoints ORDER BY id").fetchall()
    old_samples = db.execute("SELECT run_id, step, x_m, y_m, z_m FROM samples ORDER BY id"
                             ).fetchall()
    assert db.execute("PRAGMA user_version").fetchone()[0] == 0
    db.close()

    store = RunStore(old_store)
    assert store.upgraded_from == 0
    runs = {r["id"]: store.get_run(r["id"]) for r in store.list_runs()}
    outcome = {"failed": "aborted"}      # 0.1.0 stored an abort as failed with its reason
    assert [(r["id"], r["state"], r["reason"], r["label"]) for r in runs.values()][::-1] == \
        [(i, outcome.get(st, st) if reason.startswith("aborted:") else st, reason, label)
         for i, st, reason, label, _ in old_runs]
    assert runs[2]["state"] == "aborted" and runs[1]["state"] == "done"
    assert all(r["kind"] == "open_loop" and r["controller"] == {} for r in runs.values())
    new_setpoints = [sp for run_id in sorted(runs) for sp in store.setpoints(run_id)]
    assert [(s["run_id"], s["step"], s["bend_kpa"], s["rot1_kpa"], s["rot2_kpa"])
            for s in new_setpoints] == [row[:5] for row in old_setpoints]
    for sp in new_setpoints:   # an open-loop run of that release applied its plan in order
        plan_step = runs[sp["run_id"]]["plan"]["steps"][sp["step"]]
        assert sp["plan_step"] == sp["step"] and sp["kind"] == plan_step["kind"]
    new_samples = [s for run_id in sorted(runs) for s in store.samples(run_id)]
    assert [(s["run_id"], s["step"], s["x_m"], s["y_m"], s["z_m"]) for s in new_samples] == \
        old_samples
    assert build_report(runs[1], store.setpoints(1), store.samples(1))["summary"][
        "n_measured"] >= 1
    store.close()
    assert _counts(old_store) == before
    db = sqlite3.connect(old_store)
    assert db.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
    db.close()
    again = RunStore(old_store)            # a current store opens without upgrading
    assert again.upgraded_from is None and len(again.list_runs()) == 2
    again.close()


def test_a_failing_migration_leaves_the_release_store_as_it_was(old_store, monkeypatch):
    import br2lab.runs.store as store_module

    broken = dict(store_module.MIGRATIONS)
    broken[0] = broken[0] + "\nALTER TABLE nowhere ADD COLUMN x TEXT;\n"
    monkeypatch.setattr(store_module, "MIGRATIONS", broken)
    with pytest.raises(sqlite3.OperationalError, match="nowhere"):
        RunStore(old_store)
    db = sqlite3.connect(old_store)
    columns = {row[1] for row in db.execute("PRAGMA table_info(setpoints)")}
    assert db.execute("PRAGMA user_version").fetchone()[0] == 0 and "kind" not in columns
    db.close()


def test_a_store_from_a_newer_release_is_refused_untouched(tmp_path):
    path = tmp_path / "runs.sqlite3"
    RunStore(path).close()
    db = sqlite3.connect(path)
    db.execute(f"PRAGMA user_version = {SCHEMA_VERSION + 1}")
    db.close()
    with pytest.raises(StoreVersionError, match="newer"):
        RunStore(path)


def test_a_new_store_is_created_at_the_current_version(tmp_path):
    store = RunStore(tmp_path / "runs.sqlite3")
    assert store.upgraded_from is None
    store.close()
    db = sqlite3.connect(tmp_path / "runs.sqlite3")
    assert db.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
    db.close()


def test_the_release_stores_e_stopped_and_failed_runs_get_their_own_outcomes(old_store):
    """0.1.0 stored an e-stopped run as ``failed`` with reason ``e-stop: ...``; the shipped
    store has none, so one is added the way that release wrote it (with a failed run beside
    it, which must stay failed): migration 2 must make it ``estopped``."""
    db = sqlite3.connect(old_store)
    for label, reason in (("e-stopped", "e-stop: hand in the rig"),
                          ("lost", "BridgeLostError: bridge at tcp://myrio:5555 did not answer"),
                          ("said e-stop", "RuntimeError: e-stop: a reason that only mentions it")):
        db.execute("INSERT INTO runs (label, state, reason, load_g, policy, method, settle_s, "
                   "plan, meta, created_at, started_at, ended_at) SELECT ?, 'failed', ?, load_g, "
                   "policy, method, settle_s, plan, meta, created_at, started_at, ended_at FROM "
                   "runs WHERE id = 1", (label, reason))
    db.commit()
    db.close()
    store = RunStore(old_store)
    states = {r["label"]: (r["state"], r["reason"]) for r in store.list_runs()}
    store.close()
    assert states["e-stopped"] == ("estopped", "e-stop: hand in the rig")
    assert states["lost"][0] == "failed" and states["said e-stop"][0] == "failed"
    assert [s for s, _ in states.values()].count("aborted") == 1


def test_a_version_2_store_upgrades_its_e_stopped_runs(tmp_path):
    """The same from a store at version 2 (the step migration 2 alone makes): the version-3
    store with two runs stored as that version stored them."""
    path = tmp_path / "runs.sqlite3"
    shutil.copy(V3_STORE, path)
    stopped, aborted = 1, 2
    db = sqlite3.connect(path)
    db.execute("UPDATE runs SET state = 'failed', reason = 'e-stop: pedal' WHERE id = ?",
               (stopped,))
    db.execute("UPDATE runs SET state = 'failed', reason = 'aborted: by the operator' "
               "WHERE id = ?", (aborted,))
    db.execute("PRAGMA user_version = 2")
    db.commit()
    db.close()
    store = RunStore(path)
    assert store.upgraded_from == 2
    assert [store.get_run(i)["state"] for i in (stopped, aborted)] == ["estopped", "aborted"]
    store.close()


def _table(path: Path, table: str) -> list[dict]:
    db = sqlite3.connect(path)
    db.row_factory = sqlite3.Row
    try:
        return [dict(row) for row in db.execute(f"SELECT * FROM {table} ORDER BY id")]
    finally:
        db.close()


def _columns(path: Path, table: str) -> list[str]:
    db = sqlite3.connect(path)
    try:
        return [row[1] for row in db.execute(f"PRAGMA table_info({table})")]
    finally:
        db.close()


def test_a_version_3_store_upgrades_to_pressures_by_channel_losing_nothing(tmp_path):
    path = tmp_path / "runs.sqlite3"
    shutil.copy(V3_STORE, path)
    before = {t: _table(path, t) for t in ("runs", "setpoints", "samples", "events")}
    assert len(before["setpoints"]) > 50 and {r["kind"] for r in before["runs"]} >= {
        "open_loop", "feedback", "calibration"}
    store = RunStore(path)
    assert store.upgraded_from == 3
    new = [sp for run in sorted(r["id"] for r in before["runs"]) for sp in store.setpoints(run)]
    channels = ("bend", "rot1", "rot2")
    assert len(new) == len(before["setpoints"])
    for old, sp in zip(before["setpoints"], new):
        pressures = {c: old.pop(f"{c}_kpa") for c in channels}
        assert sp["pressures_kpa"] == pressures                 # exactly: == on floats
        assert list(sp["pressures_kpa"]) == list(channels)
        assert {c: sp[f"{c}_kpa"] for c in channels} == pressures   # the aliases
        assert {k: sp[k] for k in old if k != "applied"} == {k: v for k, v in old.items()
                                                            if k != "applied"}
        assert sp["applied"] == json.loads(old["applied"])
    csv_rows = store.export_csv(1).splitlines()
    assert csv_rows[0].startswith("run_id,step,waypoint,bend_kpa,rot1_kpa,rot2_kpa,t_wall")
    first = next(sp for sp in new if sp["run_id"] == 1)
    assert csv_rows[1].split(",")[3:6] == [repr(first["pressures_kpa"][c]) for c in channels]
    report = build_report(store.get_run(1), store.setpoints(1), store.samples(1))
    assert report["summary"]["n_measured"] == 4
    store.close()
    for table in ("runs", "samples", "events"):                 # untouched
        assert _table(path, table) == before[table]
    fresh = tmp_path / "fresh.sqlite3"
    RunStore(fresh).close()
    for table in ("runs", "setpoints", "samples", "events"):  # as a store made at version 4
        assert _columns(path, table) == _columns(fresh, table)


def test_a_failing_version_3_migration_leaves_the_store_at_version_3(tmp_path, monkeypatch):
    import br2lab.runs.store as store_module

    path = tmp_path / "runs.sqlite3"
    shutil.copy(V3_STORE, path)
    before = _table(path, "setpoints")

    def half_done(db):
        store_module._pressures_by_channel(db)       # the columns dropped, then a fault
        raise sqlite3.OperationalError("disk I/O error")

    monkeypatch.setattr(store_module, "MIGRATIONS", {**store_module.MIGRATIONS, 3: half_done})
    with pytest.raises(sqlite3.OperationalError, match="disk I/O"):
        RunStore(path)
    db = sqlite3.connect(path)
    assert db.execute("PRAGMA user_version").fetchone()[0] == 3
    db.close()
    assert _table(path, "setpoints") == before
