"""Sim-to-real benchmark: from centimetres to a millimetre on arms that are not the model.

    python bench/sim2real.py [--arms 20] [--targets 5] [--points 36] [--known-load 12]
                             [--settle 0.12] [--address ADDR] [--store DIR] [--quick] [--json]
                             [--arm NAME|FILE] [--twin] [--outside] [--noise 0.0003]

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

``--arm`` another arm than the BR² (``br2-two-segment``), ``--twin`` or ``--outside`` rehearse
at the model level (``rehearse_twin``: the simulated rig does not run other arms yet): the
random twin's tips along every path of pressures with the digitizer's noise (``--noise`` per
axis) in place of the rig, continuous plans in place of the lattice, the same controllers and
fit; per arm the fit's ratio to the noise (``fit.diagnosis``) too. ``--outside`` makes each
twin one outside the model's family (``outside``: stretching, a 2 cm end cap, the registration
a degree and 2 mm off) and frees those terms in the fit (``family_terms``).

Arms run as tasks on ``br2lab.learning.runner`` (Ray: embedded on this machine, or a cluster by
``--address``), so a cluster rehearses more arms in the same time. With ``--json`` the last line
is one JSON object of the figures. ``--quick`` (what CI runs) rehearses one arm at 0 g on two
waypoints, with the full 36 calibration points (24 unloaded, 12 loaded: 18 could not always tell
a FREE's play from its offset, and the fit then refuses, as it should) and a 0.05 s settle time.
"""

from __future__ import annotations

import argparse
import json
import os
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


def _session(model, setpoints, load_g: float, noise_m: float, rng, run_id: int):
    """A run's records on ``model`` (the twin arm) as the store keeps them, with the
    digitizer's noise on every tip: no rig, the tips along the path of pressures (its play)."""
    from br2lab.control.calibration import FitRun

    arm = model.arm
    path = np.array([arm.vector(sp.kpa) for sp in setpoints])
    tips = model.tip_path(path, load_g) + rng.normal(0.0, noise_m, (len(path), 3))
    rows = [{"step": i, "kind": sp.kind, "pressures_kpa": dict(sp.kpa)}
            for i, sp in enumerate(setpoints)]
    samples = [{"step": i, "x_m": t[0], "y_m": t[1], "z_m": t[2]} for i, t in enumerate(tips)]
    return FitRun.from_records({"id": run_id, "load_g": load_g}, rows, samples)


def _drive(controller, model, load_g: float, noise_m: float, rng) -> list[list[float]]:
    """A controller against the twin without a rig; per waypoint the true error at its last
    plan step, then after each correction (the digitizer's noise on what it is shown)."""
    from br2lab.control.controllers import Measurement

    issued, sp = [], controller.first()
    while sp is not None:
        issued.append(sp)
        tip = model.tip_path(np.array([model.arm.vector(s.kpa) for s in issued]), load_g)[-1]
        seen = tip + rng.normal(0.0, noise_m, 3)
        m = Measurement(step=len(issued) - 1, tip_m=tuple(seen), samples_m=(tuple(seen),),
                        source="twin")
        sp = controller.next(sp, m if sp.measure or sp.kind == "correction" else None)
    path = np.array([model.arm.vector(s.kpa) for s in issued])
    model.arm.check_pressures(path)                      # every setpoint within the arm
    tips = model.tip_path(path, load_g)
    out: dict[int, list[float]] = {}
    plan = controller.plan
    for i, s in enumerate(issued):
        last = s.plan_step is not None and s.plan_step == plan.waypoints[s.waypoint].last_step
        if last or s.kind == "correction":
            out.setdefault(s.waypoint, []).append(float(np.linalg.norm(
                tips[i] - np.array(plan.waypoints[s.waypoint].target_m))))
    return [out[w.index] for w in plan.waypoints]


def family_terms(arm) -> tuple[str, ...]:
    """The terms a real arm adds that a description's fit leaves fixed (issue 20's item 5):
    every segment's length, the last segment's end cap, each bending actuator's extension,
    and the digitizer's registration (rotation and translation)."""
    info = arm.parameter_info
    lengths = tuple(arm.parameter_of(f"{s.name}.length_m") for s in arm.segments)
    stretch = tuple(arm.parameter_of(f"{c.name}.extension_per_kpa") for c in arm.channels
                    if c.kind == "bending")
    cap = (arm.parameter_of(f"{arm.segments[-1].name}.end_cap_m"),)
    registration = tuple(arm.parameter_of(f"registration.{k}")
                         for k in ("rx_rad", "ry_rad", "rz_rad", "x_m", "y_m", "z_m"))
    return tuple(n for n in lengths + stretch + cap + registration if n in info)


