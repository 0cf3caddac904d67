"""PettingZoo ``ParallelEnv``: one agent per robot, named after its body (``robot_0``...)."""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from weldcell.envs._common import CellAdapter
from weldcell.errors import ActionError


class WeldCellParallelEnv(CellAdapter, ParallelEnv):
    """Robots act at once; rewards are per robot (eqs. 2-5); ``state()`` feeds a centralised critic.

    ``terminations`` are all True when every arc is welded (a real terminal
    state); ``truncations`` are all True at the time limit (bootstrap through).
    """

    metadata = {"name": "weldcell_v0", "render_modes": ["rgb_array"], "render_fps": 10, "is_parallelizable": True}

    def __init__(self, scene="paper", render_mode: str | None = None, **task_options) -> None:
        self._init_cell(scene, render_mode, task_options)
        self.possible_agents = [r.name for r in self.scene.robots]
        self.agents = self.possible_agents[:]
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        box = spaces.Box(-self.task.observation_bound, self.task.observation_bound, (self.obs_size,), np.float32)
        self.observation_spaces = {a: box for a in self.possible_agents}
        self.action_spaces = {a: spaces.Box(-1.0, 1.0, (2,), np.float32) for a in self.possible_agents}
        self.state_space = spaces.Box(-self.task.observation_bound, self.task.observation_bound, (self.n_robots * self.obs_size,), np.float32)
        self._local = np.zeros((self.n_robots, self.obs_size), np.float32)
        self._forces = np.zeros((self.n_robots, 2))

    def observation_space(self, agent: str) -> spaces.Box:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        return self.action_spaces[agent]

    def state(self) -> np.ndarray:
        """Every robot's local observation, concatenated in agent order."""
        return self._local.reshape(-1).copy()

    def robot_infos(self) -> dict[str, dict]:
        """Per agent: its arc (-1 free), arcs welded, obstacle/robot contact now, path length so far."""
        t = self.task
        welded = t.state.arcs_welded
        return {
            agent: {"arc": arc, "arcs_welded": welded, "obstacle_collision": hit_o, "robot_collision": hit_r, "path_length_m": path}
            for agent, arc, hit_o, hit_r, path in zip(
                self.possible_agents,
                t.state.robot_arc.tolist(),
                t.obstacle_hit.tolist(),
                t.robot_hit.tolist(),
                t.path_length_m.tolist(),
            )
        }

    def reset(self, seed: int | None = None, options: dict | None = None):
        self._seed(seed)
        timestep = self.environment.reset()
        self.agents = self.possible_agents[:]
        self._local = timestep.observation["local"]
        self._record_trails(reset=True)
        return dict(zip(self.agents, self._local)), self.robot_infos()

    def step(self, actions: dict[str, np.ndarray]):
        if not self.agents:
            raise ActionError("step() after the episode ended; call reset() first")
        forces = self._forces
        for agent, action in actions.items():
            i = self._index.get(agent)
            if i is None:
                raise ActionError(f"action for unknown agent {agent!r}; the agents are {', '.join(self.possible_agents)}")
            shape = action.shape if isinstance(action, np.ndarray) else np.shape(action)
            if shape != (2,):
                raise ActionError(f"action for {agent} has shape {shape}; expected (2,) = (ux, uy) in [-1, 1]")
            forces[i] = action
        if len(actions) != self.n_robots:
            missing = [a for a in self.agents if a not in actions]
            raise ActionError(f"no action for {', '.join(missing)}; give every live agent a (2,) force")
        timestep = self.environment.step(forces)
        self._local = timestep.observation["local"]
        self._record_trails()
        agents = self.agents
        ended = timestep.last()
        terminated = ended and timestep.discount == 0.0
        truncated = ended and not terminated
        observations = dict(zip(agents, self._local))
        reward = dict(zip(agents, timestep.reward.tolist()))
        terminations = dict.fromkeys(agents, terminated)
        truncations = dict.fromkeys(agents, truncated)
        infos = self.robot_infos()
        if ended:
            self.agents = []
        return observations, reward, terminations, truncations, infos
