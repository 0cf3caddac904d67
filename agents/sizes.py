"""Training on a distribution of cell sizes (``weldcell train --scene random:2-4,2-8,0-4 --arch entity``).

An env holds cells of one size (its MuJoCo models and arrays have n robots, m arcs, k obstacles), and
the replay buffer holds rows of one width. So a run over a range of sizes:

- collects each round (B episodes side by side) in the vector env of one size, drawn per round from the
  range with the run's seed (:meth:`CellSizes.size_of_round`; the same round always gets the same size,
  so ``--resume`` continues as the uninterrupted run would), every episode on a fresh layout from the
  training split of generator seeds (``weldcell.generator.TRAIN_LAYOUT_SEEDS``);
- stores every row padded to the range's largest size (:func:`pad_rows`): the cell's blocks first, the
  slots it lacks zero, then m + n presence flags (``agents.entity.Layout`` with ``padded``). A neighbour or
  obstacle slot of zeros is invisible already; the flags mask the arc slots and the robots a cell lacks
  out of the attention, and the learner leaves the missing robots out of every loss;
- evaluates on a fixed set of sizes spread over the range (:attr:`CellSizes.eval_sizes`), the same
  layouts every time, so scores compare across checkpoints.

The entity networks have no weight that depends on the size, so the policy that comes out acts on the
cell's own, unpadded rows of any size (``agents.policy.MADDPGPolicy``).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

import weldcell
from agents.entity import Layout
from weldcell.generator import LayoutRange
from weldcell.observations import observation_layout

EVAL_SIZES = 6
"""Sizes of the range the training evaluations cover (spread evenly over its sizes, smallest and largest included)."""


def pad_rows(obs: np.ndarray, source: Layout, target: Layout) -> np.ndarray:
    """Observations (..., n, d) of a cell of ``source``'s size -> (..., N, D) rows of the padded ``target``.

    Robot i's blocks keep their order: itself, its m arcs in the first m arc slots, its n - 1 neighbours in
    the first n - 1 neighbour slots (robot i's neighbours in index order are the same robots in either
    size, as i < n), its k obstacles in the first k obstacle slots; the rest is zero, then the presence flags.
    """
    lead, (n, m, k) = obs.shape[:-2], (source.n_robots, source.n_arcs, source.n_obstacles)
    if not target.padded or n > target.n_robots or m > target.n_arcs or k > target.n_obstacles:
        raise ValueError(f"cannot pad rows of {n} robots, {m} arcs and {k} obstacles into {target}")
    out = np.zeros((*lead, target.n_robots, target.row_size), np.float32)
    src = observation_layout(n, m, k)
    dst = observation_layout(target.n_robots, target.n_arcs, target.n_obstacles)
    for name in ("self", "arcs", "neighbours", "obstacles"):
        width = src[name].stop - src[name].start
        out[..., :n, dst[name].start : dst[name].start + width] = obs[..., src[name]]
    tail = dst["obstacles"].stop
    out[..., tail : tail + m] = 1.0  # arcs there
    out[..., tail + target.n_arcs : tail + target.n_arcs + n] = 1.0  # robots there
    return out


def pad_robots(values: np.ndarray, n_robots: int) -> np.ndarray:
    """Per-robot values (B, n, ...) -> (B, N, ...) with zeros for the robots a cell lacks (actions, rewards, masks)."""
    out = np.zeros((values.shape[0], n_robots, *values.shape[2:]), values.dtype)
    out[:, : values.shape[1]] = values
    return out


class CellSizes:
    """The vector envs of a range's sizes (built when first drawn), the round-to-size draw and the padded layout."""

    def __init__(self, layouts: LayoutRange, num_envs: int, task_options: Mapping[str, Any], seed: int) -> None:
        self.layouts, self.num_envs, self.task_options, self.seed = layouts, int(num_envs), dict(task_options), int(seed)
        self.sizes = layouts.sizes
        """Every (n, m, k) of the range, in order."""
        self.layout = Layout(*layouts.largest, padded=True)
        """The rows the learner and its buffer hold."""
        picks = np.unique(np.linspace(0, len(self.sizes) - 1, min(EVAL_SIZES, len(self.sizes))).round().astype(int))
        self.eval_sizes = [self.sizes[i] for i in picks]
        """The sizes the training evaluations run on."""
        self._envs: dict[tuple[tuple[int, int, int], int, str], Any] = {}

    def size_of_round(self, episode: int) -> tuple[int, int, int]:
        """The size of the round whose first episode is ``episode`` (0-based): uniform over the range, seeded by (seed, episode)."""
        draw = np.random.SeedSequence([self.seed, episode, 0x5123]).generate_state(1)[0]
        return self.sizes[int(draw) % len(self.sizes)]

    def env(self, size: tuple[int, int, int], num_envs: int | None = None, task_options: Mapping[str, Any] | None = None,
            tag: str = "train") -> Any:
        """The vector env (``autoreset_mode="disabled"``) of cells of ``size``, each episode on a fresh layout."""
        b = self.num_envs if num_envs is None else int(num_envs)
        key = (tuple(size), b, tag)
        if key not in self._envs:
            n, m, k = size
            options = self.task_options if task_options is None else dict(task_options)
            self._envs[key] = weldcell.vector_env(f"random:{n},{m},{k}", num_envs=b, autoreset_mode="disabled", seed=self.seed, **options)
        return self._envs[key]

    def agents(self) -> list[str]:
        """The robot names of a padded row, robot_0 .. robot_{N-1} (every generated cell names its robots so)."""
        return [f"robot_{i}" for i in range(self.layout.n_robots)]
