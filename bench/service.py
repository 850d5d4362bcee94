"""Service benchmark: ``POST /plan`` latency and throughput on a warm server against what its
planning workers compute, and the executor's overhead per setpoint on the simulated rig with
zero settle time.

    python bench/service.py [--plans 300] [--clients 4] [--method policy] [--quick] [--json]

Runs ``br2lab serve`` (simulated rig, default policy) on a free loopback port in a child
process, as a lab deploys it, and in the same run plans the same waypoints in this process on
the planner a worker builds (``planning.make_planner``), one after another on one core: what
a worker computes, before and after the HTTP phases (the machine is shared; their mean is the
figure). The service's ``workers`` compute ``workers`` times that at most (on that many cores);
``service_to_workers_ratio`` is the share of it the service delivers to ``--clients``
concurrent clients (each on a connection of its own, kept alive). Every plan over HTTP is
checked to be the in-process plan, number for number (``plans_identical``). Where the CPU goes
under the concurrent clients is in ``cpu_ms_per_plan`` (from /proc): the service's interpreter
(less its background while idle: the simulated bridge's loop), its workers, the clients; and
``plan_share_of_cpu``, the in-process plan's CPU over all of it: the share a CPU-bound machine
would deliver, robust where the wall-clock ratio is not (a machine shared with other jobs).

With ``--json`` the last line is one JSON object with ``plan_p50_ms``, ``plan_p99_ms``,
``plans_per_second``, ``inprocess_plan_p50_ms``, ``inprocess_plans_per_second``,
``service_to_workers_ratio``, ``run_overhead_ms_per_setpoint`` and the rest. ``--quick`` (a
few seconds, as CI runs it) plans 40 times. Targets (issues 5 and 19): p50 <= 10 ms, p99 <= 30
ms, >= 100 plans/s with four clients, the service at least half of its workers' throughput,
<= 5 ms per setpoint.
"""

from __future__ import annotations

import argparse
import http.client
import json
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from br2lab.service.process import ServiceProcess  # noqa: E402

TOKEN = "bench-token"


class Http:
    """One kept-alive connection (``http.client``: a light client, so the figure is the
    service's, not the client's)."""

    def __init__(self, port: int):
        self.conn = http.client.HTTPConnection("127.0.0.1", port, timeout=60)

    def request(self, method: str, path: str, body: dict | None = None,
                token: bool = False) -> tuple[int, bytes]:
        headers = {"Content-Type": "application/json"}
        if token:
            headers["Authorization"] = f"Bearer {TOKEN}"
        self.conn.request(method, path, body=None if body is None else json.dumps(body),
                          headers=headers)
        reply = self.conn.getresponse()
        return reply.status, reply.read()

    def json(self, method: str, path: str, body: dict | None = None, token: bool = False):
        status, data = self.request(method, path, body, token)
        if status >= 300:
            raise SystemExit(f"{method} {path}: {status} {data[:300]!r}")
        return json.loads(data)

    def close(self) -> None:
        self.conn.close()


def waypoint_sets(http: Http, n: int, rng: np.random.Generator) -> list[list[list[float]]]:
    """n sets of five waypoints: lattice tips of both halves at 0 g, jittered by up to 5 mm."""
    ws = http.json("GET", "/workspace?load_g=0")
    tips = np.concatenate([np.asarray(ws["rot1"]).reshape(-1, 3),
                           np.asarray(ws["rot2"]).reshape(-1, 3)])
    picks = tips[rng.integers(0, len(tips), size=(n, 5))]
    picks += rng.uniform(-0.005, 0.005, size=picks.shape)
    return picks.round(5).tolist()


