"""A preallocated replay buffer D of joint transitions (Algorithm 1, line 8).

Storage is fixed at construction (numpy arrays of ``capacity`` rows); once it
is full the oldest transition is overwritten. Sampling is uniform over the
stored rows (line 11).
"""

from __future__ import annotations

import json
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from weldcell.errors import CheckpointError


@dataclass
class Batch:
    """A minibatch of S joint transitions as tensors (N robots)."""

    obs: torch.Tensor
    """Observations x = (o_1..o_N), shape (S, N, obs_dim)."""
    actions: torch.Tensor
    """Actions a_1..a_N actually taken (with noise), shape (S, N, act_dim)."""
    rewards: torch.Tensor
    """Per-robot rewards r_i, shape (S, N)."""
    next_obs: torch.Tensor
    """Next observations x', shape (S, N, obs_dim)."""
    terminated: torch.Tensor
    """1.0 where x' is terminal (every arc welded): the TD target stops bootstrapping, shape (S,)."""
    truncated: torch.Tensor
    """1.0 where the time limit cut the episode after x'; the target still bootstraps, shape (S,)."""


class ReplayBuffer:
    """Fixed-size ring buffer of (x, a, r, x', terminated, truncated)."""

    _FIELDS = ("obs", "actions", "rewards", "next_obs", "terminated", "truncated")

    def __init__(self, capacity: int, n_agents: int, obs_dim: int, act_dim: int, seed: int | np.random.SeedSequence | None = None) -> None:
        self.capacity = int(capacity)
        self.n_agents, self.obs_dim, self.act_dim = n_agents, obs_dim, act_dim
        self.obs = np.zeros((capacity, n_agents, obs_dim), np.float32)
        self.actions = np.zeros((capacity, n_agents, act_dim), np.float32)
        self.rewards = np.zeros((capacity, n_agents), np.float32)
        self.next_obs = np.zeros((capacity, n_agents, obs_dim), np.float32)
        self.terminated = np.zeros(capacity, np.float32)
        self.truncated = np.zeros(capacity, np.float32)
        self.position = 0
        """Row the next transition is written to."""
        self.size = 0
        """Number of valid rows (≤ capacity)."""
        self.rng = np.random.default_rng(seed)

    def __len__(self) -> int:
        return self.size

    def add(
        self,
        obs: np.ndarray,
        actions: np.ndarray,
        rewards: np.ndarray,
        next_obs: np.ndarray,
        terminated: bool,
        truncated: bool,
    ) -> None:
        """Store one joint transition; arrays are (N, obs_dim), (N, act_dim), (N,), (N, obs_dim)."""
        i = self.position
        self.obs[i] = obs
        self.actions[i] = actions
        self.rewards[i] = rewards
        self.next_obs[i] = next_obs
        self.terminated[i] = float(terminated)
        self.truncated[i] = float(truncated)
        self.position = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample_indices(self, batch_size: int) -> np.ndarray:
        """Row indices drawn uniformly (with replacement) from the stored transitions."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        return self.rng.integers(0, self.size, size=batch_size)

    def sample(self, batch_size: int, device: torch.device | str = "cpu") -> Batch:
        """A uniform minibatch of ``batch_size`` transitions as tensors on ``device``."""
        idx = self.sample_indices(batch_size)
        return Batch(*(torch.as_tensor(getattr(self, name)[idx], device=device) for name in self._FIELDS))

    # --- persistence (for --resume) ---
    def save(self, path: str | os.PathLike) -> None:
        """Write the buffer to ``path`` (.npz) atomically: a temp file, then os.replace."""
        path = Path(path)
        n = self.size
        arrays = {name: getattr(self, name)[:n] for name in self._FIELDS}
        if n == self.capacity:  # full ring: store in age order so loading needs no position
            order = np.roll(np.arange(n), -self.position)
            arrays = {k: v[order] for k, v in arrays.items()}
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as f:
                np.savez(f, capacity=self.capacity, rng=np.array(json.dumps(self.rng.bit_generator.state)), **arrays)
            os.replace(tmp, path)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise

    def load(self, path: str | os.PathLike) -> None:
        """Restore a buffer written by :meth:`save` (into this buffer's capacity)."""
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {name: data[name] for name in self._FIELDS}
                rng_state = str(data["rng"])
        except (OSError, KeyError, ValueError) as exc:
            raise CheckpointError(
                f"replay buffer {path}: cannot be read ({exc}); delete it to resume without the buffer"
            ) from None
        n = len(arrays["obs"])
        if arrays["obs"].shape[1:] != self.obs.shape[1:] or arrays["actions"].shape[1:] != self.actions.shape[1:]:
            raise CheckpointError(
                f"replay buffer {path}: shapes {arrays['obs'].shape[1:]} do not match this scene's "
                f"{self.obs.shape[1:]}; delete it or resume on the scene it was trained on"
            )
        keep = min(n, self.capacity)
        for name, values in arrays.items():
            getattr(self, name)[:keep] = values[n - keep :]
        self.size = keep
        self.position = keep % self.capacity
        self.rng.bit_generator.state = json.loads(rng_state)
