"""``br2lab doctor``: is this computer ready to run the lab? One line per check with what it
found, and for each problem what to do; exit status 0 only when every check passes (1 when one
fails, 2 for bad arguments), ``--json`` for scripts.

It checks what ``br2lab serve`` would meet, with the same settings (``--rig``, ``--data-dir``,
``--host``, ``--port``, ``--model`` and their ``BR2LAB_*`` variables): Python and torch, the
shipped files, the data folder (there or creatable, writable, free space, the store's schema,
its lock), the port, the rig file, the bridge, the digitizer's serial port, the clock.

It changes nothing. The bridge is asked ``hello`` and ``status`` only: nothing is armed, vented,
cleared, and its watchdog is not fed, so a run in progress is not disturbed; a serial line or a
digitizer port that a running service holds (the data folder's lock) is left alone.
"""

from __future__ import annotations

import argparse
import dataclasses
import fcntl
import json
import os
import shutil
import sqlite3
import sys
import tempfile
import time
from collections.abc import Callable
from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING

from br2lab.cliargs import add_model_option

if TYPE_CHECKING:                 # the command line imports this module to list its commands
    from br2lab.rig.rigfile import RigConfig
    from br2lab.service.settings import Settings

MIN_FREE_MB = 500
"""Free space wanted on the data folder's disk: a run store grows by about 1 MB per 1 000
setpoints, and a full disk ends a run (the executor vents, the store cannot say why)."""

WALL_CLOCK_FLOOR = datetime(2024, 1, 1, tzinfo=timezone.utc)
"""A wall clock before this is unset (a board whose clock battery is flat boots in 1970)."""


@dataclasses.dataclass(frozen=True)
class Check:
    """One line of the doctor's report."""

    name: str
    ok: bool
    found: str
    fix: str = ""


@dataclasses.dataclass
class Context:
    """What the checks share: the service's settings and what earlier checks learnt."""

    settings: Settings
    host: str
    port: int
    min_free_mb: float
    rig: RigConfig | None = None
    service_pid: str | None = None
    """The pid of the br2lab service holding the data folder, if one does."""


# -- the checks --------------------------------------------------------------------------------

def check_python(ctx: Context) -> list[Check]:
    version = ".".join(map(str, sys.version_info[:3]))
    if sys.version_info < (3, 11):
        return [Check("python", False, f"Python {version}",
                      "br2lab needs Python >= 3.11: make the venv with a newer python3")]
    return [Check("python", True, f"Python {version} ({sys.executable})")]


def check_torch(ctx: Context) -> list[Check]:
    try:
        import torch
    except ImportError as exc:
        return [Check("torch", False, f"not importable ({exc})",
                      "pip install torch==2.13.0 (the CPU build; unpinned pulls CUDA, GBs)")]
    version = torch.__version__
    major, minor = (int(x) for x in version.split("+")[0].split(".")[:2])
    if (major, minor) < (2, 2):
        return [Check("torch", False, f"{version}: older than 2.2",
                      "pip install torch==2.13.0")]
    if torch.version.cuda is None and getattr(torch.version, "hip", None) is None:
        return [Check("torch", True, f"{version}, CPU build")]
    return [Check("torch", True, f"{version}, a CUDA build (cuda {torch.version.cuda}): it works;"
                                 " br2lab needs only the CPU build, a few GB smaller")]


def check_shipped(ctx: Context) -> list[Check]:
    """The policies, the model in use and the web UI, as the service will load them."""
    from br2lab.control.policy import DEFAULT_POLICY
    from br2lab.physics.modelfile import ModelFileError, load_model
    from br2lab.resources import WEB_DIR
    from br2lab.service.cli import check_policy

    reinstall = "reinstall br2lab (pip install --force-reinstall br2lab-*.whl, or pip install -e .)"
    out = []
    try:
        model = load_model(ctx.settings.model, arm=ctx.settings.arm,
                           directories=ctx.settings.model_dirs())
        policy = ctx.settings.policy or DEFAULT_POLICY
        check_policy(dataclasses.replace(ctx.settings, policy=policy))
        out.append(Check("model, policy", True, f"model {model.name} ({model.hash}), policy "
                                                f"{policy} fits it"))
    except (ModelFileError, ValueError) as exc:
        out.append(Check("model, policy", False, str(exc),
                         "give a model and policy that exist (--model, BR2LAB_MODEL, --policy), "
                         "or " + reinstall))
    index = WEB_DIR / "index.html"
    out.append(Check("web UI", True, f"{WEB_DIR}") if index.is_file() else
               Check("web UI", False, f"{index} is missing", reinstall))
    return out


def _existing(path: Path) -> Path:
    while not path.exists() and path != path.parent:
        path = path.parent
    return path


