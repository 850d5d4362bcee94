"""Policy benchmark: training time of both presets, Table I of the shipped policies beside the
exact planner, the greedy baseline and the paper, and Tables II/III, in one run.

    python bench/policy.py [--policies paper,improved] [--trajectories 10000] [--seed 0]
                           [--no-train] [--quick] [--json]

Per policy: its preset retrained from scratch with the card's seed (timed: wall and CPU
seconds, with the load average, since the machine is shared; the target for ``improved`` is
60 s on two cores), checked to give the shipped weights bit for bit; a fresh batched evaluation
at the five loads (timed: the budget is 60 s for 10 000 trajectories at five loads); and per
load the success rate (the plan's error, its closest point to the target, <= 1.5 cm) with its
95 % interval, mean transitions and their ratio to the fair optimum (fewest actions to any
lattice point within 1 cm of the target). ``--no-train`` quotes the card's training time
instead. With ``--json`` the last line is one JSON object of the figures. ``--quick`` (what CI
runs, seconds): the improved policy only, its training stopped after 256 episodes (so
``same_weights`` is null), 200 trajectories.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import tempfile
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from br2lab.control.policy import WEIGHTS_FILE, load_policy  # noqa: E402
from br2lab.learning.cli import (  # noqa: E402
    LOADS_G,
    format_table_one,
    format_tables_two_three,
    run_evaluation,
)
from br2lab.learning.dqn import DQNConfig, train  # noqa: E402
from br2lab.physics.modelfile import load_model  # noqa: E402
from br2lab.physics.workspace import load_workspaces  # noqa: E402

KEYS = ("n", "le_1_5cm", "between_1_5_and_3cm", "ge_3cm", "success_rate", "success_ci95",
        "reached_1cm_rate", "mean_error_cm", "mean_steps", "mean_optimal_steps", "steps_ratio")


def _compact(row: dict) -> dict:
    return {k: (round(v, 5) if isinstance(v, float) else v) for k, v in row.items() if k in KEYS}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policies", default="paper,improved")
    parser.add_argument("--trajectories", type=int, default=10_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-train", action="store_true",
                        help="quote the cards' training times instead of retraining")
    parser.add_argument("--quick", action="store_true",
                        help="improved only, 256 training episodes, 200 trajectories")
    parser.add_argument("--json", action="store_true", help="last line: one JSON object")
    args = parser.parse_args()
    if args.quick:
        args.policies, args.trajectories = "improved", 200

    model = load_model().model
    workspaces = load_workspaces(model, LOADS_G)
    figures: dict = {"quick": args.quick, "trajectories": args.trajectories, "seed": args.seed,
                     "policies": {}}
    for name in [p for p in args.policies.split(",") if p]:
        policy = load_policy(name, model=model)
        training = policy.card.get("training", {})
        train_figures = {"train_seconds": training.get("seconds"),
                         "train_cpu_seconds": training.get("cpu_seconds"),
                         "train_source": "card"}
        if not args.no_train:
            train_figures = _retrain(policy.card, workspaces[0.0],
                                     stop_after_episodes=256 if args.quick else None)
            print(f"{name}: trained in {train_figures['train_seconds']} s wall, "
                  f"{train_figures['train_cpu_seconds']} s CPU (load average "
                  f"{train_figures['loadavg']}), same weights as shipped: "
                  f"{train_figures['same_weights']}", flush=True)
        torch.set_num_threads(2)
        start = time.perf_counter()
        evaluation = run_evaluation(policy, model, workspaces, args.trajectories, args.seed)
        seconds = time.perf_counter() - start
        print(format_table_one(policy.name, evaluation))
        print(format_tables_two_three(evaluation["tables_II_III"]))
        print(f"{name}: evaluation {seconds:.1f} s (Table I with both baselines "
              f"{evaluation['seconds_table_I']:.1f} s); training "
              f"{train_figures['train_seconds']} s, {training.get('episodes')} episodes, "
              f"{training.get('updates')} updates\n")
        table = evaluation["table_I"]
        figures["policies"][name] = {
            **train_figures, "eval_seconds": round(seconds, 2),
            "table_I": {k: _compact(r) for k, r in table.items()},
            "tables_II_III": evaluation["tables_II_III"]}
        figures["exact"] = {k: _compact(r["exact"]) for k, r in table.items()}
        figures["greedy"] = {k: _compact(r["greedy"]) for k, r in table.items()}
        figures["paper"] = {k: r["paper"] for k, r in table.items()}
    if args.json:
        print(json.dumps(figures, separators=(",", ":")))
    return 0


def _retrain(card: dict, workspace, stop_after_episodes: int | None = None) -> dict:
    """Train the card's config from scratch (its own seed and thread count): the seconds, and
    whether the weights are the shipped ones bit for bit (None when stopped early)."""
    config = DQNConfig.from_dict(card["config"])
    before = _loadavg()
    result = train(config, workspace, stop_after_episodes=stop_after_episodes)
    with tempfile.TemporaryDirectory() as tmp:
        weights = Path(tmp) / WEIGHTS_FILE  # the archive's name is part of the file's bytes
        torch.save(result.q_network.state_dict(), weights)
        digest = hashlib.sha256(weights.read_bytes()).hexdigest()
    return {"train_seconds": round(result.seconds, 1),
            "train_cpu_seconds": round(result.cpu_seconds, 1), "train_source": "measured",
            "loadavg": f"{before} to {_loadavg()}",
            "same_weights": None if result.stopped_early else digest == card["weights_sha256"]}


def _loadavg() -> str:
    """The one-minute load average: how many other jobs shared the two cores."""
    return Path("/proc/loadavg").read_text().split()[0]


if __name__ == "__main__":
    sys.exit(main())
