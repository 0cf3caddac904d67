"""weldcell: a MuJoCo welding cell for multi-robot reinforcement learning.

Entry points (a contract, SPEC §4):

- :func:`weldcell.load` -> a dm_control ``control.Environment`` (dm_env API);
- :func:`weldcell.parallel_env` -> a PettingZoo ``ParallelEnv``;
- ``gymnasium.make("weldcell/WeldCell-v0", ...)`` -> a Gymnasium env (joint action).
"""

from weldcell import _gl  # noqa: F401  (must run before mujoco is imported: picks MUJOCO_GL)
