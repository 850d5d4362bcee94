"""Rig benchmark: set -> applied round trips, sustained setpoint rate, vent after host silence.

    python bench/rig.py [--seconds 5] [--vent-trials 10] [--quick] [--json]

In one run, against real bridge processes (``python -m br2bridge --backend sim``) on real
transports, side by side:

1. round trip of a ``set`` until its ``applied`` reply, paced at 200 setpoints/s for
   ``--seconds``: over loopback ZeroMQ (the headline), over a pty null modem at 115200 baud,
   and in-process (``SimRegulator``, no socket: the cost of the protocol and the core alone);
2. the sustained rate, back to back over ZeroMQ for ``--seconds``; every setpoint sent is looked
   up in the bridge's own applied-setpoint log, so "lost" counts those the bridge never applied;
3. the vent after host silence, ``--vent-trials`` times with the default 1 s heartbeat timeout:
   the host hangs (heartbeats stop, socket open) and, for a third of the trials, the host
   process is killed outright. Measured in the bridge's clock from the host's last message to
   the vent: for the hung host, from the ``t_ms`` of its last ``set`` reply to the fault's
   ``t_ms``; for the killed host, whose last heartbeat only the bridge saw, the silence the
   bridge reports at the vent, checked against the kill time (CLOCK_MONOTONIC is shared by all
   processes on the machine).

Targets (issue 4): ZeroMQ p99 <= 5 ms; >= 200 setpoints/s, none lost; vent within
timeout + 100 ms every time. A set the bridge refuses as STALE (it arrived past its deadline,
as on a starved machine) is the freshness guard at work: counted in ``stale_refused`` and
missing the rate target, never a crash. With ``--json`` the last line is one JSON object of
the figures.

On a machine busy with other work the tails are the scheduler's, not the protocol's: run with
``--rt-priority N`` (the bridges under SCHED_FIFO, as ``br2bridge --rt-priority`` on the
myRIO) and ``--host-rt-priority N`` (this process too) to see what the code itself costs. The
1-minute load average is in the figures.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from br2bridge import protocol as wire  # noqa: E402
from br2lab.rig import SerialRegulator, SimRegulator, ZmqRegulator  # noqa: E402
from br2lab.rig.harness import BridgeProcess, NullModem  # noqa: E402
from br2lab.rig.regulator import BridgeError  # noqa: E402

HEARTBEAT_TIMEOUT_S = 1.0
PACE_HZ = 200.0


def pattern(i: int) -> dict:
    """A setpoint stream that moves every channel and stays inside the limits."""
    return {"bend": float(i % 170), "rot1": float((7 * i) % 190), "rot2": 0.0}


def set_or_stale(reg, i: int):
    """One set; None when the bridge refused it as STALE (it arrived after its deadline: the
    freshness guard doing its job on a starved machine, counted as a figure, not a crash)."""
    try:
        return reg.set(pattern(i))
    except BridgeError as e:
        if e.code != wire.ErrorCode.STALE:
            raise
        return None


def paced_round_trips(reg, seconds: float, rate_hz: float = PACE_HZ) -> dict:
    """Sets at rate_hz for seconds; the round trip of each (host send -> applied reply)."""
    reg.arm()
    period = 1.0 / rate_hz
    rtts, late, stale = [], 0, 0
    start = time.monotonic()
    n = int(seconds * rate_hz)
    for i in range(n):
        due = start + i * period
        delay = due - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        elif delay < -period:
            late += 1
        applied = set_or_stale(reg, i)
        if applied is None:
            stale += 1
        else:
            rtts.append(applied.rtt_s)
    reg.vent()
    ms = np.array(rtts) * 1e3
    return {"n": n, "p50_ms": float(np.percentile(ms, 50)), "p99_ms": float(np.percentile(ms, 99)),
            "max_ms": float(ms.max()), "late": late, "stale": stale}


def sustained_rate(reg, seconds: float, log_path: Path) -> dict:
    """Back-to-back sets; how many per second, and how many the bridge did not log."""
    reg.arm()
    first = None
    sent, stale = [], 0
    start = time.monotonic()
    i = 0
    while time.monotonic() - start < seconds:
        applied = set_or_stale(reg, i)
        i += 1
        if applied is None:
            stale += 1
            continue
        sent.append(applied.seq)
        first = first or applied.seq
    elapsed = time.monotonic() - start
    reg.vent()
    logged = set()
    with open(log_path) as f:
        for line in f:
            rec = json.loads(line)
            if rec["cause"] == "set":
                logged.add(rec["seq"])
    lost = sum(1 for seq in sent if seq not in logged)
    return {"n": len(sent), "per_second": len(sent) / elapsed, "lost": lost, "stale": stale}


def raw_status(endpoint: str):
    import zmq
    sock = zmq.Context.instance().socket(zmq.DEALER)
    sock.setsockopt(zmq.LINGER, 0)
    sock.connect(endpoint)
    ids = iter(range(1, 1 << 30))

    def status() -> dict:
        sock.send(wire.encode_json(wire.request("status", id=next(ids))))
        if not sock.poll(2000):
            raise RuntimeError("bridge did not answer status")
        return json.loads(sock.recv())
    return status, sock


HOST_SCRIPT = textwrap.dedent("""
    import sys, time
    from br2lab.rig import ZmqRegulator
    reg = ZmqRegulator(sys.argv[1])
    reg.connect()
    reg.arm()
    reg.set({"bend": 100.0, "rot1": 50.0})
    print("armed", flush=True)
    time.sleep(3600)
