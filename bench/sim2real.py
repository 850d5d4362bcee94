"""Sim-to-real benchmark: from centimetres to a millimetre on arms that are not the model.

    python bench/sim2real.py [--arms 20] [--targets 5] [--points 36] [--known-load 12]
                             [--settle 0.12] [--address ADDR] [--store DIR] [--quick] [--json]

Each arm is a seeded random BR² arm (``br2lab.physics.arms``: softer or stiffer, bending late
and not linearly, unequal rotating FREEs, stiffening, a tilted base, play in every FREE, a
stylus) on the simulated rig (the bridge's core with the ITV0050 twin: lag, hysteresis, noise,
static error), carrying a load from 0 to 18 g. Per arm, the lab's whole loop, through the same
executor, store and controllers as the service:

1. open loop on the nominal model: the exact planner's lattice plan to targets the arm can
   reach (its own tips at random pressures), measured by the simulated digitizer (the paper's
   way), and closed loop on the nominal model (no calibration: up to 6 corrections);
2. calibration: two sessions, the first unloaded and the second with a known load hung on
   the tip (``--points`` measured setpoints in all, two thirds and one third), and one fit to
   both (a load seen in calibration is what tells the bundle's stiffness from a mass at its
   tip, so the load estimate is right);
3. open loop on the fitted model, to the same targets: the lattice plan, and the plan finished
   off the lattice (``continuous``: the best an open-loop plan can do on that model);
4. closed loop on the fitted model from the continuous plan (Gauss-Newton/Broyden, tolerance
   1 mm, at most 3 corrections a waypoint);
5. a load estimate with the fitted model.

Arms run as tasks on ``br2lab.learning.runner`` (Ray: embedded on this machine, or a cluster by
``--address``), so a cluster rehearses more arms in the same time. With ``--json`` the last line
is one JSON object of the figures. ``--quick`` (what CI runs) rehearses one arm at 0 g on two
waypoints, with the full 36 calibration points (24 unloaded, 12 loaded: 18 could not always tell
a FREE's play from its offset, and the fit then refuses, as it should) and a 0.05 s settle time.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

LOADS_G = (0.0, 6.0, 9.0, 12.0, 18.0)
PAPER_PROTOTYPE_CM = 3.05
"""The paper's Table II: mean measured error of its open-loop prototype runs."""


