"""``python -m br2bridge``: start the bridge (one command, one process).

Examples::

    python -m br2bridge --backend sim --zmq tcp://127.0.0.1:5555 --pub tcp://127.0.0.1:5556
    python -m br2bridge --backend sim --serial /dev/ttyUSB0 --baud 115200
    python -m br2bridge --config /home/admin/br2bridge.json          # on the myRIO
    python -m br2bridge install-service --config /home/admin/br2bridge.json   # start on boot
    python -m br2bridge keys /home/admin/keys --name bridge   # CURVE keys (PROTOCOL.md 11)

Configuration is a JSON file (``--config``) and/or flags; flags win. The bridge prints one line
``br2bridge ready ...`` on stdout when it listens, vents on exit and on every catchable signal
whose default action would end the process (``terminating_signals()``: TERM, INT, HUP, QUIT,
USR1, USR2, ALRM, VTALRM, PROF, XCPU, XFSZ, PWR, ABRT, TRAP, SYS, IO, STKFLT and the real-time
signals, where the platform has them), and exits 2 on a bad configuration (the message names the
field). SIGKILL and a power cut cannot be caught: see PROTOCOL.md section 6.
"""

from __future__ import annotations

import argparse
import json
import os
import pkgutil
import signal
import sys
import threading

from . import __version__
from .backends import NiFpgaBackend, SimBackend
from .calibration import CalibrationError, NominalCalibration, load_calibration
from .core import BridgeConfig, BridgeCore, ChannelConfig, SetpointLog

DEFAULT_CONFIG = "default-channels.json"
"""The channels a bridge without ``channels`` in its configuration drives: the paper's BR²
(its limits and wiring, arms/br2.toml; shipped beside this file because the bridge is deployed
without br2lab, and checked equal to the arm file by tests/rig). Another arm's configuration
is generated from its arm file: ``br2lab rig bridge-config --arm NAME``."""


def default_channels() -> list:
    """The channels of ``DEFAULT_CONFIG`` (a fresh list of dicts)."""
    data = pkgutil.get_data(__package__ or "br2bridge", DEFAULT_CONFIG)
    return json.loads(data.decode("utf-8"))["channels"]


DEFAULT_CHANNELS = default_channels()

CONFIG_FORMAT = "br2bridge-config/1"
"""The configuration file's ``format`` (optional: a file without one is of this format)."""
CONFIG_KEYS = {"format", "channels", "heartbeat_timeout_s", "backend", "sim", "nifpga", "zmq",
               "pub", "serial", "baud", "log", "tick_ms", "telemetry_hz", "rt_priority",
               "allow_nominal_calibration", "curve"}
CHANNEL_KEYS = {"name", "limit_kpa", "calibration", "slew_kpa_s", "ao", "monitor"}
SIM_KEYS = {"tau_s", "hysteresis_kpa", "noise_kpa", "accuracy_fs", "seed", "supply_kpa"}
NIFPGA_KEYS = {"bitfile", "resource", "supply", "supply_full_scale_kpa"}


_TERMINATING_SIGNAL_NAMES = (
    # POSIX default action "terminate" or "core", sent from outside the process
    "SIGTERM", "SIGINT", "SIGHUP", "SIGQUIT", "SIGUSR1", "SIGUSR2", "SIGALRM", "SIGVTALRM",
    "SIGPROF", "SIGXCPU", "SIGXFSZ", "SIGPWR", "SIGABRT", "SIGTRAP", "SIGSYS", "SIGIO",
    "SIGPOLL", "SIGSTKFLT", "SIGLOST", "SIGEMT", "SIGINFO",
)
# Not handled: SIGKILL and SIGSTOP (cannot be caught); SIGSEGV, SIGBUS, SIGFPE, SIGILL (raised
# by a faulting instruction: a Python-level handler cannot run before the process dies or
# loops); SIGPIPE (Python ignores it; a broken pipe is an exception).


def terminating_signals() -> list:
    """Every catchable signal of this platform whose default action ends the process."""
    out = []
    for name in _TERMINATING_SIGNAL_NAMES:
        sig = getattr(signal, name, None)
        if sig is not None and sig not in out:
            out.append(sig)
    lo, hi = getattr(signal, "SIGRTMIN", None), getattr(signal, "SIGRTMAX", None)
    if lo is not None and hi is not None:
        out.extend(n for n in range(int(lo), int(hi) + 1) if n not in out)
    return out


