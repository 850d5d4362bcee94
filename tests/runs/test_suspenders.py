"""Suspenders on the simulated rig with injected faults: a run suspends with its reason,
resumes by itself once the reading has cleared for its sleep, measures the waypoint again, and
ends done with one sample a step; the e-stop ends a suspended run and is never resumed from."""

from __future__ import annotations

import time

import pytest

from br2lab.control.controllers import OpenLoop
from br2lab.control.planner import Planner
from br2lab.rig.rigfile import SuspenderSpec
from br2lab.runs.executor import Executor
from br2lab.runs.suspenders import Suspender
from br2lab.service.schemas import PAPER_WAYPOINTS


def wait_for(predicate, ceiling_s: float = 60.0):
    end = time.monotonic() + ceiling_s
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        time.sleep(0.02)
    raise AssertionError(f"not reached within {ceiling_s} s")


def start(rig, model, *suspenders):
    regulator, digitizer, store = rig
    plan = Planner(model).plan(PAPER_WAYPOINTS[:2], 0.0, method="exact")
    executor = Executor(regulator, digitizer, store, settle_s=0.1, samples_per_step=3,
                        sample_rate_hz=50.0, suspenders=[SuspenderSpec(**s) for s in suspenders])
    run_id = store.create_run(plan={}, load_g=0.0, kind="open_loop", controller={})
    return executor, run_id, plan


def kinds(store, run_id):
    return [e.kind for e in store.events(run_id)]


def assert_done_once_a_step(store, run_id, plan):
    assert store.get_run(run_id)["state"] == "done"
    samples = store.samples(run_id)
    assert [s["step"] for s in samples] == list(range(len(plan.steps)))   # none lost or twice
    for sample in samples:                  # no tip kept at a pose the arm did not reach
        for ch, kpa in sample["applied_kpa"].items():
            assert sample["measured_kpa"][ch] == pytest.approx(kpa, abs=2.0)


SUPPLY = {"watch": "supply", "suspend": 300.0, "resume": 400.0, "sleep_s": 0.3}
SETPOINT = {"watch": "setpoint", "suspend": 5.0, "resume": 2.0, "sleep_s": 0.3}
DIGITIZER = {"watch": "digitizer", "suspend": 1.0, "sleep_s": 0.3}
BRIDGE = {"watch": "bridge", "sleep_s": 0.2}


@pytest.mark.parametrize("suspender", [SUPPLY, SETPOINT], ids=["supply", "setpoint"])
def test_a_supply_dip_suspends_the_run_which_resumes_and_ends_done(rig, model, suspender):
    regulator, _, store = rig
    executor, run_id, plan = start(rig, model, suspender)
    regulator.inject("supply_drop", duration_s=1.5, kpa=5.0)
    executor.start(run_id, OpenLoop(plan))
    wait_for(lambda: "suspended" in kinds(store, run_id))
    assert executor.wait(120)
    assert_done_once_a_step(store, run_id, plan)
    events = {e.kind: e.data for e in store.events(run_id)}
    assert events["suspended"]["reason"].startswith(suspender["watch"] + ":")
    assert events["resumed"]["suspended_s"] >= suspender["sleep_s"]
    states = [e.data.get("state") for e in store.events(run_id) if e.kind == "state"]
    assert "suspended" in states and "paused" not in states


@pytest.mark.parametrize("fault", ["silent", "garbage"])
def test_a_digitizer_gone_silent_or_wild_suspends_the_run(rig, model, fault):
    _, digitizer, store = rig
    digitizer.timeout_s = 0.05
    executor, run_id, plan = start(rig, model, DIGITIZER)
    digitizer.inject(fault, duration_s=1.0)
    executor.start(run_id, OpenLoop(plan))
    assert executor.wait(120)
    assert "suspended" in kinds(store, run_id) and "resumed" in kinds(store, run_id)
    assert_done_once_a_step(store, run_id, plan)
    for sample in store.samples(run_id):
        assert max(abs(v) for v in sample["raw"][0]) < 1.0        # no garbage kept


