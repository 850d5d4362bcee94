"""The session queue over REST on the simulated rig: items of every kind run one after the
other, a prompt waits for the operator, a failure stops the queue or is gone past, an e-stop
stops it whatever it was told, reorder and remove, bad items refused naming the field, and the
items kept over a restart with nothing started by itself."""

from __future__ import annotations

import time

import pytest

from br2lab.service.queue import MAX_PENDING
from br2lab.service.schemas import PAPER_WAYPOINTS
from tests.service.svc import AUTH, CEILING_S, FAST, clear, fast_rig, make_client

RUN = {"kind": "run", "label": "0 g", "meta": {"load": 0, "operator": "ab"},
       "request": {"waypoints": PAPER_WAYPOINTS[:2], "load_g": 0, "method": "exact",
                   "settle_s": FAST}}


@pytest.fixture
def client(tmp_path):
    with make_client(tmp_path, rig_path=str(fast_rig(tmp_path, "queue-rig"))) as c:
        yield c


def add(client, item) -> dict:
    reply = client.post("/queue", json=item, headers=AUTH)
    assert reply.status_code == 201, reply.text
    return reply.json()


def wait_queue(client, check, timeout_s: float = CEILING_S) -> dict:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        status = client.get("/queue").json()
        if check(status):
            return status
        time.sleep(0.05)
    raise AssertionError(f"queue never got there: {status}")


def test_a_session_of_runs_sessions_and_a_prompt_runs_in_order(client):
    first = add(client, RUN)
    prompt = add(client, {"kind": "prompt", "text": "hang 6 g on the tip, then continue"})
    second = add(client, {**RUN, "label": "6 g", "request": {**RUN["request"], "load_g": 6}})
    estimate = add(client, {"kind": "load_estimate", "label": "how heavy",
                            "request": {"points": 6, "settle_s": FAST}})
    assert [i["id"] for i in client.get("/queue").json()["pending"]] == \
        [first["id"], prompt["id"], second["id"], estimate["id"]]
    assert client.post("/queue/continue", headers=AUTH).status_code == 409   # nothing waits
    assert client.post("/queue/start", json={}, headers=AUTH).status_code == 200
    waiting = wait_queue(client, lambda s: s["state"] == "waiting")
    assert waiting["current"]["id"] == prompt["id"]
    assert waiting["current"]["request"]["text"].startswith("hang 6 g")
    assert [i["id"] for i in waiting["history"]] == [first["id"]]
    assert len(client.get("/runs").json()) == 1           # nothing started past the prompt
    time.sleep(0.5)
    assert client.get("/queue").json()["state"] == "waiting"
    assert client.post("/queue/continue", headers=AUTH).status_code == 200
    done = wait_queue(client, lambda s: s["state"] == "stopped")
    assert done["reason"].startswith("done") and not done["pending"]
    history = {i["id"]: i for i in done["history"]}
    assert [history[i]["state"] for i in (first["id"], prompt["id"], second["id"],
                                          estimate["id"])] == ["done"] * 4
    runs = {r["id"]: r for r in client.get("/runs?limit=10").json()}
    assert len(runs) == 3
    assert runs[history[first["id"]]["run_id"]]["label"] == "0 g"
    assert runs[history[second["id"]]["run_id"]]["load_g"] == 6
    assert runs[history[estimate["id"]]["run_id"]]["kind"] == "load_estimate"
    assert history[first["id"]]["meta"] == {"load": 0, "operator": "ab"}


def test_a_failed_item_stops_the_queue_unless_told_to_go_on(client):
    bad = {**RUN, "request": {**RUN["request"], "model": "no-such-model"}}
    failing = add(client, bad)
    after = add(client, RUN)
    client.post("/queue/start", headers=AUTH)
    stopped = wait_queue(client, lambda s: s["state"] == "stopped")
    assert f"item {failing['id']} failed" in stopped["reason"]
    assert stopped["history"][0]["state"] == "failed"
    assert "no-such-model" in stopped["history"][0]["reason"]
    assert [i["id"] for i in stopped["pending"]] == [after["id"]]   # never started
    again = add(client, bad)
    client.post(f"/queue/items/{again['id']}/move", json={"position": 0}, headers=AUTH)
    client.post("/queue/start", json={"ignore_failures": True}, headers=AUTH)
    done = wait_queue(client, lambda s: s["state"] == "stopped" and not s["pending"])
    states = {i["id"]: i["state"] for i in done["history"]}
    assert states[again["id"]] == "failed" and states[after["id"]] == "done"


