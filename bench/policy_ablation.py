"""Ablation of the improved preset: train each variant (one change against ``improved``) and
evaluate it like the shipped policies.

    python bench/policy_ablation.py [--variants base,no_double,...] [--seeds 0] [--loads 0,18]
                                    [--trajectories 10000] [--quick] [--json]

Each variant trains from scratch with torch on one thread (about two minutes for the improved
preset on this machine), then is rolled out greedily on the same seeded test pairs as
``br2lab evaluate``. Prints a Markdown table (the one in ``docs/policy.md``); with ``--json``
the last line is one JSON object. ``--quick`` (what CI runs, seconds): two variants, 128
episodes each, 200 trajectories.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from br2lab.learning.artifact import policy_from_result  # noqa: E402
from br2lab.learning.dqn import PRESETS, train  # noqa: E402
from br2lab.learning.evaluation import evaluate  # noqa: E402
from br2lab.physics.modelfile import load_model  # noqa: E402
from br2lab.physics.workspace import load_workspaces  # noqa: E402

VARIANTS = {
    "base": {},
    "no_double": {"double": False},
    "no_target_net": {"double": False, "target_update_every": 0},
    "mse_no_clip": {"loss": "mse", "max_grad_norm": None},
    "limit_rule_-100": {"limit_rule": "terminate", "mask_invalid": False},
    "one_step": {"n_step": 1},
    "const_eps_0.1": {"epsilon_start": 0.1, "epsilon_end": 0.1, "epsilon_decay_fraction": 0.0},
    "raw_inputs": {"normalise_inputs": False},
    "quantised_state": {"observation": "quantised"},
    "net_3x512": {"hidden": (512, 512, 512)},
    "paper_lr_2e-3": {"learning_rate": 2e-3},
}
"""One change each against the improved preset."""


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--variants", default=",".join(VARIANTS))
    parser.add_argument("--seeds", default="0")
    parser.add_argument("--loads", default="0,18")
    parser.add_argument("--trajectories", type=int, default=10_000)
    parser.add_argument("--episodes", type=int, help="override the preset's episode count")
    parser.add_argument("--quick", action="store_true",
                        help="base and raw_inputs, 128 episodes, 200 trajectories")
    parser.add_argument("--json", action="store_true", help="last line: one JSON object")
    args = parser.parse_args()
    if args.quick:
        args.variants, args.seeds, args.trajectories = "base,raw_inputs", "0", 200
        args.episodes = args.episodes or 128

    model = load_model().model
    loads = [float(v) for v in args.loads.split(",")]
    workspaces = load_workspaces(model, sorted(set(loads) | {0.0}))
    rows = []
    print("| variant | seed | train s | " + " | ".join(
        f"{load:g} g <=1.5 cm | {load:g} g ratio" for load in loads) + " |")
    print("|---|---|---|" + "---|---|" * len(loads))
    for name in args.variants.split(","):
        for seed in (int(s) for s in args.seeds.split(",")):
            config = PRESETS["improved"].replace(seed=seed, **VARIANTS[name])
            if args.episodes:
                config = config.replace(episodes=args.episodes)
            start = time.perf_counter()
            result = train(config, workspaces[0.0])
            seconds = time.perf_counter() - start
            policy = policy_from_result(result, workspaces[0.0].lattice, name)
            table = evaluate(policy, {load: workspaces[load] for load in loads},
                             n=args.trajectories, seed=0, baselines=False)
            row = {"variant": name, "seed": seed, "train_seconds": round(seconds, 1),
                   "updates": result.updates,
                   "loads": {k: {"success_rate": r["success_rate"], "ge_3cm": r["ge_3cm"],
                                 "mean_steps": r["mean_steps"], "steps_ratio": r["steps_ratio"]}
                             for k, r in table.items()}}
            rows.append(row)
            cells = " | ".join(f"{100 * r['success_rate']:.2f} % | {r['steps_ratio']:.3f}"
                               for r in row["loads"].values())
            print(f"| {name} | {seed} | {seconds:.0f} | {cells} |", flush=True)
    if args.json:
        print(json.dumps({"quick": args.quick, "trajectories": args.trajectories,
                          "episodes": args.episodes, "rows": rows},
                         separators=(",", ":")))
    return 0


if __name__ == "__main__":
    sys.exit(main())
