"""The SQLite run store: writes as they happen, crash durability, interrupted runs, export."""

from __future__ import annotations

import csv
import io
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from br2lab.runs.store import RunNotFound, RunStore


@pytest.fixture
def store(tmp_path):
    store = RunStore(tmp_path / "runs.sqlite3")
    yield store
    store.close()


def test_run_lifecycle_is_recorded_with_events_in_order(store):
    run = store.create_run(plan={"steps": []}, load_g=6.0, policy="improved", label="a")
    store.set_state(run, "running")
    sent = store.record_setpoint(run, step=0, waypoint=0, pressures_kpa={"bend": 10.0, "rot1": 6.9,
                                 "rot2": 0.0})
    assert store.setpoints(run)[0]["applied"] == {}            # sent, not yet confirmed
    store.confirm_setpoint(sent, {"bend": 10.0})
    assert store.setpoints(run)[0]["applied"] == {"bend": 10.0}
    store.record_sample(run, step=0, waypoint=0, tip_m=(0.01, -0.02, -0.3), source="sim")
    store.set_state(run, "done")
    info = store.get_run(run)
    assert info["state"] == "done" and info["n_setpoints"] == 1 and info["n_samples"] == 1
    assert info["started_at"] <= info["ended_at"]
    kinds = [e.kind for e in store.events(run)]
    assert kinds == ["state", "state", "setpoint", "sample", "state"]
    ids = [e.id for e in store.events(run)]
    assert ids == sorted(ids) and len(set(ids)) == len(ids)
    # resuming after an id returns only what followed it
    assert [e.kind for e in store.events(run, after_id=ids[2])] == ["sample", "state"]
    assert store.setpoints(run)[0]["applied"] == {"bend": 10.0}


def test_unknown_run_and_state_are_refused(store):
    with pytest.raises(RunNotFound):
        store.get_run(99)
    run = store.create_run(plan={}, load_g=0.0)
    with pytest.raises(ValueError, match="state"):
        store.set_state(run, "exploded")


def test_live_runs_are_marked_interrupted_on_reopen(tmp_path):
    path = tmp_path / "runs.sqlite3"
    first = RunStore(path)
    live = first.create_run(plan={}, load_g=0.0)
    first.set_state(live, "paused")
    finished = first.create_run(plan={}, load_g=0.0)
    first.set_state(finished, "done")
    never_started = first.create_run(plan={}, load_g=0.0)
    first.close()
    second = RunStore(path)
    assert second.interrupted_on_open == [live, never_started]
    assert second.get_run(live)["state"] == "interrupted"
    assert "not resumed" in second.get_run(live)["reason"]
    assert second.get_run(finished)["state"] == "done"
    second.close()


def test_a_killed_writer_loses_nothing_it_acknowledged(tmp_path):
    """A child process writes setpoints and prints each id once committed; we SIGKILL it."""
    path = tmp_path / "runs.sqlite3"
    child = subprocess.Popen([sys.executable, "-c", textwrap.dedent(f"""
        import sys
        from br2lab.runs.store import RunStore
        store = RunStore({str(path)!r})
        run = store.create_run(plan={{}}, load_g=0.0)
        store.set_state(run, "running")
        print("run", run, flush=True)
        step = 0
        while True:
            store.record_setpoint(run, step=step, waypoint=0,
                                  pressures_kpa={{"bend": 1.0, "rot1": 0.0, "rot2": 0.0}})
            print("ack", step, flush=True)
            step += 1
    """)], stdout=subprocess.PIPE, text=True)
    run = int(child.stdout.readline().split()[1])
    acknowledged = -1
    deadline = time.monotonic() + 30
    while acknowledged < 50 and time.monotonic() < deadline:
        acknowledged = int(child.stdout.readline().split()[1])
    os.kill(child.pid, signal.SIGKILL)
    child.wait()
    store = RunStore(path)
    steps = [row["step"] for row in store.setpoints(run)]
    assert steps[: acknowledged + 1] == list(range(acknowledged + 1))
    assert store.get_run(run)["state"] == "interrupted"
    store.close()


