"""The paper's figures: reward curves (Fig. 1B) and trajectories (Fig. 2).

- :func:`plot_reward_curves`: cumulative reward per episode for several runs
  on one axis, averaged over every 5 episodes and smoothed with a
  Savitzky-Golay filter, as in the paper's section 4.
- :func:`plot_trajectories`: the robots' paths over the arcs and obstacles of
  one layout.

Matplotlib runs headless (Agg); nothing here needs a display. Each robot is
drawn in its colour from the scene XML (:func:`weldcell.render.robot_colours`),
the colour its trail and marker have in the video.
"""

from __future__ import annotations

import csv
import os
import textwrap
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from weldcell.errors import OptionError

if TYPE_CHECKING:
    from weldcell.scene import Scene


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


# Formats matplotlib's Agg backend writes, by file suffix.
FIGURE_SUFFIXES = (".png", ".pdf", ".svg", ".jpg", ".jpeg", ".eps", ".ps", ".tif", ".tiff", ".webp")


def scene_stem(scene: str | os.PathLike) -> str:
    """A short name for file names: the file stem of an MJCF path, else the bundled name itself."""
    scene = str(scene)
    return Path(scene).stem if scene.endswith(".xml") else scene


def scene_robot_colours(scene: Scene) -> list[tuple[float, float, float, float]]:
    """Each robot's RGBA (0..1) from the scene XML, in robot order: the colours of the video."""
    from weldcell.render import robot_colours

    return [tuple(float(c) for c in rgba) for rgba in robot_colours(scene.compile())]  # type: ignore[misc]


def scene_obstacle_colour(scene: Scene) -> tuple[float, float, float]:
    """The first obstacle's RGB (0..1) from the scene XML (its colour in the video); grey if none."""
    import mujoco

    from weldcell.render import geom_colour

    model = scene.compile()
    for o in scene.obstacles:
        geom = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, o.name)
        rgb = geom_colour(model, geom) if geom >= 0 else None
        if rgb is not None:
            return rgb
    return (0.55, 0.55, 0.55)


