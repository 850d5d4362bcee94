"""The bridge as a separate process on a loopback ZeroMQ port, driven by ``ZmqRegulator``.

Faults on purpose: the bridge killed mid-stream, the host killed or silent, hostile bytes, and
setpoints over the limit with and without the host's own check. Vent delays are measured on the
bridge's own clock (its log and fault times) and must fall within the heartbeat timeout plus
0.3 s (the bench measures the real figure, a few ms); host-side loss times get 0.5 s past their
bound. Timing assertions are about the safety rules, never about speed.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import textwrap
import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from br2bridge import protocol as wire
from br2lab.rig import BridgeError, BridgeLostError, ChannelLimits, LimitError, ZmqRegulator
from br2lab.rig.harness import BridgeProcess
from br2lab.rig.regulator import BridgeRestartedError

SLACK_S = 0.3
"""Allowance past the 0.5 s heartbeat timeout for a vent, measured on the bridge's own clock
(its loop ticks every 5 ms; the rest is scheduling on a loaded two-core machine)."""

HOST_SLACK_S = 0.5
"""Allowance past the host's bounded loss time, measured on the host's clock (thread wake-ups,
socket reopens)."""


def connect(endpoint, **kwargs) -> ZmqRegulator:
    reg = ZmqRegulator(endpoint, **kwargs)
    reg.connect()
    return reg


def test_session_hello_arm_set_status_vent(zmq_bridge, raw):
    reg = connect(zmq_bridge.endpoint)
    try:
        info = reg.info
        assert info.protocol == 1 and info.backend == "sim" and info.boot_id == zmq_bridge.boot_id
        assert info.channels == ("bend", "rot1", "rot2") and info.heartbeat_timeout_s == 0.5
        assert reg.arm().state == "ARMED"
        applied = reg.set({"bend": 60.0, "rot1": 30.0})
        assert applied.applied_kpa == {"bend": 60.0, "rot1": 30.0, "rot2": 0.0}
        assert applied.volts["bend"] == pytest.approx(60 / 180, abs=1e-9)
        assert applied.seq == 1 and not applied.duplicate
        # the heartbeat thread keeps it armed well past the 0.5 s timeout
        time.sleep(1.2)
        status = reg.status()
        assert status.state == "ARMED" and status.heartbeat_age_s < 0.5
        reading = reg.read()
        assert reading.kpa["bend"] == pytest.approx(60.0, abs=12.0)  # the twin's static error
        assert reg.vent().state == "SAFE"
        assert raw.request("status")["applied_kpa"] == {"bend": 0.0, "rot1": 0.0, "rot2": 0.0}
    finally:
        reg.close()


def test_telemetry_is_published(zmq_bridge):
    import zmq
    sub = zmq.Context.instance().socket(zmq.SUB)
    sub.setsockopt(zmq.LINGER, 0)
    sub.setsockopt(zmq.SUBSCRIBE, wire.TELEMETRY_TOPIC)
    sub.connect(zmq_bridge.pub_endpoint)
    try:
        assert sub.poll(3000), "no telemetry within 3 s"
        status = wire.decode_telemetry(sub.recv())
        assert status["op"] == "status" and status["boot"] == zmq_bridge.boot_id
        assert status["state"] == "SAFE"
    finally:
        sub.close(0)


def test_over_limit_refused_at_host_then_at_bridge_when_bypassed(zmq_bridge, raw):
    reg = connect(zmq_bridge.endpoint)
    try:
        reg.arm()
        reg.set({"bend": 10.0})
        with pytest.raises(LimitError, match=r"bend_kpa = 172\.4 kPa is outside"):
            reg.set({"bend": 172.4})
        with pytest.raises(LimitError):
            reg.set({"rot1": float("nan")})
        assert raw.request("status")["last_seq"] == 1  # nothing reached the bridge
        # bypass the host's check: the same request the driver would send, straight down
        with pytest.raises(BridgeError) as err:
            reg._call("set", seq=2, kpa={"bend": 180.0})
        assert err.value.code == "LIMIT" and "172.36" in err.value.bridge_message
        status = raw.request("status")
        assert status["applied_kpa"]["bend"] == 10.0 and status["state"] == "ARMED"
    finally:
        reg.close()


def test_host_takes_the_stricter_of_its_and_the_bridges_limits(tmp_path):
    with BridgeProcess(zmq="tcp://127.0.0.1:*", extra=["--limit", "bend=100"]) as bridge:
        reg = connect(bridge.endpoint, limits=ChannelLimits({"bend": 150.0, "rot1": 193.05,
                                                             "rot2": 193.05}))
        try:
            assert reg.limits.limits_kpa["bend"] == 100.0
            reg.arm()
            with pytest.raises(LimitError, match=r"\[0, 100\]"):
                reg.set({"bend": 120.0})
        finally:
            reg.close()


def test_bridge_killed_mid_stream_is_reported_within_the_timeout(zmq_bridge):
    reg = connect(zmq_bridge.endpoint, request_timeout_s=0.2, retries=2)
    bound = 0.2 * 3
    try:
        reg.arm()
        sent = 0
        with pytest.raises(BridgeLostError) as err:
            while True:
                reg.set({"bend": float(sent % 100)})
                sent += 1
                if sent == 50:
                    zmq_bridge.kill()
                    t_kill = time.monotonic()
        elapsed = time.monotonic() - t_kill
        assert sent == 50
        assert elapsed <= bound + HOST_SLACK_S, elapsed
        assert "did not answer within 0.60 s" in str(err.value)
        assert reg.lost is not None
        with pytest.raises(BridgeLostError, match="connect"):  # the session is over
            reg.set({"bend": 1.0})
    finally:
        reg.close()


def test_idle_host_notices_a_dead_bridge_through_its_heartbeats(zmq_bridge):
    reg = connect(zmq_bridge.endpoint, request_timeout_s=0.1, retries=1)
    try:
        zmq_bridge.kill()
        end = time.monotonic() + 0.2 * 2 + 0.25 + HOST_SLACK_S
        while reg.lost is None and time.monotonic() < end:
            time.sleep(0.02)
        assert isinstance(reg.lost, BridgeLostError)
        with pytest.raises(BridgeLostError):
            reg.status()
    finally:
        reg.close()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_bridge_restarted_is_not_mistaken_for_the_same_session(tmp_path):
    endpoint = f"tcp://127.0.0.1:{_free_port()}"
    first = BridgeProcess(zmq=endpoint)
    reg = connect(endpoint, request_timeout_s=0.5, retries=6)
    try:
        reg.arm()
        reg.set({"bend": 50.0})
        first.kill()
        second = BridgeProcess(zmq=endpoint)
        try:
            with pytest.raises(BridgeRestartedError, match="restarted"):
                reg.set({"bend": 51.0})
            # the new bridge booted vented and disarmed, and stays so
            raw_reply = json.loads(_raw_once(endpoint, wire.request("status", id=1)))
            assert raw_reply["state"] == "SAFE" and raw_reply["applied_kpa"]["bend"] == 0.0
            info = reg.connect()  # starting over is explicit
            assert info.boot_id == second.boot_id
        finally:
            reg.close()
            second.close()
    finally:
        first.close()


def _raw_once(endpoint, obj) -> bytes:
    import zmq
    sock = zmq.Context.instance().socket(zmq.DEALER)
    sock.setsockopt(zmq.LINGER, 0)
    sock.connect(endpoint)
    try:
        sock.send(wire.encode_json(obj))
        assert sock.poll(3000)
        return sock.recv()
    finally:
        sock.close(0)


def test_silent_host_is_vented_within_the_heartbeat_timeout(zmq_bridge, raw, read_log):
    """The host hangs (no heartbeats, socket still open): measured in the bridge's clock from
    the last set it applied to the vent."""
    reg = connect(zmq_bridge.endpoint)
    try:
        reg.arm()
        applied = reg.set({"bend": 120.0, "rot2": 60.0})
        reg._stop_heartbeats()  # the host's loop hangs here
        status = raw.wait_for(lambda r: r["state"] == "FAULT", timeout_s=0.5 + 3.0)
        fault = status["faults"][0]
        assert fault["code"] == "LINK_LOST"
        delay = fault["t_ms"] / 1000.0 - applied.t_bridge_s
        assert 0.5 <= delay <= 0.5 + SLACK_S, delay
        assert status["applied_kpa"] == {"bend": 0.0, "rot1": 0.0, "rot2": 0.0}
        assert status["volts"] == {"bend": 0.0, "rot1": 0.0, "rot2": 0.0}
        vent = [r for r in read_log(zmq_bridge.log_path) if r["cause"] == "fault:LINK_LOST"]
        assert vent and vent[0]["t_mono"] == pytest.approx(fault["t_ms"] / 1000.0, abs=0.002)
        # latched: the host's next set is refused until an explicit clear
        with pytest.raises(BridgeError) as err:
            reg.set({"bend": 10.0})
        assert err.value.code == "FAULTED"
        assert reg.clear_fault().state == "SAFE"
    finally:
        reg.close()


HOST_SCRIPT = textwrap.dedent("""
    import sys, time
    from br2lab.rig import ZmqRegulator
    reg = ZmqRegulator(sys.argv[1])
    reg.connect()
    reg.arm()
    applied = reg.set({"bend": 100.0, "rot1": 50.0})
    print("armed", applied.t_bridge_s, flush=True)
    while True:
        time.sleep(1)
