"""A run written into a store as the executor writes one, for tests of what reads runs (reports,
exports, the web UI's History) on an arm the simulated rig cannot run yet."""

from __future__ import annotations

import numpy as np

from br2lab.runs.store import RunStore

OFFSET_M = np.array([0.001, 0.0, 0.0])
"""Where the 'measured' tip is from the predicted one: a report must say 0.1 cm."""


def stored_run(store: RunStore, plan: dict, label: str = "two") -> int:
    """A run written through the store as the executor would: each plan step's setpoint with
    what the bridge applied (its pressures, a little under), a sample at each waypoint's end."""
    run_id = store.create_run(plan=plan, load_g=0.0, label=label, meta={"rig": "sim"})
    store.set_state(run_id, "running")
    last = {w["first_step"] + w["n_steps"] - 1: w for w in plan["waypoints"]}
    for s in plan["steps"]:
        row = store.record_setpoint(run_id, step=s["step"], waypoint=s["waypoint"],
                                    pressures_kpa=s["pressures_kpa"], kind=s["kind"],
                                    plan_step=s["step"])
        applied = {c: v - 0.25 if v else 0.0 for c, v in s["pressures_kpa"].items()}
        store.confirm_setpoint(row, {"seq": s["step"], "applied_kpa": applied})
        if s["step"] in last:
            tip = np.asarray(last[s["step"]]["predicted_tip_m"]) + OFFSET_M
            store.record_sample(run_id, step=s["step"], waypoint=s["waypoint"], tip_m=tip,
                                source="sim", applied_kpa=applied, measured_kpa=applied)
    store.set_state(run_id, "done")
    return run_id
