"""Frozen policies on the online path: a Q-network's weights plus ``card.json``, shipped in
``policies/<name>/`` (``br2lab.learning.artifact`` writes them).

``Policy`` is what a rollout needs of any policy; ``QPolicy`` is the frozen Q-network, with its
forward pass in torch for batches and in NumPy for the planner's one state at a time. The card
records what the weights mean and where they came from: the preset and every
hyperparameter, the seed, the MDP (observation kind, limit rule), the hash of the rod parameters
and of the lattice the policy was trained on, its evaluation figures, and library versions.
A policy trained on another model or lattice (hash mismatch) is refused unless forced: its
actions were learnt on a different workspace. So are weights whose SHA-256 differs from the
card's ``weights_sha256`` (the card would describe other weights).

``load_policy()`` without a name loads ``DEFAULT_POLICY``. ``BR2LAB_POLICY_DIR`` (read when
called) replaces the shipped directory. A policy is named, never given by a path: whatever
asks for one (a plan, a plan handed in, a feedback run) gets one of the policy folder's, and a
refusal says nothing of the machine's files (no path, no hash of a file it was not given).
Cards and weights are read as regular files only, within a size (``read_regular_file``).
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import threading
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np
import torch
from torch import nn

from br2lab.control.mdp import N_ACTIONS, OBS_DIM, MDPSpec, observe
from br2lab.physics.model import RodModel
from br2lab.physics.modelfile import NAME_PATTERN
from br2lab.physics.workspace import Lattice
from br2lab.resources import POLICIES_DIR, FileRefused, file_key, read_regular_file

DEFAULT_POLICY = "improved"
"""The best improved policy; what the planner uses when no policy is named."""

WEIGHTS_FILE = "weights.pt"
CARD_FILE = "card.json"
CARD_VERSION = 1


class UnknownPolicyError(ValueError):
    """No policy of that name; the message lists the known ones."""


class PolicyMismatchError(ValueError):
    """The policy was trained on another model or lattice (hash differs), or its weights are not
    the ones its card describes (SHA-256 differs)."""


def policy_dir() -> Path:
    """``$BR2LAB_POLICY_DIR``, else the shipped ``policies/`` (``br2lab.resources``)."""
    env = os.environ.get("BR2LAB_POLICY_DIR")
    return Path(env) if env else POLICIES_DIR


ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU}


class QNetwork(nn.Module):
    """MLP from an observation to 12 action values. Input normalisation is a fixed affine map
    stored with the weights (buffers), so a frozen policy needs nothing else to run."""

    def __init__(self, hidden=(512, 512, 512), activation: str = "tanh",
                 normalise_inputs: bool = False, delta_unit_m: float = 1.0):
        super().__init__()
        layers: list[nn.Module] = []
        width = OBS_DIM
        for h in hidden:
            layers += [nn.Linear(width, int(h)), ACTIVATIONS[activation]()]
            width = int(h)
        layers.append(nn.Linear(width, N_ACTIONS))
        self.body = nn.Sequential(*layers)
        shift = (torch.tensor([0.0, 0.0, 0.0, 0.5, 0.5]) if normalise_inputs
                 else torch.zeros(OBS_DIM))
        d = 10.0 * delta_unit_m  # (tip - target) / 0.1 m, the observation being in delta_unit_m
        scale = torch.tensor([d, d, d, 2.0, 2.0]) if normalise_inputs else torch.ones(OBS_DIM)
        self.register_buffer("input_shift", shift)
        self.register_buffer("input_scale", scale)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.body((obs - self.input_shift) * self.input_scale)


    @classmethod
    def from_config(cls, config: dict) -> QNetwork:
        """The architecture a card's ``config`` names (the training preset's fields)."""
        return cls(tuple(config["hidden"]), config.get("activation", "tanh"),
                   bool(config.get("normalise_inputs", False)),
                   float(config.get("delta_unit_m", 1.0)))


def greedy(q_values: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    """argmax over actions, over the valid ones only when ``mask`` is given (first on ties)."""
    if mask is not None:
        q_values = q_values.masked_fill(~mask, -torch.inf)
    return q_values.argmax(dim=1)


SMALL_BATCH = 32
"""Batches up to this size are evaluated in NumPy (``Policy._numpy_q``), larger ones in torch."""


class Policy(Protocol):
    """What ``br2lab.control.rollout`` needs of a policy: its lattice, observations as it saw
    them in training, and greedy actions over the valid ones."""

    name: str
    lattice: Lattice
    forced: bool
    """Its lattice check was waived: a rollout on another lattice is not refused."""

    @property
    def mask_invalid(self) -> bool: ...
    def observe(self, tips_m: np.ndarray, i_bend, i_rot, target_m) -> np.ndarray: ...
    def greedy_actions(self, obs: np.ndarray,
                       valid_mask: np.ndarray | None = None) -> np.ndarray: ...


@dataclass
class QPolicy:
    """A frozen Q-network with its card: greedy actions from observations (a ``Policy``)."""

    name: str
    card: dict
    network: QNetwork
    spec: MDPSpec
    lattice: Lattice
    forced: bool = False
    """Loaded with ``force=True``: its hash checks were waived, so ``rollout`` does not refuse it
    on another lattice either."""
    _numpy_layers: tuple | None = field(default=None, repr=False, compare=False)
    """The network's weights as arrays, copied at first use (the policy is frozen)."""

    @property
    def obs_dim(self) -> int:
        return OBS_DIM

    @property
    def mask_invalid(self) -> bool:
        """Whether the policy was trained with invalid actions masked (else the -100 rule)."""
        return bool(self.card["config"].get("mask_invalid", False))

    @property
    def load_range_g(self) -> tuple[float, float] | None:
        """The tip loads a family policy was trained over; None for a policy bound to one
        model, planned at every load as it always was."""
        family = self.card.get("family")
        return None if family is None else (float(family["load_g"][0]),
                                            float(family["load_g"][1]))

    def observe(self, tips_m: np.ndarray, i_bend, i_rot, target_m) -> np.ndarray:
        """Observations (N, 5) as the policy saw them in training (``br2lab.control.mdp.observe``).

        ``tips_m`` is a (*lattice.shape, 3) tip table of one sheet, e.g. ``workspace.tips_m[0]``.
        """
        return observe(tips_m, np.asarray(i_bend), np.asarray(i_rot), target_m, self.lattice,
                       self.spec)

    def q_values(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float32).reshape(-1, self.obs_dim)
        with torch.no_grad():
            return self.network(torch.from_numpy(obs)).numpy()

    def greedy_actions(self, obs: np.ndarray, valid_mask: np.ndarray | None = None) -> np.ndarray:
        """(N,) int: the argmax action per observation, over ``valid_mask`` (N, 12) when given."""
        obs = np.asarray(obs, dtype=np.float32)
        if obs.ndim != 2 or obs.shape[1] != self.obs_dim:
            raise ValueError(f"obs must be (N, {self.obs_dim}), got shape {obs.shape}")
        mask = None
        if valid_mask is not None:
            mask = np.asarray(valid_mask, dtype=bool)
            if mask.shape != (obs.shape[0], N_ACTIONS):
                raise ValueError(f"valid_mask must be ({obs.shape[0]}, {N_ACTIONS}), "
                                 f"got {mask.shape}")
            if not mask.any(axis=1).all():
                raise ValueError("valid_mask: every row needs at least one valid action")
        if obs.shape[0] <= SMALL_BATCH:
            q = self._numpy_q(obs)
            if mask is not None:
                q = np.where(mask, q, -np.inf)
            return q.argmax(axis=1)
        with torch.no_grad():
            q = self.network(torch.from_numpy(obs))
            return greedy(q, None if mask is None else torch.from_numpy(mask)).numpy()

    def _numpy_q(self, obs: np.ndarray) -> np.ndarray:
        """The same forward pass in NumPy: for the planner's one-state-at-a-time rollouts,
        where torch's per-call overhead is most of the cost (a plan is ~2x faster).
        ``tests/policy`` checks it picks the same actions as the network."""
        if self._numpy_layers is None:
            net = self.network
            linear = [m for m in net.body if isinstance(m, torch.nn.Linear)]
            activations = [type(m) for m in net.body if not isinstance(m, torch.nn.Linear)]
            if any(a is not torch.nn.Tanh for a in activations):
                return self.network(torch.from_numpy(obs)).detach().numpy()
            self._numpy_layers = (
                net.input_shift.numpy().copy(), net.input_scale.numpy().copy(),
                [(m.weight.detach().numpy().T.copy(), m.bias.detach().numpy().copy())
                 for m in linear])
        shift, scale, layers = self._numpy_layers
        x = (obs - shift) * scale
        for i, (w, b) in enumerate(layers):
            x = x @ w + b
            if i < len(layers) - 1:
                np.tanh(x, out=x)
        return x


