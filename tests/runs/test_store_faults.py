"""The run store's own faults, on real SQLite files: a damaged or too-new store refused at open
by name; damage a read finds later refusing every write; one row of bad JSON reported for its
run, not for the list; and writes that fail for real (``write(2)`` refused with ``EFBIG`` by a
file-size limit, SIGXFSZ ignored), the outcome of a run and the e-stop's and clear's events
kept until the store writes again, then written first."""

from __future__ import annotations

import contextlib
import errno
import os
import resource
import signal
import sqlite3
import subprocess

import pytest

from br2lab.runs.store import (
    RESERVE_FILE,
    SCHEMA_VERSION,
    RunStore,
    StoreDamaged,
    StoreVersionError,
    StoreWriteError,
)
from tests.runs.spoil import (
    a_directory,
    a_store,
    closed_store,
    damage_page,
    damaged_setpoints,
    random_damage,
    root_page,
    too_new,
    truncated,
    zeroed_header,
)


@contextlib.contextmanager
def file_size_limit(nbytes: int):
    """RLIMIT_FSIZE of this process: a write that would make any file longer than ``nbytes``
    fails with EFBIG (SIGXFSZ ignored, as ``br2lab serve`` ignores it)."""
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    previous = signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (nbytes, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
        signal.signal(signal.SIGXFSZ, previous)


@pytest.mark.parametrize("spoil, error, words", [
    (zeroed_header, StoreDamaged, "is damaged"),
    (truncated, StoreDamaged, "is damaged"),
    (random_damage, StoreDamaged, "is damaged"),
    (damaged_setpoints, StoreDamaged, "is damaged"),
    (too_new, StoreVersionError, "schema version 99, newer"),
    (a_directory, StoreDamaged, "is not a file"),
])
def test_a_store_that_cannot_be_read_is_refused_at_open_by_name(tmp_path, spoil, error, words):
    path = closed_store(tmp_path)
    spoil(path)
    with pytest.raises(error, match=words):
        RunStore(path)
    RunStore(tmp_path / "other" / "runs.sqlite3").close()    # the folder lock was let go


def test_damage_a_read_finds_later_refuses_every_write(tmp_path):
    store = a_store(tmp_path, runs=40)
    assert store.checkpoint()      # every page in the file
    damage_page(store.path, root_page(store.path, "runs"))
    store._db.execute("PRAGMA shrink_memory")                 # not from the page cache
    with pytest.raises(StoreDamaged, match="damaged"):
        store.list_runs()
    assert store.damage and store.status()["writable"] is False
    with pytest.raises(StoreDamaged):
        store.create_run(plan={}, load_g=0.0)
    with pytest.raises(StoreDamaged):
        store.recover()
    store.close()


def test_one_row_of_bad_json_is_reported_for_its_run_not_for_the_list(tmp_path):
    store = a_store(tmp_path)
    db = sqlite3.connect(store.path)
    db.execute("UPDATE runs SET meta = '{not json', plan = '[' WHERE id = 2")
    db.commit()
    db.close()
    runs = store.list_runs()
    assert [r["id"] for r in runs] == [3, 2, 1]
    assert [r.get("damaged") is not None for r in runs] == [False, True, False]
    assert "meta" in runs[1]["damaged"] and runs[1]["meta"] == {}
    assert "plan" in store.get_run(2)["damaged"]
    with pytest.raises(StoreDamaged, match="run 2 is damaged in the store: its meta"):
        store.get_whole_run(2)
    assert store.get_whole_run(3)["plan"]["i"] == 2
    store.create_run(plan={}, load_g=0.0)                      # the store itself is sound
    store.close()


# -- writes that fail for real -------------------------------------------------------------------

def test_an_outcome_that_cannot_be_written_is_kept_shown_and_written_first(tmp_path):
    store = a_store(tmp_path, runs=1)
    store.set_state(1, "running")
    sp = store.record_setpoint(1, step=0, waypoint=0, pressures_kpa={"bend": 10.0, "rot1": 0.0,
                               "rot2": 0.0})
    assert store.checkpoint()      # the WAL empty: any write grows it
    assert (tmp_path / RESERVE_FILE).stat().st_size > 0
    with file_size_limit(1):
        with pytest.raises(StoreWriteError, match="could not write"):
            store.confirm_setpoint(sp, {"seq": 1})
        assert not (tmp_path / RESERVE_FILE).exists()         # room made at the first failure
        with pytest.raises(StoreWriteError):
            store.set_state(1, "failed", "StoreWriteError: the disk is full")
        assert store.record_event(None, "fault", {"fault": "estop"}, keep=True) is None
        with pytest.raises(StoreWriteError):
            store.record_event(None, "info", {"not": "kept"})
        with pytest.raises(StoreWriteError):
            store.create_run(plan={}, load_g=0.0)
        run = store.get_run(1)                                # shown as it will be stored
        assert run["state"] == "failed" and run["reason"] == "StoreWriteError: the disk is full"
        assert store.live_runs() == [] and store.kept == 2
        status = store.status()                               # tries again, in vain
        assert status["writable"] is False and "EFBIG" not in status["error"]
        assert status["error"] and status["kept_writes"] == 2
        with pytest.raises(StoreWriteError):
            store.recover()
    store.recover()                                            # room again
    assert store.kept == 0 and store.write_error is None
    assert (tmp_path / RESERVE_FILE).exists()
    db = sqlite3.connect(store.path)
    assert db.execute("SELECT state, reason FROM runs").fetchall() == [
        ("failed", "StoreWriteError: the disk is full")]
    kinds = [(kind, data) for kind, data in db.execute("SELECT kind, data FROM events ORDER BY id")]
    db.close()
    assert [k for k, _ in kinds][-3:] == ["state", "fault", "info"]   # kept ones first, in order
    assert '"kept": true' in kinds[-3][1] and '"not"' not in "".join(d for _, d in kinds)
    store.close()


def test_a_store_that_cannot_be_opened_to_write_is_refused_by_name(tmp_path):
    """Its WAL index cannot even be made: ``br2lab serve`` exits naming it (status 2)."""
    path = closed_store(tmp_path, runs=2)
    (tmp_path / RESERVE_FILE).unlink()
    with file_size_limit(1):
        with pytest.raises(StoreWriteError, match="cannot be opened to write .*free space"):
            RunStore(path)
    RunStore(path).close()                                    # the lock was let go


def test_the_schema_version_is_what_this_release_writes(tmp_path):
    store = a_store(tmp_path, runs=0)
    assert store._db.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
    store.close()


# -- a disk that really fills (ENOSPC): the reserve -----------------------------------------------

@pytest.fixture
def small_disk(tmp_path):
    """A 3 MiB tmpfs. Mounting one needs root (CI runs as root); elsewhere these skip, and the
    file-size limit above exercises the same failing writes."""
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    disk = tmp_path / "disk"
    disk.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=3m", "tmpfs", str(disk)],
                             capture_output=True, text=True)
    if mounted.returncode:
        pytest.skip(f"no tmpfs here: {mounted.stderr.strip()}")
    yield disk
    subprocess.run(["umount", "-l", str(disk)], check=False)


