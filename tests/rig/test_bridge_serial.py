"""The bridge as a separate process on a pseudo-terminal pair, driven by ``SerialRegulator``.

The two ptys are joined by a relay thread (``NullModem``): a crossed cable whose both ends are
opened by path with pyserial, as real ports are, and which the test can pull out.
"""

from __future__ import annotations

import time

import pytest
import serial
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from br2bridge import protocol as wire
from br2lab.rig import BridgeError, BridgeLostError, LimitError, SerialRegulator
from br2lab.rig.harness import BridgeProcess

SLACK_S = 0.3
"""Allowance past the 0.5 s heartbeat timeout for a vent, on the bridge's own clock."""

HOST_SLACK_S = 0.5
"""Allowance past the host's bounded loss time, on the host's clock."""


@pytest.fixture
def terminal(serial_bridge):
    """The host's end of the cable, as a person at a serial terminal would have it."""
    port = serial.serial_for_url(serial_bridge.host_port, baudrate=115200, timeout=2.0)
    port.reset_input_buffer()
    yield port
    port.close()


def type_line(port, text: str) -> str:
    port.write(text.encode("ascii") + b"\r\n")  # a terminal may send CR LF
    return port.read_until(b"\n").decode("ascii")


def test_a_terminal_can_drive_the_bridge(serial_bridge, terminal):
    hello = type_line(terminal, "hello")
    assert hello.startswith("OK hello ") and "channels=bend,rot1,rot2" in hello
    assert "limits_kpa=bend:172.36,rot1:193.05,rot2:193.05" in hello
    assert type_line(terminal, "arm").startswith("OK arm ")
    reply = wire.decode_reply_line(type_line(terminal, "set seq=1 bend=40"))
    assert reply["ok"] and reply["applied_kpa"]["bend"] == 40.0
    assert type_line(terminal, "hb").startswith("OK heartbeat ")
    assert type_line(terminal, "set seq=2 bend=400").startswith("ERR LIMIT ")
    assert type_line(terminal, "fly").startswith("ERR UNKNOWN_OP ")
    assert type_line(terminal, "vent").startswith("OK vent state=SAFE")
    # an empty line is ignored (no reply), the next command still answers
    terminal.write(b"\n")
    assert type_line(terminal, "status").startswith("OK status state=SAFE")


def test_session_over_serial(null_modem, tmp_path):
    # a watchdog of 2 s, not the fixture's 0.5: this is the session, not the watchdog (a set
    # that took 0.67 s at load 16 let the 0.5 s one latch LINK_LOST mid-session)
    serial_bridge = BridgeProcess(serial=null_modem.port_a, heartbeat_timeout_s=2.0,
                                  log=tmp_path / "setpoints.jsonl")
    reg = SerialRegulator(null_modem.port_b)
    try:
        info = reg.connect()
        assert info.boot_id == serial_bridge.boot_id and info.protocol == 1
        reg.arm()
        applied = reg.set({"bend": 70.0, "rot2": 20.0})
        assert applied.applied_kpa == {"bend": 70.0, "rot1": 0.0, "rot2": 20.0}
        for i in range(20):
            assert reg.set({"bend": float(i)}).seq == i + 2
        time.sleep(4.0)  # twice the bridge's timeout: heartbeats keep it armed
        status = reg.status()
        assert status.state == "ARMED" and status.applied_kpa["bend"] == 19.0
        with pytest.raises(LimitError):
            reg.set({"rot1": 200.0})
        with pytest.raises(BridgeError) as err:  # the host's check bypassed
            reg._call("set", seq=99, kpa={"rot1": 200.0})
        assert err.value.code == "LIMIT"
        assert reg.status().applied_kpa["rot1"] == 0.0
        assert reg.estop("serial e-stop").state == "FAULT"
        assert reg.clear_fault().state == "SAFE"
    finally:
        reg.close()
        serial_bridge.close()


def test_bridge_killed_is_reported_within_the_timeout(serial_bridge):
    reg = SerialRegulator(serial_bridge.host_port, request_timeout_s=0.2, retries=2)
    try:
        reg.connect()
        reg.arm()
        reg.set({"bend": 30.0})
        serial_bridge.kill()
        t_kill = time.monotonic()
        with pytest.raises(BridgeLostError, match="did not answer"):
            for _ in range(1000):
                reg.set({"bend": 31.0})
        assert time.monotonic() - t_kill <= 0.2 * 3 + HOST_SLACK_S
    finally:
        reg.close()


