"""The paper's Table II protocol: its four waypoints planned and run at 0, 6, 9 and 12 g, the
measured errors printed beside the paper's (its numbers ship with br2lab: ``br2lab.paper``).

    python examples/table2.py                     # on the simulated rig, started here
    python examples/table2.py --rig my-arm.toml   # a simulated arm of your own ([arm] table)
    python examples/table2.py --url http://127.0.0.1:8000 --token TOKEN   # on a running service
    python examples/table2.py --model my-arm --feedback   # on a fitted model, loop closed

On the simulated rig the arm carries the load each run is planned for; against a running
service the script asks the operator to hang each load on the tip before its run. The waypoints
are the nominal model's tips at the paper's 0 g pressures.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import tempfile
from pathlib import Path

import numpy as np

from br2lab import paper
from br2lab.client import Client, describe
from br2lab.service.process import ServiceProcess
from br2lab.service.schemas import PAPER_WAYPOINTS

LOADS_G = (0, 6, 9, 12)


def run_load(lab: Client, load_g: float, args) -> tuple[int, dict]:
    """One run of the four waypoints at ``load_g``, one line per step as it goes."""
    run_id = lab.run(PAPER_WAYPOINTS, load_g, method=args.method, policy=args.policy,
                     model=args.model, feedback={} if args.feedback else None,
                     settle_s=args.settle, label=f"Table II, {load_g:g} g")

    def progress(kind: str, data: dict) -> None:
        line = describe(kind, data)
        if line is not None and kind != "sample":
            print(f"  {load_g:>2g} g · {line}", flush=True)

    run = lab.wait(run_id, progress=progress)
    if run["state"] != "done":
        raise SystemExit(f"run {run_id} at {load_g:g} g {run['state']}: {run['reason']}")
    return run_id, lab.report(run_id)


def fmt(v, digits=2) -> str:
    return "–" if v is None else f"{v:.{digits}f}"


def mean_sd(values) -> str:
    values = [v for v in values if v is not None]
    if not values:
        return "–"
    sd = f" ± {np.std(values, ddof=1):.2f}" if len(values) > 1 else ""
    return f"{np.mean(values):.2f}{sd}"


def print_table(reports: dict[float, dict]) -> None:
    print("\nTable II: the paper's four waypoints; errors in cm (paper: its simulation and "
          "prototype; ours: predicted by the model, measured on the rig)")
    print(f"{'load':>4} {'wp':>2} | {'paper kPa':>15} {'ours kPa (bend, rot)':>22} | "
          f"{'paper sim':>9} {'predicted':>9} {'measured':>9} {'paper proto':>11} | reachable")
    for load, rep in reports.items():
        ref = paper.table_two(load)
        for i, row in enumerate(rep["waypoints"]):
            rot = row["rot1_kpa"] or row["rot2_kpa"]
            p_kpa = ref["pressures_kpa"][i] if ref else None
            p_text = f"({p_kpa[0]:.2f}, {p_kpa[1]:.2f})" if p_kpa else "–"
            reach = "yes" if row["reachable"] else f"no, {row['nearest_distance_cm']:.2f} cm"
            print(f"{load:>4g} {row['number']:>2} | {p_text:>15} "
                  f"{'(%.2f, %.2f)' % (row['bend_kpa'], rot):>22} "
                  f"| {fmt(ref['simulation_error_cm'][i] if ref else None):>9} "
                  f"{fmt(row['predicted_error_cm']):>9} {fmt(row['measured_error_cm']):>9} "
                  f"{fmt(ref['prototype_error_cm'][i] if ref else None):>11} | {reach}")
    reach = [r for rep in reports.values() for r in rep["waypoints"] if r["reachable"]]
    s = paper.tables()["table_II"]["summary"]
    print(f"reachable waypoints: predicted {mean_sd(r['predicted_error_cm'] for r in reach)} cm, "
          f"measured {mean_sd(r['measured_error_cm'] for r in reach)} cm; paper: simulation "
          f"{s['simulation_reachable_mean_cm']} ± {s['simulation_reachable_std_cm']} cm, "
          f"prototype {s['prototype_reachable_mean_cm']} ± {s['prototype_reachable_std_cm']} cm")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--url", help="a running service (default: start one on the sim rig)")
    parser.add_argument("--token", help="its token")
    parser.add_argument("--rig", help="the rig file of the service started here "
                                      "(default: the simulated rig)")
    parser.add_argument("--method", default="policy", choices=["policy", "exact"])
    parser.add_argument("--policy", help="a shipped policy (default: the service's)")
    parser.add_argument("--model", help="plan on this model (default: the model in use)")
    parser.add_argument("--feedback", action="store_true",
                        help="close the loop on the measured tip at every waypoint")
    parser.add_argument("--settle", type=float, help="seconds after each setpoint "
                                                     "(default: the rig file's)")
    parser.add_argument("--yes", action="store_true", help="don't wait for the operator")
    parser.add_argument("--json", metavar="FILE", help="also write the four reports as JSON")
    args = parser.parse_args()

    with contextlib.ExitStack() as stack:
        if args.url:
            lab = stack.enter_context(Client(args.url, token=args.token))
        else:
            tmp = Path(stack.enter_context(tempfile.TemporaryDirectory()))
            server = stack.enter_context(ServiceProcess(tmp / "data", rig=args.rig,
                                                        token="table2"))
            lab = stack.enter_context(Client(server.url, token="table2"))
        reports, run_ids = {}, []
        for load in LOADS_G:
            if args.url and not args.yes:
                input(f"Hang {load} g on the tip, then press Enter ")
            print(f"Running the four waypoints at {load} g", flush=True)
            run_id, reports[load] = run_load(lab, load, args)
            run_ids.append(run_id)
        print_table(reports)
        print(f"\nthe same side by side: GET /reports?runs={','.join(map(str, run_ids))}")
    if args.json:
        Path(args.json).write_text(json.dumps({str(k): v for k, v in reports.items()}, indent=1))


if __name__ == "__main__":
    main()
