"""Connections to a real ``br2lab serve`` (uvicorn, real sockets): held, trickling and oversize
requests are cut off, the connection cap evicts idle connections so a new one (the e-stop)
always gets in even at a small file-descriptor limit, and the e-stop answers under planning
clients. Bounds are generous: these check that things happen, not how fast."""

from __future__ import annotations

import asyncio
import json
import resource
import socket
import threading
import time

import httpx
import pytest

from br2lab.service.process import ServiceProcess
from br2lab.service.schemas import PAPER_WAYPOINTS
from tests.service.svc import AUTH, CEILING_S, TOKEN

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    with ServiceProcess(tmp_path_factory.mktemp("conn"), token=TOKEN,
                        extra_args=("--request-timeout", "1")) as s:
        yield s


@pytest.fixture(scope="module", autouse=True)
def many_fds():
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    resource.setrlimit(resource.RLIMIT_NOFILE, (hard, hard))    # the held sockets are ours too
    yield
    resource.setrlimit(resource.RLIMIT_NOFILE, (soft, hard))


def connect(server) -> socket.socket:
    return socket.create_connection(("127.0.0.1", server.port), timeout=20)


def closed_by_server(sock: socket.socket) -> bool:
    """Block until the server closes (True) or the 20 s timeout (False)."""
    try:
        while True:
            data = sock.recv(65536)
            if not data:
                return True
    except TimeoutError:
        return False
    except ConnectionResetError:
        return True


def estop(url: str, reason: str, timeout_s: float = 30.0) -> httpx.Response:
    """On a fresh connection, as a browser tab that has not talked to the service would."""
    with httpx.Client(timeout=timeout_s) as http:
        return http.post(url + "/estop", json={"reason": reason})


def clear(url: str) -> None:
    latch = httpx.get(url + "/rig", timeout=CEILING_S).json()["latch"]
    assert httpx.post(url + "/rig/clear", json={"latch": latch}, headers=AUTH,
                      timeout=CEILING_S).status_code == 200


def test_a_silent_connection_is_closed(server):
    with connect(server) as sock:
        assert closed_by_server(sock)


def test_a_trickled_request_head_is_closed(server):
    with connect(server) as sock:
        sock.sendall(b"GET /health HTTP/1.1\r\nHost: 127.0.0.1\r\n")
        t0 = time.monotonic()
        try:
            while time.monotonic() - t0 < 20:
                sock.sendall(b"X")                       # one byte of a header at a time
                time.sleep(0.2)
            pytest.fail("the trickled request was still open after 20 s")
        except (BrokenPipeError, ConnectionResetError):
            pass


