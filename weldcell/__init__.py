"""weldcell: a MuJoCo welding cell for multi-robot reinforcement learning.

Entry points (a contract, SPEC §4):

- :func:`weldcell.load` -> a dm_control ``control.Environment`` (dm_env API);
- :func:`weldcell.parallel_env` -> a PettingZoo ``ParallelEnv``;
- ``gymnasium.make("weldcell/WeldCell-v0", ...)`` -> a Gymnasium env (joint action).
"""

from weldcell import _gl  # noqa: F401  (must run before mujoco is imported: picks MUJOCO_GL)

from weldcell.errors import WeldcellError
from weldcell.rewards import WEIGHT_PRESETS
from weldcell.scene import Scene, load_scene
from weldcell.task import TaskConfig, WeldingTask, load

__all__ = ["load", "parallel_env", "load_scene", "Scene", "TaskConfig", "WeldingTask", "WEIGHT_PRESETS", "WeldcellError"]


def parallel_env(scene="paper", render_mode: str | None = None, **task_options):
    """A PettingZoo ``ParallelEnv``: one agent per robot, named after the robot body."""
    from weldcell.envs.pettingzoo_env import WeldCellParallelEnv

    return WeldCellParallelEnv(scene=scene, render_mode=render_mode, **task_options)


def _register_gymnasium() -> None:
    import gymnasium

    if "weldcell/WeldCell-v0" not in gymnasium.registry:
        gymnasium.register(id="weldcell/WeldCell-v0", entry_point="weldcell.envs.gymnasium_env:WeldCellEnv")


_register_gymnasium()
