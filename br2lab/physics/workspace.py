"""The paper's pressure lattice and its tip table per load, cached on disk, with spatial queries.

The lattice spans exactly [0, limit] for each actuator: 51 bending values (the paper's 0-25 psi by
0.5 psi) and 29 rotating values (0-28 psi by 1 psi). The paper rounds 25 psi = 172.369 kPa down
to its 172.36 kPa limit, so the lattice is laid between 0 and the stated limits; each step is
within 0.01 % of the paper's psi step, and no lattice point lies above a limit.

A workspace holds both halves: half 0 uses (bend, rot1), half 1 uses (bend, rot2), the mirror
image y -> -y. Both are solved by the rod model; the mirror is a check, not an assumption.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import time
import zipfile
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from br2lab.physics.model import BR2Model
from br2lab.resources import read_regular_file
from br2lab.units import BEND_MAX_KPA, PAPER_LOADS_G, ROT_MAX_KPA

HALVES = ("rot1", "rot2")
"""Half 0 is the paper's half workspace (bend, rot1); half 1 is its mirror (bend, rot2)."""
MAX_CACHE_BYTES = 16 << 20
"""A cached tip table at most (one of the paper's lattice is about 70 kB)."""

REACH_TOL_M = 0.01
"""A target is reachable when a lattice tip lies within 1 cm of it (the paper's success)."""


