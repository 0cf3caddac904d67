"""The one rollout loop: the same episodes, with the same results, however many cells run them at once."""

from __future__ import annotations

import numpy as np
import pytest

import weldcell
from weldcell.errors import OptionError
from weldcell.evaluation import evaluate
from weldcell.policies import GreedyPolicy
from weldcell.rollout import run_episodes


@pytest.mark.parametrize("scene", ["paper", "random:2,3,1"])
def test_batched_evaluation_gives_each_seed_the_same_episode_as_one_cell(scene):
    env = weldcell.parallel_env(scene, start_jitter_m=0.05)
    one = evaluate(env, GreedyPolicy(), episodes=5, seed=3)
    four = evaluate(env, GreedyPolicy(), episodes=5, seed=3, num_envs=4)
    assert [e.seed for e in four.episodes] == [3, 4, 5, 6, 7]
    for a, b in zip(one.episodes, four.episodes):
        assert a.to_dict() == b.to_dict()
    assert one.metrics == four.metrics
    if scene == "paper":
        assert one.metrics["completion_rate"] == 1.0  # greedy welds the paper cell


def test_contacts_path_and_returns_are_counted_from_the_steps():
    venv = weldcell.vector_env("paper", num_envs=2, autoreset_mode="disabled", time_limit_steps=30)

    class Push:
        """Every robot pushes +x: they reach the east wall and press on it."""

        def reset(self, env):
            self.agents = env.possible_agents

        def act(self, observations):
            return {a: np.array([1.0, 0.0]) for a in observations}

    steps = []
    results = run_episodes(venv, Push(), [0, 1, 2], on_step=lambda env, s: steps.append(s.copy()), record_trajectories=True)
    assert [r.seed for r in results] == [0, 1, 2] and all(r.steps == 30 and not r.completed for r in results)
    for r in results:
        assert r.trajectory.shape == (31, 3, 2)
        # Path length: the end-of-step positions' steps, summed per robot.
        np.testing.assert_allclose(r.path_length_m, np.linalg.norm(np.diff(r.trajectory, axis=0), axis=2).sum(axis=0))
        # robot_2 starts 0.24 m from the east wall (x = 0.75, radius 0.01): after 1 s at full force it presses on it.
        assert r.trajectory[-1, 2, 0] == pytest.approx(0.99, abs=5e-3)
    np.testing.assert_allclose(results[0].returns, results[1].returns)  # no jitter: the same episode
    assert steps[0].tolist() == [0, 0] and steps[-1].tolist() == [30, -1]  # the third episode ran alone


def test_the_loop_needs_an_env_without_autoreset():
    with pytest.raises(OptionError, match="disabled"):
        run_episodes(weldcell.vector_env("paper", num_envs=1), GreedyPolicy(), [0])


def test_a_trained_policy_acts_for_the_whole_batch_in_one_call_as_it_would_per_cell():
    import torch

    from agents.networks import Actors
    from agents.policy import MADDPGPolicy

    torch.manual_seed(0)
    venv = weldcell.vector_env("paper", num_envs=3, seed=0, start_jitter_m=0.05)
    obs, _ = venv.reset(seed=0)
    agents = [r.name for r in venv.scenes[0].robots]
    policy = MADDPGPolicy(Actors(3, venv.obs_size, 2, (64, 64)), agents, venv.obs_size)
    batch = policy.act_batch(obs)
    assert batch.shape == (3, 3, 2)
    for b in range(3):
        one = policy.act(dict(zip(agents, obs[b])))
        np.testing.assert_allclose(batch[b], np.stack([one[a] for a in agents]), atol=1e-6)
    # Through the rollout loop, batched or not: the same episodes, up to the float32 rounding of a batched
    # matmul against a one-row one (BLAS picks other kernels), which the 40 steps carry but do not grow.
    env = weldcell.parallel_env("paper", start_jitter_m=0.05, time_limit_steps=40)
    for a, b in zip(evaluate(env, policy, 3, num_envs=3).episodes, evaluate(env, policy, 3).episodes):
        assert (a.seed, a.steps, a.completed, a.arcs_welded) == (b.seed, b.steps, b.completed, b.arcs_welded)
        np.testing.assert_allclose(a.returns, b.returns, rtol=1e-4)
        np.testing.assert_allclose(a.path_length_m, b.path_length_m, rtol=1e-4)
