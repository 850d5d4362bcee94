"""``POST /estop`` vents whatever it is sent, on every transport: a real ``br2lab serve`` on the
simulated rig, on a bridge process over ZeroMQ and on one over a pty pair, each request over a
real socket. Every body, content type and query below vents, latches and answers 200; its
reason is what can be read, or what could not be, in words, cut and with its control
characters escaped; a run under way ends ``estopped`` with it. A body trickled past the
e-stop's wait is vented before it has arrived."""

from __future__ import annotations

import json
import socket
import threading
import time

import httpx
import pytest

from br2bridge import protocol as wire
from br2lab.rig.harness import BridgeProcess, NullModem
from br2lab.service.process import ServiceProcess
from br2lab.service.schemas import PAPER_WAYPOINTS
from tests.service.svc import AUTH, TOKEN
from tests.service.test_service_start import bridge_status

pytestmark = pytest.mark.slow

CAP = 1 << 20
DEFAULT_REASON = "emergency stop"
UNREADABLE = "unreadable e-stop body: "

BODIES = {
    # name: (request keyword arguments of httpx, the reason kept, a word the note holds)
    "extra field": (dict(json={"reason": "hose off", "operator": "alice"}), "hose off",
                    "operator"),
    "201 characters": (dict(json={"reason": "x" * 201}), "x" * 199 + "\u2026", "cut to 200"),
    "number": (dict(json={"reason": 42}), UNREADABLE + "reason is a number, not text: '42'",
               None),
    "null": (dict(json={"reason": None}), DEFAULT_REASON, None),
    "not JSON": (dict(content=b"hose off", headers={"Content-Type": "application/json"}),
                 UNREADABLE + "not JSON: 'hose off'", None),
    "text/plain": (dict(content=b"hose off\n", headers={"Content-Type": "text/plain"}),
                   "hose off", None),
    "form": (dict(data={"reason": "hose off", "who": "bob"}), "hose off", "who"),
    "array": (dict(json=[]), UNREADABLE + "JSON an array, not an object: '[]'", None),
    "query": (dict(params={"reason": "hose off"}), "hose off", None),
    "query and another": (dict(params={"reason": "hose off", "x": "1"}), "hose off", "x"),
    "empty": (dict(), DEFAULT_REASON, None),
    "no content type": (dict(content=b'{"reason": "pedal"}'), "pedal", None),
    "chunked": (dict(content=(b'{"reason": ', b'"chunked"}')), "chunked", None),   # no length
    "huge, within the cap": (dict(json={"reason": "big one", "pad": "p" * (CAP - 100)}),
                             "big one", "pad"),
    "over the cap": (dict(content=b" " * (2 * CAP), headers={"Content-Type": "text/plain"}),
                     UNREADABLE + f"{2 * CAP} bytes declared, more than the {CAP} a request "
                                  "may hold", None),
    "invalid UTF-8": (dict(content=b'{"reason": "\xff\xfe"}',
                           headers={"Content-Type": "application/json"}),
                      UNREADABLE + "not UTF-8: b'{\"reason\": \"\\xff\\xfe\"}'", None),
    "vertical tab": (dict(json={"reason": "vt\u000bhere"}), "vt\\x0bhere", None),
    "escape": (dict(json={"reason": "\u001b[31mred"}), "\\x1b[31mred", None),
    "nul": (dict(json={"reason": "nul\u0000"}), "nul\\x00", None),
    "del": (dict(json={"reason": "del\u007f"}), "del\\x7f", None),
    "cr lf": (dict(json={"reason": "a\r\nb"}), "a\\r\\nb", None),
    "line separator": (dict(json={"reason": "a\u2028b"}), "a\\u2028b", None),
    "non-BMP": (dict(json={"reason": "siren \U0001F6A8 \U00010348"}),
                "siren \U0001F6A8 \U00010348", None),
    "lone surrogate": (dict(content=b'{"reason": "half \\ud800"}',
                            headers={"Content-Type": "application/json"}), "half \\ud800", None),
}


def zmq_rig(folder, endpoint: str):
    path = folder / "zmq.toml"
    path.write_text(f'name = "zmq"\n[transport]\nkind = "zmq"\nendpoint = "{endpoint}"\n'
                    '[digitizer]\nkind = "none"\n')
    return path


def serial_rig(folder, port: str):
    path = folder / "serial.toml"
    path.write_text(f'name = "serial"\n[transport]\nkind = "serial"\nport = "{port}"\n'
                    '[digitizer]\nkind = "none"\n')
    return path


