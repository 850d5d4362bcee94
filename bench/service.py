"""Service benchmark: ``POST /plan`` latency and throughput on a warm server, and the executor's
overhead per setpoint on the simulated rig with zero settle time.

    python bench/service.py [--plans 300] [--clients 4] [--method policy] [--json]

Runs ``br2lab serve`` (simulated rig, default policy) on a free loopback port in a child
process, as a lab deploys it. With ``--json`` the last line is one JSON object with
``plan_p50_ms``, ``plan_p99_ms``, ``plans_per_second`` and ``run_overhead_ms_per_setpoint``.
Targets (issue 5): p50 <= 10 ms, p99 <= 30 ms, >= 100 plans/s with four clients, <= 5 ms per
setpoint.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import threading
import time

import httpx
import numpy as np

from br2lab.service.process import ServiceProcess

TOKEN = "bench-token"


def waypoint_sets(url: str, n: int, rng: np.random.Generator) -> list[list[list[float]]]:
    """n sets of five waypoints: lattice tips of both halves at 0 g, jittered by up to 5 mm."""
    ws = httpx.get(url + "/workspace", params={"load_g": 0}, timeout=30).json()
    tips = np.concatenate([np.asarray(ws["rot1"]).reshape(-1, 3),
                           np.asarray(ws["rot2"]).reshape(-1, 3)])
    picks = tips[rng.integers(0, len(tips), size=(n, 5))]
    picks += rng.uniform(-0.005, 0.005, size=picks.shape)
    return picks.round(5).tolist()


def time_plans(url: str, bodies: list[dict], clients: int) -> tuple[list[float], float]:
    latencies: list[float] = []
    lock = threading.Lock()
    chunks = [bodies[i::clients] for i in range(clients)]

    def work(chunk):
        with httpx.Client(base_url=url, timeout=30) as http:
            for body in chunk:
                t0 = time.perf_counter()
                reply = http.post("/plan", json=body)
                dt = time.perf_counter() - t0
                reply.raise_for_status()
                with lock:
                    latencies.append(dt)

    threads = [threading.Thread(target=work, args=(c,)) for c in chunks]
    t0 = time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return latencies, time.perf_counter() - t0


def run_overhead(url: str, method: str) -> tuple[float, int]:
    """Seconds per setpoint of a four-waypoint run with settle_s = 0 (store, bridge, digitizer)."""
    from br2lab.service.schemas import PAPER_WAYPOINTS

    auth = {"Authorization": f"Bearer {TOKEN}"}
    reply = httpx.post(url + "/runs", json={"waypoints": PAPER_WAYPOINTS, "method": method,
                                            "settle_s": 0.0}, headers=auth, timeout=30)
    reply.raise_for_status()
    run_id = reply.json()["id"]
    while (run := httpx.get(f"{url}/runs/{run_id}").json())["state"] not in (
            "done", "failed", "interrupted"):
        time.sleep(0.05)
    if run["state"] != "done":
        raise SystemExit(f"run {run_id} {run['state']}: {run['reason']}")
    return (run["ended_at"] - run["started_at"]) / run["n_setpoints"], run["n_setpoints"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--plans", type=int, default=300)
    parser.add_argument("--clients", type=int, default=4)
    parser.add_argument("--method", default="policy", choices=["policy", "exact"])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as data_dir, \
            ServiceProcess(data_dir, token=TOKEN) as server:
        url = server.url
        rng = np.random.default_rng(args.seed)
        bodies = [{"waypoints": w, "load_g": 0, "method": args.method}
                  for w in waypoint_sets(url, args.plans + 20, rng)]
        time_plans(url, bodies[:20], 1)                          # warm up
        sequential, _ = time_plans(url, bodies[20:], 1)
        _, wall = time_plans(url, bodies[20:], args.clients)
        run_overhead(url, args.method)                           # warm up
        overhead, n_setpoints = run_overhead(url, args.method)
    ms = np.asarray(sequential) * 1000.0
    result = {
        "method": args.method, "plans": args.plans, "waypoints_per_plan": 5,
        "plan_p50_ms": round(float(np.percentile(ms, 50)), 2),
        "plan_p99_ms": round(float(np.percentile(ms, 99)), 2),
        "plans_per_second": round(args.plans / wall, 1), "clients": args.clients,
        "run_overhead_ms_per_setpoint": round(overhead * 1000.0, 2),
        "run_setpoints": n_setpoints,
    }
    print(f"POST /plan, five waypoints, {args.method}: p50 {result['plan_p50_ms']} ms, "
          f"p99 {result['plan_p99_ms']} ms (targets 10 / 30 ms)")
    print(f"{args.clients} concurrent clients: {result['plans_per_second']} plans/s (target 100)")
    print(f"four-waypoint run, settle 0 s, {n_setpoints} setpoints: "
          f"{result['run_overhead_ms_per_setpoint']} ms per setpoint (target 5 ms)")
    if args.json:
        print(json.dumps(result))


if __name__ == "__main__":
    main()