def signal_name(signum) -> str:
    try:
        return signal.Signals(signum).name
    except ValueError:
        lo = getattr(signal, "SIGRTMIN", None)
        return "SIGRTMIN+%d" % (signum - lo) if lo is not None else "SIG%d" % signum


class ConfigError(ValueError):
    """A configuration the bridge refuses to start with; the message names the field."""


def _parse_pairs(items, flag: str, convert=float) -> dict:
    out = {}
    for item in items or []:
        name, sep, value = item.partition("=")
        if not sep:
            raise ConfigError("%s expects CHANNEL=VALUE, got %r" % (flag, item))
        try:
            out[name] = convert(value)
        except ValueError:
            raise ConfigError("%s %s: %r is not valid" % (flag, name, value))
    return out


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="br2bridge", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="br2bridge install-service --help: start it on boot")
    p.add_argument("--version", action="version", version="br2bridge %s" % __version__)
    p.add_argument("--config", help="JSON configuration file (see hardware/README.md)")
    p.add_argument("--backend", choices=("sim", "nifpga"), help="DAC backend (default sim)")
    p.add_argument("--zmq", metavar="ENDPOINT", help="bind a ROUTER for commands, e.g. "
                   "tcp://*:5555 (tcp://127.0.0.1:* picks a free port)")
    p.add_argument("--pub", metavar="ENDPOINT", help="bind a PUB for status telemetry")
    p.add_argument("--curve-key", metavar="FILE", help="the bridge's CURVE .key_secret: only "
                   "the hosts given by --curve-allow may connect over ZeroMQ")
    p.add_argument("--curve-allow", action="append", metavar="KEY",
                   help="a host's CURVE public key (40 Z85 characters) to let in")
    p.add_argument("--serial", metavar="PORT", help="serve the line protocol on a serial port")
    p.add_argument("--baud", type=int, help="serial baud rate (default 115200)")
    p.add_argument("--heartbeat-timeout", type=float, metavar="S",
                   help="vent after this much host silence while armed (default 1.0 s)")
    p.add_argument("--limit", action="append", metavar="CH=KPA", help="override a channel limit")
    p.add_argument("--cal", action="append", metavar="CH=SPEC",
                   help="calibration per channel: nominal, nominal:<kPa/V> or a CSV volts,kpa")
    p.add_argument("--slew", action="append", metavar="CH=KPA_S", help="slew limit, kPa/s")
    p.add_argument("--allow-nominal-calibration", action="store_true", default=None,
                   help="let the nifpga backend run a channel on the nominal 180 kPa/V map "
                   "(the MXP AO alone may be +-200 mV = +-36 kPa off): for calibrating only")
    p.add_argument("--log", metavar="PATH", help="append every applied setpoint (JSON lines)")
    p.add_argument("--tick-ms", type=float, help="loop period, ms (default 5)")
    p.add_argument("--telemetry-hz", type=float, help="PUB status rate (default 20)")
    p.add_argument("--rt-priority", type=int, metavar="N",
                   help="run under SCHED_FIFO priority N (1-99; NI Linux RT), so the watchdog "
                   "keeps time under load; needs root or CAP_SYS_NICE")
    sim = p.add_argument_group("sim backend (the ITV0050 twin)")
    sim.add_argument("--tau", type=float, help="regulator time constant, s (default 0.12)")
    sim.add_argument("--hysteresis", type=float, help="hysteresis band, kPa (default 4.5)")
    sim.add_argument("--noise", type=float, help="output noise sigma, kPa (default 0.5)")
    sim.add_argument("--accuracy", type=float, help="static error bound, fraction of F.S. "
                     "(default 0.01)")
    sim.add_argument("--seed", type=int, help="seed of the static errors and noise (default 0)")
    ni = p.add_argument_group("nifpga backend (myRIO default personality)")
    ni.add_argument("--bitfile", help="default: NiFpga_MyRio1900Fpga60.lvbitx in "
                    "/var/local/natinst/bitfiles")
    ni.add_argument("--resource", help="RIO resource (default RIO0)")
    return p


