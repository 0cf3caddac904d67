"""Every client of the ecosystem, run on weldcell as its users run it (the ``clients`` extra).

Each test is a few seconds: tiny episodes, a few PPO steps, the libraries' own checkers.
"""

from __future__ import annotations

import copy
import pickle

import gymnasium
import numpy as np
import pytest
from pettingzoo.test import max_cycles_test, parallel_seed_test, performance_benchmark, render_test

import weldcell
from weldcell import weldcell_v0
from conftest import cell_xml

# --- copy.deepcopy and pickle --------------------------------------------------


def _gym_steps(env, actions):
    return [env.step(a)[:2] for a in actions]


def _parallel_steps(env, actions):
    out = []
    for a in actions:
        obs, rew, *_ = env.step(a)
        out.append((np.stack(list(obs.values())), np.array(list(rew.values()))))
    return out


def _aec_steps(env, actions):
    out = []
    for a in actions:
        for agent in env.possible_agents:
            env.step(a[agent])
        out.append((np.stack([env.observe(x) for x in env.possible_agents]), np.array([env.rewards[x] for x in env.possible_agents])))
    return out


def _same(a, b) -> bool:
    return all(np.array_equal(np.asarray(x), np.asarray(y)) for pa, pb in zip(a, b, strict=True) for x, y in zip(pa, pb, strict=True))


COPYABLE = {
    "gymnasium": (lambda: gymnasium.make("weldcell/WeldCell-v0", scene="paper", start_jitter_m=0.05, time_limit_steps=30), _gym_steps),
    "parallel": (lambda: weldcell.parallel_env("paper", start_jitter_m=0.05, time_limit_steps=30), _parallel_steps),
    "parallel-random": (lambda: weldcell.parallel_env("random:3,4,2", time_limit_steps=30), _parallel_steps),
    "aec": (lambda: weldcell_v0.env(scene="paper", start_jitter_m=0.05, max_cycles=30), _aec_steps),
}


@pytest.mark.parametrize("kind", COPYABLE)
@pytest.mark.parametrize("how", ["deepcopy", "pickle"])
def test_a_copy_continues_like_the_original(kind, how):
    make, steps = COPYABLE[kind]
    env = make()
    env.reset(seed=3)
    agents = getattr(env, "possible_agents", None)
    rng = np.random.default_rng(0)
    if agents is None:
        actions = [rng.uniform(-1, 1, 6).astype(np.float32) for _ in range(20)]
    else:
        actions = [{a: rng.uniform(-1, 1, 2).astype(np.float32) for a in agents} for _ in range(20)]
    steps(env, actions[:8])
    twin = copy.deepcopy(env) if how == "deepcopy" else pickle.loads(pickle.dumps(env))
    assert _same(steps(twin, actions[8:]), steps(env, actions[8:]))
    # The RNG travelled too: the next episode (start jitter, random layout) is the same one.
    first, second = env.reset(), twin.reset()
    if kind == "aec":
        first, second = [env.observe(a) for a in agents], [twin.observe(a) for a in agents]
    elif kind != "gymnasium":
        first, second = list(first[0].values()), list(second[0].values())
    else:
        first, second = first[0], second[0]
    assert np.array_equal(np.stack(first), np.stack(second))


# --- SuperSuit + Stable-Baselines3 (parameter-sharing PPO) ---------------------


def test_supersuit_vector_env_and_sb3_ppo():
    import supersuit as ss
    import torch
    from stable_baselines3 import PPO

    torch.manual_seed(0)
    venv = ss.pettingzoo_env_to_vec_env_v1(weldcell_v0.parallel_env(time_limit_steps=20))
    # num_cpus=1 runs the copies in this process; they are made by pickling (cloudpickle) the env.
    venv = ss.concat_vec_envs_v1(venv, 2, num_cpus=1, base_class="stable_baselines3")
    assert venv.num_envs == 6  # 2 cells x 3 robots, one policy shared by every robot
    # No seed= here: SuperSuit's ConcatVecEnv has no seed() for SB3 to call.
    model = PPO("MlpPolicy", venv, n_steps=16, batch_size=48, n_epochs=1, device="cpu")
    model.learn(total_timesteps=96)
    assert model.num_timesteps >= 96
    venv.close()


# --- Shimmy (dm_env -> Gymnasium) ---------------------------------------------


