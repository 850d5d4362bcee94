"""A trained network as a policy directory: ``weights.pt`` and ``card.json`` (what
``br2lab.control.policy`` loads, frozen, on the online path).

The card records what the weights mean and where they came from: the preset and every
hyperparameter, the seed, the MDP, the hash of the rod model and of the lattice the policy was
trained on, its evaluation figures, and library versions. A policy trained over a family of
arms (the ``family`` preset) says so in ``family``: the arm, the parameter ranges and the load
range it is valid for (``br2lab.control.policy.check_family``).
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import platform
import subprocess
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from br2lab.control.policy import CARD_FILE, CARD_VERSION, WEIGHTS_FILE, QPolicy
from br2lab.learning.dqn import TrainResult
from br2lab.learning.family import family_of
from br2lab.physics.model import RodModel
from br2lab.physics.workspace import Lattice, Workspace


def _versions() -> dict:
    import gymnasium

    import br2lab

    return {"python": platform.python_version(), "torch": torch.__version__,
            "numpy": np.__version__, "gymnasium": gymnasium.__version__,
            "br2lab": br2lab.__version__}


def _git_sha() -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).parent,
                             capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None


def save_policy(directory: str | Path, result: TrainResult,
                workspace: Workspace | Sequence[Workspace], model: RodModel,
                name: str | None = None) -> Path:
    """Write ``weights.pt`` and ``card.json`` for a trained network; returns the directory.

    ``workspace`` is what it was trained on: ``model``'s tip table, or the pool of a run over
    ``model``'s family (``br2lab.learning.family``), whose card then names the family."""
    family = family_of(result.config, model.arm)
    if family is None and not isinstance(workspace, Workspace):
        raise ValueError("workspace: a pool of tip tables is a family's, and the config "
                         "trains on the model alone (arms = 0)")
    if isinstance(workspace, Workspace):
        if workspace.model_hash != model.hash():
            raise ValueError("workspace: was computed with another model than the one given")
    else:
        workspace = workspace[0]
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    weights = directory / WEIGHTS_FILE
    torch.save(result.q_network.state_dict(), weights)
    digest = hashlib.sha256(weights.read_bytes()).hexdigest()
    card = {
        "card_version": CARD_VERSION, "name": name or directory.name,
        "preset": result.config.preset, "seed": result.config.seed,
        "config": result.config.to_dict(), "mdp": result.config.mdp_spec().to_dict(),
        "model_hash": model.hash(), "arm": model.arm.name, "model_params": model.arm.parameters,
        "lattice": workspace.lattice.payload(), "lattice_hash": workspace.lattice.hash(),
        "trained_load_g": None if family else workspace.load_g,
        "training": {"episodes": result.episodes, "env_steps": result.env_steps,
                     "updates": result.updates, "seconds": round(result.seconds, 1),
                     "cpu_seconds": round(result.cpu_seconds, 1), "threads": result.config.threads,
                     "last_log": result.history[-1] if result.history else None},
        "weights_sha256": digest, "versions": _versions(), "git_sha": _git_sha(),
        "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "evaluation": None,
    }
    if family is not None:
        card["family"] = family
    write_card(directory, card)
    return directory


def write_card(directory: str | Path, card: dict) -> None:
    path = Path(directory) / CARD_FILE
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(card, indent=2, sort_keys=False) + "\n")
    tmp.replace(path)


def policy_from_result(result: TrainResult, lattice: Lattice, name: str = "unsaved") -> QPolicy:
    """A ``QPolicy`` straight from a training result (no files), e.g. for tests."""
    card = {"name": name, "preset": result.config.preset, "config": result.config.to_dict(),
            "mdp": result.config.mdp_spec().to_dict()}
    result.q_network.eval()
    return QPolicy(name=name, card=card, network=result.q_network,
                   spec=result.config.mdp_spec(), lattice=lattice)