""")


def vent_trial(endpoint: str, status, kill: bool, script: Path) -> float:
    """One host-silence trial; seconds from the host's last message (or death) to the vent."""
    if kill:
        host = subprocess.Popen([sys.executable, str(script), endpoint], stdout=subprocess.PIPE,
                                text=True, cwd=ROOT)
        try:
            assert host.stdout.readline().startswith("armed")
            time.sleep(0.3)  # alive and heartbeating for a while
            os.kill(host.pid, signal.SIGKILL)
            t_kill = time.monotonic()
        finally:
            host.wait()
            host.stdout.close()
    else:
        reg = ZmqRegulator(endpoint)
        reg.connect()
        reg.arm()
        applied = reg.set({"bend": 100.0, "rot1": 50.0})
        reg._stop_heartbeats()  # the host's loop hangs; the socket stays open
        t_silent = applied.t_bridge_s
    end = time.monotonic() + HEARTBEAT_TIMEOUT_S + 5.0
    while True:
        reply = status()
        if reply["state"] == "FAULT":
            break
        if time.monotonic() > end:
            raise RuntimeError("the bridge never vented")
        time.sleep(0.005)
    fault = reply["faults"][0]
    assert fault["code"] == "LINK_LOST" and all(v == 0.0 for v in reply["volts"].values())
    t_vent = fault["t_ms"] / 1000.0
    if kill:
        # The dead host's last heartbeat came before the kill, at a time only the bridge saw:
        # take the silence the bridge measured when it vented ("no heartbeat for X s"), and
        # check it against the kill time (the silence began before the kill).
        silence = float(fault["message"].split("no heartbeat for ")[1].split()[0])
        assert t_vent - t_kill <= silence + 0.002, (t_vent - t_kill, silence)
        delay = silence
    else:
        delay = t_vent - t_silent
    if not kill:
        reg.clear_fault()
        reg.close(vent=False)
    else:
        _clear(endpoint)
    return delay


