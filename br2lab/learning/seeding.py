"""The one seeding helper: Python's ``random``, NumPy, torch, deterministic kernels, thread count.

Why one place: a run is reproducible only if every source of randomness is seeded together and
the torch kernels are deterministic (CPU matmuls are deterministic for a fixed thread count, so
the thread count is part of the seed). Checkpoints store and restore the same states through
``rng_state`` / ``set_rng_state`` so that a resumed run continues bit for bit.
"""

from __future__ import annotations

import random

import numpy as np

SEED_MAX = 2**31 - 1
"""The largest seed a training run or a sweep takes (every generator seeded from it accepts it)."""
DEFAULT_THREADS = 2
"""This project's CI and lab machines have two cores; more threads than cores only slows torch."""


def seed_everything(seed: int, threads: int | None = DEFAULT_THREADS) -> np.random.Generator:
    """Seed random, numpy's legacy global RNG and torch; turn on deterministic algorithms.

    Returns a fresh ``np.random.Generator`` seeded with ``seed`` for code that takes an explicit
    generator (everything in br2lab does; the legacy global is seeded only for third-party code).
    """
    import torch

    if int(seed) != seed or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    seed = int(seed)
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)
    torch.use_deterministic_algorithms(True)
    if threads is not None:
        torch.set_num_threads(int(threads))
    return np.random.default_rng(seed)


def rng_state(generator: np.random.Generator | None = None) -> dict:
    """Every RNG state a checkpoint needs (python, numpy legacy, torch, and ``generator``)."""
    import torch

    state = {"python": random.getstate(), "numpy_legacy": np.random.get_state(legacy=False),
             "torch": torch.get_rng_state()}
    if generator is not None:
        state["generator"] = generator.bit_generator.state
    return state


def set_rng_state(state: dict, generator: np.random.Generator | None = None) -> None:
    """Restore what ``rng_state`` returned (in place into ``generator`` when given)."""
    import torch

    random.setstate(_as_tuple(state["python"]))
    np.random.set_state(state["numpy_legacy"])
    torch.set_rng_state(state["torch"])
    if generator is not None and "generator" in state:
        generator.bit_generator.state = state["generator"]


def _as_tuple(value):
    """random.setstate needs tuples; a round trip through a checkpoint may give lists."""
    if isinstance(value, list):
        return tuple(_as_tuple(v) for v in value)
    return value
