"""The e-stop and its latch in-process: no token, its own path, a clear that names the latch it
releases, the fault event stored before the run is woken."""

from __future__ import annotations

import asyncio
import concurrent.futures
import inspect
import json
import threading
import time

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from br2lab.service.schemas import PAPER_WAYPOINTS
from tests.service.svc import AUTH, FAST, clear, read_events, wait_state


def start_run(client, **body):
    body = {"waypoints": PAPER_WAYPOINTS, "load_g": 0, "method": "exact", "settle_s": FAST} | body
    reply = client.post("/runs", json=body, headers=AUTH)
    assert reply.status_code == 202, reply.text
    return reply.json()["id"]


def test_estop_needs_no_token_and_is_stored_with_the_callers_address(client):
    reply = client.post("/estop", json={"reason": "from a tab with no token"})
    assert reply.status_code == 200 and reply.json()["latched"] and reply.json()["vented"]
    fault = [e for e in client.app.state.lab.store.events() if e.kind == "fault"][-1]
    assert fault.data["reason"] == "from a tab with no token"
    assert fault.data["by"].startswith("testclient:")
    assert fault.data["estop_id"] == reply.json()["estop_id"]
    rig = client.get("/rig").json()
    assert rig["state"] == "FAULT" and rig["estop"] == "from a tab with no token"
    # releasing it is not for anyone: the token is needed
    assert client.post("/rig/clear", json={"latch": rig["latch"]}).status_code == 401
    assert client.get("/rig").json()["state"] == "FAULT"


def test_the_estop_route_never_waits_for_the_request_pool(client):
    """Async all the way: FastAPI runs a sync route or dependency in the shared thread pool,
    behind every other request; the e-stop's route and every dependency it has are async."""
    route = next(r for r in client.app.state.api_routes if r.path == "/estop")

    def calls(dependant):
        yield dependant.call
        for sub in dependant.dependencies:
            yield from calls(sub)
    for call in calls(route.dependant):
        target = call if inspect.isfunction(call) else getattr(call, "__call__", call)
        assert inspect.iscoroutinefunction(target), call


def test_estop_answers_while_every_request_thread_is_taken(client):
    """Fill the request pool with blocked requests: the e-stop still vents and replies."""
    import anyio.to_thread

    lab = client.app.state.lab
    release = threading.Event()
    held = []

    async def hold_the_pool():
        limiter = anyio.to_thread.current_default_thread_limiter()
        for _ in range(int(limiter.total_tokens)):
            held.append(asyncio.ensure_future(anyio.to_thread.run_sync(release.wait)))
        await asyncio.sleep(0.2)
        assert limiter.available_tokens == 0
    client.portal.call(hold_the_pool)
    try:
        done = {}
        t = threading.Thread(target=lambda: done.update(
            reply=client.post("/estop", json={"reason": "pool full"})))
        t.start()
        t.join(30)
        assert "reply" in done, "the e-stop waited for the request pool"
        assert done["reply"].status_code == 200 and done["reply"].json()["vented"]
        assert lab.regulator.status().state == "FAULT"
    finally:
        release.set()


def test_a_clear_releases_only_the_latch_it_names(client):
    client.post("/estop", json={"reason": "first"})
    seen = client.get("/rig").json()["latch"]
    client.post("/estop", json={"reason": "second, after the operator looked"})
    stale = client.post("/rig/clear", json={"latch": seen}, headers=AUTH)
    assert stale.status_code == 409
    assert "second, after the operator looked" in stale.json()["detail"]
    rig = client.get("/rig").json()
    assert rig["state"] == "FAULT" and rig["estop"] == "second, after the operator looked"
    assert client.post("/runs", json={"waypoints": PAPER_WAYPOINTS[:1], "load_g": 0,
                                      "method": "exact"},
                       headers=AUTH).status_code == 409
    assert client.post("/rig/clear", json={"latch": None}, headers=AUTH).status_code == 409
    assert clear(client)["state"] == "SAFE"
    assert client.get("/rig").json()["latch"] is None


