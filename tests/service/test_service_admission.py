"""``guard.Admission`` around a real ASGI app whose requests block until released: bounded work
per kind of request and in all (503 with Retry-After past each bound), the e-stop admitted
whatever is in flight, and the body limit."""

from __future__ import annotations

import asyncio
import concurrent.futures
import time

import httpx
import pytest

from br2lab.service.guard import Admission
from br2lab.service.settings import Limits


class Blocking:
    """An ASGI app that answers each request once ``release`` is set (the e-stop at once)."""

    def __init__(self):
        self.release = asyncio.Event()
        self.entered = 0

    async def __call__(self, scope, receive, send):
        self.entered += 1
        body = b""
        while True:
            message = await receive()
            body += message.get("body", b"")
            if not message.get("more_body"):
                break
        if scope["path"] != "/estop":
            await self.release.wait()
        await send({"type": "http.response.start", "status": 200, "headers": []})
        await send({"type": "http.response.body", "body": b"%d" % len(body)})


def run(coro):
    """The coroutine on a thread of its own: a session's Playwright keeps an event loop marked
    running on the main thread (under pytest-xdist this file may follow the browser tests), and
    asyncio.run refuses to start beside it."""
    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        return pool.submit(asyncio.run, asyncio.wait_for(coro, 60)).result()


def guarded(**limits):
    inner = Blocking()
    app = Admission(inner, Limits(max_connections=1000, **limits))
    client = httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://t")
    return inner, app, client


async def started(inner, n):
    while inner.entered < n:
        await asyncio.sleep(0.005)


def test_planning_past_its_slots_and_queue_is_503_and_the_rest_go_through():
    async def main():
        inner, app, client = guarded(planning=1, planning_queue=1, queue_wait_s=600)
        first = asyncio.ensure_future(client.post("/plan", json={}))
        await started(inner, 1)
        second = asyncio.ensure_future(client.post("/runs", json={}))   # waits its turn
        await asyncio.sleep(0.05)
        refused = await asyncio.wait_for(client.post("/plan", json={}), 10)   # not queued
        assert refused.status_code == 503 and refused.headers["retry-after"] == "1"
        assert "at most 1 planning requests at once (1 more may wait" in refused.json()["detail"]
        assert inner.entered == 1                  # the queued one has not started
        inner.release.set()
        assert (await first).status_code == (await second).status_code == 200
        assert inner.entered == 2 and app.in_flight == 0
    run(main())


def test_a_refusal_is_held_so_a_client_retrying_at_once_asks_a_few_times_a_second():
    async def main():
        inner, app, client = guarded(planning=1, planning_queue=0, refusal_hold_s=0.3)
        first = asyncio.ensure_future(client.post("/plan", json={}))
        await started(inner, 1)
        for _ in range(3):                         # a lower bound: never sooner, however fast
            came = time.monotonic()
            refused = await client.post("/plan", json={})
            assert refused.status_code == 503 and time.monotonic() - came >= 0.3
        assert (await client.post("/estop", json={})).status_code == 200   # never held
        inner.release.set()
        assert (await first).status_code == 200 and app.in_flight == 0
    run(main())


def test_a_queued_request_gives_up_after_queue_wait_s():
    async def main():
        inner, app, client = guarded(planning=1, planning_queue=4, queue_wait_s=0.2)
        first = asyncio.ensure_future(client.get("/workspace"))
        await started(inner, 1)
        late = await client.get("/workspace")
        assert late.status_code == 503 and inner.entered == 1
        inner.release.set()
        assert (await first).status_code == 200
    run(main())


def test_the_estop_is_admitted_whatever_is_in_flight():
    async def main():
        inner, app, client = guarded(in_flight=3, streams=1)
        held = [asyncio.ensure_future(client.get(p)) for p in
                ("/runs/1/events", "/health", "/rig")]
        await started(inner, 3)
        past = await asyncio.wait_for(client.get("/policies"), 10)
        assert past.status_code == 503 and "3 requests in progress" in past.json()["detail"]
        assert app.in_flight == 3
        for _ in range(5):
            reply = await client.post("/estop", json={"reason": "x"})
            assert reply.status_code == 200
        inner.release.set()
        assert [(await h).status_code for h in held] == [200, 200, 200]
    run(main())


