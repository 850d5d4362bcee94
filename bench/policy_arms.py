"""Policies across arms: a ``family`` policy trained from scratch over random arms, then Table I
on held-out random arms at 0 and 18 g, each against that arm's exact optimum, beside the exact
planner, a policy trained on that arm alone, and the shipped ``improved`` policy (trained on
the nominal arm; its card binds it to the nominal model, so it is only shown).

    python bench/policy_arms.py [--arms 50] [--trajectories 1000] [--episodes N]
                                [--own 3] [--quick] [--json]

Targets (issue 23): >= 99 % success at 0 g and >= 98 % at 18 g over 50 held-out arms, <= 1.1 x
the exact optimum's steps, the worst arm >= 95 %. Training time is wall and CPU seconds with
the load average (the machine is shared). ``--own K`` trains the ``improved`` preset on each
of the first K held-out arms alone (at 0 g, as ``br2lab train --model``) and compares on those
arms. With ``--json`` the last line is one JSON object. ``--quick`` (CI, a minute): a pool of 8
arms, 1 500 episodes, 4 held-out arms, 100 trajectories, one own-arm policy of 1 500 episodes.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from br2lab.control.policy import UnknownPolicyError, load_policy, read_card  # noqa: E402
from br2lab.learning.artifact import save_policy  # noqa: E402
from br2lab.learning.dqn import PRESETS, train  # noqa: E402
from br2lab.learning.family import (  # noqa: E402
    arm_model,
    evaluate_arms,
    heldout_arms,
    training_pool,
)
from br2lab.physics.modelfile import load_model  # noqa: E402

LOADS_G = (0.0, 18.0)
TARGETS = {"success_0g": 0.99, "success_18g": 0.98, "steps_over_optimal": 1.1,
           "per_arm_success_min": 0.95}


def _loadavg() -> float:
    return float(Path("/proc/loadavg").read_text().split()[0])


def _trained(config, model, directory: Path, name: str):
    """Train ``config`` on ``model`` (its family when ``config.arms``), save, load it back
    through its card; (policy, wall seconds, CPU seconds)."""
    pool = training_pool(config, model)
    result = train(config, pool)
    save_policy(directory / name, result, pool, model)
    return load_policy(name, model=model, directory=directory), result.seconds, result.cpu_seconds


def _same_as_shipped(policy) -> bool | None:
    """Whether a full run of the preset gave the shipped ``family`` weights bit for bit (None
    when the run was not the shipped one's: quick, or other episodes)."""
    try:
        _, shipped = read_card("family")
    except UnknownPolicyError:
        return None
    def recipe(config: dict) -> dict:          # checkpoints change nothing of the run
        return {k: v for k, v in config.items() if k != "checkpoint_every"}

    if recipe(shipped["config"]) != recipe(policy.card["config"]):
        return None
    return shipped["weights_sha256"] == policy.card["weights_sha256"]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--arms", type=int, default=50, help="held-out arms (seeds 0 to N-1)")
    parser.add_argument("--trajectories", type=int, default=1000, help="per arm and load")
    parser.add_argument("--episodes", type=int, help="the family preset's episodes")
    parser.add_argument("--own", type=int, default=3,
                        help="held-out arms that get a policy trained on them alone")
    parser.add_argument("--quick", action="store_true", help="seconds, for CI")
    parser.add_argument("--json", action="store_true", help="last line: one JSON object")
    args = parser.parse_args()
    config = PRESETS["family"]
    own_config = PRESETS["improved"]
    if args.quick:
        args.arms, args.trajectories, args.own = 4, 100, 1
        config = config.replace(arms=8, episodes=1500)
        own_config = own_config.replace(episodes=1500)
    if args.episodes:
        config = config.replace(episodes=args.episodes)

    nominal = load_model()
    model = nominal.model
    arms = heldout_arms(nominal.arm, args.arms)
    before = _loadavg()
    with tempfile.TemporaryDirectory() as tmp:
        directory = Path(tmp)
        family, train_s, train_cpu_s = _trained(config, model, directory, "family")
        print(f"family: {config.arms} arms, {config.episodes} episodes, trained in {train_s:.1f} s "
              f"wall, {train_cpu_s:.1f} s CPU (load average {before} to {_loadavg()})", flush=True)
        same = _same_as_shipped(family)
        print(f"same weights as the shipped family policy: {same}", flush=True)
        start = time.perf_counter()
        result = evaluate_arms(family, model, arms, LOADS_G, args.trajectories)
        eval_s = time.perf_counter() - start
        improved = evaluate_arms(load_policy("improved", model=model), model, arms, LOADS_G,
                                 args.trajectories)
        own_rows = []
        for (seed, arm), row in zip(arms[:args.own], result["arms"]):
            on_arm = arm_model(model, arm)
            own, own_s, _ = _trained(own_config, on_arm, directory, f"own-{seed}")
            mine = evaluate_arms(own, on_arm, [(seed, arm)], LOADS_G, args.trajectories)
            own_rows.append({"seed": seed, "train_seconds": round(own_s, 1),
                             "own": mine["summary"]["loads"],
                             "family": {k: {"success_rate": r["success_rate"],
                                            "steps_over_optimal": r["steps_ratio"]}
                                        for k, r in row["loads"].items()}})
            print(f"arm {seed}: own policy trained in {own_s:.1f} s", flush=True)

    summary = result["summary"]
    loads = summary["loads"]
    figures = {
        "quick": args.quick, "heldout_arms": args.arms, "trajectories": args.trajectories,
        "pool_arms": config.arms, "episodes": config.episodes,
        "success_0g": loads["0"]["success_rate"], "success_18g": loads["18"]["success_rate"],
        "steps_over_optimal": max(v["steps_over_optimal"] for v in loads.values()),
        "per_arm_success_min": summary["per_arm_success_min"],
        "accepted_arms": summary["accepted"],
        "exact_steps_over_optimal": max(v["exact_steps_over_optimal"] for v in loads.values()),
        "train_seconds": round(train_s, 1), "train_cpu_seconds": round(train_cpu_s, 1),
        "same_weights_as_shipped": same,
        "eval_seconds": round(eval_s, 1), "loads": loads,
        "improved_on_arms": improved["summary"]["loads"], "own_arm": own_rows,
        "load_average_1min": _loadavg()}
    figures["targets_met"] = (
        figures["success_0g"] >= TARGETS["success_0g"]
        and figures["success_18g"] >= TARGETS["success_18g"]
        and figures["steps_over_optimal"] <= TARGETS["steps_over_optimal"]
        and figures["per_arm_success_min"] >= TARGETS["per_arm_success_min"])
    print(f"family on {args.arms} held-out arms: success {loads['0']['success_rate']:.2%} at "
          f"0 g, {loads['18']['success_rate']:.2%} at 18 g; steps over the optimum "
          f"{figures['steps_over_optimal']:.3f} (exact planner "
          f"{figures['exact_steps_over_optimal']:.3f}); worst arm "
          f"{figures['per_arm_success_min']:.2%}; accepted on {summary['accepted']} arms")
    for name, table in (("improved (nominal arm only)", improved["summary"]["loads"]),):
        print(f"{name}: success {table['0']['success_rate']:.2%} at 0 g, "
              f"{table['18']['success_rate']:.2%} at 18 g; steps over the optimum "
              f"{max(v['steps_over_optimal'] for v in table.values()):.3f}")
    for row in own_rows:
        print(f"arm {row['seed']}: own policy "
              + ", ".join(f"{k} g {v['success_rate']:.2%} x{v['steps_over_optimal']:.3f}"
                          for k, v in row["own"].items())
              + "; family "
              + ", ".join(f"{k} g {v['success_rate']:.2%} x{v['steps_over_optimal']:.3f}"
                          for k, v in row["family"].items()))
    print(f"targets met: {figures['targets_met']}")
    if args.json:
        print(json.dumps(figures, separators=(",", ":")))
    return 0


if __name__ == "__main__":
    sys.exit(main())
