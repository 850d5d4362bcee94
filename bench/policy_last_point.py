"""Table I read the paper's way: the error at the point a fixed-length greedy episode ends on.

    python bench/policy_last_point.py [--policies paper,improved] [--loads 0,18]
                                      [--trajectories 10000] [--seed 0] [--quick] [--json]

``br2lab evaluate`` counts the error of the *plan*: the path up to the closest point the rollout
visited (the stop rule of ``br2lab.control.rollout``). The paper's episodes end at the 1 cm
threshold, at iter_max or at a pressure limit, on whatever point they are. This runs that protocol
on the same pairs (``draw_pairs``, same seed): greedy actions (masked for a policy trained with
masking), stop at 1 cm, at a pressure limit (the policy stays) or after ``--max-steps`` transitions
(default: the preset's training ``max_episode_steps``, the paper's iter_max), and bins the error of
the last point beside the plan's. With ``--json`` the last line is one JSON object (per policy and
load: both success rates and the trajectories); ``--quick`` (what CI runs) takes 200
trajectories.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from br2lab.control.mdp import transition, valid_actions  # noqa: E402
from br2lab.control.policy import load_policy  # noqa: E402
from br2lab.control.rollout import rollout  # noqa: E402
from br2lab.learning.evaluation import draw_pairs  # noqa: E402
from br2lab.physics.modelfile import load_model  # noqa: E402
from br2lab.physics.workspace import REACH_TOL_M, load_workspaces  # noqa: E402


def last_point_errors(policy, workspace, sources, targets_m, max_steps: int) -> np.ndarray:
    tips = workspace.tips_m[0]
    ib, ir = sources[:, 0].copy(), sources[:, 1].copy()
    active = np.linalg.norm(tips[ib, ir] - targets_m, axis=1) > REACH_TOL_M
    for _ in range(max_steps):
        rows = np.flatnonzero(active)
        if rows.size == 0:
            break
        obs = policy.observe(tips, ib[rows], ir[rows], targets_m[rows])
        mask = valid_actions(ib[rows], ir[rows], workspace.lattice) if policy.mask_invalid else None
        nb, nr, ok = transition(ib[rows], ir[rows], policy.greedy_actions(obs, mask),
                                workspace.lattice)
        active[rows[~ok]] = False                      # the -100 rule: the episode ends there
        ib[rows], ir[rows] = nb, nr
        err = np.linalg.norm(tips[ib[rows], ir[rows]] - targets_m[rows], axis=1)
        active[rows[err <= REACH_TOL_M]] = False
    return np.linalg.norm(tips[ib, ir] - targets_m, axis=1)


def _bins(err_m: np.ndarray) -> str:
    cm = err_m * 100
    return (f"{int((cm <= 1.5).sum()):5d} {int(((cm > 1.5) & (cm < 3)).sum()):5d} "
            f"{int((cm >= 3).sum()):5d}  {100 * np.mean(cm <= 1.5):6.2f} %")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policies", default="paper,improved")
    parser.add_argument("--loads", default="0,18")
    parser.add_argument("--trajectories", type=int, default=10_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-steps", type=int, help="default: the preset's max_episode_steps")
    parser.add_argument("--quick", action="store_true", help="200 trajectories")
    parser.add_argument("--json", action="store_true", help="last line: one JSON object")
    args = parser.parse_args()
    if args.quick:
        args.trajectories = 200
    figures: dict = {"quick": args.quick, "trajectories": args.trajectories, "policies": {}}
    model = load_model().model
    loads = [float(x) for x in args.loads.split(",")]
    print("policy    load  max_steps | last point: <=1.5 1.5-3 >=3 success | "
          "plan (Table I): <=1.5 1.5-3 >=3 success")
    for name in args.policies.split(","):
        policy = load_policy(name, model=model)
        max_steps = args.max_steps or int(policy.card["config"]["max_episode_steps"])
        for load, ws in load_workspaces(model, loads, policy.lattice).items():
            sources, target_idx = draw_pairs(ws, args.trajectories, args.seed)
            targets = ws.tips_m[0][target_idx[:, 0], target_idx[:, 1]]
            last = last_point_errors(policy, ws, sources, targets, max_steps)
            plan = rollout(policy, ws, sources, targets).final_error_m
            print(f"{name:<9} {load:4g}  {max_steps:9d} | {_bins(last)} | {_bins(plan)}")
            figures["policies"].setdefault(name, {})[f"{load:g}"] = {
                "max_steps": max_steps,
                "last_point_success_rate": round(float(np.mean(last <= 0.015)), 5),
                "plan_success_rate": round(float(np.mean(plan <= 0.015)), 5)}
    if args.json:
        print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
