"""Gaussian exploration noise P_t (Algorithm 1, lines 2 and 5), with a linear decay."""

from __future__ import annotations

import numpy as np


class GaussianNoise:
    """Adds N(0, σ²) to actions; σ decays linearly from ``std_start`` to ``std_end``.

    The paper uses N(0, 1) throughout (``decay_episodes=0``).
    """

    def __init__(self, std_start: float, std_end: float, decay_episodes: int, seed: int | np.random.SeedSequence | None = None) -> None:
        self.std_start, self.std_end, self.decay_episodes = std_start, std_end, decay_episodes
        self.rng = np.random.default_rng(seed)

    def std(self, episode: int) -> float:
        """σ in episode ``episode`` (0-based)."""
        if self.decay_episodes <= 0:
            return self.std_start
        frac = min(episode / self.decay_episodes, 1.0)
        return self.std_start + frac * (self.std_end - self.std_start)

    def __call__(self, actions: np.ndarray, episode: int) -> np.ndarray:
        """``actions`` plus noise, clipped to the action box [-1, 1]."""
        sigma = self.std(episode)
        if sigma == 0.0:
            return np.clip(actions, -1.0, 1.0)
        return np.clip(actions + sigma * self.rng.standard_normal(actions.shape), -1.0, 1.0).astype(np.float32)
