"""An independent solver of the rod of ``docs/model.md``: scipy's adaptive solve_ivp inside
scipy's root finder, for any arm of ``arms/<name>.toml``.

Written from the equations alone, sharing nothing with ``br2lab.physics.model`` but the
parameter record (the arm's leaves, read by their paths): rotation matrices as 9 unknowns (no
director bookkeeping), all three base moments as unknowns (the batched solver's m_z = 0
shortcut is not assumed), its own constitutive laws (power law or tanh per actuator, felt
pressure past the offset, stretch, stiffening), its own segment and end-cap bookkeeping (one
solve_ivp per piece, a cap a piece with no rest strain and no compliance) and its own
continuation in pressure. Slow (a tenth of a second to seconds a point), which is the point: it
is the yardstick.

The extended family is written its own way too: a tilted base is solved in the base mount's
frame with gravity pointing along ``tilt^T (0, 0, -g)`` (the batched solver rotates the base and
keeps gravity vertical), and the digitizer's registration is built by
``scipy.spatial.transform.Rotation`` (extrinsic x, y, z: R = Rz Ry Rx) and applied to the tip.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import root
from scipy.spatial.transform import Rotation

R0 = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def _hat(u):
    return np.array([[0.0, -u[2], u[1]], [u[2], 0.0, -u[0]], [-u[1], u[0], 0.0]])


def _felt(pressure: float, offset: float, gain: float) -> float:
    """What an actuator feels: nothing when vented or below its offset, else gain x the excess."""
    return 0.0 if pressure <= 0.0 else gain * max(pressure - offset, 0.0)


def _law(leaves, name: str, e: float) -> float:
    strain, ref = leaves[f"{name}.strain_at_ref"], leaves[f"{name}.ref_kpa"]
    k = leaves[f"{name}.saturation_per_kpa"]
    if k:
        return strain * math.tanh(k * e) / math.tanh(k * ref)
    return strain * (e / ref) ** leaves[f"{name}.exponent"]


def _pieces(arm, kpa):
    """Per piece of the arm, base first: (length, rest strain, stiffness, stretch, mass per
    length); a segment's bending length, then its end cap if it has one."""
    leaves = arm.leaves
    pressures = dict(zip(arm.channel_names, (float(p) for p in kpa)))
    out = []
    for segment in arm.segments:
        seg = segment.name
        curvature = np.zeros(2)
        twist, stretch, stiffening = 0.0, 1.0, 1.0
        for name in segment.channels:
            channel = arm.channels[arm.index(name)]
            e = _felt(pressures[name], leaves[f"{name}.offset_kpa"], leaves[f"{name}.gain"])
            strain = _law(leaves, name, e)
            if channel.kind == "bending":
                phi = math.radians(channel.direction_deg)
                curvature += strain * np.array([math.cos(phi), math.sin(phi)])
            elif channel.kind == "twisting":
                twist += channel.handedness * strain
            elif channel.kind == "extending":
                stretch += strain
            stretch += leaves[f"{name}.extension_per_kpa"] * e
            stiffening += leaves[f"{name}.stiffening_per_kpa"] * e
        rest = np.array([curvature[0], curvature[1] + leaves[f"{seg}.coupling"] * twist, twist])
        stiffness = np.array([leaves[f"{seg}.bend_stiffness_nm2"],
                              leaves[f"{seg}.bend_stiffness_nm2"],
                              leaves[f"{seg}.twist_stiffness_nm2"]]) * stiffening
        out.append((leaves[f"{seg}.length_m"], rest, stiffness, stretch,
                    leaves[f"{seg}.mass_per_length_kg_m"]))
        cap, cap_mass = leaves[f"{seg}.end_cap_m"], leaves[f"{seg}.end_cap_mass_g"] * 1e-3
        if cap > 0:
            out.append((cap, np.zeros(3), None, 1.0, cap_mass / cap))
        elif cap_mass > 0:
            out.append((0.0, np.zeros(3), None, 1.0, cap_mass))   # a point mass
    return out


def _gravity_in_base_frame(arm) -> np.ndarray:
    tx, ty = arm.leaves["mount.tilt_x_rad"], arm.leaves["mount.tilt_y_rad"]
    rx = np.array([[1, 0, 0], [0, math.cos(tx), -math.sin(tx)], [0, math.sin(tx), math.cos(tx)]])
    ry = np.array([[math.cos(ty), 0, math.sin(ty)], [0, 1, 0], [-math.sin(ty), 0, math.cos(ty)]])
    return (rx @ ry).T @ np.array([0.0, 0.0, -arm.leaves["gravity_m_s2"]])