@dataclass(frozen=True)
class Lattice:
    """Pressure lattice: ``bend_count`` values on [0, bend_max_kpa], ``rot_count`` on
    [0, rot_max_kpa]."""

    bend_count: int = 51
    rot_count: int = 29
    bend_max_kpa: float = BEND_MAX_KPA
    rot_max_kpa: float = ROT_MAX_KPA

    def __post_init__(self) -> None:
        for name in ("bend_count", "rot_count"):
            if int(getattr(self, name)) != getattr(self, name) or getattr(self, name) < 2:
                raise ValueError(f"Lattice.{name} must be an integer >= 2, "
                                 f"got {getattr(self, name)}")
        if not 0 < self.bend_max_kpa <= BEND_MAX_KPA:
            raise ValueError(f"Lattice.bend_max_kpa must be in (0, {BEND_MAX_KPA}], "
                             f"got {self.bend_max_kpa}")
        if not 0 < self.rot_max_kpa <= ROT_MAX_KPA:
            raise ValueError(f"Lattice.rot_max_kpa must be in (0, {ROT_MAX_KPA}], "
                             f"got {self.rot_max_kpa}")

    @property
    def shape(self) -> tuple[int, int]:
        return (self.bend_count, self.rot_count)

    @property
    def size(self) -> int:
        """Points per half."""
        return self.bend_count * self.rot_count

    @property
    def bend_kpa(self) -> np.ndarray:
        return np.linspace(0.0, self.bend_max_kpa, self.bend_count)

    @property
    def rot_kpa(self) -> np.ndarray:
        return np.linspace(0.0, self.rot_max_kpa, self.rot_count)

    @property
    def bend_step_kpa(self) -> float:
        return self.bend_max_kpa / (self.bend_count - 1)

    @property
    def rot_step_kpa(self) -> float:
        return self.rot_max_kpa / (self.rot_count - 1)

    def pressures(self, i_bend, i_rot, half=0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(bend_kpa, rot1_kpa, rot2_kpa) at lattice indices; ``half`` 0 uses rot1, 1 uses rot2."""
        i_bend, i_rot, half = np.broadcast_arrays(np.asarray(i_bend), np.asarray(i_rot),
                                                  np.asarray(half))
        self._check_indices(i_bend, i_rot, half)
        bend = i_bend * self.bend_step_kpa
        rot = i_rot * self.rot_step_kpa
        return bend, np.where(half == 0, rot, 0.0), np.where(half == 1, rot, 0.0)

    def indices(self, bend_kpa, rot1_kpa, rot2_kpa=0.0, tol_kpa: float = 0.05):
        """(i_bend, i_rot, half) of pressures that lie on the lattice (within ``tol_kpa``)."""
        bend, rot1, rot2 = (np.asarray(v, dtype=float) for v in np.broadcast_arrays(
            bend_kpa, rot1_kpa, rot2_kpa))
        if np.any((rot1 > 0) & (rot2 > 0)):
            raise ValueError("rot1_kpa and rot2_kpa: a lattice point uses one rotating FREE")
        half = (rot2 > 0).astype(int)
        rot = np.where(half == 1, rot2, rot1)
        i_bend = np.rint(bend / self.bend_step_kpa).astype(int)
        i_rot = np.rint(rot / self.rot_step_kpa).astype(int)
        off = (np.abs(i_bend * self.bend_step_kpa - bend) > tol_kpa) | (
            np.abs(i_rot * self.rot_step_kpa - rot) > tol_kpa)
        if np.any(off):
            raise ValueError(f"pressures are not on the lattice (steps {self.bend_step_kpa:.4f} / "
                             f"{self.rot_step_kpa:.4f} kPa, tolerance {tol_kpa} kPa)")
        self._check_indices(i_bend, i_rot, half)
        return i_bend, i_rot, half

    def flat(self, i_bend, i_rot, half=0) -> np.ndarray:
        """Flat index into ``Workspace.points``: half-major, then bend, then rot."""
        return (np.asarray(half) * self.size + np.asarray(i_bend) * self.rot_count
                + np.asarray(i_rot))

    def unflat(self, flat) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Inverse of ``flat``: (i_bend, i_rot, half)."""
        half, rest = np.divmod(np.asarray(flat), self.size)
        i_bend, i_rot = np.divmod(rest, self.rot_count)
        return i_bend, i_rot, half

    def hash(self) -> str:
        payload = json.dumps(self.__dict__, sort_keys=True)
        return hashlib.sha256(payload.encode()).hexdigest()[:16]

    def _check_indices(self, i_bend, i_rot, half) -> None:
        if np.any((i_bend < 0) | (i_bend >= self.bend_count)):
            raise ValueError(f"i_bend outside [0, {self.bend_count - 1}]")
        if np.any((i_rot < 0) | (i_rot >= self.rot_count)):
            raise ValueError(f"i_rot outside [0, {self.rot_count - 1}]")
        if np.any((half != 0) & (half != 1)):
            raise ValueError("half must be 0 (rot1) or 1 (rot2)")


@dataclass
class Workspace:
    """The tip of every lattice point at one tip load, both halves, with nearest-point queries."""

    lattice: Lattice
    load_g: float
    model_hash: str
    tips_m: np.ndarray
    """(2, bend_count, rot_count, 3): half, bend index, rot index, xyz in metres."""
    seconds: float = 0.0
    """Time the tip table took to compute (0 when it came from the cache)."""
    cached: bool = False
    _tree: cKDTree | None = field(default=None, repr=False)
    _half_trees: dict = field(default_factory=dict, repr=False)

    @property
    def points(self) -> np.ndarray:
        """(2 * lattice.size, 3) tips in flat-index order (see ``Lattice.flat``)."""
        return self.tips_m.reshape(-1, 3)

    @property
    def tree(self) -> cKDTree:
        if self._tree is None:
            self._tree = cKDTree(self.points)
        return self._tree

    def tip(self, i_bend, i_rot, half=0) -> np.ndarray:
        return self.tips_m[np.asarray(half), np.asarray(i_bend), np.asarray(i_rot)]

    def nearest(self, target_m) -> tuple[np.ndarray, np.ndarray]:
        """Flat index of the lattice point whose tip is nearest each target, and that distance
        (m)."""
        target = np.asarray(target_m, dtype=float)
        if target.shape[-1] != 3 or not np.all(np.isfinite(target)):
            raise ValueError("target_m must be finite (..., 3) positions in metres")
        distance, flat = self.tree.query(target)
        return np.asarray(flat), np.asarray(distance)

    def nearest_on_half(self, target_m, half: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """(..., 2) lattice indices (i_bend, i_rot) of the nearest tip on one half, and the
        distance (m); the planner and the oracle work on half 0 with mirrored targets."""
        tree = self._half_trees.get(half)
        if tree is None:
            tree = self._half_trees[half] = cKDTree(self.tips_m[half].reshape(-1, 3))
        distance, flat = tree.query(np.asarray(target_m, dtype=float))
        index = np.stack(np.divmod(np.asarray(flat), self.lattice.rot_count), axis=-1)
        return index, np.asarray(distance)

    def reachable(self, target_m, tol_m: float = REACH_TOL_M) -> np.ndarray:
        """Whether a lattice tip lies within ``tol_m`` of each target."""
        return self.nearest(target_m)[1] <= tol_m

    def bounding_box(self) -> tuple[np.ndarray, np.ndarray]:
        return self.points.min(axis=0), self.points.max(axis=0)


def compute_workspace(model: BR2Model, load_g: float, lattice: Lattice = Lattice()) -> Workspace:
    """Solve every lattice point of both halves at one load (one batched solve)."""
    start = time.perf_counter()
    i_bend, i_rot, half = np.meshgrid(np.arange(lattice.bend_count), np.arange(lattice.rot_count),
                                      [0, 1], indexing="ij")
    bend, rot1, rot2 = lattice.pressures(i_bend.ravel(), i_rot.ravel(), half.ravel())
    tips = model.tip_positions(bend, rot1, rot2, load_g)
    tips = tips.reshape(lattice.bend_count, lattice.rot_count, 2, 3).transpose(2, 0, 1, 3)
    return Workspace(lattice=lattice, load_g=float(load_g), model_hash=model.hash(),
                     tips_m=np.ascontiguousarray(tips), seconds=time.perf_counter() - start)


def default_cache_dir() -> Path:
    """``$BR2LAB_CACHE_DIR``, else ``~/.cache/br2lab`` (read when called, never at import)."""
    env = os.environ.get("BR2LAB_CACHE_DIR")
    return Path(env) if env else Path.home() / ".cache" / "br2lab"


def cache_key(model: BR2Model, load_g: float, lattice: Lattice) -> str:
    """Digest of everything a tip table depends on: model parameters and solver, lattice, load."""
    payload = f"{model.hash()}:{lattice.hash()}:{float(load_g)!r}"
    return hashlib.sha256(payload.encode()).hexdigest()[:20]


def load_workspace(model: BR2Model, load_g: float, lattice: Lattice = Lattice(),
                   cache_dir: Path | None = None) -> Workspace:
    """The workspace at one load, from the cache when its key matches, else computed and stored."""
    return load_workspaces(model, [load_g], lattice, cache_dir)[float(load_g)]


def load_workspaces(model: BR2Model, loads_g: Iterable[float] = PAPER_LOADS_G,
                    lattice: Lattice = Lattice(), cache_dir: Path | None = None,
                    progress: Callable[[float, Workspace], None] | None = None,
                    ) -> dict[float, Workspace]:
    """Workspaces per load, computed once and cached on disk keyed by ``cache_key``.

    ``progress(load_g, workspace)`` is called after each load (cached or computed).
    A cache file that cannot be read, or whose stored key or shape disagrees, is recomputed.
    """
    directory = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    result: dict[float, Workspace] = {}
    for load in loads_g:
        load = float(load)
        key = cache_key(model, load, lattice)
        path = directory / f"workspace-{key}.npz"
        workspace = _read_cache(path, key, model, load, lattice)
        if workspace is None:
            workspace = compute_workspace(model, load, lattice)
            _write_cache(path, key, workspace, model)
        result[load] = workspace
        if progress is not None:
            progress(load, workspace)
    return result


def _read_cache(path: Path, key: str, model: BR2Model, load: float,
                lattice: Lattice) -> Workspace | None:
    try:                         # a regular file of bounded size only (not a FIFO, not a link)
        raw, _ = read_regular_file(path, limit=MAX_CACHE_BYTES)
        with np.load(io.BytesIO(raw), allow_pickle=False) as data:
            meta = json.loads(str(data["meta"]))
            tips = data["tips_m"]
    except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile):
        return None              # missing, empty, truncated or foreign: solve it again
    if meta.get("key") != key or tips.shape != (2, *lattice.shape, 3):
        return None
    return Workspace(lattice=lattice, load_g=load, model_hash=model.hash(), tips_m=tips,
                     cached=True)


def _write_cache(path: Path, key: str, workspace: Workspace, model: BR2Model) -> None:
    """Write atomically (temp file, then rename) so a crash never leaves a half table."""
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = {"key": key, "load_g": workspace.load_g, "model_hash": model.hash(),
            "params": model.params.to_dict(), "lattice": workspace.lattice.__dict__,
            "seconds": workspace.seconds}
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "wb") as handle:
        np.savez(handle, tips_m=workspace.tips_m, meta=np.array(json.dumps(meta)))
    os.replace(tmp, path)
