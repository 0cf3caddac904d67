"""n-step returns: turn each cell's one-step transitions into (x_t, a_t, R_t, x_{t+h}) rows.

Algorithm 1's target (line 12) bootstraps after one step, y = r_t + γ Q'(x_{t+1}).
With n-step returns (Sutton & Barto, ch. 7; as in D4PG and Rainbow) it bootstraps
after h = n steps, or fewer where the episode ends first:

    R_t = Σ_{k<h} γ^k r_{t+k},        y = R_t + γ^h (1 - terminated) Q'(x_{t+h}, a'_{t+h}).

The reward of a step then reaches the value of the state n steps before it
in one update instead of n, so the approach to an arc (r_d, eq. 4, paid every
step) and the start of a weld (r_w, eq. 3) are credited sooner; the price is
a bias: the rewards after step t come from the behaviour policy's (noisy)
actions, not the current one's. Rows carry their h (``Batch.horizon``); the
replay buffer stores them like one-step transitions, one row per env step.
"""

from __future__ import annotations

from collections import deque

import numpy as np


class NStepWindow:
    """The last n steps of each of B cells' episodes, emitted as n-step rows once due.

    :meth:`push` takes one batch step (the same arrays the trainer would store,
    with a ``live`` mask) and returns the rows that became complete: a cell's
    oldest pending step once it has n, and every pending step of a cell whose
    episode ended this step (terminated or truncated), each with its own h.
    With n = 1 every push returns its live transitions unchanged, with h = 1.
    """

    def __init__(self, n: int, gamma: float, cells: int) -> None:
        if n < 1:
            raise ValueError(f"n-step window: n={n} must be >= 1")
        self.n, self.gamma = int(n), float(gamma)
        self._pending: list[deque] = [deque() for _ in range(cells)]

    def pending(self, cell: int) -> int:
        """Steps of ``cell`` held back, waiting for their n-th successor or the episode's end."""
        return len(self._pending[cell])

    def push(self, obs: np.ndarray, actions: np.ndarray, rewards: np.ndarray, next_obs: np.ndarray, terminated: np.ndarray,
             truncated: np.ndarray, acting: np.ndarray, next_acting: np.ndarray, live: np.ndarray) -> tuple[np.ndarray, ...]:
        """One batch step of B cells -> the rows now complete, as the fields of ``ReplayBuffer.add_batch`` plus horizon.

        Arrays are (B, ...) as the trainer stores them; ``live`` (B,) marks the
        cells whose transition counts (a cell whose episode already ended is skipped).
        """
        rows: list[tuple] = []
        for b in np.flatnonzero(live):
            queue = self._pending[b]
            # [x_t, a_t, acting_t, R so far (float64), steps so far]
            queue.append([obs[b], actions[b], acting[b], np.zeros(rewards.shape[1:]), 0])
            for step in queue:  # every pending step's return gains this step's reward, discounted by its age
                step[3] += self.gamma ** step[4] * rewards[b]
                step[4] += 1
            ended = bool(terminated[b] or truncated[b])
            while queue and (ended or queue[0][4] == self.n):
                o, a, act, total, h = queue.popleft()
                rows.append((o, a, total.astype(rewards.dtype), next_obs[b], terminated[b], truncated[b], act, next_acting[b],
                             np.float32(h)))
        if not rows:
            return self._empty(obs, actions, rewards, acting)
        if len(rows) == 1:  # the usual case with one cell: no stacking
            return tuple(np.asarray(field)[None] for field in rows[0])
        return tuple(np.stack(column) for column in zip(*rows))

    @staticmethod
    def _empty(obs, actions, rewards, acting) -> tuple[np.ndarray, ...]:
        def none(a: np.ndarray) -> np.ndarray:
            return np.zeros((0, *a.shape[1:]), a.dtype)

        flag = np.zeros(0, np.float32)
        return none(obs), none(actions), none(rewards), none(obs), flag, flag, none(acting), none(acting), flag