def fill(disk) -> None:
    """Write a filler file until not one byte more fits."""
    fd = os.open(disk / "filler", os.O_WRONLY | os.O_CREAT | os.O_APPEND)
    size = 1 << 20
    try:
        while size:
            try:
                os.write(fd, bytes(size))
            except OSError as exc:
                assert exc.errno == errno.ENOSPC, exc
                size //= 2
    finally:
        os.close(fd)


def test_on_a_full_disk_the_reserve_takes_the_runs_outcome_into_the_store(small_disk):
    store = RunStore(small_disk / "runs.sqlite3")
    run_id = store.create_run(plan={"steps": []}, load_g=0.0)
    store.set_state(run_id, "running")
    assert (small_disk / RESERVE_FILE).exists() and store.no_room is None
    fill(small_disk)
    with pytest.raises(StoreWriteError, match="database or disk is full"):
        store.record_setpoint(run_id, step=0, waypoint=0, pressures_kpa={"bend": 1.0, "rot1": 0.0,
                              "rot2": 0.0})
    assert not (small_disk / RESERVE_FILE).exists()
    store.set_state(run_id, "failed", "StoreWriteError: database or disk is full")
    assert store.kept == 0                                    # in the store itself, now
    db = sqlite3.connect(store.path)
    assert db.execute("SELECT state FROM runs").fetchone()[0] == "failed"
    db.close()
    fill(small_disk)                                          # what the reserve left, taken
    with pytest.raises(StoreWriteError, match="no room for the store's reserve"):
        store.recover()                                      # no new run without its room
    (small_disk / "filler").unlink()
    store.recover()
    assert (small_disk / RESERVE_FILE).exists() and store.status()["writable"]
    store.close()


def test_a_store_opened_on_a_full_disk_marks_its_live_runs_with_the_reserves_room(small_disk):
    store = RunStore(small_disk / "runs.sqlite3")
    store.set_state(store.create_run(plan={}, load_g=0.0), "running")
    store.close()
    fill(small_disk)
    store = RunStore(small_disk / "runs.sqlite3")
    assert store.interrupted_on_open == [1] and store.kept == 0
    assert store.no_room and not store.status()["writable"]
    store.close()
    db = sqlite3.connect(small_disk / "runs.sqlite3")
    assert db.execute("SELECT state FROM runs").fetchone()[0] == "interrupted"
    db.close()
