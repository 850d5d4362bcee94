"""Rod-model benchmark: the batched solver against the per-point reference, on the BR²'s whole
lattice and on the two-segment arm.

    python bench/rod.py [--sample 40] [--repeat 3] [--two-segment-points 2000]
                        [--two-segment-sample 6] [--elastica] [--quick] [--json]

In one run: times the BR²'s full lattice (five loads, both halves, no cache) with the batched
solver, times the independent per-point scipy reference (``tests/rod_reference.py``) on a
seeded sample of lattice points, and prints the speed ratio per point and the largest tip
difference; then the same for ``arms/br2-two-segment.toml`` (no lattice: a seeded sample of
feasible pressures, cold, at loads 0-20 g). With ``--elastica`` it also relaxes two or three
points of each arm with PyElastica (``pip install pyelastica``). With ``--json`` the last line
is one JSON object of the figures. ``--quick`` (what CI runs) times the lattice once, solves
3 BR² reference points, and 200 two-segment points with 1 reference point.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from br2lab.physics.arm import load_arm  # noqa: E402
from br2lab.physics.model import RodModel  # noqa: E402
from br2lab.physics.workspace import Lattice, compute_workspace, sample_pressures  # noqa: E402
from br2lab.units import PAPER_LOADS_G  # noqa: E402
from tests.rod_reference import reference_tip  # noqa: E402


def time_lattice(model: RodModel, lattice: Lattice, repeat: int) -> tuple[float, dict]:
    """Best of ``repeat`` wall times to solve every lattice point of both halves at five loads."""
    best = np.inf
    for _ in range(repeat):
        start = time.perf_counter()
        workspaces = {load: compute_workspace(model, load, lattice) for load in PAPER_LOADS_G}
        best = min(best, time.perf_counter() - start)
    return best, workspaces


def elastica_tip(arm, kpa, load_g, n_elem=40, final_time=6.0):
    """Tip by damped dynamic relaxation in PyElastica: one rod with each segment's rest strain
    on its elements (``rest_kappa`` = u*, per element in the segment's share of the length)."""
    import elastica as ea

    class Rig(ea.BaseSystemCollection, ea.Constraints, ea.Forcing, ea.Damping):
        pass

    leaves = arm.leaves
    first = arm.segments[0].name
    lengths = np.array([leaves[f"{s.name}.length_m"] for s in arm.segments])
    radius = 0.015
    area = np.pi * radius**2
    inertia = np.pi * radius**4 / 4
    youngs = leaves[f"{first}.bend_stiffness_nm2"] / inertia
    shear = leaves[f"{first}.twist_stiffness_nm2"] / (2 * inertia)
    sim = Rig()
    rod = ea.CosseratRod.straight_rod(
        n_elem, np.zeros(3), np.array([0.0, 0.0, -1.0]), np.array([0.0, -1.0, 0.0]),
        float(lengths.sum()), radius, leaves[f"{first}.mass_per_length_kg_m"] / area,
        youngs_modulus=youngs, shear_modulus=shear)
    # rest_kappa lives on the n_elem - 1 inner nodes: each takes the segment it lies in
    inner = (np.arange(1, n_elem) / n_elem) * lengths.sum()
    which = np.searchsorted(np.cumsum(lengths), inner)
    pressures = dict(zip(arm.channel_names, kpa))
    for k, segment in enumerate(arm.segments):
        curvature, twist = 0.0, 0.0
        for name in segment.channels:
            c = arm.channels[arm.index(name)]
            e = pressures[name]
            strain = leaves[f"{name}.strain_at_ref"] * (e / leaves[f"{name}.ref_kpa"]) ** \
                leaves[f"{name}.exponent"]
            if c.kind == "bending":
                curvature += strain * math.cos(math.radians(c.direction_deg))
            elif c.kind == "twisting":
                twist += c.handedness * strain
        rod.rest_kappa[0, which == k] = curvature
        rod.rest_kappa[2, which == k] = twist
    sim.append(rod)
    sim.constrain(rod).using(ea.OneEndFixedBC, constrained_position_idx=(0,),
                             constrained_director_idx=(0,))
    gravity = leaves["gravity_m_s2"]
    sim.add_forcing_to(rod).using(ea.GravityForces, acc_gravity=np.array([0.0, 0.0, -gravity]))
    sim.add_forcing_to(rod).using(
        ea.EndpointForces, np.zeros(3), np.array([0.0, 0.0, -load_g * 1e-3 * gravity]),
        ramp_up_time=1.0)
    dt = 2e-5
    sim.dampen(rod).using(ea.AnalyticalLinearDamper, uniform_damping_constant=10.0, time_step=dt)
    sim.finalize()
    ea.integrate(ea.PositionVerlet(), sim, final_time, int(final_time / dt), progress_bar=False)
    return rod.position_collection[:, -1].copy()


def elastica_figures(arm, model, points, label) -> dict:
    """PyElastica against the batched solver at a few points of one arm."""
    diffs, seconds = [], []
    for kpa, load in points:
        start = time.perf_counter()
        tip = elastica_tip(arm, kpa, load)
        seconds.append(time.perf_counter() - start)
        diffs.append(float(np.linalg.norm(tip - model.tip_positions(np.array(kpa), load)[0])
                           * 1e3))
        print(f"pyelastica {label} {np.round(kpa, 1).tolist()} kPa, load {load:g} g: "
              f"{seconds[-1]:.1f} s, tip difference {diffs[-1]:.2f} mm")
    return {"seconds_per_point": round(float(np.mean(seconds)), 1),
            "max_difference_mm": round(max(diffs), 2)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sample", type=int, default=40, help="BR² reference points to solve")
    parser.add_argument("--repeat", type=int, default=3, help="lattice timings, best taken")
    parser.add_argument("--two-segment-points", type=int, default=2000,
                        help="two-segment points solved in one batch, cold")
    parser.add_argument("--two-segment-sample", type=int, default=6,
                        help="two-segment reference points to solve (seconds each)")
    parser.add_argument("--elastica", action="store_true", help="PyElastica cross-check")
    parser.add_argument("--quick", action="store_true", help="one lattice timing, few points")
    parser.add_argument("--json", action="store_true", help="last line: one JSON object")
    args = parser.parse_args()
    if args.quick:
        args.sample, args.repeat = 3, 1
        args.two_segment_points, args.two_segment_sample = 200, 1

    br2 = load_arm("br2")
    model, lattice = RodModel(br2), Lattice.from_arm(br2)
    lattice_s, workspaces = time_lattice(model, lattice, args.repeat)
    n_points = lattice.n_sheets * lattice.size * len(PAPER_LOADS_G)
    print(f"batched solver: {n_points} equilibria (5 loads x 2 halves x {lattice.size}) "
          f"in {lattice_s:.3f} s = {lattice_s / n_points * 1e6:.1f} us/point")

    rng = np.random.default_rng(0)
    flat = rng.integers(0, lattice.n_sheets * lattice.size, args.sample)
    loads = rng.choice(PAPER_LOADS_G, args.sample)
    kpa = lattice.pressures(*lattice.unflat(flat))
    start = time.perf_counter()
    reference = np.array([reference_tip(br2, p, ld) for p, ld in zip(kpa, loads)])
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

    two = load_arm("br2-two-segment")
    two_model = RodModel(two)
    rng = np.random.default_rng(1)
    sample = sample_pressures(two, args.two_segment_points, seed=1)
    two_loads = rng.uniform(0.0, 20.0, len(sample))
    start = time.perf_counter()
    two_tips = two_model.tip_positions(sample, two_loads)
    two_s = (time.perf_counter() - start) / len(sample)
    pick = rng.choice(len(sample), args.two_segment_sample, replace=False)
    start = time.perf_counter()
    two_reference = np.array([reference_tip(two, sample[i], two_loads[i]) for i in pick])
    two_reference_s = (time.perf_counter() - start) / len(pick)
    two_diff_mm = float(np.linalg.norm(two_tips[pick] - two_reference, axis=-1).max() * 1e3)
    print(f"two-segment arm: {len(sample)} feasible points (Sobol, loads 0-20 g) cold in one "
          f"batch, {two_s * 1e3:.2f} ms/point; reference {two_reference_s:.1f} s/point on "
          f"{len(pick)}; largest tip difference {two_diff_mm * 1e3:.1f} um (target 500 um)")
    figures.update(two_segment_points=len(sample),
                   two_segment_ms_per_point=round(two_s * 1e3, 3),
                   two_segment_reference_s_per_point=round(two_reference_s, 2),
                   two_segment_max_tip_difference_mm=round(two_diff_mm, 6))

    if args.elastica:
        points = [((100.0, 60.0, 0.0), 0.0),
                  ((lattice.axes[0].max_kpa, lattice.axes[1].max_kpa, 0.0), 12.0),
                  ((60.0, 150.0, 0.0), 6.0)]
        found = elastica_figures(br2, model, points, "br2")
        figures.update(elastica_seconds_per_point=found["seconds_per_point"],
                       elastica_max_difference_mm=found["max_difference_mm"])
        points = [((100.0, 60.0, 0.0, 80.0, 0.0, 0.0), 0.0),
                  ((120.0, 0.0, 0.0, 100.0, 90.0, 0.0), 6.0)]
        found = elastica_figures(two, two_model, points, "two-segment")
        figures.update(two_segment_elastica_seconds_per_point=found["seconds_per_point"],
                       two_segment_elastica_max_difference_mm=found["max_difference_mm"])

    if args.json:
        print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
