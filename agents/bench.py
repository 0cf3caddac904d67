"""``weldcell bench learner``: MADDPG updates/s and training env steps/s, printed (not asserted).

1. updates/s: :meth:`agents.maddpg.MADDPG.update` on random minibatches of
   the preset's batch size, with the scene's robot count and observation size
   (no env);
2. env steps/s while training: a short :class:`agents.trainer.Trainer` run
   past warm-up, acting with noise, storing and updating as in a real run.

It lives with the learner it measures: the simulation (:mod:`weldcell`,
its benchmarks included) never imports :mod:`agents`; the CLI, which wires
the two, calls :func:`learner_bench`. The timing helpers it shares with the
other benchmarks come from :mod:`weldcell.benchmarks.common`.

Numbers depend on the machine and on what else runs on it; compare them only
on the same machine.
"""

from __future__ import annotations

import dataclasses
import tempfile
import time
from collections.abc import Callable
from typing import Any

import numpy as np


def update_throughput(config: Any, n_agents: int, obs_dim: int, act_dim: int = 2, seconds: float = 10.0) -> float:
    """MADDPG updates per second at ``config.batch_size`` (random data, CPU threads as configured).

    """
    import torch

    from agents.buffer import ReplayBuffer
    from agents.maddpg import MADDPG

    torch.set_num_threads(config.torch_threads)
    learner = MADDPG(n_agents, obs_dim, act_dim, config)
    rng = np.random.default_rng(0)
    buffer = ReplayBuffer(10_000, n_agents, obs_dim, act_dim, seed=0)
    for _ in range(2_000):
        buffer.add(rng.normal(size=(n_agents, obs_dim)), rng.uniform(-1, 1, (n_agents, act_dim)), rng.normal(size=n_agents),
                   rng.normal(size=(n_agents, obs_dim)), False, False)
    for _ in range(10):  # warm up the allocator
        learner.update(buffer.sample(config.batch_size))
    done, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        learner.update(buffer.sample(config.batch_size))
        done += 1
    return done / (time.perf_counter() - start)


def training_throughput(config: Any, scene: str, episodes: int = 20) -> tuple[float, float]:
    """(env steps/s, updates/s while updating) of a short training run past warm-up.

    """
    from agents.trainer import Trainer

    config = dataclasses.replace(config, warmup_episodes=2, episodes=episodes, eval_every_episodes=0, save_buffer=False,
                                 checkpoint_every_episodes=max(episodes, 1))
    with tempfile.TemporaryDirectory() as tmp:
        result = Trainer(config, scene, {"start_jitter_m": 0.05}, tmp, log=lambda _: None).train(progress=False)
    return result.env_steps_per_s, result.updates_per_s


def learner_bench(
    preset: str = "fast", scene: str = "paper", seconds: float = 10.0, episodes: int = 20, out: Callable[[str], None] = print
) -> None:
    """Print updates/s at three batch sizes, then a short training run's env steps/s and updates/s.

    """
    import torch

    import weldcell
    from agents.config import get_preset
    from weldcell.benchmarks.common import machine_line

    config = get_preset(preset)
    env = weldcell.parallel_env(scene)
    n, obs_dim = len(env.possible_agents), int(env.observation_space(env.possible_agents[0]).shape[0])
    env.close()
    out(f"machine: {machine_line()}; torch {torch.__version__}, {config.torch_threads} thread(s)")
    out(f"scene {scene}: {n} robots, obs_dim {obs_dim}; preset {preset}")
    for label, cfg in (
        (f"batch {config.batch_size}", config),
        ("batch 256", dataclasses.replace(config, batch_size=256)),
        ("batch 1024 (paper)", dataclasses.replace(config, batch_size=1024)),
    ):
        out(f"updates/s, {label:<18}: {update_throughput(cfg, n, obs_dim, seconds=seconds):7.1f}")
    if episodes > 0:
        steps, updates = training_throughput(config, scene, episodes)
        out(f"training ({episodes} episodes): {steps:.0f} env steps/s overall, {updates:.1f} updates/s while updating")
