"""Replay buffer: one push of K transitions (B cells' step) leaves the ring as K single adds would."""

import numpy as np
import pytest

from agents.buffer import ReplayBuffer

N, OBS, ACT = 2, 3, 2


def _transitions(values: range) -> tuple[np.ndarray, ...]:
    # Transition v has every entry equal to v (next_obs v + 0.5), so rows can be identified.
    v = np.array(values, np.float32)
    return (
        np.broadcast_to(v[:, None, None], (len(v), N, OBS)),
        np.broadcast_to(v[:, None, None], (len(v), N, ACT)),
        np.broadcast_to(v[:, None], (len(v), N)),
        np.broadcast_to(v[:, None, None] + 0.5, (len(v), N, OBS)),
        v % 3 == 0,
        v % 3 == 1,
    )


def _state(buffer: ReplayBuffer) -> list:
    return [buffer.position, buffer.size, *(getattr(buffer, name).copy() for name in ReplayBuffer._FIELDS)]


@pytest.mark.parametrize("pushes", [[3, 4], [4, 4, 4], [12], [2, 9]], ids=["fits", "wraps", "over-capacity", "wraps-over"])
def test_add_batch_equals_single_adds(pushes):
    one_by_one, batched = (ReplayBuffer(capacity=5, n_agents=N, obs_dim=OBS, act_dim=ACT, seed=0) for _ in range(2))
    start = 0
    for k in pushes:
        values = range(start, start + k)
        for row in zip(*_transitions(values)):
            one_by_one.add(*row)
        batched.add_batch(*_transitions(values))
        start += k
        for a, b in zip(_state(one_by_one), _state(batched)):
            np.testing.assert_array_equal(a, b)


def test_add_batch_names_a_field_of_the_wrong_shape():
    buffer = ReplayBuffer(capacity=5, n_agents=N, obs_dim=OBS, act_dim=ACT)
    obs, actions, rewards, next_obs, terminated, truncated = _transitions(range(3))
    with pytest.raises(ValueError, match=r"rewards has shape \(3, 1\), expected \(3, 2\)"):
        buffer.add_batch(obs, actions, rewards[:, :1], next_obs, terminated, truncated)
