"""Gaussian exploration noise P_t (Algorithm 1, lines 2 and 5), with a linear decay.

Line 2 initialises "a random process P" every episode. The paper's process is
white Gaussian noise N(0, σ²). With ``correlation`` ρ > 0 it is an AR(1)
(discrete Ornstein-Uhlenbeck) process with the same N(0, σ²) marginal,

    n_t = ρ n_{t-1} + sqrt(1 - ρ²) σ ε_t,   ε_t ~ N(0, 1),

whose pushes last about 1 / (1 - ρ) steps, so a robot's path actually bends
(white noise on a force mostly averages out within a few steps).
"""

from __future__ import annotations

import numpy as np


class GaussianNoise:
    """Adds N(0, σ²) noise to actions; σ decays linearly from ``std_start`` to ``std_end``.

    The paper uses white N(0, 1) throughout (``decay_episodes=0``, ``correlation=0``).
    """

    def __init__(
        self,
        std_start: float,
        std_end: float,
        decay_episodes: int,
        seed: int | np.random.SeedSequence | None = None,
        correlation: float = 0.0,
    ) -> None:
        if not 0.0 <= correlation < 1.0:
            raise ValueError(f"noise correlation {correlation} must be in [0, 1)")
        self.std_start, self.std_end, self.decay_episodes = std_start, std_end, decay_episodes
        self.correlation = correlation
        self.rng = np.random.default_rng(seed)
        self.state: np.ndarray | None = None
        """The process's last value, in units of σ (None: start afresh)."""

    def reset(self) -> None:
        """Line 2: a new process for a new episode."""
        self.state = None

    def std(self, episode: float) -> float:
        """σ in episode ``episode`` (0-based; a fraction where the schedule runs over a time budget)."""
        if self.decay_episodes <= 0:
            return self.std_start
        frac = min(episode / self.decay_episodes, 1.0)
        return self.std_start + frac * (self.std_end - self.std_start)

    def sample(self, shape: tuple[int, ...]) -> np.ndarray:
        """The next value of the unit-variance process (white when correlation is 0)."""
        eps = self.rng.standard_normal(shape)
        rho = self.correlation
        if rho == 0.0 or self.state is None or self.state.shape != shape:
            self.state = eps
        else:
            self.state = rho * self.state + np.sqrt(1.0 - rho * rho) * eps
        return self.state

    def __call__(self, actions: np.ndarray, episode: int) -> np.ndarray:
        """``actions`` plus noise, clipped to the action box [-1, 1]."""
        sigma = self.std(episode)
        if sigma == 0.0:
            return np.clip(actions, -1.0, 1.0)
        return np.clip(actions + sigma * self.sample(actions.shape), -1.0, 1.0).astype(np.float32)
