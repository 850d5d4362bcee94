"""The simulated rig's readings to watch (the supply, what each regulator reached) and the
faults it takes: a supply drop, a stuck channel, a bridge reboot, a stalled link, a digitizer
gone silent or returning garbage. Real bridge core, real twin, real line encoding."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from br2bridge import protocol as wire
from br2bridge.backends import SimBackend
from br2bridge.calibration import load_calibration
from br2bridge.core import BridgeConfig, BridgeCore, ChannelConfig
from br2lab.rig import BridgeLostError, SimRegulator
from br2lab.rig.digitizer import GARBAGE_M, DigitizerDisconnected, SimDigitizer
from br2lab.rig.regulator import BridgeRestartedError
from tests.br2 import br2_model


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def twin(**kwargs):
    clock = Clock()
    params = dict(tau_s=0.1, hysteresis_kpa=0.0, noise_kpa=0.0, accuracy_fs=0.0)
    params.update(kwargs)
    return SimBackend(["bend", "rot1"], {"bend": 1.0, "rot1": 1.0}, clock=clock, **params), clock


def test_no_regulator_reaches_above_its_supply():
    backend, clock = twin(supply_kpa=50.0)
    backend.write_volts({"bend": 0.5})                    # 90 kPa asked for
    clock.t = 2.0
    assert backend.true_kpa()["bend"] == pytest.approx(50.0, abs=0.01)
    assert backend.read_supply_kpa() == pytest.approx(50.0)


def test_a_supply_drop_caps_the_output_for_its_duration_only():
    backend, clock = twin()
    backend.write_volts({"bend": 0.5, "rot1": 0.1})       # 90 and 18 kPa
    backend.drop_supply(1.0, 1.0, 40.0)
    clock.t = 0.99
    assert backend.true_kpa()["bend"] == pytest.approx(90.0, abs=0.01)
    clock.t = 1.95                                        # 9.5 time constants into the drop
    reached = backend.true_kpa()
    assert reached["bend"] == pytest.approx(40.0, abs=0.01)
    assert reached["rot1"] == pytest.approx(18.0, abs=0.01)   # below the supply: unaffected
    assert backend.read_supply_kpa() == pytest.approx(40.0)
    clock.t = 3.5
    assert backend.true_kpa()["bend"] == pytest.approx(90.0, abs=0.01)
    assert backend.read_supply_kpa() == pytest.approx(600.0)


def test_the_lag_is_integrated_across_the_drop_edges():
    """One read after the drop ended gives what reads all through it would have given."""
    a, clock_a = twin()
    b, clock_b = twin()
    for backend in (a, b):
        backend.write_volts({"bend": 0.5})
        backend.drop_supply(0.5, 0.3, 20.0)
    for t in np.arange(0.01, 1.2, 0.01):
        clock_a.t = t
        a.true_kpa()
    clock_b.t = clock_a.t
    assert b.true_kpa()["bend"] == pytest.approx(a.true_kpa()["bend"], rel=1e-9)
    expect = 90.0 * (1 - math.exp(-5.0))                  # rise to 90 by 0.5 s
    expect = 20.0 + (expect - 20.0) * math.exp(-3.0)      # fall to 20 over 0.3 s
    expect = 90.0 + (expect - 90.0) * math.exp(-(clock_a.t - 0.8) / 0.1)
    assert a.true_kpa()["bend"] == pytest.approx(expect, rel=1e-9)


def test_a_stuck_channel_holds_what_it_had_reached():
    backend, clock = twin()
    backend.write_volts({"bend": 0.5})
    clock.t = 1.0
    held = backend.true_kpa()["bend"]
    backend.stick("bend", 1.0, 2.0)
    backend.write_volts({"bend": 0.0})                    # even a vent is not followed
    clock.t = 2.5
    assert backend.true_kpa()["bend"] == pytest.approx(held)
    clock.t = 4.0
    assert backend.true_kpa()["bend"] < 1.0               # following again: vented
    with pytest.raises(ValueError, match="no channel 'tip'"):
        backend.stick("tip", 0.0)


def test_status_reports_the_supply_in_both_encodings():
    backend, clock = twin(supply_kpa=480.0)
    cal = load_calibration(None)
    core = BridgeCore(BridgeConfig([ChannelConfig("bend", 172.36, cal),
                                    ChannelConfig("rot1", 193.05, cal)]), backend, clock=clock)
    core.start()
    reply = wire.decode_json(core.handle_json(b'{"v": 1, "id": 1, "op": "status"}'),
                             max_bytes=wire.MAX_REPLY_BYTES)
    assert reply["supply_kpa"] == pytest.approx(480.0)
    line = core.handle_line(b"status")
    assert b" supply_kpa=480.0 " in line
    assert wire.decode_reply_line(line)["supply_kpa"] == pytest.approx(480.0)


def test_a_bridge_without_a_supply_sensor_reports_none():
    class NoSensor(SimBackend):
        read_supply_kpa = None

    cal = load_calibration(None)
    core = BridgeCore(BridgeConfig([ChannelConfig("bend", 172.36, cal)]),
                      NoSensor(["bend"], {"bend": 1.0}))
    core.start()
    line = core.handle_line(b"status")
    assert b" supply_kpa=- " in line
    assert wire.decode_reply_line(line)["supply_kpa"] is None


@pytest.fixture
def sim():
    reg = SimRegulator(noise_kpa=0.0, accuracy_fs=0.0, hysteresis_kpa=0.0, tau_s=0.02)
    reg.connect()
    reg.arm()
    yield reg
    reg.shutdown()


def wait_for(predicate, ceiling_s: float = 30.0, period_s: float = 0.02):
    """Poll until ``predicate()`` is truthy (a generous ceiling: the machine may be loaded)."""
    end = time.monotonic() + ceiling_s
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        time.sleep(period_s)
    raise AssertionError("condition not reached within %g s" % ceiling_s)


def test_the_host_reads_the_supply_and_sees_a_channel_fall_short(sim):
    sim.set({"bend": 100.0})
    wait_for(lambda: abs(sim.read().kpa["bend"] - 100.0) < 1.0)
    assert sim.read().supply_kpa == pytest.approx(600.0)
    sim.inject("supply_drop", duration_s=60.0, kpa=60.0)
    reading = wait_for(lambda: (r := sim.read()).supply_kpa < 100 and r.kpa["bend"] < 61 and r)
    assert reading.supply_kpa == pytest.approx(60.0)
    assert reading.commanded_kpa["bend"] == pytest.approx(100.0)   # the DAC still asks for 100
    assert sim.status().supply_kpa == pytest.approx(60.0)


def test_a_stuck_channel_does_not_follow_a_new_setpoint(sim):
    sim.set({"bend": 50.0})
    wait_for(lambda: abs(sim.read().kpa["bend"] - 50.0) < 1.0)
    sim.inject("stuck_channel", channel="bend", duration_s=60.0)
    sim.set({"bend": 120.0})
    time.sleep(0.3)                                      # 15 time constants
    assert sim.read().kpa["bend"] == pytest.approx(50.0, abs=1.0)


def test_a_reboot_is_a_new_boot_id_vented_and_disarmed(sim):
    sim.set({"bend": 50.0})
    boot = sim.info.boot_id
    sim.inject("bridge_reboot")
    with pytest.raises(BridgeRestartedError, match="restarted"):
        sim.status()
    info = sim.connect()
    assert info.boot_id != boot
    status = sim.status()
    assert (status.state, status.last_seq, status.applied_kpa["bend"]) == ("SAFE", 0, 0.0)
    sim.arm()
    assert sim.set({"bend": 30.0}).seq == 1


def test_a_short_stall_delays_a_request_a_long_one_loses_the_bridge(sim):
    sim.inject("link_stall", duration_s=0.3)
    t0 = time.monotonic()
    sim.status()
    assert time.monotonic() - t0 >= 0.25
    sim.inject("link_stall", duration_s=5.0)
    with pytest.raises(BridgeLostError, match="did not answer within 1.00 s"):
        sim.status()
    assert sim.lost is not None


def test_an_unknown_fault_is_named():
    reg = SimRegulator()
    try:
        with pytest.raises(ValueError, match="kind: 'flood' is not a simulated fault"):
            reg.inject("flood")
        with pytest.raises(ValueError, match="duration_s > 0"):
            reg.inject("supply_drop", duration_s=0.0)
    finally:
        reg.shutdown()


def test_the_digitizer_goes_silent_then_returns_garbage_then_recovers(sim):
    digitizer = SimDigitizer(sim, br2_model(), noise_m=0.0, timeout_s=0.05)
    good = np.array(digitizer.read().tip_m)
    assert np.linalg.norm(good) < 1.0
    digitizer.inject("silent", duration_s=0.3)
    with pytest.raises(DigitizerDisconnected, match="no answer within 0.05 s"):
        digitizer.read()

    def answers():
        try:
            return digitizer.read()
        except DigitizerDisconnected:
            return None

    wait_for(answers)                                    # silent for a while only
    digitizer.inject("garbage", duration_s=0.5)
    bad = np.array(digitizer.read().tip_m)
    assert np.all(np.abs(bad) <= GARBAGE_M) and np.linalg.norm(bad - good) > 0.05
    wait_for(lambda: np.allclose(digitizer.read().tip_m, good, atol=1e-4))
    with pytest.raises(ValueError, match="kind: 'smoke'"):
        digitizer.inject("smoke")