def test_a_bridge_reboot_suspends_reconnects_and_ends_done(rig, model):
    regulator, _, store = rig
    executor, run_id, plan = start(rig, model, BRIDGE)
    boot = regulator.info.boot_id
    regulator.inject("bridge_reboot", after_s=0.15)
    executor.start(run_id, OpenLoop(plan))
    assert executor.wait(120)
    assert regulator.info.boot_id != boot
    assert "resumed" in kinds(store, run_id)
    assert_done_once_a_step(store, run_id, plan)


def test_a_reboot_while_suspended_is_waited_out_too(rig, model):
    regulator, _, store = rig
    executor, run_id, plan = start(rig, model, SUPPLY, BRIDGE)
    regulator.inject("supply_drop", duration_s=1.5, kpa=5.0)
    executor.start(run_id, OpenLoop(plan))
    wait_for(lambda: executor.state == "suspended")
    regulator.inject("bridge_reboot")
    assert executor.wait(120)
    assert_done_once_a_step(store, run_id, plan)
    reasons = [e.data["reason"] for e in store.events(run_id) if e.kind == "suspended"]
    assert any(r.startswith("bridge:") for r in reasons), reasons


def test_without_a_bridge_suspender_a_reboot_interrupts_the_run(rig, model):
    regulator, _, store = rig
    executor, run_id, plan = start(rig, model)
    regulator.inject("bridge_reboot", after_s=0.15)
    executor.start(run_id, OpenLoop(plan))
    assert executor.wait(120)
    run = store.get_run(run_id)
    assert run["state"] == "interrupted" and "restarted" in run["reason"]


def test_the_estop_ends_a_suspended_run_for_good(rig, model):
    regulator, _, store = rig
    executor, run_id, plan = start(rig, model, SUPPLY)
    regulator.inject("supply_drop", duration_s=600.0, kpa=5.0)
    executor.start(run_id, OpenLoop(plan))
    wait_for(lambda: executor.state == "suspended")
    assert executor.snapshot()["suspended"].startswith("supply: ")
    executor.estop_begin("test")
    regulator.estop("test")
    executor.estop("test")
    assert executor.wait(60)
    run = store.get_run(run_id)
    assert run["state"] == "estopped"
    assert "resumed" not in kinds(store, run_id)


def test_a_suspender_needs_its_band_held_and_its_sleep_cleared():
    s = Suspender(SuspenderSpec(watch="supply", suspend=300.0, resume=400.0, hold_s=0.5,
                                sleep_s=1.0))
    assert not s.observe(250.0, 0.0) and not s.observe(250.0, 0.4)   # not yet held 0.5 s
    assert not s.observe(350.0, 0.45)                                # back above: hold restarts
    assert not s.observe(250.0, 0.5) and s.observe(250.0, 1.0)       # held 0.5 s: tripped
    assert s.reason == "supply: 250 kPa, below 300"
    s.observe(350.0, 1.1)                             # inside the band: not yet clearing
    assert not s.cleared(3.0)
    s.observe(450.0, 3.0)
    assert not s.cleared(3.9) and s.cleared(4.0)
    s.observe(390.0, 4.1)                             # fell back into the band: sleep again
    assert not s.cleared(5.0)


@pytest.mark.parametrize("spec, message", [
    ({"watch": "supply", "suspend": 300.0, "resume": 250.0}, "resume = 250 must be >= suspend"),
    ({"watch": "setpoint", "suspend": 5.0, "resume": 8.0}, "resume = 8 must be <= suspend"),
    ({"watch": "digitizer"}, "suspend: a digitizer suspender needs its threshold"),
    ({"watch": "bridge", "suspend": 1.0}, "no suspend or resume"),
])
def test_a_suspender_band_the_wrong_way_round_is_refused(spec, message):
    with pytest.raises(ValueError, match=message):
        SuspenderSpec(**spec)