FAMILY_SD = 2.0
"""A fitted parameter outside a family's range by at most this many of its sd's is taken as
within it: the fit cannot tell it from an arm of the family (a BR²'s offsets and stiffening
start at 0, where a fit of a real arm lands half the time a little below)."""


def check_family(card: dict, model: RodModel,
                 uncertainty: Mapping[str, float] | None = None) -> None:
    """``PolicyMismatchError`` unless ``model`` is an arm of the card's family: the family's arm
    (name and structure hash), every parameter the family draws within its range (give or take
    ``FAMILY_SD`` of the fit's sd in ``uncertainty``), and every other at the value the policy
    was trained with (``model_params``). The error names the first parameter outside, its
    value and sd, the range, and by how much it misses it."""
    family, arm, name = card["family"], model.arm, card["name"]
    advice = ("Train a policy for this model (br2lab train --model FILE), or plan with method "
              "'exact' (which works on any model at once).")
    want = family["arm"]
    if (arm.name, arm.structure_hash) != (want["name"], want["hash"]):
        raise PolicyMismatchError(
            f"policy {name!r} was trained over arms {want['name']} (structure {want['hash']}), "
            f"but the model in use is arm {arm.name} (structure {arm.structure_hash}). " + advice)
    ranges, fixed = family["params"], card["model_params"]
    sds = uncertainty or {}
    for param, value in arm.parameters.items():
        if param in ranges:
            low, high = (float(v) for v in ranges[param])
        elif param in fixed:
            low = high = float(fixed[param])
        else:
            raise PolicyMismatchError(f"policy {name!r}: its card does not say which values of "
                                      f"{param} it is valid for. " + advice)
        sd = float(sds.get(param, 0.0))
        miss = low - value if value < low else value - high
        if miss <= FAMILY_SD * sd + 1e-9 * max(1.0, abs(low), abs(high)):
            continue
        unit = arm.parameter_info[param].unit
        unit = f" {unit}" if unit and unit != "1" else ""
        given = f"{value:.4g}" + (f" ± {sd:.2g}" if sd else "") + unit
        where = (f"the family's {low:.4g} to {high:.4g}{unit}" if low != high
                 else f"the {low:.4g}{unit} it was trained with")
        raise PolicyMismatchError(
            f"policy {name!r} is valid for a family of {want['name']} arms, and the model in use "
            f"lies outside it: {param} = {given} is {miss:.3g}{unit} "
            f"{'below' if value < low else 'above'} {where}. " + advice)


