"""Replay buffer: fixed storage, ring wrap-around, uniform sampling, save/load."""

import numpy as np
import pytest

from agents.buffer import ReplayBuffer
from weldcell.errors import CheckpointError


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
    identity = buffer.save(tmp_path / "buffer.npz", generation="g1")
    assert identity == {"generation": "g1", "size": 4, "position": 2}
    assert ReplayBuffer.identity(tmp_path / "buffer.npz") == identity
    restored = ReplayBuffer(4, 2, 3, 2, seed=99)
    assert restored.load(tmp_path / "buffer.npz") == identity
    assert len(restored) == 4
    # Restored as the ring lies, so the next write overwrites the oldest (transition 2) and sampling matches.
    assert restored.obs[:, 0, 0].tolist() == [4, 5, 2, 3]
    assert restored.obs[restored.position, 0, 0] == 2
    assert restored.truncated.tolist() == [1, 0, 0, 0]  # 4 % 3 == 1
    # The sampling RNG continues where it was, over the same rows.
    np.testing.assert_array_equal(restored.sample(8).obs.numpy(), buffer.sample(8).obs.numpy())
    assert [p.name for p in tmp_path.iterdir()] == ["buffer.npz"]  # no temp file left behind


def test_a_smaller_capacity_keeps_the_newest_in_age_order(tmp_path):
    buffer = ReplayBuffer(4, 1, 1, 1, seed=0)
    _fill(buffer, range(6))  # rows 4, 5, 2, 3
    buffer.save(tmp_path / "buffer.npz")
    smaller = ReplayBuffer(3, 1, 1, 1)
    smaller.load(tmp_path / "buffer.npz")
    assert smaller.obs[:, 0, 0].tolist() == [3, 4, 5] and smaller.position == 0


@pytest.mark.parametrize("cut", [0, 10, 200, -30], ids=["zero-bytes", "header", "middle", "end"])
def test_a_truncated_buffer_file_is_one_checkpoint_error_line(tmp_path, cut):
    buffer = ReplayBuffer(50, 2, 3, 2, seed=0)
    _fill(buffer, range(40))
    path = tmp_path / "buffer.npz"
    buffer.save(path)
    data = path.read_bytes()
    path.write_bytes(data[:cut] if cut >= 0 else data[:cut])
    with pytest.raises(CheckpointError) as info:
        ReplayBuffer(50, 2, 3, 2).load(path)
    message = str(info.value)
    assert str(path) in message and "\n" not in message and "delete it" in message


def test_rollback_undoes_adds_and_samples_even_in_a_full_ring():
    buffer = ReplayBuffer(5, 1, 2, 1, seed=4)
    _fill(buffer, range(7))  # full, position 2
    before = {name: getattr(buffer, name).copy() for name in ReplayBuffer._FIELDS}
    mark = buffer.mark(rows=3)
    expected = buffer.sample_indices(4)
    buffer.rng.bit_generator.state = mark.rng_state
    _fill(buffer, range(100, 103))  # overwrites rows 2, 3, 4
    buffer.sample(10)
    buffer.rollback(mark)
    assert (buffer.position, buffer.size) == (2, 5)
    for name, values in before.items():
        np.testing.assert_array_equal(getattr(buffer, name), values)
    np.testing.assert_array_equal(buffer.sample_indices(4), expected)


def test_empty_buffer_refuses_to_sample():
    with pytest.raises(ValueError, match="empty"):
        ReplayBuffer(3, 1, 1, 1).sample(1)


def test_costs_are_stored_sampled_saved_and_an_old_buffer_has_none(tmp_path):
    buffer = ReplayBuffer(10, 2, 1, 2, seed=0)
    obs, actions, flags = np.zeros((3, 2, 1), np.float32), np.zeros((3, 2, 2), np.float32), np.zeros(3)
    costs = np.array([[0.0, -1.0], [-2.0, 0.0], [0.0, 0.0]], np.float32)
    buffer.add_batch(obs, actions, np.ones((3, 2), np.float32), obs, flags, flags, costs=costs)
    assert set(map(tuple, buffer.sample(50).costs.numpy().tolist())) == set(map(tuple, costs.tolist()))
    buffer.add_batch(obs, actions, np.ones((3, 2), np.float32), obs, flags, flags)  # no costs given: none
    np.testing.assert_array_equal(buffer.costs[3:6], 0.0)
    with pytest.raises(ValueError, match="costs has shape"):
        buffer.add_batch(obs, actions, np.ones((3, 2), np.float32), obs, flags, flags, costs=np.zeros(3, np.float32))
    buffer.save(tmp_path / "b.npz")
    loaded = ReplayBuffer(10, 2, 1, 2, seed=0)
    loaded.load(tmp_path / "b.npz")
    np.testing.assert_array_equal(loaded.costs[:3], costs)
    with np.load(tmp_path / "b.npz") as data:  # a buffer written before the costs existed
        np.savez(tmp_path / "old.npz", **{k: data[k] for k in data.files if k != "costs"})
    old = ReplayBuffer(10, 2, 1, 2, seed=0)
    old.load(tmp_path / "old.npz")
    np.testing.assert_array_equal(old.costs[:6], 0.0)


def test_demonstration_rows_keep_their_mark_and_expert_actions_through_save_and_an_old_buffer_has_none(tmp_path):
    buffer = ReplayBuffer(10, 2, 1, 2, seed=0)
    obs, actions, flags = np.zeros((3, 2, 1), np.float32), np.zeros((3, 2, 2), np.float32), np.zeros(3)
    expert = np.arange(12, dtype=np.float32).reshape(3, 2, 2) / 12.0
    buffer.add_batch(obs, actions, np.ones((3, 2), np.float32), obs, flags, flags, demo=np.ones(3, np.float32), expert=expert)
    buffer.add_batch(obs, actions, np.ones((3, 2), np.float32), obs, flags, flags)  # an actor episode's rows
    np.testing.assert_array_equal(buffer.demo[:6], [1, 1, 1, 0, 0, 0])
    np.testing.assert_array_equal(buffer.expert[3:6], 0.0)
    batch = buffer.sample(60)
    # every sampled demonstration row carries its own expert action, every other row none
    demo_rows = batch.demo.numpy() == 1.0
    assert 0 < demo_rows.sum() < 60
    assert {tuple(r) for r in batch.expert.numpy()[demo_rows].reshape(-1, 4).tolist()} <= {tuple(r) for r in expert.reshape(3, 4).tolist()}
    np.testing.assert_array_equal(batch.expert.numpy()[~demo_rows], 0.0)
    with pytest.raises(ValueError, match="expert has shape"):
        buffer.add_batch(obs, actions, np.ones((3, 2), np.float32), obs, flags, flags, expert=np.zeros((3, 2), np.float32))
    buffer.save(tmp_path / "b.npz")
    loaded = ReplayBuffer(10, 2, 1, 2, seed=0)
    loaded.load(tmp_path / "b.npz")
    np.testing.assert_array_equal(loaded.expert[:3], expert)
    np.testing.assert_array_equal(loaded.demo[:6], [1, 1, 1, 0, 0, 0])
    with np.load(tmp_path / "b.npz") as data:  # a buffer written before demonstrations were marked
        np.savez(tmp_path / "old.npz", **{k: data[k] for k in data.files if k not in ("demo", "expert")})
    old = ReplayBuffer(10, 2, 1, 2, seed=0)
    old.load(tmp_path / "old.npz")
    np.testing.assert_array_equal(old.demo[:6], 0.0)
    np.testing.assert_array_equal(old.expert[:6], 0.0)