def test_exports_hold_every_setpoint_and_sample(store):
    run = store.create_run(plan={"waypoints": [[0, 0, -0.3]]}, load_g=0.0)
    store.set_state(run, "running")
    for step in range(3):
        store.record_setpoint(run, step=step, waypoint=0,
                              pressures_kpa={"bend": 3.45 * step, "rot1": 0.0, "rot2": 0.0})
    store.record_sample(run, step=2, waypoint=0, tip_m=(0.1, 0.0, -0.25), source="manual")
    document = store.export_json(run)
    assert [sp["step"] for sp in document["setpoints"]] == [0, 1, 2]
    assert document["samples"][0]["source"] == "manual"
    assert document["run"]["plan"] == {"waypoints": [[0, 0, -0.3]]}
    rows = list(csv.DictReader(io.StringIO(store.export_csv(run))))
    assert [float(r["bend_kpa"]) for r in rows] == [0.0, 3.45, 6.9]
    assert rows[2]["measured_x_m"] == "0.1" and rows[0]["measured_x_m"] == ""


def test_the_store_is_in_wal_mode(store):
    mode = store._db.execute("PRAGMA journal_mode").fetchone()[0]
    assert mode == "wal"


@pytest.mark.parametrize("synchronous, level", [("FULL", 2), ("NORMAL", 1)])
def test_the_synchronous_pragma_is_the_one_asked_for(tmp_path, synchronous, level):
    store = RunStore(tmp_path / "runs.sqlite3", synchronous=synchronous)
    try:
        assert store._db.execute("PRAGMA synchronous").fetchone()[0] == level
    finally:
        store.close()


def test_the_service_stores_runs_with_synchronous_full(tmp_path):
    """FULL (an fsync per write) is what survives a power cut; it is the service's default."""
    from br2lab.service.settings import Settings

    store = RunStore(Settings(data_dir=tmp_path).db_path(),
                     synchronous=Settings(data_dir=tmp_path).synchronous)
    try:
        assert store._db.execute("PRAGMA synchronous").fetchone()[0] == 2
    finally:
        store.close()


@pytest.mark.parametrize("state", ["pending", "running", "paused", "aborting"])
def test_every_unfinished_state_is_marked_interrupted_on_reopen(tmp_path, state):
    path = tmp_path / "runs.sqlite3"
    first = RunStore(path)
    run = first.create_run(plan={}, load_g=0.0)
    if state != "pending":
        first.set_state(run, state)
    first.close()
    second = RunStore(path)
    try:
        assert second.interrupted_on_open == [run]
        assert second.get_run(run)["state"] == "interrupted"
        assert [e.data for e in second.events(run)][-1]["state"] == "interrupted"
    finally:
        second.close()


HOLDER = """
import sys, time
from br2lab.runs.store import RunStore
store = RunStore(sys.argv[1])
run = store.create_run(plan={}, load_g=0.0)
store.set_state(run, "running")
print("holding", run, flush=True)
time.sleep(600)
"""


def test_a_second_process_cannot_take_the_data_folder_and_marks_nothing(tmp_path):
    from br2lab.runs.store import DataFolderBusy

    path = tmp_path / "runs.sqlite3"
    holder = subprocess.Popen([sys.executable, "-c", HOLDER, str(path)], stdout=subprocess.PIPE,
                              text=True)
    try:
        run = int(holder.stdout.readline().split()[1])
        with pytest.raises(DataFolderBusy, match=f"pid {holder.pid}"):
            RunStore(path)
        with pytest.raises(DataFolderBusy):
            RunStore(path)              # refused again: nothing of the first try was kept
    finally:
        holder.kill()
        holder.wait()
    store = RunStore(path)              # the kernel released the lock with the process
    try:
        assert store.interrupted_on_open == [run]
        # while the holder lived its run was never marked: only this open did it, once
        assert [e.data["state"] for e in store.events(run)].count("interrupted") == 1
    finally:
        store.close()