def test_an_estop_stops_the_queue_whatever_it_was_told(client):
    long_run = {**RUN, "request": {**RUN["request"], "waypoints": PAPER_WAYPOINTS * 10,
                                   "settle_s": 0.2}}
    item = add(client, long_run)
    later = add(client, RUN)
    client.post("/queue/start", json={"ignore_failures": True}, headers=AUTH)
    running = wait_queue(client, lambda s: s["current"] and s["current"]["run_id"])
    assert running["current"]["id"] == item["id"]
    assert client.post("/estop", json={"reason": "hand in the way"}).status_code == 200
    stopped = wait_queue(client, lambda s: s["state"] == "stopped" and s["current"] is None)
    assert "e-stop" in stopped["reason"]
    assert stopped["history"][0]["id"] == item["id"]
    assert "estopped" in stopped["history"][0]["reason"]
    assert [i["id"] for i in stopped["pending"]] == [later["id"]]
    refused = client.post("/queue/start", headers=AUTH)
    assert refused.status_code == 409 and "e-stop is latched" in refused.json()["detail"]
    clear(client)
    client.post("/queue/start", headers=AUTH)
    wait_queue(client, lambda s: s["state"] == "stopped" and not s["pending"])


def test_a_prompt_waiting_when_the_estop_comes_stops_the_queue(client):
    add(client, {"kind": "prompt", "text": "check the supply"})
    follow = add(client, RUN)
    client.post("/queue/start", headers=AUTH)
    wait_queue(client, lambda s: s["state"] == "waiting")
    client.post("/estop", json={"reason": "leak"})
    stopped = wait_queue(client, lambda s: s["state"] == "stopped")
    assert "e-stop" in stopped["reason"] and stopped["pending"][-1]["id"] == follow["id"]
    assert len(client.get("/runs").json()) == 0


def test_reorder_and_remove_pending_items_only(client):
    a, b, c = (add(client, {**RUN, "label": x}) for x in "abc")
    moved = client.post(f"/queue/items/{c['id']}/move", json={"position": 0}, headers=AUTH)
    assert [i["label"] for i in moved.json()] == ["c", "a", "b"]
    assert client.delete(f"/queue/items/{a['id']}", headers=AUTH).status_code == 204
    assert [i["label"] for i in client.get("/queue").json()["pending"]] == ["c", "b"]
    assert client.delete(f"/queue/items/{a['id']}", headers=AUTH).status_code == 404
    assert client.post(f"/queue/items/{b['id']}/move", json={"position": 99},
                       headers=AUTH).json()[-1]["id"] == b["id"]
    client.post("/queue/start", headers=AUTH)
    done = wait_queue(client, lambda s: s["state"] == "stopped" and not s["pending"])
    assert [i["label"] for i in reversed(done["history"])] == ["c", "b"]
    ended = done["history"][0]["id"]
    assert client.delete(f"/queue/items/{ended}", headers=AUTH).status_code == 409
    assert client.post(f"/queue/items/{ended}/move", json={"position": 0},
                       headers=AUTH).status_code == 409


@pytest.mark.parametrize("item, loc", [
    ({"kind": "nap"}, ["body"]),
    ({"kind": "run", "request": {"waypoints": PAPER_WAYPOINTS}}, ["body", "request", "load_g"]),
    ({"kind": "run", "request": {"waypoints": [[0, 0]], "load_g": 0}},
     ["body", "run", "request", "waypoints", 0]),
    ({"kind": "calibration", "request": {"load_g": -1}},
     ["body", "calibration", "request", "load_g"]),
    ({"kind": "prompt", "text": ""}, ["body", "prompt", "text"]),
    ({"kind": "prompt", "text": "x", "meta": {"1bad": 1}}, ["body", "prompt", "meta"]),
    ({"kind": "prompt", "text": "x", "meta": {f"k{i}": i for i in range(33)}},
     ["body", "prompt", "meta"]),
    ({"kind": "prompt", "text": "x", "bogus": 1}, ["body", "prompt", "bogus"]),
])
def test_a_bad_item_is_refused_naming_the_field(client, item, loc):
    reply = client.post("/queue", json=item, headers=AUTH)
    assert reply.status_code == 422, reply.text
    assert reply.json()["detail"][0]["loc"][:len(loc)] == loc, reply.json()
    assert client.get("/queue").json()["pending"] == []


def test_the_queue_needs_the_token_and_has_a_limit(client, monkeypatch):
    assert client.post("/queue", json=RUN).status_code == 401
    for path in ("/queue/start", "/queue/stop", "/queue/continue"):
        assert client.post(path).status_code == 401
    monkeypatch.setattr("br2lab.service.queue.MAX_PENDING", 3)
    for _ in range(3):
        add(client, RUN)
    full = client.post("/queue", json=RUN, headers=AUTH)
    assert full.status_code == 409 and "3 pending items" in full.json()["detail"]
    assert MAX_PENDING >= 100