POLICY_NAME = NAME_PATTERN
"""A policy's name, its directory's in the policy folder: the rule of a model's name (no
separator, nothing hidden)."""
MAX_CARD_BYTES = 256 << 10
MAX_WEIGHTS_BYTES = 64 << 20
"""The largest card and weights read (the shipped ones: 18 KB and 2.1 MB)."""


def check_policy_name(name) -> str:
    """``name`` if it is a policy's name; UnknownPolicyError otherwise, before any file is
    looked at (so the answer says nothing of what exists on the machine). What is not a name
    is not repeated either: it may be a path, or HTML a page would show."""
    if not isinstance(name, str) or not POLICY_NAME.match(name):
        raise UnknownPolicyError("policy is not a policy's name: 1-64 letters, digits, '.', "
                                 "'_' or '-' (a name from GET /policies or the policy folder, "
                                 "never a path)")
    return name


def _resolve(name: str | None, directory: Path | None) -> Path:
    """The folder of the policy ``name`` in ``directory`` (default ``policy_dir()``)."""
    name = check_policy_name(DEFAULT_POLICY if name is None else name)
    root = directory or policy_dir()
    path = root / name
    if path.is_symlink() or not (path / CARD_FILE).is_file():
        known = [card["name"] for card in list_policies(root)]
        raise UnknownPolicyError(f"policy {name!r} is not known; known policies: "
                                 f"{', '.join(known) or '(none)'}")
    return path


