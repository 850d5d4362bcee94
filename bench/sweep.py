"""What a sweep pays for Ray: import, start-up of embedded Ray, a first task's round trip, the
resident memory of Ray's processes, and the overhead per trivial task.

    python bench/sweep.py [--tasks 20] [--quick] [--json]

Embedded Ray as ``br2lab sweep`` starts it (``runner.connect(None)``: this machine's cores).
Memory is the sum of the resident set of every process Ray started under this one (its GCS,
raylet, agents and workers), read from /proc. With ``--json`` the last line is one JSON object;
``--quick`` (what CI runs) times 4 tasks.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def identity(x: int) -> dict:
    return {"x": x}


def _descendants(pid: int) -> list[int]:
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(entry.name))
    out, todo = [], [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            out.append(child)
            todo.append(child)
    return out


def _rss_mb(pids: list[int]) -> float:
    total = 0
    for pid in pids:
        try:
            for line in Path(f"/proc/{pid}/status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    total += int(line.split()[1])
        except OSError:
            continue
    return total / 1024


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", type=int, default=20)
    parser.add_argument("--quick", action="store_true", help="4 tasks")
    parser.add_argument("--json", action="store_true", help="last line: one JSON object")
    args = parser.parse_args()
    if args.quick:
        args.tasks = 4

    from br2lab.learning.runner import connect, run_tasks

    load = Path("/proc/loadavg").read_text().split()[0]
    start = time.perf_counter()
    import ray

    imported = time.perf_counter()
    connect(None)
    started = time.perf_counter()
    run_tasks(identity, [{"first": 0}], progress=False)
    first = time.perf_counter()
    run_tasks(identity, list(range(args.tasks)), progress=False)
    many = time.perf_counter()
    pids = _descendants(os.getpid())
    figures = {"quick": args.quick, "tasks": args.tasks,
               "import_seconds": round(imported - start, 2),
               "init_seconds": round(started - imported, 2),
               "first_task_seconds": round(first - started, 2),
               "per_task_ms": round(1000 * (many - first) / args.tasks, 1),
               "ray_processes": len(pids), "ray_rss_mb": round(_rss_mb(pids)),
               "driver_rss_mb": round(_rss_mb([os.getpid()])),
               "cpus": os.cpu_count(), "loadavg_1min": load, "ray": ray.__version__}
    ray.shutdown()
    for key, value in figures.items():
        print(f"{key:>20}: {value}")
    if args.json:
        print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