def _clear(endpoint: str) -> None:
    reg = ZmqRegulator(endpoint)
    reg.connect()
    reg.clear_fault()
    reg.close()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0, help="per round-trip measurement")
    parser.add_argument("--vent-trials", type=int, default=9, help="host-silence trials")
    parser.add_argument("--quick", action="store_true", help="1 s measurements, 3 vent trials")
    parser.add_argument("--rt-priority", type=int, metavar="N",
                        help="run the bridges under SCHED_FIFO N, as on the myRIO (needs root)")
    parser.add_argument("--host-rt-priority", type=int, metavar="N",
                        help="run this process (the host side) under SCHED_FIFO N too")
    parser.add_argument("--json", action="store_true", help="last line: one JSON object")
    args = parser.parse_args()
    extra = ["--rt-priority", str(args.rt_priority)] if args.rt_priority else []
    if args.host_rt_priority:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.host_rt_priority))
    seconds = 1.0 if args.quick else args.seconds
    trials = 3 if args.quick else args.vent_trials
    figures: dict = {}

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        log_path = tmp / "setpoints.jsonl"
        with BridgeProcess(zmq="tcp://127.0.0.1:*", heartbeat_timeout_s=HEARTBEAT_TIMEOUT_S,
                           log=log_path, extra=extra) as bridge:
            reg = ZmqRegulator(bridge.endpoint)
            reg.connect()
            zmq_rt = paced_round_trips(reg, seconds)
            rate = sustained_rate(reg, seconds, log_path)
            reg.close()
            print(f"zmq loopback   set->applied over {zmq_rt['n']} sets at {PACE_HZ:g}/s: "
                  f"p50 {zmq_rt['p50_ms']:.3f} ms  p99 {zmq_rt['p99_ms']:.3f} ms  "
                  f"max {zmq_rt['max_ms']:.2f} ms")
            print(f"zmq loopback   back to back: {rate['per_second']:.0f} setpoints/s over "
                  f"{rate['n']} sets, {rate['lost']} lost (checked in the bridge's log)")

            status, sock = raw_status(bridge.endpoint)
            script = tmp / "host.py"
            script.write_text(HOST_SCRIPT)
            delays = {"silent": [], "killed": []}
            for k in range(trials):
                kind = "killed" if k % 3 == 2 else "silent"
                delays[kind].append(vent_trial(bridge.endpoint, status, kind == "killed",
                                               script))
            sock.close(0)
        every = delays["silent"] + delays["killed"]
        print(f"vent after host silence, timeout {HEARTBEAT_TIMEOUT_S:g} s, {len(every)} trials: "
              f"hung host {', '.join(f'{d:.3f}' for d in delays['silent'])} s; killed host "
              f"{', '.join(f'{d:.3f}' for d in delays['killed']) or '-'} s; "
              f"max {max(every):.3f} s (late by at most "
              f"{(max(every) - HEARTBEAT_TIMEOUT_S) * 1e3:.0f} ms)")

        with NullModem() as cable, BridgeProcess(serial=cable.port_a, extra=extra):
            sreg = SerialRegulator(cable.port_b)
            sreg.connect()
            serial_rt = paced_round_trips(sreg, min(seconds, 2.0))
            sreg.close()
        print(f"serial pty     set->applied over {serial_rt['n']} sets: p50 "
              f"{serial_rt['p50_ms']:.3f} ms  p99 {serial_rt['p99_ms']:.3f} ms  "
              f"max {serial_rt['max_ms']:.2f} ms")

    sim = SimRegulator()
    sim.connect()
    inproc_rt = paced_round_trips(sim, min(seconds, 2.0))
    sim.shutdown()
    print(f"in-process     set->applied over {inproc_rt['n']} sets: p50 "
          f"{inproc_rt['p50_ms']:.3f} ms  p99 {inproc_rt['p99_ms']:.3f} ms")

    vent_max = max(every)
    figures = {
        "roundtrip_p50_ms": round(zmq_rt["p50_ms"], 3),
        "roundtrip_p99_ms": round(zmq_rt["p99_ms"], 3),
        "roundtrip_max_ms": round(zmq_rt["max_ms"], 3),
        "setpoints_per_second": round(rate["per_second"], 1),
        "setpoints_sent": rate["n"],
        "lost_setpoints": rate["lost"],
        "stale_refused": zmq_rt["stale"] + rate["stale"],
        "vent_delay_max_s": round(vent_max, 4),
        "vent_delay_min_s": round(min(every), 4),
        "vent_trials": len(every),
        "heartbeat_timeout_s": HEARTBEAT_TIMEOUT_S,
        "bridge_rt_priority": args.rt_priority or 0,
        "host_rt_priority": args.host_rt_priority or 0,
        "load_average_1min": round(os.getloadavg()[0], 2),
        "cpus": os.cpu_count(),
        "serial_roundtrip_p99_ms": round(serial_rt["p99_ms"], 3),
        "inprocess_roundtrip_p99_ms": round(inproc_rt["p99_ms"], 3),
        "targets_met": {
            "roundtrip_p99_le_5ms": zmq_rt["p99_ms"] <= 5.0,
            "rate_ge_200_none_lost": (rate["per_second"] >= 200 and rate["lost"] == 0
                                      and rate["stale"] == 0),
            "vent_within_timeout_plus_100ms": vent_max <= HEARTBEAT_TIMEOUT_S + 0.1,
        },
    }
    met = figures["targets_met"]
    print("targets: " + ", ".join(f"{k} {'met' if v else 'MISSED'}" for k, v in met.items()))
    if args.json:
        print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