def load_config(args) -> dict:
    """Merge the JSON file and the flags into one validated plain dict."""
    cfg = {}
    base_dir = "."
    if args.config:
        try:
            with open(args.config) as f:
                cfg = json.load(f)
        except (OSError, ValueError) as exc:
            raise ConfigError("--config %s: %s" % (args.config, exc))
        if not isinstance(cfg, dict):
            raise ConfigError("--config %s: the top level must be an object" % args.config)
        base_dir = os.path.dirname(os.path.abspath(args.config))
        unknown = set(cfg) - CONFIG_KEYS
        if unknown:
            raise ConfigError("config: unknown field(s) %s" % ", ".join(sorted(unknown)))
        if cfg.get("format", CONFIG_FORMAT) != CONFIG_FORMAT:
            raise ConfigError("config: format %r is not %r: a configuration of another bridge "
                              "release" % (cfg["format"], CONFIG_FORMAT))
    channels = [dict(c) for c in cfg.get("channels", DEFAULT_CHANNELS)]
    for i, ch in enumerate(channels):
        if not isinstance(ch, dict) or "name" not in ch or "limit_kpa" not in ch:
            raise ConfigError("config: channels[%d] needs name and limit_kpa" % i)
        unknown = set(ch) - CHANNEL_KEYS
        if unknown:
            raise ConfigError("config: channels[%d] (%s): unknown field(s) %s"
                              % (i, ch["name"], ", ".join(sorted(unknown))))
        cal = ch.get("calibration")
        if isinstance(cal, str) and not cal.startswith("nominal") and not os.path.isabs(cal):
            ch["calibration"] = os.path.join(base_dir, cal)
    by_name = {c["name"]: c for c in channels}
    for flag, field, convert in (("--limit", "limit_kpa", float), ("--cal", "calibration", str),
                                 ("--slew", "slew_kpa_s", float)):
        for name, value in _parse_pairs(getattr(args, flag[2:]), flag, convert).items():
            if name not in by_name:
                raise ConfigError("%s: unknown channel %s (channels: %s)"
                                  % (flag, name, ", ".join(by_name)))
            by_name[name][field] = value
    cfg["channels"] = channels
    for key, flag in (("backend", "backend"), ("zmq", "zmq"), ("pub", "pub"),
                      ("serial", "serial"), ("baud", "baud"), ("log", "log"),
                      ("heartbeat_timeout_s", "heartbeat_timeout"), ("tick_ms", "tick_ms"),
                      ("telemetry_hz", "telemetry_hz"), ("rt_priority", "rt_priority"),
                      ("allow_nominal_calibration", "allow_nominal_calibration")):
        if getattr(args, flag) is not None:
            cfg[key] = getattr(args, flag)
    sim = dict(cfg.get("sim", {}))
    for key, flag in (("tau_s", "tau"), ("hysteresis_kpa", "hysteresis"), ("noise_kpa", "noise"),
                      ("accuracy_fs", "accuracy"), ("seed", "seed")):
        if getattr(args, flag) is not None:
            sim[key] = getattr(args, flag)
    if set(sim) - SIM_KEYS:
        raise ConfigError("config: sim: unknown field(s) %s"
                          % ", ".join(sorted(set(sim) - SIM_KEYS)))
    cfg["sim"] = sim
    ni = dict(cfg.get("nifpga", {}))
    for key in ("bitfile", "resource"):
        if getattr(args, key) is not None:
            ni[key] = getattr(args, key)
    if set(ni) - NIFPGA_KEYS:
        raise ConfigError("config: nifpga: unknown field(s) %s"
                          % ", ".join(sorted(set(ni) - NIFPGA_KEYS)))
    cfg["nifpga"] = ni
    _merge_curve(cfg, args, base_dir)
    cfg.setdefault("backend", "sim")
    if cfg["backend"] not in ("sim", "nifpga"):
        raise ConfigError("config: backend must be sim or nifpga, got %r" % cfg["backend"])
    _check_timing(cfg)
    if not cfg.get("zmq") and not cfg.get("serial"):
        raise ConfigError("give a transport: --zmq ENDPOINT or --serial PORT")
    if cfg.get("zmq") and cfg.get("serial"):
        raise ConfigError("give one transport, --zmq or --serial, not both")
    if "curve" in cfg and not cfg.get("zmq"):
        raise ConfigError("config: curve secures the ZeroMQ link only: the serial link is a "
                          "cable (drop curve, or serve --zmq)")
    return cfg


