"""weldcell.vector_env: B cells in one batch reproduce B single envs step for step, and follow gymnasium.vector."""

from __future__ import annotations

import numpy as np
import pytest

import weldcell
from weldcell.errors import ActionError, OptionError
from weldcell.policies import GreedyPolicy


def _single_step(env, action):
    obs, reward, term, trunc, info = env.step({a: action[i] for i, a in enumerate(env.possible_agents)})
    agents = env.possible_agents
    return (
        np.stack([obs[a] for a in agents]), np.array([reward[a] for a in agents]),
        bool(term[agents[0]]), bool(trunc[agents[0]]), info,
    )


def _compare(single, venv, b, obs, rew, infos, tol=1e-9):
    task, cells = single.task, venv.cells
    np.testing.assert_allclose(cells.positions[b], task.positions, atol=tol, rtol=0)
    np.testing.assert_allclose(cells.velocities[b], task.velocities, atol=tol, rtol=0)
    np.testing.assert_allclose(obs, np.stack([single._local[i] for i in range(single.n_robots)]), atol=tol, rtol=0)
    np.testing.assert_allclose(rew, task.rewards, atol=tol, rtol=0)
    np.testing.assert_array_equal(infos["robot_arc"][b], task.state.robot_arc)
    np.testing.assert_array_equal(infos["obstacle_collision"][b], task.obstacle_hit)
    np.testing.assert_array_equal(infos["robot_collision"][b], task.robot_hit)
    np.testing.assert_allclose(infos["path_length_m"][b], task.path_length_m, atol=tol, rtol=0)
    assert infos["arcs_welded"][b] == task.state.arcs_welded


@pytest.mark.parametrize("scene", ["paper", "paper_b", "random:3,4,2"])
@pytest.mark.parametrize("actor", ["random", "greedy"])
def test_every_sub_environment_reproduces_the_single_env_over_500_steps(scene, actor):
    B, seed, steps = 3, 40, 500
    options = dict(start_jitter_m=0.05, time_limit_steps=120)  # several episodes each, ending at different steps
    venv = weldcell.vector_env(scene, num_envs=B, **options)
    obs, infos = venv.reset(seed=seed)
    singles = [weldcell.parallel_env(scene, **options) for _ in range(B)]
    greedy = [GreedyPolicy() for _ in range(B)]
    for b, (env, policy) in enumerate(zip(singles, greedy)):
        env.reset(seed=seed + b)
        policy.reset(env)
        _compare(env, venv, b, obs[b], np.zeros(env.n_robots), infos)
    rng = np.random.default_rng(1)
    ended, episodes = np.zeros(B, bool), np.zeros(B, int)
    for _ in range(steps):
        if actor == "random":
            actions = rng.uniform(-1.0, 1.0, (B, venv.n_robots, 2))
        else:
            actions = np.stack([
                np.stack(list(policy.act(dict(zip(env.possible_agents, env._local))).values())) if not ended[b]
                else np.zeros((venv.n_robots, 2))
                for b, (env, policy) in enumerate(zip(singles, greedy))
            ])
        obs, rew, term, trunc, infos = venv.step(actions)
        for b, env in enumerate(singles):
            if ended[b]:  # next-step autoreset: the batch resets this sub-environment now
                env.reset()
                greedy[b].reset(env)
                s_rew, s_term, s_trunc = np.zeros(env.n_robots), False, False
            else:
                _, s_rew, s_term, s_trunc, _ = _single_step(env, actions[b])
            assert (term[b], trunc[b]) == (s_term, s_trunc)
            _compare(env, venv, b, obs[b], rew[b], infos)
        ended = term | trunc
        episodes += ended
    assert (episodes >= 3).all(), episodes  # several resets in every sub-environment
    if actor == "greedy":
        assert term.dtype == bool and np.asarray(venv.cells.state.welded_count).max() >= 1


def test_next_step_autoreset_returns_the_first_observation_with_zero_reward():
    venv = weldcell.vector_env("paper", num_envs=2, seed=0, time_limit_steps=3)
    first, _ = venv.reset(seed=0)
    zeros = np.zeros((2, 3, 2))
    for _ in range(2):
        _, _, term, trunc, _ = venv.step(zeros)
        assert not (term | trunc).any()
    final, rew, term, trunc, infos = venv.step(zeros)
    assert trunc.all() and not term.any()
    assert (infos["episode_steps"] == 3).all()
    obs, rew, term, trunc, infos = venv.step(np.ones((2, 3, 2)))  # ignored: the sub-environments reset
    np.testing.assert_array_equal(obs, first)  # no jitter: the same start
    assert (rew == 0).all() and not (term | trunc).any()
    assert (infos["episode_steps"] == 0).all() and (infos["path_length_m"] == 0).all()


