"""``br2lab serve``: the service on uvicorn, on the simulated rig and the default policy unless
told otherwise. Prints the address with its token in the fragment (``/#token=…``: a browser
never sends a fragment to the server, so it reaches no request line and no log).

In this order, so that a service that cannot start touches nothing: the data folder's lock
(a second service on it exits here), the rig file, the model and the policy, the token (kept in
the data folder, mode 0600), the listening socket (a port in use exits here), and only then the
run store (which marks the runs a dead service left live; one that is damaged, not a file or
written by a newer release exits here, status 2, naming why).

A file-size limit (``RLIMIT_FSIZE``) makes a write fail (``EFBIG``) instead of killing the
service mid-run with ``SIGXFSZ``: the store handles it as it does a full disk.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import os
import resource
import signal
import socket
import sys
from functools import partial
from pathlib import Path

from br2lab.cliargs import add_model_option, bounded

FD_RESERVE = 256
"""File descriptors kept free of client connections: the run store, the bridge's sockets (the
e-stop opens one of its own), log files, the policy's files."""


port_number = bounded(int, "a port number", lambda p: 1 <= p <= 65535, "must be in 1..65535")
seconds = bounded(float, "seconds", lambda v: 0 < v <= 600, "must be in (0, 600] s")


def raise_fd_limit() -> int:
    """Lift the soft RLIMIT_NOFILE to the hard one (many held connections must not exhaust
    what the e-stop needs); returns the limit in force."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    want = hard if hard != resource.RLIM_INFINITY else max(soft, 1 << 16)
    if soft < want:
        try:
            resource.setrlimit(resource.RLIMIT_NOFILE, (want, hard))
        except (ValueError, OSError):
            pass
    return resource.getrlimit(resource.RLIMIT_NOFILE)[0]


def listen(host: str, port: int) -> socket.socket:
    """The service's socket, bound now: a port in use is an error naming it (exit 2)."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
    except OSError as exc:
        sock.close()
        raise ValueError(f"--port: cannot listen on {host}:{port}: {exc.strerror or exc}") \
            from None
    return sock


def check_policy(settings) -> None:
    """The policy named at start exists and fits the model: an error now, not at the first
    plan (ValueError naming ``policy``)."""
    if settings.policy is None:
        return
    from br2lab.control.policy import PolicyMismatchError, list_policies, load_policy
    from br2lab.physics.modelfile import load_model

    known = [card["name"] for card in list_policies()]
    if settings.policy not in known:
        raise ValueError(f"policy: unknown policy {settings.policy!r}; known: "
                         f"{', '.join(known) or '(none)'}")
    try:
        load_policy(settings.policy, model=load_model(
            settings.model, arm=settings.arm, directories=settings.model_dirs()).model,
                    force=settings.force_policy)
    except PolicyMismatchError as exc:
        raise ValueError(f"policy: {exc}") from None