def test_event_streams_have_their_own_bound():
    async def main():
        inner, app, client = guarded(streams=2)
        held = [asyncio.ensure_future(client.get(f"/runs/{i}/events")) for i in (1, 2)]
        await started(inner, 2)
        refused = await client.get("/runs/3/events")
        assert refused.status_code == 503 and "2 streams requests" in refused.json()["detail"]
        assert (await client.post("/estop")).status_code == 200
        inner.release.set()
        for h in held:
            assert (await h).status_code == 200
    run(main())


@pytest.mark.parametrize("path", ["/plan", "/rig/clear"])
def test_a_declared_body_over_the_limit_is_refused_before_it_is_read(path):
    async def main():
        inner, app, client = guarded(max_body_bytes=1000)
        reply = await client.post(path, content=b"x" * 1001)
        assert reply.status_code == 413 and "1000" in reply.json()["detail"]
        assert inner.entered == 0
        ok = await client.post("/estop", content=b"x" * 1000)
        assert ok.status_code == 200 and ok.text == "1000"
    run(main())


def test_the_estop_is_let_through_whatever_its_length():
    """Its length is not looked at: the e-stop vents first and reads at most the limit itself
    (``estop.read_reason``), so it must reach its route whatever it declares or streams."""
    async def main():
        inner, app, client = guarded(max_body_bytes=1000)
        declared = await client.post("/estop", content=b"x" * 5000)
        assert declared.status_code == 200 and declared.text == "5000"

        async def pieces():
            for _ in range(5):
                yield b"x" * 1000
        streamed = await client.post("/estop", content=pieces())
        assert streamed.status_code == 200 and streamed.text == "5000"
        assert inner.entered == 2
    run(main())


@pytest.mark.parametrize("path", ["/backbone", "/workspace"])
def test_backbones_take_the_planning_bound(path):
    """GET /backbone is rod-solver work (seconds on a model file of 1 000 steps): it takes a
    planning slot like a plan, so a flood of it waits its turn or gets 503, never runs wide."""
    async def main():
        inner, app, client = guarded(planning=1, planning_queue=0, queue_wait_s=600)
        first = asyncio.ensure_future(client.post("/plan", json={}))
        await started(inner, 1)
        refused = await asyncio.wait_for(client.get(path), 10)
        assert refused.status_code == 503 and "planning" in refused.json()["detail"]
        assert (await client.post("/estop")).status_code == 200
        inner.release.set()
        assert (await first).status_code == 200
    run(main())


@pytest.mark.parametrize("path", ["/reports?runs=1,2", "/models", "/models/nominal"])
def test_reports_side_by_side_and_model_listings_take_the_reading_bound(path):
    """GET /reports (20 runs' reports, built in the service's interpreter) and GET /models
    (every model file read and hashed) were counted by no bound but the 256 in progress."""
    async def main():
        inner, app, client = guarded(reading=1, reading_queue=0, queue_wait_s=600)
        first = asyncio.ensure_future(client.get("/runs/1/report"))
        await started(inner, 1)
        refused = await asyncio.wait_for(client.get(path), 10)
        assert refused.status_code == 503 and "reading" in refused.json()["detail"]
        assert (await client.post("/estop")).status_code == 200
        inner.release.set()
        assert (await first).status_code == 200
        assert (await client.get(path)).status_code == 200
    run(main())


def test_one_fit_at_a_time_and_none_waiting_so_plans_keep_a_worker():
    """POST /models is seconds of least squares on a planning worker. Unbounded, 24 clients
    of it kept 24 fits queued on the two workers (and 24 request threads waiting on them),
    plans waiting behind; now one fit runs, the next is 503 at once, and plans go on."""
    async def main():
        inner, app, client = guarded(queue_wait_s=600)
        fit = asyncio.ensure_future(client.post("/models", json={}))
        await started(inner, 1)
        refused = await asyncio.wait_for(client.post("/models", json={}), 10)
        assert refused.status_code == 503 and refused.headers["retry-after"] == "1"
        assert "at most 1 fitting requests at once (0 more may wait" in refused.json()["detail"]
        plan = asyncio.ensure_future(client.post("/plan", json={}))
        await started(inner, 2)                     # a plan is admitted while the fit runs
        assert (await client.post("/estop")).status_code == 200
        inner.release.set()
        assert (await fit).status_code == (await plan).status_code == 200
        assert (await client.get("/models")).status_code == 200     # a GET is no fit
    run(main())
