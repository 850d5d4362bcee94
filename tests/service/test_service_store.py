"""The service and its run store's faults: a store that cannot be read refused at start (status
2, named, no traceback); damage found later, or one bad row, answered by name, never a 500 nor
a run started on it; a disk that fills mid-run (a real ``br2lab serve`` whose file-size limit
the test lowers: its writes fail with EFBIG), the run ending failed and vented, new runs
refused with the reason in GET /health until the store writes again, never two runs live, and
e-stop and clear working throughout. And rig faults at POST /runs, fast."""

from __future__ import annotations

import resource
import sqlite3
import subprocess
import sys
import time

import httpx
import pytest

from br2bridge import protocol as wire
from br2lab.service.process import ServiceProcess
from br2lab.service.schemas import PAPER_WAYPOINTS
from tests.runs.spoil import (
    a_directory,
    closed_store,
    damage_page,
    damaged_setpoints,
    random_damage,
    root_page,
    too_new,
    truncated,
    zeroed_header,
)
from tests.service.svc import AUTH, TOKEN, fast_rig, make_client, wait_state

RUN = {"waypoints": PAPER_WAYPOINTS, "load_g": 0, "method": "exact"}
LIVE = ("running", "paused", "aborting")


# -- at start --------------------------------------------------------------------------------

@pytest.mark.slow
@pytest.mark.parametrize("spoil, words", [
    (zeroed_header, "is damaged"), (truncated, "is damaged"), (random_damage, "is damaged"),
    (damaged_setpoints, "is damaged"),
    (too_new, "schema version 99, newer"), (a_directory, "is not a file")])