def test_silent_host_is_vented_within_the_heartbeat_timeout(serial_bridge):
    reg = SerialRegulator(serial_bridge.host_port)
    try:
        reg.connect()
        reg.arm()
        applied = reg.set({"bend": 100.0})
        reg._stop_heartbeats()  # hung host; status requests do not feed the watchdog
        end = time.monotonic() + 0.5 + 3.0
        while (status := reg.status()).state != "FAULT":
            assert time.monotonic() < end, status
            time.sleep(0.02)
        fault = status.faults[0]
        assert fault.code == "LINK_LOST" and status.applied_kpa["bend"] == 0.0
        assert 0.5 <= fault.t_bridge_s - applied.t_bridge_s <= 0.5 + SLACK_S
    finally:
        reg.close()


def test_cable_pulled_host_loses_bridge_and_bridge_vents(serial_bridge, null_modem, read_log):
    reg = SerialRegulator(serial_bridge.host_port, request_timeout_s=0.2, retries=1)
    try:
        reg.connect()
        reg.arm()
        reg.set({"rot1": 120.0})
        null_modem.cut()
        t_cut = time.monotonic()
        with pytest.raises(BridgeLostError):
            reg.set({"rot1": 121.0})
        assert time.monotonic() - t_cut <= 0.2 * 2 + HOST_SLACK_S
        time.sleep(0.5 + 0.3)
        null_modem.splice()
        reg.connect()  # a new session over the same cable
        status = reg.status()
        assert status.state == "FAULT" and status.faults[0].code == "LINK_LOST"
        assert status.applied_kpa["rot1"] == 0.0
        vents = [r for r in read_log(serial_bridge.log_path) if r["cause"] == "fault:LINK_LOST"]
        assert len(vents) == 1 and vents[0]["volts"]["rot1"] == 0.0
    finally:
        reg.close()


@settings(max_examples=40, deadline=None, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(st.lists(st.binary(max_size=80).map(lambda b: b.replace(b"\n", b"").replace(b"\r", b"")),
                min_size=1, max_size=4))
def test_fuzz_lines_over_the_wire(serial_bridge, terminal, lines):
    lines = [line for line in lines if line.strip(b" \t")]
    for line in lines:
        terminal.write(line + b"\n")
    for _ in lines:
        reply = terminal.read_until(b"\n")
        assert reply.endswith(b"\n"), reply
        assert reply.split(b" ", 1)[0] in (b"OK", b"ERR")
    status = wire.decode_reply_line(type_line(terminal, "status"))
    assert all(f["code"] != "INTERNAL" for f in status["faults"])
    assert serial_bridge.alive()


def test_oversize_line_is_refused(serial_bridge, terminal):
    terminal.write(b"set " + b"bend=1 " * 1000 + b"\n")
    assert terminal.read_until(b"\n").startswith(b"ERR OVERSIZE")
    assert type_line(terminal, "hello").startswith("OK hello")


def test_a_blocked_serial_write_does_not_stall_the_watchdog(tmp_path, read_log):
    """The host stops reading (a hung terminal program): the bridge's replies fill the pty and
    its writes block. The watchdog must still vent on time (it would not with a 1 s write
    timeout). Delays are measured in the bridge's log, on its own clock."""
    import os
    import tty

    from br2lab.rig.harness import BridgeProcess
    master, slave = os.openpty()
    tty.setraw(slave)
    log = tmp_path / "setpoints.jsonl"
    bridge = BridgeProcess(serial=os.ttyname(slave), heartbeat_timeout_s=0.5, log=log)
    try:
        os.write(master, b"arm\nset seq=1 bend=50\n")
        time.sleep(0.2)
        os.set_blocking(master, False)
        end = time.monotonic() + 1.5
        while time.monotonic() < end:  # status lines do not feed the watchdog; never read
            try:
                os.write(master, b"status\n" * 64)
            except BlockingIOError:
                time.sleep(0.005)
        vents = [r for r in read_log(log) if r["cause"] == "fault:LINK_LOST"]
        sets = [r for r in read_log(log) if r["cause"] == "set"]
        assert vents, "no vent within 1.5 s of silence"
        delay = vents[0]["t_mono"] - sets[0]["t_mono"]
        assert 0.5 <= delay <= 0.5 + SLACK_S, delay  # 1.2 s with the old 1 s write timeout
    finally:
        bridge.close()
        os.close(master)
        os.close(slave)
