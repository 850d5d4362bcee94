"""The executor as one loop over a controller: open loop replays the plan exactly, a controller
that reacts gets each measurement, and every measurement keeps its raw samples and pressures."""

from __future__ import annotations

import numpy as np
import pytest

from br2lab.control.controllers import Measurement, OpenLoop, Setpoint
from br2lab.control.planner import Planner
from br2lab.runs.executor import Executor
from br2lab.service.schemas import PAPER_WAYPOINTS


def _run(store, executor, controller, label=""):
    run_id = store.create_run(plan={}, load_g=0.0, kind=controller.kind,
                              controller=controller.settings(), label=label)
    executor.start(run_id, controller)
    assert executor.wait(60)
    return run_id


def test_open_loop_applies_the_plan_step_by_step(rig, model):
    regulator, digitizer, store = rig
    plan = Planner(model).plan(PAPER_WAYPOINTS[:2], 0.0, method="exact")
    executor = Executor(regulator, digitizer, store, settle_s=0.05, samples_per_step=3,
                        sample_rate_hz=50.0)
    run_id = _run(store, executor, OpenLoop(plan))
    assert store.get_run(run_id)["state"] == "done"
    setpoints = store.setpoints(run_id)
    assert [s["step"] for s in setpoints] == list(range(len(plan.steps)))
    assert [s["plan_step"] for s in setpoints] == list(range(len(plan.steps)))
    assert [s["kind"] for s in setpoints] == [s.kind for s in plan.steps]
    for stored, planned in zip(setpoints, plan.steps):
        assert (stored["bend_kpa"], stored["rot1_kpa"], stored["rot2_kpa"]) == (
            planned.kpa["bend"], planned.kpa["rot1"], planned.kpa["rot2"])
        assert stored["applied"]["applied_kpa"]["bend"] == pytest.approx(planned.kpa["bend"])
    samples = store.samples(run_id)
    assert [s["step"] for s in samples] == list(range(len(plan.steps)))   # one per step
    last = samples[-1]
    assert len(last["raw"]) == last["n_averaged"] and 1 <= last["n_averaged"] <= 3
    assert np.allclose(np.mean(last["raw"], axis=0), [last["x_m"], last["y_m"], last["z_m"]])
    assert last["applied_kpa"]["bend"] == pytest.approx(plan.steps[-1].kpa["bend"])
    assert last["measured_kpa"]["bend"] == pytest.approx(plan.steps[-1].kpa["bend"], abs=1.0)
    assert regulator.status().applied_kpa == {"bend": 0.0, "rot1": 0.0, "rot2": 0.0}  # vented


class Repeat:
    """Re-applies one setpoint until the measured tip has moved from the base by ``reach_m``,
    raising the bending pressure each time: a controller that needs its measurements."""

    kind = "feedback"

    def __init__(self, reach_m: float):
        self.reach_m = reach_m
        self.seen: list[Measurement | None] = []

    def settings(self):
        return {"reach_m": self.reach_m}

    def first(self):
        return Setpoint(kpa={"bend": 20.0, "rot1": 0.0, "rot2": 0.0}, waypoint=0,
                        kind="correction", measure=True)

    def next(self, done, measurement):
        self.seen.append(measurement)
        if measurement is None or np.hypot(*measurement.tip_m[:2]) >= self.reach_m:
            return None
        return Setpoint(kpa={**done.kpa, "bend": done.kpa["bend"] + 20.0}, waypoint=0,
                        kind="correction", measure=True)


def test_a_controller_gets_every_measurement_and_decides_the_next_setpoint(rig, model):
    regulator, digitizer, store = rig
    executor = Executor(regulator, digitizer, store, settle_s=0.05, samples_per_step=2,
                        sample_rate_hz=50.0)
    controller = Repeat(reach_m=0.05)
    run_id = _run(store, executor, controller)
    run = store.get_run(run_id)
    assert run["state"] == "done" and run["kind"] == "feedback"
    assert run["controller"] == {"reach_m": 0.05}
    setpoints = store.setpoints(run_id)
    bends = [s["bend_kpa"] for s in setpoints]
    assert bends == [20.0 * (i + 1) for i in range(len(bends))] and len(bends) >= 2
    assert [s["plan_step"] for s in setpoints] == [None] * len(bends)
    assert [m.step for m in controller.seen] == list(range(len(bends)))
    # it stopped at the first measurement past the reach, and not before
    radii = [np.hypot(*m.tip_m[:2]) for m in controller.seen]
    assert radii[-1] >= 0.05 and all(r < 0.05 for r in radii[:-1])
    expected = model.tip_positions([bends[-1], 0.0, 0.0])[0]
    assert np.allclose(controller.seen[-1].tip_m, expected, atol=1e-3)


def test_without_a_digitizer_the_controller_gets_no_measurement(rig, model):
    regulator, _, store = rig
    executor = Executor(regulator, None, store, settle_s=0.0, samples_per_step=1,
                        sample_rate_hz=50.0)
    controller = Repeat(reach_m=0.05)
    run_id = _run(store, executor, controller)
    assert store.get_run(run_id)["state"] == "done"
    assert controller.seen == [None] and len(store.setpoints(run_id)) == 1


class Listed:
    """A controller that issues the setpoints it is given, whatever they are."""

    kind = "listed"

    def __init__(self, *kpas):
        self.kpas = list(kpas)

    def settings(self):
        return {}

    def first(self):
        self._i = 0
        return self._setpoint()

    def next(self, done, measurement):
        self._i += 1
        return self._setpoint()

    def _setpoint(self):
        if self._i >= len(self.kpas):
            return None
        return Setpoint(kpa=dict(zip(("bend", "rot1", "rot2"), self.kpas[self._i])),
                        waypoint=0, kind="move")


@pytest.mark.parametrize("bad, why", [((60.0, 40.0, 30.0), "rot1 and rot2"),
                                      ((float("nan"), 0.0, 0.0), "not finite"),
                                      ((60.0, 500.0, 0.0), "outside the limit"),
                                      ((60.0, 0.0), "rot2_kpa: missing from the setpoint")])
def test_a_setpoint_no_controller_may_make_is_refused_before_it_is_stored_or_sent(
        rig, bad, why):
    """The controllers keep to the limits and pressurise one rotating FREE at a time; the
    executor did not check: the driver refused an out-of-limit or NaN setpoint only after the
    run had stored it as sent, and nothing on the host (the rod model aside) refused rot1 and
    rot2 at once. Now any controller's setpoint is checked before it is stored: the run
    fails naming it, vented, and the store holds only what was sent."""
    regulator, _, store = rig
    executor = Executor(regulator, None, store, settle_s=0.0, samples_per_step=1,
                        sample_rate_hz=50.0)
    run_id = _run(store, executor, Listed((60.0, 40.0, 0.0), bad))
    run = store.get_run(run_id)
    assert run["state"] == "failed" and why in run["reason"], run["reason"]
    assert [s["step"] for s in store.setpoints(run_id)] == [0]
    assert all(v == 0.0 for v in regulator.status().applied_kpa.values())
