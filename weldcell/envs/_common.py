"""What both adapters share: the dm_control environment, per-step info, and rendering with trails."""

from __future__ import annotations

import numpy as np

from weldcell.task import load


class CellAdapter:
    """Holds ``weldcell.load(...)`` and the bits both adapters expose."""

    def _init_cell(self, scene, render_mode: str | None, task_options: dict) -> None:
        if render_mode not in (None, "rgb_array"):
            from weldcell.errors import OptionError

            raise OptionError(f"render_mode={render_mode!r}: the only render mode is 'rgb_array' (headless)")
        self.render_mode = render_mode
        self.environment = load(scene, **task_options)
        self.physics = self.environment.physics
        self.task = self.environment.task
        self.n_robots = self.task.n_robots
        self.obs_size = self.task.observer.size
        self._renderer = None
        self._trails: list[list[np.ndarray]] = [[] for _ in range(self.n_robots)]

    @property
    def scene(self):
        """The current layout (it changes every episode with ``scene="random:N,M,K"``)."""
        return self.task.scene

    def _seed(self, seed: int | None) -> None:
        if seed is not None:
            self.task.random.seed(int(seed) % 2**32)

    def _record_trails(self, reset: bool = False) -> None:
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
        trails = [np.array(t) for t in self._trails]
        return self._renderer.render(self.physics.data.ptr, arc_status=self.task.state.arc_status, trails=trails)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
