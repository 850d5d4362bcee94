"""The paper's MDP as the online path needs it: actions, observations, the lattice moves.

A frozen policy is rolled out on the lattice with these kernels alone (``br2lab.control.rollout``),
so planning needs neither Gymnasium nor the training code; ``br2lab.learning.env`` builds the
Gymnasium environments (the MDP's specification, with its rewards and episode ends) on the same
kernels, so a step is written once.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from br2lab.physics.workspace import Lattice

ACTION_STEPS = np.array([(-4, 0), (-2, 0), (-1, 0), (1, 0), (2, 0), (4, 0),
                         (0, -4), (0, -2), (0, -1), (0, 1), (0, 2), (0, 4)], dtype=np.int64)
"""(d_bend, d_rot) in lattice steps for each of the 12 actions (the paper's ±1, ±2, ±4 steps)."""

N_ACTIONS = len(ACTION_STEPS)

OBS_DIM = 5
"""tip - target (3, in ``MDPSpec.delta_unit_m``) and the two normalised pressures (``observe``)."""

ACTION_NAMES = tuple(
    f"{'bend' if db else 'rot'} {'+' if (db or dr) > 0 else '-'}{abs(db or dr)}"
    for db, dr in ACTION_STEPS)
"""Readable names, e.g. 'bend +4' (four lattice steps = +13.79 kPa on the paper's lattice)."""

OBS_DELTA_BOUND_M = 1.0
"""Box bound of each tip-minus-target component. The tip is within L = 0.31 m of the base and a
target must be within ``TARGET_MAX_M`` of it, so the bound is never reached."""

TARGET_MAX_M = 0.65
"""Largest distance from the base accepted for a target (twice the arm and some margin)."""


@dataclass(frozen=True)
class MDPSpec:
    """Everything that defines the MDP besides the lattice and its tip table. Units in the names.

    The defaults are the paper's MDP with the continuous state; ``BR2LatticeEnv``'s docstring
    explains each field.
    """

    observation: str = "continuous"
    """'quantised' (the paper: tip-minus-target rounded to a ``state_grid_m`` grid) or
    'continuous'."""
    state_grid_m: float = 0.01
    delta_unit_m: float = 1.0
    """Unit of the observed tip-minus-target components: they are divided by it (after any
    quantisation). 1.0 observes metres (the default, what the shipped ``improved`` policy and
    the first ``paper`` policy were trained on); 0.01 with the quantised state observes whole
    grid cells (integers), the ``paper`` preset's reading of "a 3D grid with a resolution of
    0.01 m"."""
    limit_rule: str = "terminate"
    """'terminate' (the paper: -100 and the episode ends) or 'mask' (invalid actions are masked
    by the agent; if taken anyway they are a no-op that costs a step)."""
    target_tol_m: float = 0.01
    """epsilon of eq. (1): the episode succeeds when the tip is this close to the target."""
    step_cost: float = 2.0
    success_reward: float = 100.0
    limit_penalty: float = 100.0
    boundary_penalty: float = 1.0
    """|zeta| of eq. (1), paid on arriving within ``boundary_margin_steps`` of an upper limit."""
    boundary_margin_steps: int = 1
    error_unit_m: float = 0.01
    """Errors enter the reward in this unit (cm): a 4-step stride moves the tip about 2 cm, so the
    shaping term is of the order of the step cost, as the paper's reward needs."""
    shaping_gamma: float = 1.0
    """gamma in err_prev - gamma * err_curr. 1 is the paper's eq. (1); a learner's own discount
    makes the shaping exactly potential based (Ng et al. 1999)."""

    def __post_init__(self) -> None:
        if self.observation not in ("quantised", "continuous"):
            raise ValueError(f"MDPSpec.observation must be 'quantised' or 'continuous', "
                             f"got {self.observation!r}")
        if self.limit_rule not in ("terminate", "mask"):
            raise ValueError(f"MDPSpec.limit_rule must be 'terminate' or 'mask', "
                             f"got {self.limit_rule!r}")
        for name in ("state_grid_m", "delta_unit_m", "target_tol_m", "error_unit_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"MDPSpec.{name} must be > 0, got {getattr(self, name)}")
        if self.boundary_margin_steps < 0:
            raise ValueError(f"MDPSpec.boundary_margin_steps must be >= 0, "
                             f"got {self.boundary_margin_steps}")
        if not 0 < self.shaping_gamma <= 1:
            raise ValueError(f"MDPSpec.shaping_gamma must be in (0, 1], got {self.shaping_gamma}")

    def to_dict(self) -> dict:
        return asdict(self)



# -- kernels shared by the single and the batched environment --------------------------------


def valid_actions(i_bend, i_rot, lattice: Lattice) -> np.ndarray:
    """(..., 12) bool: which actions keep both pressures within [0, P_max]."""
    nb = np.asarray(i_bend)[..., None] + ACTION_STEPS[:, 0]
    nr = np.asarray(i_rot)[..., None] + ACTION_STEPS[:, 1]
    return (nb >= 0) & (nb < lattice.shape[0]) & (nr >= 0) & (nr < lattice.shape[1])


def transition(i_bend, i_rot, actions, lattice: Lattice):
    """Apply actions: (new i_bend, new i_rot, valid). An invalid action leaves the state."""
    i_bend, i_rot, actions = np.asarray(i_bend), np.asarray(i_rot), np.asarray(actions)
    nb = i_bend + ACTION_STEPS[actions, 0]
    nr = i_rot + ACTION_STEPS[actions, 1]
    valid = (nb >= 0) & (nb < lattice.shape[0]) & (nr >= 0) & (nr < lattice.shape[1])
    return np.where(valid, nb, i_bend), np.where(valid, nr, i_rot), valid


def observe(tips_m: np.ndarray, i_bend, i_rot, target_m, lattice: Lattice,
            spec: MDPSpec) -> np.ndarray:
    """(..., 5) float32: tip minus target (quantised or not, in units of ``spec.delta_unit_m``),
    bend and rot pressure / limit; ``tips_m`` is the (bend, rot1) sheet's tip table."""
    return observe_at(tips_m[i_bend, i_rot], i_bend, i_rot, target_m, lattice, spec)


def observe_at(tip_m, i_bend, i_rot, target_m, lattice: Lattice, spec: MDPSpec) -> np.ndarray:
    """``observe`` given the tips at (i_bend, i_rot) themselves: for a batch whose rows are on
    different arms' tip tables (training over a family, ``BR2LatticeVectorEnv``)."""
    delta = np.asarray(tip_m) - np.asarray(target_m, dtype=float)
    if spec.observation == "quantised":
        # cells * (grid / unit): exactly the old values for unit 1 m, whole numbers for unit = grid
        delta = np.rint(delta / spec.state_grid_m) * (spec.state_grid_m / spec.delta_unit_m)
    elif spec.delta_unit_m != 1.0:
        delta = delta / spec.delta_unit_m
    pressures = np.stack([np.asarray(i_bend) / (lattice.shape[0] - 1),
                          np.asarray(i_rot) / (lattice.shape[1] - 1)], axis=-1)
    return np.concatenate([delta, pressures], axis=-1).astype(np.float32)


def to_rot1_half(target_m) -> tuple[np.ndarray, np.ndarray]:
    """Mirror targets onto the policy's (bend, rot1) half: (targets with y -> -|y|, half index).

    The rot1 half sweeps the tip towards -Y (``docs/model.md``), so a target with y > 0 belongs to
    the (bend, rot2) half: half is 1 there, and its mirror image is planned on the rot1 half; the
    planned rot1 pressure is then applied to rot2 (``Lattice.pressures(i_bend, i_rot, half)``
    does that mapping).
    """
    target = np.array(target_m, dtype=float)
    half = (target[..., 1] > 0).astype(np.int64)
    target[..., 1] = -np.abs(target[..., 1])
    return target, half


def check_target_m(target_m, field: str = "target_m") -> np.ndarray:
    """Validate target positions (..., 3) in metres; raise ValueError naming the field."""
    target = np.asarray(target_m, dtype=float)
    if target.shape[-1:] != (3,):
        raise ValueError(f"{field} must be (x, y, z) positions in metres, got shape {target.shape}")
    if not np.all(np.isfinite(target)):
        raise ValueError(f"{field} must be finite")
    with np.errstate(over="ignore"):              # 1e300 is far, not a numerical warning
        distance = np.linalg.norm(target, axis=-1)
    if np.any(distance > TARGET_MAX_M):
        raise ValueError(f"{field} is {float(distance.max()):.3f} m from the base; targets must "
                         f"lie within {TARGET_MAX_M} m (the arm is 0.31 m long)")
    return target