def _shoot(arm, pieces, scale, load_g, m0, dense=False):
    """Integrate from the base with base moment ``m0``; rest strains scaled by ``scale``.
    Returns the end state and, when ``dense``, the path of positions."""
    g = _gravity_in_base_frame(arm)
    tip_mass = (load_g + arm.leaves["tip.mass_g"]) * 1e-3
    masses = [mu * length if length else mu for length, _, _, _, mu in pieces]
    y = np.concatenate([np.zeros(3), R0.ravel(), m0])
    path = [y[:3]]
    for k, (length, rest, stiffness, stretch, mu) in enumerate(pieces):
        beyond = tip_mass + sum(masses[k + 1:])
        if length == 0.0:
            continue

        def rhs(s, y, length=length, rest=rest * scale, stiffness=stiffness, stretch=stretch,
                mu=mu, beyond=beyond):
            rot = y[3:12].reshape(3, 3)
            m = y[12:15]
            u = rest + (rot.T @ m / stiffness if stiffness is not None else 0.0)
            tangent = stretch * rot[:, 2]
            n = g * (beyond + mu * (length - s))
            return np.concatenate([tangent, (rot @ _hat(u)).ravel(), -np.cross(tangent, n)])

        sol = solve_ivp(rhs, (0.0, length), y, method="DOP853", rtol=1e-11, atol=1e-13,
                        dense_output=dense)
        y = sol.y[:, -1]
        if dense:
            path.extend(sol.sol(np.linspace(0.0, length, 21)[1:]).T[:, :3])
    return y, np.array(path)


def _registered(arm, points: np.ndarray) -> np.ndarray:
    leaves = arm.leaves
    angles = [leaves[f"registration.{k}"] for k in ("rx_rad", "ry_rad", "rz_rad")]
    offset = np.array([leaves[f"registration.{k}"] for k in ("x_m", "y_m", "z_m")])
    rotation = Rotation.from_euler("xyz", angles).as_matrix()     # extrinsic: Rz Ry Rx
    return points @ rotation.T + offset


def _solve(arm, kpa, load_g, min_step=1e-3):
    """The base moment: one root solve at full pressure from m(0) = 0; if it fails, a
    continuation in pressure from the straight arm (scale 0, m = 0) with steps that halve on
    a failure and grow after a success, each root solve started from the last two solutions'
    extrapolation."""
    pieces = _pieces(arm, kpa)

    def solve(scale, guess):
        solution = root(lambda m: _shoot(arm, pieces, scale, load_g, m)[0][12:15], guess,
                        method="hybr", options={"xtol": 1e-13})
        # hybr may report "no good progress" once the integrator's own accuracy is reached
        ok = solution.success or np.linalg.norm(solution.fun) < 1e-10
        return ok, solution

    ok, solution = solve(1.0, np.zeros(3))
    if ok:
        return pieces, solution.x
    done, moment, slope, step = 0.0, np.zeros(3), np.zeros(3), 0.25
    while done < 1.0:
        target = min(1.0, done + step)
        ok, solution = solve(target, moment + slope * (target - done))
        if ok:
            slope = (solution.x - moment) / (target - done)
            done, moment, step = target, solution.x, step * 1.5
        else:
            step /= 2
            if step < min_step:
                raise RuntimeError(f"reference shooting failed: {solution.message}")
    return pieces, moment


def reference_tip(arm, kpa, load_g: float = 0.0) -> np.ndarray:
    """Tip position (m) of one equilibrium (``kpa``: the arm's channels in order), by shooting
    on the three base moments (continuation in pressure where a direct solve fails)."""
    pieces, m0 = _solve(arm, kpa, load_g)
    return _registered(arm, _shoot(arm, pieces, 1.0, load_g, m0)[0][:3][None])[0]


def reference_path(arm, kpa, load_g: float = 0.0) -> np.ndarray:
    """(K, 3) points along the centreline, base first (20 per piece)."""
    pieces, m0 = _solve(arm, kpa, load_g)
    return _registered(arm, _shoot(arm, pieces, 1.0, load_g, m0, dense=True)[1])
