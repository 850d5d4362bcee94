"""Faults benchmark: runs on the simulated rig with faults injected at random times.

    python bench/faults.py [--runs 30] [--estops 20] [--seed 0] [--quick] [--json]

Each run is the paper's first two waypoints, open loop, on the in-process sim rig (the bridge's
own core and ITV0050 twin, the sim digitizer, a real SQLite store), with the suspenders a lab
would install (supply floor, setpoint shortfall, digitizer silent or out of range, bridge
reboot). One fault a run, drawn at random with a random time: a supply dip, a digitizer gone
silent or returning garbage, a bridge reboot. Counted from the store: ``runs_done`` (ended
done, resumed or not), ``samples_lost`` (steps without their sample), ``samples_duplicated``
(a step measured twice), ``setpoints_over_limit`` (a stored or applied setpoint above its
channel's limit), ``mean_resume_s`` (suspended to resumed). Then ``--estops`` e-stops, each at a
random time of a run with the suspenders installed: ``estop_p99_ms`` is the e-stop request to
the bridge's vented reply.

Targets (issue 21): every run done, 0 samples lost or duplicated, 0 setpoints over a limit,
e-stop p99 <= 20 ms. A service restart is resumed by ``POST /runs/{id}/resume``, exercised in
``tests/service/test_service_live.py`` (a real service process killed and started again). With
``--json`` the last line is one JSON object of the figures.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from br2lab.control.controllers import OpenLoop  # noqa: E402
from br2lab.control.planner import Planner  # noqa: E402
from br2lab.physics.modelfile import load_model  # noqa: E402
from br2lab.rig import SimDigitizer, SimRegulator  # noqa: E402
from br2lab.rig.rigfile import SuspenderSpec  # noqa: E402
from br2lab.runs.executor import Executor  # noqa: E402
from br2lab.runs.store import RunStore  # noqa: E402
from br2lab.service.schemas import PAPER_WAYPOINTS  # noqa: E402

SUSPENDERS = (
    SuspenderSpec(watch="supply", suspend=300.0, resume=400.0, sleep_s=0.3),
    SuspenderSpec(watch="setpoint", suspend=15.0, resume=8.0, sleep_s=0.3),
    SuspenderSpec(watch="digitizer", suspend=1.0, sleep_s=0.3),
    SuspenderSpec(watch="bridge", sleep_s=0.2),
)
FAULTS = ("supply_drop", "digitizer_silent", "digitizer_garbage", "bridge_reboot")
RUN_CEILING_S = 300.0


def make_rig(model, store):
    regulator = SimRegulator()
    regulator.connect()
    digitizer = SimDigitizer(regulator, model, timeout_s=0.1)
    digitizer.connect()
    executor = Executor(regulator, digitizer, store, settle_s=0.1, samples_per_step=3,
                        sample_rate_hz=50.0, suspenders=SUSPENDERS)
    return regulator, digitizer, executor


def inject(kind: str, after_s: float, regulator, digitizer) -> None:
    if kind == "supply_drop":
        regulator.inject("supply_drop", after_s=after_s, duration_s=1.0, kpa=50.0)
    elif kind == "bridge_reboot":
        regulator.inject("bridge_reboot", after_s=after_s)
    else:
        digitizer.inject(kind.split("_")[1], after_s=after_s, duration_s=1.0)


def fault_runs(n: int, rng: random.Random, model, plan, store) -> dict:
    limits = SimRegulator().limits.limits_kpa
    done = lost = duplicated = over = 0
    resumes: list[float] = []
    for _ in range(n):
        regulator, digitizer, executor = make_rig(model, store)
        try:
            run_id = store.create_run(plan=plan.to_dict(), load_g=0.0, kind="open_loop",
                                      controller={})
            inject(rng.choice(FAULTS), rng.uniform(0.1, 1.5), regulator, digitizer)
            executor.start(run_id, OpenLoop(plan))
            if not executor.wait(RUN_CEILING_S):
                raise RuntimeError(f"run {run_id} did not end within {RUN_CEILING_S} s")
            done += store.get_run(run_id)["state"] == "done"
            steps = [s["step"] for s in store.samples(run_id)]
            lost += len(set(range(len(plan.steps))) - set(steps))
            duplicated += len(steps) - len(set(steps))
            for sp in store.setpoints(run_id):
                stored = {"bend": sp["bend_kpa"], "rot1": sp["rot1_kpa"], "rot2": sp["rot2_kpa"]}
                applied = sp["applied"].get("applied_kpa", {})
                over += any(v > limits[ch] for kpa in (stored, applied) for ch, v in kpa.items())
            for record in regulator.core.log.records:
                over += any(v > limits[ch] for ch, v in record["kpa"].items())
            resumes += [e.data["suspended_s"] for e in store.events(run_id)
                        if e.kind == "resumed"]
        finally:
            regulator.shutdown()
    return {"runs_done": done, "samples_lost": lost, "samples_duplicated": duplicated,
            "setpoints_over_limit": over, "resumes": len(resumes),
            "mean_resume_s": round(float(np.mean(resumes)), 3) if resumes else None}


def estops(n: int, rng: random.Random, model, plan, store) -> list[float]:
    """Request -> vented reply of ``n`` e-stops, each at a random time of a run."""
    times = []
    regulator, digitizer, executor = make_rig(model, store)
    try:
        for _ in range(n):
            run_id = store.create_run(plan=plan.to_dict(), load_g=0.0, kind="open_loop",
                                      controller={})
            executor.start(run_id, OpenLoop(plan))
            time.sleep(rng.uniform(0.05, 1.0))
            executor.estop_begin("bench")
            t0 = time.perf_counter()
            status = regulator.estop("bench")
            times.append((time.perf_counter() - t0) * 1000.0)
            executor.estop("bench")
            if not executor.wait(RUN_CEILING_S):
                raise RuntimeError(f"run {run_id} did not end after its e-stop")
            if any(status.applied_kpa.values()) or store.get_run(run_id)["state"] != "estopped":
                raise RuntimeError(f"e-stop of run {run_id} did not vent and end it")
            regulator.clear_fault()
            executor.clear_fault()
    finally:
        regulator.shutdown()
    return times


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=30, help="runs with a fault each")
    p.add_argument("--estops", type=int, default=20, help="e-stops during runs")
    p.add_argument("--seed", type=int, default=0, help="seed of the faults and their times")
    p.add_argument("--quick", action="store_true", help="4 runs and 3 e-stops (CI)")
    p.add_argument("--json", action="store_true", help="the figures as JSON on the last line")
    args = p.parse_args(argv)
    if args.quick:
        args.runs, args.estops = 4, 3
    rng = random.Random(args.seed)
    model = load_model().model
    plan = Planner(model).plan(PAPER_WAYPOINTS[:2], 0.0, method="exact")
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory() as tmp:
        store = RunStore(Path(tmp) / "runs.sqlite3")
        try:
            figures = fault_runs(args.runs, rng, model, plan, store)
            stop_ms = estops(args.estops, rng, model, plan, store)
        finally:
            store.close()
    figures = {"quick": args.quick, "runs": args.runs, "faults_injected": args.runs,
               **figures, "estops": len(stop_ms),
               "estop_p99_ms": round(float(np.percentile(stop_ms, 99)), 3) if stop_ms else None,
               "seconds": round(time.monotonic() - t0, 1),
               "load_average_1min": round(os.getloadavg()[0], 2)}
    figures["targets_met"] = (figures["runs_done"] == args.runs and figures["samples_lost"] == 0
                              and figures["samples_duplicated"] == 0
                              and figures["setpoints_over_limit"] == 0
                              and (figures["estop_p99_ms"] or 0.0) <= 20.0)
    for key, value in figures.items():
        print(f"{key:>22}: {value}")
    if args.json:
        print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
