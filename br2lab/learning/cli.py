"""The ``train``, ``evaluate`` and ``sweep`` subcommands (``br2lab.cli`` calls
``add_commands``).

    br2lab train --preset paper|improved [--seed S] [--out policies/NAME]
    br2lab evaluate [--policy P] [--loads 0,6,9,12,18] [--trajectories 10000] [--seed S]
                    [--json FILE] [--plots DIR] [--update-card]
    br2lab sweep [FILE.toml | --preset P --seeds 0-9 [--episodes N] [--model M] [--loads L]]
                 [--address ADDR] --json OUT [--dir DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

from br2lab import cliargs
from br2lab.units import PAPER_LOADS_G

LOADS_G = list(PAPER_LOADS_G)
TABLE_II_LOADS_G = [0.0, 6.0, 9.0, 12.0]
PRESET_NAMES = ("improved", "paper", "family")
"""``br2lab.learning.dqn.PRESETS``' names, repeated here so that building the parser does not
import torch."""
SWEEP_FLAGS = {"presets": "--preset", "seeds": "--seeds", "models": "--model",
               "episodes": "--episodes", "loads": "--loads", "trajectories": "--trajectories"}
"""The sweep keys the command line sets, and the flag each is given by."""



def add_commands(subparsers) -> None:
    """Register ``train`` and ``evaluate`` on the ``br2lab`` parser's subparsers."""
    tr = subparsers.add_parser("train", help="train a Q-network (paper or improved preset)")
    tr.add_argument("--preset", choices=PRESET_NAMES, default="improved",
                    help="the paper's recipe or the improved one (default improved)")
    tr.add_argument("--seed", type=cliargs.seed, default=0,
                    help="seed of everything random (training is bit-for-bit reproducible)")
    tr.add_argument("--out", metavar="DIR", help="policy directory (default policies/<preset>)")
    tr.add_argument("--episodes", type=cliargs.positive_int,
                    help="override the preset's episode count")
    tr.add_argument("--checkpoint", metavar="FILE",
                    help="checkpoint file (default <cache>/checkpoints/<name>-s<seed>.pt)")
    tr.add_argument("--checkpoint-every", type=cliargs.positive_int, metavar="EPISODES",
                    help="episodes between checkpoints (default: a tenth of the run)")
    tr.add_argument("--resume", metavar="FILE", help="continue from this checkpoint")
    tr.add_argument("--trajectories", type=cliargs.positive_int, default=10_000,
                    help="trajectories per load of the evaluation written into the card")
    tr.add_argument("--no-evaluate", action="store_true", help="skip the evaluation")
    cliargs.add_model_option(tr)
    cliargs.add_cache_option(tr)
    tr.add_argument("--quiet", action="store_true", help="no progress bar")
    tr.set_defaults(func=cmd_train)

    ev = subparsers.add_parser("evaluate",
                               help="Tables I-III of a policy against the exact optimum")
    ev.add_argument("--policy", metavar="NAME", help="policy name or directory (default: the "
                    "default policy)")
    ev.add_argument("--loads", type=cliargs.parse_loads, default=LOADS_G,
                    help="tip loads in grams, comma separated (default 0,6,9,12,18)")
    ev.add_argument("--trajectories", type=cliargs.positive_int, default=10_000,
                    help="source-target pairs per load (default 10000, as the paper)")
    ev.add_argument("--seed", type=cliargs.seed, default=0,
                    help="seed of the pairs (shared by every method compared)")
    ev.add_argument("--json", metavar="FILE", help="write Table I as JSON, one object per load")
    ev.add_argument("--plots", metavar="DIR", help="write Fig. 3 and Fig. 4 into DIR")
    ev.add_argument("--update-card", action="store_true",
                    help="store the figures in the policy's card.json")
    ev.add_argument("--force", action="store_true", help="load a policy trained on another model")
    ev.add_argument("--arms", type=cliargs.positive_int, metavar="N",
                    help="Table I on N held-out random arms around the model (seeds 0 to N-1, "
                         "never a family policy's training arms), each against its own exact "
                         "optimum, instead of on the model itself")
    cliargs.add_model_option(ev)
    cliargs.add_cache_option(ev)
    ev.set_defaults(func=cmd_evaluate)

    sw = subparsers.add_parser(
        "sweep", help="train and evaluate presets x seeds (x variants x models) on Ray",
        description="Each trial is `br2lab train` of one seed, evaluated; trials run as Ray "
        "tasks (embedded on this machine's cores, or on a cluster with --address). A rerun "
        "with the same --dir skips the trials that finished.")
    sw.add_argument("file", nargs="?", metavar="FILE.toml",
                    help="sweep file (docs/policy.md); or give --preset and --seeds")
    sw.add_argument("--preset", choices=PRESET_NAMES, help="the preset of every trial")
    sw.add_argument("--seeds", type=_seeds, metavar="RANGE", help="e.g. 0-9 or 0,3,5-7")
    sw.add_argument("--episodes", type=cliargs.positive_int,
                    help="override the preset's episode count")
    sw.add_argument("--model", metavar="NAME|FILE", help="the rod model (default: nominal)")
    sw.add_argument("--arm", metavar="NAME|FILE", default=None,
                    help="the arm (default $BR2LAB_ARM, else the BR²): the DQN learns on its "
                         "pressure lattice, so an arm without one is refused; another arm "
                         "than the BR² needs --model, a model file of it")
    sw.add_argument("--loads", type=cliargs.parse_loads,
                    help="evaluation loads in grams (default 0,6,9,12,18)")
    sw.add_argument("--trajectories", type=cliargs.positive_int,
                    help="evaluation trajectories per load (default 10000)")
    sw.add_argument("--address", metavar="ADDR",
                    help="Ray cluster: 'auto' (this machine's `ray start`) or ray://host:10001; "
                         "default: embedded Ray on this machine's cores")
    sw.add_argument("--json", required=True, metavar="OUT",
                    help="write every trial and the summary per configuration here")
    sw.add_argument("--dir", metavar="DIR",
                    help="trials' policy directories (default: OUT without its suffix)")
    sw.add_argument("--quiet", action="store_true", help="no progress bar")
    sw.set_defaults(func=cmd_sweep)


