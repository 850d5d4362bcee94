"""Every benchmark runs in CI: ``bench/<name>.py --quick --json`` (the same code as the full run,
on fewer trials and sizes), and the JSON object on its last line has the keys the README's
figures come from, so a benchmark that an API change broke fails here instead of rotting.

Only what is correctness is asserted beyond the keys (plans over HTTP are the in-process ones,
no setpoint lost, every e-stop vented, the rod solver agrees with its reference): the figures of
a quick run on a shared machine say that the benchmark works, not how fast anything is.
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "bench"

pytestmark = pytest.mark.slow

KEYS = {
    "rod": {"quick", "lattice_seconds", "lattice_points", "batched_us_per_point",
            "reference_ms_per_point", "speedup_per_point", "max_tip_difference_mm"},
    "policy": {"quick", "trajectories", "seed", "policies", "exact", "greedy", "paper"},
    "policy_ablation": {"quick", "trajectories", "episodes", "rows"},
    "policy_last_point": {"quick", "trajectories", "policies"},
    "policy_arms": {"quick", "heldout_arms", "success_0g", "success_18g", "steps_over_optimal",
                    "per_arm_success_min", "train_seconds", "exact_steps_over_optimal",
                    "improved_on_arms", "own_arm", "load_average_1min", "targets_met"},
    "rig": {"roundtrip_p50_ms", "roundtrip_p99_ms", "setpoints_per_second", "lost_setpoints",
            "vent_delay_max_s", "vent_trials", "serial_roundtrip_p99_ms",
            "inprocess_roundtrip_p99_ms", "load_average_1min", "targets_met"},
    "service": {"quick", "plan_p50_ms", "plan_p99_ms", "plans_per_second", "clients",
                "inprocess_plan_p50_ms", "inprocess_plans_per_second", "workers",
                "workers_plans_per_second", "service_to_workers_ratio", "plans_identical",
                "cpu_ms_per_plan", "run_overhead_ms_per_setpoint", "load_average_1min"},
    "estop": {"quick", "estop_p99_ms_idle", "estop_p99_ms_loaded", "estop_failures_loaded",
              "estop_p99_ms_exports", "estop_failures_exports", "estop_p99_ms_idle_connections",
              "estop_ok_under_idle_connections", "estop_p99_ms_curve", "estop_failures_curve",
              "plan_replies_loaded", "load_average_1min",
              "targets_met"},
    "estop_second_wave": {"quick", "idle", "backbone", "backbone-heavy", "reports", "hdf5",
                          "models", "models-junk", "fits", "feedback", "policy-runs", "models_kept",
                          "load_average_1min", "targets_met"},
    "sweep": {"quick", "tasks", "import_seconds", "init_seconds", "first_task_seconds",
              "per_task_ms", "ray_rss_mb"},
    "planner": {"quick", "arms", "load_average_1min", "target_s", "targets_met"},
    "faults": {"quick", "runs", "faults_injected", "runs_done", "samples_lost",
               "samples_duplicated", "setpoints_over_limit", "estop_p99_ms", "mean_resume_s",
               "load_average_1min", "targets_met"},
    "sim2real": {"quick", "arms", "waypoints", "nominal_open_loop_mean_cm",
                 "calibrated_open_loop_mean_cm", "closed_loop_mean_mm", "fit_rms_mm",
                 "load_abs_error_mean_g", "load_within_2sd", "fit_seconds"},
    "load_estimate": {"quick", "arms", "within_2sd", "within_2sd_scatter_only",
                      "abs_error_mean_g", "sd_mean_g", "z_rms"},
}
"""What each benchmark's ``--json`` line must hold (at least)."""

ELSEWHERE = {"api_fuzz": "tests/service/test_service_schema.py runs it with --quick"}
NEEDS_RAY = {"sweep", "sim2real"}


def test_every_benchmark_is_run_here_or_elsewhere():
    """A new benchmark is added to KEYS (or ELSEWHERE) and has a --quick mode."""
    names = {p.stem for p in BENCH.glob("*.py")}
    assert names == set(KEYS) | set(ELSEWHERE), names ^ (set(KEYS) | set(ELSEWHERE))
    for name in names:
        text = (BENCH / f"{name}.py").read_text()
        assert '"--quick"' in text and '"--json"' in text, f"bench/{name}.py"