def test_same_step_autoreset_puts_the_final_observation_in_infos():
    venv = weldcell.vector_env("paper", num_envs=2, seed=0, time_limit_steps=2, autoreset_mode="same_step")
    first, _ = venv.reset(seed=0)
    push = np.tile([1.0, 0.0], (2, 3, 1))
    venv.step(push)
    obs, rew, term, trunc, infos = venv.step(push)
    assert trunc.all()
    np.testing.assert_array_equal(obs, first)  # already the next episode's first observation
    assert infos["_final_obs"].all()
    final = np.stack(infos["final_obs"])
    assert final.shape == (2, 3, venv.obs_size) and not np.array_equal(final, first)
    assert infos["final_info"][0]["episode_steps"] == 2
    assert (rew != 0).any()  # the last step's reward, not a reset's


def test_seeding_reproduces_a_batch_and_differs_between_sub_environments():
    a = weldcell.vector_env("random:3,4,2", num_envs=3, start_jitter_m=0.05)
    b = weldcell.vector_env("random:3,4,2", num_envs=3, start_jitter_m=0.05)
    obs_a, _ = a.reset(seed=7)
    obs_b, _ = b.reset(seed=7)
    np.testing.assert_array_equal(obs_a, obs_b)
    starts = [np.array([r.start for r in s.robots]) for s in a.scenes]
    assert not np.allclose(starts[0], starts[1]) and not np.allclose(starts[1], starts[2])  # own layouts
    obs_c, _ = a.reset(seed=8)
    assert not np.array_equal(obs_a, obs_c)
    # Sub-environment 1 of seed 7 is the single env seeded 8: the same layout and jitter.
    single = weldcell.parallel_env("random:3,4,2", start_jitter_m=0.05)
    single.reset(seed=8)
    np.testing.assert_array_equal(single.task.positions, b.cells.positions[1])


def test_bad_actions_get_the_single_envs_clear_errors():
    venv = weldcell.vector_env("paper", num_envs=2)
    with pytest.raises(ActionError, match="before reset"):
        venv.step(np.zeros((2, 3, 2)))
    venv.reset(seed=0)
    with pytest.raises(ActionError, match=r"shape \(2, 6\).*\(2, 3, 2\)"):
        venv.step(np.zeros((2, 6)))
    bad = np.zeros((2, 3, 2))
    bad[1, 2, 0] = np.nan
    with pytest.raises(ActionError, match="NaN"):
        venv.step(bad)
    with pytest.raises(OptionError, match="num_envs"):
        weldcell.vector_env("paper", num_envs=0)
    with pytest.raises(OptionError, match="autoreset_mode"):
        weldcell.vector_env("paper", num_envs=1, autoreset_mode="sometimes")
    with pytest.raises(TypeError, match="unexpected keyword argument 'nope'"):
        weldcell.vector_env("paper", num_envs=1, nope=1)


def test_follows_gymnasium_vector_conventions():
    import gymnasium
    from gymnasium.vector import AutoresetMode

    venv = weldcell.vector_env("paper", num_envs=4, seed=0)
    assert isinstance(venv, gymnasium.vector.VectorEnv)
    assert venv.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
    assert venv.single_action_space.shape == (3, 2) and venv.action_space.shape == (4, 3, 2)
    assert venv.single_observation_space.shape == (3, venv.obs_size)
    obs, infos = venv.reset(seed=0)
    assert obs in venv.observation_space
    obs, rew, term, trunc, infos = venv.step(venv.action_space.sample())
    assert obs.shape == (4, 3, venv.obs_size) and rew.shape == (4, 3) and term.shape == trunc.shape == (4,)
    assert venv.state().shape == (4, 3 * venv.obs_size)
    assert infos["_robot_arc"].all()
    venv.close()


def test_collision_rewards_are_the_weighted_collision_part_of_each_reward():
    venv = weldcell.vector_env("paper", num_envs=2, autoreset_mode="disabled", weights=(2.0, 0.5, 3.0), clearance_margin_m=0.5)
    with pytest.raises(ActionError, match="collision_rewards before reset"):
        venv.collision_rewards
    venv.reset(seed=0)
    rng = np.random.default_rng(0)
    touched = False
    for _ in range(20):
        _, rewards, *_ = venv.step(rng.uniform(-1, 1, (2, 3, 2)).astype(np.float32))
        terms = venv.cells.reward_terms
        np.testing.assert_array_equal(venv.collision_rewards, 3.0 * terms["collision"])  # k3 r_c, eq. (2)
        np.testing.assert_allclose(rewards - venv.collision_rewards, 2.0 * terms["weld"] + 0.5 * terms["distance"], atol=1e-12)
        touched |= bool((venv.collision_rewards < 0).any())
    assert touched  # a 0.5 m margin in the paper cell: r_c fires
