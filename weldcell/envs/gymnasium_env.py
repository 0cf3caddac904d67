"""Gymnasium env with the joint action of all robots (``weldcell/WeldCell-v0``)."""

from __future__ import annotations

import gymnasium
import numpy as np
from gymnasium import spaces

from weldcell.actions import validate_forces
from weldcell.envs._common import CellAdapter


class WeldCellEnv(CellAdapter, gymnasium.Env):
    """One agent controlling every robot.

    Observation: all robots' local observations, flattened (n * obs_dim,).
    Action: real numbers of shape exactly (2n,): forces (ux, uy) per robot in scene
    order, clipped to [-1, 1]. An (n, 2) array is refused (it is not the action
    space's shape; ``.reshape(-1)`` it), and so are complex numbers, strings, NaN
    and inf (:class:`~weldcell.errors.ActionError`).
    Reward: the sum of the robots' rewards (eq. 2); ``info["rewards"]`` has them per robot.

    The registered spec's ``max_episode_steps`` is 200, the default ``time_limit_steps``;
    for a longer task time limit give ``gymnasium.make`` the same ``max_episode_steps``,
    since gymnasium's ``TimeLimit`` wrapper ends the episode at the smaller of the two.
    ``metadata["render_fps"]`` is per instance: 1 / ``control_timestep_s``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, scene="paper", render_mode: str | None = None, **task_options) -> None:
        self._init_cell(scene, render_mode, task_options)
        self.observation_space = spaces.Box(-self.task.observation_bound, self.task.observation_bound, (self.n_robots * self.obs_size,), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (2 * self.n_robots,), np.float32)

    def _info(self, rewards: np.ndarray | None = None) -> dict:
        info = {k: v[0] for k, v in self.task.cells.infos().items()}  # cell 0 of the one source of infos
        info["arcs_welded"] = int(info["arcs_welded"])
        if rewards is not None:
            info["rewards"] = np.asarray(rewards, float).copy()
        return info

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._seed(seed)
        timestep = self.environment.reset()
        self._needs_reset = False
        self._record_trails(reset=True)
        return timestep.observation["local"].reshape(-1), self._info()

    def step(self, action):
        self._check_running()
        forces = validate_forces(action, [(2 * self.n_robots,)])
        timestep = self.environment.step(forces)
        self._record_trails()
        terminated = bool(timestep.last() and timestep.discount == 0.0)
        truncated = bool(timestep.last() and not terminated)
        self._needs_reset = bool(timestep.last())
        reward = float(np.sum(timestep.reward))
        return timestep.observation["local"].reshape(-1), reward, terminated, truncated, self._info(timestep.reward)
