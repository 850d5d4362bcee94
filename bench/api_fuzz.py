"""Schemathesis over every operation of a real ``br2lab serve``: server errors, undocumented
status codes and every other check it has.

    python bench/api_fuzz.py [--examples 200] [--seed 1] [--checks all] [--quick] [--json]

Starts ``br2lab serve`` on the simulated rig (``ServiceProcess``, its own run store and token)
and runs ``schemathesis run <url>/openapi.json --checks all`` with the token, all four phases
(examples, coverage, fuzzing, stateful), ``--examples`` cases per operation at most. Prints the
cases generated and the failures by check; with ``--json`` the last line is one JSON object
with ``test_cases``, ``server_errors``, ``undocumented_status_codes`` and ``failures``.
Target (issue 9): a few thousand cases, 0 server errors, 0 undocumented status codes.
``--quick`` (what CI runs, ``tests/service/test_service_schema.py``) takes 20 cases per
operation.

``ST202 Schema-valid request rejected`` (``positive_data_acceptance``) counts 422s the schema
cannot foresee: a target farther from the base than the arm reaches, a policy name the service
does not have, a sample in the digitizer's frame on a rig with no registration.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from br2lab.service.process import ServiceProcess  # noqa: E402

TOKEN = "bench-fuzz-token"
SERVER_ERROR, UNDOCUMENTED = "ServerError", "UndefinedStatusCode"


def fuzz(url: str, *, examples: int, seed: int, checks: str, report_dir: Path) -> dict:
    schemathesis = Path(sys.executable).with_name("schemathesis")
    cmd = [str(schemathesis), "run", f"{url}/openapi.json", "--checks", checks,
           "-H", f"Authorization: Bearer {TOKEN}", "-n", str(examples), "--seed", str(seed),
           "--no-color", "--report", "json", "--report-dir", str(report_dir),
           "--request-timeout", "60", "--max-response-time", "60",   # ceilings, not targets
           "--generation-database", "none"]
    run = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ),
                         cwd=report_dir.parent)      # its cache goes there, not here
    reports = sorted(report_dir.glob("*.json"))
    if not reports:
        raise SystemExit(f"schemathesis wrote no report:\n{run.stdout}\n{run.stderr}")
    report = json.loads(reports[-1].read_text())
    failures = {f["code"]: {"type": f["type"], "title": f["title"], "count": f["count"],
                            "operations": f["operations"]} for f in report["failures"]}
    count = {kind: sum(f["count"] for f in report["failures"] if f["type"] == kind)
             for kind in (SERVER_ERROR, UNDOCUMENTED)}
    return {"operations_tested": report["operations"]["tested"],
            "test_cases": report["test_cases"]["generated"],
            "server_errors": count[SERVER_ERROR],
            "undocumented_status_codes": count[UNDOCUMENTED],
            "failures": failures, "errors": len(report["errors"]),
            "phases": {k: v["status"] for k, v in report["phases"].items()},
            "seconds": round(report["running_time"], 1), "output": run.stdout}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--examples", type=int, default=200, help="cases per operation, at most")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--checks", default="all")
    parser.add_argument("--quick", action="store_true", help="20 cases per operation")
    parser.add_argument("--json", action="store_true", help="last line: one JSON object")
    args = parser.parse_args()
    if args.quick:
        args.examples = 20
    load_before = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp, \
            ServiceProcess(Path(tmp) / "data", token=TOKEN) as server:
        result = fuzz(server.url, examples=args.examples, seed=args.seed, checks=args.checks,
                      report_dir=Path(tmp) / "report")
    output = result.pop("output")
    result.update({"quick": args.quick, "examples_per_operation": args.examples, "seed": args.seed,
                   "checks": args.checks,
                   "load_average_1min": [round(load_before, 2), round(os.getloadavg()[0], 2)]})
    print(output.split("=== SUMMARY ===")[-1].strip() if "SUMMARY" in output else output)
    print(f"{result['test_cases']} cases over {result['operations_tested']} operations: "
          f"{result['server_errors']} server errors, {result['undocumented_status_codes']} "
          f"undocumented status codes; failures by check: "
          f"{ {c: f['count'] for c, f in result['failures'].items()} }")
    if args.json:
        print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
