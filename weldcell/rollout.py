"""The one rollout loop: episodes of any policy over :func:`weldcell.vector_env`, with their statistics.

Evaluation (:mod:`weldcell.evaluation`), ``weldcell render``, the planner
benchmark and the trainer's evaluations all run episodes through
:func:`run_episodes`, so contacts, path length, returns and makespan are
counted one way everywhere (:class:`EpisodeResult`). It drives a vector env
with ``autoreset_mode="disabled"``: each episode gets its own reset seed, and
a sub-environment whose episode ended starts the next seed of the queue, so
B sub-environments run the same episodes, with the same results, as one.

Policies:

- a batched policy has ``act_batch(observations (B, n, d)) -> (B, n, 2)``
  (one forward pass for the whole batch: a trained checkpoint) and
  ``reset(env)`` to check the cell;
- any :class:`weldcell.policies.Policy` (scripted: greedy, planner) acts per
  cell: one copy per sub-environment, each seeing its own cell through a
  :class:`CellView` (``env.task.snapshot()``, ``env.possible_agents``).
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode

from weldcell.errors import OptionError
from weldcell.snapshot import CellSnapshot
from weldcell.vector import WeldVectorEnv

RATIO_MAX_ARCS = 12
"""Planner ratios are computed for cells of at most this many arcs, by default.

Up to 12 arcs the reference plans are exact and take well under a second per
episode; above, the planner's heuristic grows about as m^3 (2.7 s for 40 arcs,
12.6 s for 80, minutes for 200, twice per episode), so ratios are skipped and
the summary says so (``planner_ratios_skipped``)."""


@dataclass
class EpisodeResult:
    """What one rollout of a policy did."""

    seed: int | None
    """Seed passed to the reset (it draws the start jitter, and the layout of a ``random:`` scene)."""
    steps: int
    """Control steps taken (≤ the time limit)."""
    completed: bool
    """Every arc was welded (a real terminal state)."""
    arcs_welded: int
    """Arcs welded by the end of the episode."""
    makespan_steps: int | None
    """Steps until the last arc was welded; None when the episode did not complete."""
    obstacle_contact_steps: int
    """Robot-steps in contact with an obstacle (0 means the episode touched no obstacle)."""
    robot_contact_steps: int
    """Robot-steps in contact with another robot (each robot of a touching pair counts)."""
    returns: list[float]
    """Undiscounted return of each robot (eq. 2 summed over the episode)."""
    path_length_m: list[float]
    """Distance travelled by each robot, metres."""
    trajectory: np.ndarray | None = field(default=None, repr=False)
    """(steps + 1, n_robots, 2) positions in metres, when recorded."""
    path_length_ratio: float | None = None
    """Total path length / the reference planner's shortest plan from the same start (completed episodes)."""
    makespan_ratio: float | None = None
    """Makespan / the reference planner's fastest plan from the same start (completed episodes)."""
    planner_ratios_skipped: bool = False
    """Ratios were asked for but skipped: the cell has more than ``ratio_max_arcs`` arcs (see RATIO_MAX_ARCS)."""

    @property
    def obstacle_collision(self) -> bool:
        return self.obstacle_contact_steps > 0

    @property
    def robot_collision(self) -> bool:
        return self.robot_contact_steps > 0

    @property
    def success(self) -> bool:
        """Every arc welded and no obstacle touched (what the welding targets ask for)."""
        return self.completed and not self.obstacle_collision

    @property
    def clean_success(self) -> bool:
        """Every arc welded and no contact of any kind."""
        return self.completed and not self.obstacle_collision and not self.robot_collision

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d.pop("trajectory")
        return d


class CellView:
    """Sub-environment ``b`` of a vector env, as the single env a per-cell policy's ``reset(env)`` reads."""

    def __init__(self, env: WeldVectorEnv, b: int) -> None:
        self._env, self._b = env, b
        self.task = self
        """Scripted policies call ``env.task.snapshot()``."""
        self.possible_agents = [r.name for r in env.scenes[b].robots]
        self.agents = list(self.possible_agents)
        self._space = spaces.Box(-env.cells.observation_bound, env.cells.observation_bound, (env.obs_size,), np.float32)

    def snapshot(self) -> CellSnapshot:
        return self._env.cells.snapshot(self._b)

    @property
    def scene(self):
        return self._env.scenes[self._b]

    @property
    def config(self):
        return self._env.config

    def observation_space(self, agent: str) -> spaces.Box:
        return self._space


