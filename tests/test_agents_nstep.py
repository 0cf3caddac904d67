"""n-step returns: the window's rows by hand, the learner's γ^h target against the per-robot loop, and a run's rows."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from agents.buffer import ReplayBuffer
from agents.nstep import NStepWindow
from agents.reference import ReferenceLearner
from agents.trainer import Trainer
from test_agents_reference import CASES, _batch, _learner
from conftest import TWO_ROBOTS, cell_xml
from test_agents_trainer import BATCHED, NEAR_ARCS, NEAR_TASK, quiet


def _episode_step(t: int, cells: int, ended: dict[int, str]):
    """Step t of ``cells`` cells: obs = t (cell b adds 100 b), reward (t + 1, 10 (t + 1)); ``ended`` {cell: "term"|"trunc"}."""
    obs = np.array([[[t + 100 * b]] for b in range(cells)], np.float32)  # (B, N=1, obs_dim=1)
    rewards = np.array([[t + 1.0, 10.0 * (t + 1)] for _ in range(cells)], np.float32)  # (B, 2 robots)
    term = np.array([ended.get(b) == "term" for b in range(cells)])
    trunc = np.array([ended.get(b) == "trunc" for b in range(cells)])
    acting = np.ones((cells, 2), np.float32)
    return obs, obs + 0.5, rewards, obs + 1, term, trunc, acting, acting.copy()


def test_rows_by_hand_with_a_terminal_end():
    # One cell, 4 steps, rewards 1, 2, 3, 4 (robot 0), γ = 0.5, n = 2, terminated at the last step.
    window = NStepWindow(2, 0.5, cells=1)
    live = np.array([True])
    out = []
    for t in range(4):
        obs, actions, rewards, next_obs, term, trunc, acting, next_acting = _episode_step(t, 1, {0: "term"} if t == 3 else {})
        out.append(window.push(obs, actions, rewards, next_obs, term, trunc, acting, next_acting, live))
    assert len(out[0][0]) == 0  # step 0 waits for step 1
    rows = [tuple(field[i] for field in batch) for batch in out for i in range(len(batch[0]))]
    assert [float(r[0][0, 0]) for r in rows] == [0, 1, 2, 3]  # x_t, oldest first
    assert [float(r[2][0]) for r in rows] == [1 + 0.5 * 2, 2 + 0.5 * 3, 3 + 0.5 * 4, 4]  # R_t of robot 0
    assert [float(r[2][1]) for r in rows] == [10 + 0.5 * 20, 20 + 0.5 * 30, 30 + 0.5 * 40, 40]  # robot 1
    assert [float(r[3][0, 0]) for r in rows] == [2, 3, 4, 4]  # x_{t+h}: the last two end at the terminal x_4
    assert [float(r[8]) for r in rows] == [2, 2, 2, 1]  # h
    assert [bool(r[4]) for r in rows] == [False, False, True, True]  # no bootstrap past the terminal state
    assert window.pending(0) == 0


def test_truncation_flushes_with_short_horizons_and_cells_stay_apart():
    window = NStepWindow(3, 0.9, cells=2)
    stored = []
    for t in range(5):
        ended = {0: "trunc"} if t == 1 else {}  # cell 0 is cut after 2 steps, cell 1 runs on
        live = np.array([t <= 1, True])
        batch = window.push(*_episode_step(t, 2, ended), live)
        stored += [(float(batch[0][i, 0, 0]), float(batch[8][i]), bool(batch[5][i]), float(batch[3][i, 0, 0])) for i in range(len(batch[0]))]
    cell0 = sorted(r for r in stored if r[0] < 100)
    assert cell0 == [(0.0, 2.0, True, 2.0), (1.0, 1.0, True, 2.0)]  # both bootstrap from x_2 (truncated, not terminal)
    cell1 = sorted(r for r in stored if r[0] >= 100)
    assert cell1 == [(100.0, 3.0, False, 103.0), (101.0, 3.0, False, 104.0), (102.0, 3.0, False, 105.0)]
    assert window.pending(1) == 2  # steps 3 and 4 wait for their successors


def test_one_step_window_passes_transitions_through():
    window = NStepWindow(1, 0.95, cells=2)
    step = _episode_step(4, 2, {})
    rows = window.push(*step, np.array([True, True]))
    for got, given in zip(rows, step):
        np.testing.assert_array_equal(got, given)
    np.testing.assert_array_equal(rows[8], [1.0, 1.0])


@pytest.mark.parametrize("name", ["matd3", "paper (a minibatch per robot)"])
def test_the_batched_target_bootstraps_with_gamma_to_the_horizon(name):
    config = dataclasses.replace(CASES[name], n_step=3)
    learner = _learner(config)
    reference = ReferenceLearner(learner)
    batch = _batch(0)
    batch.horizon = torch.tensor([1.0, 2, 3, 3, 1, 2, 3], dtype=torch.float64)
    stacked = learner._stack([batch] * 3 if config.sample_per_agent else batch)
    losses = learner.critic_losses(stacked)
    expected = torch.stack([reference.critic_loss(i, batch) for i in range(3)])
    torch.testing.assert_close(losses, expected, rtol=1e-12, atol=1e-12)
    # The horizon matters: the same rows read as one-step transitions give other losses.
    one_step = learner.critic_losses(learner._stack([_batch(0)] * 3 if config.sample_per_agent else _batch(0)))
    assert not torch.allclose(losses, one_step)


def test_a_run_stores_one_n_step_row_per_env_step(tmp_path, write_scene):
    near_scene = str(write_scene(cell_xml(TWO_ROBOTS, NEAR_ARCS)))
    config = dataclasses.replace(BATCHED, n_step=3)
    trainer = Trainer(config, near_scene, NEAR_TASK, tmp_path / "run", log=quiet)
    result = trainer.train(progress=False)
    n = len(trainer.buffer)
    assert n == result.env_steps  # every step stored once, none left in the window
    horizon = trainer.buffer.horizon[:n]
    ends = trainer.buffer.terminated[:n] + trainer.buffer.truncated[:n]
    # A row with h < 3 ends its episode inside its window: each of the 7 episodes (>= 3 steps) has one of h = 1 and
    # one of h = 2, and every other row looks 3 steps ahead.
    assert (ends[horizon < 3] == 1).all() and (horizon == 1).sum() == 7 and (horizon == 2).sum() == 7
    assert (horizon == 3).sum() == n - 14


def test_a_saved_buffer_keeps_the_horizon_and_an_old_one_reads_as_one_step(tmp_path):
    buffer = ReplayBuffer(10, 2, 1, 2, seed=0)
    obs, actions, flags = np.zeros((3, 2, 1), np.float32), np.zeros((3, 2, 2), np.float32), np.zeros(3)
    buffer.add_batch(obs, actions, np.ones((3, 2), np.float32), obs, flags, flags, horizon=np.array([3.0, 2.0, 1.0], np.float32))
    buffer.save(tmp_path / "b.npz")
    loaded = ReplayBuffer(10, 2, 1, 2, seed=0)
    loaded.load(tmp_path / "b.npz")
    np.testing.assert_array_equal(loaded.horizon[:3], [3.0, 2.0, 1.0])
    with np.load(tmp_path / "b.npz") as data:  # a buffer written before the horizon existed
        np.savez(tmp_path / "old.npz", **{k: data[k] for k in data.files if k != "horizon"})
    old = ReplayBuffer(10, 2, 1, 2, seed=0)
    old.load(tmp_path / "old.npz")
    np.testing.assert_array_equal(old.horizon[:3], [1.0, 1.0, 1.0])
