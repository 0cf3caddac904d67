"""Learner throughput: MADDPG updates/s and training env steps/s, printed (not asserted).

    .venv/bin/python -m agents.bench [--preset fast] [--scene paper] [--seconds 10]

1. updates/s: :meth:`MADDPG.update` on random minibatches of the preset's batch
   size, with the scene's robot count and observation size (no env);
2. env steps/s while training: a short :class:`Trainer` run past warm-up,
   acting with noise, storing and updating as in a real run.

Numbers depend on the machine and on what else runs on it; compare them only
on the same machine.
"""

from __future__ import annotations

import argparse
import dataclasses
import platform
import tempfile
import time

import numpy as np
import torch

import weldcell
from agents.buffer import ReplayBuffer
from agents.config import get_preset
from agents.maddpg import MADDPG
from agents.trainer import Trainer


def update_throughput(config, n_agents: int, obs_dim: int, act_dim: int = 2, seconds: float = 10.0) -> float:
    """MADDPG updates per second at ``config.batch_size`` (random data, CPU threads as configured)."""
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


def training_throughput(config, scene: str, episodes: int = 20) -> tuple[float, float]:
    """(env steps/s, updates/s while updating) of a short training run past warm-up."""
    config = dataclasses.replace(config, warmup_episodes=2, episodes=episodes, eval_every_episodes=0, save_buffer=False,
                                 checkpoint_every_episodes=max(episodes, 1))
    with tempfile.TemporaryDirectory() as tmp:
        result = Trainer(config, scene, {"start_jitter_m": 0.05}, tmp, log=lambda _: None).train(progress=False)
    return result.env_steps_per_s, result.updates_per_s


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--preset", default="fast")
    parser.add_argument("--scene", default="paper")
    parser.add_argument("--seconds", type=float, default=10.0, help="seconds of updates to time (default: 10)")
    parser.add_argument("--episodes", type=int, default=20, help="episodes of the training run (default: 20)")
    args = parser.parse_args()
    config = get_preset(args.preset)
    env = weldcell.parallel_env(args.scene)
    n, obs_dim = len(env.possible_agents), int(env.observation_space(env.possible_agents[0]).shape[0])
    print(f"machine: {platform.processor() or platform.machine()}, torch {torch.__version__}, {config.torch_threads} thread(s)")
    print(f"scene {args.scene}: {n} robots, obs_dim {obs_dim}; preset {args.preset}")
    for label, cfg in (
        (f"batch {config.batch_size}", config),
        ("batch 256", dataclasses.replace(config, batch_size=256)),
        ("batch 1024 (paper)", dataclasses.replace(config, batch_size=1024)),
    ):
        print(f"updates/s, {label:<18}: {update_throughput(cfg, n, obs_dim, seconds=args.seconds):7.1f}")
    steps, updates = training_throughput(config, args.scene, args.episodes)
    print(f"training ({args.episodes} episodes): {steps:.0f} env steps/s overall, {updates:.1f} updates/s while updating")


if __name__ == "__main__":
    main()
