"""Replay buffer: fixed storage, ring wrap-around, uniform sampling, save/load."""

import numpy as np
import pytest

from agents.buffer import ReplayBuffer


def _fill(buffer: ReplayBuffer, values: range) -> None:
    # Transition v has every entry equal to v, so rows can be identified after sampling.
    for v in values:
        n, o, a = buffer.n_agents, buffer.obs_dim, buffer.act_dim
        buffer.add(np.full((n, o), v), np.full((n, a), v), np.full(n, v), np.full((n, o), v + 0.5), v % 3 == 0, v % 3 == 1)


def test_buffer_wraps_and_overwrites_oldest():
    buffer = ReplayBuffer(capacity=5, n_agents=2, obs_dim=3, act_dim=2, seed=0)
    _fill(buffer, range(7))
    assert len(buffer) == 5 and buffer.position == 2
    # Rows 0 and 1 were overwritten by transitions 5 and 6.
    assert buffer.obs[:, 0, 0].tolist() == [5, 6, 2, 3, 4]
    assert buffer.next_obs[:, 1, 2].tolist() == [5.5, 6.5, 2.5, 3.5, 4.5]
    assert buffer.terminated.tolist() == [0, 1, 0, 1, 0]  # 5%3=2, 6%3=0, 2, 3%3=0, 4
    assert buffer.truncated.tolist() == [0, 0, 0, 0, 1]
    assert buffer.obs.shape == (5, 2, 3)  # storage never grows


def test_sampling_is_uniform_over_stored_rows_only():
    buffer = ReplayBuffer(capacity=5, n_agents=1, obs_dim=1, act_dim=1, seed=1)
    _fill(buffer, range(3))
    batch = buffer.sample(3000)
    values = batch.obs[:, 0, 0].numpy()
    assert set(np.unique(values)) == {0.0, 1.0, 2.0}  # rows 3, 4 are empty and never drawn
    counts = np.bincount(values.astype(int), minlength=3)
    # Uniform: 1000 expected each; 5 standard deviations (sqrt(3000*1/3*2/3) = 25.8) is ~130.
    assert np.all(np.abs(counts - 1000) < 130), counts
    # A sampled row keeps its fields together.
    np.testing.assert_array_equal(batch.next_obs[:, 0, 0].numpy(), values + 0.5)
    np.testing.assert_array_equal(batch.terminated.numpy(), (values % 3 == 0).astype(np.float32))


def test_same_seed_same_samples():
    a = ReplayBuffer(10, 1, 1, 1, seed=7)
    b = ReplayBuffer(10, 1, 1, 1, seed=7)
    _fill(a, range(10))
    _fill(b, range(10))
    np.testing.assert_array_equal(a.sample(20).obs.numpy(), b.sample(20).obs.numpy())


def test_save_load_round_trip_of_a_wrapped_buffer(tmp_path):
    buffer = ReplayBuffer(4, 2, 3, 2, seed=3)
    _fill(buffer, range(6))  # wrapped: rows hold 4, 5, 2, 3
    buffer.sample(5)  # advance the sampling RNG; its state must survive
    buffer.save(tmp_path / "buffer.npz")
    restored = ReplayBuffer(4, 2, 3, 2, seed=99)
    restored.load(tmp_path / "buffer.npz")
    assert len(restored) == 4
    # Restored in age order, so the next write overwrites the oldest (transition 2).
    assert restored.obs[:, 0, 0].tolist() == [2, 3, 4, 5]
    assert restored.obs[restored.position, 0, 0] == 2
    assert restored.truncated.tolist() == [0, 0, 1, 0]  # 4 % 3 == 1
    # The sampling RNG continues where it was.
    np.testing.assert_array_equal(restored.sample_indices(8), buffer.sample_indices(8))


def test_empty_buffer_refuses_to_sample():
    with pytest.raises(ValueError, match="empty"):
        ReplayBuffer(3, 1, 1, 1).sample(1)
