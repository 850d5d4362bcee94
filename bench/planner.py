"""Continuous-planner benchmark: latency and accuracy of ``method = "continuous"`` (multi-start
least squares on the batched model, no lattice) on the two-segment arm, and on the BR² beside
its lattice planners.

    python bench/planner.py [--plans 10] [--waypoints 5] [--quick] [--json]

Each plan's waypoints are tips the model reaches (a seeded sample of feasible pressures, one
member of each exclusive group on), so the error it reports is the planner's own, not the
arm's reach. Times a plan on a warm planner (its sampled workspace at 0 g built once, first, and
reported apart) and prints p50 / max latency, the p50 of the CPU time the plan took (what a
quiet core would take: on a shared machine the wall time is several times it) and the mean /
worst predicted error. ``--quick``
(what CI runs): 2 plans of 2 waypoints on the two-segment arm, 1 on the BR². With ``--json`` the
last line is one JSON object of the figures. The target (issue 20) is 5 waypoints of the
two-segment arm in ≤ 0.5 s; the load average is printed beside the figures.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from br2lab.control.planner import Planner  # noqa: E402
from br2lab.physics.arm import load_arm  # noqa: E402
from br2lab.physics.model import RodModel  # noqa: E402
from br2lab.physics.workspace import sample_pressures  # noqa: E402

TARGET_S = 0.5


def bench_arm(name: str, plans: int, waypoints: int, seed: int = 1) -> dict:
    arm = load_arm(name)
    model = RodModel(arm)
    planner = Planner(model)
    start = time.perf_counter()
    planner.sampled(0.0)
    warmup = time.perf_counter() - start
    pool = sample_pressures(arm, 256, seed=seed)[1:]
    rng = np.random.default_rng(seed)
    seconds, cpu, errors = [], [], []
    for _ in range(plans):
        kpa = pool[rng.choice(len(pool), waypoints, replace=False)]
        targets = model.tip_positions(kpa)
        start, start_cpu = time.perf_counter(), time.process_time()
        plan = planner.plan(targets, 0.0, method="continuous", tolerance_m=0.001)
        seconds.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
        errors += [w.predicted_error_m for w in plan.waypoints]
    return {"arm": name, "channels": len(arm.channel_names), "plans": plans,
            "waypoints": waypoints, "sampled_workspace_s": round(warmup, 3),
            "plan_p50_s": round(float(np.median(seconds)), 4),
            "plan_max_s": round(float(np.max(seconds)), 4),
            "plan_cpu_p50_s": round(float(np.median(cpu)), 4),
            "error_mean_mm": round(1000 * float(np.mean(errors)), 5),
            "error_max_mm": round(1000 * float(np.max(errors)), 5)}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--plans", type=int, default=10)
    parser.add_argument("--waypoints", type=int, default=5)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    plans, waypoints = (2, 2) if args.quick else (args.plans, args.waypoints)
    rows = [bench_arm("br2-two-segment", plans, waypoints),
            bench_arm("br2", 1 if args.quick else plans, waypoints)]
    load = os.getloadavg()[0]
    for r in rows:
        print(f"{r['arm']:<16} {r['channels']} channels, {r['plans']} plans of {r['waypoints']} "
              f"waypoints: p50 {r['plan_p50_s']:.3f} s, max {r['plan_max_s']:.3f} s "
              f"(CPU p50 {r['plan_cpu_p50_s']:.3f} s); "
              f"error mean {r['error_mean_mm']:.4f} mm, max {r['error_max_mm']:.4f} mm "
              f"(sampled workspace {r['sampled_workspace_s']:.2f} s, once)")
    two = rows[0]
    met = two["waypoints"] == 5 and two["plan_p50_s"] <= TARGET_S
    print(f"target: 5 waypoints of the two-segment arm in <= {TARGET_S} s: "
          f"{'met' if met else 'not met'} (load average {load:.2f}; the CPU time is what one "
          "quiet core would take)")
    if args.json:
        print(json.dumps({"quick": args.quick, "arms": rows, "load_average_1min": load,
                          "target_s": TARGET_S, "targets_met": met}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