""")


def test_killed_host_is_vented_within_the_heartbeat_timeout(zmq_bridge, raw, tmp_path):
    script = tmp_path / "host.py"
    script.write_text(HOST_SCRIPT)
    host = subprocess.Popen([sys.executable, str(script), zmq_bridge.endpoint],
                            stdout=subprocess.PIPE, text=True, cwd=os.getcwd())
    try:
        line = host.stdout.readline()
        assert line.startswith("armed"), line
        time.sleep(1.0)  # twice the timeout: alive, heartbeating, still armed
        assert raw.request("status")["state"] == "ARMED"
        os.kill(host.pid, signal.SIGKILL)
        t_kill = time.monotonic()  # CLOCK_MONOTONIC: the bridge's clock too
        status = raw.wait_for(lambda r: r["state"] == "FAULT", timeout_s=0.5 + 3.0)
        fault = status["faults"][0]
        delay = fault["t_ms"] / 1000.0 - t_kill
        assert fault["code"] == "LINK_LOST"
        assert 0.0 < delay <= 0.5 + SLACK_S, delay
        assert status["applied_kpa"] == {"bend": 0.0, "rot1": 0.0, "rot2": 0.0}
    finally:
        host.kill()
        host.wait(timeout=10)
        host.stdout.close()


def test_sigterm_vents_before_exit(zmq_bridge, raw, read_log):
    raw.request("arm")
    assert raw.request("set", seq=1, kpa={"bend": 80.0})["ok"]
    assert zmq_bridge.terminate() == 0
    records = read_log(zmq_bridge.log_path)
    assert records[0]["cause"] == "boot" and records[1]["cause"] == "set"
    assert records[-1]["cause"] == "signal:SIGTERM" and records[-1]["volts"]["bend"] == 0.0
    assert "vented" in zmq_bridge.stderr_text()


def test_estop_uses_its_own_socket_and_latches(zmq_bridge, raw):
    reg = connect(zmq_bridge.endpoint)
    try:
        reg.arm()
        reg.set({"rot1": 90.0})
        status = reg.estop("test e-stop")
        assert status.state == "FAULT" and status.faults[0].code == "ESTOP"
        assert status.applied_kpa["rot1"] == 0.0
        with pytest.raises(BridgeError):
            reg.arm()
        reg.clear_fault()
        assert reg.arm().state == "ARMED"
    finally:
        reg.close()


# -- hostile traffic over the wire ----------------------------------------------------------------

@pytest.mark.parametrize("frames, code", [
    ([b"garbage"], "MALFORMED"),
    ([b'{"v": 1, "op": "set", "seq": 1, "kpa": {"bend": 1e999}}'], "BAD_FIELD"),
    ([b'{"v": 1, "op": "hello"}', b"second frame"], "MALFORMED"),
    ([b"x" * 5000], "OVERSIZE"),
    ([b'{"v": 99, "op": "hello"}'], "VERSION"),
    ([b'{"v": 1, "op": "__class__"}'], "UNKNOWN_OP"),
    ([b"\x80\x04\x95pickle"], "MALFORMED"),
])
def test_hostile_frames_get_error_replies(zmq_bridge, raw, frames, code):
    reply = raw.send_frames(frames)
    assert reply is not None and reply["ok"] is False and reply["error"] == code
    assert raw.request("hello")["ok"]


def test_giant_message_is_dropped_and_the_bridge_lives_on(zmq_bridge, raw_client):
    giant = raw_client(zmq_bridge.endpoint)
    assert giant.send_bytes(b"{" * 200_000, timeout_s=0.5) is None  # libzmq cut the peer off
    assert zmq_bridge.alive()
    assert raw_client(zmq_bridge.endpoint).request("hello")["ok"]


def test_req_socket_peer_is_served(zmq_bridge):
    import zmq
    sock = zmq.Context.instance().socket(zmq.REQ)
    sock.setsockopt(zmq.LINGER, 0)
    sock.connect(zmq_bridge.endpoint)
    try:
        sock.send(wire.encode_json(wire.request("hello", id="req-1")))
        assert sock.poll(3000)
        reply = json.loads(sock.recv())
        assert reply["ok"] and reply["id"] == "req-1"
    finally:
        sock.close(0)


@settings(max_examples=60, deadline=None, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(payload=st.one_of(
    st.binary(max_size=300),
    st.dictionaries(st.sampled_from(["v", "op", "id", "seq", "kpa", "ttl_ms", "x"]),
                    st.one_of(st.integers(), st.floats(allow_nan=False), st.text(max_size=8),
                              st.none(), st.dictionaries(st.text(max_size=5),
                                                         st.floats(allow_nan=False),
                                                         max_size=3)),
                    max_size=6).map(lambda d: json.dumps(d).encode())))
def test_fuzz_over_the_wire(zmq_bridge, raw, payload):
    reply = raw.send_bytes(payload)
    assert reply is not None, "no reply"
    assert reply["state"] in wire.STATES and (reply["ok"] or reply["error"] in wire.ErrorCode.ALL)
    status = raw.request("status")
    assert all(f["code"] != "INTERNAL" for f in status["faults"])
    assert all(v <= 1.0725 for v in status["volts"].values())


def test_estop_reaches_a_bridge_this_host_never_connected_to(zmq_bridge, raw):
    raw.request("arm")
    raw.request("set", seq=1, kpa={"bend": 90.0})
    status = ZmqRegulator(zmq_bridge.endpoint).estop("from a second console")
    assert status.state == "FAULT"
    after = raw.request("status")
    assert after["applied_kpa"]["bend"] == 0.0 and after["faults"][0]["code"] == "ESTOP"


def test_estop_on_a_dead_bridge_raises_lost(zmq_bridge):
    reg = connect(zmq_bridge.endpoint, request_timeout_s=0.1, retries=1)
    try:
        zmq_bridge.kill()
        with pytest.raises(BridgeLostError):
            reg.estop("too late")
    finally:
        reg.close()


SIGNALS_THAT_TERMINATE = ["SIGQUIT", "SIGUSR1", "SIGUSR2", "SIGALRM", "SIGVTALRM", "SIGPROF",
                          "SIGXCPU", "SIGXFSZ", "SIGPWR"]


def test_every_catchable_terminating_signal_is_handled():
    from br2bridge.__main__ import terminating_signals
    handled = {s.name if hasattr(s, "name") else s for s in terminating_signals()}
    for name in ["SIGTERM", "SIGINT", "SIGHUP"] + SIGNALS_THAT_TERMINATE:
        if hasattr(signal, name):
            assert getattr(signal, name) in terminating_signals(), name
    assert signal.SIGKILL not in terminating_signals() and signal.SIGSTOP not in handled
    assert signal.SIGSEGV not in terminating_signals()  # synchronous: cannot be handled safely
    if hasattr(signal, "SIGRTMIN"):
        assert signal.SIGRTMIN in terminating_signals()


@pytest.mark.parametrize("name", ["SIGQUIT", "SIGUSR1", "SIGALRM", "SIGXCPU", "SIGPWR", "SIGRTMIN"])
def test_terminating_signals_vent_before_exit(tmp_path, read_log, raw_client, name):
    sig = getattr(signal, name)
    log = tmp_path / "setpoints.jsonl"
    with BridgeProcess(zmq="tcp://127.0.0.1:*", log=log, heartbeat_timeout_s=30.0) as bridge:
        raw = raw_client(bridge.endpoint)
        raw.request("arm")
        assert raw.request("set", seq=1, kpa={"bend": 80.0})["ok"]
        os.kill(bridge.pid, sig)
        assert bridge.proc.wait(timeout=10) == 0
        records = read_log(log)
        assert records[-1]["cause"] == f"signal:{name}", records[-1]
        assert records[-1]["volts"] == {"bend": 0.0, "rot1": 0.0, "rot2": 0.0}
