"""The executor's own safety on the simulated rig and a real run store: its e-stop latch, and
every setpoint stored before it is sent."""

from __future__ import annotations

import time

import pytest

from br2lab.control.controllers import OpenLoop
from br2lab.control.planner import Planner
from br2lab.rig.regulator import SimRegulator
from br2lab.runs.executor import Executor, RigBusy
from br2lab.runs.store import RunStore
from br2lab.service.schemas import PAPER_WAYPOINTS
from tests.br2 import br2_model


@pytest.fixture(scope="module")
def plan():
    return Planner(br2_model()).plan(PAPER_WAYPOINTS[:2], method="exact")


@pytest.fixture
def rig(tmp_path):
    store = RunStore(tmp_path / "runs.sqlite3")
    regulator = SimRegulator()
    regulator.connect()
    yield regulator, store
    regulator.shutdown()
    store.close()


def run_in(store, plan) -> int:
    return store.create_run(plan=plan.to_dict(), load_g=plan.load_g, method=plan.method)


def wait_idle(executor, timeout_s: float = 30.0) -> None:
    assert executor.wait(timeout_s), "the run did not end"


def test_an_estop_latches_the_executor_until_cleared(rig, plan):
    regulator, store = rig
    executor = Executor(regulator, None, store, settle_s=0.0, samples_per_step=1,
                        sample_rate_hz=50.0)
    executor.estop("latched while idle")
    assert executor.state == "faulted"
    with pytest.raises(RigBusy, match="faulted"):
        executor.start(run_in(store, plan), OpenLoop(plan))
    executor.clear_fault()
    assert executor.state == "idle"
    executor.start(run_in(store, plan), OpenLoop(plan))
    wait_idle(executor)
    assert executor.state == "done"


def test_an_estop_mid_run_fails_it_faulted_and_stays_latched(rig, plan):
    regulator, store = rig
    executor = Executor(regulator, None, store, settle_s=0.05, samples_per_step=1,
                        sample_rate_hz=50.0)
    run_id = run_in(store, plan)
    executor.start(run_id, OpenLoop(plan))
    end = time.monotonic() + 30
    while not store.setpoints(run_id):
        assert time.monotonic() < end
        time.sleep(0.005)
    executor.estop_begin("mid-run")          # told before the vent, as the service does
    regulator.estop("mid-run")
    executor.estop("mid-run")
    wait_idle(executor)
    assert executor.state == "faulted"
    run = store.get_run(run_id)
    assert run["state"] == "estopped" and "e-stop: mid-run" in run["reason"]
    assert run["n_setpoints"] < len(plan.steps)
    with pytest.raises(RigBusy):
        executor.start(run_in(store, plan), OpenLoop(plan))


def test_from_an_estops_begin_the_run_sends_nothing_more_and_waits_for_its_record(rig, plan):
    """Between the e-stop's first half (``estop_begin``) and its record (``estop``), with the
    bridge not yet vented, the run sends no further setpoint, holds the rig (``estopping``)
    and ends ``estopped`` once the e-stop is recorded."""
    regulator, store = rig
    executor = Executor(regulator, None, store, settle_s=0.01, samples_per_step=1,
                        sample_rate_hz=50.0)
    run_id = run_in(store, plan)
    executor.start(run_id, OpenLoop(plan))
    end = time.monotonic() + 30
    while not store.setpoints(run_id):
        assert time.monotonic() < end
        time.sleep(0.005)
    executor.estop_begin("begun")
    time.sleep(0.5)                  # a run that went on sends a step every 0.01 s meanwhile
    sent = len(store.setpoints(run_id))
    assert executor.state == "estopping" and executor.busy, executor.state
    assert sent < len(plan.steps) and store.get_run(run_id)["state"] == "running"
    executor.estop("recorded")
    wait_idle(executor)
    run = store.get_run(run_id)
    assert run["state"] == "estopped" and run["reason"] == "e-stop: recorded", run
    assert run["n_setpoints"] == sent                      # nothing after the begin


def test_every_setpoint_is_stored_before_it_is_sent(rig, plan):
    """A regulator that looks in the store at each set: the row must already be there (a crash
    between sending and storing would hide a pressure that reached the arm)."""
    regulator, store = rig
    seen = []

    class Watched:
        def __init__(self, inner):
            self.inner = inner

        def __getattr__(self, name):
            return getattr(self.inner, name)

        def set(self, kpa, **kw):
            rows = store.setpoints(run_id)
            seen.append((dict(kpa), rows[-1] if rows else None, len(rows)))
            return self.inner.set(kpa, **kw)

    executor = Executor(Watched(regulator), None, store, settle_s=0.0, samples_per_step=1,
                        sample_rate_hz=50.0)
    run_id = run_in(store, plan)
    executor.start(run_id, OpenLoop(plan))
    wait_idle(executor)
    assert executor.state == "done" and len(seen) == len(plan.steps)
    for i, (kpa, row, n_rows) in enumerate(seen):
        assert n_rows == i + 1, f"step {i} was sent before it was stored"
        assert row["step"] == i and row["applied"] == {}            # stored, not yet confirmed
        assert (row["bend_kpa"], row["rot1_kpa"], row["rot2_kpa"]) == (
            kpa["bend"], kpa["rot1"], kpa["rot2"])