def test_shimmy_dm_control_compatibility_with_a_team_reward():
    from gymnasium.utils.env_checker import check_env
    from shimmy import DmControlCompatibilityV0

    # team_reward=True: one scalar (the sum of the robots' rewards), what single-agent Gymnasium needs.
    env = DmControlCompatibilityV0(weldcell.load("paper", team_reward=True))
    check_env(env, skip_render_check=True)
    env.reset(seed=0)
    _, reward, *_ = env.step(env.action_space.sample())
    assert np.isscalar(reward)


# --- PettingZoo's stock tests ------------------------------------------------------


def test_parallel_seed_test_on_random_layouts():
    parallel_seed_test(lambda: weldcell_v0.parallel_env("random:3,4,2"), num_cycles=200)


def test_pettingzoo_stock_tests():
    # render_test builds the env with render_mode="human" only to read its render_modes; a
    # headless cell has no window, so that one construction gets None.
    render_test(lambda render_mode=None: weldcell_v0.env(render_mode=None if render_mode == "human" else render_mode))
    max_cycles_test(weldcell_v0)
    parallel_seed_test(lambda: weldcell_v0.parallel_env("paper", start_jitter_m=0.05), num_cycles=200)


def test_pettingzoo_performance_benchmark(capsys):
    performance_benchmark(weldcell_v0.env())  # runs for 5 s by design
    assert "turns per second" in capsys.readouterr().out


# --- TorchRL -------------------------------------------------------------------------


def test_torchrl_gym_env():
    from torchrl.envs import GymEnv
    from torchrl.envs.utils import check_env_specs

    # GymEnv first tries frameskip=1 and relies on TypeError("unexpected keyword argument 'frameskip'").
    env = GymEnv("weldcell/WeldCell-v0", scene="paper", time_limit_steps=10)
    check_env_specs(env)
    assert env.rollout(20).shape[0] == 10


def test_torchrl_pettingzoo_wrapper_puts_named_robots_in_one_group(write_scene):
    from torchrl.envs import PettingZooWrapper
    from torchrl.envs.utils import check_env_specs

    robots = [("robot_a", -0.5, -0.5), ("robot_b", 0.5, -0.5), ("robot_c", 0.0, -0.8)]
    arcs = [("1", (-0.5, 0.0), (-0.5, 0.3)), ("2", (0.5, 0.0), (0.5, 0.3)), ("3", (0.0, 0.4), (0.2, 0.4))]
    pz = weldcell.parallel_env(str(write_scene(cell_xml(robots, arcs))), max_cycles=10)
    # TorchRL groups only names like robot_0; env.group_map puts every robot in one group.
    env = PettingZooWrapper(pz, group_map=pz.group_map)
    assert env.group_map == {"robot": ["robot_a", "robot_b", "robot_c"]}
    check_env_specs(env)
    rollout = env.rollout(20)
    assert rollout.shape[0] == 10 and rollout["robot", "action"].shape[-2:] == (3, 2)


# --- Gymnasium wrappers ---------------------------------------------------------------


def test_gymnasium_spec_and_record_video(tmp_path):
    from gymnasium.wrappers import RecordVideo

    assert gymnasium.spec("weldcell/WeldCell-v0").max_episode_steps == 200
    inner = gymnasium.make("weldcell/WeldCell-v0", render_mode="rgb_array", time_limit_steps=5, control_timestep_s=0.05)
    assert inner.metadata["render_fps"] == 20  # real time at 0.05 s per step
    env = RecordVideo(inner, str(tmp_path), disable_logger=True)
    env.reset(seed=0)
    truncated = False
    while not truncated:
        *_, truncated, _ = env.step(env.action_space.sample())
    env.close()
    videos = list(tmp_path.glob("*.mp4"))
    assert len(videos) == 1 and videos[0].stat().st_size > 1000


# --- weldcell bench env's MPE peer -------------------------------------------------------


def test_bench_mpe2_peer_imports_and_a_broken_import_says_why(monkeypatch):
    import sys
    import types

    from weldcell.benchmarks import peers

    case = peers.mpe_case(seed=0)
    assert not isinstance(case, str), case  # the bench extra's mpe2 has simple_spread_v4
    old = types.ModuleType("mpe2")
    old.__version__ = "1.0.0"
    monkeypatch.setitem(sys.modules, "mpe2", old)
    monkeypatch.delitem(sys.modules, "mpe2.simple_spread_v4")  # else `from mpe2 import` finds the real one
    message = peers.mpe_case(seed=0)
    assert "mpe2 1.0.0 failed to import: ImportError: cannot import name 'simple_spread_v4'" in message
    assert "not installed" not in message
