"""The paper's figures: reward curves (Fig. 1B) and trajectories (Fig. 2).

- :func:`plot_reward_curves`: cumulative reward per episode for several runs
  on one axis, averaged over every 5 episodes and smoothed with a
  Savitzky-Golay filter, as in the paper's section 4.
- :func:`plot_trajectories`: the robots' paths over the arcs and obstacles of
  one layout.

Matplotlib runs headless (Agg); nothing here needs a display.
"""

from __future__ import annotations

import csv
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from weldcell.errors import OptionError


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


ROBOT_COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:olive")


def read_returns(metrics_csv: str | os.PathLike, column: str = "return_total") -> np.ndarray:
    """Per-episode values of ``column`` from a run's metrics.csv (or a run folder)."""
    path = Path(metrics_csv)
    if path.is_dir():
        path = path / "metrics.csv"
    if not path.is_file():
        raise OptionError(f"{path}: no such metrics file; pass a run folder written by `weldcell train`")
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows or column not in rows[0]:
        raise OptionError(f"{path}: has no '{column}' column (or no rows); is it a weldcell metrics.csv?")
    return np.array([float(r[column]) for r in rows])


def block_mean(values: np.ndarray, block: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """Mean over every ``block`` consecutive episodes -> (episode at block end, means); a partial tail block is dropped."""
    values = np.asarray(values, float)
    n = len(values) // block
    if n == 0:
        return np.array([len(values)], float), np.array([values.mean()]) if len(values) else np.array([])
    means = values[: n * block].reshape(n, block).mean(axis=1)
    return (np.arange(n) + 1.0) * block, means


def savgol_smooth(values: np.ndarray, window: int = 21, polyorder: int = 3) -> np.ndarray:
    """Savitzky-Golay smoothing; the window shrinks (odd, > polyorder) for short series."""
    from scipy.signal import savgol_filter

    values = np.asarray(values, float)
    n = len(values)
    window = min(window, n if n % 2 else n - 1)
    if window <= polyorder:
        return values.copy()
    return savgol_filter(values, window, polyorder)


def plot_reward_curves(
    curves: Mapping[str, np.ndarray],
    out: str | os.PathLike,
    block: int = 5,
    window: int = 21,
    title: str = "Cumulative reward per episode",
) -> Path:
    """Fig. 1B style: one line per run, mean over every ``block`` episodes, Savitzky-Golay smoothed."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=120)
    for k, (label, returns) in enumerate(curves.items()):
        x, means = block_mean(returns, block)
        color = f"C{k}"
        ax.plot(x, means, color=color, alpha=0.25, linewidth=0.8)
        ax.plot(x, savgol_smooth(means, window), color=color, linewidth=2.0, label=label)
    ax.set_xlabel("episode")
    ax.set_ylabel(f"cumulative reward (mean of {block} episodes)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    return _save(fig, out)


def plot_trajectories(
    scene,
    trajectory: np.ndarray,
    out: str | os.PathLike,
    title: str = "",
    robot_names: Sequence[str] | None = None,
) -> Path:
    """Fig. 2 style: each robot's path (T+1, n, 2) over the arcs and obstacles of ``scene``."""
    plt = _pyplot()
    from matplotlib.patches import Circle, Rectangle

    trajectory = np.asarray(trajectory, float)
    if trajectory.ndim != 3 or trajectory.shape[1] != len(scene.robots) or trajectory.shape[2] != 2:
        raise OptionError(
            f"trajectory has shape {trajectory.shape}; expected (steps+1, {len(scene.robots)}, 2) for {scene.label}"
        )
    names = list(robot_names or [r.name for r in scene.robots])
    fig, ax = plt.subplots(figsize=(5.6, 5.6), dpi=120)
    ax.add_patch(Rectangle((-1, -1), 2, 2, fill=False, edgecolor="0.3", linewidth=1.5))
    for o in scene.obstacles:
        ax.add_patch(Circle(tuple(o.center), o.radius_m, facecolor="0.55", edgecolor="0.2", zorder=2))
    for a in scene.arcs:
        ax.plot([a.start[0], a.end[0]], [a.start[1], a.end[1]], color="k", linewidth=4, alpha=0.35, solid_capstyle="round", zorder=1)
        ax.plot(*a.start, marker="o", color="k", markersize=4, zorder=3)
        mid = (np.asarray(a.start) + np.asarray(a.end)) / 2
        ax.annotate(f"arc {a.name}", mid, textcoords="offset points", xytext=(6, 6), fontsize=8)
    for i, name in enumerate(names):
        color = ROBOT_COLORS[i % len(ROBOT_COLORS)]
        path = trajectory[:, i]
        ax.plot(path[:, 0], path[:, 1], color=color, linewidth=1.6, label=name, zorder=4)
        ax.plot(*path[0], marker="s", color=color, markersize=7, zorder=5)
        ax.plot(*path[-1], marker="*", color=color, markersize=10, zorder=5)
    ax.set_xlim(-1.05, 1.05)
    ax.set_ylim(-1.05, 1.05)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title or scene.label, fontsize=9)
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.2)
    return _save(fig, out)


def _save(fig, out) -> Path:
    """Lay out, write (creating the folder) and close a figure; returns the path."""
    plt = _pyplot()
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return out