class Rig:
    """A service and what it drives; ``bridge_faults()`` the bridge's own, when it has its own
    socket to ask (ZeroMQ)."""

    def __init__(self, kind, server, bridge=None):
        self.kind, self.server, self.bridge = kind, server, bridge

    def bridge_faults(self) -> list[dict] | None:
        return bridge_status(self.bridge.endpoint)["faults"] if self.kind == "zmq" else None


@pytest.fixture(scope="module", params=["sim", "zmq", "serial"])
def rig(request, tmp_path_factory):
    folder = tmp_path_factory.mktemp(f"estop-{request.param}")
    if request.param == "sim":
        with ServiceProcess(folder, token=TOKEN) as server:
            yield Rig("sim", server)
    elif request.param == "zmq":
        with BridgeProcess(zmq="tcp://127.0.0.1:*") as bridge, ServiceProcess(
                folder, rig=zmq_rig(folder, bridge.endpoint), token=TOKEN) as server:
            yield Rig("zmq", server, bridge)
    else:
        with NullModem() as cable, BridgeProcess(serial=cable.port_a) as bridge, \
                ServiceProcess(folder, rig=serial_rig(folder, cable.port_b),
                               token=TOKEN) as server:
            yield Rig("serial", server, bridge)


@pytest.fixture(autouse=True)
def released(rig):
    """Each test starts on a rig with nothing latched (whatever the one before it left)."""
    if get_rig(rig.server.url)["latch"]:
        clear(rig.server.url)


def get_rig(url: str) -> dict:
    return httpx.get(url + "/rig", timeout=30).json()


def clear(url: str) -> None:
    latch = get_rig(url)["latch"]
    reply = httpx.post(url + "/rig/clear", json={"latch": latch}, headers=AUTH, timeout=30)
    assert reply.status_code == 200, reply.text


@pytest.mark.parametrize("name", sorted(BODIES))
def test_every_body_vents_latches_and_keeps_what_it_can_as_the_reason(rig, name):
    request, reason, noted = BODIES[name]
    if isinstance(request.get("content"), tuple):           # pieces: sent chunked
        request = request | {"content": iter(request["content"])}
    url = rig.server.url
    with httpx.Client(timeout=30) as http:                  # a fresh connection, as a panic
        reply = http.post(url + "/estop", **request)
    assert reply.status_code == 200, reply.text
    out = reply.json()
    assert out["latched"] and out["vented"] and out["error"] is None, out
    assert out["note"] is None if noted is None else noted in out["note"], out
    state = get_rig(url)
    assert state["estop"] == reason and state["state"] == "FAULT", state
    assert state["vented"] and not state["armed"], state
    faults = rig.bridge_faults()
    if faults is not None:                  # the bridge heard the reason itself, intact
        assert faults[-1]["code"] == "ESTOP" and faults[-1]["message"] == reason, faults
    clear(url)


def test_an_estop_with_a_control_character_ends_a_run_estopped(rig):
    url = rig.server.url
    run_id = start_run(url)
    end = time.monotonic() + 60
    reply = httpx.post(url + "/estop", json={"reason": "vt\u000bhere"}, timeout=30).json()
    assert reply["vented"] and reply["error"] is None, reply
    while (stored := httpx.get(f"{url}/runs/{run_id}", timeout=30).json())["state"] in (
            "running", "aborting", "paused"):
        assert time.monotonic() < end, stored
        time.sleep(0.05)
    assert stored["state"] == "estopped" and stored["reason"] == "e-stop: vt\\x0bhere", stored
    clear(url)


