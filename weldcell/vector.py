"""``weldcell.vector_env``: B independent welding cells stepped together, as a Gymnasium 1.x ``VectorEnv``.

Arrays, not dicts: observations (B, n, obs_dim), actions (B, n, 2), rewards
(B, n) per robot (eq. 2), ``terminated``/``truncated`` (B,). Every rule is
:class:`weldcell.cells.WeldCells`, the same code the single envs run with
B = 1, so sub-environment b seeded with s + b reproduces
``weldcell.parallel_env(...).reset(seed=s + b)`` step for step
(``tests/test_vector_env.py``).

Autoreset (``autoreset_mode``, Gymnasium's ``AutoresetMode``):

- ``"next_step"`` (default, Gymnasium's default): the step that ends a
  sub-environment returns its final observation, reward and infos as usual
  (``terminated`` or ``truncated`` True). The *next* ``step()`` resets it
  instead of stepping it, ignores its action and returns the first
  observation of the new episode with reward 0 and both flags False. To
  bootstrap, use the observation returned with ``truncated`` True as the
  next state, and drop the transition of the step after an end.
- ``"same_step"``: a sub-environment that ends is reset within the same
  ``step()``: the returned observation is the new episode's first one, and
  the final observation and infos are in ``infos["final_obs"]`` and
  ``infos["final_info"]`` (object arrays, None where nothing ended; masks
  ``infos["_final_obs"]``, ``infos["_final_info"]``), as Gymnasium's own
  vector envs do.
- ``"disabled"``: nothing resets by itself; reset the sub-environments that
  ended with ``reset(seed=[...], options={"reset_mask": mask})`` (seeds for the
  masked ones), Gymnasium's convention. :func:`weldcell.rollout.run_episodes`
  drives evaluation this way, one seed per episode.

Infos are arrays over the batch with a ``_name`` mask each (all True here):
``arcs_welded`` (B,), ``robot_arc`` (B, n) (-1 free), ``obstacle_collision``
and ``robot_collision`` (B, n) (this step, at its end or any substep),
``path_length_m`` (B, n), ``episode_steps`` (B,).

Seeding: ``reset(seed=s)`` seeds sub-environment b with s + b (jitter and,
for ``scene="random:N,M,K"``, its own generated layouts, redrawn at its own
resets); ``vector_env(seed=s)`` does the same at construction.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from weldcell.actions import validate_forces
from weldcell.cells import WeldCells, first_scene
from weldcell.config import TaskConfig
from weldcell.errors import ActionError, OptionError
from weldcell.scene import Scene

_INFO_KEYS = ("arcs_welded", "robot_arc", "obstacle_collision", "robot_collision", "path_length_m", "episode_steps")


def _autoreset_mode(value: str | AutoresetMode) -> AutoresetMode:
    """Gymnasium's AutoresetMode from itself, its value ("NextStep") or a snake-case name ("next_step")."""
    modes = {
        AutoresetMode.NEXT_STEP: ("next_step", "NextStep"), AutoresetMode.SAME_STEP: ("same_step", "SameStep"),
        AutoresetMode.DISABLED: ("disabled", "Disabled"),
    }
    for mode, names in modes.items():
        if value is mode or value in names:
            return mode
    raise OptionError(f"autoreset_mode={value!r}: use 'next_step', 'same_step' or 'disabled' (gymnasium.vector.AutoresetMode)")


