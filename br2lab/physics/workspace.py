"""An arm's pressure lattice and its tip table per load, cached on disk, with spatial queries;
and, for an arm without a lattice, a sampled workspace.

The lattice is the arm file's ``[lattice]`` (``Lattice.from_arm``): axes, each one channel or
an exclusive group of channels stepped together on ``count`` values spanning exactly [0,
``max_kpa``]. A **sheet** is one choice of channel on every multi-channel axis (the product, in
order): the BR²'s lattice has a ``bend`` axis and a ``rot`` axis of ``rot1``/``rot2``, so two
sheets, sheet 0 using rot1 and sheet 1 rot2, the mirror image y -> -y. Every sheet is solved by
the rod model; a mirror is a check, not an assumption.

On the BR² the lattice is the paper's: 51 bending values (0-25 psi by 0.5 psi) and 29 rotating
values (0-28 psi by 1 psi). The paper rounds 25 psi = 172.369 kPa down to its 172.36 kPa limit,
so the lattice is laid between 0 and the stated limits; each step is within 0.01 % of the
paper's psi step, and no lattice point lies above a limit.
"""

from __future__ import annotations

import hashlib
import io
import itertools
import json
import os
import time
import zipfile
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree
from scipy.stats import qmc

from br2lab.physics.arm import Arm
from br2lab.physics.model import RodModel
from br2lab.resources import read_regular_file
from br2lab.units import PAPER_LOADS_G

MAX_CACHE_BYTES = 16 << 20
"""A cached tip table at most (one of the paper's lattice is about 70 kB)."""

REACH_TOL_M = 0.01
"""A target is reachable when a lattice tip lies within 1 cm of it (the paper's success)."""


@dataclass(frozen=True)
class Axis:
    """One lattice axis: ``count`` values on [0, ``max_kpa``] for one channel, or for one of
    an exclusive group's channels at a time."""

    name: str
    channels: tuple[str, ...]
    count: int
    max_kpa: float

    @property
    def step_kpa(self) -> float:
        return self.max_kpa / (self.count - 1)

    @property
    def values_kpa(self) -> np.ndarray:
        return np.linspace(0.0, self.max_kpa, self.count)


@dataclass(frozen=True)
class Mirror:
    """The sheets of ``axis``'s second channel are those of its first mirrored in ``plane``
    (``xz``: y -> -y; ``yz``: x -> -x)."""

    axis: str
    plane: str