def test_a_second_request_trickled_on_a_kept_alive_connection_is_closed(server):
    """The request deadline is armed again after each reply: a first request answered, then a
    second one trickled a byte at a time on the same connection is closed (keep-alive's own
    timer stops at its first byte, so without the deadline it was held for good)."""
    with connect(server) as sock:
        sock.sendall(b"GET /health HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
        reply = b""
        while b"\r\n\r\n" not in reply:
            reply += sock.recv(65536)
        head, _, body = reply.partition(b"\r\n\r\n")
        assert head.startswith(b"HTTP/1.1 200"), head
        length = int(next(line.split(b":")[1] for line in head.split(b"\r\n")
                          if line.lower().startswith(b"content-length")))
        while len(body) < length:
            body += sock.recv(65536)
        t0 = time.monotonic()
        try:
            for byte in b"GET /health HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Slow: " + b"x" * 200:
                sock.sendall(bytes([byte]))
                time.sleep(0.1)
                assert time.monotonic() - t0 < 20, "the trickled second request was held"
            pytest.fail("the trickled second request was still open")
        except (BrokenPipeError, ConnectionResetError):
            pass


def test_a_trickled_body_is_closed(server):
    with connect(server) as sock:
        sock.sendall(b"POST /plan HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: "
                     b"application/json\r\nContent-Length: 100\r\n\r\n{\"wayp")
        assert closed_by_server(sock)


def test_a_huge_declared_body_is_refused_unread(server):
    with connect(server) as sock:
        sock.sendall(b"POST /plan HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: "
                     b"application/json\r\nContent-Length: 200000000\r\n\r\n")
        head = sock.recv(65536)
        assert head.startswith(b"HTTP/1.1 413"), head
        assert b"1048576" in head or b"1048576" in sock.recv(65536)


def test_a_keep_alive_connection_still_serves_request_after_request(server):
    with httpx.Client(base_url=server.url, timeout=CEILING_S) as http:
        for _ in range(5):
            assert http.get("/health").status_code == 200
            time.sleep(0.3)                            # idle, under the 1 s deadline
        assert http.post("/plan", json={"waypoints": PAPER_WAYPOINTS[:1], "load_g": 0,
                                        "method": "exact"}).status_code == 200


def test_the_estop_gets_in_past_thousands_of_idle_connections_at_a_small_fd_limit(tmp_path):
    """1024 file descriptors, 2000 connections held open: the service keeps what its limit
    leaves and closes the longest idle ones (never one with a request in progress, such as an
    event stream opened before them), so the e-stop's new connection is accepted."""
    with ServiceProcess(tmp_path, token=TOKEN, fd_limit=1024) as small:
        run = httpx.post(small.url + "/runs", json={"waypoints": PAPER_WAYPOINTS[:1], "load_g": 0,
                         "method": "exact", "settle_s": 60}, headers=AUTH, timeout=CEILING_S).json()
        with httpx.Client(timeout=CEILING_S) as http, http.stream(
                "GET", f"{small.url}/runs/{run['id']}/events") as stream:
            lines = stream.iter_lines()
            while "running" not in next(lines):
                pass
            held = []
            for _ in range(2000):
                s = socket.socket()
                s.setblocking(False)
                s.connect_ex(("127.0.0.1", small.port))
                held.append(s)
            time.sleep(1.0)
            try:
                for k in range(3):
                    reply = estop(small.url, f"crowded {k}")
                    assert reply.status_code == 200, reply.text
                    assert reply.json()["vented"]
                    rig = httpx.get(small.url + "/rig", timeout=CEILING_S).json()
                    assert rig["state"] == "FAULT"
                    if k == 0:              # the stream opened first still follows its run
                        rest = [line for line in lines]
                        assert "event: end" in rest and any("e-stop" in x for x in rest)
                    clear(small.url)
                alive = 0
                for s in held:
                    try:
                        alive += s.recv(1, socket.MSG_PEEK | socket.MSG_DONTWAIT) != b""
                    except BlockingIOError:
                        alive += 1
                    except OSError:
                        pass
                assert alive < 1024, alive              # the rest were closed, not leaked
            finally:
                for s in held:
                    s.close()


async def _plan_clients(url: str, n: int, body: bytes, stop: threading.Event, counts: dict):
    host, port = url.removeprefix("http://").split(":")

    async def one():
        while not stop.is_set():
            try:
                reader, writer = await asyncio.open_connection(host, int(port))
                writer.write(b"POST /plan HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n"
                             b"Content-Type: application/json\r\nContent-Length: %d\r\n\r\n%s"
                             % (len(body), body))
                status = (await reader.readline()).split()[1]
                await reader.read()
                writer.close()
                counts[status] = counts.get(status, 0) + 1
            except (OSError, IndexError):
                counts["error"] = counts.get("error", 0) + 1
                await asyncio.sleep(0.05)
    await asyncio.gather(*(one() for _ in range(n)))


def test_the_estop_answers_and_vents_under_sixty_planning_clients(tmp_path):
    """Sixty clients posting plans of 200 waypoints back to back (the plans wait their turn or
    are refused with 503); meanwhile every e-stop answers and vents the bridge process."""
    from br2lab.rig.harness import BridgeProcess
    from br2lab.rig.regulator import ZmqRegulator

    with BridgeProcess(zmq="tcp://127.0.0.1:*") as bridge:
        rig = tmp_path / "zmq.toml"
        rig.write_text(f'name = "zmq"\n[transport]\nkind = "zmq"\nendpoint = "{bridge.endpoint}"'
                       '\n[digitizer]\nkind = "none"\n')
        with ServiceProcess(tmp_path / "data", rig=rig, token=TOKEN) as srv:
            ws = httpx.get(srv.url + "/workspace", timeout=CEILING_S).json()
            tips = [p for row in ws["rot1"] for p in row][::7][:200]
            body = json.dumps({"waypoints": tips}).encode()
            stop, counts = threading.Event(), {}
            load = threading.Thread(target=lambda: asyncio.run(
                _plan_clients(srv.url, 60, body, stop, counts)), daemon=True)
            load.start()
            try:
                time.sleep(3.0)
                observer = ZmqRegulator(bridge.endpoint)
                observer.connect()
                try:
                    for k in range(3):
                        t0 = time.monotonic()
                        reply = estop(srv.url, f"loaded {k}", timeout_s=5.0)
                        assert reply.status_code == 200 and reply.json()["vented"], reply.text
                        assert time.monotonic() - t0 < 5.0
                        status = observer.status()
                        assert status.state == "FAULT" and status.faults[-1].code == "ESTOP"
                        clear(srv.url)
                finally:
                    observer.close(vent=False)
            finally:
                stop.set()
                load.join(60)
            assert counts.get(b"200", 0) > 0, counts      # the planning load was real
            assert not [k for k in counts if k not in (b"200", b"503", "error")], counts