def _merge_curve(cfg: dict, args, base_dir: str) -> None:
    """The ``curve`` table from the file and the flags, its key file relative to the file."""
    if "curve" not in cfg and not (args.curve_key or args.curve_allow):
        return
    curve = cfg.get("curve", {})
    if not isinstance(curve, dict):
        raise ConfigError("config: curve must be an object {secret_key_file, allowed_hosts}")
    curve = dict(curve)
    path = curve.get("secret_key_file")
    if isinstance(path, str) and not os.path.isabs(path):
        curve["secret_key_file"] = os.path.join(base_dir, path)
    if args.curve_key:
        curve["secret_key_file"] = args.curve_key
    if args.curve_allow:
        curve["allowed_hosts"] = list(curve.get("allowed_hosts") or []) + args.curve_allow
    cfg["curve"] = curve


MAX_TICK_MS = 20.0
"""The loop period's upper bound: the watchdog vents at most one tick late."""


def _number(cfg: dict, key: str, default: float) -> float:
    value = cfg.get(key, default)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or value != value:
        raise ConfigError("config: %s must be a number, got %r" % (key, value))
    return float(value)


def _check_timing(cfg: dict) -> None:
    """tick_ms in (0, 20] and <= heartbeat_timeout_s / 10; telemetry_hz in [0, 1000]."""
    timeout_s = _number(cfg, "heartbeat_timeout_s", 1.0)
    tick_ms = _number(cfg, "tick_ms", 5.0)
    if not 0.0 < tick_ms <= MAX_TICK_MS:
        raise ConfigError("config: tick_ms must be in (0, %g] ms, got %r" % (MAX_TICK_MS, tick_ms))
    if tick_ms > timeout_s * 1000.0 / 10.0:
        raise ConfigError("config: tick_ms %g ms is above heartbeat_timeout_s / 10 = %g ms: the "
                          "watchdog could vent a tenth of its timeout late"
                          % (tick_ms, timeout_s * 100.0))
    hz = _number(cfg, "telemetry_hz", 20.0)
    if not 0.0 <= hz <= 1000.0:
        raise ConfigError("config: telemetry_hz must be in [0, 1000] (0 = off), got %r" % hz)


def bridge_config(cfg: dict) -> BridgeConfig:
    """The channels (limits, calibrations) and watchdog of a merged configuration, checked
    as the bridge checks them before it starts (raises ConfigError naming the field)."""
    try:
        channels = [ChannelConfig(c["name"], c["limit_kpa"], load_calibration(c.get("calibration")),
                                  slew_kpa_s=c.get("slew_kpa_s") or None, ao=c.get("ao"),
                                  monitor=c.get("monitor"))
                    for c in cfg["channels"]]
        config = BridgeConfig(channels, cfg.get("heartbeat_timeout_s", 1.0))
    except (CalibrationError, ValueError, TypeError) as exc:
        raise ConfigError("config: %s" % exc)
    nominal = [c.name for c in channels if isinstance(c.calibration, NominalCalibration)]
    if cfg["backend"] == "nifpga" and nominal and cfg.get("allow_nominal_calibration") is not True:
        raise ConfigError("config: channel(s) %s use the nominal calibration on the real DAC; "
                          "the myRIO's AO alone may be 200 mV (36 kPa) off: give each channel "
                          "its measured table (hardware/README.md, 'Calibrating a channel'), or "
                          "pass --allow-nominal-calibration (config allow_nominal_calibration: "
                          "true) while you measure it" % ", ".join(nominal))
    return config


def build_core(cfg: dict, clock=None) -> BridgeCore:
    """The core and its backend from a merged configuration (raises ConfigError)."""
    config = bridge_config(cfg)
    channels = config.channels
    max_volts = {c.name: c.volts_max for c in channels}
    names = [c.name for c in channels]
    try:
        if cfg["backend"] == "sim":
            backend = SimBackend(names, max_volts, **cfg.get("sim", {}))
        else:
            ao = {c.name: c.ao for c in channels if c.ao}
            monitor = {c.name: c.monitor for c in channels if c.monitor}
            backend = NiFpgaBackend(names, max_volts, ao, monitor=monitor, **cfg.get("nifpga", {}))
    except (ValueError, TypeError) as exc:
        raise ConfigError("config: %s" % exc)
    kwargs = {} if clock is None else {"clock": clock}
    return BridgeCore(config, backend, log=SetpointLog(cfg.get("log")), **kwargs)


