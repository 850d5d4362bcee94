"""An e-stop's reason, whatever it holds, reaches the bridge as a valid request, and an e-stop
goes through whatever is wrong with it: the line encoding escapes every character that is not
printable ASCII, the bridge e-stops on an ``estop`` whose fields it cannot read, and a host
matches a reply without an id (``ERR MALFORMED``) to the request it is waiting for.

Over a real pty pair (the bridge as a process) and real ZeroMQ sockets.
"""

from __future__ import annotations

import json
import threading
import time

import pytest
import serial
from hypothesis import given, settings
from hypothesis import strategies as st

from br2bridge import protocol as wire
from br2lab.rig import BridgeError, SerialRegulator, ZmqRegulator
from tests.rig.test_bridge_core import make_core, req

REASONS = {
    "vertical tab": "vt\u000bhere",
    "escape": "ESC\u001b[31m red",
    "nul": "NUL\u0000after",
    "del": "DEL\u007fafter",
    "cr lf": "line one\r\nline two",
    "tab": "a\tb",
    "non-BMP": "hose off \U0001F6A8 \U00010348",
    "accents": "tuyau débranché",
    "lone surrogate": "half \ud800 a pair",
    "quotes and backslashes": 'say "stop" C:\\u0041\\',
    "key=value inside": "id=7 op=set bend=100",
    "empty": "",
    "longest": "\u000b" * wire.MAX_REASON_CHARS,
}


# -- the line encoding ---------------------------------------------------------------------------

@settings(max_examples=400, deadline=None, database=None)
@given(st.text(alphabet=st.characters(codec=None, categories=None), max_size=200))
def test_every_string_is_one_printable_ascii_line_that_decodes_to_itself(text):
    line = wire.encode_request_line(wire.request("estop", id="e-1", reason=text))
    body = line[:-1]
    assert line.endswith(b"\n") and b"\n" not in body and b"\r" not in body
    assert all(0x20 <= b <= 0x7E for b in body), line
    assert wire.decode_request_line(body)["reason"] == text


@pytest.mark.parametrize("name", sorted(REASONS))
def test_the_bridge_keeps_each_reason_as_it_was_sent(name):
    core, _, backend = make_core()
    req(core, "arm")
    req(core, "set", seq=1, kpa={"bend": 80.0})
    line = wire.encode_request_line(wire.request("estop", id=5, reason=REASONS[name]))
    reply = wire.decode_reply_line(core.handle_line(line.rstrip(b"\n")))
    assert reply["ok"] and reply["id"] == 5 and reply["state"] == "FAULT", reply
    assert core.faults[-1]["message"] == (REASONS[name] or "emergency stop from host")
    assert backend.volts()["bend"] == 0.0


def test_reply_lines_escape_what_they_carry_too():
    core, _, _ = make_core()
    out = core.handle_line(b'bogus\x0b reason="x"')            # an op with a control character
    assert out.endswith(b"\n") and all(0x20 <= b <= 0x7E for b in out[:-1])
    assert wire.decode_reply_line(out)["error"] == "MALFORMED"
    out = core.handle_line(b"fly x=y")
    assert wire.decode_reply_line(out)["error"] == "UNKNOWN_OP"


# -- an estop the bridge cannot read whole still vents ---------------------------------------------

@pytest.mark.parametrize("line", [
    b"estop because the hose came off",              # typed at a terminal: no key=value
    b'estop reason="unterminated',
    b"ESTOP reason=x reason=y",                       # a key twice
    b"estop colour=red",                              # an unknown field
    b"estop \x1b[A",                                  # a control character
    b"estop caf\xc3\xa9",                             # not ASCII
])
def test_a_broken_estop_line_still_vents_and_latches(line):
    core, _, backend = make_core()
    req(core, "arm")
    req(core, "set", seq=1, kpa={"bend": 80.0, "rot1": 40.0})
    reply = wire.decode_reply_line(core.handle_line(line))
    assert reply["ok"] and reply["op"] == "estop" and reply["state"] == "FAULT", reply
    assert "fields were not read" in reply["message"]
    assert [f["code"] for f in core.faults] == ["ESTOP"]
    assert set(backend.volts().values()) == {0.0}
    assert core.handle_line(b"arm").startswith(b"ERR FAULTED ")


@pytest.mark.parametrize("request_obj", [
    {"v": 1, "id": 3, "op": "estop", "reason": 42},
    {"v": 1, "id": 3, "op": "estop", "reason": "x" * (wire.MAX_REASON_CHARS + 1)},
    {"v": 1, "id": 3, "op": "estop", "reason": "hose off", "operator": "alice"},
    {"id": 3, "op": "estop"},                           # no protocol version
    {"v": 2, "id": 3, "op": "ESTOP"},
])
def test_a_json_estop_with_bad_fields_still_vents_and_latches(request_obj):
    core, _, backend = make_core()
    req(core, "arm")
    req(core, "set", seq=1, kpa={"bend": 80.0})
    reply = json.loads(core.handle_json(json.dumps(request_obj).encode()))
    assert reply["ok"] and reply["id"] == 3 and reply["state"] == "FAULT", reply
    assert core.faults[-1]["code"] == "ESTOP" and backend.volts()["bend"] == 0.0


def test_other_broken_requests_latch_nothing():
    core, _, _ = make_core()
    for line in (b"set seq=1 bend", b"vent now please", b"hello \x01"):
        assert wire.decode_reply_line(core.handle_line(line))["ok"] is False
    assert json.loads(core.handle_json(b'{"v": 1, "op": "vent", "x": 1}'))["ok"] is False
    assert core.faults == [] and core.state == "SAFE"


# -- over a real serial line -------------------------------------------------------------------

