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


def test_weldcell_v0_module_follows_pettingzoo():
    from pettingzoo import AECEnv, ParallelEnv

    from weldcell import weldcell_v0

    assert isinstance(weldcell_v0.parallel_env(), ParallelEnv)
    aec = weldcell_v0.env(max_cycles=5)
    assert isinstance(aec, AECEnv) and isinstance(aec.unwrapped, ParallelEnv)
    assert isinstance(weldcell_v0.raw_env(), weldcell_v0.raw_env) and aec.metadata["name"] == "weldcell_v0"
    aec.reset(seed=0)
    steps = 0
    for agent in aec.agent_iter():
        _, _, term, trunc, _ = aec.last()
        aec.step(None if term or trunc else np.zeros(2, np.float32))
        steps += 1
    assert steps == 3 * 5 + 3  # 5 cycles, then one last() per robot


def test_max_cycles_is_pettingzoo_name_for_the_time_limit():
    env = weldcell.parallel_env("paper", max_cycles=4)
    assert env.task.config.time_limit_steps == 4
    env.reset()
    for _ in range(4):
        *_, trunc, _ = env.step({a: np.zeros(2) for a in env.agents})
    assert all(trunc.values()) and env.agents == []
    with pytest.raises(TypeError, match="both max_cycles=4 .* and time_limit_steps=9"):
        weldcell.parallel_env("paper", max_cycles=4, time_limit_steps=9)


@pytest.mark.parametrize(("control_timestep_s", "fps"), [(0.1, 10), (0.05, 20), (0.03, 1 / 0.03)])
def test_render_fps_follows_the_control_timestep(control_timestep_s, fps):
    pz = weldcell.parallel_env("paper", control_timestep_s=control_timestep_s)
    gym = gymnasium.make("weldcell/WeldCell-v0", control_timestep_s=control_timestep_s)
    assert pz.metadata["render_fps"] == pytest.approx(fps) and gym.metadata["render_fps"] == pytest.approx(fps)
    assert weldcell.parallel_env("paper").metadata["render_fps"] == 10  # per instance, not per class


@pytest.mark.parametrize("scene", ["paper", "paper_b", "random"])
def test_a_scene_pickles_and_copies_to_the_same_model(scene):
    import copy
    import pickle

    from weldcell.generator import random_scene

    original = random_scene(3, 4, 2, seed=5) if scene == "random" else weldcell.load_scene(scene)
    want = original.compile()
    for twin in (pickle.loads(pickle.dumps(original)), copy.deepcopy(original)):
        assert [(r.name, r.radius_m, *r.start) for r in twin.robots] == [(r.name, r.radius_m, *r.start) for r in original.robots]
        got = twin.compile()
        for name in dir(want):
            value = getattr(want, name)
            if not name.startswith("_") and isinstance(value, np.ndarray):
                np.testing.assert_array_equal(getattr(got, name), value, err_msg=name)


def test_group_map_puts_every_robot_in_one_group():
    env = weldcell.parallel_env("paper")
    assert env.group_map == {"robot": ["robot_0", "robot_1", "robot_2"]}
