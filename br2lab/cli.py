"""The ``br2lab`` command line: one subcommand per job, heavy imports deferred to the command.

Bad input exits with status 2 and a message naming the field (argparse's own convention).
"""

from __future__ import annotations

import argparse
import importlib
import sys

from br2lab.cliargs import add_cache_option, add_model_option, load_model_arg, parse_loads

COMMAND_MODULES = ("br2lab.learning.cli", "br2lab.rig.cli", "br2lab.runs.cli", "br2lab.client",
                   "br2lab.service.cli", "br2lab.service.doctor")
"""Modules whose ``add_commands(subparsers)`` add their subcommands (train, evaluate, sweep,
rig, calibrate, session, serve, doctor); each imports its heavy libraries inside the
command."""


def cmd_workspace(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from br2lab.physics.workspace import Lattice, load_workspaces, sampled_workspace
    from br2lab.units import PAPER_LOADS_G

    model_file = load_model_arg(args)
    model = model_file.model
    lattice = Lattice.from_arm(model.arm)
    if lattice is None and args.plot:
        print(f"br2lab workspace: error: --plot draws a lattice's figures (Fig. 2 and 5); arm "
              f"{model.arm.name} has no [lattice]", file=sys.stderr)
        return 2
    print(f"model {model_file.name} {model.hash()}  arm {model.arm.name}  cache "
          f"{args.cache_dir or '(default)'}"
          + ("" if lattice else "  (no lattice: a sampled workspace)"))
    rows = []
    loads = args.loads or list(PAPER_LOADS_G)
    with tqdm(total=len(loads), desc="workspace", unit="load", file=sys.stderr) as bar:
        def progress(load, workspace):
            rows.append(workspace)
            bar.update(1)
        if lattice is None:
            for load in loads:
                progress(load, sampled_workspace(model, load, cache_dir=args.cache_dir))
        else:
            workspaces = load_workspaces(model, loads, cache_dir=args.cache_dir,
                                         progress=progress)
    print(f"{'load (g)':>8}  {'points':>6}  {'x (cm)':>15}  {'y (cm)':>15}  {'z (cm)':>15}  "
          f"{'seconds':>8}")
    for ws in rows:
        low, high = ws.bounding_box()
        span = "  ".join(f"{lo * 100:6.2f} .. {hi * 100:5.2f}" for lo, hi in zip(low, high))
        source = "cached" if ws.cached else f"{ws.seconds:8.3f}"
        print(f"{ws.load_g:8g}  {len(ws.tips_m.reshape(-1, 3)):6d}  {span}  {source:>8}")
    if args.plot:
        from br2lab.learning.plots import plot_workspace_figures

        print(f"wrote {plot_workspace_figures(workspaces, args.plot)}")
    return 0


DESCRIPTION = """Lab control for the BR² soft continuum arm: the rod model and its workspace,
DQN policies trained on it, the rig (regulators over ZeroMQ or serial, digitizers), calibration
of the model from digitized runs, and the REST service with its web UI."""

EPILOG = """Start with `br2lab serve` (the service and web UI on the simulated rig), `br2lab
doctor` (is this computer ready?) or `br2lab rig check RIGFILE` (is the hardware there?).
`br2lab COMMAND --help` describes each command; the README lists the environment variables
(BR2LAB_DATA_DIR, BR2LAB_CACHE_DIR, BR2LAB_MODEL, ...)."""


def build_parser() -> argparse.ArgumentParser:
    from br2lab import __version__

    parser = argparse.ArgumentParser(prog="br2lab", description=DESCRIPTION, epilog=EPILOG)
    parser.add_argument("--version", action="version", version=f"br2lab {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    ws = sub.add_parser("workspace", help="compute (or load from cache) the tip tables per load")
    ws.add_argument("--loads", type=parse_loads, default=None,
                    help="tip loads in grams, comma separated (default 0,6,9,12,18)")
    ws.add_argument("--plot", metavar="FILE", help="draw Fig. 2 and Fig. 5 into FILE (png/pdf/svg)")
    add_model_option(ws)
    add_cache_option(ws)
    ws.set_defaults(func=cmd_workspace)
    for module in COMMAND_MODULES:
        importlib.import_module(module).add_commands(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except ValueError as error:  # bad input found past argparse: same exit status, named field
        parser.exit(2, f"br2lab {args.command}: error: {error}\n")


if __name__ == "__main__":
    sys.exit(main())