def time_plans(port: int, bodies: list[dict], clients: int) -> tuple[list[float], float, list]:
    """(latencies, wall seconds, replies in the order of ``bodies``) of ``clients`` clients
    posting ``bodies`` between them, back to back."""
    latencies: list[float] = []
    replies: list = [None] * len(bodies)
    lock = threading.Lock()
    failures: list[str] = []

    def work(first: int):
        http = Http(port)
        try:
            for i in range(first, len(bodies), clients):
                t0 = time.perf_counter()
                status, data = http.request("POST", "/plan", bodies[i])
                dt = time.perf_counter() - t0
                if status != 200:
                    failures.append(f"{status} {data[:200]!r}")
                    return
                replies[i] = data
                with lock:
                    latencies.append(dt)
        finally:
            http.close()

    threads = [threading.Thread(target=work, args=(c,)) for c in range(clients)]
    t0 = time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    wall = time.perf_counter() - t0
    if failures:
        raise SystemExit(f"POST /plan failed: {failures[0]}")
    return latencies, wall, replies


def time_in_process(planner, bodies: list[dict]) -> tuple[list[float], float, list[dict]]:
    """(latencies, CPU seconds, plans as JSON-ready dicts): the worker's planner, here."""
    latencies, plans = [], []
    cpu0 = time.thread_time()
    for body in bodies:
        t0 = time.perf_counter()
        plan = planner.plan(body["waypoints"], body["load_g"], method=body["method"])
        latencies.append(time.perf_counter() - t0)
        plans.append(plan)
    cpu = time.thread_time() - cpu0
    return latencies, cpu, [json.loads(json.dumps(p.to_dict())) for p in plans]


def run_overhead(port: int, method: str) -> tuple[float, int]:
    """Seconds per setpoint of a four-waypoint run with settle_s = 0 (store, bridge, digitizer)."""
    from br2lab.service.schemas import PAPER_WAYPOINTS

    http = Http(port)
    try:
        run = http.json("POST", "/runs", {"waypoints": PAPER_WAYPOINTS, "load_g": 0,
                                          "method": method, "settle_s": 0.0}, token=True)
        run_id = run["id"]
        while (run := http.json("GET", f"/runs/{run_id}"))["state"] not in (
                "done", "failed", "interrupted"):
            time.sleep(0.05)
    finally:
        http.close()
    if run["state"] != "done":
        raise SystemExit(f"run {run_id} {run['state']}: {run['reason']}")
    return (run["ended_at"] - run["started_at"]) / run["n_setpoints"], run["n_setpoints"]