def rehearse(config: dict) -> dict:
    """One arm's loop; every figure in metres, grams, seconds."""
    from br2lab.control.calibration import Calibration, FitRun, fit
    from br2lab.control.controllers import OpenLoop
    from br2lab.control.feedback import Feedback, FeedbackSpec
    from br2lab.control.load import LoadEstimate, estimate_load, model_error_m
    from br2lab.control.planner import Planner
    from br2lab.physics.arm import load_arm
    from br2lab.physics.arms import random_arm
    from br2lab.physics.model import RodModel
    from br2lab.physics.modelfile import load_model
    from br2lab.rig import SimDigitizer, SimRegulator
    from br2lab.runs.executor import Executor
    from br2lab.runs.store import RunStore

    seed, load = config["arm"], config["load_g"]
    arm = RodModel(random_arm(seed, load_arm("br2")))
    # The bridge's watchdog at 5 s, not 1: this rehearses the arm, not the link, and Ray's
    # workers run niced on shared cores (one starved heartbeat latched LINK_LOST in a run).
    regulator = SimRegulator(tau_s=0.02, seed=seed, heartbeat_timeout_s=5.0)
    regulator.connect()
    store = RunStore(Path(tempfile.mkdtemp()) / "runs.sqlite3", synchronous="OFF")
    digitizer = SimDigitizer(regulator, arm, seed=seed)
    digitizer.connect()
    executor = Executor(regulator, digitizer, store, settle_s=config["settle_s"],
                        samples_per_step=5, sample_rate_hz=100.0)

    def run(controller, load_g, plan=None) -> int:
        digitizer.carry(load_g)
        run_id = store.create_run(plan=plan or {}, load_g=load_g, kind=controller.kind)
        executor.start(run_id, controller)
        executor.wait(3600)
        state = store.get_run(run_id)
        if state["state"] != "done":
            raise RuntimeError(f"arm {seed}: {controller.kind} run {state['state']}: "
                               f"{state['reason']}")
        return run_id

    def waypoint_errors(run_id, plan) -> list[list[float]]:
        """Per waypoint: the measured error at its last plan step, then after each
        correction."""
        samples = {s["step"]: s for s in store.samples(run_id)}
        out = []
        for wp in plan.waypoints:
            errors = []
            for sp in store.setpoints(run_id):
                if sp["waypoint"] == wp.index and (sp["plan_step"] == wp.last_step
                                                    or sp["kind"] == "correction"):
                    s = samples[sp["step"]]
                    errors.append(float(np.linalg.norm(
                        np.array([s["x_m"], s["y_m"], s["z_m"]]) - np.array(wp.target_m))))
            out.append(errors)
        return out

    rng = np.random.default_rng([seed, 7])
    n = config["targets"]
    bend, rot, half = rng.uniform(40, 165, n), rng.uniform(15, 180, n), np.arange(n) % 2
    targets = arm.tip_positions(np.stack([bend, rot * (half == 0), rot * (half == 1)], -1),
                                load)
    try:
        nominal = load_model()
        plan = Planner(nominal.model).plan(targets, load, method="exact")
        nominal_errors = waypoint_errors(run(OpenLoop(plan), load, plan.to_dict()), plan)
        controller = Feedback(plan, nominal.model, FeedbackSpec(tolerance_m=0.001,
                                                                max_corrections=6))
        nominal_closed = waypoint_errors(run(controller, load, plan.to_dict()), plan)

        data = []
        unloaded = round(config["points"] * 2 / 3)
        for points, session_load, design_seed in ((unloaded, 0.0, seed),
                                                  (config["points"] - unloaded,
                                                   config["known_load_g"], seed + 1000)):
            session = Calibration(points, seed=design_seed)
            cal_id = run(session, session_load, session.plan_dict(session_load, nominal.hash))
            data.append(FitRun.from_records(store.get_run(cal_id), store.setpoints(cal_id),
                                            store.samples(cal_id)))
        start = time.perf_counter()
        fitted = fit(nominal, data, name=f"arm{seed}")
        fit_seconds = time.perf_counter() - start

        planner = Planner(fitted.model)
        plan = planner.plan(targets, load, method="exact")
        lattice_errors = waypoint_errors(run(OpenLoop(plan), load, plan.to_dict()), plan)
        plan = planner.plan(targets, load, method="exact", continuous=True)
        calibrated_errors = waypoint_errors(run(OpenLoop(plan), load, plan.to_dict()), plan)
        controller = Feedback(plan, fitted.model, FeedbackSpec(tolerance_m=0.001,
                                                               max_corrections=3))
        closed = waypoint_errors(run(controller, load, plan.to_dict()), plan)

        probe = LoadEstimate(model_name=fitted.name, model_hash=fitted.hash)
        probe_id = run(probe, load, probe.plan_dict())
        estimate = estimate_load(fitted.model, FitRun.from_records(
            store.get_run(probe_id), store.setpoints(probe_id), store.samples(probe_id)),
            model_error_m(fitted))
    finally:
        regulator.shutdown()
        store.close()
    return {"arm": seed, "load_g": load,
            "nominal_open_loop_m": [e[0] for e in nominal_errors],
            "nominal_closed_loop_m": [e[-1] for e in nominal_closed],
            "nominal_corrections": [len(e) - 1 for e in nominal_closed],
            "calibrated_lattice_open_loop_m": [e[0] for e in lattice_errors],
            "calibrated_open_loop_m": [e[0] for e in calibrated_errors],
            "closed_loop_m": [e[-1] for e in closed],
            "corrections": [len(e) - 1 for e in closed],
            "fit_rms_m": fitted.fit["rms_m"], "fit_kfold_rms_m": fitted.fit["kfold_rms_m"],
            "fit_seconds": fit_seconds, "calibration_points": fitted.fit["n_points"],
            "load_estimate_g": estimate["load_estimate_g"],
            "load_estimate_sd_g": estimate["load_estimate_sd_g"]}


