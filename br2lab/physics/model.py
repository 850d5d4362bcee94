"""The static Cosserat (Kirchhoff) rod model of an arm described by ``arms/<name>.toml``, solved
for many pressures at once.

Specification: ``docs/model.md``. The arm is an unshearable rod clamped at the origin, hanging
along -Z, made of segments from the base (each possibly followed by a rigid end cap). Pressure
enters each segment through its actuators (``br2lab.physics.arm.ACTUATOR_KINDS``): a body-frame
rest strain ``u* = sum_bending k(e) (cos phi, sin phi, 0) + (0, c T, T)`` with ``T = sum_twisting
h tau(e)``, a stiffness factor ``1 + sum beta e`` and a stretch ``nu = 1 + sum x e`` (plus what
extending actuators add); gravity and the tip load are dead loads, so the internal force is
closed form, ``n(s) = -(W_tip + weight of the arm beyond s) e3``.

Why it is fast: with a vertical internal force, ``m' = -(nu R e3) x n`` has no z component, so
``m_z`` is zero along the whole arm and the shooting problem has two unknowns, ``m_x(0)`` and
``m_y(0)``. Every point of a batch is integrated together with fixed-step RK4 (directors stored
as separate (3, N) arrays, so each arithmetic operation is one vectorised NumPy call), and
Newton's method uses a finite-difference Jacobian stacked into the same batch. Points are solved
along a loading path (continuation in pressure from the straight hanging arm), which follows the
physical branch on soft parameter sets. Each column (point) carries its own step length, so one
batch may hold parameter sets of different lengths (a fit that frees a length).

On the paper's BR² (``arms/br2.toml``) every tip is bit for bit what br2lab's solver gave before
arm files (``tests/physics/test_legacy_br2.py``): the operations the BR² goes through are
today's, in today's order, and terms it does not use do no arithmetic.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from br2lab.physics.arm import (
    ACTUATOR_KINDS,
    LOAD_MAX_G,
    Arm,
    ModelInputError,
    Strain,
)

__all__ = ["LOAD_MAX_G", "MODEL_VERSION", "R0", "ModelInputError", "RodModel",
           "RodSolverError", "Solution", "params_hash", "play"]

MODEL_VERSION = "br2-kirchhoff-rod/1"
"""Bumped whenever the equations or the solver change what a tip position is."""

E3 = np.array([0.0, 0.0, 1.0])
R0 = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
"""Body frame at the base, columns d1, d2, d3 (``docs/model.md``): d3 = -Z is the centreline
tangent."""


CONTINUATION_ITERATIONS = 12
"""Newton iterations a continuation step gets before it is halved: a step that has not
converged by then is too long (a good one takes 4 to 8)."""


class RodSolverError(RuntimeError):
    """The rod solver did not converge at these parameters (a model it cannot solve)."""


def params_hash(arm: Arm) -> str:
    """A short stable digest of an arm's parameters and the model version (cache keys, policy
    cards, model files): sha256 of ``{"model": MODEL_VERSION, **{public name: value}}`` with
    sorted keys, leaving out every parameter at its identity value that is an extension term
    or that ``[parameters]`` does not name, plus ``"arm": <structure hash>`` for every arm but
    the BR² (whose hashes predate arm files). So adding a term at its identity never changes a
    model's hash, and the BR²'s hashes are the ones its caches and policies were made with."""
    values = {}
    for name, info in arm.parameter_info.items():
        value = arm.leaves[info.leaves[0]]
        if info.identity is not None and value == info.identity and \
                not info.in_hash_at_identity:
            continue
        values[name] = value
    payload = {"model": MODEL_VERSION, **values}
    if not arm.is_legacy:
        payload["arm"] = arm.structure_hash
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:16]


@dataclass(frozen=True)
class Solution:
    """Equilibria of a batch: tips, base moments and how well each was solved."""

    tip_m: np.ndarray
    """(N, 3) tip positions in the digitizer's frame (the base mount's, registered)."""
    base_moment_nm: np.ndarray
    """(N, 2) the shooting unknowns m_x(0), m_y(0)."""
    residual_nm: np.ndarray
    """(N,) |m(L)| at the solution."""
    iterations: int
    """Newton iterations taken, summed over continuation stages."""


class RodModel:
    """An arm's statics: pressures (kPa, ``(N, C)`` in ``arm.channel_names`` order) and tip load
    (g) in, tip positions (m) out.

    ``n_steps`` RK4 steps along the arm's bending length (20 is accurate to micrometres on the
    BR²), shared among the segments in proportion to their lengths (at least 2 each; an end cap
    is one exact step); Newton to ``tol`` N m on |m(L)| in at most ``max_iterations`` per stage;
    points that do not converge from the rigid guess are re-solved by continuation in pressure
    with up to ``max_stages`` stages. ``first_stages`` > 1 forces continuation from the start
    (the tests check it changes nothing).
    """

    def __init__(self, arm: Arm, *, n_steps: int = 20, tol: float = 1e-9,
                 first_stages: int = 1, max_stages: int = 64, max_iterations: int = 30):
        if not isinstance(arm, Arm):
            raise TypeError(f"arm must be an Arm (br2lab.physics.arm.load_arm), got {arm!r}")
        if n_steps < 2:
            raise ValueError(f"n_steps must be >= 2, got {n_steps}")
        self.arm = arm
        self.n_steps = n_steps
        self.tol = tol
        self.first_stages = first_stages
        self.max_stages = max_stages
        self.max_iterations = max_iterations
        lengths = [arm.segment_value(j, "length_m") for j in range(len(arm.segments))]
        self.segment_steps = tuple(max(2, round(n_steps * length / sum(lengths)))
                                   for length in lengths)
        """RK4 steps of each segment's bending length (the model's own arm fixes them, so
        every parameter set of a batch is integrated alike)."""

    def with_arm(self, arm: Arm) -> RodModel:
        """The same solver on another arm (a fitted, random or edited one)."""
        return RodModel(arm, n_steps=self.n_steps, tol=self.tol, first_stages=self.first_stages,
                        max_stages=self.max_stages, max_iterations=self.max_iterations)

    def hash(self) -> str:
        """Digest of the parameters and of the discretisation (what a tip table depends on)."""
        payload = f"{params_hash(self.arm)}:{self.n_steps}:{self.tol}"
        return hashlib.sha256(payload.encode()).hexdigest()[:16]

    # -- public API ------------------------------------------------------------------------

    def tip_positions(self, kpa, load_g=0.0) -> np.ndarray:
        """(N, 3) tip positions in metres, in the digitizer's frame (the base mount's, after
        the arm's registration); ``kpa`` is ``(N, C)`` or ``(C,)``, ``load_g`` a scalar or
        ``(N,)``. Pressures are taken as the actuators hold them after their play: for a
        model with hysteresis and a sequence of pressures, use ``tip_path``."""
        return self.solve(kpa, load_g).tip_m

    def tip_path(self, kpa, load_g=0.0, start_kpa=None) -> np.ndarray:
        """(T, 3) tips along a sequence of pressures ``(T, C)`` applied in order (from vented,
        or from ``start_kpa`` (C,), the play's state): hysteresis makes each tip depend on the
        path."""
        seq = np.asarray(kpa, dtype=float).reshape(-1, len(self.arm.channel_names))
        return self.tip_positions(play(seq, self.arm.plays_kpa, start_kpa), load_g)

    def backbone(self, kpa, load_g=0.0) -> np.ndarray:
        """(N, K + 1, 3) positions along the arm, base first, K the integration steps (the
        BR²: ``n_steps``), for drawing."""
        cols = self._columns([self.arm], *self.arm.check_pressures(kpa, load_g))
        solution = self._solve(cols)
        return self._to_base(self._integrate(solution.base_moment_nm, cols, keep_path=True)[1],
                             cols)

    def solve(self, kpa, load_g=0.0, guess_nm: np.ndarray | None = None) -> Solution:
        """Validate (``Arm.check_pressures``), then solve every point of the batch; raises
        RodSolverError (a RuntimeError) if Newton fails. ``guess_nm`` (N, 2): base moments to
        start from (a previous ``Solution.base_moment_nm`` nearby: a few iterations instead of
        a continuation on a long arm)."""
        return self._solve(self._columns([self.arm], *self.arm.check_pressures(kpa, load_g)),
                           guess_nm)

    def tips_for_arms(self, arms: Sequence[Arm], kpa, load_g=0.0) -> np.ndarray:
        """(S, N, 3): the tips of N points under each of S arms (parameter sets of this arm's
        structure, e.g. ``arm.with_params``), solved as one batch (a fit's finite-difference
        Jacobian is one call). ``kpa`` is ``(N, C)``, shared by every arm, or ``(S, N, C)``, one
        row per arm (an arm's own play); ``load_g`` a scalar, ``(N,)`` or ``(S, N)``. Lengths
        may differ between the arms: each column has its own step."""
        solution = self.solve_for_arms(arms, kpa, load_g)
        return solution.tip_m.reshape(len(arms), -1, 3)

    def solve_for_arms(self, arms: Sequence[Arm], kpa, load_g=0.0,
                       guess_nm: np.ndarray | None = None) -> Solution:
        """``tips_for_arms`` with the whole solution (columns arm-major); ``guess_nm``
        (S * N, 2) base moments to start Newton from instead of the rigid guess (points that do
        not converge from it are solved the usual way)."""
        arms = list(arms)
        s = len(arms)
        for i, arm in enumerate(arms):
            if not isinstance(arm, Arm) or arm.structure_hash != self.arm.structure_hash:
                raise ValueError(f"arms[{i}]: every arm of a batch must have this model's "
                                 f"structure (arm {self.arm.name}, {self.arm.structure_hash})")
        c = len(self.arm.channel_names)
        kpa = np.asarray(kpa, dtype=float)
        if kpa.ndim == 2:
            kpa = np.broadcast_to(kpa, (s, *kpa.shape))
        if kpa.ndim != 3 or kpa.shape[0] != s or kpa.shape[2] != c:
            raise ValueError(f"kpa: (N, {c}) or ({s}, N, {c}) pressures, got {kpa.shape}")
        load = np.broadcast_to(np.asarray(load_g, dtype=float), kpa.shape[:2])
        flat_kpa, flat_load = self.arm.check_pressures(kpa.reshape(-1, c), load.reshape(-1))
        cols = self._columns(arms, flat_kpa, flat_load,
                             group=np.repeat(np.arange(s), kpa.shape[1]))
        return self._solve(cols, guess_nm)

    # -- internals ---------------------------------------------------------------------------

    def _columns(self, arms: list[Arm], kpa: np.ndarray, load: np.ndarray,
                 group: np.ndarray | None = None) -> _Columns:
        """Everything the integration needs per column (point) and per piece of the arm (each
        segment's bending length, then its end cap where one has length or mass): the rest
        strain, compliance and stretch at the felt pressures, the step, the weight per length
        and the weight beyond the piece, and the initial directors of the tilted base. Column i
        uses ``arms[group[i]]``."""
        n = kpa.shape[0]
        group = np.zeros(n, dtype=np.int64) if group is None else group
        segments = self.arm.segments
        caps = [any(a.segment_value(j, "end_cap_m") or a.segment_value(j, "end_cap_mass_g")
                    for a in arms) for j in range(len(segments))]
        stretched = [any(self._stretches(a, j) for a in arms) for j in range(len(segments))]
        pieces = []
        for j, seg in enumerate(segments):
            pieces.append(_Piece.empty(self.segment_steps[j], n, stretched[j]))
            if caps[j]:
                pieces.append(_Piece.empty(1, n, False))
        load_n = np.empty(n)
        r0 = np.empty((9, n))
        tilted = any(a.tilted for a in arms)
        registered = any(a.registration is not None for a in arms)
        tilt = np.empty((n, 3, 3)) if tilted else None
        reg = (np.empty((n, 3, 3)), np.empty((n, 3))) if registered else None
        for g, arm in enumerate(arms):
            i = np.flatnonzero(group == g)
            if i.size == 0:
                continue
            gravity = arm.leaves["gravity_m_s2"]
            felt = [arm.felt(c, kpa[i, c]) for c in range(kpa.shape[1])]
            load_n[i] = (load[i] + arm.leaves["tip.mass_g"]) * 1e-3 * gravity
            k = 0
            for j, seg in enumerate(segments):
                self._segment(arm, j, felt, i, gravity, pieces[k])
                k += 1
                if caps[j]:
                    length = arm.segment_value(j, "end_cap_m")
                    weight = arm.segment_value(j, "end_cap_mass_g") * 1e-3 * gravity
                    cap = pieces[k]
                    cap.rest[:, i] = 0.0
                    cap.kinv[:, i] = 0.0
                    cap.length[i] = length
                    cap.h[i] = length
                    cap.weight[i] = weight / length if length else 0.0
                    cap.lump[i] = 0.0 if length else weight
                    k += 1
            r0[:, i] = (arm.base_tilt @ R0).T.reshape(9, 1)   # rows d1, d2, d3 = columns
            if tilted:
                tilt[i] = arm.base_tilt
            if registered:
                rotation, offset = arm.registration or (np.eye(3), np.zeros(3))
                reg[0][i], reg[1][i] = rotation, offset
        after = load_n                          # the weight beyond each piece, tip first
        for k in range(len(pieces) - 1, -1, -1):
            pieces[k].tip_n[:] = after
            if k:
                after = after + pieces[k].weight * pieces[k].length + pieces[k].lump
        return _Columns(tuple(pieces), load_n, r0, tilt, reg)

    @staticmethod
    def _stretches(arm: Arm, segment: int) -> bool:
        return any(arm.leaves[f"{c}.extension_per_kpa"] or
                   arm.channels[arm.index(c)].kind == "extending"
                   for c in arm.segments[segment].channels)

    def _segment(self, arm: Arm, j: int, felt: list, i: np.ndarray, gravity: float,
                 piece: _Piece) -> None:
        """Fill one segment's bending piece for the columns ``i`` of one arm."""
        seg = arm.segments[j]
        members = [arm.index(c) for c in seg.channels]
        total = Strain()
        for c in members:
            channel = arm.channels[c]
            ACTUATOR_KINDS[channel.kind].contribute(total, channel, arm.strain(c, felt[c]))
        twist = np.zeros(i.size) if total.twist is None else total.twist
        bend_y = arm.segment_value(j, "coupling") * twist
        if total.curvature_y is not None:
            bend_y = bend_y + total.curvature_y
        piece.rest[0, i] = 0.0 if total.curvature_x is None else total.curvature_x
        piece.rest[1, i] = bend_y
        piece.rest[2, i] = twist
        factor = 1.0
        for beta, idx in arm.stiffening_groups(j):
            e = felt[idx[0]]
            for c in idx[1:]:
                e = e + felt[c]
            factor = factor + beta * e
        ei = arm.segment_value(j, "bend_stiffness_nm2")
        gj = arm.segment_value(j, "twist_stiffness_nm2")
        piece.kinv[0, i] = 1.0 / (ei * factor)
        piece.kinv[1, i] = 1.0 / (ei * factor)
        piece.kinv[2, i] = 1.0 / (gj * factor)
        length = arm.segment_value(j, "length_m")
        piece.length[i] = length
        piece.h[i] = length / piece.steps
        piece.weight[i] = arm.segment_value(j, "mass_per_length_kg_m") * gravity
        if piece.stretch is not None:
            nu = np.ones(i.size)
            for c in members:
                x = arm.leaves[f"{arm.channel_names[c]}.extension_per_kpa"]
                if x:
                    nu = nu + x * felt[c]
            if total.stretch is not None:
                nu = nu + total.stretch
            piece.stretch[i] = nu

    @staticmethod
    def _to_base(positions: np.ndarray, cols: _Columns) -> np.ndarray:
        """Positions (N, ..., 3) from the gravity frame the rod is solved in to the base
        mount's frame, p_base = T^T p, then to the digitizer's, R_reg p_base + t_reg (each
        skipped where no column has it)."""
        if cols.tilt is not None:
            positions = np.einsum("nji,n...j->n...i", cols.tilt, positions)
        if cols.registration is not None:
            rotation, offset = cols.registration
            shape = (len(offset),) + (1,) * (positions.ndim - 2) + (3,)
            positions = np.einsum("nij,n...j->n...i", rotation, positions) + \
                offset.reshape(shape)
        return positions

    def _solve(self, cols: _Columns, guess_nm: np.ndarray | None = None) -> Solution:
        """Newton from the rigid guess (or from ``guess_nm``); points that fail are solved by
        continuation in pressure (``_continue``). ``first_stages`` > 1 goes to continuation
        at once, from steps of 1 / first_stages."""
        n = cols.size
        m0 = np.zeros((n, 2))
        residual = np.full(n, np.inf)
        todo = np.arange(n)
        iterations = 0
        if guess_nm is not None:
            m0, residual, converged, iterations = self._newton(
                np.asarray(guess_nm, dtype=float).reshape(n, 2), cols)
            todo = np.flatnonzero(~converged)
        if todo.size and self.first_stages == 1:
            sub = cols.take(todo)
            guess, res, converged, its = self._newton(self._rigid_guess(sub), sub)
            iterations += its
            m0[todo], residual[todo] = guess, res
            todo = todo[~converged]
        if todo.size:
            m0[todo], residual[todo], its = self._continue(cols.take(todo))
            iterations += its
        tips = self._to_base(self._integrate(m0, cols)[0], cols)
        return Solution(tip_m=tips, base_moment_nm=m0, residual_nm=residual,
                        iterations=iterations)

    def _continue(self, cols: _Columns) -> tuple[np.ndarray, np.ndarray, int]:
        """Continuation in pressure (u* -> s u*, s from 0 to 1) for every column at once, each
        with its own step: from the straight hanging arm (m = 0 at s = 0), Newton at s + ds
        from a secant prediction; a step that converges is kept and the next one doubled, one
        that does not is halved, down to 1 / ``max_stages`` (then ``RodSolverError``). The
        long, soft arms whose shooting is ill-conditioned (a tip far below a soft base) need
        it; the BR²'s points converge without it."""
        n = cols.size
        done = np.zeros(n)                          # the fraction each column has reached
        moment = np.zeros((n, 2))                   # its equilibrium there
        slope = np.zeros((n, 2))                    # d moment / d fraction, for the predictor
        step = np.full(n, 1.0 / max(2, self.first_stages))
        residual = np.full(n, np.inf)
        active = np.arange(n)
        iterations = 0
        while active.size:
            target = np.minimum(done[active] + step[active], 1.0)
            sub = cols.take(active).scaled(target)
            guess = moment[active] + slope[active] * (target - done[active])[:, None]
            found, res, converged, its = self._newton(guess, sub, CONTINUATION_ITERATIONS)
            iterations += its
            ok, bad = active[converged], active[~converged]
            slope[ok] = (found[converged] - moment[ok]) / (target[converged] - done[ok])[:, None]
            moment[ok], done[ok], residual[ok] = found[converged], target[converged], \
                res[converged]
            step[ok] *= 2.0
            step[bad] /= 2.0
            residual[bad] = res[~converged]
            stuck = bad[step[bad] < 1.0 / self.max_stages]
            if stuck.size:
                worst = int(stuck[np.argmax(residual[stuck])])
                raise RodSolverError(
                    f"rod solver did not converge for {stuck.size} point(s) even with "
                    f"continuation steps of 1/{self.max_stages} of the pressure (worst |m(L)| "
                    f"= {residual[worst]:.3g} N m at index {worst})")
            active = active[done[active] < 1.0]
        return moment, residual, iterations

    def _rigid_guess(self, cols: _Columns) -> np.ndarray:
        """m(0) that holds the unloaded rest shape (the helix of u*) against its dead loads.

        m(0) = p(L) x F_tip + the weight-weighted integral of p ds: the moment balance of the
        whole arm (trapezoids per piece)."""
        n = cols.size
        _, path, _ = self._integrate(np.zeros((n, 2)), cols.rigid(), keep_path=True)
        force = -cols.load_n                                      # F_tip z component
        tip = path[:, -1]
        # (a x (0,0,fz))_xy = (a_y fz, -a_x fz)
        mx = tip[:, 1] * force
        my = -tip[:, 0] * force
        node = 0
        for piece in cols.pieces:
            first_moment = _trapezoid(piece.h, path[:, node:node + piece.steps + 1])
            arm = -piece.weight                                   # distributed f z component
            mx = mx + first_moment[:, 1] * arm
            my = my - first_moment[:, 0] * arm
            node += piece.steps
        return np.stack([mx, my], axis=1)

    def _newton(self, m0, cols: _Columns, max_iterations: int | None = None):
        """Solve m(L)(m0) = 0 for every column: one finite-difference Jacobian stacked into the
        batch, then Broyden updates of each 2 x 2 Jacobian (one integration per iteration).
        Returns the moments, residuals, a converged mask and the iterations taken."""
        n = m0.shape[0]
        h = 1e-7
        m0 = m0.copy()
        trial = np.concatenate([m0, m0 + [h, 0.0], m0 + [0.0, h]])
        tile = np.concatenate([np.arange(n)] * 3)
        end_moment = self._integrate(trial, cols.take(tile))[2]
        r = end_moment[:n]
        jac = np.stack([(end_moment[n:2 * n] - r) / h, (end_moment[2 * n:] - r) / h], axis=2)
        residual = np.hypot(r[:, 0], r[:, 1])
        active = np.flatnonzero(residual > self.tol)
        r_active = r[active]
        iterations = 1
        limit = self.max_iterations if max_iterations is None else max_iterations
        while active.size and iterations < limit:
            iterations += 1
            step = -np.linalg.solve(jac[active], r_active[:, :, None])[:, :, 0]
            size = np.hypot(step[:, 0], step[:, 1])
            cap = 0.05  # N m: about half the largest gravity moment; keeps Newton on its branch
            step *= np.minimum(1.0, cap / np.maximum(size, 1e-300))[:, None]
            m0[active] += step
            r_new = self._integrate(m0[active], cols.take(active))[2]
            # Broyden's good update: J += (dr - J dx) dx^T / (dx^T dx)
            dr = r_new - r_active
            jdx = np.einsum("nij,nj->ni", jac[active], step)
            denom = np.maximum(np.einsum("ni,ni->n", step, step), 1e-300)
            jac[active] += np.einsum("ni,nj->nij", dr - jdx, step) / denom[:, None, None]
            norm = np.hypot(r_new[:, 0], r_new[:, 1])
            residual[active] = norm
            keep = norm > self.tol
            active, r_active = active[keep], r_new[keep]
        converged = residual <= self.tol
        return m0, residual, converged, iterations

    @staticmethod
    def _integrate(m0, cols: _Columns, keep_path: bool = False):
        """RK4 from the base to the tip for every column, piece by piece, in the gravity frame.
        Returns tips (N, 3), the path (N, K + 1, 3) when asked, and m(L) (N, 2)."""
        n = m0.shape[0]
        y = np.zeros((14, n))
        y[3:12] = cols.r0
        y[12:14] = m0.T
        path = [y[0:3].T.copy()] if keep_path else None
        for piece in cols.pieces:
            h = piece.h
            derivative = piece.derivative()
            s = np.zeros(n)
            for _ in range(piece.steps):
                k1 = derivative(s, y)
                k2 = derivative(s + h / 2, y + (h / 2) * k1)
                k3 = derivative(s + h / 2, y + (h / 2) * k2)
                k4 = derivative(s + h, y + h * k3)
                y = y + (h / 6) * (k1 + 2 * k2 + 2 * k3 + k4)
                s += h
                if keep_path:
                    path.append(y[0:3].T.copy())
        return y[0:3].T.copy(), (np.stack(path, axis=1) if keep_path else None), y[12:14].T.copy()


def _trapezoid(h: np.ndarray, path: np.ndarray) -> np.ndarray:
    """(N, 3) the trapezoid integral of a piece's path (N, steps + 1, 3) with step ``h`` (N,),
    one weight vector per distinct step (columns of one parameter set share theirs)."""
    steps = path.shape[1] - 1
    values = np.unique(h)
    if values.size == 1:
        w = np.full(steps + 1, values[0])
        w[[0, -1]] = values[0] / 2
        return np.einsum("s,nsk->nk", w, path)
    out = np.empty((path.shape[0], 3))
    for value in values:
        i = np.flatnonzero(h == value)
        w = np.full(steps + 1, value)
        w[[0, -1]] = value / 2
        out[i] = np.einsum("s,nsk->nk", w, path[i])
    return out


@dataclass(frozen=True)
class _Piece:
    """Per-column inputs of one piece of the arm: a segment's bending length, or its rigid end
    cap (no rest strain, no compliance, one exact step)."""

    steps: int
    h: np.ndarray            # (N,) step length, m
    length: np.ndarray       # (N,) the piece's (reference) length, m
    rest: np.ndarray         # (3, N) rest strain u*
    kinv: np.ndarray         # (3, N) compliance 1/EI, 1/EI, 1/GJ
    stretch: np.ndarray | None   # (N,) nu, None when no column stretches here
    weight: np.ndarray       # (N,) weight per reference length, N/m
    tip_n: np.ndarray        # (N,) the weight beyond the piece's end (tip load included), N
    lump: np.ndarray         # (N,) a cap's weight when it has no length (a point mass), N

    @classmethod
    def empty(cls, steps: int, n: int, stretched: bool) -> _Piece:
        return cls(steps, np.empty(n), np.empty(n), np.empty((3, n)), np.empty((3, n)),
                   np.empty(n) if stretched else None, np.empty(n), np.empty(n), np.zeros(n))

    def take(self, index: np.ndarray) -> _Piece:
        return _Piece(self.steps, self.h[index], self.length[index], self.rest[:, index],
                      self.kinv[:, index], None if self.stretch is None else
                      self.stretch[index], self.weight[index], self.tip_n[index],
                      self.lump[index])

    def derivative(self):
        """y' of the rod along this piece: y rows p(3) d1(3) d2(3) d3(3) m_xy(2), with
        n(s) = (0, 0, nz) and s measured from the piece's start."""
        us1, us2, us3 = self.rest
        k1inv, k2inv, k3inv = self.kinv
        weight_tip, weight_arm, length, nu = self.tip_n, self.weight, self.length, self.stretch

        def derivative(s, y):
            d1x, d1y, d1z, d2x, d2y, d2z, d3x, d3y, d3z, mx, my = y[3:]
            u1 = us1 + (d1x * mx + d1y * my) * k1inv
            u2 = us2 + (d2x * mx + d2y * my) * k2inv
            u3 = us3 + (d3x * mx + d3y * my) * k3inv
            nz = -(weight_tip + weight_arm * (length - s))
            tx, ty, tz = (d3x, d3y, d3z) if nu is None else (nu * d3x, nu * d3y, nu * d3z)
            return np.stack([
                tx, ty, tz,
                u3 * d2x - u2 * d3x, u3 * d2y - u2 * d3y, u3 * d2z - u2 * d3z,
                u1 * d3x - u3 * d1x, u1 * d3y - u3 * d1y, u1 * d3z - u3 * d1z,
                u2 * d1x - u1 * d2x, u2 * d1y - u1 * d2y, u2 * d1z - u1 * d2z,
                -ty * nz, tx * nz,
            ])
        return derivative


@dataclass(frozen=True)
class _Columns:
    """Per-column inputs of the batched integration (see ``RodModel._columns``)."""

    pieces: tuple[_Piece, ...]
    load_n: np.ndarray       # (N,) tip weight, N
    r0: np.ndarray           # (9, N) initial directors d1, d2, d3 (tilted base)
    tilt: np.ndarray | None  # (N, 3, 3) base tilt per column, None when no column is tilted
    registration: tuple[np.ndarray, np.ndarray] | None
    """(N, 3, 3), (N, 3) the digitizer's registration per column, None when no column has one."""

    @property
    def size(self) -> int:
        return self.r0.shape[1]

    def take(self, index: np.ndarray) -> _Columns:
        return _Columns(tuple(p.take(index) for p in self.pieces), self.load_n[index],
                        self.r0[:, index], None if self.tilt is None else self.tilt[index],
                        None if self.registration is None else
                        (self.registration[0][index], self.registration[1][index]))

    def scaled(self, factor) -> _Columns:
        """The rest strain scaled (continuation in pressure), by one factor or one per
        column."""
        return dataclasses.replace(self, pieces=tuple(
            dataclasses.replace(p, rest=p.rest * factor) for p in self.pieces))

    def rigid(self) -> _Columns:
        """No compliance: the unloaded rest shape (the rigid guess's helix)."""
        return dataclasses.replace(self, pieces=tuple(
            dataclasses.replace(p, kinv=np.zeros_like(p.kinv)) for p in self.pieces))


def play(pressures_kpa: np.ndarray, half_widths_kpa, start_kpa=None) -> np.ndarray:
    """The play (backlash) operator along a sequence of pressures (T, C), per channel: the
    output follows the input only once it has moved a half-width away, so an actuator
    approached from below holds P - r and from above P + r. Vented (P = 0) is exact: the
    output is 0. ``start_kpa`` is the state before the first row (default vented)."""
    r = np.asarray(half_widths_kpa, dtype=float).reshape(-1)
    seq = np.asarray(pressures_kpa, dtype=float).reshape(-1, r.size)
    if not np.any(r):
        return seq.copy()
    out = np.empty_like(seq)
    state = np.zeros(r.size) if start_kpa is None else np.asarray(start_kpa, dtype=float).copy()
    for t, x in enumerate(seq):
        state = np.where(x > 0.0, np.clip(state, x - r, x + r), 0.0)
        out[t] = state
    return out