def cpu_seconds(pid: int) -> float:
    """CPU seconds (user + system) a process has used, from /proc."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def children(pid: int) -> list[int]:
    """The pids of a process's children (the service's planning workers)."""
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                if int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1]) == pid:
                    out.append(int(entry.name))
            except (OSError, IndexError, ValueError):
                continue
    return out


def _ms(seconds: list[float], q: float) -> float:
    return round(float(np.percentile(np.asarray(seconds) * 1000.0, q)), 2)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--plans", type=int, default=300)
    parser.add_argument("--clients", type=int, default=4)
    parser.add_argument("--method", default="policy", choices=["policy", "exact"])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--quick", action="store_true", help="40 plans, one run (seconds)")
    parser.add_argument("--json", action="store_true", help="last line: one JSON object")
    args = parser.parse_args()
    plans = 40 if args.quick else args.plans
    warm = 5 if args.quick else 20

    from br2lab.service.planning import make_planner
    from br2lab.service.settings import Limits

    workers = Limits().planning                 # what ``br2lab serve`` starts
    load_before = os.getloadavg()[0]
    planner = make_planner(None, None, False)   # a worker's planner, in this process
    with tempfile.TemporaryDirectory() as data_dir, \
            ServiceProcess(data_dir, token=TOKEN) as server:
        http = Http(server.port)
        rng = np.random.default_rng(args.seed)
        bodies = [{"waypoints": w, "load_g": 0, "method": args.method}
                  for w in waypoint_sets(http, plans + warm, rng)]
        http.close()
        time_in_process(planner, bodies[:warm])                  # warm up
        time_plans(server.port, bodies[:warm], 1)
        local_before, cpu_before, local_plans = time_in_process(planner, bodies[warm:])
        sequential, _, replies = time_plans(server.port, bodies[warm:], 1)
        service, pool = server.proc.pid, children(server.proc.pid)
        idle0 = cpu_seconds(service), time.perf_counter()
        time.sleep(2.0)              # the service's own background (the simulated bridge)
        idle1 = cpu_seconds(service), time.perf_counter()
        background = (idle1[0] - idle0[0]) / (idle1[1] - idle0[1])
        cpu0 = [cpu_seconds(service), sum(map(cpu_seconds, pool)), time.process_time()]
        _, wall, concurrent_replies = time_plans(server.port, bodies[warm:], args.clients)
        cpu1 = [cpu_seconds(service) - background * wall, sum(map(cpu_seconds, pool)),
                time.process_time()]
        local_after, cpu_after, _ = time_in_process(planner, bodies[warm:])
        if not args.quick:
            run_overhead(server.port, args.method)               # warm up
        overhead, n_setpoints = run_overhead(server.port, args.method)
    identical = all(json.loads(r) == p for r, p in zip(replies, local_plans)) and \
        all(json.loads(r) == p for r, p in zip(concurrent_replies, local_plans))
    local = local_before + local_after
    per_core = 2 * plans / sum(local)            # plans a second, one core, one after another
    workers_rate = min(workers, os.cpu_count() or 1) * per_core
    result = {
        "method": args.method, "plans": plans, "waypoints_per_plan": 5, "quick": args.quick,
        "plan_p50_ms": _ms(sequential, 50), "plan_p99_ms": _ms(sequential, 99),
        "plans_per_second": round(plans / wall, 1), "clients": args.clients,
        "inprocess_plan_p50_ms": _ms(local, 50),
        "inprocess_plan_cpu_ms": round(1000 * (cpu_before + cpu_after) / (2 * plans), 2),
        "inprocess_plans_per_second": round(per_core, 1),
        "inprocess_plans_per_second_before_after": [round(plans / sum(local_before), 1),
                                                    round(plans / sum(local_after), 1)],
        "workers": workers, "workers_plans_per_second": round(workers_rate, 1),
        "service_to_workers_ratio": round(plans / wall / workers_rate, 3),
        "plans_identical": identical,
        "cpu_ms_per_plan": {k: round(1000 * (b - a) / plans, 2) for k, a, b in zip(
            ("service", "workers", "clients"), cpu0, cpu1)},
        "service_background_cpu_percent": round(100 * background, 1),
        "plan_share_of_cpu": round((cpu_before + cpu_after) / (2 * plans) / max(
            1e-9, sum(b - a for a, b in zip(cpu0, cpu1)) / plans), 3),
        "run_overhead_ms_per_setpoint": round(overhead * 1000.0, 2),
        "run_setpoints": n_setpoints, "cpus": os.cpu_count(),
        "load_average_1min": [round(load_before, 2), round(os.getloadavg()[0], 2)],
    }
    print(f"POST /plan, five waypoints, {args.method}: p50 {result['plan_p50_ms']} ms, "
          f"p99 {result['plan_p99_ms']} ms (targets 10 / 30 ms); in this process "
          f"{result['inprocess_plan_p50_ms']} ms ({result['inprocess_plans_per_second']} plans/s"
          f" on one core)")
    print(f"{args.clients} concurrent clients: {result['plans_per_second']} plans/s (target "
          f"100), {100 * result['service_to_workers_ratio']:.0f} % of the "
          f"{result['workers_plans_per_second']} plans/s its {workers} workers compute "
          f"(target 50 %); plans identical to the in-process ones: {identical}")
    cpu = result["cpu_ms_per_plan"]
    print(f"CPU a plan under {args.clients} clients: the service's interpreter {cpu['service']}"
          f" ms, its workers {cpu['workers']} ms (in this process "
          f"{result['inprocess_plan_cpu_ms']} ms), the clients {cpu['clients']} ms")
    print(f"four-waypoint run, settle 0 s, {n_setpoints} setpoints: "
          f"{result['run_overhead_ms_per_setpoint']} ms per setpoint (target 5 ms)")
    if args.json:
        print(json.dumps(result))
    return 0 if identical else 1


if __name__ == "__main__":
    sys.exit(main())
