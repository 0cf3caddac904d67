"""A strict action API: exactly the documented shapes of real numbers, everything else an ActionError."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest

import weldcell
from weldcell.actions import validate_forces
from weldcell.envs.gymnasium_env import WeldCellEnv
from weldcell.errors import ActionError

N = 3  # robots in the paper scene

# (value, what the message names): every one of these is not a force.
NOT_FORCES = [
    (np.zeros(2 * N, complex), "complex"),
    ("0.5", "str"),
    (["0.5"] * (2 * N), "strings"),
    ({"ux": 0.5}, "dict"),
    (None, "NoneType"),
    (np.array([object()] * (2 * N)), "Python objects"),
    ([[0.1, 0.2], [0.3]], "not an array"),
    (np.ones(2 * N, bool), "booleans"),
    (np.zeros((2, N)), "shape (2, 3)"),
    (np.zeros(2 * N + 1), "shape (7,)"),
    (np.float64(0.5), "shape ()"),
]


def test_validator_accepts_real_numbers_and_copies():
    action = [0.5, -2, 1, 0, 0, 0]  # a list, ints mixed in, out of range (the task clips)
    forces = validate_forces(action, [(2 * N,)])
    assert forces.dtype == np.float64 and forces.shape == (6,) and forces[1] == -2.0
    array = np.zeros((N, 2), np.float32)
    out = validate_forces(array, [(2 * N,), (N, 2)])
    assert out.shape == (N, 2) and not np.shares_memory(out, array)


@pytest.mark.parametrize(("value", "named"), NOT_FORCES, ids=[n for _, n in NOT_FORCES])
def test_validator_refuses_what_is_not_a_force(value, named):
    with pytest.raises(ActionError, match=r"expected real numbers of shape \(6,\)") as info:
        validate_forces(value, [(2 * N,)])
    assert named in str(info.value)


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_validator_refuses_non_finite(bad):
    with pytest.raises(ActionError, match="NaN or inf"):
        validate_forces([bad, 0.0], [(2,)])


@pytest.fixture(scope="module")
def gym_env():
    env = gymnasium.make("weldcell/WeldCell-v0", scene="paper").unwrapped
    env.reset(seed=0)
    return env


@pytest.mark.parametrize(("value", "named"), NOT_FORCES, ids=[n for _, n in NOT_FORCES])
def test_gymnasium_refuses_what_is_not_a_force(gym_env, value, named):
    with pytest.raises(ActionError, match=r"shape \(6,\)"):
        gym_env.step(value)


def test_gymnasium_takes_only_the_flat_joint_action(gym_env):
    gym_env.step(np.zeros(2 * N, np.float32))
    gym_env.step([0.1] * (2 * N))
    with pytest.raises(ActionError, match=r"shape \(3, 2\).*\(6,\)"):
        gym_env.step(np.zeros((N, 2)))  # the action space is (2n,); reshape(-1) it


def test_gymnasium_step_before_reset_and_after_the_end():
    env = WeldCellEnv("paper", time_limit_steps=2)
    with pytest.raises(ActionError, match="call reset"):
        env.step(np.zeros(2 * N))
    env.reset(seed=0)
    env.step(np.zeros(2 * N))
    *_, truncated, _ = env.step(np.zeros(2 * N))
    assert truncated
    # dm_control would silently start the next episode here and drop the action.
    with pytest.raises(ActionError, match="after the episode ended; call reset"):
        env.step(np.zeros(2 * N))
    env.reset()
    env.step(np.zeros(2 * N))


@pytest.fixture(scope="module")
def pz_env():
    env = weldcell.parallel_env("paper")
    env.reset(seed=0)
    return env


@pytest.mark.parametrize(("value", "named"), NOT_FORCES, ids=[n for _, n in NOT_FORCES])
def test_pettingzoo_refuses_what_is_not_a_force(pz_env, value, named):
    actions = {a: np.zeros(2, np.float32) for a in pz_env.possible_agents}
    with pytest.raises(ActionError, match=r"action for robot_1 .*shape \(2,\)"):
        pz_env.step({**actions, "robot_1": value})


@pytest.mark.parametrize("value", [[np.zeros(2)] * N, np.zeros((N, 2)), "robot_0", None])
def test_pettingzoo_wants_a_dict(pz_env, value):
    with pytest.raises(ActionError, match=r"expected a dict \{agent: \(2,\) force\}"):
        pz_env.step(value)


def test_pettingzoo_takes_lists_and_arrays_of_two_numbers(pz_env):
    pz_env.step({"robot_0": [0.1, 0.2], "robot_1": np.zeros(2, np.float32), "robot_2": np.array([1, -1])})
    with pytest.raises(ActionError, match=r"action for robot_2 has shape \(1, 2\)"):
        pz_env.step({"robot_0": [0.1, 0.2], "robot_1": [0, 0], "robot_2": [[0, 0]]})