@dataclass(frozen=True)
class Lattice:
    """A pressure lattice over an arm's channels (``channels``: the arm's, in order; a channel
    on no axis stays at 0 kPa)."""

    channels: tuple[str, ...]
    axes: tuple[Axis, ...]
    mirror: Mirror | None = None
    limits_kpa: tuple[float, ...] = ()
    """The channels' limits: no axis may span past them (``resized``)."""

    @classmethod
    def from_arm(cls, arm: Arm) -> Lattice | None:
        """The arm file's ``[lattice]``, or None when it has none (continuous planning only)."""
        spec = arm.lattice_spec
        if spec is None:
            return None
        axes = tuple(Axis(a.name, tuple(a.channels), a.count, float(a.max_kpa))
                     for a in spec.axes)
        mirror = None if spec.mirror is None else Mirror(spec.mirror.axis, spec.mirror.plane)
        return cls(arm.channel_names, axes, mirror, tuple(float(v) for v in arm.limits_kpa))

    def __post_init__(self) -> None:
        for axis in self.axes:
            if isinstance(axis.count, bool) or int(axis.count) != axis.count or axis.count < 2:
                raise ValueError(f"lattice axis {axis.name}: count must be an integer >= 2, "
                                 f"got {axis.count}")
            if self.limits_kpa:
                top = min(self.limits_kpa[self.channels.index(c)] for c in axis.channels)
                if not 0 < axis.max_kpa <= top:
                    raise ValueError(f"lattice axis {axis.name}: max_kpa must be in (0, {top}], "
                                     f"got {axis.max_kpa}")

    # -- shape -------------------------------------------------------------------------------

    @property
    def dims(self) -> int:
        return len(self.axes)

    @property
    def shape(self) -> tuple[int, ...]:
        """The count of every axis."""
        return tuple(a.count for a in self.axes)

    @property
    def size(self) -> int:
        """Points per sheet."""
        return int(np.prod(self.shape))

    @property
    def steps_kpa(self) -> np.ndarray:
        """(d,) every axis's step."""
        return np.array([a.step_kpa for a in self.axes])

    @property
    def sheets(self) -> tuple[dict[str, str], ...]:
        """Per sheet, the channel each multi-channel axis uses ({axis: channel}), in order."""
        multi = [a for a in self.axes if len(a.channels) > 1]
        return tuple({a.name: c for a, c in zip(multi, choice)}
                     for choice in itertools.product(*(a.channels for a in multi)))

    @property
    def n_sheets(self) -> int:
        return len(self.sheets)

    def sheet_label(self, sheet: int) -> str:
        """A sheet in words: its multi-channel axes' channels ('rot1' for the BR²'s sheet 0)."""
        return "+".join(self.sheets[sheet].values()) or "all"

    def sheet_channels(self, sheet: int) -> tuple[str, ...]:
        """The channel each axis drives on a sheet, one per axis."""
        chosen = self.sheets[sheet]
        return tuple(chosen.get(a.name, a.channels[0]) for a in self.axes)

    # -- pressures and indices -----------------------------------------------------------------

    def pressures(self, index, sheet=0) -> np.ndarray:
        """(..., C) pressures at lattice indices ``(..., d)`` on ``sheet`` (an int, or an array
        that broadcasts with the indices' leading shape)."""
        index = np.asarray(index)
        if index.shape[-1:] != (self.dims,):
            raise ValueError(f"index: the last axis must have the lattice's {self.dims} axes "
                             f"({', '.join(a.name for a in self.axes)}), got {index.shape}")
        sheet = np.broadcast_to(np.asarray(sheet), index.shape[:-1])
        self._check(index, sheet)
        out = np.zeros(index.shape[:-1] + (len(self.channels),))
        for s in range(self.n_sheets):
            on = sheet == s
            for k, channel in enumerate(self.sheet_channels(s)):
                column = self.channels.index(channel)
                out[..., column] = np.where(on, index[..., k] * self.axes[k].step_kpa,
                                            out[..., column])
        return out

    def indices(self, kpa, tol_kpa: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
        """(index (..., d), sheet (...)) of pressures ``(..., C)`` that lie on the lattice
        (within ``tol_kpa``); a point with every channel of an axis at 0 is on the first
        sheet of that axis."""
        kpa = np.asarray(kpa, dtype=float)
        if kpa.shape[-1:] != (len(self.channels),):
            raise ValueError(f"kpa: the last axis must have the {len(self.channels)} channels "
                             f"({', '.join(self.channels)}), got {kpa.shape}")
        on_axes = {c for a in self.axes for c in a.channels}
        for c in self.channels:
            if c not in on_axes and np.any(np.abs(kpa[..., self.channels.index(c)]) > tol_kpa):
                raise ValueError(f"{c}_kpa: pressures are not on the lattice ({c} is on no "
                                 "axis: 0 kPa)")
        index = np.empty(kpa.shape[:-1] + (self.dims,), dtype=int)
        choice = {}
        for k, axis in enumerate(self.axes):
            columns = [self.channels.index(c) for c in axis.channels]
            values = kpa[..., columns]
            on = values > 0
            if np.any(on.sum(axis=-1) > 1):
                names = " and ".join(f"{c}_kpa" for c in axis.channels)
                raise ValueError(f"{names}: a lattice point uses one channel of axis "
                                 f"{axis.name} at a time")
            which = np.argmax(on, axis=-1)
            choice[axis.name] = which
            value = np.take_along_axis(values, which[..., None], axis=-1)[..., 0]
            index[..., k] = np.rint(value / axis.step_kpa).astype(int)
            if np.any(np.abs(index[..., k] * axis.step_kpa - value) > tol_kpa):
                raise ValueError(f"pressures are not on the lattice (axis {axis.name} steps "
                                 f"{axis.step_kpa:.4f} kPa, tolerance {tol_kpa} kPa)")
        sheet = np.zeros(kpa.shape[:-1], dtype=int)
        for a in self.axes:                          # sheet-major in the axes' order
            if len(a.channels) > 1:
                sheet = sheet * len(a.channels) + choice[a.name]
        self._check(index, sheet)
        return index, sheet

    def flat(self, index, sheet=0) -> np.ndarray:
        """Flat index into ``Workspace.points``: sheet-major, then the axes in order."""
        index = np.asarray(index)
        flat = np.asarray(sheet) * self.size
        for k, stride in enumerate(self._strides()):
            flat = flat + index[..., k] * stride
        return flat

    def unflat(self, flat) -> tuple[np.ndarray, np.ndarray]:
        """Inverse of ``flat``: (index (..., d), sheet)."""
        sheet, rest = np.divmod(np.asarray(flat), self.size)
        return np.stack(np.unravel_index(rest, self.shape), axis=-1), sheet

    # -- identity ----------------------------------------------------------------------------

    def payload(self) -> dict[str, float]:
        """What the hash covers: every axis's count and span (the BR²'s is the payload its
        lattice hash always had: bend_count, bend_max_kpa, rot_count, rot_max_kpa)."""
        out: dict[str, float] = {}
        for a in self.axes:
            out[f"{a.name}_count"] = int(a.count)
            out[f"{a.name}_max_kpa"] = a.max_kpa
        return out

    def hash(self) -> str:
        payload = json.dumps(self.payload(), sort_keys=True)
        return hashlib.sha256(payload.encode()).hexdigest()[:16]

    def resized(self, counts: dict[str, int] | None = None,
                max_kpa: dict[str, float] | None = None) -> Lattice:
        """The same axes with other counts or spans (by axis name), within the limits."""
        counts, max_kpa = dict(counts or {}), dict(max_kpa or {})
        unknown = (set(counts) | set(max_kpa)) - {a.name for a in self.axes}
        if unknown:
            raise ValueError(f"lattice: no axis {sorted(unknown)[0]!r} (axes: "
                             f"{', '.join(a.name for a in self.axes)})")
        return replace(self, axes=tuple(
            replace(a, count=counts.get(a.name, a.count),
                    max_kpa=float(max_kpa.get(a.name, a.max_kpa))) for a in self.axes))

    def with_payload(self, payload: dict) -> Lattice:
        """This lattice resized to a ``payload()`` (a policy card's ``lattice``)."""
        names = {a.name for a in self.axes}
        keys = {f"{n}_{k}" for n in names for k in ("count", "max_kpa")}
        if not isinstance(payload, dict) or set(payload) != keys:
            raise ValueError(f"lattice: {payload!r} must give exactly {', '.join(sorted(keys))}")
        return self.resized({n: payload[f"{n}_count"] for n in names},
                            {n: payload[f"{n}_max_kpa"] for n in names})

    def _strides(self) -> list[int]:
        strides, size = [], 1
        for count in reversed(self.shape):
            strides.append(size)
            size *= count
        return strides[::-1]

    def _check(self, index: np.ndarray, sheet: np.ndarray) -> None:
        for k, axis in enumerate(self.axes):
            if np.any((index[..., k] < 0) | (index[..., k] >= axis.count)):
                raise ValueError(f"index of axis {axis.name} outside [0, {axis.count - 1}]")
        if np.any((sheet < 0) | (sheet >= self.n_sheets)):
            raise ValueError(f"sheet must be from 0 to {self.n_sheets - 1} "
                             f"({', '.join(self.sheet_label(s) for s in range(self.n_sheets))})")


@dataclass
class Workspace:
    """The tip of every lattice point at one tip load, every sheet, with nearest-point queries."""

    lattice: Lattice
    load_g: float
    model_hash: str
    tips_m: np.ndarray
    """(sheets, *counts, 3): sheet, an index per axis, xyz in metres (BR²: (2, 51, 29, 3))."""
    seconds: float = 0.0
    """Time the tip table took to compute (0 when it came from the cache)."""
    cached: bool = False
    _tree: cKDTree | None = field(default=None, repr=False)
    _sheet_trees: dict = field(default_factory=dict, repr=False)

    @property
    def points(self) -> np.ndarray:
        """(sheets * lattice.size, 3) tips in flat-index order (see ``Lattice.flat``)."""
        return self.tips_m.reshape(-1, 3)

    @property
    def tree(self) -> cKDTree:
        if self._tree is None:
            self._tree = cKDTree(self.points)
        return self._tree

    def tip(self, index, sheet=0) -> np.ndarray:
        """Tips at lattice indices ``(..., d)`` on ``sheet``."""
        index = np.asarray(index)
        return self.tips_m[(np.asarray(sheet), *np.moveaxis(index, -1, 0))]

    def nearest(self, target_m) -> tuple[np.ndarray, np.ndarray]:
        """Flat index of the lattice point whose tip is nearest each target, and that distance
        (m)."""
        target = np.asarray(target_m, dtype=float)
        if target.shape[-1] != 3 or not np.all(np.isfinite(target)):
            raise ValueError("target_m must be finite (..., 3) positions in metres")
        distance, flat = self.tree.query(target)
        return np.asarray(flat), np.asarray(distance)

    def nearest_on_sheet(self, target_m, sheet: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """(..., d) lattice indices of the nearest tip on one sheet, and the distance (m); the
        planner and the oracle work on sheet 0 with mirrored targets."""
        tree = self._sheet_trees.get(sheet)
        if tree is None:
            tree = self._sheet_trees[sheet] = cKDTree(self.tips_m[sheet].reshape(-1, 3))
        distance, flat = tree.query(np.asarray(target_m, dtype=float))
        index = np.stack(np.unravel_index(np.asarray(flat), self.lattice.shape), axis=-1)
        return index, np.asarray(distance)

    def reachable(self, target_m, tol_m: float = REACH_TOL_M) -> np.ndarray:
        """Whether a lattice tip lies within ``tol_m`` of each target."""
        return self.nearest(target_m)[1] <= tol_m

    def bounding_box(self) -> tuple[np.ndarray, np.ndarray]:
        return self.points.min(axis=0), self.points.max(axis=0)


def _lattice_of(model: RodModel, lattice: Lattice | None) -> Lattice:
    lattice = lattice if lattice is not None else Lattice.from_arm(model.arm)
    if lattice is None:
        raise ValueError(f"arm {model.arm.name} has no [lattice]: use sampled_workspace (or "
                         "the continuous planner)")
    return lattice


def compute_workspace(model: RodModel, load_g: float, lattice: Lattice | None = None
                      ) -> Workspace:
    """Solve every lattice point of every sheet at one load (one batched solve); ``lattice``
    defaults to the model's arm's."""
    lattice = _lattice_of(model, lattice)
    start = time.perf_counter()
    grids = np.meshgrid(*(np.arange(c) for c in lattice.shape), np.arange(lattice.n_sheets),
                        indexing="ij")
    index = np.stack([g.ravel() for g in grids[:-1]], axis=-1)
    tips = model.tip_positions(lattice.pressures(index, grids[-1].ravel()), load_g)
    tips = np.moveaxis(tips.reshape(*lattice.shape, lattice.n_sheets, 3), -2, 0)
    return Workspace(lattice=lattice, load_g=float(load_g), model_hash=model.hash(),
                     tips_m=np.ascontiguousarray(tips), seconds=time.perf_counter() - start)


def default_cache_dir() -> Path:
    """``$BR2LAB_CACHE_DIR``, else ``~/.cache/br2lab`` (read when called, never at import)."""
    env = os.environ.get("BR2LAB_CACHE_DIR")
    return Path(env) if env else Path.home() / ".cache" / "br2lab"


def cache_key(model: RodModel, load_g: float, lattice: Lattice) -> str:
    """Digest of everything a tip table depends on: model parameters and solver, lattice, load."""
    payload = f"{model.hash()}:{lattice.hash()}:{float(load_g)!r}"
    return hashlib.sha256(payload.encode()).hexdigest()[:20]


def load_workspace(model: RodModel, load_g: float, lattice: Lattice | None = None,
                   cache_dir: Path | None = None) -> Workspace:
    """The workspace at one load, from the cache when its key matches, else computed and stored."""
    return load_workspaces(model, [load_g], lattice, cache_dir)[float(load_g)]


def load_workspaces(model: RodModel, loads_g: Iterable[float] = PAPER_LOADS_G,
                    lattice: Lattice | None = None, cache_dir: Path | None = None,
                    progress: Callable[[float, Workspace], None] | None = None,
                    ) -> dict[float, Workspace]:
    """Workspaces per load, computed once and cached on disk keyed by ``cache_key``.

    ``progress(load_g, workspace)`` is called after each load (cached or computed).
    A cache file that cannot be read, or whose stored key or shape disagrees, is recomputed.
    """
    lattice = _lattice_of(model, lattice)
    directory = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    result: dict[float, Workspace] = {}
    for load in loads_g:
        load = float(load)
        key = cache_key(model, load, lattice)
        path = directory / f"workspace-{key}.npz"
        tips = _read_cache(path, key, (lattice.n_sheets, *lattice.shape, 3))
        if tips is None:
            workspace = compute_workspace(model, load, lattice)
            _write_cache(path, key, workspace.tips_m, model, {
                "load_g": load, "lattice": lattice.payload(), "seconds": workspace.seconds})
        else:
            workspace = Workspace(lattice=lattice, load_g=load, model_hash=model.hash(),
                                  tips_m=tips, cached=True)
        result[load] = workspace
        if progress is not None:
            progress(load, workspace)
    return result


# -- a sampled workspace, for arms without a lattice ------------------------------------------

@dataclass
class SampledWorkspace:
    """Tips of a seeded Sobol sample of feasible pressures at one load (an arm without a
    lattice draws its workspace and starts its plans from these)."""

    load_g: float
    model_hash: str
    kpa: np.ndarray
    """(M, C) the sampled pressures: every exclusive group's channels one at a time, each
    within its limit."""
    tips_m: np.ndarray
    """(M, 3)"""
    cached: bool = False
    seconds: float = 0.0
    """Time to solve it (0 when read from the cache)."""
    _tree: cKDTree | None = field(default=None, repr=False)

    def nearest(self, target_m) -> tuple[np.ndarray, np.ndarray]:
        """Index of the sample whose tip is nearest each target, and that distance (m)."""
        target = np.asarray(target_m, dtype=float)
        if target.shape[-1] != 3 or not np.all(np.isfinite(target)):
            raise ValueError("target_m must be finite (..., 3) positions in metres")
        if self._tree is None:
            self._tree = cKDTree(self.tips_m)
        distance, index = self._tree.query(target)
        return np.asarray(index), np.asarray(distance)

    def bounding_box(self) -> tuple[np.ndarray, np.ndarray]:
        return self.tips_m.min(axis=0), self.tips_m.max(axis=0)


def sample_pressures(arm: Arm, points: int = 4096, seed: int = 0) -> np.ndarray:
    """(M, C) feasible pressures: for every choice of one channel per exclusive group (the
    product, in order), a scrambled Sobol sample of the free channels within their limits, the
    group's others at 0; about ``points`` in all (a power of two per choice), the vented arm
    first."""
    names = arm.channel_names
    choices = list(itertools.product(*arm.exclusive)) or [()]
    per = max(2, points // len(choices))
    out = [np.zeros((1, len(names)))]
    grouped = {c for g in arm.exclusive for c in g}
    for k, choice in enumerate(choices):
        free = [i for i, c in enumerate(names) if c not in grouped or c in choice]
        rng = np.random.default_rng([seed, k])
        unit = qmc.Sobol(d=len(free), scramble=True, seed=rng).random_base2(
            max(1, (per - 1).bit_length()))
        block = np.zeros((len(unit), len(names)))
        block[:, free] = unit * arm.limits_kpa[free]
        out.append(block)
    return np.concatenate(out)


def sampled_workspace(model: RodModel, load_g: float, points: int = 4096, seed: int = 0,
                      cache_dir: Path | None = None) -> SampledWorkspace:
    """The sampled workspace at one load, cached like the tip tables (keyed by the model, the
    load, the count and the seed)."""
    directory = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    payload = f"{model.hash()}:sampled:{int(points)}:{int(seed)}:{float(load_g)!r}"
    key = hashlib.sha256(payload.encode()).hexdigest()[:20]
    path = directory / f"sampled-{key}.npz"
    kpa = sample_pressures(model.arm, points, seed)
    tips = _read_cache(path, key, (len(kpa), 3))
    if tips is not None:
        return SampledWorkspace(float(load_g), model.hash(), kpa, tips, cached=True)
    start = time.perf_counter()
    tips = model.tip_positions(kpa, load_g)
    seconds = time.perf_counter() - start
    _write_cache(path, key, tips, model, {"load_g": float(load_g), "points": int(points),
                                          "seed": int(seed), "seconds": seconds})
    return SampledWorkspace(float(load_g), model.hash(), kpa, tips, seconds=seconds)


# -- the disk cache -----------------------------------------------------------------------------

def _read_cache(path: Path, key: str, shape: tuple[int, ...]) -> np.ndarray | None:
    try:                         # a regular file of bounded size only (not a FIFO, not a link)
        raw, _ = read_regular_file(path, limit=MAX_CACHE_BYTES)
        with np.load(io.BytesIO(raw), allow_pickle=False) as data:
            meta = json.loads(str(data["meta"]))
            tips = data["tips_m"]
    except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile):
        return None              # missing, empty, truncated or foreign: solve it again
    if meta.get("key") != key or tips.shape != shape:
        return None
    return tips


def _write_cache(path: Path, key: str, tips_m: np.ndarray, model: RodModel, meta: dict) -> None:
    """Write atomically (temp file, then rename) so a crash never leaves a half table."""
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = {"key": key, "model_hash": model.hash(), "arm": model.arm.name,
            "params": model.arm.parameters, **meta}
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "wb") as handle:
        np.savez(handle, tips_m=tips_m, meta=np.array(json.dumps(meta)))
    os.replace(tmp, path)