class PerCellPolicies:
    """A per-cell Policy run in every sub-environment: one copy each (the first is the policy itself).

    ``reset(cells)`` starts the episodes of those sub-environments (each copy reads its cell through a
    :class:`CellView`), ``act(observations, active)`` -> (B, N, 2) actions, zero where not active. The
    rollout loop runs scripted policies through it, and so does the trainer's demonstrator (agents/).
    """

    def __init__(self, policy: Any, env: WeldVectorEnv) -> None:
        self.policies = [policy] + [copy.deepcopy(policy) for _ in range(env.num_envs - 1)]
        self.env = env
        self.views = [CellView(env, b) for b in range(env.num_envs)]

    def reset(self, cells: np.ndarray) -> None:
        for b in cells.tolist():
            self.views[b] = CellView(self.env, b)  # the cell's layout may be new (random: scenes)
            self.policies[b].reset(self.views[b])

    def act(self, observations: np.ndarray, active: np.ndarray) -> np.ndarray:
        actions = np.zeros((*observations.shape[:2], 2))
        for b in np.flatnonzero(active).tolist():
            agents = self.views[b].possible_agents
            chosen = self.policies[b].act(dict(zip(agents, observations[b])))
            actions[b] = [chosen[a] for a in agents]
        return actions


class _Batched:
    """A policy with ``act_batch``: one call for the whole batch."""

    def __init__(self, policy: Any, env: WeldVectorEnv) -> None:
        self.policy, self.env = policy, env

    def reset(self, cells: np.ndarray) -> None:
        if cells.size:
            self.policy.reset(CellView(self.env, int(cells[0])))  # checks robots and observation size

    def act(self, observations: np.ndarray, active: np.ndarray) -> np.ndarray:
        return np.asarray(self.policy.act_batch(observations), float)