_cards: dict[Path, tuple[tuple, dict | None]] = {}
_cards_lock = threading.Lock()


def _card_at(path: Path) -> dict | None:
    """The card in the policy folder ``path`` (a copy), or None when it is not a regular JSON
    object file within ``MAX_CARD_BYTES``; read once until it changes."""
    card_path = path / CARD_FILE
    try:
        key = file_key(os.stat(card_path, follow_symlinks=False))
    except OSError:
        return None
    with _cards_lock:
        kept = _cards.get(card_path)
    if kept is None or kept[0] != key:
        try:
            text, info = read_regular_file(card_path, limit=MAX_CARD_BYTES)
            card = json.loads(text)
            kept = (file_key(info), card if isinstance(card, dict) else None)
        except (OSError, ValueError, RecursionError):
            kept = (key, None)
        with _cards_lock:
            _cards[card_path] = kept
    return None if kept[1] is None else json.loads(json.dumps(kept[1]))


def list_policies(directory: str | Path | None = None) -> list[dict]:
    """The card of every policy in ``directory`` (default ``policy_dir()``), sorted by name:
    folders with a policy's name (not links) holding a readable ``card.json``.

    Each card's ``name`` is its directory name (what ``load_policy`` takes).
    """
    root = Path(directory) if directory is not None else policy_dir()
    cards = []
    for path in sorted(root.glob("*")):
        if not POLICY_NAME.match(path.name) or path.is_symlink() or not path.is_dir():
            continue
        card = _card_at(path)
        if card is None:
            continue
        card["name"] = path.name
        card["default"] = card["name"] == DEFAULT_POLICY
        cards.append(card)
    return cards


def policy_at(folder: str | Path) -> tuple[str, Path]:
    """(name, directory) of a policy given by its folder on an operator's command line (``br2lab
    evaluate --policy paper-seeds/paper-s4``); a bare name is looked up in ``policy_dir()``."""
    text = str(folder)
    if os.sep in text or (os.altsep and os.altsep in text) or text.startswith("."):
        path = Path(text).resolve()
        return path.name, path.parent
    return text, policy_dir()


def read_card(name: str | None = None, directory: str | Path | None = None) -> tuple[Path, dict]:
    """The folder and card of the policy ``name`` (a name, never a path) in ``directory``."""
    path = _resolve(name, Path(directory) if directory is not None else None)
    card = _card_at(path)
    if card is None:
        raise UnknownPolicyError(f"policy {path.name!r}: its card is not a readable JSON "
                                 f"object of at most {MAX_CARD_BYTES} bytes")
    card["name"] = path.name
    return path, card