def outside(arm):
    """``arm`` outside its model's family: it stretches as it bends (3e-4 per kPa felt), its
    last segment ends in a 2 cm cap that does not bend, and the digitizer is registered a
    degree (yaw, half a degree of tilt) and 2 mm off."""
    import math

    values = {arm.parameter_of(f"{c.name}.extension_per_kpa"): 3e-4 for c in arm.channels
              if c.kind == "bending"}
    values[arm.parameter_of(f"{arm.segments[-1].name}.end_cap_m")] = 0.02
    values |= {arm.parameter_of("registration.rz_rad"): math.radians(1.0),
               arm.parameter_of("registration.rx_rad"): math.radians(0.5),
               arm.parameter_of("registration.x_m"): 0.002,
               arm.parameter_of("registration.y_m"): -0.001}
    return arm.with_params(values)


def rehearse_twin(config: dict) -> dict:
    """One arm's loop at the model level, for arms the simulated rig does not run yet: the
    twin's tips along every path with the digitizer's noise instead of the rig's executor,
    the continuous planner instead of the lattice (same controllers, same fit)."""
    from br2lab.control.calibration import Calibration, fit
    from br2lab.control.controllers import OpenLoop
    from br2lab.control.feedback import Feedback, FeedbackSpec
    from br2lab.control.load import LoadEstimate, estimate_load, model_error_m
    from br2lab.control.planner import Planner
    from br2lab.physics.arm import load_arm
    from br2lab.physics.arms import random_arm
    from br2lab.physics.model import RodModel
    from br2lab.physics.modelfile import ModelFile
    from br2lab.physics.workspace import sample_pressures

    seed, load, noise = config["arm"], config["load_g"], config["noise_m"]
    described = load_arm(config["arm_name"])
    twin_arm = random_arm(seed, described)
    if config["outside"]:
        twin_arm = outside(twin_arm)
    twin = RodModel(twin_arm)
    rng = np.random.default_rng([seed, 11])
    pool = sample_pressures(described, 512, seed=seed + 1)[1:]
    targets = twin.tip_positions(pool[rng.choice(len(pool), config["targets"],
                                                 replace=False)], load)
    nominal = ModelFile(name=described.name, arm=described)

    def open_loop(model_file):
        plan = Planner(model_file.model).plan(targets, load, method="continuous",
                                              tolerance_m=0.001)
        return plan, _drive(OpenLoop(plan, model_file.arm), twin, load, noise, rng)

    plan, nominal_errors = open_loop(nominal)
    nominal_closed = _drive(Feedback(plan, nominal.model, FeedbackSpec(
        tolerance_m=0.001, max_corrections=6)), twin, load, noise, rng)
    unloaded = round(config["points"] * 2 / 3)
    data = []
    for run_id, (points, session_load, design_seed) in enumerate(
            ((unloaded, 0.0, seed), (config["points"] - unloaded, config["known_load_g"],
                                     seed + 1000)), start=1):
        session = Calibration(points, arm=described, seed=design_seed)
        data.append(_session(twin, session.setpoints, session_load, noise, rng, run_id))
    params = described.fit_free + (family_terms(described) if config["outside"] else ())
    start = time.perf_counter()
    fitted = fit(nominal, data, name=f"arm{seed}", params=params, acknowledge=True,
                 noise_m=noise)
    fit_seconds = time.perf_counter() - start
    plan, calibrated_errors = open_loop(fitted)
    closed = _drive(Feedback(plan, fitted.model, FeedbackSpec(tolerance_m=0.001,
                                                              max_corrections=3)),
                    twin, load, noise, rng)
    probe = LoadEstimate(model_name=fitted.name, model_hash=fitted.hash, arm=described)
    estimate = estimate_load(fitted.model, _session(twin, probe.setpoints, load, noise, rng, 3),
                             model_error_m(fitted))
    diagnosis = fitted.fit["diagnosis"]
    return {"arm": seed, "load_g": load,
            "nominal_open_loop_m": [e[0] for e in nominal_errors],
            "nominal_closed_loop_m": [e[-1] for e in nominal_closed],
            "nominal_corrections": [len(e) - 1 for e in nominal_closed],
            "calibrated_open_loop_m": [e[0] for e in calibrated_errors],
            "closed_loop_m": [e[-1] for e in closed],
            "corrections": [len(e) - 1 for e in closed],
            "fit_rms_m": fitted.fit["rms_m"], "fit_kfold_rms_m": fitted.fit["kfold_rms_m"],
            "fit_noise_ratio": diagnosis["ratio"], "fit_misses": diagnosis["misses"],
            "fit_seconds": fit_seconds, "calibration_points": fitted.fit["n_points"],
            "load_estimate_g": estimate["load_estimate_g"],
            "load_estimate_sd_g": estimate["load_estimate_sd_g"]}


