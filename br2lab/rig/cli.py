"""``br2lab rig ...``: check a rig, fit a digitizer registration. Imports deferred to the command.

    br2lab rig check [RIGFILE] [--json] [--no-digitizer]
        Connect to the rig's bridge, print its identity and status, vent, and (unless told not
        to) connect the digitizer and take one sample. Exit 0 when all is well, 1 when the rig
        is unreachable or faulted, 2 when the rig file is bad (the message names the field).

    br2lab rig bridge-config [RIGFILE] --arm NAME|FILE [--out br2bridge.json] [--backend B]
        The bridge's configuration (``br2bridge-config/1``) for the arm's channels: names,
        limits (the rig file's, never above the arm's), outputs, monitors, slews and
        calibrations; the bridge runs it without br2lab (``python -m br2bridge --config``).

    br2lab rig register POINTS.csv
        Least-squares rigid fit of digitizer coordinates to the arm's base frame from three or
        more touched reference points (CSV columns dx,dy,dz,bx,by,bz in metres); prints the
        ``[calibration.registration]`` table to paste into the rig file, and the residual.
"""

from __future__ import annotations

import argparse
import json
import sys

from br2lab.cliargs import add_model_option, load_model_arg


def add_commands(subparsers) -> None:
    """Add ``rig`` (with ``check`` and ``register``) to the ``br2lab`` subparsers."""
    rig = subparsers.add_parser("rig", help="check the rig (bridge, regulators, digitizer)")
    sub = rig.add_subparsers(dest="rig_command", required=True)

    check = sub.add_parser("check", help="connect, print identity and status, vent")
    check.add_argument("rigfile", nargs="?", default=None,
                       help="rig file (TOML) or a shipped rig's name; default: the simulated "
                            "rig (rigs/sim.toml)")
    check.add_argument("--json", action="store_true", help="print one JSON object instead")
    check.add_argument("--no-digitizer", action="store_true", help="leave the digitizer alone")
    add_model_option(check)
    check.set_defaults(func=cmd_rig_check)

    bridge = sub.add_parser("bridge-config", help="write the bridge's configuration for the arm")
    bridge.add_argument("rigfile", nargs="?", default=None,
                        help="rig file (TOML) or a shipped rig's name; default: the arm's "
                             "simulated rig (every channel at the arm's limits and outputs)")
    bridge.add_argument("--out", metavar="PATH", default=None,
                        help="write the JSON here (default: print it)")
    bridge.add_argument("--backend", choices=("sim", "nifpga"), default=None,
                        help="the bridge's DAC backend to write (default: none, the bridge's "
                             "own default, sim)")
    add_model_option(bridge)
    bridge.set_defaults(func=cmd_rig_bridge_config)

    reg = sub.add_parser("register", help="fit digitizer -> base frame from reference points")
    reg.add_argument("points", help="CSV with columns dx,dy,dz,bx,by,bz (metres), >= 3 rows")
    reg.set_defaults(func=cmd_rig_register)


def _fmt_map(values: dict, digits: int = 2) -> str:
    return "  ".join(f"{k}={v:.{digits}f}" for k, v in values.items()) or "-"


def cmd_rig_check(args: argparse.Namespace) -> int:
    from br2lab.rig import RigError, load_rig

    model = load_model_arg(args).model   # the arm (--arm, --model): the simulated digitizer's
    rig = load_rig(args.rigfile, arm=model.arm)  # RigFileError (a ValueError): exit 2 via main
    rig.check_arm(model.arm)             # the rig drives that arm's channels: exit 2 if not
    curve = rig.transport.curve
    report: dict = {"rig": rig.name, "source": rig.source, "transport": rig.transport.kind,
                    "curve": curve is not None, "ok": False}

    def say(text: str) -> None:
        if not args.json:
            print(text, flush=True)

    say(f"rig {rig.name} ({rig.source}), transport {rig.transport.kind}"
        + (f", CURVE to bridge key {curve.bridge_key[:8]}..." if curve else ""))
    regulator = rig.make_regulator()
    try:
        info = regulator.connect()
        report["bridge"] = {
            "endpoint": info.endpoint, "bridge": info.bridge, "protocol": info.protocol,
            "backend": info.backend, "boot": info.boot_id, "channels": list(info.channels),
            "limits_kpa": info.limits_kpa, "volts_max": info.volts_max, "cal_id": info.cal_id,
            "heartbeat_timeout_s": info.heartbeat_timeout_s}
        say(f"bridge   {info.bridge} at {info.endpoint}, protocol {info.protocol}, backend "
            f"{info.backend}, boot {info.boot_id}")
        say(f"channels {', '.join(info.channels)}; limits kPa {_fmt_map(info.limits_kpa)}")
        say(f"         volts at limit {_fmt_map(info.volts_max, 4)}; calibration {info.cal_id}")
        say(f"         heartbeat timeout {info.heartbeat_timeout_s:g} s; host limits kPa "
            f"{_fmt_map(regulator.limits.limits_kpa)}")
        status = regulator.status()
        report["status"] = {"state": status.state, "applied_kpa": status.applied_kpa,
                            "measured_kpa": status.measured_kpa,
                            "faults": [f.code for f in status.faults]}
        say(f"status   {status.state}; applied kPa {_fmt_map(status.applied_kpa)}; measured kPa "
            f"{_fmt_map(status.measured_kpa)}")
        for fault in status.faults:
            say(f"fault    {fault.code}: {fault.message}")
        vented = regulator.vent()
        report["vented"] = vented.state != "ARMED" and all(
            v == 0.0 for v in vented.applied_kpa.values())
        say(f"vent     {vented.state}; applied kPa {_fmt_map(vented.applied_kpa)}")
        ok = vented.state != "FAULT"
        if not args.no_digitizer:
            ok = _check_digitizer(rig, regulator, model, report, say) and ok
    except RigError as exc:
        report["error"] = str(exc)
        print(f"br2lab rig check: {exc}", file=sys.stderr)
        _emit(args, report)
        return 1
    finally:
        regulator.close()
        shutdown = getattr(regulator, "shutdown", None)
        if shutdown is not None:
            shutdown()
    report["ok"] = ok
    _emit(args, report)
    say("ok" if ok else "NOT OK")
    return 0 if ok else 1


