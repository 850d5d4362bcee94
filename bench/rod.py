"""Rod-model benchmark: the batched solver on the whole lattice against the per-point reference.

    python bench/rod.py [--sample 40] [--repeat 3] [--elastica] [--quick] [--json]

In one run: times the full lattice (five loads, both halves, no cache) with the batched solver,
times the independent per-point scipy reference (``tests/rod_reference.py``) on a seeded sample of
lattice points, and prints the speed ratio per point and the largest tip difference. With
``--elastica`` it also relaxes two or three points with PyElastica (``pip install pyelastica``).
With ``--json`` the last line is one JSON object of the figures. ``--quick`` (what CI runs) times
the lattice once and solves 3 reference points.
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

from br2lab.physics.model import BR2Model  # noqa: E402
from br2lab.physics.workspace import Lattice, compute_workspace  # noqa: E402
from br2lab.units import PAPER_LOADS_G  # noqa: E402
from tests.rod_reference import reference_tip  # noqa: E402


def time_lattice(model: BR2Model, lattice: Lattice, repeat: int) -> tuple[float, dict]:
    """Best of ``repeat`` wall times to solve every lattice point of both halves at five loads."""
    best = np.inf
    for _ in range(repeat):
        start = time.perf_counter()
        workspaces = {load: compute_workspace(model, load, lattice) for load in PAPER_LOADS_G}
        best = min(best, time.perf_counter() - start)
    return best, workspaces


def elastica_tip(params, bend_kpa, rot1_kpa, load_g, n_elem=40, final_time=6.0):
    """Tip by damped dynamic relaxation in PyElastica with rest_kappa = u*."""
    import elastica as ea

    class Arm(ea.BaseSystemCollection, ea.Constraints, ea.Forcing, ea.Damping):
        pass

    radius = 0.015
    area = np.pi * radius**2
    inertia = np.pi * radius**4 / 4
    youngs = params.bend_stiffness_nm2 / inertia
    shear = params.twist_stiffness_nm2 / (2 * inertia)
    sim = Arm()
    rod = ea.CosseratRod.straight_rod(
        n_elem, np.zeros(3), np.array([0.0, 0.0, -1.0]), np.array([0.0, -1.0, 0.0]),
        params.length_m, radius, params.mass_per_length_kg_m / area,
        youngs_modulus=youngs, shear_modulus=shear)
    rod.rest_kappa[0, :] = params.rest_curvature(bend_kpa)
    rod.rest_kappa[2, :] = params.rest_twist(rot1_kpa)
    sim.append(rod)
    sim.constrain(rod).using(ea.OneEndFixedBC, constrained_position_idx=(0,),
                             constrained_director_idx=(0,))
    sim.add_forcing_to(rod).using(ea.GravityForces,
                                  acc_gravity=np.array([0.0, 0.0, -params.gravity_m_s2]))
    sim.add_forcing_to(rod).using(
        ea.EndpointForces, np.zeros(3),
        np.array([0.0, 0.0, -load_g * 1e-3 * params.gravity_m_s2]), ramp_up_time=1.0)
    dt = 2e-5
    sim.dampen(rod).using(ea.AnalyticalLinearDamper, uniform_damping_constant=10.0, time_step=dt)
    sim.finalize()
    ea.integrate(ea.PositionVerlet(), sim, final_time, int(final_time / dt), progress_bar=False)
    return rod.position_collection[:, -1].copy()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sample", type=int, default=40, help="reference points to solve")
    parser.add_argument("--repeat", type=int, default=3, help="lattice timings, best taken")
    parser.add_argument("--elastica", action="store_true", help="PyElastica cross-check")
    parser.add_argument("--quick", action="store_true", help="one lattice timing, 3 points")
    parser.add_argument("--json", action="store_true", help="last line: one JSON object")
    args = parser.parse_args()
    if args.quick:
        args.sample, args.repeat = 3, 1

    model, lattice = BR2Model(), Lattice()
    lattice_s, workspaces = time_lattice(model, lattice, args.repeat)
    n_points = 2 * lattice.size * len(PAPER_LOADS_G)
    print(f"batched solver: {n_points} equilibria (5 loads x 2 halves x {lattice.size}) "
          f"in {lattice_s:.3f} s = {lattice_s / n_points * 1e6:.1f} us/point")

    rng = np.random.default_rng(0)
    flat = rng.integers(0, 2 * lattice.size, args.sample)
    loads = rng.choice(PAPER_LOADS_G, args.sample)
    bend, rot1, rot2 = lattice.pressures(*lattice.unflat(flat))
    start = time.perf_counter()
    reference = np.array([reference_tip(model.params, b, r1, r2, ld)
                          for b, r1, r2, ld in zip(bend, rot1, rot2, loads)])
    reference_s = (time.perf_counter() - start) / args.sample
    ours = np.array([workspaces[ld].points[f] for f, ld in zip(flat, loads)])
    max_diff_mm = float(np.linalg.norm(ours - reference, axis=-1).max() * 1e3)  # tip to tip
    batched_s = lattice_s / n_points
    print(f"scipy reference (solve_ivp DOP853 + root): {args.sample} points, "
          f"{reference_s * 1e3:.1f} ms/point")
    print(f"speed-up per point: {reference_s / batched_s:.0f}x; "
          f"largest tip difference {max_diff_mm * 1e3:.3f} um")

    figures = {"quick": args.quick, "lattice_seconds": round(lattice_s, 4),
               "lattice_points": n_points,
               "batched_us_per_point": round(batched_s * 1e6, 2),
               "reference_ms_per_point": round(reference_s * 1e3, 2),
               "speedup_per_point": round(reference_s / batched_s, 1),
               "max_tip_difference_mm": round(max_diff_mm, 6)}

    if args.elastica:
        points = [(100.0, 60.0, 0.0), (lattice.bend_max_kpa, lattice.rot_max_kpa, 12.0),
                  (60.0, 150.0, 6.0)]
        diffs, seconds = [], []
        for b, r, ld in points:
            start = time.perf_counter()
            tip = elastica_tip(model.params, b, r, ld)
            seconds.append(time.perf_counter() - start)
            diffs.append(float(np.linalg.norm(tip - model.tip_positions(b, r, 0.0, ld)[0]) * 1e3))
            print(f"pyelastica bend {b:.1f} rot1 {r:.1f} kPa load {ld:g} g: "
                  f"{seconds[-1]:.1f} s, tip difference {diffs[-1]:.2f} mm")
        figures.update(elastica_seconds_per_point=round(float(np.mean(seconds)), 1),
                       elastica_max_difference_mm=round(max(diffs), 2))

    if args.json:
        print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