@pytest.fixture
def serial_regulator(serial_bridge):
    reg = SerialRegulator(serial_bridge.host_port)
    reg.connect()
    yield reg
    reg.close()


@pytest.mark.parametrize("name", sorted(REASONS))
def test_a_serial_estop_vents_whatever_its_reason_holds(serial_regulator, name):
    serial_regulator.arm()
    serial_regulator.set({"bend": 60.0, "rot1": 30.0})
    status = serial_regulator.estop(REASONS[name])           # refused, it would raise
    assert status.state == "FAULT" and status.link_ok
    after = serial_regulator.status()
    assert after.state == "FAULT" and set(after.applied_kpa.values()) == {0.0}
    assert [f.code for f in after.faults] == ["ESTOP"]         # one e-stop, heard once
    assert serial_regulator.clear_fault().state == "SAFE"


def test_a_reply_without_an_id_answers_the_request_waiting_for_it(serial_regulator):
    """A line the bridge cannot tokenise gets ``ERR MALFORMED`` with no id: the host takes it
    as the answer (one request is outstanding at a time) instead of waiting out its retries
    and declaring the bridge lost."""
    serial_regulator.arm()
    with pytest.raises(BridgeError) as err:
        serial_regulator._call("set", seq=1, kpa={"b end": 10.0})   # a space in a channel
    assert err.value.code == "MALFORMED"
    assert serial_regulator.status().state == "ARMED"         # the session goes on


class ScriptedBridge:
    """The far end of a null modem answering each request line with the reply lines
    ``answer(request)`` gives (as a bridge of another release, or a confused one, would)."""

    def __init__(self, port: str, answer):
        self.port = serial.serial_for_url(port, baudrate=115200, timeout=0.05)
        self.answer = answer
        self.heard: list[bytes] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        while not self._stop.is_set():
            line = self.port.read_until(b"\n")
            if not line.endswith(b"\n"):
                continue
            self.heard.append(line)
            for reply in self.answer(wire.decode_request_line(line.rstrip(b"\r\n"))):
                self.port.write(wire.encode_reply_line(reply))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self.port.close()


def reply_to(obj: dict, **fields) -> dict:
    return {"v": 1, "id": obj.get("id"), "state": "FAULT", "armed": False, "t_ms": 1.0,
            "boot": "0ld0ld00"} | fields


def test_an_estop_whose_reason_is_refused_goes_again_without_it(null_modem):
    """A bridge of an earlier release counted ``\\u000b`` as six characters and refused a long
    escaped reason (BAD_FIELD): the e-stop goes again without it."""
    def old_release(obj):
        if "reason" in obj:
            return [reply_to(obj, ok=False, error="BAD_FIELD",
                             message="reason must be a string of at most 200 characters")]
        return [reply_to(obj, ok=True, op=obj["op"])]
    old = ScriptedBridge(null_modem.port_a, old_release)
    reg = SerialRegulator(null_modem.port_b)
    try:
        status = reg.estop("\u000b" * 200)                      # fits this release's bridge
        assert status.state == "FAULT"
        assert [line.split(b" ", 1)[0] for line in old.heard] == [b"estop", b"estop"]
        assert b"reason=" in old.heard[0] and b"reason=" not in old.heard[1]
    finally:
        reg.close()
        old.close()


def test_a_stale_reply_without_an_id_is_not_taken_for_the_next_ones(null_modem):
    """An id-less reply answers the request outstanding; one that came in before a request
    was written (a stray line, a reply to a request given up) is dropped unread."""
    def with_a_stray_line(obj):
        return [reply_to(obj, ok=True, op=obj["op"]),
                reply_to({}, ok=False, error="MALFORMED", message="a stray line")]
    peer = ScriptedBridge(null_modem.port_a, with_a_stray_line)
    reg = SerialRegulator(null_modem.port_b)
    try:
        assert reg.estop("first").state == "FAULT"
        end = time.monotonic() + 30
        while reg._link.ser.in_waiting == 0:                # the stray line has arrived
            assert time.monotonic() < end, "the stray line never came"
            time.sleep(0.01)
        reply = reg._link.exchange(wire.request("status", id=99))
        assert reply["ok"] and reply["id"] == 99, reply         # its own, not the stray one
    finally:
        reg.close()
        peer.close()


# -- over ZeroMQ: JSON carries every reason, and the bridge reports it back -------------------

@pytest.mark.parametrize("name", sorted(REASONS))
def test_a_zmq_estop_keeps_whatever_its_reason_holds(zmq_bridge, raw, name):
    reg = ZmqRegulator(zmq_bridge.endpoint)
    reg.connect()
    try:
        reg.arm()
        reg.set({"bend": 60.0})
        assert reg.estop(REASONS[name]).state == "FAULT"
        faults = raw.request("status")["faults"]
        assert [f["message"] for f in faults] == [REASONS[name] or "emergency stop from host"]
    finally:
        reg.close()


def test_a_terminal_typing_a_broken_estop_stops_the_arm(serial_bridge):
    port = serial.serial_for_url(serial_bridge.host_port, baudrate=115200, timeout=2.0)
    try:
        port.reset_input_buffer()
        port.write(b"arm\r\n")
        assert port.read_until(b"\n").startswith(b"OK arm ")
        port.write(b"set seq=1 bend=50\r\n")
        assert port.read_until(b"\n").startswith(b"OK set ")
        port.write(b"estop the hose came off!\r\n")
        assert port.read_until(b"\n").startswith(b"OK estop state=FAULT ")
        port.write(b"status\r\n")
        status = wire.decode_reply_line(port.read_until(b"\n"))
        assert status["state"] == "FAULT" and set(status["applied_kpa"].values()) == {0.0}
    finally:
        port.close()