def load_policy(name: str | None = None, *, model: RodModel, force: bool = False,
                directory: str | Path | None = None, lattice: Lattice | None = None,
                uncertainty: Mapping[str, float] | None = None) -> QPolicy:
    """Load a frozen policy by name from ``directory`` (default ``policy_dir()``); default
    ``DEFAULT_POLICY``. A name is never a path: an offline tool with a policy's folder in hand
    passes its name and its parent (``policy_at``).

    Raises ``UnknownPolicyError`` for an unknown name and, unless ``force``,
    ``PolicyMismatchError`` when the policy was trained on another model than ``model`` (the
    model in use; for a family policy: when ``model`` lies outside its family, ``check_family``
    with the fit's ``uncertainty``, one sd per parameter), when its lattice differs from
    ``lattice`` (the lattice in use; None: the card's own lattice, which must match the card's
    ``lattice_hash``), or when the weights' SHA-256 differs from the card's ``weights_sha256``.
    ``rollout`` refuses a policy on a workspace of another lattice as well, unless it was
    loaded with ``force``.
    """
    path, card = read_card(name, directory)
    retrain = "Retrain it (br2lab train) or force the load (force=True / --force)."
    if "family" in card:
        if not force:
            check_family(card, model, uncertainty)
    elif card.get("model_hash") != model.hash() and not force:
        raise PolicyMismatchError(
            f"policy {card['name']!r} was trained on model {card.get('model_hash')}, but the "
            f"model in use is {model.hash()}: its actions were learnt on another workspace. "
            "Retrain it on this model (br2lab train --model FILE), plan with method 'exact' "
            "(which works on any model at once), or force the load (force=True / --force).")
    arm_lattice = Lattice.from_arm(model.arm)
    if arm_lattice is None:
        raise PolicyMismatchError(f"policy {card['name']!r}: arm {model.arm.name} has no "
                                  "lattice, and a policy's actions are steps of one")
    try:
        card_lattice = arm_lattice.with_payload(card["lattice"])
    except ValueError as exc:
        raise PolicyMismatchError(f"policy {card['name']!r}: its card's lattice does not fit "
                                  f"arm {model.arm.name}'s ({exc}). " + retrain) from None
    trained_on = card.get("lattice_hash", card_lattice.hash())
    if not force:
        if card_lattice.hash() != trained_on:
            raise PolicyMismatchError(
                f"policy {card['name']!r}: its card's lattice hashes to {card_lattice.hash()}, "
                f"not to its lattice_hash {trained_on}: the card is inconsistent. " + retrain)
        if lattice is not None and lattice.hash() != trained_on:
            raise PolicyMismatchError(
                f"policy {card['name']!r} was trained on lattice {trained_on}, but the lattice "
                f"in use is {lattice.hash()}: its actions are steps of another lattice. "
                + retrain)
    try:
        weights, _ = read_regular_file(path / WEIGHTS_FILE, limit=MAX_WEIGHTS_BYTES)
    except OSError as exc:
        raise UnknownPolicyError(f"policy {card['name']!r}: its weights are not readable "
                                 f"({exc if isinstance(exc, FileRefused) else exc.strerror})"
                                 ) from None
    digest = hashlib.sha256(weights).hexdigest()
    if card.get("weights_sha256") and digest != card["weights_sha256"] and not force:
        raise PolicyMismatchError(
            f"policy {card['name']!r}: its weights are not the ones its card describes (their "
            "SHA-256 differs from the card's weights_sha256). Restore the weights or retrain "
            "(br2lab train), or force the load.")
    network = QNetwork.from_config(card["config"])
    state = torch.load(io.BytesIO(weights), map_location="cpu", weights_only=True)
    network.load_state_dict(state)
    network.eval()
    return QPolicy(name=card["name"], card=card, network=network, spec=MDPSpec(**card["mdp"]),
                   lattice=card_lattice, forced=force)
