"""What both adapters share: the dm_control environment, rendering with trails, copying and pickling.

Copies (``copy.deepcopy``, ``pickle``; SuperSuit, Ray and subprocess vector
envs need them) are made by building the env again from its constructor
arguments and then restoring the state of the episode: MuJoCo's integration
state (time, qpos, qvel, ctrl, warm start), the task's Python state (welding
state, statistics, RNG, the current layout of a ``random:`` scene: :meth:`WeldCells.cell_state`), the
dm_control step counter and the adapter's own fields. A copy continues exactly
like the original.
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np

from weldcell.errors import ActionError, OptionError
from weldcell.task import load

_PHYSICS_STATE = mujoco.mjtState.mjSTATE_INTEGRATION
"""Everything mj_step reads: time, qpos, qvel, act, warm start, ctrl and applied forces."""

_REBUILT = ("environment", "physics", "task", "_renderer", "_rollout_env")
"""Adapter fields that are built again on unpickling instead of being copied."""


def time_limit_options(task_options: dict[str, Any], max_cycles: int | None) -> dict[str, Any]:
    """Map PettingZoo's ``max_cycles`` onto the task option ``time_limit_steps`` (never both)."""
    if max_cycles is None:
        return dict(task_options)
    if "time_limit_steps" in task_options:
        raise TypeError(
            f"got both max_cycles={max_cycles!r} (PettingZoo's name) and time_limit_steps="
            f"{task_options['time_limit_steps']!r} for the same time limit; give one of them"
        )
    return {**task_options, "time_limit_steps": max_cycles}


def render_fps(control_timestep_s: float) -> int | float:
    """Frames per second of a video with one frame per control step (an int when it is whole)."""
    from weldcell.render import real_time_fps  # the one definition, shared with `weldcell render`

    fps = real_time_fps(control_timestep_s)
    return int(round(fps)) if abs(fps - round(fps)) < 1e-9 else fps


class CellAdapter:
    """Holds ``weldcell.load(...)`` and the bits both adapters expose."""

    metadata: dict[str, Any] = {}

    def _init_cell(self, scene, render_mode: str | None, task_options: dict) -> None:
        if render_mode not in (None, "rgb_array"):
            raise OptionError(f"render_mode={render_mode!r}: the only render mode is 'rgb_array' (headless)")
        self._init_args = (scene, render_mode, dict(task_options))
        self.render_mode = render_mode
        self.environment = load(scene, **task_options)
        self.physics = self.environment.physics
        self.task = self.environment.task
        self.n_robots = self.task.n_robots
        self.obs_size = self.task.observer.size
        # Per instance: videos play in real time whatever control_timestep_s is.
        self.metadata = {**type(self).metadata, "render_fps": render_fps(self.task.config.control_timestep_s)}
        self._renderer = None
        self._trails: list[list[np.ndarray]] = [[] for _ in range(self.n_robots)]
        self._needs_reset = True
        """True before the first reset() and once an episode has ended: step() then refuses."""

    @property
    def scene(self):
        """The current layout (it changes every episode with ``scene="random:N,M,K"``)."""
        return self.task.scene

    def _seed(self, seed: int | None) -> None:
        if seed is not None:
            self.task.random.seed(int(seed) % 2**32)

    def _check_running(self) -> None:
        if self._needs_reset:
            # dm_control would silently start a new episode and drop the action.
            raise ActionError("step() before reset() or after the episode ended; call reset() first")

    def _record_trails(self, reset: bool = False) -> None:
        self._steps = 0 if reset else self._steps + 1  # for the frame overlay's step counter
        if self.render_mode is None:
            return
        if reset:
            self._trails = [[] for _ in range(self.n_robots)]
        for trail, p in zip(self._trails, self.task.positions):
            trail.append(p.copy())

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            return None
        if self._renderer is None:
            from weldcell.render import SceneRenderer

            self._renderer = SceneRenderer(self.physics.model.ptr)
        from weldcell.render import FrameInfo

        trails = [np.array(t) for t in self._trails]
        cfg, state = self.task.config, self.task.state
        # The same overlay as `weldcell render` (step counter, arcs welded, seam legend), so videos
        # recorded through the adapters (Gymnasium's RecordVideo) read the same.
        info = FrameInfo(getattr(self, "_steps", 0), cfg.time_limit_steps, cfg.control_timestep_s, state.arcs_welded, self.task.n_arcs)
        return self._renderer.render(self.physics.data.ptr, arc_status=state.arc_status, trails=trails, info=info)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # --- copy.deepcopy and pickle --------------------------------------------

    def __getstate__(self) -> dict[str, Any]:
        m, d = self.physics.model.ptr, self.physics.data.ptr
        physics_state = np.empty(mujoco.mj_stateSize(m, _PHYSICS_STATE))
        mujoco.mj_getState(m, d, physics_state, _PHYSICS_STATE)
        state = {k: v for k, v in self.__dict__.items() if k not in _REBUILT}
        state["_cell_state"] = {
            "task": self.task.cells.cell_state(0),  # plain NumPy state (a random: layout pickles as MJCF text)
            "physics": physics_state,
            # dm_control's episode bookkeeping has no public setter.
            "steps": (self.environment._step_count, self.environment._reset_next_step),
        }
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        state = dict(state)
        cell = state.pop("_cell_state")
        self._init_cell(*state["_init_args"])
        self.__dict__.update(state)
        self.task.cells.set_cell_state(0, cell["task"])  # a random: scene is in this episode's layout again
        self.physics.bind_scene(self.task.scene)
        m, d = self.physics.model.ptr, self.physics.data.ptr
        mujoco.mj_setState(m, d, cell["physics"], _PHYSICS_STATE)
        mujoco.mj_forward(m, d)  # derived quantities (positions of bodies, contacts) for rendering
        self.physics.push()
        self.environment._step_count, self.environment._reset_next_step = cell["steps"]