def check_data_folder(ctx: Context) -> list[Check]:
    from br2lab.runs.store import LOCK_FILE, SCHEMA_VERSION

    folder = ctx.settings.folder()
    fix_place = (f"make {folder} writable by this user (chown/chmod), or give another "
                 "--data-dir (BR2LAB_DATA_DIR)")
    out = []
    base = _existing(folder)
    if base != folder and not base.is_dir():
        return [Check("data folder", False, f"{folder} cannot be made: {base} is not a folder",
                      fix_place)]
    if folder.exists() and not folder.is_dir():
        return [Check("data folder", False, f"{folder} is not a folder", fix_place)]
    try:
        fd, probe = tempfile.mkstemp(prefix=".br2lab-doctor.", dir=base)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        return [Check("data folder", False, f"{folder} is not writable: {exc.strerror or exc}"
                      + ("" if base == folder else f" (in {base})"), fix_place)]
    out.append(Check("data folder", True, f"{folder}, writable" if base == folder else
                     f"{folder}: made at the first start ({base} is writable)"))

    free_mb = shutil.disk_usage(base).free / 2**20
    out.append(Check("free space", True, f"{free_mb:,.0f} MB free") if free_mb >= ctx.min_free_mb
               else Check("free space", False, f"only {free_mb:,.0f} MB free on the data "
                          f"folder's disk (at least {ctx.min_free_mb:,.0f} MB wanted)",
                          "free space on that disk, or move the data folder (--data-dir)"))

    store = folder / "runs.sqlite3"
    if not store.exists():
        out.append(Check("run store", True, "none yet: made at the first start"))
    else:
        try:
            with sqlite3.connect(f"file:{store}?mode=ro", uri=True) as db:
                version = db.execute("PRAGMA user_version").fetchone()[0]
                runs = db.execute("SELECT count(*) FROM runs").fetchone()[0]
            db.close()
        except sqlite3.Error as exc:
            out.append(Check("run store", False, f"{store} is not a readable run store: {exc}",
                             "move it aside (the service then starts a new one) and keep it "
                             "for whoever can repair it"))
        else:
            if version > SCHEMA_VERSION:
                out.append(Check("run store", False, f"schema {version}, written by a newer "
                                 f"br2lab (this one writes {SCHEMA_VERSION})",
                                 "run the release that wrote it, or give another --data-dir"))
            elif version < SCHEMA_VERSION:
                out.append(Check("run store", True, f"{runs} runs, schema {version}: upgraded "
                                 f"to {SCHEMA_VERSION} at the next start, every run kept"))
            else:
                out.append(Check("run store", True, f"{runs} runs, schema {version}"))

    lock = folder / LOCK_FILE
    if not lock.exists():
        out.append(Check("lock", True, "free (no service has used this folder)"))
    else:
        with open(lock) as f:
            try:
                fcntl.flock(f, fcntl.LOCK_SH | fcntl.LOCK_NB)
            except BlockingIOError:
                ctx.service_pid = f.read().strip() or "?"
                out.append(Check("lock", True, f"held by a running br2lab service (pid "
                                 f"{ctx.service_pid}): a second one on this folder would stop"))
            else:
                out.append(Check("lock", True, "free (no service is running on this folder)"))
    return out


def check_port(ctx: Context) -> list[Check]:
    import httpx

    from br2lab.service.cli import listen

    try:
        listen(ctx.host, ctx.port).close()
        return [Check("port", True, f"{ctx.host}:{ctx.port} is free")]
    except ValueError as exc:
        reason = str(exc).removeprefix("--port: ")
    asked = "127.0.0.1" if ctx.host in ("0.0.0.0", "::") else ctx.host
    asked = f"[{asked}]" if ":" in asked else asked
    try:
        health = httpx.get(f"http://{asked}:{ctx.port}/health", timeout=3.0).json()
        if isinstance(health, dict) and health.get("status") and health.get("version"):
            return [Check("port", True, f"{ctx.host}:{ctx.port} is br2lab {health['version']}'s "
                                        f"(rig {health.get('rig')}): the service is running")]
    except (httpx.HTTPError, ValueError):
        pass
    return [Check("port", False, f"{reason}, and not by br2lab",
                  f"stop the program on port {ctx.port} (ss -ltnp 'sport = :{ctx.port}' names "
                  "it), or give br2lab serve another --port")]