def run_episodes(
    env: WeldVectorEnv,
    policy: Any,
    seeds: Sequence[int | None],
    *,
    record_trajectories: bool = False,
    planner_ratios: bool = False,
    ratio_max_arcs: int = RATIO_MAX_ARCS,
    on_episode: Callable[[EpisodeResult], None] | None = None,
    stop_when: Callable[[list[EpisodeResult]], bool] | None = None,
    on_step: Callable[[WeldVectorEnv, np.ndarray], None] | None = None,
    on_transition: Callable[..., None] | None = None,
    max_steps: int | None = None,
    layout_seeds: Sequence[int] | None = None,
) -> list[EpisodeResult]:
    """One episode per seed of ``seeds``, B at a time; results in the order of ``seeds``.

    ``layout_seeds`` (as many as ``seeds``; ``random:`` scenes only) gives each episode its generated
    layout, e.g. the held-out split's (``weldcell.generator.TEST_LAYOUT_SEEDS``).

    ``stop_when(results_so_far)`` returning True ends the rollout early (the
    episodes still running are dropped). ``on_step(env, steps)`` runs after
    the resets and after every step (``steps``: (B,) steps of each running
    episode, -1 where none runs): ``weldcell render`` draws its frames there.
    ``max_steps`` cuts every episode short (not completed unless it was).
    ``on_transition(obs, actions, rewards, next_obs, terminated, truncated, live)``
    sees every batch step before its episodes are closed (a learner stores the
    rows of ``live``, the sub-environments whose episode ran in that step, and
    updates there); ``next_obs`` of an episode's last step is its final observation.
    """
    if env.autoreset_mode is not AutoresetMode.DISABLED:
        raise OptionError("run_episodes needs a vector env with autoreset_mode='disabled' (it resets each episode with its own seed)")
    B, n = env.num_envs, env.n_robots
    acting = _Batched(policy, env) if hasattr(policy, "act_batch") else PerCellPolicies(policy, env)
    seeds = list(seeds)
    episode = np.full(B, -1)  # index into seeds of each sub-environment's episode, -1: idle
    returns = np.zeros((B, n))
    obstacle_steps, robot_steps, steps = np.zeros(B, np.int64), np.zeros(B, np.int64), np.zeros(B, np.int64)
    references: list[Any] = [None] * B
    skipped = np.zeros(B, bool)
    trajectories: list[list[np.ndarray]] = [[] for _ in range(B)]
    results: dict[int, EpisodeResult] = {}
    queue = list(range(len(seeds)))
    if layout_seeds is not None:
        layout_seeds = list(layout_seeds)
        if len(layout_seeds) != len(seeds):
            raise OptionError(f"{len(layout_seeds)} layout seeds for {len(seeds)} episodes; give one per episode")

    def start(cells: np.ndarray) -> np.ndarray:
        """Next episodes of the queue in ``cells`` (those that get one); returns the observations."""
        cells = cells[: len(queue)]
        mask = np.zeros(B, bool)
        mask[cells] = True
        ks = [queue.pop(0) for _ in cells]
        options = {"reset_mask": mask, "layout_seeds": None if layout_seeds is None else [layout_seeds[k] for k in ks]}
        obs, _ = env.reset(seed=[seeds[k] for k in ks], options=options)
        episode[cells] = ks
        for array in (returns, obstacle_steps, robot_steps, steps):
            array[cells] = 0
        acting.reset(cells)
        for b in cells.tolist():
            if record_trajectories:
                trajectories[b] = [env.cells.positions[b].copy()]
            skipped[b] = planner_ratios and env.cells.n_arcs > ratio_max_arcs
            references[b] = None
            if planner_ratios and not skipped[b]:
                from weldcell.planning.metrics import reference_for_env

                references[b] = reference_for_env(CellView(env, b))
        return obs

    obs = start(np.arange(B))
    if on_step is not None:
        on_step(env, np.where(episode >= 0, steps, -1))
    while (episode >= 0).any():
        active = episode >= 0
        actions = acting.act(obs, active)
        actions[~active] = 0.0
        before = obs
        obs, rewards, terminated, truncated, infos = env.step(actions)
        if on_transition is not None:
            on_transition(before, actions, rewards, obs, terminated, truncated, active)
        returns += rewards
        obstacle_steps += infos["obstacle_collision"].sum(axis=1)
        robot_steps += infos["robot_collision"].sum(axis=1)
        steps += 1
        if record_trajectories:
            for b in np.flatnonzero(active).tolist():
                trajectories[b].append(env.cells.positions[b].copy())
        ended = (terminated | truncated) & active
        if max_steps is not None:
            ended |= active & (steps >= max_steps)
        if on_step is not None:
            on_step(env, np.where(active, steps, -1))
        stop = False
        for b in np.flatnonzero(ended).tolist():
            k = int(episode[b])
            result = EpisodeResult(
                seed=seeds[k],
                steps=int(steps[b]),
                completed=bool(terminated[b]),
                arcs_welded=int(infos["arcs_welded"][b]),
                makespan_steps=int(steps[b]) if terminated[b] else None,
                obstacle_contact_steps=int(obstacle_steps[b]),
                robot_contact_steps=int(robot_steps[b]),
                returns=returns[b].tolist(),
                path_length_m=infos["path_length_m"][b].tolist(),
                trajectory=np.stack(trajectories[b]) if record_trajectories else None,
                planner_ratios_skipped=bool(skipped[b]),
            )
            if references[b] is not None:
                from weldcell.planning.metrics import quality_ratios

                ratios = quality_ratios(references[b], result.path_length_m, result.makespan_steps, env.config.control_timestep_s)
                result.path_length_ratio, result.makespan_ratio = ratios.path_length_ratio, ratios.makespan_ratio
            results[k] = result
            episode[b] = -1
            if on_episode is not None:
                on_episode(result)
            if stop_when is not None and stop_when([results[i] for i in sorted(results)]):
                stop = True
                break
        if stop:
            break
        free = np.flatnonzero(ended)
        if free.size and queue:
            obs = start(free)
    return [results[k] for k in sorted(results)]


def vector_env_like(env: Any, num_envs: int | None = None) -> WeldVectorEnv:
    """A ``autoreset_mode="disabled"`` vector env of the same cell and task options as ``env``.

    ``env``: a single env (PettingZoo or Gymnasium adapter; its constructor
    arguments are reused) or a :class:`WeldVectorEnv` (returned as it is when
    it is already one of ``num_envs`` without autoreset). ``num_envs`` None
    means the vector env's own B, or 1 for a single env.
    """
    if num_envs is None:
        num_envs = env.num_envs if isinstance(env, WeldVectorEnv) else 1
    if isinstance(env, WeldVectorEnv):
        if env.autoreset_mode is AutoresetMode.DISABLED and env.num_envs == num_envs:
            return env
        return WeldVectorEnv(env.scene_arg, num_envs, autoreset_mode="disabled", **env.task_options)
    cached = getattr(env, "_rollout_env", None)
    if cached is not None and cached.num_envs == num_envs:
        return cached
    scene, _, task_options = env._init_args
    venv = WeldVectorEnv(scene, num_envs, autoreset_mode="disabled", **task_options)
    env._rollout_env = venv
    return venv