def cmd_serve(args: argparse.Namespace) -> int:
    import uvicorn

    from br2lab.physics.modelfile import load_model
    from br2lab.rig.rigfile import load_rig
    from br2lab.runs.store import DataFolderBusy, RunStore, StoreFault, hold_data_folder
    from br2lab.service.app import create_app
    from br2lab.service.estop import begin_at_head
    from br2lab.service.guard import RedactTokens, guarded_protocol
    from br2lab.service.settings import Settings, token_in

    settings = Settings.from_env(rig_path=args.rig, model=args.model, arm=args.arm,
                                 policy=args.policy,
                                 data_dir=Path(args.data_dir) if args.data_dir else None,
                                 force_policy=args.force_policy or None, host=args.host,
                                 allowed_hosts=tuple(args.allowed_host) or None)
    try:
        folder = hold_data_folder(settings.folder())     # before anything else
    except DataFolderBusy as exc:
        raise ValueError(str(exc)) from None
    model = load_model(settings.model, arm=settings.arm,     # an unknown model or arm is
                       directories=settings.model_dirs())   # exit 2 before binding,
    rig = load_rig(settings.rig_path, arm=model.arm)   # and a bad rig file (naming the field),
    rig.check_arm(model.arm)      # and a rig of another arm's channels
    check_policy(settings)        # and an unknown policy
    if os.environ.get("BR2LAB_TOKEN"):
        if args.new_token:
            raise ValueError("--new-token: BR2LAB_TOKEN is set and is the token; unset it to "
                             "use (and rotate) the data folder's")
    else:
        settings = dataclasses.replace(settings, token=token_in(folder, rotate=args.new_token))

    fds = raise_fd_limit()
    needed = settings.limits.in_flight + 64 + FD_RESERVE
    if fds < needed:
        raise ValueError(f"the file-descriptor limit is {fds}, too low for the service: raise it "
                         f"to at least {needed} (ulimit -n)")
    limits = dataclasses.replace(
        settings.limits,
        max_connections=min(args.max_connections or settings.limits.max_connections,
                            fds - FD_RESERVE),
        **({"request_timeout_s": args.request_timeout} if args.request_timeout else {}))
    settings = dataclasses.replace(settings, limits=limits,   # Limits checks the room left
                                   plan_workers=limits.planning)

    sock = listen(args.host, args.port)      # a port in use ends here: the store is unopened
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)   # a write past a file-size limit: EFBIG
    try:
        store = RunStore(settings.db_path(), synchronous=settings.synchronous)
    except StoreFault as exc:                # damaged, not a file, too new: named, status 2
        sock.close()
        raise ValueError(str(exc)) from None
    app = create_app(settings, store=store)
    config = uvicorn.Config(app, host=args.host, port=args.port, log_level=args.log_level,
                            http=guarded_protocol(limits, partial(begin_at_head, app)),
                            timeout_keep_alive=limits.keep_alive_s, server_header=False)
    logging.getLogger("uvicorn.access").addFilter(RedactTokens())   # a second line of defence
    host = f"[{args.host}]" if ":" in args.host else args.host
    shown = "127.0.0.1" if args.host in ("0.0.0.0", "::") else host
    print(f"br2lab {'on rig ' + settings.rig_path if settings.rig_path else 'on the simulated rig'}"
          f", run store {settings.db_path()}\n"
          f"    open http://{shown}:{args.port}/#token={settings.token}\n"
          f"    API token (header 'Authorization: Bearer <token>'): {settings.token}\n"
          f"    accepts Host {', '.join(settings.trusted_hosts())}; at most "
          f"{limits.max_connections} connections",
          file=sys.stderr, flush=True)
    uvicorn.Server(config).run(sockets=[sock])
    return 0


def add_commands(sub) -> None:
    p = sub.add_parser("serve", help="run the REST service and web UI")
    p.add_argument("--rig", metavar="RIGFILE",
                   help="rig file (TOML), or a shipped rig's name (compose-sim, local-zmq, "
                        "...); default: the simulated rig")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    p.add_argument("--port", type=port_number, default=8000, help="port (default 8000)")
    p.add_argument("--allowed-host", action="append", default=[], metavar="NAME",
                   help="a Host name to accept besides 127.0.0.1, localhost and --host "
                        "(repeatable), e.g. the machine's name when serving the lab network")
    add_model_option(p)
    p.add_argument("--policy", help="default policy (a name under policies/)")
    p.add_argument("--data-dir", metavar="DIR", help="folder of the run store and the token")
    p.add_argument("--new-token", action="store_true",
                   help="make a new token (the data folder's old one stops working)")
    p.add_argument("--force-policy", action="store_true",
                   help="accept a policy trained on other rod parameters")
    p.add_argument("--max-connections", type=int, metavar="N",
                   help="open connections kept at most; past it the longest-idle are closed "
                        "(default 8192, or what the file-descriptor limit leaves)")
    p.add_argument("--request-timeout", type=seconds, metavar="S",
                   help="a connection must send a whole request within S seconds (default 10)")
    p.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"],
                   help="uvicorn's log level (default info)")
    p.set_defaults(func=cmd_serve)