def test_items_survive_a_restart_and_nothing_starts_by_itself(tmp_path):
    rig = str(fast_rig(tmp_path, "queue-rig"))
    long_run = {**RUN, "request": {**RUN["request"], "waypoints": PAPER_WAYPOINTS * 10,
                                   "settle_s": 0.2}}
    with make_client(tmp_path, rig_path=rig) as client:
        under_way = add(client, long_run)
        kept = add(client, {**RUN, "label": "kept"})
        client.post("/queue/start", headers=AUTH)
        wait_queue(client, lambda s: s["current"] and s["current"]["run_id"])
    with make_client(tmp_path, rig_path=rig) as client:
        status = client.get("/queue").json()
        assert status["state"] == "stopped" and status["current"] is None
        assert [i["id"] for i in status["pending"]] == [kept["id"]]
        assert status["history"][0]["id"] == under_way["id"]
        assert status["history"][0]["state"] == "failed"
        time.sleep(0.5)
        assert client.get("/queue").json()["pending"][0]["state"] == "pending"
        assert len(client.get("/runs").json()) == 1


def test_the_cli_and_the_client_run_a_queued_session_on_a_real_service(tmp_path):
    """``br2lab queue add/start/continue/list`` against ``br2lab serve``, as a lab's shell
    script would, and the client reading what they did."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    from br2lab.client import Client
    from br2lab.service.process import ServiceProcess
    from tests.service.svc import TOKEN

    items = tmp_path / "session.json"
    items.write_text(json.dumps([RUN, {"kind": "calibration", "label": "cal",
                                       "request": {"load_g": 0, "points": 8,
                                                   "settle_s": FAST}}]))
    server = ServiceProcess(tmp_path / "data", rig=fast_rig(tmp_path, "queue-cli"), token=TOKEN)
    cli = [str(Path(sys.executable).with_name("br2lab")), "queue"]
    service = ["--url", server.url, "--token", TOKEN]

    def queue(*args) -> subprocess.CompletedProcess:
        return subprocess.run([*cli, *args, *service], capture_output=True, text=True,
                              timeout=120)

    try:
        added = queue("add", str(items))
        assert added.returncode == 0 and added.stdout.count("added") == 2, added.stderr
        assert queue("add", "--prompt", "hang 6 g on the tip").returncode == 0
        bad = queue("move", "99", "0")
        assert bad.returncode == 2 and "no queue item 99" in bad.stderr
        assert queue("start").returncode == 0
        with Client(server.url, token=TOKEN) as lab:
            end = time.monotonic() + CEILING_S
            while lab.queue()["state"] != "waiting" and time.monotonic() < end:
                time.sleep(0.1)
            assert lab.queue()["current"]["kind"] == "prompt"
            assert queue("continue").returncode == 0
            while lab.queue()["pending"] or lab.queue()["state"] != "stopped":
                assert time.monotonic() < end, lab.queue()
                time.sleep(0.1)
            listed = queue("list")
            assert "queue stopped: done" in listed.stdout
            assert listed.stdout.count(" done ") == 3 and "hang 6 g" in listed.stdout
            kinds = sorted(r["kind"] for r in lab.runs())
            assert kinds == ["calibration", "open_loop"]
    finally:
        server.stop()


def test_a_queued_plan_is_listed_without_its_steps_and_a_long_one_is_refused(client):
    plan = client.post("/plan", json={"waypoints": PAPER_WAYPOINTS, "load_g": 0,
                                      "method": "exact"}).json()
    item = add(client, {"kind": "run", "request": {"plan": plan, "settle_s": FAST}})
    listed = client.get("/queue").json()["pending"][0]
    assert listed["id"] == item["id"] and "steps" not in listed["request"]["plan"]
    assert listed["request"]["plan"]["waypoints"] == plan["waypoints"]
    long_plan = client.post("/plan", json={"waypoints": PAPER_WAYPOINTS * 30, "load_g": 0,
                                           "method": "exact"}).json()
    refused = client.post("/queue", json={"kind": "run", "request": {"plan": long_plan}},
                          headers=AUTH)
    assert refused.status_code == 422 and refused.json()["detail"][0]["loc"] == \
        ["body", "request"] and "queue the waypoints" in refused.json()["detail"][0]["msg"]
    client.post("/queue/start", headers=AUTH)
    done = wait_queue(client, lambda s: s["state"] == "stopped" and not s["pending"])
    assert done["history"][0]["state"] == "done", done["history"][0]["reason"]
    run = client.get(f"/runs/{done['history'][0]['run_id']}").json()
    assert run["state"] == "done" and run["n_setpoints"] == len(plan["steps"])
