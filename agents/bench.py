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
import os
import tempfile
import time
from collections.abc import Callable
from typing import Any

import numpy as np


def _update_step(config: Any, n_agents: int, obs_dim: int, act_dim: int, n_arcs: int | None) -> Callable[[], None]:
    """One sampled minibatch and one :meth:`agents.maddpg.MADDPG.update` per call, on random data (warmed up).

    Minibatches are drawn as in training (one index tensor per update; one
    minibatch per robot where the config says so).
    """
    from agents.buffer import ReplayBuffer
    from agents.maddpg import MADDPG

    learner = MADDPG(n_agents, obs_dim, act_dim, config, n_arcs=n_arcs)
    rng = np.random.default_rng(0)
    buffer = ReplayBuffer(10_000, n_agents, obs_dim, act_dim, seed=0)
    rows = 5_000
    buffer.add_batch(rng.normal(size=(rows, n_agents, obs_dim)).astype(np.float32), rng.uniform(-1, 1, (rows, n_agents, act_dim)).astype(np.float32),
                     rng.normal(size=(rows, n_agents)).astype(np.float32), rng.normal(size=(rows, n_agents, obs_dim)).astype(np.float32),
                     np.zeros(rows), np.zeros(rows))
    minibatches = n_agents if config.sample_per_agent else None

    def step() -> None:
        learner.update(buffer.sample(config.batch_size, minibatches=minibatches))

    for _ in range(10):  # warm up the allocator
        step()
    return step


def _rate(step: Callable[[], None], seconds: float, at_least: int = 3) -> float:
    """Calls of ``step`` per second over about ``seconds`` (and at least ``at_least`` calls)."""
    done, start = 0, time.perf_counter()
    while done < at_least or time.perf_counter() - start < seconds:
        step()
        done += 1
    return done / (time.perf_counter() - start)


def update_throughput(config: Any, n_agents: int, obs_dim: int, act_dim: int = 2, seconds: float = 10.0, n_arcs: int | None = None) -> float:
    """MADDPG updates per second at ``config.batch_size`` (random data, torch's current thread count)."""
    return _rate(_update_step(config, n_agents, obs_dim, act_dim, n_arcs), seconds)


def update_floor_rows(config: Any, n_agents: int, obs_dim: int, act_dim: int = 2, seconds: float = 10.0,
                      batch_sizes: tuple[int, ...] = (128, 256, 1024), n_arcs: int | None = None, rounds: int = 5) -> list[dict[str, Any]]:
    """Per batch size: updates/s, the update's GFLOP, the bmm rate on its layer shapes, and time / floor.

    The updates are timed in ``rounds`` rounds of ``seconds / rounds``, each followed by the best bmm
    rate on the update's layer shapes in the same process and threads; a round's ratio sets its
    update time against the floor at the rate measured right after it, and the row gives the medians
    (``floor_ratio``) and the spread (``floor_ratio_range``). On a shared VM the machine's matmul rate
    moved 40 % between rounds a minute apart (101-169 GFLOP/s), so one long timing and one rate measured
    after it compared two different machines.
    """
    from agents.flops import layer_shapes, matmul_rate, update_flops

    rows: list[dict[str, Any]] = []
    for batch in batch_sizes:
        cfg = dataclasses.replace(config, batch_size=batch, buffer_size=max(config.buffer_size, batch))
        step = _update_step(cfg, n_agents, obs_dim, act_dim, n_arcs)
        if cfg.arch != "mlp":  # the floor counts the MLPs' batched products; the entity networks have no such count yet
            rows.append({"batch": batch, "updates_per_s": _rate(step, seconds), "gflop": None, "matmul_gflops": None,
                         "floor_ratio": None, "floor_ratio_range": None})
            continue
        flops = update_flops(cfg, n_agents, obs_dim, act_dim, n_arcs)
        shapes = layer_shapes(cfg, n_agents, obs_dim, act_dim, n_arcs)
        rates, peaks = [], []
        for _ in range(rounds):
            rates.append(_rate(step, seconds / rounds))
            peaks.append(matmul_rate(shapes, seconds=0.1))
        ratios = [peak / (rate * flops) for rate, peak in zip(rates, peaks)]  # (1 / rate) / (flops / peak)
        rows.append({"batch": batch, "updates_per_s": float(np.median(rates)), "gflop": flops / 1e9,
                     "matmul_gflops": float(np.median(peaks)) / 1e9, "floor_ratio": float(np.median(ratios)),
                     "floor_ratio_range": (min(ratios), max(ratios))})
    return rows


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
    preset: str | None = None, scene: str = "paper", seconds: float = 10.0, episodes: int = 20, out: Callable[[str], None] = print,
    torch_threads: tuple[int, ...] = (1, 2), arch: str | None = None, rounds: int = 5,
) -> None:
    """Print updates/s and the time over the arithmetic floor at batch 128, 256 and 1024 for each torch
    thread count, then a short training run's env steps/s and updates/s.
    """
    import torch

    import weldcell
    from agents.config import DEFAULT_PRESET, get_preset
    from agents.maddpg import flush_denormals_in_process, resolve_threads
    from weldcell.benchmarks.common import machine_line

    flush_denormals_in_process()  # as `weldcell train` does

    preset = preset or DEFAULT_PRESET
    config = get_preset(preset)
    if arch is not None:
        config = dataclasses.replace(config, arch=arch)
    env = weldcell.parallel_env(scene)
    n, obs_dim = len(env.possible_agents), int(env.observation_space(env.possible_agents[0]).shape[0])
    n_arcs = len(env.scene.arcs)
    env.close()
    out(f"machine: {machine_line()}; torch {torch.__version__}, OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY', '(unset)')}")
    out(f"scene {scene}: {n} robots, obs_dim {obs_dim}; preset {preset} ({config.algo}, {config.arch} networks)")
    out(f"medians of {rounds} rounds, each timed against the bmm rate measured right after it")
    out("threads  batch  updates/s  GFLOP/update  bmm GFLOP/s  time / arithmetic floor (rounds' range)")
    for threads in torch_threads:
        torch.set_num_threads(threads)
        for row in update_floor_rows(config, n, obs_dim, seconds=seconds, n_arcs=n_arcs, rounds=rounds):
            if row["floor_ratio"] is None:
                out(f"{threads:7d}  {row['batch']:5d}  {row['updates_per_s']:9.1f}  {'-':>12}  {'-':>11}  - (counted for the mlp networks only)")
                continue
            low, high = row["floor_ratio_range"]
            out(f"{threads:7d}  {row['batch']:5d}  {row['updates_per_s']:9.1f}  {row['gflop']:12.2f}  {row['matmul_gflops']:11.0f}  "
                f"{row['floor_ratio']:.2f}x ({low:.2f}-{high:.2f})")
    torch.set_num_threads(resolve_threads(config.torch_threads))
    if episodes > 0:
        steps, updates = training_throughput(config, scene, episodes)
        out(f"training ({episodes} episodes): {steps:.0f} env steps/s overall, {updates:.1f} updates/s while updating")
