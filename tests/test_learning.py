"""MADDPG learns: a small fixed budget on a 2-robot, 2-arc cell without obstacles.

Each robot starts 0.35 m below its own arc (capture radius 0.1 m, start jitter
0.05 m); the untrained actors weld nothing,
a trained pair welds both arcs in most evaluation episodes. Small networks
and short episodes keep this well inside the CI budget (< 60 s on 2 cores).
"""

from __future__ import annotations

import dataclasses
import time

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
    noise_decay_episodes=40,
    buffer_size=20_000,
    episodes=100,
    eval_every_episodes=10,
    eval_episodes=5,
    checkpoint_every_episodes=100,
    save_buffer=False,
    seed=0,
)


def _completion(env, actors, agents, obs_dim) -> float:
    policy = MADDPGPolicy(actors, agents, obs_dim)
    return evaluate(env, policy, episodes=20, seed=123).metrics["completion_rate"]


def test_maddpg_learns_to_weld_both_arcs(tmp_path, write_scene):
    scene = write_scene(cell_xml(ROBOTS, ARCS))
    trainer = Trainer(CONFIG, str(scene), TASK, tmp_path / "run", log=lambda _: None)
    env = weldcell.parallel_env(str(scene), **TASK)
    untrained = _completion(env, trainer.learner.actors, trainer.agents, trainer.obs_dim)

    start = time.perf_counter()
    result = trainer.train(progress=False)
    elapsed = time.perf_counter() - start

    from agents import load_policy

    best = evaluate(env, load_policy(result.best_checkpoint, device="cpu"), episodes=20, seed=123).metrics
    assert untrained <= 0.1, untrained
    assert best["completion_rate"] >= 0.8, (best, elapsed)
    assert best["arcs_welded_mean"] >= 1.8
    print(f"learning test: {result.episodes} episodes, {result.updates} updates in {elapsed:.1f} s; "
          f"completion {untrained:.0%} -> {best['completion_rate']:.0%}")