def summarise(results: list[dict]) -> dict:
    def flat(key):
        return np.array([v for r in results for v in (r[key] if isinstance(r[key], list)
                                                      else [r[key]])], dtype=float)

    load_error = np.abs(flat("load_estimate_g") - flat("load_g"))
    closed = flat("closed_loop_m")
    lattice = {}
    if all("calibrated_lattice_open_loop_m" in r for r in results):
        lattice["calibrated_lattice_open_loop_mean_cm"] = round(
            100 * flat("calibrated_lattice_open_loop_m").mean(), 3)
    twin = {}
    if all("fit_noise_ratio" in r for r in results):
        twin = {"fit_noise_ratio_mean": round(float(flat("fit_noise_ratio").mean()), 3),
                "fit_noise_ratio_max": round(float(flat("fit_noise_ratio").max()), 3),
                "fit_misses": int(flat("fit_misses").sum())}
    return lattice | twin | {
        "arms": len(results), "waypoints": int(closed.size),
        "paper_prototype_open_loop_cm": PAPER_PROTOTYPE_CM,
        "nominal_open_loop_mean_cm": round(100 * flat("nominal_open_loop_m").mean(), 3),
        "nominal_closed_loop_mean_mm": round(1000 * flat("nominal_closed_loop_m").mean(), 3),
        "nominal_corrections_mean": round(float(flat("nominal_corrections").mean()), 3),
        "calibrated_open_loop_mean_cm": round(100 * flat("calibrated_open_loop_m").mean(), 3),
        "closed_loop_mean_mm": round(1000 * closed.mean(), 3),
        "closed_loop_p95_mm": round(1000 * float(np.percentile(closed, 95)), 3),
        "closed_loop_max_mm": round(1000 * closed.max(), 3),
        "corrections_mean": round(float(flat("corrections").mean()), 3),
        "corrections_max": int(flat("corrections").max()),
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
    parser.add_argument("--arm", default="br2",
                        help="the arm description (NAME|FILE); any other than the BR² is "
                             "rehearsed at the model level (no rig), as is --twin")
    parser.add_argument("--twin", action="store_true",
                        help="the model-level rehearsal for the BR² too")
    parser.add_argument("--outside", action="store_true",
                        help="twins outside the model's family (stretch, end cap, "
                             "registration off): the fit frees those terms too (model level)")
    parser.add_argument("--noise", type=float, default=3e-4,
                        help="the digitizer's noise per axis at the model level (m)")
    args = parser.parse_args()
    if args.quick:
        args.arms, args.targets, args.points, args.settle = 1, 2, 36, 0.05

    from br2lab.learning.runner import run_tasks
    from br2lab.physics.arm import LEGACY_ARM, load_arm

    arm_name = load_arm(args.arm).name
    model_level = args.twin or args.outside or arm_name != LEGACY_ARM
    configs = [{"arm": seed, "load_g": LOADS_G[seed % len(LOADS_G)], "targets": args.targets,
                "points": args.points, "known_load_g": args.known_load,
                "settle_s": args.settle, "arm_name": args.arm, "outside": args.outside,
                "noise_m": args.noise} for seed in range(args.arms)]
    start = time.perf_counter()
    results = run_tasks(rehearse_twin if model_level else rehearse, configs,
                        address=args.address,
                        store=args.store or tempfile.mkdtemp(prefix="sim2real-"))
    figures = summarise(results) | {
        "quick": args.quick, "arm_name": arm_name, "rig": not model_level,
        "outside": args.outside, "seconds": round(time.perf_counter() - start, 1),
        "load_average_1min": round(os.getloadavg()[0], 2)}
    width = max(len(k) for k in figures)
    for key, value in figures.items():
        print(f"{key:<{width}}  {value}")
    if args.json:
        print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
