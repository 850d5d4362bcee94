"""``br2bridge install-service``: start the bridge on boot, as NI Linux RT does it (a SysV init
script in /etc/init.d) or as systemd does (a unit in /etc/systemd/system).

The service runs this very bridge, however it was installed: ``python3 -m br2bridge`` of the
interpreter that installs it, or ``python3 /path/br2bridge.pyz`` when it runs from the zipapp;
always with ``--config FILE`` (an absolute path) in that file's folder. The configuration is
checked first, as the bridge would check it at boot: a service that cannot start is not
installed (exit 2, the message names the field). ``--root DIR`` writes under DIR instead of
/ (a test, an image being built); ``--dry-run`` prints what would be written and writes nothing.
Enabling and starting it stay the administrator's step: the command prints them.

Python 3.7 and the standard library only, like the rest of the bridge.
"""

from __future__ import annotations

import argparse
import os
import pkgutil
import shlex
import sys
import zipimport

from . import __version__

SYSV_SCRIPT = "/etc/init.d/br2bridge"
SYSTEMD_UNIT = "/etc/systemd/system/br2bridge.service"
TEMPLATES = {"sysv": ("init/br2bridge.sysv", SYSV_SCRIPT, 0o755),
             "systemd": ("init/br2bridge.service", SYSTEMD_UNIT, 0o644)}
NEXT_STEP = {"sysv": "update-rc.d br2bridge defaults && /etc/init.d/br2bridge start",
             "systemd": "systemctl daemon-reload && systemctl enable --now br2bridge"}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="br2bridge install-service",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--config", required=True, help="the bridge's JSON configuration")
    p.add_argument("--init", choices=("auto", "sysv", "systemd"), default="auto",
                   help="init system (default: systemd where it runs, else a SysV script)")
    p.add_argument("--root", default="/", help="write under this folder instead of /")
    p.add_argument("--pidfile", default="/var/run/br2bridge.pid", help="SysV: the pid file")
    p.add_argument("--logfile", default="/var/log/br2bridge.log",
                   help="SysV: the bridge's output (systemd keeps it in the journal)")
    p.add_argument("--dry-run", action="store_true", help="print, write nothing")
    return p


def bridge_command(config: str) -> list:
    """The command that runs this bridge with ``config``."""
    loader = getattr(sys.modules[__name__], "__loader__", None)
    if isinstance(loader, zipimport.zipimporter):          # running from br2bridge.pyz
        return [sys.executable, os.path.abspath(loader.archive), "--config", config]
    return [sys.executable, "-m", "br2bridge", "--config", config]


def check_config(config: str) -> None:
    """The configuration as the bridge reads it at start (ConfigError names the field)."""
    from .__main__ import bridge_config, load_config
    from .__main__ import build_parser as bridge_parser

    bridge_config(load_config(bridge_parser().parse_args(["--config", config])))


def render(kind: str, config: str, args) -> str:
    template = pkgutil.get_data("br2bridge", TEMPLATES[kind][0]).decode("utf-8")
    words = [shlex.quote(word) for word in bridge_command(config)]
    values = {"@COMMAND@": " ".join(words), "@CONFIG@": config, "@VERSION@": __version__,
              "@WORKDIR@": shlex.quote(os.path.dirname(config)),
              "@PIDFILE@": shlex.quote(args.pidfile), "@LOGFILE@": shlex.quote(args.logfile)}
    for key, value in values.items():
        template = template.replace(key, value)
    return template


def main(argv=None) -> int:
    from .__main__ import ConfigError

    args = build_parser().parse_args(argv)
    config = os.path.abspath(args.config)
    try:
        check_config(config)
    except ConfigError as exc:
        print("br2bridge install-service: %s (fix it before installing)" % exc, file=sys.stderr)
        return 2
    kind = args.init
    if kind == "auto":
        kind = "systemd" if os.path.isdir("/run/systemd/system") else "sysv"
    text = render(kind, config, args)
    target = os.path.join(os.path.abspath(args.root), TEMPLATES[kind][1].lstrip("/"))
    if args.dry_run:
        print("# would write %s (mode %o):" % (target, TEMPLATES[kind][2]))
        print(text, end="")
        return 0
    os.makedirs(os.path.dirname(target), exist_ok=True)
    tmp = "%s.%d.tmp" % (target, os.getpid())
    with open(tmp, "w") as f:
        f.write(text)
    os.chmod(tmp, TEMPLATES[kind][2])
    os.replace(tmp, target)
    print("wrote %s; enable and start it with: %s" % (target, NEXT_STEP[kind]))
    return 0
