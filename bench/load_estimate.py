"""Load-estimate calibration: is the stated sd honest on arms that are not the model?

    python bench/load_estimate.py [--arms 50] [--noise 0.0003] [--quick] [--json]

Per arm (a seeded random BR² arm, ``br2lab.physics.arms.random_arm``, carrying 0 to 18 g): the
two calibration sessions of ``docs/sim-to-real.md`` (24 points unloaded, 12 with 12 g) and the
load-estimate probes, the tips computed on that arm along the path of pressures (its play) with
the digitizer's noise; a fit of the nominal model to the sessions (5 folds); then the load
estimate with the fitted model and its sd (scatter and the fit's held-out error). The figure is
the share of arms whose |estimate - load| is within 2 sd (target: at least 90 %), beside the same
share for the scatter's sd alone (what the estimate said before issue 22). No rig and no
executor: the sessions are the designed setpoints, so 50 arms take minutes, not an hour.
With ``--json`` the last line is one JSON object of the figures.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

LOADS_G = (0.0, 6.0, 9.0, 12.0, 18.0)
KNOWN_LOAD_G = 12.0


def session(model, setpoints, load_g: float, noise_m: float, rng, run_id: int):
    """A run's records on ``model`` (the true arm): the store's rows, as the executor keeps."""
    from br2lab.control.calibration import FitRun

    channels = model.arm.channel_names
    path = np.array([[sp.kpa[k] for k in channels] for sp in setpoints])
    tips = model.tip_path(path, load_g) + rng.normal(0.0, noise_m, (len(path), 3))
    rows = [{"step": i, "kind": sp.kind, **{f"{k}_kpa": sp.kpa[k] for k in channels}}
            for i, sp in enumerate(setpoints)]
    samples = [{"step": i, "x_m": t[0], "y_m": t[1], "z_m": t[2], "measured_kpa": {}}
               for i, t in enumerate(tips)]
    return FitRun.from_records({"id": run_id, "load_g": load_g}, rows, samples)


def one_arm(seed: int, noise_m: float) -> dict:
    from br2lab.control import calibration, load
    from br2lab.physics.arm import load_arm
    from br2lab.physics.arms import random_arm
    from br2lab.physics.model import RodModel
    from br2lab.physics.modelfile import load_model

    truth = RodModel(random_arm(seed, load_arm("br2")))
    rng = np.random.default_rng(seed)
    load_g = LOADS_G[seed % len(LOADS_G)]
    runs = [session(truth, calibration.design(24, seed=seed), 0.0, noise_m, rng, 1),
            session(truth, calibration.design(12, seed=seed + 1000), KNOWN_LOAD_G, noise_m,
                    rng, 2)]
    fitted = calibration.fit(load_model(), runs, name=f"arm{seed}")
    probes = session(truth, load.design(), load_g, noise_m, rng, 3)
    estimate = load.estimate_load(fitted.model, probes, load.model_error_m(fitted))
    return {"arm": seed, "load_g": load_g, "estimate_g": estimate["load_estimate_g"],
            "sd_g": estimate["load_estimate_sd_g"],
            "scatter_sd_g": estimate["load_estimate_scatter_sd_g"],
            "kfold_rms_m": fitted.fit["kfold_rms_m"]}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--arms", type=int, default=50)
    parser.add_argument("--noise", type=float, default=3e-4, help="digitizer noise per axis (m)")
    parser.add_argument("--quick", action="store_true", help="three arms")
    parser.add_argument("--json", action="store_true", help="last line: one JSON object")
    args = parser.parse_args()
    arms = 3 if args.quick else args.arms
    start = time.perf_counter()
    rows = []
    for seed in range(arms):
        rows.append(one_arm(seed, args.noise))
        r = rows[-1]
        print(f"arm {seed:3d}  {r['load_g']:5.1f} g  estimate {r['estimate_g']:7.3f} ± "
              f"{r['sd_g']:.3f} g  (scatter alone ± {r['scatter_sd_g']:.3f})  "
              f"held out {1000 * r['kfold_rms_m']:.2f} mm", flush=True)
    error = np.abs(np.array([r["estimate_g"] - r["load_g"] for r in rows]))
    sd = np.array([r["sd_g"] for r in rows])
    scatter = np.array([r["scatter_sd_g"] for r in rows])
    figures = {"quick": args.quick, "arms": arms, "noise_m": args.noise,
               "within_2sd": round(float(np.mean(error <= 2 * sd)), 3),
               "within_2sd_scatter_only": round(float(np.mean(error <= 2 * scatter)), 3),
               "abs_error_mean_g": round(float(error.mean()), 3),
               "abs_error_p95_g": round(float(np.percentile(error, 95)), 3),
               "sd_mean_g": round(float(sd.mean()), 3),
               "z_rms": round(float(np.sqrt(np.mean((error / sd) ** 2))), 3),
               "seconds": round(time.perf_counter() - start, 1)}
    width = max(len(k) for k in figures)
    for key, value in figures.items():
        print(f"{key:<{width}}  {value}")
    if args.json:
        print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