def summarise(results: list[dict]) -> dict:
    def flat(key):
        return np.array([v for r in results for v in (r[key] if isinstance(r[key], list)
                                                      else [r[key]])], dtype=float)

    load_error = np.abs(flat("load_estimate_g") - flat("load_g"))
    closed = flat("closed_loop_m")
    return {
        "arms": len(results), "waypoints": int(closed.size),
        "paper_prototype_open_loop_cm": PAPER_PROTOTYPE_CM,
        "nominal_open_loop_mean_cm": round(100 * flat("nominal_open_loop_m").mean(), 3),
        "nominal_closed_loop_mean_mm": round(1000 * flat("nominal_closed_loop_m").mean(), 3),
        "nominal_corrections_mean": round(float(flat("nominal_corrections").mean()), 3),
        "calibrated_lattice_open_loop_mean_cm": round(
            100 * flat("calibrated_lattice_open_loop_m").mean(), 3),
        "calibrated_open_loop_mean_cm": round(100 * flat("calibrated_open_loop_m").mean(), 3),
        "closed_loop_mean_mm": round(1000 * closed.mean(), 3),
        "closed_loop_p95_mm": round(1000 * float(np.percentile(closed, 95)), 3),
        "closed_loop_max_mm": round(1000 * closed.max(), 3),
        "corrections_mean": round(float(flat("corrections").mean()), 3),
        "calibration_points": int(flat("calibration_points").max()),
        "fit_rms_mm": round(1000 * flat("fit_rms_m").mean(), 3),
        "fit_kfold_rms_mm": round(1000 * flat("fit_kfold_rms_m").mean(), 3),
        "load_abs_error_mean_g": round(float(load_error.mean()), 3),
        "load_abs_error_p95_g": round(float(np.percentile(load_error, 95)), 3),
        "load_within_2sd": round(float(np.mean(load_error <= 2 * flat("load_estimate_sd_g"))), 3),
        "fit_seconds": round(float(flat("fit_seconds").mean()), 2),
        "fit_seconds_max": round(float(flat("fit_seconds").max()), 2),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--arms", type=int, default=20)
    parser.add_argument("--targets", type=int, default=5, help="waypoints per arm")
    parser.add_argument("--points", type=int, default=36, help="calibration points in all")
    parser.add_argument("--known-load", type=float, default=12.0,
                        help="the load hung during the second calibration session (g)")
    parser.add_argument("--settle", type=float, default=0.12, help="settle time per setpoint")
    parser.add_argument("--address", default=None, help="Ray cluster (default: embedded)")
    parser.add_argument("--store", default=None, help="task store (resumable); default: temp")
    parser.add_argument("--quick", action="store_true",
                        help="one arm, 2 waypoints, 36 calibration points, settle 0.05 s")
    parser.add_argument("--json", action="store_true", help="last line: one JSON object")
    args = parser.parse_args()
    if args.quick:
        args.arms, args.targets, args.points, args.settle = 1, 2, 36, 0.05

    from br2lab.learning.runner import run_tasks

    configs = [{"arm": seed, "load_g": LOADS_G[seed % len(LOADS_G)], "targets": args.targets,
                "points": args.points, "known_load_g": args.known_load,
                "settle_s": args.settle} for seed in range(args.arms)]
    start = time.perf_counter()
    results = run_tasks(rehearse, configs, address=args.address,
                        store=args.store or tempfile.mkdtemp(prefix="sim2real-"))
    figures = summarise(results) | {"quick": args.quick,
                                    "seconds": round(time.perf_counter() - start, 1)}
    width = max(len(k) for k in figures)
    for key, value in figures.items():
        print(f"{key:<{width}}  {value}")
    if args.json:
        print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
