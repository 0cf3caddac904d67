"""PettingZoo-style versioned module: ``from weldcell import weldcell_v0``.

As PettingZoo's own environments do:

- ``weldcell_v0.parallel_env(...)``: the native :class:`~pettingzoo.ParallelEnv` (one agent per robot);
- ``weldcell_v0.env(...)``: the AEC version (robots act in turn, stepped together), order-enforced;
- ``weldcell_v0.raw_env(...)``: the AEC version without PettingZoo's wrappers.

Each takes ``scene``, ``render_mode``, ``max_cycles`` (PettingZoo's name for the
task option ``time_limit_steps``; give one of them) and the task options of
:func:`weldcell.load`. The version bumps when observations, rewards or
dynamics change in a way that makes results incomparable.
"""

from __future__ import annotations

from pettingzoo import AECEnv
from pettingzoo.utils.conversions import parallel_to_aec_wrapper
from pettingzoo.utils.wrappers import OrderEnforcingWrapper

from weldcell.envs.pettingzoo_env import WeldCellParallelEnv


def parallel_env(scene="paper", render_mode: str | None = None, max_cycles: int | None = None, **task_options) -> WeldCellParallelEnv:
    """The ParallelEnv: every robot acts at once, rewards per robot (eqs. 2-5)."""
    return WeldCellParallelEnv(scene=scene, render_mode=render_mode, max_cycles=max_cycles, **task_options)


class raw_env(parallel_to_aec_wrapper):  # noqa: N801  (PettingZoo's name)
    """The AEC env converted from :func:`parallel_env`, without wrappers (a class, so ``isinstance`` works)."""

    def __init__(self, scene="paper", render_mode: str | None = None, max_cycles: int | None = None, **task_options) -> None:
        super().__init__(parallel_env(scene, render_mode, max_cycles, **task_options))


def env(scene="paper", render_mode: str | None = None, max_cycles: int | None = None, **task_options) -> AECEnv:
    """The AEC env, as ``pettingzoo.utils.parallel_to_aec`` makes it (order-enforced)."""
    return OrderEnforcingWrapper(raw_env(scene, render_mode, max_cycles, **task_options))
