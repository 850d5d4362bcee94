"""E-stop under the second wave's routes: from ``POST /estop`` to the bridge's record of the vent
while clients hammer ``GET /backbone``, ``GET /reports`` of 20 runs, HDF5 exports, ``GET
/models`` and ``POST /models`` fits, and while a feedback run corrects.

    python bench/estop_second_wave.py [--trials 20] [--clients 24] [--phases a,b] [--quick]
                                      [--json]

The set-up of ``bench/estop.py`` (whose helpers it uses): a real ``br2lab serve`` driving a sim
bridge process over loopback ZeroMQ, the bridge logging every DAC write with its
CLOCK_MONOTONIC time; each trial sends ``POST /estop`` on a fresh connection and finds the
bridge's ``fault:ESTOP`` write; the latch is cleared between trials. The rig has the simulated
digitizer, so calibration sessions and feedback runs measure.

Before the phases: two calibration sessions (what the fits use), a 20-run history (what the
reports show), and a heavy model file in the data folder's ``models/`` (1 000 RK4 steps, the
most a model file may ask for), the worst model a ``GET /backbone?model=`` may name.

Phases (each with ``--clients`` clients in processes of their own, back to back, retrying at
once when refused):

- ``backbone``: ``GET /backbone`` on the model in use, at random pressures;
- ``backbone-heavy``: the same on the heavy model;
- ``reports``: ``GET /reports?runs=`` of the 20 runs;
- ``hdf5``: ``GET /runs/{id}/export?format=hdf5`` of a run of ``--big-run-waypoints``
  waypoints (300: about 2 300 setpoints, a 1.8 MB file);
- ``models``: ``GET /models``;
- ``models-junk``: ``GET /models`` once a FIFO, a 44 MB file of zeros and a 1.5 MB file of
  junk JSON are in ``models/`` (issue 18: the FIFO hung the listing, the 44 MB file with 4
  clients polling pushed the e-stop's p99 to 2.9 s); they are read in a reading worker, once;
- ``fits``: ``POST /models`` fits, each under a new name;
- ``feedback``: one feedback run at a time (restarted when it ends), no other clients; the
  e-stop ends the run it finds;
- ``policy-runs``: ``POST /runs`` with ``feedback: {method: policy}`` at a new load each
  (the policy's tip table at that load is made in the service's interpreter before the run
  lock is looked at: 409 for all but one).

With ``--json`` the last line is one JSON object: per phase the p50/p99/max request-to-vented
in ms, the failures, and the load clients' replies by status. ``--quick`` (what CI runs: every
phase, the same code, in seconds) takes 4 trials a phase, 6 clients, a history of 6 runs and
a 30-waypoint run to export: its figures say the benchmark works, not what the service does.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import multiprocessing
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from estop import TOKEN, BridgeLog, _client, call, estop_trials  # noqa: E402

from br2lab.physics.modelfile import nominal_model_file, save_model  # noqa: E402
from br2lab.rig.harness import BridgeProcess  # noqa: E402
from br2lab.service.process import ServiceProcess  # noqa: E402

PHASES = ("backbone", "backbone-heavy", "reports", "hdf5", "models", "models-junk", "fits",
          "feedback", "policy-runs")
FIT = ["bend_stiffness_nm2", "kappa_max_per_m", "tau_max_rad_per_m", "bend_exponent",
       "rot2_gain", "base_tilt_x_rad", "base_tilt_y_rad"]


def raw(method: str, path: str, body: dict | None = None, token: bool = False) -> bytes:
    data = b"" if body is None else json.dumps(body).encode()
    head = f"{method} {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n"
    if token:
        head += f"Authorization: Bearer {TOKEN}\r\n"
    if body is not None:
        head += f"Content-Type: application/json\r\nContent-Length: {len(data)}\r\n"
    return head.encode() + b"\r\n" + data


def _clients(port: int, n: int, requests: list[bytes], seconds: float, out) -> None:
    counts: dict = {}
    stop_at = time.monotonic() + seconds

    async def main():
        await asyncio.gather(*(_client(port, requests[i::n] or requests, stop_at, counts)
                               for i in range(n)))
    asyncio.run(main())
    out.put(counts)


def under_load(port: int, log: BridgeLog, args, label: str, make_requests) -> dict:
    """E-stop trials while ``args.clients`` clients in ``args.client_processes`` processes
    send what ``make_requests(k)`` gives process k."""
    ctx = multiprocessing.get_context("spawn")
    out = ctx.Queue()
    k = max(1, min(args.client_processes, args.clients))
    per = [args.clients // k + (i < args.clients % k) for i in range(k)]
    seconds = (2.0 if args.quick else 6.0) + args.trials * 0.8
    procs = [ctx.Process(target=_clients, args=(port, m, make_requests(i), seconds, out))
             for i, m in enumerate(per)]
    for p in procs:
        p.start()
    time.sleep(1.0 if args.quick else 3.0)
    trials = estop_trials(port, log, args.trials, args.timeout, label)
    counts: dict = {}
    for _ in procs:
        for key, v in out.get(timeout=seconds + 300).items():
            counts[str(key)] = counts.get(str(key), 0) + v
    for p in procs:
        p.join(60)
    print(f"{label}: {args.clients} clients: request to vented p50 {trials['p50_ms']} ms, p99 "
          f"{trials['p99_ms']} ms, max {trials['max_ms']} ms; {len(trials['failures'])} failed"
          f" {trials['failures'][:2]}; their replies {counts}", flush=True)
    return trials | {"replies": counts}


def drop_junk(folder: Path) -> None:
    """What a user may copy into ``models/``: a FIFO, a 44 MB file, 1.5 MB of junk JSON."""
    os.mkfifo(folder / "fifo.json")
    with open(folder / "zeros.json", "wb") as f:
        f.truncate(44 << 20)
    (folder / "junk.json").write_text('{"format": "br2lab-model/1", "name": "junk", '
                                      '"description": "' + "x" * 1_500_000 + '"}')


def wait_run(port: int, run_id: int, timeout_s: float = 600.0) -> str:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        state = call(port, "GET", f"/runs/{run_id}")[1]["state"]
        if state not in ("created", "running", "paused"):
            return state
        time.sleep(0.2)
    raise TimeoutError(f"run {run_id} did not end")


def start(port: int, path: str, body: dict) -> int:
    status, reply = call(port, "POST", path, body, token=True)
    assert status == 202, (status, reply)
    return reply["id"]


def feedback_phase(port: int, log: BridgeLog, args, targets) -> dict:
    """E-stops while a feedback run (restarted whenever it ends) corrects its waypoints."""
    runs = []

    def before_each():
        # a fresh feedback run, well into its corrections when the e-stop comes
        run_id = start(port, "/runs", {"waypoints": targets, "load_g": 0, "method": "exact",
                                       "continuous": True, "settle_s": 0.05,
                                       "feedback": {"tolerance_m": 0.0001,
                                                    "max_corrections": 20}})
        runs.append(run_id)
        time.sleep(0.3 + 0.05 * (len(runs) % 7))

    trials = estop_trials(port, log, args.trials, args.timeout, "feedback",
                          before_each=before_each)
    states = [wait_run(port, r) for r in runs]
    others = [f"run {r} {s}: {call(port, 'GET', f'/runs/{r}')[1]['reason'][:160]}"
              for r, s in zip(runs, states) if s != "estopped"]
    print(f"feedback: request to vented p50 {trials['p50_ms']} ms, p99 {trials['p99_ms']} ms, "
          f"max {trials['max_ms']} ms; {len(trials['failures'])} failed; runs ended "
          f"{sorted(set(states))} {others}", flush=True)
    return trials | {"run_states": sorted(set(states)), "not_estopped": others}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=20, help="e-stops per phase")
    parser.add_argument("--clients", type=int, default=24)
    parser.add_argument("--client-processes", type=int, default=2)
    parser.add_argument("--phases", default=",".join(PHASES),
                        help=f"comma separated, of {', '.join(PHASES)}")
    parser.add_argument("--big-run-waypoints", type=int, default=300,
                        help="waypoints of the run the HDF5 clients download (about 8 steps "
                             "each)")
    parser.add_argument("--timeout", type=float, default=30.0, help="per e-stop, seconds")
    parser.add_argument("--history", type=int, default=20,
                        help="runs the reports show (two of them calibrations)")
    parser.add_argument("--quick", action="store_true",
                        help="every phase, small: 4 trials, 6 clients, 6 runs (seconds)")
    parser.add_argument("--json", action="store_true", help="last line: one JSON object")
    args = parser.parse_args()
    if args.quick:
        args.trials, args.clients, args.big_run_waypoints, args.history = 4, 6, 30, 6
    phases = [p for p in args.phases.split(",") if p]
    unknown = set(phases) - set(PHASES)
    if unknown:
        parser.error(f"unknown phases {sorted(unknown)}")
    load_before = os.getloadavg()[0]
    figures: dict = {"cpus": os.cpu_count(), "quick": args.quick, "clients": args.clients,
                     "trials": args.trials}

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        log_path = tmp / "bridge.jsonl"
        heavy = nominal_model_file()
        heavy = type(heavy)(name="heavy", arm=heavy.arm, n_steps=1000, tol=1e-9,
                            description="1 000 RK4 steps", provenance={"kind": "edited"})
        save_model(heavy, tmp / "data" / "models" / "heavy.json")
        with BridgeProcess(zmq="tcp://127.0.0.1:*", log=log_path) as bridge:
            rig = tmp / "bench-zmq.toml"
            rig.write_text(f'name = "bench-zmq"\n[transport]\nkind = "zmq"\nendpoint = '
                           f'"{bridge.endpoint}"\n[digitizer]\nkind = "sim"\nnoise_m = 0.0003\n'
                           '[run]\nsettle_s = 0.02\nsamples_per_step = 2\n'
                           'sample_rate_hz = 100.0\n')
            with ServiceProcess(tmp / "data", rig=rig, token=TOKEN) as server:
                port = server.port
                log = BridgeLog(log_path)
                cals = [start(port, "/calibrations", {"load_g": load, "points": 16,
                                                      "settle_s": 0.02})
                        for load in (0,)]
                for c in cals:
                    wait_run(port, c)
                cals.append(start(port, "/calibrations", {"load_g": 12, "points": 8,
                                                          "settle_s": 0.02}))
                wait_run(port, cals[-1])
                _, ws = call(port, "GET", "/workspace?load_g=0")
                tips = np.asarray(ws["rot1"]).reshape(-1, 3)
                rng = np.random.default_rng(2)
                targets = tips[rng.integers(0, len(tips), 4)].round(5).tolist()
                history = list(cals)
                while len(history) < args.history:
                    history.append(start(port, "/runs", {
                        "waypoints": tips[rng.integers(0, len(tips), 8)].round(5).tolist(),
                        "load_g": 0, "method": "exact", "settle_s": 0.0}))
                    wait_run(port, history[-1])
                biggest = start(port, "/runs", {
                    "waypoints": tips[rng.integers(0, len(tips), args.big_run_waypoints)]
                    .round(5).tolist(), "load_g": 0, "method": "exact", "settle_s": 0.0})
                wait_run(port, biggest)
                status, h5 = call(port, "GET", f"/runs/{biggest}/export")
                figures["big_run_setpoints"] = len(h5["setpoints"]) if status == 200 else status
                estop_trials(port, log, 3, args.timeout, "warm-up")
                idle = estop_trials(port, log, args.trials, args.timeout, "idle")
                print(f"idle: request to vented p50 {idle['p50_ms']} ms, p99 {idle['p99_ms']} "
                      f"ms, max {idle['max_ms']} ms; {len(idle['failures'])} failed", flush=True)
                figures["idle"] = idle

                def backbones(model):
                    def make(k):
                        r = np.random.default_rng(k)
                        return [raw("GET", f"/backbone?bend_kpa={b:.2f}&rot1_kpa={p:.2f}"
                                           + (f"&model={model}" if model else ""))
                                for b, p in r.uniform(0, 170, (200, 2))]
                    return make

                ids = ",".join(map(str, history))
                makers = {
                    "backbone": backbones(None),
                    "backbone-heavy": backbones("heavy"),
                    "reports": lambda k: [raw("GET", f"/reports?runs={ids}")],
                    "hdf5": lambda k: [raw("GET", f"/runs/{biggest}/export?format=hdf5")],
                    "models": lambda k: [raw("GET", "/models")],
                    "models-junk": lambda k: [raw("GET", "/models")],
                    "policy-runs": lambda k: [raw("POST", "/runs", {
                        "waypoints": targets[:1], "load_g": round(float(load), 1),
                        "settle_s": 0.5, "feedback": {"method": "policy"}}, token=True)
                        for load in np.random.default_rng(k).uniform(0, 50, 2000)],
                    "fits": lambda k: [raw("POST", "/models", {
                        "name": f"fit-{k}-{i}", "runs": cals, "fit": FIT, "folds": 0},
                        token=True) for i in range(2000)],
                }
                for phase in phases:
                    if phase == "models-junk":
                        drop_junk(tmp / "data" / "models")
                    if phase == "feedback":
                        figures[phase] = feedback_phase(port, log, args, targets)
                    else:
                        figures[phase] = under_load(port, log, args, phase, makers[phase])
                status, models = call(port, "GET", "/models")
                figures["models_kept"] = len(models) if status == 200 else status

    figures["load_average_1min"] = [round(load_before, 2), round(os.getloadavg()[0], 2)]
    met = {f"{phase}_p99_le_20ms": figures[phase]["p99_ms"] <= 20
           and not figures[phase]["failures"] for phase in ["idle", *phases]}
    figures["targets_met"] = met
    print("targets: " + ", ".join(f"{k} {'met' if v else 'MISSED'}" for k, v in met.items()))
    if args.json:
        print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