def check_rig(ctx: Context) -> list[Check]:
    from br2lab.physics.modelfile import ModelFileError, load_model
    from br2lab.rig.rigfile import RigFileError, load_rig

    try:                         # the rig file is read for the model's arm, as serve reads it
        arm = load_model(ctx.settings.model, arm=ctx.settings.arm,
                         directories=ctx.settings.model_dirs()).arm
    except (ModelFileError, ValueError):
        arm = None               # (the model's own check says why)
    try:
        ctx.rig = load_rig(ctx.settings.rig_path, arm=arm)
    except RigFileError as exc:
        return [Check("rig file", False, str(exc), "fix the field it names (the shipped "
                      "rigs/sim.toml says what each field means)")]
    rig = ctx.rig
    limits = ", ".join(f"{c.name} {c.limit_kpa:g}" for c in rig.channels)
    return [Check("rig file", True, f"{rig.name} ({rig.source}): transport {rig.transport.kind},"
                                    f" limits kPa {limits}, digitizer {rig.digitizer.kind}")]


def check_bridge(ctx: Context) -> list[Check]:
    from br2bridge import protocol as wire
    from br2lab import __version__
    from br2lab.rig.regulator import BridgeLostError, RigError

    rig = ctx.rig
    if rig is None:
        return [Check("bridge", False, "not checked: the rig file does not load",
                      "fix the rig file first")]
    t = rig.transport
    if t.kind == "sim":
        return [Check("bridge", True, "simulated, in-process: nothing to reach")]
    where = t.endpoint if t.kind == "zmq" else t.port
    if t.kind == "serial":
        if ctx.service_pid:
            return [Check("bridge", True, f"serial line {t.port}: not probed, the running "
                                          f"service (pid {ctx.service_pid}) holds it")]
        if "://" not in t.port and not os.path.exists(t.port):
            return [Check("bridge", False, f"no serial port {t.port}",
                          "plug the USB-serial adapter in (ls /dev/serial/by-id/ lists what "
                          "is there) and put its path in transport.port")]
    try:
        hello, status = rig.make_regulator().probe()
    except BridgeLostError:
        return [Check("bridge", False, f"no answer from {where} within "
                      f"{t.request_timeout_s * (t.retries + 1):g} s",
                      "start the bridge (on the myRIO: /etc/init.d/br2bridge start), check the "
                      "cable and that the rig file's endpoint is the bridge's")]
    except (RigError, OSError) as exc:
        return [Check("bridge", False, f"{where}: {exc}", "check the cable, the port and that "
                      "the bridge speaks on it")]
    out = []
    protocol = hello.get("protocol")
    if protocol != wire.PROTOCOL_VERSION:
        return [Check("bridge", False, f"{hello.get('bridge')} at {where} speaks protocol "
                      f"{protocol}, br2lab {__version__} speaks {wire.PROTOCOL_VERSION}",
                      f"install the bridge of this release (br2bridge {__version__}) on the "
                      "board (hardware/README.md)")]
    missing = [c.name for c in rig.channels if c.name not in hello.get("channels", ())]
    out.append(Check("bridge", not missing, f"{hello.get('bridge')} at {where}, protocol "
                     f"{protocol}, backend {hello.get('backend')}, state {status.get('state')}"
                     + (f"; no channel(s) {', '.join(missing)}" if missing else ""),
                     "give the bridge's configuration the rig file's channels" if missing
                     else ""))
    cal_id, expected = hello.get("cal_id"), t.expected_cal_id
    if expected is None:
        out.append(Check("calibration", True, f"{cal_id} (not pinned: copy it into the rig "
                                              "file's transport.expected_cal_id)"))
    else:
        out.append(Check("calibration", cal_id == expected,
                         f"the bridge runs {cal_id!r}" + ("" if cal_id == expected else
                                                          f", the rig file expects {expected!r}"),
                         "" if cal_id == expected else
                         "install the bridge's measured tables again, or, if the new ones are "
                         "right, pin their id in transport.expected_cal_id"))
    faults = status.get("faults") or []
    out.append(Check("faults", True, "none latched") if not faults else Check(
        "faults", False, "latched: " + "; ".join(f"{f.get('code')} ({f.get('message')})"
                                                 for f in faults),
        "find what caused it, then release it: Clear on the web UI's Rig view (POST "
        "/rig/clear), or restart the bridge (it boots vented)"))
    return out


def check_digitizer_port(ctx: Context) -> list[Check]:
    rig = ctx.rig
    if rig is None:
        return []
    d = rig.digitizer
    if d.kind != "microscribe":
        return [Check("digitizer port", True, f"none needed (digitizer {d.kind})")]
    if ctx.service_pid:
        return [Check("digitizer port", True, f"{d.port}: not opened, the running service "
                                              f"(pid {ctx.service_pid}) holds it")]
    if "://" not in d.port and not os.path.exists(d.port):
        return [Check("digitizer port", False, f"no serial port {d.port}",
                      "plug the MicroScribe's serial adapter in and power it up; ls "
                      "/dev/serial/by-id/ lists the ports there: put its path in digitizer.port")]
    import serial

    try:
        serial.serial_for_url(d.port, baudrate=d.baud or 9600, timeout=0).close()
    except (serial.SerialException, OSError) as exc:
        denied = "ermission" in str(exc)
        return [Check("digitizer port", False, f"{d.port} does not open: {exc}",
                      "add this user to the dialout group (then log in again)" if denied else
                      "check the adapter and that no other program holds the port")]
    return [Check("digitizer port", True, f"{d.port} opens (br2lab rig check signs the "
                                          "MicroScribe on)")]


