"""MADDPG learns: a small fixed budget on a 2-robot, 2-arc cell without obstacles.

Each robot starts 0.35 m below its own arc (capture radius 0.1 m, start jitter
0.05 m); the untrained actors weld nothing, a trained pair welds both arcs in
most evaluation episodes. Small networks and short episodes keep this well
inside the CI budget (about 15 s on 2 cores).

The outcome of a training run depends on the last bits of the CPU's float
kernels (summation order differs between AVX-512, AVX2 and plain kernels, and
training amplifies it), so this test must hold for *any* seed on *any* CPU,
not for one seed on ours. ``scripts/check_learning_kernels.sh`` runs it for
seeds 0-9 under ``ATEN_CPU_CAPABILITY=default|avx2`` and ``MKL_CBWR=COMPATIBLE``
(which emulate other machines' kernels); ``WELDCELL_LEARNING_SEEDS=0-9`` picks
the seeds here (default: seed 0). Measured over those 40 runs (2026-12-15,
after the learner issue's changes): the best checkpoint welded both arcs in
100 % of the 20 evaluation episodes in every run, against the 80 % asked
below; the final checkpoint in 80-100 % (80 % once, 90-95 % four times; the same
summary again after the critics' first-layer change, 2026-12-15 13:10). Again
with the trainer of 2026-12-22 (189a185; avx2 gives this AMD machine's native
runs): best 100 % in 40 of 40, final 100 % in 37, 70 % twice (seed 1, native
and avx2), 80 % once (seed 5, plain kernels). The final is printed, not
asserted: one change earlier (the pre-tanh penalty not yet masked for welding
samples) it fell to 0 % in 2 of the 40 runs, so it is
not yet a property the learner holds on every CPU (docs/learner.md, "Why
evaluations collapsed").
"""

from __future__ import annotations

import dataclasses
import os
import time

import pytest

import weldcell
from agents.config import FAST
from agents.policy import MADDPGPolicy
from agents.trainer import Trainer
from conftest import cell_xml
from weldcell.evaluation import evaluate

ROBOTS = [("robot_a", -0.4, -0.5), ("robot_b", 0.4, -0.5)]
ARCS = [("1", (-0.4, -0.15), (-0.4, -0.05)), ("2", (0.4, -0.15), (0.4, -0.05))]
TASK = {"time_limit_steps": 50, "start_jitter_m": 0.05, "capture_radius_m": 0.1}

CONFIG = dataclasses.replace(
    FAST,
    actor_hidden=(64, 64),
    critic_hidden=(64, 64),
    batch_size=64,
    update_every_steps=2,
    warmup_episodes=3,
    noise_std_start=0.5,
    noise_std_end=0.1,
    noise_decay_episodes=60,
    buffer_size=20_000,
    episodes=150,
    # Why these differ from the fast preset (seeds 0-9 x 4 CPU kernels; min over runs of the best
    # checkpoint's completion): with the critic's gradient clipped at 0.5 (clipped in most updates),
    # tau 0.01, 100 episodes and a 5-episode selection, one run in ten fell to 60 %; unclipped
    # with a 20-episode selection, 75 %; with tau 0.05 as well, 85 %; with 150 episodes too, 100 %.
    grad_clip_norm=0.0,
    tau=0.05,
    # Lowe et al.'s penalty on the actors' pre-tanh outputs (1e-3): without it 19 % of the learned
    # actions sat beyond tanh(±2), where the actor's gradient vanishes, and the evaluations swung
    # (after the first 95 % evaluation, 71 % of the later ones reached 90 %; with it 12 % and 79 %,
    # and the final checkpoint welded both arcs in >= 95 % of 100 episodes in 10 of 10 seeds).
    actor_action_l2=1e-3,
    eval_every_episodes=5,
    eval_episodes=20,
    checkpoint_every_episodes=150,
    save_buffer=False,
    # A second thread buys nothing on networks this small (17.0 s against 16.9 s for this test), and
    # the seeds x kernels check behind the figures above ran on one.
    torch_threads=1,
    seed=0,
)


def _seeds() -> list[int]:
    """WELDCELL_LEARNING_SEEDS: "0", "0,3,5" or "0-9" (default "0")."""
    text = os.environ.get("WELDCELL_LEARNING_SEEDS", "0")
    seeds: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        seeds += range(int(lo), int(hi or lo) + 1)
    return seeds


def _completion(env, actors, agents, obs_dim) -> float:
    policy = MADDPGPolicy(actors, agents, obs_dim)
    return evaluate(env, policy, episodes=20, seed=123).metrics["completion_rate"]


@pytest.mark.parametrize("seed", _seeds())
def test_maddpg_learns_to_weld_both_arcs(tmp_path, write_scene, seed):
    scene = write_scene(cell_xml(ROBOTS, ARCS))
    trainer = Trainer(dataclasses.replace(CONFIG, seed=seed), str(scene), TASK, tmp_path / "run", log=lambda _: None)
    env = weldcell.parallel_env(str(scene), **TASK)
    untrained = _completion(env, trainer.learner.actors, trainer.agents, trainer.obs_dim)

    start = time.perf_counter()
    result = trainer.train(progress=False)
    elapsed = time.perf_counter() - start

    from agents import load_policy

    best = evaluate(env, load_policy(result.best_checkpoint, device="cpu"), episodes=20, seed=123).metrics
    final = evaluate(env, load_policy(result.latest_checkpoint, device="cpu"), episodes=20, seed=123).metrics
    print(f"learning test, seed {seed}: {result.episodes} episodes, {result.updates} updates in {elapsed:.1f} s; "
          f"completion {untrained:.0%} -> best {best['completion_rate']:.0%}, final {final['completion_rate']:.0%}")
    assert untrained <= 0.1, untrained
    assert best["completion_rate"] >= 0.8, (best, elapsed)
    assert best["arcs_welded_mean"] >= 1.8
    # The final checkpoint is printed, not asserted: it does not yet hold on every seed and CPU (module docstring).
