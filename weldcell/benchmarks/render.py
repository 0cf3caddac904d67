"""``weldcell bench render``: frames per second of :class:`weldcell.render.SceneRenderer`."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from weldcell.benchmarks.common import Case


def render_cases(scene: str, width: int, height: int, trail_steps: int = 200) -> tuple[list[Case], Callable[[], None]]:
    """Frames of the scene with and without trails (``trail_steps`` points per robot); and a closer."""
    import mujoco

    from weldcell.render import SceneRenderer
    from weldcell.scene import load_scene

    loaded = load_scene(scene)
    model = loaded.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    renderer = SceneRenderer(model, width, height)
    status = np.arange(len(loaded.arcs)) % 3
    rng = np.random.default_rng(0)
    trails = [r.start + np.cumsum(rng.normal(0, 0.01, (trail_steps, 2)), axis=0) for r in loaded.robots]

    def plain(n: int) -> None:
        for _ in range(n):
            renderer.render(data)

    def decorated(n: int) -> None:
        for _ in range(n):
            renderer.render(data, status, trails)

    cases = [
        Case(f"frame {width}x{height}", plain, "render", "no trails"),
        Case(f"frame {width}x{height} + trails", decorated, "render", f"{trail_steps}-point trail per robot, seam colours"),
    ]
    return cases, renderer.close
