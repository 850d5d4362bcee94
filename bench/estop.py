"""E-stop benchmark: from ``POST /estop`` to the bridge's own record of the vent, on an idle
service, under planning clients, and with thousands of idle connections held open.

    python bench/estop.py [--trials 40] [--clients 60] [--idle-connections 5000] [--no-curve]
                          [--quick] [--json]

A real ``br2lab serve`` (``ServiceProcess``) drives a sim bridge in a process of its own
(``BridgeProcess``, ZeroMQ on loopback) that logs every DAC write with its CLOCK_MONOTONIC time,
the clock every process on the machine shares. A trial takes the time, sends ``POST /estop`` on
a fresh connection (as a browser tab that has not talked to the service yet would), and finds
the bridge's ``fault:ESTOP`` write in that log: the figure is request to vented, in the bridge's
record. Every rig here has suspenders installed (``SUSPENDERS``). Between trials the latch is
cleared with the token, as an operator would.

Phases: idle; ``--clients`` clients (in ``--client-processes`` processes of their own, so this
process's GIL is not theirs) posting ``POST /plan`` back to back, retrying at once when refused
(hostile, not polite); ``--export-clients`` downloading the export of a run of
``--export-waypoints`` waypoints back to back; ``--idle-connections`` sockets held open, half of
them silent, half with a request line sent and nothing more (slowloris); then the idle phase
again on a bridge that takes only CURVE-authenticated hosts (``--no-curve`` skips it). With
``--json`` the last line is one JSON object with ``estop_p99_ms_idle``, ``estop_p99_ms_loaded``,
``estop_ok_under_idle_connections``, ``estop_p99_ms_curve`` and the rest. Targets (issues 9, 18
and 21): p99 <= 20 ms idle, with the planning clients, with the export clients, with the idle
connections held (closed ones are opened again before each trial, as an attacker would), and
over CURVE. ``--quick`` (what CI runs: every
phase, the same code, in seconds) takes 5 trials a phase, 12 planning clients, 2 export clients
of a 30-waypoint run and 500 idle connections; its figures say the benchmark works, not what the
service does.

The clients share the machine's cores with the service: on 2 cores the figures include the
scheduler's share; the 1-minute load average before and after is in the figures.
"""

from __future__ import annotations

import argparse
import asyncio
import http.client
import json
import multiprocessing
import os
import resource
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from br2lab.rig.harness import BridgeProcess  # noqa: E402
from br2lab.service.process import ServiceProcess  # noqa: E402

TOKEN = "bench-estop-token"
SUSPENDERS = """
[[suspenders]]
watch = "setpoint"
suspend = 15.0
resume = 5.0
hold_s = 0.3
[[suspenders]]
watch = "bridge"
"""
"""Installed on every rig the benchmark runs (issue 21: the e-stop's p99 with suspenders
watching); the supply and the digitizer are not watched: the sim bridge has no supply sensor
and the rig here no digitizer."""


class BridgeLog:
    """The bridge's setpoint log, read as it grows."""

    def __init__(self, path: Path):
        self.path = path
        self.offset = 0

    def wait_for(self, cause: str, after: float, timeout_s: float) -> float | None:
        """t_mono of the first record ``cause`` at or after ``after``; None after timeout."""
        end = time.monotonic() + timeout_s
        while True:
            with open(self.path, "rb") as f:
                f.seek(self.offset)
                data = f.read()
            complete = data[:data.rfind(b"\n") + 1]
            self.offset += len(complete)
            for line in complete.splitlines():
                rec = json.loads(line)
                if rec["cause"] == cause and rec["t_mono"] >= after:
                    return rec["t_mono"]
            if time.monotonic() > end:
                return None
            time.sleep(0.0005)