def run_quick(name: str) -> dict:
    """``bench/<name>.py --quick --json``'s last line (a generous ceiling, not a speed check)."""
    if name in NEEDS_RAY and not os.environ.get("BR2LAB_REQUIRE_RAY") and \
            importlib.util.find_spec("ray") is None:
        pytest.skip("the sweep extra (pip install -e '.[sweep]')")
    run = subprocess.run([sys.executable, str(BENCH / f"{name}.py"), "--quick", "--json"],
                         capture_output=True, text=True, cwd=ROOT, timeout=1500)
    assert run.returncode == 0, (run.stdout[-3000:], run.stderr[-3000:])
    return json.loads(run.stdout.strip().splitlines()[-1])


@pytest.mark.timeout(2400)
@pytest.mark.parametrize("name", sorted(KEYS))
def test_quick_benchmark_gives_its_figures(name):
    figures = run_quick(name)
    assert KEYS[name] <= set(figures), KEYS[name] - set(figures)
    if "quick" in KEYS[name]:
        assert figures["quick"] is True
    check = CHECKS.get(name)
    if check is not None:
        check(figures)


def _rod(f):
    assert f["max_tip_difference_mm"] < 0.1, f


def _policy(f):
    improved = f["policies"]["improved"]
    assert {"train_seconds", "eval_seconds", "table_I", "tables_II_III"} <= set(improved)
    assert improved["same_weights"] is None          # stopped early: not compared
    assert set(improved["table_I"]) == set(f["exact"]) and len(f["exact"]) == 5


def _ablation(f):
    assert [r["variant"] for r in f["rows"]] == ["base", "raw_inputs"]
    assert all({"success_rate", "steps_ratio"} <= set(load) for r in f["rows"]
               for load in r["loads"].values())


def _last_point(f):
    assert set(f["policies"]) == {"paper", "improved"}
    for loads in f["policies"].values():
        assert set(loads) == {"0", "18"}
        assert all(0.0 <= v["plan_success_rate"] <= 1.0 for v in loads.values())


def _faults(f):
    assert f["runs"] == f["faults_injected"] == 4 and f["runs_done"] == 4, f
    assert f["samples_lost"] == f["samples_duplicated"] == f["setpoints_over_limit"] == 0, f


def _rig(f):
    assert f["lost_setpoints"] == 0 and f["vent_trials"] == 3, f


def _service(f):
    assert f["plans_identical"] is True and f["plans"] == 40, f
    assert set(f["cpu_ms_per_plan"]) == {"service", "workers", "clients"}


def _estop(f):
    assert f["estop_failures_loaded"] == 0 and f["estop_failures_exports"] == 0, f
    assert f["estop_ok_under_idle_connections"] is True, f
    assert f["plan_replies_loaded"].get("200", 0) > 0, f     # the planners were planning


def _second_wave(f):
    for phase in ("idle", "backbone", "backbone-heavy", "reports", "hdf5", "models",
                  "models-junk", "fits", "feedback", "policy-runs"):
        assert f[phase]["failures"] == [], (phase, f[phase])
    assert f["feedback"]["run_states"] == ["estopped"], f["feedback"]["not_estopped"]
    for phase in ("backbone", "reports", "hdf5", "models", "models-junk", "fits",
                  "policy-runs"):
        assert set(f[phase]["replies"]) - {"error"}, (phase, f[phase])   # answered


def _planner(f):
    assert [a["arm"] for a in f["arms"]] == ["br2-two-segment", "br2"], f
    assert all(a["error_max_mm"] < 1.0 for a in f["arms"]), f   # reachable targets: reached


def _policy_arms(f):
    """Correctness with generous bounds: every held-out arm is in the family, the exact planner
    reaches every target (so it is the optimum's fair comparison), and even a short run of the
    family preset plans most pairs."""
    assert f["accepted_arms"] == f["heldout_arms"], f
    assert f["loads"]["0"]["exact_success_rate"] == 1.0, f
    assert f["success_0g"] > 0.5 and f["steps_over_optimal"] < 2.0, f
    assert len(f["own_arm"]) == 1 and f["own_arm"][0]["own"]["0"]["success_rate"] > 0.5, f


CHECKS = {"rod": _rod, "policy": _policy, "policy_ablation": _ablation, "policy_arms": _policy_arms,
          "policy_last_point": _last_point, "rig": _rig, "service": _service,
          "estop": _estop, "estop_second_wave": _second_wave, "planner": _planner,
          "faults": _faults}