def test_a_clear_racing_an_estop_never_releases_it(client):
    """Each trial: an operator's clear of the latch as it was, racing a new e-stop. Whatever
    the interleaving, the e-stop's 'latched: true' must hold: the service, the executor and the
    bridge all latched, and a new run refused."""
    lab = client.app.state.lab
    for trial in range(40):
        before = client.get("/rig").json()["latch"]
        replies = {}
        go = threading.Barrier(2)

        def estop():
            go.wait()
            replies["estop"] = client.post("/estop", json={"reason": f"race {trial}"})

        def clear_seen():
            go.wait()
            replies["clear"] = client.post("/rig/clear", json={"latch": before}, headers=AUTH)
        threads = [threading.Thread(target=estop), threading.Thread(target=clear_seen)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(30)
        assert replies["estop"].json()["latched"]
        assert replies["clear"].status_code in (200, 409), replies["clear"].text
        rig = client.get("/rig").json()
        assert rig["estop"] == f"race {trial}", (trial, rig)
        assert rig["state"] == "FAULT" and rig["executor"]["state"] == "faulted", (trial, rig)
        assert any(f["code"] == "ESTOP" for f in rig["faults"]), (trial, rig)
        assert lab.executor.state == "faulted"
        refused = client.post("/runs", json={"waypoints": PAPER_WAYPOINTS[:1], "load_g": 0,
                                             "method": "exact"}, headers=AUTH)
        assert refused.status_code == 409, (trial, refused.text)


def test_the_fault_event_is_stored_before_the_run_is_woken(client):
    lab = client.app.state.lab
    seen_at_wake = []
    original = lab.executor.estop

    def estop_spy(reason):
        seen_at_wake.append([e.data.get("reason") for e in lab.store.events()
                             if e.kind == "fault"])
        original(reason)
    lab.executor.estop = estop_spy
    run_id = start_run(client, settle_s=5.0)       # live until the e-stop, however slow we are
    wait_state(client, run_id, ("running",))
    assert client.post("/estop", json={"reason": "stored first"}).json()["vented"]
    assert seen_at_wake == [["stored first"]]
    run = wait_state(client, run_id, ("estopped",))
    assert "stored first" in run["reason"]
    kinds = [k for _, k, _ in read_events(client, run_id)]
    assert "fault" in kinds and kinds.index("fault") < len(kinds) - 2     # before the end
    exported = client.get(f"/runs/{run_id}/export").json()["events"]
    assert [e["data"]["reason"] for e in exported if e["kind"] == "fault"] == ["stored first"]


def test_an_estop_mid_run_leaves_the_executor_faulted_until_cleared(client):
    run_id = start_run(client, settle_s=5.0)       # live until stopped, however slow the machine
    wait_state(client, run_id, ("running",))
    client.post("/estop", json={"reason": "mid-run"})
    wait_state(client, run_id, ("estopped",))
    assert client.get("/rig").json()["executor"]["state"] == "faulted"
    assert clear(client)["executor"]["state"] == "idle"


def test_the_estop_reaches_the_bridge_while_a_request_holds_the_drivers_lock(tmp_path):
    """The executor's thread holds the driver's request lock for the whole of a set (a bridge
    slow to answer holds it up to the driver's timeout); the e-stop does not wait for it: over
    ZeroMQ it has a socket of its own."""
    from br2lab.rig.harness import BridgeProcess
    from tests.service.svc import make_client

    with BridgeProcess(zmq="tcp://127.0.0.1:*") as bridge:
        rig = tmp_path / "zmq.toml"
        rig.write_text(f'name = "zmq"\n[transport]\nkind = "zmq"\nendpoint = "{bridge.endpoint}"'
                       '\n[digitizer]\nkind = "none"\n')
        with make_client(tmp_path, rig_path=str(rig)) as client:
            lab = client.app.state.lab
            lab.regulator.arm()
            lab.regulator.set({"bend": 40.0, "rot1": 20.0, "rot2": 0.0})
            held, release = threading.Event(), threading.Event()

            def mid_set():
                with lab.regulator._lock:
                    held.set()
                    release.wait(30)
            holder = threading.Thread(target=mid_set)
            holder.start()
            held.wait(10)
            try:
                done = {}
                t = threading.Thread(target=lambda: done.update(
                    reply=client.post("/estop", json={"reason": "lock held"})))
                t.start()
                t.join(20)
                assert "reply" in done, "the e-stop waited for the driver's lock"
                assert done["reply"].json()["vented"] is True
            finally:
                release.set()
                holder.join(10)
            status = lab.regulator.status()
            assert status.state == "FAULT" and all(v == 0 for v in status.applied_kpa.values())


def test_the_estop_vents_from_the_request_itself_before_any_other_thread_runs(tmp_path):
    """Over ZeroMQ the route sends the bridge its e-stop on a socket of its own: with the
    e-stop's thread taken (as if an earlier e-stop were still waiting for a dead link), the
    bridge has vented and latched before that thread is free again."""
    from br2lab.rig.harness import BridgeProcess
    from tests.service.svc import make_client
    from tests.service.test_service_start import bridge_status

    with BridgeProcess(zmq="tcp://127.0.0.1:*") as bridge:
        rig = tmp_path / "zmq.toml"
        rig.write_text(f'name = "zmq"\n[transport]\nkind = "zmq"\nendpoint = "{bridge.endpoint}"'
                       '\n[digitizer]\nkind = "none"\n')
        with make_client(tmp_path, rig_path=str(rig)) as client:
            lab = client.app.state.lab
            lab.regulator.arm()
            lab.regulator.set({"bend": 40.0, "rot1": 20.0, "rot2": 0.0})
            release = threading.Event()
            lab._estop_thread.submit(release.wait, 30)
            done = {}
            t = threading.Thread(target=lambda: done.update(
                reply=client.post("/estop", json={"reason": "on the line"})))
            t.start()
            try:
                end = time.monotonic() + 20
                while not any(f["code"] == "ESTOP" for f in bridge_status(bridge.endpoint)
                              ["faults"]):
                    assert time.monotonic() < end, "the bridge never heard the e-stop"
                    time.sleep(0.01)
                status = bridge_status(bridge.endpoint)
                assert status["state"] == "FAULT" and not any(status["applied_kpa"].values())
                assert t.is_alive() and "reply" not in done     # the thread had not run it
            finally:
                release.set()
                t.join(30)
            assert done["reply"].json()["latched"]


class Gate:
    """Pause a real driver call at a chosen point: ``at`` is set when the call arrives, the
    call goes on once ``go`` is set (``after``: the call is made first, then it pauses)."""

    def __init__(self, obj, name: str, after: bool = False):
        self.at, self.go = threading.Event(), threading.Event()
        original = getattr(obj, name)

        def gated(*args, **kw):
            if after:
                out = original(*args, **kw)
                self.at.set()
                self.go.wait(30)
                return out
            self.at.set()
            self.go.wait(30)
            return original(*args, **kw)
        setattr(obj, name, gated)


def background(fn):
    out = {}
    t = threading.Thread(target=lambda: out.update(value=fn()), daemon=True)
    t.start()
    return t, out


def test_an_estop_blocks_new_runs_before_its_vent_has_even_been_sent(client):
    lab = client.app.state.lab
    vent = Gate(lab.regulator, "estop")
    t, out = background(lambda: client.post("/estop", json={"reason": "slow vent"}))
    assert vent.at.wait(10)
    try:
        refused = client.post("/runs", json={"waypoints": PAPER_WAYPOINTS[:1], "load_g": 0,
                                             "method": "exact"}, headers=AUTH)
        assert refused.status_code == 409 and "e-stop" in refused.json()["detail"]
    finally:
        vent.go.set()
        t.join(30)
    assert out["value"].json()["latched"] and client.get("/runs").json() == []


def test_a_clear_under_way_when_an_estop_comes_leaves_it_latched_throughout(client):
    """The clear has checked the latch and is clearing the bridge; the e-stop latches and
    vents meanwhile and is still confirming: at no moment may the rig look released."""
    lab = client.app.state.lab
    seen = client.get("/rig").json()["latch"]
    clearing = Gate(lab.regulator, "clear_fault")
    confirming = Gate(lab.regulator, "estop", after=True)
    tc, clear_out = background(lambda: client.post("/rig/clear", json={"latch": seen},
                                                   headers=AUTH))
    assert clearing.at.wait(10)
    te, estop_out = background(lambda: client.post("/estop", json={"reason": "mid-clear"}))
    assert confirming.at.wait(10)              # latched and vented, not yet confirmed
    clearing.go.set()
    tc.join(30)
    try:
        assert clear_out["value"].status_code == 200        # it cleared what it named
        rig = client.get("/rig").json()
        assert "its reason is being read" in rig["estop"] and rig["latch"], rig   # body unread
        refused = client.post("/runs", json={"waypoints": PAPER_WAYPOINTS[:1], "load_g": 0,
                                             "method": "exact"}, headers=AUTH)
        assert refused.status_code == 409, refused.text
    finally:
        confirming.go.set()
        te.join(30)
    assert estop_out["value"].json()["latched"]


def test_an_estop_whose_vent_a_clear_undid_latches_the_bridge_again(client):
    """The e-stop reached the bridge first, then the clear's bridge clear removed its ESTOP:
    the e-stop latches the bridge again before it answers 'latched'."""
    lab = client.app.state.lab
    seen = client.get("/rig").json()["latch"]
    clearing = Gate(lab.regulator, "clear_fault")
    tc, clear_out = background(lambda: client.post("/rig/clear", json={"latch": seen},
                                                   headers=AUTH))
    assert clearing.at.wait(10)
    vented = Gate(lab.regulator, "estop", after=True)
    te, estop_out = background(lambda: client.post("/estop", json={"reason": "undone"}))
    assert vented.at.wait(10)                  # the bridge has the e-stop ...
    vented.go.set()
    clearing.go.set()                          # ... and now the clear reaches it
    tc.join(30)
    te.join(30)
    assert estop_out["value"].json()["latched"]
    status = lab.regulator.status()
    assert status.state == "FAULT" and any(f.code == "ESTOP" for f in status.faults), status
    assert client.get("/rig").json()["estop"] == "undone"


def test_a_run_refused_by_the_vented_bridge_before_the_estop_is_recorded_ends_estopped(client):
    """The race that stored 2 of 20 e-stopped feedback runs ``failed`` ("BridgeError ...
    FAULTED: ESTOP"): the e-stop has vented the bridge and is not yet recorded when the run's
    next set is refused (or the run stops), and the run ends first. Played in that order on
    purpose: the e-stop is held just after its vent until the run has vented after the
    refusal and settled its outcome (or, told of the e-stop first, waits for its record)."""
    lab = client.app.state.lab
    run_id = start_run(client, settle_s=FAST)
    end = time.monotonic() + 60
    while client.get(f"/runs/{run_id}").json()["n_setpoints"] < 2:
        assert time.monotonic() < end, "the run did not get going"
        time.sleep(0.005)
    executor = lab.executor
    vented = Gate(lab.regulator, "estop", after=True)         # the e-stop: vented, unrecorded
    run_vented = Gate(lab.regulator, "vent", after=True)      # the run: after its refusal
    t, out = background(lambda: client.post("/estop", json={"reason": "in the race"}))
    try:
        assert vented.at.wait(30) and run_vented.at.wait(30)
        run_vented.go.set()
        while not (client.get(f"/runs/{run_id}").json()["state"] in ("failed", "estopped")
                   or executor.state == "estopping"):
            assert time.monotonic() < end, "the run neither ended nor waited for the e-stop"
            time.sleep(0.005)
    finally:
        vented.go.set()
        run_vented.go.set()
        t.join(30)
    assert out["value"].json()["vented"]
    run = wait_state(client, run_id, ("estopped", "failed"))
    assert run["state"] == "estopped", run
    assert run["reason"] == "e-stop: in the race"
    assert client.get("/rig").json()["executor"]["state"] == "faulted"


@settings(max_examples=60, deadline=None, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(body=st.one_of(st.binary(max_size=300), st.text(max_size=300).map(str.encode),
                      st.builds(lambda r: json.dumps({"reason": r}).encode(),
                                st.one_of(st.text(max_size=300), st.integers(), st.none()))),
       content_type=st.sampled_from(["application/json", "text/plain", "", "image/png",
                                     "application/x-www-form-urlencoded; charset=utf-8"]),
       query=st.dictionaries(st.sampled_from(["reason", "x"]), st.text(max_size=20), max_size=2))
def test_whatever_an_estop_is_sent_it_vents_and_keeps_a_clean_reason(client, body, content_type,
                                                                       query):
    import unicodedata

    headers = {"Content-Type": content_type} if content_type else {}
    reply = client.post("/estop", content=body, headers=headers, params=query)
    assert reply.status_code == 200, reply.text
    assert reply.json()["latched"] and reply.json()["vented"], reply.json()
    rig = client.get("/rig").json()
    assert rig["state"] == "FAULT" and rig["vented"], rig
    reason = rig["estop"]
    assert 0 < len(reason) <= 200
    assert not any(unicodedata.category(c) in ("Cc", "Cs", "Zl", "Zp") for c in reason), reason
    clear(client)


def test_an_estop_body_over_the_limit_vents_unread(client):
    """Declared or streamed, a body past the service's limit is not read, and not a 413: the
    e-stop vents and keeps in words why its reason was not read."""
    limit = client.app.state.settings.limits.max_body_bytes
    declared = client.post("/estop", content=b" " * (limit + 1),
                           headers={"Content-Type": "text/plain"})
    assert declared.status_code == 200 and declared.json()["vented"], declared.text
    assert client.get("/rig").json()["estop"].startswith(
        f"unreadable e-stop body: {limit + 1} bytes declared, more than the {limit}")
    clear(client)

    def pieces():
        for _ in range(20):
            yield b" " * (64 << 10)
    streamed = client.post("/estop", content=pieces(), headers={"Content-Type": "text/plain"})
    assert streamed.status_code == 200 and streamed.json()["vented"], streamed.text
    assert client.get("/rig").json()["estop"] == (
        f"unreadable e-stop body: more than the {limit} bytes a request may hold")


def test_a_clear_while_an_estop_is_between_its_vent_and_its_record_is_refused(client):
    lab = client.app.state.lab
    vented = Gate(lab.regulator, "estop", after=True)
    t, out = background(lambda: client.post("/estop", json={"reason": "under way"}))
    try:
        assert vented.at.wait(30)
        latch = client.get("/rig").json()["latch"]
        refused = client.post("/rig/clear", json={"latch": latch}, headers=AUTH)
        assert refused.status_code == 409 and "being made" in refused.json()["detail"]
    finally:
        vented.go.set()
        t.join(30)
    assert out["value"].json()["latched"] and client.get("/rig").json()["estop"] == "under way"
    assert clear(client)["state"] == "SAFE"


def test_a_reason_too_long_is_cut_and_noted_and_one_not_text_kept_in_words(client):
    reply = client.post("/estop", json={"reason": "x" * 201, "operator": "alice"}).json()
    assert reply["vented"] and "cut to 200" in reply["note"] and "operator" in reply["note"]
    assert client.get("/rig").json()["estop"] == "x" * 199 + "\u2026"
    clear(client)
    assert client.post("/estop", json={"reason": 3.5}).json()["vented"]
    assert client.get("/rig").json()["estop"] == (
        "unreadable e-stop body: reason is a number, not text: '3.5'")


def test_an_estop_whose_request_is_never_read_is_recorded_all_the_same(client, monkeypatch):
    """Begun at its head, an e-stop whose route never reads the body (the connection gone with
    the request still queued behind another) is recorded without its reason once
    ``ESTOP_READ_WAIT_S`` has passed: its latch can be cleared, never held for good."""
    from br2lab.service import estop

    monkeypatch.setattr(estop, "ESTOP_READ_WAIT_S", 0.5)
    lab = client.app.state.lab

    async def begun_only():
        return await asyncio.wait_for(estop.begin(lab, {"client": ("203.0.113.5", 4242)})
                                      .reply, 60)             # a ceiling, not a timing
    # on a thread of its own: a session's Playwright may keep an event loop running on this
    # one (under pytest-xdist this file can run after the browser tests), and asyncio.run refuses
    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        reply = pool.submit(asyncio.run, begun_only()).result()
    assert reply["latched"] and reply["vented"], reply
    rig = client.get("/rig").json()
    assert rig["estop"] == "unreadable e-stop body: its request was not read within 0.5 s", rig
    assert clear(client)["state"] != "FAULT"
