"""The welding Task (dm_control style) and :func:`load`: one cell, a view on :class:`weldcell.cells.WeldCells`.

Every rule of the task (state machine, rewards eqs. 2-5, observations,
collision flags) lives once in :mod:`weldcell.cells`, over a batch axis; this
task is that code with B = 1. Data path per control step::

    action -> before_step (validate, then WeldCells.apply_actions)
           -> WeldPhysics.step (CellPhysics.step: K substeps, eq. 1 saturation)
           -> after_step (WeldCells.update: state machine, collisions, rewards)
           -> get_observation (local rows + per-step extras)

``control.Environment`` owns the time limit: truncation at 200 steps keeps
discount 1; welding every arc is a real terminal state with discount 0, also
on the last step (:class:`WeldEnvironment`). Captures happen in control steps
only, never during ``reset()``.
"""

from __future__ import annotations

import collections
from pathlib import Path

import dm_env
import numpy as np
from dm_control.rl import control
from dm_control.suite import base
from dm_env import specs

from weldcell import welding
from weldcell.actions import validate_forces
from weldcell.cells import WeldCells, first_scene
from weldcell.config import TaskConfig
from weldcell.observations import LocalObserver
from weldcell.physics import WeldPhysics
from weldcell.scene import Scene
from weldcell.snapshot import CellSnapshot

__all__ = ["TaskConfig", "WeldingTask", "WeldEnvironment", "load", "make_task"]


class WeldingTask(base.Task):
    """Multi-robot arc welding in one cell: :class:`WeldCells` with B = 1 behind dm_control's Task API."""

    def __init__(self, scene: Scene, config: TaskConfig | None = None, random=None,
                 random_layout: tuple[int, int, int] | None = None, model=None) -> None:
        super().__init__(random=random)
        self.config = config or TaskConfig()
        self.cells = WeldCells(scene, self.config, [self.random], random_layout=random_layout, model=model)
        """The task's arrays (batch axis of length 1); the env's physics steps them."""

    # --- cell 0 of the arrays, by the names the envs, policies and tests use -----------------

    @property
    def random_layout(self) -> tuple[int, int, int] | None:
        """(n, m, k) when every episode draws a fresh generated layout (``scene="random:N,M,K"``)."""
        return self.cells.random_layout

    @property
    def scene(self) -> Scene:
        return self.cells.scenes[0]

    @property
    def n_robots(self) -> int:
        return self.cells.n_robots

    @property
    def n_arcs(self) -> int:
        return self.cells.n_arcs

    @property
    def observation_bound(self) -> float:
        return self.cells.observation_bound

    @property
    def observer(self) -> LocalObserver:
        return self.cells.observer

    @property
    def state(self) -> welding.WeldState:
        return self.cells.state.cell(0)

    @property
    def geometry(self) -> welding.ArcGeometry:
        return self.cells.geometry.cell(0)

    @property
    def robot_radii(self) -> np.ndarray:
        return self.cells.robot_radii[0]

    @property
    def robot_starts(self) -> np.ndarray:
        return self.cells.robot_starts[0]

    @property
    def obstacle_centers(self) -> np.ndarray:
        return self.cells.obstacle_centers[0]

    @property
    def obstacle_radii(self) -> np.ndarray:
        return self.cells.obstacle_radii[0]

    @property
    def positions(self) -> np.ndarray:
        """(n, 2) robot centres at the end of the last step."""
        return self.cells.positions[0]

    @property
    def velocities(self) -> np.ndarray:
        return self.cells.velocities[0]

    @property
    def path_length_m(self) -> np.ndarray:
        return self.cells.path_length_m[0]

    @property
    def obstacle_hit(self) -> np.ndarray:
        return self.cells.obstacle_hit[0]

    @property
    def robot_hit(self) -> np.ndarray:
        return self.cells.robot_hit[0]

    @property
    def rewards(self) -> np.ndarray:
        return self.cells.rewards[0]

    @property
    def reward_terms(self) -> dict[str, np.ndarray]:
        return {k: v[0] for k, v in self.cells.reward_terms.items()}

    @property
    def events(self) -> list[tuple[str, int, int]]:
        """(kind, robot, arc) with kind 'weld' (finished) or 'capture', for the last step."""
        cells = self.cells
        return [("weld", r, a) for r, a in welding.pairs(cells.finished_arc[0])] + [
            ("capture", r, a) for r, a in welding.pairs(cells.captured_arc[0])
        ]

    # --- episode ------------------------------------------------------------

    def initialize_episode(self, physics: WeldPhysics) -> None:
        self.cells.reset()
        if physics.scene is not self.scene:  # a random: scene's new layout
            physics.bind_scene(self.scene)
        physics.pull()
        # No super().initialize_episode(): dm_control's runs after_step, which would capture an arc whose
        # disc a robot starts in during reset(). Captures happen in control steps only.

    # --- step ---------------------------------------------------------------

    def before_step(self, action, physics: WeldPhysics) -> None:
        n = self.n_robots
        self.apply(validate_forces(action, [(2 * n,), (n, 2)]).reshape(n, 2), physics)

    def apply(self, forces: np.ndarray, physics: WeldPhysics) -> None:
        """Forces (n, 2), already validated (real, finite), for the next physics step."""
        placed = physics.placed
        physics.push()  # what a caller wrote into the MjData since the last step counts
        if placed:  # robots placed by hand: this step's close pairs are judged from where they are now
            self.cells.look_again()
        self.cells.apply_actions(forces.reshape(1, self.n_robots, 2))

    def after_step(self, physics: WeldPhysics) -> None:
        if physics.placed:  # robots placed by hand since the step (tests, scripted set-ups)
            physics.push()
        self.cells.update()
        physics.pull()

    def snapshot(self) -> CellSnapshot:
        """A read-only copy of the cell as it is now, for scripted policies (they never read the task itself)."""
        return self.cells.snapshot(0)

    def get_reward(self, physics: WeldPhysics) -> np.ndarray | float:
        rewards = self.cells.rewards[0]
        return float(rewards.sum()) if self.config.team_reward else rewards.copy()

    def get_reward_spec(self) -> specs.Array:
        if self.config.team_reward:
            return specs.Array((), np.float64, name="team reward")
        return specs.Array((self.n_robots,), np.float64, name="reward")

    def get_termination(self, physics: WeldPhysics) -> float | None:
        return 0.0 if self.cells.terminated[0] else None

    def action_spec(self, physics: WeldPhysics) -> specs.BoundedArray:
        return specs.BoundedArray((2 * self.n_robots,), np.float64, -1.0, 1.0, name="forces (ux, uy) per robot")

    def get_observation(self, physics: WeldPhysics) -> collections.OrderedDict:
        c = self.cells
        return collections.OrderedDict(
            local=c.observe()[0],
            arc_status=c.state.arc_status[0].copy(),
            robot_arc=c.state.robot_arc[0].copy(),
            obstacle_collision=c.obstacle_hit[0].copy(),
            robot_collision=c.robot_hit[0].copy(),
            path_length_m=c.path_length_m[0].copy(),
        )

    def observation_spec(self, physics: WeldPhysics) -> collections.OrderedDict:
        n, m, bound = self.n_robots, self.n_arcs, self.observation_bound
        return collections.OrderedDict(
            local=specs.BoundedArray((n, self.observer.size), np.float32, -bound, bound, name="local"),
            arc_status=specs.BoundedArray((m,), np.int64, welding.UNWELDED, welding.WELDED, name="arc_status"),
            robot_arc=specs.BoundedArray((n,), np.int64, welding.FREE, m - 1, name="robot_arc"),
            obstacle_collision=specs.Array((n,), bool, name="obstacle_collision"),
            robot_collision=specs.Array((n,), bool, name="robot_collision"),
            path_length_m=specs.BoundedArray((n,), np.float64, 0.0, np.inf, name="path_length_m"),
        )