def _seeds(text: str) -> tuple[int, ...]:
    from br2lab.learning.sweep import SweepError, parse_seeds

    try:
        return parse_seeds(text, "--seeds")
    except SweepError as error:
        raise argparse.ArgumentTypeError(str(error).removeprefix("--seeds: ")) from None


def cmd_train(args: argparse.Namespace) -> int:
    from br2lab.control.policy import policy_dir
    from br2lab.learning.artifact import save_policy
    from br2lab.learning.dqn import PRESETS, train
    from br2lab.learning.family import training_pool
    from br2lab.physics.workspace import default_cache_dir

    config = PRESETS[args.preset].replace(seed=args.seed)
    if args.episodes:
        config = config.replace(episodes=args.episodes)
    config = config.replace(checkpoint_every=args.checkpoint_every
                            or max(1, config.episodes // 10))
    # resolved once: a bare --out NAME is ./NAME, and the evaluation must read that directory,
    # not policies/NAME (a bare name given to load_policy is looked up in policy_dir())
    out = (Path(args.out) if args.out else policy_dir() / args.preset).resolve()
    cache = Path(args.cache_dir) if args.cache_dir else default_cache_dir()
    checkpoint = (Path(args.checkpoint) if args.checkpoint
                  else cache / "checkpoints" / f"{out.name}-s{config.seed}.pt")
    model_file = cliargs.load_model_arg(args)
    model = model_file.model
    workspace = training_pool(config, model, args.cache_dir)
    print(f"train {config.preset}: seed {config.seed}, {config.episodes} episodes, "
          f"model {model_file.name} {model.hash()}"
          + (f" and {config.arms - 1} random arms of its family" if config.arms else "")
          + f", checkpoint {checkpoint}")
    result = train(config, workspace, checkpoint=checkpoint, resume=args.resume,
                   progress=not args.quiet)
    save_policy(out, result, workspace, model)
    print(f"trained in {result.seconds:.1f} s: {result.episodes} episodes, {result.env_steps} "
          f"env steps, {result.updates} updates; wrote {out}")
    if not args.no_evaluate:
        return _evaluate_and_report(str(out), model, LOADS_G, args.trajectories, 0, None, None,
                                    True, False, args.cache_dir)
    return 0


def cmd_evaluate(args: argparse.Namespace) -> int:
    model_file = cliargs.load_model_arg(args)
    if args.arms:
        return _evaluate_arms(args, model_file)
    return _evaluate_and_report(args.policy, model_file.model, args.loads,
                                args.trajectories, args.seed, args.json, args.plots,
                                args.update_card, args.force, args.cache_dir,
                                model_file.uncertainty)


def _evaluate_arms(args: argparse.Namespace, model_file) -> int:
    """``br2lab evaluate --arms N``: Table I per held-out arm and over them all."""
    from br2lab.control.policy import load_policy, policy_at
    from br2lab.learning.family import evaluate_arms, heldout_arms

    name, policies = policy_at(args.policy) if args.policy else (None, None)
    policy = load_policy(name, model=model_file.model, force=args.force, directory=policies,
                         uncertainty=model_file.uncertainty)
    result = evaluate_arms(policy, model_file.model, heldout_arms(model_file.arm, args.arms),
                           args.loads, args.trajectories, args.seed, args.cache_dir)
    print(format_arms(result))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0


def format_arms(result: dict) -> str:
    """``evaluate_arms``' figures: a line per arm (success and steps over the optimum at each
    load, the exact planner's steps beside), then over all arms."""
    keys = list(result["summary"]["loads"])
    head = "  ".join(f"{k + ' g':>7} succ  steps/opt  exact" for k in keys)
    lines = [f"Table I of {result['policy']} on {len(result['arms'])} held-out arms, "
             f"{result['trajectories']} trajectories per arm and load, seed {result['seed']}; "
             "success = plan error <= 1.5 cm; steps over that arm's exact optimum",
             f"{'arm':>5} {'accepted':>8}  {head}"]
    for row in result["arms"]:
        cells = "  ".join(f"{'':>7} {_pct(r['success_rate'])} {r['steps_ratio']:9.3f} "
                          f"{r['exact']['steps_ratio']:6.3f}" for r in row["loads"].values())
        lines.append(f"{row['seed']:>5} {'yes' if row['accepted'] else 'no':>8}  {cells}")
    summary = result["summary"]
    cells = "  ".join(f"{'':>7} {_pct(v['success_rate'])} {v['steps_over_optimal']:9.3f} "
                      f"{v['exact_steps_over_optimal']:6.3f}" for v in summary["loads"].values())
    lines.append(f"{'all':>5} {summary['accepted']:>8}  {cells}")
    lines.append(f"worst arm: {_pct(summary['per_arm_success_min'])}")
    return "\n".join(lines)


def cmd_sweep(args: argparse.Namespace) -> int:
    from br2lab.learning.runner import TaskError
    from br2lab.learning.sweep import (
        SweepError,
        format_summary,
        load_sweep_file,
        parse_sweep,
        run_sweep,
    )

    given = {key: getattr(args, flag[2:]) for key, flag in SWEEP_FLAGS.items()
             if getattr(args, flag[2:]) is not None}
    _check_sweep_arm(args)
    if args.file is not None:
        if given:
            raise SweepError(f"give the sweep in {args.file} or with "
                             f"{', '.join(SWEEP_FLAGS[k] for k in given)}, not both")
        sweep = load_sweep_file(args.file)
    else:
        for key in ("presets", "seeds"):
            if key not in given:
                raise SweepError(f"{SWEEP_FLAGS[key]} is required without a sweep file")
        data = {**given, "presets": [args.preset], "seeds": list(args.seeds)}
        if args.model is not None:
            data["models"] = [args.model]
        sweep = parse_sweep(data, source="br2lab sweep", names=SWEEP_FLAGS)
    out = Path(args.json)
    directory = Path(args.dir) if args.dir else out.with_suffix("")
    if directory == out:
        directory = out.with_name(out.name + ".d")
    print(f"sweep: {len(sweep.presets)} preset(s) x {len(sweep.variants)} variant(s) x "
          f"{len(sweep.models)} model(s) x {len(sweep.seeds)} seed(s) into {directory}, Ray "
          f"{args.address or 'embedded'}")
    try:
        result = run_sweep(sweep, out, directory, address=args.address,
                           progress=not args.quiet)
    except TaskError as error:
        print(f"br2lab sweep: {error}\nthe finished trials are in {directory}; rerun the same "
              "command to do only the others")
        return 1
    except ConnectionError as error:  # ray.init found no cluster at --address
        raise SweepError(f"--address {args.address}: no Ray cluster answered ({error})") from None
    print(format_summary(result["summary"]))
    print(f"wrote {out} and {result['figure']}")
    return 0


def _check_sweep_arm(args: argparse.Namespace) -> None:
    """``--arm`` (or ``$BR2LAB_ARM``): a ``SweepError`` (exit 2) for an arm without a pressure
    lattice, naming the size one over its channels would have, and for another arm than the
    BR² without a model file of it (the sweep's models are named, and a name is the BR²'s)."""
    import math

    from br2lab.learning.sweep import SweepError
    from br2lab.physics.arm import LATTICE_MAX_POINTS, LEGACY_ARM, ArmError, load_arm
    from br2lab.physics.modelfile import ModelFileError, load_model

    name = args.arm or os.environ.get("BR2LAB_ARM") or None
    if name is None:
        return
    try:
        arm = load_arm(name)
    except ArmError as exc:
        raise SweepError(f"--arm: {exc}") from None
    if arm.lattice_spec is None:
        n = len(arm.channel_names)
        steps = math.floor(LATTICE_MAX_POINTS ** (1.0 / n)) + 1
        raise SweepError(
            f"--arm {arm.name}: the DQN learns on a pressure lattice and this arm has none: a "
            f"lattice over its {n} channels of as few as {steps} steps each would hold "
            f"{steps ** n:,} points, more than the {LATTICE_MAX_POINTS:,} an arm's lattice may "
            "(plan it with the continuous planner: POST /plan, method continuous)")
    if arm.name != LEGACY_ARM:
        if args.model is None or args.file is not None:
            raise SweepError(f"--arm {arm.name}: give --model, a model file of this arm (the "
                             "sweep names its models, and a bare name is the BR²'s)")
        try:
            load_model(args.model, arm=arm.name)
        except (ModelFileError, ArmError) as exc:
            raise SweepError(f"--model: {exc}") from None


def run_evaluation(policy, model, workspaces: dict, n: int, seed: int) -> dict:
    """Table I at every load and Tables II/III: the dict stored in a card's ``evaluation``."""
    from br2lab.learning.evaluation import evaluate, paper_waypoints_m, waypoint_tables

    start = time.perf_counter()
    table_one = evaluate(policy, workspaces, n=n, seed=seed)
    seconds_one = time.perf_counter() - start
    tables = None
    if 0.0 in workspaces:
        try:
            waypoints = paper_waypoints_m(workspaces[0.0])
        except ValueError:  # a lattice without the paper's pressures (small test lattices)
            waypoints = None
        if waypoints is not None:
            wl = {load: workspaces[load] for load in TABLE_II_LOADS_G if load in workspaces}
            tables = waypoint_tables(policy, model, wl, waypoints)
    return {"trajectories": n, "seed": seed, "seconds_table_I": round(seconds_one, 2),
            "table_I": table_one, "tables_II_III": tables}


def _evaluate_and_report(name, model, loads, n, seed, json_path, plots, update_card, force,
                         cache_dir, uncertainty=None) -> int:
    from br2lab.control.policy import load_policy, policy_at, read_card
    from br2lab.learning.artifact import write_card
    from br2lab.physics.workspace import load_workspaces

    name, policies = policy_at(name)          # --policy NAME, or a policy's folder
    policy = load_policy(name, model=model, force=force, directory=policies,
                         uncertainty=uncertainty)
    workspaces = load_workspaces(model, sorted(set(loads) | {0.0}), policy.lattice,
                                 cache_dir=cache_dir)
    evaluation = run_evaluation(policy, model, {k: workspaces[k] for k in sorted(set(loads))},
                                n, seed)
    print(format_table_one(policy.name, evaluation))
    if evaluation["tables_II_III"]:
        print(format_tables_two_three(evaluation["tables_II_III"]))
    if json_path:
        Path(json_path).parent.mkdir(parents=True, exist_ok=True)
        Path(json_path).write_text(json.dumps(evaluation["table_I"], indent=2) + "\n")
        print(f"wrote {json_path}")
    if plots:
        from br2lab.learning.evaluation import fig3_waypoints, trajectory_legs
        from br2lab.learning.plots import plot_adaptive_steps, plot_trajectories

        legs = [trajectory_legs(policy, workspaces[0.0], wps)
                for wps in fig3_waypoints(policy.lattice)]
        directory = Path(plots)
        print(f"wrote {plot_trajectories(workspaces[0.0], legs, directory / 'fig3.png')}")
        print(f"wrote {plot_adaptive_steps(legs, directory / 'fig4.png')}")
    if update_card:
        path, card = read_card(name, policies)
        card["evaluation"] = evaluation
        write_card(path, card)
        print(f"updated {path / 'card.json'}")
    return 0


def _pct(x: float) -> str:
    return f"{100 * x:6.2f} %"


def format_table_one(policy_name: str, evaluation: dict) -> str:
    rows = [f"Table I: {policy_name}, {evaluation['trajectories']} trajectories per load, seed "
            f"{evaluation['seed']} ({evaluation['seconds_table_I']:.1f} s); greedy rollouts; "
            "success = plan error <= 1.5 cm (closest point visited)",
            f"{'load':>4}  {'method':<8} {'<=1.5cm':>7} {'1.5-3cm':>7} {'>=3cm':>6} "
            f"{'success':>8}  {'95 % CI':>17}  {'steps':>5} {'optimum':>7} {'ratio':>5}"]
    for key, row in evaluation["table_I"].items():
        for label, r in (("policy", row), ("exact", row.get("exact")),
                         ("greedy", row.get("greedy")), ("paper", row.get("paper"))):
            if not r:
                continue
            ci = (f"[{100 * r['success_ci95'][0]:.2f}, {100 * r['success_ci95'][1]:.2f}] %"
                  if "success_ci95" in r else "")
            steps = (f"{r['mean_steps']:5.2f} {r['mean_optimal_steps']:7.2f} "
                     f"{r['steps_ratio']:5.2f}" if "mean_steps" in r else "")
            rows.append(f"{key if label == 'policy' else '':>4}  {label:<8} {r['le_1_5cm']:7d} "
                        f"{r['between_1_5_and_3cm']:7d} {r['ge_3cm']:6d} "
                        f"{_pct(r['success_rate']):>8}  {ci:>17}  {steps}")
    return "\n".join(rows)


def format_tables_two_three(tables: dict) -> str:
    rows = ["Tables II/III (simulation): pressures (bend, rot1) kPa and error cm per waypoint "
            "[the exact planner's error]; * = unreachable (nearest reachable point in cm)"]
    for key, entry in tables.items():
        cells = []
        for leg in entry["waypoints"]:
            mark = "" if leg["reachable"] else f" *({leg['closest_reachable_cm']:.2f})"
            cells.append(f"({leg['pressures_kpa'][0]:6.2f}, {leg['pressures_kpa'][1]:6.2f}) "
                         f"{leg['error_cm']:4.2f} [{leg['exact_error_cm']:4.2f}]{mark}")
        rows.append(f"{key:>3} g  " + "  |  ".join(cells))
    return "\n".join(rows)