def _check_digitizer(rig, regulator, model, report: dict, say) -> bool:
    """Connect the digitizer and take one sample (the arm is vented); False on failure."""
    from br2lab.rig import DigitizerError

    digitizer = rig.make_digitizer(regulator, model)
    if digitizer is None:
        say("digitizer none")
        return True
    try:
        info = digitizer.connect()
        report["digitizer"] = {"kind": info.kind, "model": info.model, "serial": info.serial,
                               "firmware": info.firmware}
        say(f"digitizer {info.kind}: {info.model} {info.serial} {info.firmware}".rstrip())
        if info.kind != "manual":  # a manual digitizer would prompt; connecting is the check
            sample = digitizer.read()
            report["digitizer"].update(tip_m=list(sample.tip_m), frame=sample.frame)
            say("          tip (cm, %s frame, vented) %s" % (sample.frame, "  ".join(
                f"{x * 100:.2f}" for x in sample.tip_m)))
        return True
    except DigitizerError as exc:
        report["digitizer_error"] = str(exc)
        print(f"br2lab rig check: digitizer: {exc}", file=sys.stderr)
        return False
    finally:
        digitizer.close()


def _emit(args: argparse.Namespace, report: dict) -> None:
    if args.json:
        print(json.dumps(report, sort_keys=True), flush=True)


def cmd_rig_bridge_config(args: argparse.Namespace) -> int:
    """The bridge's configuration of the arm's channels, checked as the bridge checks it."""
    from pathlib import Path

    from br2bridge.__main__ import ConfigError, bridge_config
    from br2lab.rig import load_rig

    arm = load_model_arg(args).model.arm
    rig = load_rig(args.rigfile, arm=arm)
    rig.check_arm(arm)
    try:                       # what the bridge would refuse at start is refused here (exit 2)
        bridge_config({**rig.bridge_config(), "backend": args.backend or "sim"})
    except ConfigError as exc:
        raise ValueError(f"bridge-config: {exc}") from None
    out = Path(args.out) if args.out else None
    config = rig.bridge_config(out.resolve().parent if out else None)
    if args.backend:
        config["backend"] = args.backend
    text = json.dumps(config, indent=2) + "\n"
    if out is None:
        print(text, end="")
    else:
        out.write_text(text)
        print(f"wrote {out}: arm {arm.name}, channels {', '.join(rig.driven_arm.channel_names)}",
              file=sys.stderr)
    return 0


def cmd_rig_register(args: argparse.Namespace) -> int:
    import csv

    from br2lab.rig.registration import fit_rigid

    digitizer, base = [], []
    try:
        with open(args.points, newline="") as f:
            for line_no, row in enumerate(csv.reader(f), start=1):
                if not row or row[0].strip().startswith("#"):
                    continue
                try:
                    values = [float(x) for x in row]
                except ValueError:
                    if line_no == 1:
                        continue  # header
                    raise ValueError(f"{args.points} line {line_no}: expected 6 numbers "
                                     f"dx,dy,dz,bx,by,bz, got {','.join(row)!r}") from None
                if len(values) != 6:
                    raise ValueError(f"{args.points} line {line_no}: expected 6 numbers "
                                     f"dx,dy,dz,bx,by,bz, got {len(values)}")
                digitizer.append(values[:3])
                base.append(values[3:])
    except OSError as exc:
        raise ValueError(f"points: {exc}") from None
    fit = fit_rigid(digitizer, base)  # RegistrationError (a ValueError) names the problem
    print(fit.to_toml(), end="")
    print(f"# {fit.n_points} points, rms residual {fit.rms_m * 1000:.3f} mm", file=sys.stderr)
    return 0