def make_task(scene: str | Path | Scene = "paper", seed=None, **task_options) -> tuple[WeldPhysics, WeldingTask]:
    config = TaskConfig.from_options(**task_options)
    scene, random_layout = first_scene(scene, seed)
    physics = WeldPhysics.from_scene(scene)
    task = WeldingTask(scene, config, random=seed, random_layout=random_layout, model=physics.model.ptr)
    physics.attach(task.cells.physics)
    return physics, task


class WeldEnvironment(control.Environment):
    """``control.Environment`` whose reward is a vector: one entry per robot (eq. 2)."""

    def reward_spec(self) -> specs.Array:
        return self.task.get_reward_spec()

    def step(self, action) -> dm_env.TimeStep:
        timestep = super().step(action)
        # dm_control's time limit sets discount 1 even when the task ended on that very step; welding the
        # last arc on the last step is still a real terminal state (discount 0).
        if timestep.last() and timestep.discount != 0.0 and self.task.get_termination(self.physics) is not None:
            timestep = timestep._replace(discount=0.0)
        return timestep


def load(scene: str | Path | Scene = "paper", seed=None, **task_options) -> WeldEnvironment:
    """A dm_control ``control.Environment`` for a scene, like ``dm_control.suite.load``.

    ``scene`` is a bundled name (``"paper"``, ``"paper_b"``), a path to an MJCF
    file, a :class:`Scene`, or ``"random:N,M,K"`` for a freshly generated layout
    of N robots, M arcs and K obstacles every episode. ``seed`` seeds the start
    jitter and the random layouts. Keyword options are the fields of
    :class:`TaskConfig`.
    """
    physics, task = make_task(scene, seed, **task_options)
    cfg = task.config
    # Half a step short of the limit so float rounding never adds a step.
    time_limit = (cfg.time_limit_steps - 0.5) * cfg.control_timestep_s
    return WeldEnvironment(physics, task, time_limit=time_limit, control_timestep=cfg.control_timestep_s)