def check_clock(ctx: Context) -> list[Check]:
    import br2lab

    info = time.get_clock_info("monotonic")
    a, b = time.monotonic(), time.monotonic()
    out = [Check("monotonic clock", info.monotonic and b >= a,
                 f"{info.implementation}, resolution {info.resolution:g} s",
                 "" if info.monotonic and b >= a else "this system has no monotonic clock: "
                 "the watchdog's timing cannot be trusted here")]
    now = datetime.now(timezone.utc)
    marks = [("br2lab's own files", Path(br2lab.__file__))]
    store = ctx.settings.folder() / "runs.sqlite3"
    if store.exists():
        marks.append(("the run store's last write", store))
    later = [(what, datetime.fromtimestamp(p.stat().st_mtime, timezone.utc))
             for what, p in marks]
    later = [(what, t) for what, t in later if t.timestamp() > now.timestamp() + 300]
    if now < WALL_CLOCK_FLOOR or later:
        why = (f"before {later[0][0]} ({later[0][1]:%Y-%m-%d %H:%M} UTC)" if later else
               f"before {WALL_CLOCK_FLOOR:%Y}: unset")
        out.append(Check("wall clock", False, f"{now:%Y-%m-%d %H:%M} UTC, {why}",
                         "set the clock (timedatectl set-ntp true, or date -s): runs and "
                         "model files are stamped with it"))
    else:
        out.append(Check("wall clock", True, f"{now:%Y-%m-%d %H:%M} UTC"))
    return out


CHECKS: tuple[Callable[[Context], list[Check]], ...] = (
    check_python, check_torch, check_shipped, check_data_folder, check_port, check_rig,
    check_bridge, check_digitizer_port, check_clock)
"""In order: later checks read what earlier ones learnt (the rig, the service's pid)."""


def run_checks(ctx: Context) -> list[Check]:
    out = []
    for check in CHECKS:
        try:
            out += check(ctx)
        except Exception as exc:          # a check that breaks is a finding, not a traceback
            out.append(Check(check.__name__.removeprefix("check_").replace("_", " "), False,
                             f"the check itself failed: {type(exc).__name__}: {exc}",
                             "report this to br2lab's maintainers with the line above"))
    return out


def cmd_doctor(args: argparse.Namespace) -> int:
    from br2lab import __version__
    from br2lab.service.settings import Settings

    settings = Settings.from_env(rig_path=args.rig, model=args.model, policy=args.policy,
                                 data_dir=Path(args.data_dir) if args.data_dir else None)
    ctx = Context(settings=settings, host=args.host, port=args.port,
                  min_free_mb=args.min_free_mb)
    checks = run_checks(ctx)
    problems = [c for c in checks if not c.ok]
    if args.json:
        print(json.dumps({"ok": not problems, "version": __version__,
                          "checks": [dataclasses.asdict(c) for c in checks]}, indent=2))
    else:
        print(f"br2lab doctor {__version__}")
        width = max(len(c.name) for c in checks)
        for c in checks:
            print(f"  {'ok' if c.ok else 'FAIL':4}  {c.name:{width}}  {c.found}")
            if c.fix:
                print(f"  {'':4}  {'':{width}}  fix: {c.fix}")
        print("all checks pass" if not problems else
              f"{len(problems)} problem(s): {', '.join(c.name for c in problems)}")
    return 0 if not problems else 1


def add_commands(sub) -> None:
    from br2lab.service.cli import port_number

    p = sub.add_parser("doctor", help="check this computer for the lab: what to fix, line by "
                                      "line (exit 0 only when all pass)")
    p.add_argument("--rig", metavar="RIGFILE", help="rig file or shipped rig's name, as serve")
    p.add_argument("--data-dir", metavar="DIR", help="the data folder, as serve")
    p.add_argument("--host", default="127.0.0.1", help="the address serve binds (127.0.0.1)")
    p.add_argument("--port", type=port_number, default=8000, help="the port serve uses (8000)")
    add_model_option(p, arm=False)
    p.add_argument("--policy", help="the default policy, as serve (improved)")
    p.add_argument("--min-free-mb", type=float, default=MIN_FREE_MB, metavar="MB",
                   help=f"free space wanted on the data folder's disk ({MIN_FREE_MB} MB)")
    p.add_argument("--json", action="store_true", help="one JSON object: ok, version, checks")
    p.set_defaults(func=cmd_doctor)
