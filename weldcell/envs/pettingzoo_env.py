"""PettingZoo ``ParallelEnv``: one agent per robot, named after its body (``robot_0``...)."""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from weldcell.actions import validate_forces
from weldcell.envs._common import CellAdapter, time_limit_options
from weldcell.errors import ActionError


class WeldCellParallelEnv(CellAdapter, ParallelEnv):
    """Robots act at once; rewards are per robot (eqs. 2-5); ``state()`` feeds a centralised critic.

    ``terminations`` are all True when every arc is welded (a real terminal
    state); ``truncations`` are all True at the time limit (bootstrap through).

    Actions: a dict with one entry per live agent, each real numbers of shape
    exactly (2,) = (ux, uy), clipped to [-1, 1]; anything else raises
    :class:`~weldcell.errors.ActionError`. ``max_cycles`` is PettingZoo's name for
    the task option ``time_limit_steps`` (give one of them). ``metadata["render_fps"]``
    is per instance: 1 / ``control_timestep_s``.
    """

    metadata = {"name": "weldcell_v0", "render_modes": ["rgb_array"], "render_fps": 10, "is_parallelizable": True}

    def __init__(self, scene="paper", render_mode: str | None = None, max_cycles: int | None = None, **task_options) -> None:
        self._init_cell(scene, render_mode, time_limit_options(task_options, max_cycles))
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

    @property
    def group_map(self) -> dict[str, list[str]]:
        """All robots in one group, ``{"robot": agents}``: TorchRL's ``PettingZooWrapper(env, group_map=env.group_map)``.

        TorchRL groups only names of the form ``name_<int>`` by itself, so a scene
        with named robots (``robot_a``, ``robot_b``) would get one group per robot.
        """
        return {"robot": list(self.possible_agents)}

    def state(self) -> np.ndarray:
        """Every robot's local observation, concatenated in agent order."""
        return self._local.reshape(-1).copy()

    def robot_infos(self) -> dict[str, dict]:
        """Per agent: its arc (-1 free), arcs welded, obstacle/robot contact now, path length so far."""
        i = self.task.cells.infos()  # cell 0 of the one source of infos, per agent
        welded = int(i["arcs_welded"][0])
        return {
            agent: {"arc": arc, "arcs_welded": welded, "obstacle_collision": hit_o, "robot_collision": hit_r, "path_length_m": path}
            for agent, arc, hit_o, hit_r, path in zip(
                self.possible_agents,
                i["robot_arc"][0].tolist(),
                i["obstacle_collision"][0].tolist(),
                i["robot_collision"][0].tolist(),
                i["path_length_m"][0].tolist(),
            )
        }

    def reset(self, seed: int | None = None, options: dict | None = None):
        self._seed(seed)
        timestep = self.environment.reset()
        self._needs_reset = False
        self.agents = self.possible_agents[:]
        self._local = timestep.observation["local"]
        self._record_trails(reset=True)
        return dict(zip(self.agents, self._local)), self.robot_infos()

    def step(self, actions: dict[str, np.ndarray]):
        self._check_running()
        if not isinstance(actions, dict):
            raise ActionError(
                f"actions is a {type(actions).__name__}; expected a dict {{agent: (2,) force}} for {', '.join(self.agents)}"
            )
        forces, index = self._forces, self._index
        # The common case: one float (2,) array per agent, copied in one pass; one finiteness check for all.
        fast = len(actions) == self.n_robots
        if fast:
            for agent, action in actions.items():
                i = index.get(agent)
                if i is None or type(action) is not np.ndarray or action.shape != (2,) or action.dtype.kind != "f":
                    fast = False
                    break
                forces[i] = action
        if fast:
            if not np.isfinite(forces).all():
                forces[:] = [validate_forces(actions[a], [(2,)], what=f"action for {a}") for a in self.possible_agents]
        else:
            for agent, action in actions.items():
                i = self._index.get(agent)
                if i is None:
                    raise ActionError(f"action for unknown agent {agent!r}; the agents are {', '.join(self.possible_agents)}")
                forces[i] = validate_forces(action, [(2,)], what=f"action for {agent}")
            if len(actions) != self.n_robots:
                missing = [a for a in self.agents if a not in actions]
                raise ActionError(f"no action for {', '.join(missing)}; give every live agent a (2,) force")
        # The dm_env step without its observation dict and TimeStep (this adapter reads the cells' arrays):
        # the task's hooks around one physics step, and dm_control's step count, which sets the time limit.
        env, task, cells = self.environment, self.task, self.task.cells
        task.apply(forces, self.physics)
        self.physics.step(env._n_sub_steps)
        task.after_step(self.physics)
        env._step_count += 1
        self._local = cells.observe()[0]
        self._record_trails()
        agents = self.agents
        terminated = bool(cells.terminated[0])
        truncated = not terminated and env._step_count >= env._step_limit
        ended = terminated or truncated
        env._reset_next_step = ended
        observations = dict(zip(agents, self._local))
        # A team reward (one scalar) goes to every robot.
        r = cells.rewards[0]
        reward = dict(zip(agents, [float(r.sum())] * self.n_robots if task.config.team_reward else r.tolist()))
        terminations = dict.fromkeys(agents, terminated)
        truncations = dict.fromkeys(agents, truncated)
        infos = self.robot_infos()
        if ended:
            self.agents = []
            self._needs_reset = True
        return observations, reward, terminations, truncations, infos
