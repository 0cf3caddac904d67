"""The peers ``weldcell bench env`` compares with: dm_control point_mass, MPE2 and VMAS simple_spread.

A peer that cannot run is reported as what it is, in one line: not installed
(with the install command), or installed but failing to import (with its
version and the error). The ``bench`` extra (``pip install -e '.[bench]'``)
installs the versions this file was run against.
"""

from __future__ import annotations

import importlib.metadata
import sys
from typing import Any

from weldcell.benchmarks.common import ACTION_POOL, Case, dm_env_runner, parallel_runner, stepping, substeps_of

MPE2_VERSIONS = ">=1.2,<2"
"""mpe2 releases whose ``simple_spread_v4`` this bench was run against (1.2.0; the ``bench`` extra pins them)."""
VMAS_VERSIONS = ">=1.5,<1.6"
"""VMAS releases this bench was run against (1.5.2; the ``bench`` extra pins them)."""
EPISODE_STEPS = 200
"""Peer episodes are cut at weldcell's episode length (MPE's default is 25), so all reset as often."""


def import_problem(label: str, module: str, versions: str, exc: ImportError) -> str:
    """One line saying why a peer cannot run: ``module`` is missing, or which version failed and how."""
    install = f"pip install -e '.[bench]' (or pip install '{module}{versions}')"
    if isinstance(exc, ModuleNotFoundError) and exc.name == module:
        return f"{label} skipped: {module} is not installed; {install}"
    version = getattr(sys.modules.get(module), "__version__", None)
    if version is None:
        try:
            version = importlib.metadata.version(module)
        except importlib.metadata.PackageNotFoundError:
            version = "of unknown version"
    # Installed but broken, too old or too new (older mpe2 releases had simple_spread_v3): say what failed.
    return f"{label} skipped: {module} {version} failed to import: {type(exc).__name__}: {exc}; {install}"


POINT_MASS = "dm_control point_mass/easy"
MPE2_SPREAD = "MPE2 simple_spread (N=3, continuous)"


def point_mass_case(seed: int) -> Case:
    """dm_control's suite point_mass/easy, random actions (the dm_env peer)."""
    from dm_control import suite

    env = suite.load("point_mass", "easy", task_kwargs={"random": seed})
    return Case(POINT_MASS, dm_env_runner(env, seed), "peer", f"{substeps_of(env)} substep(s) per control step")


def mpe_case(seed: int) -> Case | str:
    """PettingZoo MPE simple_spread (N=3, continuous), or the line saying why it cannot run."""
    try:
        from mpe2 import simple_spread_v4
    except ImportError as exc:
        return import_problem("MPE2 simple_spread", "mpe2", MPE2_VERSIONS, exc)
    env = simple_spread_v4.parallel_env(N=3, continuous_actions=True, max_cycles=EPISODE_STEPS)
    return Case(MPE2_SPREAD, parallel_runner(env, seed), "peer", f"max_cycles={EPISODE_STEPS}")


def vmas_name(num_envs: int, substeps: int = 1) -> str:
    """Row label of VMAS simple_spread at batch size ``num_envs``."""
    extra = f", {substeps} substeps" if substeps != 1 else ""
    return f"VMAS simple_spread (B={num_envs}{extra})"


def _substepped_spread(substeps: int) -> Any:
    """VMAS simple_spread whose World takes ``substeps`` physics substeps per step.

    simple_spread's ``make_world`` has no substeps option (it builds ``World``
    with the default of 1), so this subclass sets the two fields that
    ``World(substeps=...)`` would set, right after the world is built.
    """
    from vmas.scenarios.mpe.simple_spread import Scenario

    class SubsteppedSpread(Scenario):
        def make_world(self, batch_dim: int, device: Any, **kwargs: Any) -> Any:
            world = super().make_world(batch_dim, device, **kwargs)
            world._substeps = substeps
            world._sub_dt = world._dt / substeps
            return world

    return SubsteppedSpread()


def vmas_case(num_envs: int, seed: int, substeps: int = 1, torch_threads: int | None = None) -> Case | str:
    """VMAS simple_spread (3 agents, continuous actions) on the torch CPU device, B sub-envs, or why not.

    VMAS steps every sub-env in one call of its own vectorised point physics
    (``substeps`` of them per step); it has no autoreset, and simple_spread
    ends only at ``max_steps``, when every sub-env ends together: one
    ``reset()`` then, as weldcell's envs reset after 200 steps.
    ``torch_threads`` sets torch's intra-op threads for the whole process
    (None keeps torch's default, one per core): on a busy machine torch's
    spinning threads can cost VMAS more than they give at these tensor sizes.
    """
    try:
        import vmas  # first: a missing vmas is told without importing torch
        import torch

        scenario = "simple_spread" if substeps == 1 else _substepped_spread(substeps)
    except ImportError as exc:
        return import_problem("VMAS simple_spread", "vmas", VMAS_VERSIONS, exc)  # one line for every batch size
    if torch_threads is not None:
        torch.set_num_threads(torch_threads)
    env = vmas.make_env(
        scenario, num_envs=num_envs, device="cpu", continuous_actions=True, max_steps=EPISODE_STEPS, seed=seed, n_agents=3
    )
    env.reset()
    generator = torch.Generator().manual_seed(seed)
    bounds = [(torch.as_tensor(s.low), torch.as_tensor(s.high)) for s in env.action_space]  # one Box per agent
    actions = [
        [low + (high - low) * torch.rand((num_envs, *low.shape), generator=generator) for low, high in bounds]
        for _ in range(ACTION_POOL)
    ]

    def step(i: int) -> None:
        _, _, dones, _ = env.step(actions[i % ACTION_POOL])
        if dones.any():
            env.reset()

    note = f"vmas {vmas.__version__}, torch CPU, {torch.get_num_threads()} thread(s), {substeps} substep(s), max_steps={EPISODE_STEPS}"
    return Case(vmas_name(num_envs, substeps), stepping(step), "peer", note, batch=num_envs)