def test_serve_refuses_a_store_it_cannot_read_by_name(tmp_path, spoil, words):
    spoil(closed_store(tmp_path))
    env = {"BR2LAB_DATA_DIR": str(tmp_path), "BR2LAB_TOKEN": TOKEN, "PATH": "/usr/bin:/bin"}
    from br2lab.service.process import free_port
    done = subprocess.run([sys.executable, "-m", "br2lab.cli", "serve", "--port",
                           str(free_port())], env=env, capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 2, done.stderr[-2000:]
    assert "br2lab serve: error: the run store" in done.stderr and words in done.stderr
    assert "Traceback" not in done.stderr, done.stderr[-2000:]


# -- found later, in-process ------------------------------------------------------------------

def test_damage_found_after_start_is_named_and_no_run_starts_on_it(tmp_path):
    with make_client(tmp_path) as client:
        lab = client.app.state.lab
        for i in range(40):
            lab.store.create_run(plan={"steps": [], "i": i}, load_g=0.0, label=f"old {i}")
        assert lab.store.checkpoint()
        damage_page(lab.store.path, root_page(lab.store.path, "runs"))
        lab.store._db.execute("PRAGMA shrink_memory")
        listed = client.get("/runs")
        assert listed.status_code == 503 and "damaged" in listed.json()["detail"], listed.text
        refused = client.post("/runs", json=RUN, headers=AUTH)
        assert refused.status_code == 503 and "damaged" in refused.json()["detail"]
        health = client.get("/health").json()
        assert health["status"] == "degraded" and "malformed" in health["store"]["error"]
        assert client.post("/estop", json={"reason": "still"}).json()["vented"]
        assert str(tmp_path) not in listed.text + refused.text


def test_one_bad_row_is_named_for_its_run_and_the_list_still_answers(tmp_path):
    with make_client(tmp_path, rig_path=str(fast_rig(tmp_path, "fast"))) as client:
        store = client.app.state.lab.store
        for _ in range(3):
            run_id = client.post("/runs", json=RUN | {"settle_s": 0.0}, headers=AUTH).json()["id"]
            wait_state(client, run_id, "done")
        db = sqlite3.connect(store.path)
        db.execute("UPDATE runs SET controller = 'oops' WHERE id = 2")
        db.commit()
        db.close()
        listed = client.get("/runs")
        assert listed.status_code == 200, listed.text
        assert [r.get("damaged") is None for r in listed.json()] == [True, False, True]
        assert "controller is not JSON" in listed.json()[1]["damaged"]
        one = client.get("/runs/2")
        assert one.status_code == 200 and "controller" in one.json()["damaged"]
        report = client.get("/runs/2/report")
        assert report.status_code == 503 and "run 2 is damaged" in report.json()["detail"]
        assert client.get("/runs/3/report").status_code == 200


# -- rig faults at POST /runs, fast --------------------------------------------------------------

def test_a_fault_the_bridge_latched_by_itself_refuses_a_run_409_naming_it(tmp_path):
    """An ESTOP from another host on the bridge, and LINK_LOST from its watchdog: POST /runs is
    a 409 naming each, and no run is made (the slow start test covers a restart)."""
    with make_client(tmp_path, rig_path=str(fast_rig(tmp_path, "fast"))) as client:
        lab = client.app.state.lab
        reply = lab.regulator.server.request_json(wire.encode_json(wire.request(
            "estop", id="other-host", reason="from another host")))
        assert b'"ok":true' in reply
        refused = client.post("/runs", json=RUN, headers=AUTH)
        assert refused.status_code == 409 and "ESTOP" in refused.json()["detail"], refused.text
        assert client.get("/runs").json() == []
        latch = client.get("/rig").json()["latch"]
        assert client.post("/rig/clear", json={"latch": latch}, headers=AUTH).status_code == 200
        lab.regulator.arm()
        lab.regulator._stop_heartbeats()                     # the host falls silent
        end = time.monotonic() + 60
        while not any(f.code == "LINK_LOST" for f in lab.regulator.status().faults):
            assert time.monotonic() < end, "the watchdog never latched LINK_LOST"
            time.sleep(0.05)
        refused = client.post("/runs", json=RUN, headers=AUTH)
        assert refused.status_code == 409 and "LINK_LOST" in refused.json()["detail"]
        assert client.get("/runs").json() == []


# -- a disk that fills mid-run, a real service -----------------------------------------------------

def runs(url: str) -> list[dict]:
    reply = httpx.get(url + "/runs", timeout=30)
    assert reply.status_code == 200, reply.text
    return reply.json()


def wait_run(url: str, run_id: int, until, timeout_s: float = 120.0) -> dict:
    end = time.monotonic() + timeout_s
    while True:
        listed = runs(url)
        assert sum(r["state"] in LIVE for r in listed) <= 1, listed     # never two live
        run = next(r for r in listed if r["id"] == run_id)
        if until(run):
            return run
        assert time.monotonic() < end, run
        time.sleep(0.05)


@pytest.mark.slow
def test_a_disk_that_fills_mid_run_fails_the_run_refuses_new_ones_and_recovers(tmp_path):
    data = tmp_path / "data"
    rig = fast_rig(tmp_path, "fast", digitizer="none")
    with ServiceProcess(data, rig=rig, token=TOKEN) as server:
        url, pid = server.url, server.proc.pid
        first = httpx.post(url + "/runs", json=RUN | {"settle_s": 0.3}, headers=AUTH,
                           timeout=60).json()["id"]
        wait_run(url, first, lambda r: r["state"] == "running")
        end = time.monotonic() + 60
        while httpx.get(f"{url}/runs/{first}", timeout=30).json()["n_setpoints"] < 1:
            assert time.monotonic() < end
            time.sleep(0.05)
        db = sqlite3.connect(data / "runs.sqlite3", timeout=30)
        db.execute("PRAGMA wal_checkpoint(TRUNCATE)")          # any write now grows a file
        db.close()
        unlimited = resource.prlimit(pid, resource.RLIMIT_FSIZE)
        resource.prlimit(pid, resource.RLIMIT_FSIZE, (1, unlimited[1]))   # the disk is full
        try:
            run = wait_run(url, first, lambda r: r["state"] not in LIVE + ("pending",))
            assert run["state"] == "failed" and "run store could not write" in run["reason"]
            rig_now = httpx.get(url + "/rig", timeout=30).json()
            assert rig_now["vented"] and not rig_now["armed"], rig_now
            health = httpx.get(url + "/health", timeout=30).json()
            assert health["status"] == "degraded" and not health["store"]["writable"]
            assert health["store"]["error"] and health["store"]["kept_writes"] >= 1
            refused = httpx.post(url + "/runs", json=RUN, headers=AUTH, timeout=60)
            assert refused.status_code == 503 and "run store" in refused.json()["detail"]
            stop = httpx.post(url + "/estop", json={"reason": "on a full disk"}, timeout=30)
            assert stop.status_code == 200 and stop.json()["vented"]
            latch = httpx.get(url + "/rig", timeout=30).json()["latch"]
            cleared = httpx.post(url + "/rig/clear", json={"latch": latch}, headers=AUTH,
                                 timeout=30)
            assert cleared.status_code == 200, cleared.text
            assert httpx.get(url + "/rig", timeout=30).json()["latch"] is None
            assert [r["id"] for r in runs(url)] == [first]
        finally:
            resource.prlimit(pid, resource.RLIMIT_FSIZE, unlimited)   # space again
        health = httpx.get(url + "/health", timeout=30).json()
        assert health["status"] == "ok" and health["store"]["kept_writes"] == 0, health
        second = httpx.post(url + "/runs", json=RUN | {"settle_s": 0.0}, headers=AUTH,
                            timeout=60)
        assert second.status_code == 202, second.text
        wait_run(url, second.json()["id"], lambda r: r["state"] == "done")
    db = sqlite3.connect(data / "runs.sqlite3")
    state, reason = db.execute("SELECT state, reason FROM runs WHERE id = ?", (first,)).fetchone()
    events = [data for (data,) in db.execute("SELECT data FROM events WHERE run_id IS NULL")]
    db.close()
    assert state == "failed" and "run store could not write" in reason     # in the file itself
    assert any('"on a full disk"' in e and '"kept": true' in e for e in events)
    assert any('"cleared"' in e and '"kept": true' in e for e in events)


# -- the same in-process: quick ----------------------------------------------------------------

def test_in_process_a_full_disk_fails_the_run_and_refuses_the_next_until_it_writes(tmp_path):
    from tests.runs.test_store_faults import file_size_limit

    with make_client(tmp_path, rig_path=str(fast_rig(tmp_path, "fast", digitizer="none"))) \
            as client:
        lab = client.app.state.lab
        first = client.post("/runs", json=RUN | {"settle_s": 0.2}, headers=AUTH).json()["id"]
        end = time.monotonic() + 60
        while client.get(f"/runs/{first}").json()["n_setpoints"] < 1:
            assert time.monotonic() < end
            time.sleep(0.01)
        assert lab.store.checkpoint()
        with file_size_limit(1):
            run = wait_state(client, first, ("failed", "done", "estopped"))
            assert run["state"] == "failed" and "could not write" in run["reason"], run
            assert not lab.executor.busy and lab.regulator.status().state != "ARMED"
            refused = client.post("/runs", json=RUN, headers=AUTH)
            assert refused.status_code == 503 and "run store" in refused.json()["detail"]
            assert client.get("/health").json()["status"] == "degraded"
            assert [r["state"] for r in client.get("/runs").json()] == ["failed"]
        second = client.post("/runs", json=RUN | {"settle_s": 0.0}, headers=AUTH)
        assert second.status_code == 202, second.text        # the kept outcome written first
        assert client.get("/health").json()["status"] == "ok"
        assert wait_state(client, second.json()["id"], ("done", "failed"))["state"] == "done"
        assert lab.store.kept == 0


def test_no_run_starts_without_room_for_its_outcome(tmp_path):
    """The reserve gone and no room to make it again (a file-size limit of 256 KiB, under its
    1 MiB): POST /runs is a 503 saying so; with room, the reserve is made and the run starts."""
    from br2lab.runs.store import RESERVE_FILE
    from tests.runs.test_store_faults import file_size_limit

    with make_client(tmp_path, rig_path=str(fast_rig(tmp_path, "fast", digitizer="none"))) \
            as client:
        (tmp_path / RESERVE_FILE).unlink()
        with file_size_limit(256 << 10):
            refused = client.post("/runs", json=RUN, headers=AUTH)
            assert refused.status_code == 503, refused.text
            assert "no room for the store's reserve" in refused.json()["detail"]
            assert client.get("/health").json()["status"] == "degraded"
        started = client.post("/runs", json=RUN | {"settle_s": 0.0}, headers=AUTH)
        assert started.status_code == 202 and (tmp_path / RESERVE_FILE).exists()


def test_a_run_the_store_holds_live_refuses_another(tmp_path):
    """Whatever put it there, a run the store says is live means no second one starts."""
    with make_client(tmp_path) as client:
        store = client.app.state.lab.store
        ghost = store.create_run(plan={}, load_g=0.0, label="ghost")
        store.set_state(ghost, "running")
        refused = client.post("/runs", json=RUN, headers=AUTH)
        assert refused.status_code == 409 and f"run {ghost} is live" in refused.json()["detail"]
        assert [r["id"] for r in client.get("/runs").json()] == [ghost]


@pytest.mark.slow
def test_reads_in_a_reading_worker_show_the_outcome_the_store_keeps(tmp_path):
    """A worker reads the file, which lacks a kept outcome until the disk has room: GET
    /runs/{id}, exports and reports of that run are made on the service's own store then."""
    import json

    from br2lab.runs.store import StoreWriteError
    from br2lab.service.reading import Reading
    from tests.runs.spoil import a_store
    from tests.runs.test_store_faults import file_size_limit

    store = a_store(tmp_path, runs=1)
    store.set_state(1, "running")
    reading = Reading(store, workers=1)
    try:
        assert json.loads(reading.run_json(1))["state"] == "running"
        assert store.checkpoint()    # the WAL empty: writes grow it
        with file_size_limit(1):
            with pytest.raises(StoreWriteError):
                store.set_state(1, "failed", "the disk is full")
            assert store.keeps_outcome(1)
            assert json.loads(reading.run_json(1))["state"] == "failed"
            assert json.loads(reading.export_json(1))["run"]["state"] == "failed"
        store.recover()
        assert not store.keeps_outcome(1)
        assert json.loads(reading.run_json(1))["state"] == "failed"   # from the file now
    finally:
        reading.close()
        store.close()
