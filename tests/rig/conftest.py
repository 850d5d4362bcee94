"""Fixtures for the rig tests: real bridge processes, real sockets, real ptys."""

from __future__ import annotations

import itertools
import json
import time

import pytest

from br2bridge import protocol as wire
from br2lab.rig.harness import BridgeProcess, NullModem

_ids = itertools.count(1000)


class RawClient:
    """A bare DEALER that neither heartbeats nor retries: to watch a bridge without feeding its
    watchdog (status and hello do not), and to send it whatever bytes we like."""

    def __init__(self, endpoint: str):
        import zmq
        self.zmq = zmq
        self.ctx = zmq.Context.instance()
        self.sock = self.ctx.socket(zmq.DEALER)
        self.sock.setsockopt(zmq.LINGER, 0)
        self.sock.connect(endpoint)

    def send_frames(self, frames, timeout_s: float = 2.0):
        self.sock.send_multipart(frames)
        if not self.sock.poll(int(timeout_s * 1000)):
            return None
        return json.loads(self.sock.recv())

    def send_bytes(self, data: bytes, timeout_s: float = 2.0):
        return self.send_frames([data], timeout_s)

    def request(self, op: str, timeout_s: float = 2.0, **fields) -> dict:
        reply = self.send_bytes(wire.encode_json(wire.request(op, id=next(_ids), **fields)),
                                timeout_s)
        assert reply is not None, f"no reply to {op}"
        return reply

    def wait_for(self, predicate, timeout_s: float, period_s: float = 0.01) -> dict:
        """Poll status until predicate(reply); returns that reply (fails after timeout_s)."""
        end = time.monotonic() + timeout_s
        while True:
            reply = self.request("status")
            if predicate(reply):
                return reply
            if time.monotonic() > end:
                raise AssertionError(f"condition not reached within {timeout_s} s: {reply}")
            time.sleep(period_s)

    def close(self) -> None:
        self.sock.close(0)


@pytest.fixture
def zmq_bridge(tmp_path):
    """A sim bridge process on a loopback port (ROUTER + PUB), logging its setpoints."""
    bridge = BridgeProcess(zmq="tcp://127.0.0.1:*", pub="tcp://127.0.0.1:*",
                           heartbeat_timeout_s=0.5, log=tmp_path / "setpoints.jsonl")
    bridge.log_path = tmp_path / "setpoints.jsonl"
    yield bridge
    bridge.close()


@pytest.fixture
def raw(zmq_bridge):
    client = RawClient(zmq_bridge.endpoint)
    yield client
    client.close()


@pytest.fixture
def null_modem():
    with NullModem() as cable:
        yield cable


@pytest.fixture
def serial_bridge(null_modem, tmp_path):
    """A sim bridge process serving the line protocol on one end of a pty null modem."""
    bridge = BridgeProcess(serial=null_modem.port_a, heartbeat_timeout_s=0.5,
                           log=tmp_path / "setpoints.jsonl")
    bridge.log_path = tmp_path / "setpoints.jsonl"
    bridge.host_port = null_modem.port_b
    yield bridge
    bridge.close()


@pytest.fixture
def raw_client():
    """A factory of RawClients (closed at the end of the test)."""
    made = []

    def make(endpoint: str) -> RawClient:
        made.append(RawClient(endpoint))
        return made[-1]

    yield make
    for client in made:
        client.close()


@pytest.fixture
def read_log():
    def read(path) -> list[dict]:
        with open(path) as f:
            return [json.loads(line) for line in f if line.strip()]
    return read
