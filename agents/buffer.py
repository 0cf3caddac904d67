"""A preallocated replay buffer D of joint transitions (Algorithm 1, line 8).

Storage is fixed at construction (numpy arrays of ``capacity`` rows); once it
is full the oldest transition is overwritten. Sampling is uniform over the
stored rows (line 11).

For a run folder that survives crashes: :meth:`ReplayBuffer.mark` and
:meth:`ReplayBuffer.rollback` undo an episode cut short by Ctrl-C, and a
saved buffer carries a ``generation`` id that its checkpoint records, so
``--resume`` can prove that the two belong together.
"""

from __future__ import annotations

import json
import os
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from weldcell.errors import CheckpointError


_MASKS = ("acting", "next_acting")
_OPTIONAL = (*_MASKS, "horizon", "costs", "demo", "expert")
"""Fields a buffer saved before they existed lacks; each defaults to ones (every action applied, one-step returns),
``costs``, ``demo`` and ``expert`` to zeros (no contact cost stored, no demonstration rows)."""


@dataclass
class Batch:
    """A minibatch of S joint transitions as tensors (N robots)."""

    obs: torch.Tensor
    """Observations x = (o_1..o_N), shape (S, N, obs_dim)."""
    actions: torch.Tensor
    """Actions a_1..a_N as applied (with noise, clipped; zero for a welding robot), shape (S, N, act_dim)."""
    rewards: torch.Tensor
    """Per-robot rewards r_i, shape (S, N)."""
    next_obs: torch.Tensor
    """Next observations x', shape (S, N, obs_dim)."""
    terminated: torch.Tensor
    """1.0 where x' is terminal (every arc welded): the TD target stops bootstrapping, shape (S,)."""
    truncated: torch.Tensor
    """1.0 where the time limit cut the episode after x'; the target still bootstraps, shape (S,)."""
    acting: torch.Tensor | None = None
    """1.0 where robot i's action was applied; 0.0 where it was welding (the env ignored it), shape (S, N); default all 1."""
    next_acting: torch.Tensor | None = None
    """1.0 where robot i's next action will be applied (it is not welding in x'), shape (S, N); default all 1."""
    horizon: torch.Tensor | None = None
    """Steps h between x and x' (n-step returns, agents.nstep): rewards is Σ_{k<h} γ^k r_{t+k} and the target
    bootstraps with γ^h; shape (S,), default all 1 (Algorithm 1's one-step transition)."""
    costs: torch.Tensor | None = None
    """The collision part k3 r_c of ``rewards`` (eq. 5 weighted; summed like it over the horizon), shape (S, N),
    default all 0: the contact multiplier (``TrainConfig.contact_multiplier_step``) rescales it at update time."""
    demo: torch.Tensor | None = None
    """1.0 where the row comes from a demonstration episode (``TrainConfig.demo_episodes``), shape (S,), default all 0."""
    expert: torch.Tensor | None = None
    """The demonstrator's own action at x, before the episode's noise (zero in other rows), shape (S, N, act_dim),
    default all 0: the target of the behaviour-cloning term (``TrainConfig.demo_bc_weight``)."""

    def __post_init__(self) -> None:
        for name in _MASKS:
            if getattr(self, name) is None:
                setattr(self, name, torch.ones_like(self.rewards))
        if self.horizon is None:
            self.horizon = torch.ones_like(self.terminated)
        if self.costs is None:
            self.costs = torch.zeros_like(self.rewards)
        if self.demo is None:
            self.demo = torch.zeros_like(self.terminated)
        if self.expert is None:
            self.expert = torch.zeros_like(self.actions)


