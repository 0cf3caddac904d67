"""The adapters pass their libraries' own checkers; both render headless."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import parallel_api_test, parallel_seed_test

import weldcell
from weldcell.errors import ActionError


@pytest.mark.parametrize("scene", ["paper", "paper_b"])
def test_pettingzoo_api(scene):
    env = weldcell.parallel_env(scene)
    parallel_api_test(env, num_cycles=250)
    assert env.possible_agents == ["robot_0", "robot_1", "robot_2"]


def test_pettingzoo_seed():
    parallel_seed_test(lambda: weldcell.parallel_env("paper", start_jitter_m=0.05))


def test_gymnasium_checker_including_render():
    env = gymnasium.make("weldcell/WeldCell-v0", scene="paper", start_jitter_m=0.05, render_mode="rgb_array")
    check_env(env.unwrapped)
    frame = env.unwrapped.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.std() > 5


def test_pettingzoo_render_and_state():
    env = weldcell.parallel_env("paper", render_mode="rgb_array")
    obs, _ = env.reset(seed=0)
    state = env.state()
    assert state.shape == env.state_space.shape
    np.testing.assert_array_equal(state, np.concatenate([obs[a] for a in env.possible_agents]))
    frame = env.render()
    assert frame.shape[2] == 3 and frame.std() > 5


def test_pettingzoo_episode_end_and_bad_actions():
    env = weldcell.parallel_env("paper", time_limit_steps=3)
    env.reset()
    zero = {a: np.zeros(2, np.float32) for a in env.agents}
    with pytest.raises(ActionError, match="shape"):
        env.step({**zero, "robot_1": np.zeros(3)})
    with pytest.raises(ActionError, match="unknown agent"):
        env.step({**zero, "robot_9": np.zeros(2)})
    for _ in range(3):
        obs, rew, term, trunc, info = env.step(zero)
    assert all(trunc.values()) and not any(term.values()) and env.agents == []
    assert set(info["robot_0"]) == {"arc", "arcs_welded", "obstacle_collision", "robot_collision", "path_length_m"}