class WeldVectorEnv(gymnasium.vector.VectorEnv):
    """B copies of one cell (or B generated layouts) as one batch; see the module docstring."""

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(
        self, scene: str | Path | Scene = "paper", num_envs: int = 1, seed: int | None = None,
        autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP, threads: int | None = None, **task_options,
    ) -> None:
        if not isinstance(num_envs, (int, np.integer)) or isinstance(num_envs, bool) or num_envs < 1:
            raise OptionError(f"num_envs={num_envs!r}: give a whole number >= 1")
        self.autoreset_mode = _autoreset_mode(autoreset_mode)
        self.metadata = {**type(self).metadata, "autoreset_mode": self.autoreset_mode}
        config = TaskConfig.from_options(**task_options)
        self.config = config
        self.scene_arg, self.task_options = scene, dict(task_options)
        """What the env was built from (for another env of the same cell: :func:`weldcell.rollout.vector_env_like`)."""
        self.num_envs = B = int(num_envs)
        first, layout = first_scene(scene, seed)
        rngs = [np.random.RandomState(None if seed is None else (int(seed) + b) % 2**32) for b in range(B)]
        self.cells = WeldCells(first, config, rngs, random_layout=layout, threads=threads)
        """The batch's arrays (:class:`weldcell.cells.WeldCells`): state machine, rewards, physics."""
        cells = self.cells
        self.n_robots, self.obs_size = n, size = cells.n_robots, cells.observer.size
        bound = cells.observation_bound
        self.single_observation_space = spaces.Box(-bound, bound, (n, size), np.float32)
        self.single_action_space = spaces.Box(-1.0, 1.0, (n, 2), np.float32)
        self.observation_space = batch_space(self.single_observation_space, B)
        self.action_space = batch_space(self.single_action_space, B)
        self.state_space = spaces.Box(-bound, bound, (B, n * size), np.float32)
        """Spaces of :meth:`state` (every robot's observation, concatenated, per sub-environment)."""
        self._time_limit = config.time_limit_steps
        self._ended = np.zeros(B, bool)
        self._obs: np.ndarray | None = None
        self._started = False

    @property
    def scenes(self) -> list[Scene]:
        """Each sub-environment's current layout."""
        return self.cells.scenes

    def _infos(self) -> dict[str, Any]:
        values = {**self.cells.infos(), "episode_steps": self.cells.steps.copy()}
        mask = np.ones(self.num_envs, bool)
        return {**values, **{f"_{k}": mask for k in _INFO_KEYS}}

    def reset(self, *, seed: int | list[int] | None = None, options: dict | None = None):
        """Reset every sub-environment (or those of ``options["reset_mask"]``).

        ``seed`` s seeds sub-environment b with s + b; a list gives one seed per
        sub-environment (per masked one with a reset mask), None keeps each
        sub-environment's random stream going. With a ``random:`` scene,
        ``options["layout_seeds"]`` (one generator seed per sub-environment reset)
        gives each its layout, e.g. from the held-out ``weldcell.generator.TEST_LAYOUT_SEEDS``;
        without it each draws one from ``TRAIN_LAYOUT_SEEDS``.
        """
        B = self.num_envs
        mask = np.ones(B, bool)
        if options and "reset_mask" in options:
            mask = np.asarray(options["reset_mask"])
            if mask.shape != (B,) or mask.dtype != bool:
                raise OptionError(f"reset(options={{'reset_mask': ...}}): give a ({B},) bool array")
        cells = np.flatnonzero(mask)
        if seed is not None:
            if isinstance(seed, (list, tuple, np.ndarray)):
                seeds = list(seed)
            else:
                seeds = [int(seed) + b for b in cells.tolist()]
            if len(seeds) != len(cells):
                raise OptionError(f"reset(seed=...): {len(seeds)} seeds for {len(cells)} sub-environments to reset")
            for b, s in zip(cells.tolist(), seeds):
                if s is not None:
                    self.cells.rngs[b].seed(int(s) % 2**32)
        layout_seeds = None if not options or options.get("layout_seeds") is None else list(options["layout_seeds"])
        self.cells.reset(cells, layout_seeds)
        self._ended[cells] = False
        self._started = True
        self._obs = self.cells.observe()
        return self._obs.copy(), self._infos()

    def step(self, actions):
        if not self._started:
            raise ActionError("step() before reset(); call reset() first")
        B, n = self.num_envs, self.n_robots
        forces = validate_forces(actions, [(B, n, 2)], what="actions")
        cells = self.cells
        restart = np.flatnonzero(self._ended) if self.autoreset_mode is AutoresetMode.NEXT_STEP else np.zeros(0, np.int64)
        cells.step(forces)
        terminated = cells.terminated.copy()
        truncated = (cells.steps >= self._time_limit) & ~terminated
        rewards = cells.rewards.copy()
        if restart.size:
            # Next-step autoreset: these cells ended last step; this step starts their new episode instead.
            cells.reset(restart)
            terminated[restart] = False
            truncated[restart] = False
            rewards[restart] = 0.0
        obs = cells.observe()
        infos = self._infos()
        ended = terminated | truncated
        if self.autoreset_mode is AutoresetMode.SAME_STEP and ended.any():
            done = np.flatnonzero(ended)
            final_obs = np.full(B, None, object)
            final_info = np.full(B, None, object)
            for b in done.tolist():
                final_obs[b] = obs[b].copy()
                final_info[b] = {k: infos[k][b] for k in _INFO_KEYS}
            cells.reset(done)
            obs = cells.observe()
            infos = {**self._infos(), "final_obs": final_obs, "_final_obs": ended.copy(),
                     "final_info": final_info, "_final_info": ended.copy()}
            ended = np.zeros(B, bool)
        self._ended = ended
        self._obs = obs
        return obs.copy(), rewards, terminated, truncated, infos

    @property
    def applied_actions(self) -> np.ndarray:
        """(B, n, 2) what the last step applied: the actions clipped to [-1, 1], zero for robots that were welding.

        A welding robot's action is ignored (it rides its seam, assumption 1); a
        learner stores these, not its own noisy outputs, as the actions taken.
        """
        if not self._started:
            raise ActionError("applied_actions before reset(); call reset() and step() first")
        return self.cells.applied_forces

    @property
    def ignored_actions(self) -> np.ndarray:
        """(B, n) bool: the robots whose action the last step ignored (welding when it began)."""
        if not self._started:
            raise ActionError("ignored_actions before reset(); call reset() and step() first")
        return self.cells.ignored_actions

    @property
    def collision_rewards(self) -> np.ndarray:
        """(B, n) the collision part k3 r_c (eq. 5 weighted, eq. 2) of the last step's rewards, with the task's shaping.

        A learner that treats contacts as a constraint (``agents``' contact multiplier) stores it beside the reward.
        """
        if not self._started:
            raise ActionError("collision_rewards before reset(); call reset() and step() first")
        k3 = self.cells.config.weights[2]
        return k3 * self.cells.reward_terms["collision"]

    @property
    def welding(self) -> np.ndarray:
        """(B, n) bool: the robots welding now; the next step ignores their actions."""
        if not self._started:
            raise ActionError("welding before reset(); call reset() first")
        return self.cells.is_welding

    def state(self) -> np.ndarray:
        """(B, n * obs_dim): every robot's local observation, concatenated in robot order (centralised critics)."""
        if self._obs is None:
            raise ActionError("state() before reset(); call reset() first")
        return self._obs.reshape(self.num_envs, -1).copy()

    def close(self, **kwargs) -> None:
        self.cells.physics.close()
        super().close(**kwargs)


def vector_env(scene: str | Path | Scene = "paper", num_envs: int = 1, seed: int | None = None, **task_options) -> WeldVectorEnv:
    """B independent copies of one cell, stepped together (see :mod:`weldcell.vector`).

    ``scene`` as for :func:`weldcell.load` (``"random:N,M,K"``: every
    sub-environment draws its own layouts). Keyword options: the fields of
    :class:`weldcell.config.TaskConfig`, ``autoreset_mode`` ("next_step" or
    "same_step") and ``threads`` (physics threads; default every core).
    """
    return WeldVectorEnv(scene=scene, num_envs=num_envs, seed=seed, **task_options)