def call(port: int, method: str, path: str, body: dict | None = None, token: bool = False,
         timeout_s: float = 60.0) -> tuple[int, dict | str]:
    """One request on a fresh connection; (status, decoded body); status 0 on a socket error."""
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=timeout_s)
    headers = {"Content-Type": "application/json"}
    if token:
        headers["Authorization"] = f"Bearer {TOKEN}"
    try:
        conn.request(method, path, body=None if body is None else json.dumps(body),
                     headers=headers)
        reply = conn.getresponse()
        text = reply.read().decode(errors="replace")
        try:
            return reply.status, json.loads(text)
        except ValueError:
            return reply.status, text
    except OSError as exc:
        return 0, f"{type(exc).__name__}: {exc}"
    finally:
        conn.close()


def clear(port: int, timeout_s: float = 60.0) -> bool:
    """Release the latch the service shows (retrying while it is busy); False if it could not."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        status, rig = call(port, "GET", "/rig", timeout_s=timeout_s)
        if status == 200:
            latch = rig.get("latch") if isinstance(rig, dict) else None
            status, _ = call(port, "POST", "/rig/clear", {"latch": latch}, token=True,
                             timeout_s=timeout_s)
            if status == 200:
                return True
        time.sleep(0.05)
    return False


def estop_trials(port: int, log: BridgeLog, trials: int, timeout_s: float, label: str,
                 before_each=None) -> dict:
    vent_ms, reply_ms, failures = [], [], []
    for k in range(trials):
        if before_each is not None:
            before_each()
        t0 = time.monotonic()
        status, body = call(port, "POST", "/estop", {"reason": f"bench {label} {k}"},
                            timeout_s=timeout_s)
        t_reply = time.monotonic()
        vented = log.wait_for("fault:ESTOP", t0, timeout_s) if status == 200 else None
        if status != 200 or vented is None:
            failures.append(f"{status}: {str(body)[:120]}" if status != 200 else "no vent")
            vent_ms.append(float("inf"))
        else:
            vent_ms.append((vented - t0) * 1000.0)
        reply_ms.append((t_reply - t0) * 1000.0)
        if not clear(port, timeout_s):
            failures.append("the latch could not be cleared")
        time.sleep(0.02)
    ms = np.asarray(vent_ms)
    def pct(q):            # the observed value at or above q (a failed trial counts as inf)
        return round(float(np.percentile(ms, q, method="higher")), 2)
    return {"n": trials, "p50_ms": pct(50), "p99_ms": pct(99), "max_ms": round(float(ms.max()), 2),
            "reply_p99_ms": round(float(np.percentile(reply_ms, 99)), 2),
            "failures": failures}


# -- the load clients (each process its own event loop) ---------------------------------------

async def _client(port: int, requests: list[bytes], stop_at: float, counts: dict) -> None:
    """Send ``requests`` in turn, back to back, each on a connection of its own (read to EOF:
    chunked replies need no parsing); count the replies by status."""
    i = 0
    while time.monotonic() < stop_at:
        try:
            reader, writer = await asyncio.open_connection("127.0.0.1", port)
            writer.write(requests[i % len(requests)])
            i += 1
            status = int((await reader.readline()).split(b" ", 2)[1])
            while await reader.read(1 << 16):
                pass
            writer.close()
            counts[status] = counts.get(status, 0) + 1
        except (OSError, IndexError, ValueError):
            counts["error"] = counts.get("error", 0) + 1
            await asyncio.sleep(0.01)


def load_clients(port: int, n: int, requests: list[bytes], seconds: float, out) -> None:
    counts: dict = {}
    stop_at = time.monotonic() + seconds

    async def main():
        await asyncio.gather(*(_client(port, requests, stop_at, counts) for _ in range(n)))
    asyncio.run(main())
    out.put(counts)


def under_load(port: int, log: BridgeLog, args, label: str, n: int, requests: list[bytes]):
    """E-stop trials while ``n`` clients (in processes of their own) send ``requests``."""
    ctx = multiprocessing.get_context("spawn")
    out = ctx.Queue()
    k = min(args.client_processes, n)
    per = [n // k + (i < n % k) for i in range(k)]
    seconds = (3.0 if args.quick else 8.0) + args.trials * 0.6
    procs = [ctx.Process(target=load_clients, args=(port, m, requests, seconds, out))
             for m in per]
    for p in procs:
        p.start()
    time.sleep(1.0 if args.quick else 3.0)           # let the load build up
    trials = estop_trials(port, log, args.trials, args.timeout, label)
    counts: dict = {}
    for _ in procs:
        for key, v in out.get(timeout=seconds + 120).items():
            counts[str(key)] = counts.get(str(key), 0) + v
    for p in procs:
        p.join(30)
    print(f"{n} {label} clients: request to vented p50 {trials['p50_ms']} ms, p99 "
          f"{trials['p99_ms']} ms, max {trials['max_ms']} ms; reply p99 "
          f"{trials['reply_p99_ms']} ms; {len(trials['failures'])} failed; their replies "
          f"{counts}", flush=True)
    return trials, counts


def big_run(port: int, waypoints: int) -> int:
    """A finished run of about 8 x ``waypoints`` steps (what the export clients download)."""
    _, ws = call(port, "GET", "/workspace?load_g=0")
    tips = np.asarray(ws["rot1"]).reshape(-1, 3)
    rng = np.random.default_rng(1)
    picks = tips[rng.integers(0, len(tips), waypoints)].round(5).tolist()
    status, run = call(port, "POST", "/runs", {"waypoints": picks, "load_g": 0,
                                               "method": "exact", "settle_s": 0.0}, token=True)
    assert status == 202, run
    while call(port, "GET", f"/runs/{run['id']}")[1]["state"] not in ("done", "failed"):
        time.sleep(0.2)
    return run["id"]


def plan_requests(port: int, n: int, seed: int = 0) -> list[bytes]:
    """``POST /plan`` of five lattice tips of both halves at 0 g, jittered by up to 5 mm."""
    _, ws = call(port, "GET", "/workspace?load_g=0")
    tips = np.concatenate([np.asarray(ws["rot1"]).reshape(-1, 3),
                           np.asarray(ws["rot2"]).reshape(-1, 3)])
    rng = np.random.default_rng(seed)
    picks = tips[rng.integers(0, len(tips), size=(n, 5))]
    picks += rng.uniform(-0.005, 0.005, size=picks.shape)
    bodies = [json.dumps({"waypoints": p, "load_g": 0}).encode() for p in picks.round(5).tolist()]
    return [b"POST /plan HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\nContent-Type: "
            b"application/json\r\nContent-Length: %d\r\n\r\n%s" % (len(b), b) for b in bodies]


# -- idle connections -----------------------------------------------------------------------

def _idle_socket(port: int) -> socket.socket:
    s = socket.socket()
    s.setblocking(False)
    s.connect_ex(("127.0.0.1", port))
    return s


def _slowloris(socks: list[socket.socket], indices) -> None:
    """Odd ones send a request line and nothing more."""
    for i in indices:
        if i % 2:
            try:
                socks[i].send(b"GET /health HTTP/1.1\r\n")
            except OSError:
                pass


def open_idle(port: int, n: int) -> list[socket.socket]:
    """n connections held open: even ones silent, odd ones with a request line and no more."""
    socks = [_idle_socket(port) for _ in range(n)]
    time.sleep(0.5)
    _slowloris(socks, range(n))
    return socks


def _is_open(s: socket.socket) -> bool:
    try:
        return s.recv(1, socket.MSG_PEEK | socket.MSG_DONTWAIT) != b""   # a reply: open
    except BlockingIOError:
        return True                              # nothing to read, not closed
    except OSError:
        return False                             # reset


def still_open(socks: list[socket.socket]) -> int:
    """How many of the held connections the server has not closed."""
    return sum(_is_open(s) for s in socks)


def top_up(port: int, socks: list[socket.socket]) -> int:
    """Open again every held connection the server closed; returns how many."""
    fresh = []
    for i, s in enumerate(socks):
        if not _is_open(s):
            s.close()
            socks[i] = _idle_socket(port)
            fresh.append(i)
    if fresh:
        time.sleep(0.05)
        _slowloris(socks, fresh)
    return len(fresh)


def curve_trials(tmp: Path, args) -> dict:
    """The idle phase again over a CURVE link: a bridge allowing only the service's key, the
    service pinning the bridge's (keys by ``br2bridge keys``), its e-stop line authenticated."""
    keys = tmp / "keys"
    public = {}
    for name in ("bridge", "host"):
        made = subprocess.run([sys.executable, "-m", "br2bridge", "keys", str(keys), "--name",
                               name], capture_output=True, text=True, check=True)
        public[name] = made.stdout.strip()
    log_path = tmp / "bridge-curve.jsonl"
    with BridgeProcess(zmq="tcp://127.0.0.1:*", log=log_path,
                       extra=["--curve-key", str(keys / "bridge.key_secret"),
                              "--curve-allow", public["host"]]) as bridge:
        rig = tmp / "bench-curve.toml"
        rig.write_text(f'name = "bench-curve"\n[transport]\nkind = "zmq"\nendpoint = '
                       f'"{bridge.endpoint}"\n[transport.curve]\nbridge_key = '
                       f'"{public["bridge"]}"\nhost_key_file = "keys/host.key_secret"\n'
                       '[digitizer]\nkind = "none"\n' + SUSPENDERS)
        with ServiceProcess(tmp / "data-curve", rig=rig, token=TOKEN,
                            extra_args=tuple(args.serve_arg)) as server:
            log = BridgeLog(log_path)
            estop_trials(server.port, log, 3, args.timeout, "curve warm-up")
            curve = estop_trials(server.port, log, args.trials, args.timeout, "curve")
    print(f"CURVE link: request to vented p50 {curve['p50_ms']} ms, p99 {curve['p99_ms']} ms, "
          f"max {curve['max_ms']} ms; {len(curve['failures'])} failed", flush=True)
    return curve


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=40, help="e-stops per phase")
    parser.add_argument("--clients", type=int, default=60, help="planning clients")
    parser.add_argument("--client-processes", type=int, default=3)
    parser.add_argument("--export-clients", type=int, default=6,
                        help="clients downloading a big run's export (0: no such phase)")
    parser.add_argument("--export-waypoints", type=int, default=300,
                        help="waypoints of that run (about 8 steps each)")
    parser.add_argument("--idle-connections", type=int, default=5000)
    parser.add_argument("--timeout", type=float, default=30.0, help="per e-stop, seconds")
    parser.add_argument("--service-fd-limit", type=int, metavar="N",
                        help="the service's RLIMIT_NOFILE (e.g. 1024, a common default)")
    parser.add_argument("--serve-arg", action="append", default=[],
                        help="extra argument for br2lab serve (repeatable)")
    parser.add_argument("--no-curve", dest="curve", action="store_false",
                        help="skip the phase over a CURVE-authenticated link")
    parser.add_argument("--quick", action="store_true",
                        help="every phase, small: 5 trials, 12 + 2 clients, 500 connections")
    parser.add_argument("--json", action="store_true", help="last line: one JSON object")
    args = parser.parse_args()
    if args.quick:
        args.trials, args.clients, args.export_clients = 5, 12, min(args.export_clients, 2)
        args.export_waypoints, args.idle_connections = 30, 500
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    resource.setrlimit(resource.RLIMIT_NOFILE, (hard, hard))   # the held sockets are ours too
    load_before = os.getloadavg()[0]
    figures: dict = {"cpus": os.cpu_count(), "quick": args.quick, "clients": args.clients,
                     "idle_connections": args.idle_connections,
                     "service_fd_limit": args.service_fd_limit}

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        log_path = tmp / "bridge.jsonl"
        with BridgeProcess(zmq="tcp://127.0.0.1:*", log=log_path) as bridge:
            rig = tmp / "bench-zmq.toml"
            rig.write_text(f'name = "bench-zmq"\n[transport]\nkind = "zmq"\nendpoint = '
                           f'"{bridge.endpoint}"\n[digitizer]\nkind = "none"\n' + SUSPENDERS)
            with ServiceProcess(tmp / "data", rig=rig, token=TOKEN,
                                extra_args=tuple(args.serve_arg),
                                fd_limit=args.service_fd_limit) as server:
                port = server.port
                log = BridgeLog(log_path)
                estop_trials(port, log, 3, args.timeout, "warm-up")
                idle = estop_trials(port, log, args.trials, args.timeout, "idle")
                print(f"idle: request to vented p50 {idle['p50_ms']} ms, p99 {idle['p99_ms']} ms,"
                      f" max {idle['max_ms']} ms; reply p99 {idle['reply_p99_ms']} ms; "
                      f"{len(idle['failures'])} failed", flush=True)

                loaded, counts = under_load(port, log, args, "planning", args.clients,
                                            plan_requests(port, 200)) if args.clients else (
                                                idle, {})
                exports = export_counts = None
                if args.export_clients:
                    run_id = big_run(port, args.export_waypoints)
                    _, doc = call(port, "GET", f"/runs/{run_id}/export")
                    export_mb = len(json.dumps(doc)) / 1e6
                    get = (f"GET /runs/{run_id}/export HTTP/1.1\r\nHost: 127.0.0.1\r\n"
                           "Connection: close\r\n\r\n").encode()
                    exports, export_counts = under_load(port, log, args, "export",
                                                        args.export_clients, [get])

                socks = open_idle(port, args.idle_connections)
                held_before = still_open(socks)
                reopened = []
                crowded = estop_trials(port, log, args.trials, args.timeout, "crowded",
                                       before_each=lambda: reopened.append(top_up(port, socks)))
                held_after = still_open(socks)
                for s in socks:
                    s.close()
                print(f"{args.idle_connections} idle connections ({held_before} held open at "
                      f"the start, {held_after} at the end): request to vented p50 "
                      f"{crowded['p50_ms']} ms, p99 {crowded['p99_ms']} ms, max "
                      f"{crowded['max_ms']} ms; {len(crowded['failures'])} failed "
                      f"{crowded['failures'][:3]}", flush=True)

        curve = curve_trials(tmp, args) if args.curve else None

    figures.update({
        "estop_p50_ms_idle": idle["p50_ms"], "estop_p99_ms_idle": idle["p99_ms"],
        "estop_max_ms_idle": idle["max_ms"],
        "estop_p50_ms_loaded": loaded["p50_ms"], "estop_p99_ms_loaded": loaded["p99_ms"],
        "estop_max_ms_loaded": loaded["max_ms"], "estop_failures_loaded": len(loaded["failures"]),
        "estop_reply_p99_ms_loaded": loaded["reply_p99_ms"],
        "plan_replies_loaded": counts,
        **({"estop_p99_ms_exports": exports["p99_ms"], "estop_max_ms_exports": exports["max_ms"],
            "estop_failures_exports": len(exports["failures"]), "export_mb": round(export_mb, 2),
            "export_replies": export_counts} if exports else {}),
        "estop_p50_ms_idle_connections": crowded["p50_ms"],
        "estop_p99_ms_idle_connections": crowded["p99_ms"],
        "estop_ok_under_idle_connections": not crowded["failures"],
        **({"estop_p99_ms_curve": curve["p99_ms"], "estop_max_ms_curve": curve["max_ms"],
            "estop_failures_curve": len(curve["failures"])} if curve else {}),
        "idle_connections_held": [held_before, held_after],
        "idle_connections_reopened": sum(reopened),
        "trials": args.trials,
        "load_average_1min": [round(load_before, 2), round(os.getloadavg()[0], 2)],
    })
    met = {"idle_p99_le_20ms": idle["p99_ms"] <= 20, "loaded_p99_le_20ms":
           loaded["p99_ms"] <= 20, "idle_connections_p99_le_20ms": crowded["p99_ms"] <= 20
           and not crowded["failures"]}
    if curve:
        met["curve_p99_le_20ms"] = curve["p99_ms"] <= 20 and not curve["failures"]
    if exports:
        met["exports_p99_le_20ms"] = exports["p99_ms"] <= 20 and not exports["failures"]
    figures["targets_met"] = met
    print("targets: " + ", ".join(f"{k} {'met' if v else 'MISSED'}" for k, v in met.items()))
    if args.json:
        print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