class ReplayBuffer:
    """Fixed-size ring buffer of (x, a, r, x', terminated, truncated, acting, next_acting, horizon, costs, demo, expert)."""

    _FIELDS = ("obs", "actions", "rewards", "next_obs", "terminated", "truncated", "acting", "next_acting", "horizon", "costs", "demo", "expert")

    def __init__(self, capacity: int, n_agents: int, obs_dim: int, act_dim: int, seed: int | np.random.SeedSequence | None = None) -> None:
        self.capacity = int(capacity)
        self.n_agents, self.obs_dim, self.act_dim = n_agents, obs_dim, act_dim
        self.obs = np.zeros((capacity, n_agents, obs_dim), np.float32)
        self.actions = np.zeros((capacity, n_agents, act_dim), np.float32)
        self.rewards = np.zeros((capacity, n_agents), np.float32)
        self.next_obs = np.zeros((capacity, n_agents, obs_dim), np.float32)
        self.terminated = np.zeros(capacity, np.float32)
        self.truncated = np.zeros(capacity, np.float32)
        self.acting = np.ones((capacity, n_agents), np.float32)
        self.next_acting = np.ones((capacity, n_agents), np.float32)
        self.horizon = np.ones(capacity, np.float32)
        self.costs = np.zeros((capacity, n_agents), np.float32)
        self.demo = np.zeros(capacity, np.float32)
        self.expert = np.zeros((capacity, n_agents, act_dim), np.float32)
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
        acting: np.ndarray | None = None,
        next_acting: np.ndarray | None = None,
    ) -> None:
        """Store one joint transition; arrays are (N, obs_dim), (N, act_dim), (N,), (N, obs_dim), (N,), (N,) (default: all acting)."""
        self.add_batch(
            obs[None], actions[None], np.asarray(rewards)[None], next_obs[None], np.array([terminated]), np.array([truncated]),
            None if acting is None else np.asarray(acting)[None], None if next_acting is None else np.asarray(next_acting)[None],
        )

    def add_batch(
        self,
        obs: np.ndarray,
        actions: np.ndarray,
        rewards: np.ndarray,
        next_obs: np.ndarray,
        terminated: np.ndarray,
        truncated: np.ndarray,
        acting: np.ndarray | None = None,
        next_acting: np.ndarray | None = None,
        horizon: np.ndarray | None = None,
        costs: np.ndarray | None = None,
        demo: np.ndarray | None = None,
        expert: np.ndarray | None = None,
    ) -> None:
        """Store K joint transitions in order: (K, N, obs_dim), (K, N, act_dim), (K, N), (K, N, obs_dim), (K,), (K,), (K, N), (K, N), (K,), (K, N),
        (K,), (K, N, act_dim).

        ``acting`` marks the robots whose action the env applied, ``next_acting``
        those whose next action it will apply (default: every robot); ``horizon``
        is each row's number of steps from x to x' (default 1; see :class:`Batch`);
        ``costs`` the collision part of ``rewards`` (default 0); ``demo`` marks the
        rows of demonstration episodes and ``expert`` holds their demonstrator's actions (default 0).

        One fancy-indexed write per field; rows wrap around the ring, and of more
        than ``capacity`` rows only the last ``capacity`` stay (as K single adds would leave it).
        """
        k = len(obs)
        everyone = np.ones((k, self.n_agents), np.float32)
        acting = everyone if acting is None else acting
        next_acting = everyone if next_acting is None else next_acting
        horizon = np.ones(k, np.float32) if horizon is None else horizon
        costs = np.zeros((k, self.n_agents), np.float32) if costs is None else costs
        demo = np.zeros(k, np.float32) if demo is None else demo
        expert = np.zeros((k, *self.actions.shape[1:]), np.float32) if expert is None else expert
        fields = (obs, actions, rewards, next_obs, terminated, truncated, acting, next_acting, horizon, costs, demo, expert)
        mask = self.acting.shape[1:]
        shapes = (self.obs.shape[1:], self.actions.shape[1:], self.rewards.shape[1:], self.next_obs.shape[1:], (), (), mask, mask, (), mask,
                  (), self.actions.shape[1:])
        for name, values, shape in zip(self._FIELDS, fields, shapes):
            if np.shape(values) != (k, *shape):
                raise ValueError(f"replay buffer add_batch: {name} has shape {np.shape(values)}, expected {(k, *shape)}")
        skip = max(0, k - self.capacity)  # rows a full lap would overwrite at once
        idx = (self.position + skip + np.arange(k - skip)) % self.capacity
        for name, values in zip(self._FIELDS, fields):
            getattr(self, name)[idx] = values[skip:]
        self.position = (self.position + k) % self.capacity
        self.size = min(self.size + k, self.capacity)

    def sample_indices(self, batch_size: int) -> np.ndarray:
        """Row indices drawn uniformly (with replacement) from the stored transitions."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        return self.rng.integers(0, self.size, size=batch_size)

    def sample(self, batch_size: int, device: torch.device | str = "cpu", minibatches: int | None = None) -> Batch:
        """A uniform minibatch of ``batch_size`` transitions as tensors on ``device``.

        With ``minibatches=M``, M independent minibatches stacked on a leading
        axis, (M, S, ...) (one per robot, Algorithm 1 line 11). Either way one index
        tensor is drawn and every field is gathered with it; for a CUDA device the
        gathered rows are pinned and copied asynchronously.
        """
        m = 1 if minibatches is None else int(minibatches)
        idx = torch.from_numpy(self.sample_indices(batch_size * m))
        device = torch.device(device)
        fields = []
        for name in self._FIELDS:
            rows = torch.from_numpy(getattr(self, name)).index_select(0, idx)  # the numpy storage, no copy
            if minibatches is not None:
                rows = rows.view(m, batch_size, *rows.shape[1:])
            if device.type == "cuda":
                rows = rows.pin_memory().to(device, non_blocking=True)
            elif device.type != "cpu":
                rows = rows.to(device)
            fields.append(rows)
        return Batch(*fields)

    # --- rolling back an unfinished episode (Ctrl-C, SIGTERM) ---
    def mark(self, rows: int) -> "BufferMark":
        """Remember the state before at most ``rows`` more :meth:`add` calls, for :meth:`rollback`.

        Only the rows those adds could overwrite (in a full ring) are copied, so a
        mark costs ``rows`` transitions, not the buffer.
        """
        rows = min(int(rows), self.capacity)
        idx = (self.position + np.arange(rows)) % self.capacity
        idx = idx[idx < self.size]  # rows not yet written need no copy
        saved = {name: getattr(self, name)[idx].copy() for name in self._FIELDS}
        return BufferMark(self.position, self.size, idx, saved, self.rng.bit_generator.state)

    def rollback(self, mark: "BufferMark") -> None:
        """Undo every add and sample since ``mark`` (which must cover the adds made since)."""
        for name, values in mark.saved.items():
            getattr(self, name)[mark.indices] = values
        self.position, self.size = mark.position, mark.size
        self.rng.bit_generator.state = mark.rng_state

    # --- persistence (for --resume) ---
    def save(self, path: str | os.PathLike, generation: str | None = None, before_replace: Callable[[], None] | None = None) -> dict[str, Any]:
        """Write the buffer to ``path`` (.npz) atomically; returns its identity (see :meth:`identity`).

        ``generation`` (default: a fresh random id) is shared with the checkpoint written next, so that
        ``--resume`` can tell whether the two belong together. The ring is stored
        as it lies (rows and write position), without a reordered copy: no second
        buffer in memory, and a restored buffer samples exactly as the saved one.
        ``before_replace`` runs after the temp file is complete, before it replaces ``path``.
        """
        from agents.checkpoint import atomic_write

        n = self.size
        arrays = {name: getattr(self, name)[:n] for name in self._FIELDS}
        generation = uuid.uuid4().hex if generation is None else generation
        identity = {"generation": str(generation), "size": n, "position": self.position}
        meta = {
            "capacity": self.capacity,
            "size": n,
            "position": self.position,
            "generation": np.array(identity["generation"]),
            "rng": np.array(json.dumps(self.rng.bit_generator.state)),
        }
        atomic_write(Path(path), lambda f: np.savez(f, **meta, **arrays), before_replace=before_replace)
        return identity

    @staticmethod
    def identity(path: str | os.PathLike) -> dict[str, Any]:
        """The {generation, size, position} of a saved buffer, reading only those entries.

        A file that is not a complete buffer (zero bytes, truncated, foreign)
        raises a one-line CheckpointError naming it.
        """
        try:
            with np.load(path, allow_pickle=False) as data:
                generation = str(data["generation"]) if "generation" in data.files else None
                size = int(data["size"]) if "size" in data.files else None
                position = int(data["position"]) if "position" in data.files else None
        except Exception as exc:  # EOFError, BadZipFile, OSError, ValueError, KeyError: all mean "damaged"
            raise CheckpointError(f"replay buffer {path}: cannot be read ({_reason(exc)}); it is damaged") from None
        return {"generation": generation, "size": size, "position": position}

    def load(self, path: str | os.PathLike) -> dict[str, Any]:
        """Restore a buffer written by :meth:`save`; returns its identity.

        Every problem (zero bytes, a truncated file, a CRC error in the data,
        other shapes) is one CheckpointError line naming the file.
        """
        try:
            with np.load(path, allow_pickle=False) as data:
                # Reads and CRC-checks every array; a buffer saved before the masks (or the horizon, the costs, the
                # demonstration marks) existed counts every action as applied (every row as a one-step transition,
                # with no cost, from no demonstration).
                arrays = {name: data[name] for name in self._FIELDS if name in data.files or name not in _OPTIONAL}
                for name in _MASKS:
                    arrays.setdefault(name, np.ones(arrays["rewards"].shape, np.float32))
                arrays.setdefault("horizon", np.ones(arrays["terminated"].shape, np.float32))
                arrays.setdefault("costs", np.zeros(arrays["rewards"].shape, np.float32))
                arrays.setdefault("demo", np.zeros(arrays["terminated"].shape, np.float32))
                arrays.setdefault("expert", np.zeros(arrays["actions"].shape, np.float32))
                rng_state = str(data["rng"])
                generation = str(data["generation"]) if "generation" in data.files else None
                position = int(data["position"]) if "position" in data.files else None
                capacity = int(data["capacity"])
        except Exception as exc:  # EOFError, BadZipFile, OSError, ValueError, KeyError: all mean "damaged"
            raise CheckpointError(
                f"replay buffer {path}: cannot be read ({_reason(exc)}); it is damaged - "
                "delete it to resume with an empty replay buffer"
            ) from None
        n = len(arrays["obs"])
        if arrays["obs"].shape[1:] != self.obs.shape[1:] or arrays["actions"].shape[1:] != self.actions.shape[1:]:
            raise CheckpointError(
                f"replay buffer {path}: shapes {arrays['obs'].shape[1:]} do not match this scene's "
                f"{self.obs.shape[1:]}; delete it or resume on the scene it was trained on"
            )
        if position is None:  # written before the ring was stored as it lies: age order
            position = n % capacity
        if capacity == self.capacity:
            for name, values in arrays.items():
                getattr(self, name)[:n] = values
            self.size, self.position = n, position % self.capacity
        else:  # another capacity: keep the newest rows, oldest first
            order = np.roll(np.arange(n), -position) if n == capacity else np.arange(n)
            keep = min(n, self.capacity)
            for name, values in arrays.items():
                getattr(self, name)[:keep] = values[order][n - keep :]
            self.size, self.position = keep, keep % self.capacity
        self.rng.bit_generator.state = json.loads(rng_state)
        return {"generation": generation, "size": n, "position": position}


@dataclass
class BufferMark:
    """What :meth:`ReplayBuffer.rollback` needs to undo the adds since :meth:`ReplayBuffer.mark`."""

    position: int
    size: int
    indices: np.ndarray
    """Rows the adds since the mark may have overwritten."""
    saved: dict[str, np.ndarray]
    """Their contents at the mark."""
    rng_state: dict[str, Any]


def _reason(exc: BaseException) -> str:
    text = " ".join(str(exc).split())[:160]
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__
