"""Figures of the paper drawn from our own model: Fig. 2 (half workspace) and Fig. 5 (load).

Matplotlib with the Agg backend: figures are files, never windows, so this runs headless in CI.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (backend first)
import numpy as np  # noqa: E402

from br2lab.physics.workspace import Workspace  # noqa: E402

CM = 100.0


def _manifold(ax, workspace: Workspace, half: int = 0, color="tab:blue", alpha=0.35, label=None):
    """The tips of one half as a surface over the (bend, rot) lattice, in centimetres."""
    tips = workspace.tips_m[half] * CM
    ax.plot_surface(tips[..., 0], tips[..., 1], tips[..., 2], color=color, alpha=alpha,
                    linewidth=0.2, edgecolor=color, shade=False)
    if label:
        ax.plot([], [], color=color, label=label)


def _label(ax, title: str) -> None:
    ax.set_title(title)
    ax.set_xlabel("x (cm)")
    ax.set_ylabel("y (cm)")
    ax.set_zlabel("z (cm)")


def _save(fig, path: str | Path) -> Path:
    """Lay out, write (creating the folder) and close a figure; the path written."""
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _outline(tips: np.ndarray) -> list[np.ndarray]:
    """The edges of a half workspace: rot at 0 and at its limit over bending, and bending at its
    limit over rot (the bottom edge, no bending, is one point)."""
    return [tips[:, 0], tips[:, -1], tips[-1, :]]


def plot_workspace_figures(workspaces: Mapping[float, Workspace], path: str | Path) -> Path:
    """Fig. 2 (the unloaded half workspace) beside Fig. 5 (its attenuation with tip load).

    Fig. 5 draws each load's workspace as its outline, in 3D and seen from the side (x, z), so
    the loads do not hide one another as stacked translucent surfaces would."""
    loads = sorted(workspaces)
    fig = plt.figure(figsize=(18, 6))
    ax2 = fig.add_subplot(1, 3, 1, projection="3d")
    base = workspaces[loads[0]]
    _manifold(ax2, base, color="tab:blue", alpha=0.45)
    _label(ax2, f"Fig. 2: half workspace (bend, rot1), {base.load_g:g} g")
    ax5 = fig.add_subplot(1, 3, 2, projection="3d")
    side = fig.add_subplot(1, 3, 3)
    colors = plt.cm.plasma(np.linspace(0.0, 0.85, len(loads)))
    for load, color in zip(loads, colors):
        for k, edge in enumerate(_outline(workspaces[load].tips_m[0] * CM)):
            label = f"{load:g} g" if k == 0 else None
            ax5.plot(edge[:, 0], edge[:, 1], edge[:, 2], color=color, lw=1.8, label=label)
            side.plot(edge[:, 0], edge[:, 2], color=color, lw=1.8, label=label)
    _label(ax5, "Fig. 5: the workspace's outline per tip load")
    ax5.legend(loc="upper left")
    side.set_title("Fig. 5, side view: the reach shrinks and drops with load")
    side.set_xlabel("x (cm)")
    side.set_ylabel("z (cm)")
    side.set_aspect("equal")
    side.grid(alpha=0.3)
    side.legend(loc="lower right")
    for ax in (ax2, ax5):
        ax.view_init(elev=18, azim=-60)
    return _save(fig, path)


def plot_trajectories(workspace: Workspace, trajectories, path: str | Path) -> Path:
    """Fig. 3: the policy's path (red) through each five-waypoint trajectory on the workspace.

    ``trajectories``: per trajectory, the legs of ``br2lab.learning.evaluation.trajectory_legs``.
    """
    fig = plt.figure(figsize=(6.5 * len(trajectories), 6))
    tips = workspace.tips_m[0] * CM
    for k, legs in enumerate(trajectories):
        ax = fig.add_subplot(1, len(trajectories), k + 1, projection="3d")
        _manifold(ax, workspace, color="tab:blue", alpha=0.18)
        for n, leg in enumerate(legs, start=1):
            path_idx = np.asarray(leg["path"])
            pts = tips[path_idx[:, 0], path_idx[:, 1]]
            ax.plot(pts[:, 0], pts[:, 1], pts[:, 2], color="red", lw=1.6, marker=".", ms=4)
            wp = tips[leg["waypoint"][0], leg["waypoint"][1]]
            ax.scatter(*wp, color="black", s=25, depthshade=False)
            ax.text(*wp, f" {n}", fontsize=10)
        steps = sum(leg["steps"] for leg in legs)
        _label(ax, f"Fig. 3 ({'ab'[k]}): trajectory {k + 1}, {steps} transitions")
        ax.view_init(elev=18, azim=-60)
    return _save(fig, path)


def plot_adaptive_steps(trajectories, path: str | Path) -> Path:
    """Fig. 4: transitions per leg with fixed smallest steps (blue: the exact optimum with one
    lattice step per action) against the policy's 12 adaptive actions (red), beside the exact
    12-action optimum (grey), each its own bar so none hides another."""
    fig, axes = plt.subplots(1, len(trajectories), figsize=(6 * len(trajectories), 4),
                             squeeze=False)
    for k, (ax, legs) in enumerate(zip(axes[0], trajectories)):
        x = np.arange(1, len(legs) + 1)
        fixed = [leg["fixed_optimal_steps"] for leg in legs]
        adaptive = [leg["steps"] for leg in legs]
        ax.bar(x - 0.27, fixed, width=0.27, color="tab:blue",
               label="fixed smallest steps (fewest one-step moves)")
        ax.bar(x, adaptive, width=0.27, color="tab:red", label="policy, 12 adaptive actions")
        ax.bar(x + 0.27, [leg["optimal_steps"] for leg in legs], width=0.27, color="0.6",
               label="optimum, 12 adaptive actions")
        for xi, leg in zip(x, legs):  # final error of the leg, red where it missed 1 cm
            ax.text(xi, leg["steps"], f"{leg['error_cm']:.1f}", ha="center", va="bottom",
                    fontsize=7, color="black" if leg["error_cm"] <= 1.0 else "red")
        ax.set_xticks(x, [f"{i}" for i in x])
        ax.set_xlabel("leg (to waypoint); numbers: final error (cm)")
        ax.set_ylabel("transitions")
        ax.set_title(f"Fig. 4 ({'ab'[k]}): trajectory {k + 1}: {sum(fixed)} fixed vs "
                     f"{sum(adaptive)} adaptive")
        ax.legend(fontsize=8)
    return _save(fig, path)
