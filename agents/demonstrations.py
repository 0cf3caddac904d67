"""Demonstrations: the first episodes of a run driven by a scripted policy instead of the actors.

``TrainConfig.demo_episodes`` episodes at the start of training act with one of weldcell's
scripted policies (``demo_policy``: the reference planner's tracker by default) plus the
episode's exploration noise, and their transitions enter the replay buffer like any other:
the critic sees, from the first update on, what welding every arc without contact looks like,
which an untrained actor plus noise almost never shows it (learning from demonstrations, as in
DDPGfD, Vecerik et al. 2017, without its separate demonstration buffer or imitation loss). The
actors are trained on these rows by the same DDPG loss as on every other row.

The scripted policies read the cell through :class:`weldcell.rollout.CellView` (a read-only
snapshot per step), as in evaluation; the learned policy never sees anything but its observations.
"""

from __future__ import annotations

import numpy as np

from weldcell.errors import OptionError
from weldcell.policies import make_policy
from weldcell.rollout import CellView


class Demonstrator:
    """A scripted policy per sub-environment of a vector env, restarted whenever its cell starts an episode."""

    def __init__(self, env, policy: str) -> None:
        self.env, self.name = env, policy
        self.policies = [make_policy(policy, seed=b) for b in range(env.num_envs)]
        self.views: list[CellView | None] = [None] * env.num_envs

    def act(self, obs: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """Actions (B, N, 2) in [-1, 1] for the cells in ``rows`` (others 0), from observations (B, N, obs_dim)."""
        actions = np.zeros((*obs.shape[:2], 2), np.float32)
        steps = self.env.cells.steps
        for b in np.flatnonzero(rows).tolist():
            try:
                if steps[b] == 0 or self.views[b] is None:  # a new episode in this cell: plan it afresh
                    self.views[b] = CellView(self.env, b)
                    self.policies[b].reset(self.views[b])
                agents = self.views[b].possible_agents
                chosen = self.policies[b].act(dict(zip(agents, obs[b])))
            except Exception as error:  # a scripted policy's own failure: name it, and the way round it
                raise OptionError(
                    f"train option --demo-policy {self.name}: it failed on {self.env.scene_arg} ({type(error).__name__}: {error}); "
                    "train without demonstrations (--demo-episodes 0) or with --demo-policy greedy"
                ) from error
            actions[b] = [chosen[a] for a in agents]
        return actions
