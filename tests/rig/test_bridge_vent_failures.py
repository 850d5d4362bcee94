"""A vent the DAC refused is not a vent: the bridge says so, keeps trying, and the host hears it.

The backend here is the sim twin with a switch that makes its next N writes fail (a transient
FPGA error); the clock is the test's. What the DAC really holds is ``backend.volts()``.
"""

from __future__ import annotations

import json
import threading

import pytest

from br2bridge import protocol as wire
from br2bridge.backends import BackendError, SimBackend
from br2bridge.calibration import NominalCalibration
from br2bridge.core import BridgeConfig, BridgeCore, ChannelConfig, SetpointLog
from br2lab.physics.arm import LEGACY_ARM, load_arm
from br2lab.rig import BridgeError, SimRegulator
from br2lab.rig.regulator import VentFailedError

MAX_KPA = {c: float(k) for c, k in zip(load_arm(LEGACY_ARM).channel_names,
                                         load_arm(LEGACY_ARM).limits_kpa)}
"""The BR²'s channels and limits, from its arm file (what the bridge's default carries)."""


class Clock:
    def __init__(self, t: float = 100.0):
        self.t = t

    def __call__(self) -> float:
        return self.t


class FlakyBackend(SimBackend):
    """The twin, whose next ``fail`` writes raise BackendError (nothing reaches the DAC)."""

    fail = 0

    def write_volts(self, volts, now=None):
        if self.fail:
            self.fail -= 1
            raise BackendError("transient FPGA error")
        super().write_volts(volts, now)


class FullDiskLog(SetpointLog):
    """A setpoint log whose file writes fail (disk full) after ``ok`` records."""

    def __init__(self, ok: int):
        super().__init__()
        self.ok = ok

    def record(self, *args, **kwargs):
        if self.ok <= 0:
            raise OSError(28, "No space left on device")
        self.ok -= 1
        super().record(*args, **kwargs)


def make(log=None, timeout=1.0):
    clock = Clock()
    channels = [ChannelConfig(n, MAX_KPA[n], NominalCalibration()) for n in MAX_KPA]
    backend = FlakyBackend(list(MAX_KPA), {c.name: c.volts_max for c in channels}, clock=clock,
                           noise_kpa=0.0)
    core = BridgeCore(BridgeConfig(channels, timeout), backend, clock=clock, log=log)
    core.start()
    return core, clock, backend


def req(core, op, **fields):
    return json.loads(core.handle_json(wire.encode_json(wire.request(op, id=1, **fields))))


def armed_at_150(log=None):
    core, clock, backend = make(log)
    req(core, "arm")
    assert req(core, "set", seq=1, kpa={"bend": 150.0})["ok"]
    return core, clock, backend


def test_failed_watchdog_vent_is_reported_as_it_is_and_retried_every_tick():
    core, clock, backend = armed_at_150()
    on_dac = backend.volts()["bend"]
    backend.fail = 2  # the watchdog's vent and the first retry fail
    clock.t += 1.5
    core.tick()
    assert core.state == "FAULT" and core.vent_pending
    assert {f["code"] for f in core.faults} == {"LINK_LOST", "BACKEND"}
    status = req(core, "status")
    # status tells the truth: the volts are still on the DAC, and a vent is pending
    assert backend.volts()["bend"] == on_dac > 0
    assert status["volts"]["bend"] == on_dac and status["applied_kpa"]["bend"] == 150.0
    assert status["vent_pending"] is True
    clock.t += 0.005
    core.tick()
    assert backend.volts()["bend"] == on_dac  # second failure
    clock.t += 0.005
    assert core.tick() is True  # the second retry succeeds: a state change worth publishing
    assert backend.volts() == {"bend": 0.0, "rot1": 0.0, "rot2": 0.0}
    status = req(core, "status")
    assert status["vent_pending"] is False and status["applied_kpa"]["bend"] == 0.0
    assert status["state"] == "FAULT"  # still latched until an explicit clear
    assert sum(f["code"] == "BACKEND" for f in core.faults) == 1  # not one per retry
    assert core.log.records[-1]["volts"]["bend"] == 0.0


@pytest.mark.parametrize("op", ["vent", "estop"])
def test_vent_and_estop_whose_write_failed_reply_backend(op):
    core, clock, backend = armed_at_150()
    backend.fail = 1
    reply = req(core, op)
    assert reply["ok"] is False and reply["error"] == "BACKEND", reply
    assert reply["state"] == "FAULT" and "vent" in reply["message"]
    assert backend.volts()["bend"] > 0 and core.vent_pending
    # the next request's attempt (or the next tick) vents
    again = req(core, op)
    assert again["ok"] is True and backend.volts()["bend"] == 0.0 and not core.vent_pending


def test_clear_is_refused_while_a_vent_is_pending():
    core, clock, backend = armed_at_150()
    backend.fail = 2
    req(core, "estop")
    reply = req(core, "clear")
    assert reply["ok"] is False and reply["error"] == "BACKEND" and core.state == "FAULT"
    assert req(core, "clear")["ok"] and core.state == "SAFE"


def test_a_full_disk_is_not_a_failed_vent():
    core, clock, backend = armed_at_150(log=FullDiskLog(ok=2))  # boot and set logged
    reply = req(core, "vent")
    assert reply["ok"] is True and reply["state"] == "SAFE", reply
    assert backend.volts()["bend"] == 0.0 and not core.vent_pending
    assert req(core, "status")["log_errors"] == 1
    clock.t += 0.01
    assert req(core, "estop")["ok"]


def test_shutdown_retries_a_failed_vent():
    core, clock, backend = armed_at_150()
    backend.fail = 2
    core.shutdown("exit")
    assert backend.volts()["bend"] == 0.0


def test_host_raises_when_the_bridge_could_not_vent():
    """While the DAC refuses every write, each vent and e-stop raises; once it takes writes
    again, the e-stop goes through. (Failing a counted number of writes raced the bridge's
    tick, which retries a pending vent on its own: in CI the tick took the second failure.)"""
    reg = SimRegulator(noise_kpa=0.0)
    try:
        reg.connect()
        reg.arm()
        reg.set({"bend": 100.0})
        orig = reg.backend.write_volts
        failing = threading.Event()
        failing.set()

        def flaky(volts, now=None):
            if failing.is_set():
                raise BackendError("transient FPGA error")
            return orig(volts, now)

        reg.backend.write_volts = flaky
        with pytest.raises(VentFailedError) as err:
            reg.vent()
        assert isinstance(err.value, BridgeError) and err.value.code == "BACKEND"
        with pytest.raises(VentFailedError):
            reg.estop("button")
        failing.clear()
        assert reg.estop("button").state == "FAULT"
        assert reg.backend.volts()["bend"] == 0.0
    finally:
        reg.shutdown()