def make_keys(argv) -> int:
    """``br2bridge keys FOLDER [--name NAME]``: a CURVE key pair, its public key printed."""
    from .curve import CurveError
    from .curve import make_keys as write
    p = argparse.ArgumentParser(prog="br2bridge keys", description="Write a CURVE key pair: "
                                "NAME.key (public) and NAME.key_secret (0600) in FOLDER.")
    p.add_argument("folder")
    p.add_argument("--name", default="bridge", help="bridge (on the myRIO) or host (default "
                   "bridge)")
    args = p.parse_args(argv)
    try:
        public_file, secret_file, public = write(args.folder, args.name)
    except (CurveError, OSError) as exc:
        print("br2bridge: %s" % exc, file=sys.stderr)
        return 2
    print("wrote %s and %s (0600)" % (public_file, secret_file), file=sys.stderr)
    print(public)
    return 0


def curve_server(cfg: dict):
    """The CurveServer the configuration asks for, or None (raises ConfigError)."""
    if "curve" not in cfg:
        return None
    from .curve import CurveError, server_from_config
    try:
        return server_from_config(cfg["curve"])
    except CurveError as exc:
        raise ConfigError(str(exc)) from None


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["install-service"]:
        from .install import main as install_service
        return install_service(argv[1:])
    if argv[:1] == ["keys"]:
        return make_keys(argv[1:])
    args = build_parser().parse_args(argv)
    try:
        cfg = load_config(args)
        core = build_core(cfg)
        curve = curve_server(cfg)
    except ConfigError as exc:
        print("br2bridge: %s" % exc, file=sys.stderr)
        return 2
    stop = threading.Event()
    caught = []

    def on_signal(signum, frame):
        caught.append(signum)
        stop.set()

    for sig in terminating_signals():
        try:
            signal.signal(sig, on_signal)
        except (OSError, RuntimeError, ValueError):
            pass  # reserved by the C library on this platform
    tick_s = float(cfg.get("tick_ms", 5.0)) / 1000.0
    if cfg.get("rt_priority"):
        # before any thread exists: ZeroMQ's I/O thread inherits the policy
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(cfg["rt_priority"])))
        except (AttributeError, OSError, ValueError) as exc:
            print("br2bridge: rt_priority %s not applied: %s" % (cfg["rt_priority"], exc),
                  file=sys.stderr, flush=True)
    server = None
    try:
        core.start()  # vented before anything listens
        if cfg.get("zmq"):
            from .transports import ZmqServer
            server = ZmqServer(core, cfg["zmq"], cfg.get("pub"), tick_s=tick_s,
                               telemetry_hz=float(cfg.get("telemetry_hz", 20.0)), curve=curve)
            where = "zmq=%s pub=%s curve=%s" % (server.endpoint, server.pub_endpoint or "-",
                                                "on" if curve else "off")
        else:
            from .transports import SerialServer
            server = SerialServer(core, cfg["serial"], int(cfg.get("baud", 115200)),
                                  tick_s=tick_s)
            where = "serial=%s baud=%s" % (cfg["serial"], cfg.get("baud", 115200))
        print("br2bridge ready %s backend=%s boot=%s protocol=1 heartbeat_timeout_s=%g"
              % (where, core.backend.name, core.boot_id, core.config.heartbeat_timeout_s),
              flush=True)
        server.serve(stop)
        return 0
    except Exception as exc:
        print("br2bridge: %s: %s" % (type(exc).__name__, exc), file=sys.stderr)
        return 1
    finally:
        try:
            # vent, whatever happened
            core.shutdown("signal:%s" % signal_name(caught[0]) if caught else "exit")
        finally:
            if server is not None:
                server.close()
        print("br2bridge vented and stopped", file=sys.stderr, flush=True)


if __name__ == "__main__":
    sys.exit(main())
