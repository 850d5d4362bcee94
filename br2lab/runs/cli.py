"""``br2lab calibrate``: fit a model to runs in the run store and write it as a model file.

    br2lab calibrate --runs 3,4 --out models/NAME.json [--model BASE] [--fit a,b,...]
                     [--pressures commanded|measured] [--folds 5] [--acknowledge] [--force]
                     [--data-dir DIR]

The store is opened read-only, so this works beside a running service; runs it is still
recording are refused. An existing --out is not replaced without --force, and one beside a
model of the same name in another case (ARM-A.json beside arm-a.json) not at all. Bad input
(an unknown run, too few points, parameters the points cannot tell apart) exits 2 naming the
field; so does a weak fit (every session at one load, or a parameter whose sd exceeds its
value) unless --acknowledge keeps it, its warnings in the file.
"""

from __future__ import annotations

import argparse
import sqlite3
import sys
from pathlib import Path

from br2lab.cliargs import add_model_option, load_model_arg


def _run_ids(text: str) -> list[int]:
    try:
        ids = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected run ids like 3,4, got {text!r}") from None
    if not ids or any(i < 1 for i in ids):
        raise argparse.ArgumentTypeError(f"expected run ids like 3,4, got {text!r}")
    return ids


def add_commands(subparsers) -> None:
    p = subparsers.add_parser("calibrate", help="fit the rod model to digitized runs and write "
                                                "a model file")
    p.add_argument("--runs", type=_run_ids, required=True, metavar="IDS",
                   help="run ids, comma separated (calibration sessions, or any measured runs)")
    p.add_argument("--out", required=True, metavar="FILE",
                   help="the model file to write (models/NAME.json; NAME is the model's name)")
    add_model_option(p)
    p.add_argument("--fit", metavar="PARAMS", default=None,
                   help="rod parameters to fit, comma separated (default: the arm's stiffness, "
                        "FREE laws and every term a real arm adds; docs/model.md)")
    p.add_argument("--pressures", choices=("commanded", "measured"), default="commanded",
                   help="fit against what was commanded (the chain, regulators included; the "
                        "default) or what the regulators reported")
    p.add_argument("--folds", type=int, default=5, help="k-fold held-out error (0: none)")
    p.add_argument("--acknowledge", action="store_true",
                   help="keep a weak fit (every session at one load, or a parameter whose sd "
                        "exceeds its value) with its warnings on its card and in its plans")
    p.add_argument("--force", action="store_true",
                   help="replace --out if it exists (policies and runs bound to the old model's "
                        "hash will no longer find it)")
    p.add_argument("--data-dir", metavar="DIR", help="folder of the run store")
    p.set_defaults(func=cmd_calibrate)


def cmd_calibrate(args: argparse.Namespace) -> int:
    from br2lab.control.calibration import CalibrationError, FitRun, fit
    from br2lab.physics.modelfile import ModelNameTaken, same_name, save_model
    from br2lab.runs.store import (
        LIVE_STATES,
        RunNotFound,
        RunStore,
        StoreFault,
        default_data_dir,
    )

    base = load_model_arg(args)
    out = Path(args.out)
    same = same_name(out.stem, [out.parent]) if out.parent.is_dir() else None
    if same is not None and same != out.stem:   # one model whatever the case, --force or not
        raise CalibrationError("out", f"a model named {same!r} is in {out.parent} already "
                                      f"({same}.json): model names are unique whatever their "
                                      "case (a file system that ignores case has one file "
                                      "for both); choose another name")
    if out.exists() and not args.force:       # before seconds of fitting
        raise CalibrationError("out", f"{out} exists: a model file is not replaced (policies "
                                      "and runs are bound to its hash); choose another name, "
                                      "or --force")
    folder = Path(args.data_dir) if args.data_dir else default_data_dir()
    try:
        store = RunStore(folder / "runs.sqlite3", read_only=True)
    except (RunNotFound, StoreFault, sqlite3.Error) as exc:
        raise CalibrationError("data-dir", str(exc).strip("'\"")) from None
    try:
        runs = []
        for run_id in args.runs:
            try:
                run = store.get_whole_run(run_id)
            except RunNotFound:
                raise CalibrationError("runs", f"no run {run_id} in {store.path}") from None
            if run["state"] in LIVE_STATES:      # a service is recording it: not all there yet
                raise CalibrationError("runs", f"run {run_id} is still {run['state']}")
            setpoints = store.setpoints(run_id)
            channels = sorted({c for sp in setpoints for c in sp["pressures_kpa"]})
            if setpoints and channels != sorted(base.arm.channel_names):
                raise CalibrationError("runs", f"run {run_id} drove channels "
                                               f"{', '.join(channels)}; model {base.name}'s arm "
                                               f"{base.arm.name} has "
                                               f"{', '.join(base.arm.channel_names)}")
            runs.append(FitRun.from_records(run, setpoints, store.samples(run_id)))
    except StoreFault as exc:                    # damaged: a run's row, or the file
        raise CalibrationError("data-dir", str(exc)) from None
    finally:
        store.close()
    params = tuple(p for p in args.fit.split(",") if p) if args.fit else None
    n_points = sum(len(r.index) for r in runs)
    print(f"fitting {base.name} to runs {', '.join(map(str, args.runs))} ({n_points} points, "
          f"{args.folds} folds): a fit takes seconds to a minute", file=sys.stderr, flush=True)
    fitted = fit(base, runs, name=out.stem, params=params, pressures=args.pressures,
                 folds=args.folds, acknowledge=args.acknowledge,
                 progress=lambda line: print(f"  {line}", file=sys.stderr, flush=True))
    report = fitted.fit
    print(f"fitted {fitted.name} to runs {', '.join(map(str, args.runs))}: "
          f"{report['n_points']} points in {report['seconds']:.1f} s")
    for name in report["params"]:
        print(f"  {name:<26} {base.arm.parameters[name]:>12.6g} -> "
              f"{fitted.arm.parameters[name]:>12.6g} ± {fitted.uncertainty[name]:.2g}")
    held = report["kfold_rms_m"]
    print(f"rms {1000 * report['rms_before_m']:.2f} mm ({base.name}) -> "
          f"{1000 * report['rms_m']:.2f} mm, held out "
          + (f"{1000 * held:.2f} mm ({report['folds']} folds)" if held is not None else "-"))
    for warning in report["warnings"]:
        print(f"warning (acknowledged): {warning}")
    try:
        written = save_model(fitted, out, exclusive=not args.force)
    except ModelNameTaken as exc:             # one in another case, written meanwhile
        raise CalibrationError("out", f"{exc}; choose another name") from None
    except FileExistsError:                   # written by another meanwhile
        raise CalibrationError("out", f"{out} exists (written while this fit ran); choose "
                                      "another name, or --force") from None
    except OSError as exc:                    # a folder, a place that takes no files
        raise CalibrationError("out", f"cannot write {out}: {exc.strerror}") from None
    print(f"wrote {written} (model {fitted.hash})")
    return 0