def test_a_trickled_body_is_vented_before_it_has_arrived(rig):
    """The e-stop vents on its headers: a body sent a byte every 0.25 s (7.5 s in all, under
    the 10 s request deadline) finds the rig latched while it is still arriving, and is
    recorded, after the e-stop's wait, in words."""
    url = rig.server.url
    body = json.dumps({"reason": "slowly typed"}).encode().ljust(30)
    sock = socket.create_connection(("127.0.0.1", rig.server.port), timeout=30)
    sent = threading.Event()

    def trickle():
        try:
            for byte in body:
                sock.sendall(bytes([byte]))
                time.sleep(0.25)
        except OSError:
            pass
        sent.set()
    try:
        sock.sendall(b"POST /estop HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: "
                     b"application/json\r\nContent-Length: %d\r\n\r\n" % len(body))
        threading.Thread(target=trickle, daemon=True).start()
        end = time.monotonic() + 30
        while (state := get_rig(url))["state"] != "FAULT":
            assert time.monotonic() < end, state
            time.sleep(0.02)
        assert not sent.is_set(), "the rig latched only once the body was all there"
        assert state["vented"] and state["latch"], state
        reply = b""
        while b"\r\n\r\n" not in reply or not reply.rstrip().endswith(b"}"):
            chunk = sock.recv(65536)
            assert chunk, reply
            reply += chunk
        head, _, payload = reply.partition(b"\r\n\r\n")
        assert head.startswith(b"HTTP/1.1 200"), head
        assert json.loads(payload)["vented"]
        assert get_rig(url)["estop"].startswith(UNREADABLE + "not received whole within 1 s")
    finally:
        sock.close()
        sent.wait(30)
    clear(url)


def start_run(url: str) -> int:
    run = httpx.post(url + "/runs", json={"waypoints": PAPER_WAYPOINTS, "load_g": 0,
                                          "method": "exact", "settle_s": 0.5},
                     headers=AUTH, timeout=60)
    assert run.status_code == 202, run.text
    run_id = run.json()["id"]
    end = time.monotonic() + 60
    while httpx.get(f"{url}/runs/{run_id}", timeout=30).json()["n_setpoints"] == 0:
        assert time.monotonic() < end, "the run never started"
        time.sleep(0.05)
    return run_id


def test_the_estop_begins_at_its_head_not_behind_the_app(rig):
    """Pipelined behind the run's event stream on one connection, the e-stop's request waits
    for the stream to end (with the run) before the app sees it: it is the connection, having
    read its head, that vents, so the run ends estopped and the reply follows the stream."""
    url = rig.server.url
    run_id = start_run(url)
    sock = socket.create_connection(("127.0.0.1", rig.server.port), timeout=60)
    try:
        body = json.dumps({"reason": "pipelined"})
        sock.sendall(f"GET /runs/{run_id}/events HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n"
                     "POST /estop HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: "
                     f"application/json\r\nContent-Length: {len(body)}\r\n\r\n{body}".encode())
        end = time.monotonic() + 120
        while (stored := httpx.get(f"{url}/runs/{run_id}", timeout=30).json())["state"] in (
                "running", "aborting", "paused"):
            assert time.monotonic() < end, stored
            time.sleep(0.05)
        assert stored["state"] == "estopped", stored
        replies = b""
        while b'"vented":true' not in replies:
            chunk = sock.recv(65536)
            assert chunk and time.monotonic() < end, replies[-500:]
            replies += chunk
        assert replies.index(b"event: end") < replies.index(b"HTTP/1.1 200", 20)
    finally:
        sock.close()
    clear(url)


@pytest.mark.parametrize("headers, status", [
    ({"Host": "evil.example"}, 400), ({"Origin": "http://evil.example"}, 403),
    ({"Host": "127.0.0.1.nip.io", "Origin": "http://127.0.0.1"}, 400)])
def test_an_estop_another_site_sends_stops_nothing_at_its_head_either(rig, headers, status):
    """The connection that begins an e-stop judges it by the app's own Host and Origin
    checks: refused there, nothing vents (a page on another site cannot stop a run)."""
    if rig.kind != "sim":
        pytest.skip("the checks are the service's, whatever its rig")
    url = rig.server.url
    with httpx.Client(timeout=30) as http:
        reply = http.post(url + "/estop", json={"reason": "from afar"}, headers=headers)
    assert reply.status_code == status, reply.text
    state = get_rig(url)
    assert state["latch"] is None and state["state"] != "FAULT", state


def test_the_schema_says_what_the_estop_takes(rig):
    if rig.kind != "sim":
        pytest.skip("one service is enough to read its schema")
    op = httpx.get(rig.server.url + "/openapi.json", timeout=30).json()["paths"]["/estop"]["post"]
    assert set(op["responses"]) == {"200", "400", "403"}
    assert op["requestBody"]["required"] is False
    assert set(op["requestBody"]["content"]) == {"application/json", "text/plain",
                                                 "application/x-www-form-urlencoded"}
    assert [p["name"] for p in op["parameters"]] == ["reason"]
    assert wire.MAX_REASON_CHARS == 200 and "200 characters" in op["requestBody"]["description"]