def check_figure_path(out: str | os.PathLike, option: str = "--out") -> Path:
    """Raise OptionError unless a figure can be written at ``out`` (known suffix, writable folder)."""
    from weldcell.render import check_output_folder

    out = Path(out)
    if out.suffix.lower() not in FIGURE_SUFFIXES:
        raise OptionError(
            f"{option} {out}: a figure needs one of the suffixes {', '.join(FIGURE_SUFFIXES)}; "
            f"e.g. {out.with_suffix('.png').name}"
        )
    folder = out.parent
    if not folder.exists():
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OptionError(f"{option} {out}: cannot create folder {folder} ({exc.strerror or exc}); pick a writable path") from None
    check_output_folder(out, option)
    return out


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
    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=120, layout="constrained")
    for k, (label, returns) in enumerate(curves.items()):
        x, means = block_mean(returns, block)
        color = f"C{k}"
        ax.plot(x, means, color=color, alpha=0.25, linewidth=0.8)
        ax.plot(x, savgol_smooth(means, window), color=color, linewidth=2.0, label=label)
    ax.set_xlabel("episode")
    ax.set_ylabel(f"cumulative reward (mean of {block} episodes)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    return _save(fig, out)


def plot_trajectories(
    scene: Scene,
    trajectory: np.ndarray,
    out: str | os.PathLike,
    title: str = "",
    robot_names: Sequence[str] | None = None,
    robot_colours: Sequence[Sequence[float]] | None = None,
) -> Path:
    """Fig. 2 style: each robot's path (T+1, n, 2) over the arcs and obstacles of ``scene``.

    Robots keep their video colours (``robot_colours``, default: from the scene
    XML). The legend sits outside the cell, on the right, and explains the
    start (square) and end (star) markers, the seams and the obstacles.
    """
    plt = _pyplot()
    from matplotlib.lines import Line2D
    from matplotlib.patches import Circle, Rectangle

    trajectory = np.asarray(trajectory, float)
    if trajectory.ndim != 3 or trajectory.shape[1] != len(scene.robots) or trajectory.shape[2] != 2:
        raise OptionError(
            f"trajectory has shape {trajectory.shape}; expected (steps+1, {len(scene.robots)}, 2) for {scene.label}"
        )
    names = list(robot_names or [r.name for r in scene.robots])
    colours = list(robot_colours or scene_robot_colours(scene))
    obstacle_rgb = scene_obstacle_colour(scene)
    # Constrained layout makes room for the wrapped title and the outside legend.
    fig, ax = plt.subplots(figsize=(7.4, 5.6), dpi=120, layout="constrained")
    ax.add_patch(Rectangle((-1, -1), 2, 2, fill=False, edgecolor="0.3", linewidth=1.5))
    for o in scene.obstacles:
        ax.add_patch(Circle(tuple(o.center), o.radius_m, facecolor=obstacle_rgb, edgecolor="0.25", alpha=0.85, zorder=2))
    for a in scene.arcs:
        ax.plot([a.start[0], a.end[0]], [a.start[1], a.end[1]], color="k", linewidth=4, alpha=0.35, solid_capstyle="round", zorder=1)
        ax.plot(*a.start, marker="o", color="k", markersize=4, zorder=3)
        mid = (np.asarray(a.start) + np.asarray(a.end)) / 2
        ax.annotate(f"arc {a.name}", mid, textcoords="offset points", xytext=(6, 6), fontsize=8)
    for i, name in enumerate(names):
        color = tuple(colours[i][:3]) if i < len(colours) else f"C{i}"
        path = trajectory[:, i]
        ax.plot(path[:, 0], path[:, 1], color=color, linewidth=1.6, label=name, zorder=4)
        ax.plot(*path[0], marker="s", color=color, markersize=7, linestyle="none", zorder=5)
        ax.plot(*path[-1], marker="*", color=color, markersize=11, markeredgecolor="k", markeredgewidth=0.5, linestyle="none", zorder=5)
    ax.set_xlim(-1.05, 1.05)
    ax.set_ylim(-1.05, 1.05)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(textwrap.fill(title or scene.label, 70), fontsize=9)
    ax.grid(alpha=0.2)
    key = [
        Line2D([], [], marker="s", color="0.35", markersize=7, linestyle="none", label="start"),
        Line2D([], [], marker="*", color="0.35", markersize=11, markeredgecolor="k", markeredgewidth=0.5, linestyle="none", label="end"),
        Line2D([], [], color="k", alpha=0.35, linewidth=4, label="seam (arc)"),
        Line2D([], [], marker="o", color="k", markersize=4, linestyle="none", label="arc start"),
        Line2D([], [], marker="o", color=obstacle_rgb, markeredgecolor="0.25", markersize=10, linestyle="none", label="obstacle"),
    ]
    handles, _ = ax.get_legend_handles_labels()
    ax.legend(handles=handles + key, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0, fontsize=8, frameon=False)
    return _save(fig, out)


def _save(fig, out) -> Path:
    """Lay out, write (creating the folder) and close a figure; returns the path.

    An unwritable path or an unknown format is an OptionError (one line), not a traceback.
    """
    plt = _pyplot()
    try:
        if fig.get_layout_engine() is None:
            fig.tight_layout()
        out = check_figure_path(out)
        fig.savefig(out)
    except (OSError, ValueError) as exc:
        if isinstance(exc, OptionError):
            raise
        raise OptionError(f"--out {out}: cannot write the figure ({' '.join(str(exc).split())}); pick a writable .png path") from None
    finally:
        plt.close(fig)
    return out


def plot_eval_curves(
    curves: Mapping[str, tuple[np.ndarray, np.ndarray]],
    out: str | os.PathLike,
    target: float | None = 0.9,
    xlabel: str = "training wall-clock (min)",
    ylabel: str = "evaluation success rate",
    title: str = "Evaluations during training",
) -> Path:
    """One line per run of (x, rate in [0, 1]) points, e.g. eval.csv's success_rate against wall-clock, with a dashed ``target`` line."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=120, layout="constrained")
    for k, (label, (x, y)) in enumerate(curves.items()):
        ax.plot(np.asarray(x, float), 100 * np.asarray(y, float), color=f"C{k % 10}", linewidth=1.4, marker=".", markersize=4, label=label)
    if target is not None:
        ax.axhline(100 * target, color="0.3", linestyle="--", linewidth=1.0, label=f"{target:.0%}")
    ax.set_ylim(-3, 103)
    ax.margins(x=0.03)
    ax.set_xlim(left=0)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(f"{ylabel} (%)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8, ncols=2)
    return _save(fig, out)
