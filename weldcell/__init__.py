"""weldcell: a MuJoCo welding cell for multi-robot reinforcement learning.

Entry points (a contract, SPEC §4):

- :func:`weldcell.load` -> a dm_control ``control.Environment`` (dm_env API);
- :func:`weldcell.parallel_env` -> a PettingZoo ``ParallelEnv``;
- ``gymnasium.make("weldcell/WeldCell-v0", ...)`` -> a Gymnasium env (joint action);
- :func:`weldcell.vector_env` -> B cells stepped together, a Gymnasium ``VectorEnv`` of arrays;
- ``weldcell.weldcell_v0`` -> PettingZoo's versioned-module convention (``env()``, ``parallel_env()``, ``raw_env``).
"""

from weldcell import _gl  # noqa: F401  (must run before mujoco is imported: picks MUJOCO_GL)

from weldcell.errors import WeldcellError
from weldcell.rewards import WEIGHT_PRESETS
from weldcell.scene import Scene, load_scene
from weldcell.task import TaskConfig, WeldingTask, load
from weldcell.vector import WeldVectorEnv, vector_env

__all__ = ["load", "parallel_env", "vector_env", "WeldVectorEnv", "weldcell_v0", "load_scene", "Scene", "TaskConfig", "WeldingTask", "WEIGHT_PRESETS", "WeldcellError"]


def parallel_env(scene="paper", render_mode: str | None = None, **task_options):
    """A PettingZoo ``ParallelEnv``: one agent per robot, named after the robot body.

    ``max_cycles`` is accepted as PettingZoo's name for ``time_limit_steps``.
    """
    from weldcell.envs.pettingzoo_env import WeldCellParallelEnv

    return WeldCellParallelEnv(scene=scene, render_mode=render_mode, **task_options)


def __getattr__(name: str):
    # weldcell_v0 imports pettingzoo's wrappers: load it on first use, not with every `import weldcell`.
    if name == "weldcell_v0":
        import importlib

        return importlib.import_module("weldcell.weldcell_v0")
    raise AttributeError(f"module 'weldcell' has no attribute {name!r}")


def _register_gymnasium() -> None:
    import gymnasium

    if "weldcell/WeldCell-v0" not in gymnasium.registry:
        # max_episode_steps: the default time_limit_steps (the env truncates there itself too); clients
        # such as TorchRL and SB3's wrappers read the episode length from the spec.
        gymnasium.register(
            id="weldcell/WeldCell-v0", entry_point="weldcell.envs.gymnasium_env:WeldCellEnv",
            max_episode_steps=TaskConfig.time_limit_steps,
        )


_register_gymnasium()
