"""MADDPG update pieces against hand-computed numbers (Algorithm 1, lines 12-17)."""

import dataclasses

import numpy as np
import pytest
import torch
from torch import nn

from agents.buffer import Batch, ReplayBuffer
from agents.config import FAST, PAPER, TrainConfig
from agents.maddpg import MADDPG, resolve_device, soft_update, td_target
from agents.noise import GaussianNoise
from weldcell.errors import OptionError

SMALL = dataclasses.replace(FAST, actor_hidden=(8,), critic_hidden=(8,), batch_size=4, buffer_size=16)


def _batch(n_agents=2, obs_dim=3, act_dim=2, size=4, seed=0) -> Batch:
    g = torch.Generator().manual_seed(seed)
    return Batch(
        obs=torch.randn(size, n_agents, obs_dim, generator=g),
        actions=torch.rand(size, n_agents, act_dim, generator=g) * 2 - 1,
        rewards=torch.randn(size, n_agents, generator=g),
        next_obs=torch.randn(size, n_agents, obs_dim, generator=g),
        terminated=torch.zeros(size),
        truncated=torch.zeros(size),
    )


def _constant(critic: nn.Module, value: float) -> None:
    # Zero the last layer's weights: the network outputs ``value`` for every input.
    last = critic.net[-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.fill_(value)


def test_soft_update_is_tau_interpolation():
    source, target = nn.Linear(2, 1), nn.Linear(2, 1)
    with torch.no_grad():
        source.weight.copy_(torch.tensor([[1.0, 2.0]]))
        source.bias.fill_(4.0)
        target.weight.copy_(torch.tensor([[-1.0, 0.0]]))
        target.bias.fill_(0.0)
    soft_update(target, source, tau=0.25)
    # 0.25*1 + 0.75*(-1) = -0.5;  0.25*2 + 0 = 0.5;  0.25*4 = 1
    torch.testing.assert_close(target.weight, torch.tensor([[-0.5, 0.5]]))
    torch.testing.assert_close(target.bias, torch.tensor([1.0]))
    torch.testing.assert_close(source.bias, torch.tensor([4.0]))  # the source is untouched


def test_td_target_stops_at_termination_and_bootstraps_through_truncation():
    rewards = torch.tensor([1.0, 2.0, 3.0, -1.0])
    next_q = torch.tensor([10.0, 10.0, 10.0, -20.0])
    terminated = torch.tensor([0.0, 1.0, 0.0, 1.0])
    # Row 2 is truncated by the time limit: it is not terminal, so it bootstraps.
    y = td_target(rewards, next_q, terminated, gamma=0.9)
    torch.testing.assert_close(y, torch.tensor([1 + 9.0, 2.0, 3 + 9.0, -1.0]))


def test_critic_step_uses_the_flags_as_computed_by_hand():
    learner = MADDPG(2, 3, 2, dataclasses.replace(SMALL, gamma=0.5, reward_scale=2.0, grad_clip_norm=0.0))
    for k in range(2):
        _constant(learner.target_critics[k], 4.0)  # Q'(x', a') = 4
        _constant(learner.critics[k], 1.0)  # Q(x, a) = 1
    batch = _batch()
    batch.rewards[:, 1] = torch.tensor([1.0, 0.0, -1.0, 2.0])
    batch.terminated = torch.tensor([0.0, 1.0, 0.0, 0.0])
    batch.truncated = torch.tensor([0.0, 0.0, 1.0, 1.0])
    next_actions = learner.target_actions(batch)
    loss = learner.critic_step(1, batch, next_actions)
    # y = 2r + 0.5*4*(1-term) = [4, 0, 0, 6]; loss = mean((y - 1)^2) = (9 + 1 + 1 + 25) / 4 = 9
    assert loss == pytest.approx(9.0)


def _params(module: nn.Module) -> list[torch.Tensor]:
    return [p.detach().clone() for p in module.parameters()]


def _same(module: nn.Module, before: list[torch.Tensor]) -> bool:
    return all(torch.equal(p, q) for p, q in zip(module.parameters(), before))


def test_actor_loss_moves_only_the_agents_own_actor():
    learner = MADDPG(3, 3, 2, SMALL)
    before = {
        name: [_params(m) for m in getattr(learner, name)]
        for name in ("actors", "critics", "target_actors", "target_critics")
    }
    learner.actor_step(1, _batch(n_agents=3))
    assert not _same(learner.actors[1], before["actors"][1])
    for k in (0, 2):
        assert _same(learner.actors[k], before["actors"][k])
    for name in ("critics", "target_actors", "target_critics"):
        for k in range(3):
            assert _same(getattr(learner, name)[k], before[name][k]), (name, k)
    # No gradient leaked into the critic either (it would bias its next step).
    assert all(p.grad is None for p in learner.critics[1].parameters())


def test_critic_step_moves_only_that_critic():
    learner = MADDPG(2, 3, 2, SMALL)
    batch = _batch()
    before = [_params(c) for c in learner.critics] + [_params(a) for a in learner.actors]
    learner.critic_step(0, batch, learner.target_actions(batch))
    assert not _same(learner.critics[0], before[0])
    assert _same(learner.critics[1], before[1])
    assert _same(learner.actors[0], before[2]) and _same(learner.actors[1], before[3])


def test_full_update_moves_targets_by_tau():
    learner = MADDPG(2, 3, 2, dataclasses.replace(SMALL, tau=0.1))
    old_target = _params(learner.target_actors[0])
    learner.update(_batch())
    for t, s, o in zip(learner.target_actors[0].parameters(), learner.actors[0].parameters(), old_target):
        torch.testing.assert_close(t, 0.1 * s + 0.9 * o)
    assert learner.updates == 1


def test_per_agent_minibatches_are_accepted():
    learner = MADDPG(2, 3, 2, SMALL)
    losses = learner.update([_batch(seed=1), _batch(seed=2)])
    assert set(losses) == {"critic_loss", "actor_loss"} and np.isfinite(losses["critic_loss"])


def test_gradient_clipping_bounds_the_step():
    # With Adam the first step is lr * sign-ish; instead check the clipped gradient norm directly.
    learner = MADDPG(2, 3, 2, dataclasses.replace(SMALL, grad_clip_norm=1e-3))
    batch = _batch()
    batch.rewards *= 1e3  # a huge TD error: an unclipped gradient norm far above 1e-3
    learner.critic_step(0, batch, learner.target_actions(batch))
    norm = torch.sqrt(sum(p.grad.pow(2).sum() for p in learner.critics[0].parameters()))
    assert norm.item() == pytest.approx(1e-3, rel=1e-3)


def test_learner_fits_a_one_step_bandit():
    # Reward -(a - 0.5)^2, terminal after one step: the actor must learn a ≈ 0.5.
    torch.manual_seed(0)
    cfg = dataclasses.replace(SMALL, actor_hidden=(16,), critic_hidden=(32, 32), batch_size=64, buffer_size=512)
    learner = MADDPG(1, 1, 1, cfg)
    buffer = ReplayBuffer(512, 1, 1, 1, seed=0)
    rng = np.random.default_rng(0)
    for _ in range(512):
        a = rng.uniform(-1, 1, size=(1, 1))
        buffer.add(np.ones((1, 1)), a, -((a[:, 0] - 0.5) ** 2), np.ones((1, 1)), True, False)
    for _ in range(600):
        learner.update(buffer.sample(64))
    assert learner.act(np.ones((1, 1), np.float32))[0, 0] == pytest.approx(0.5, abs=0.1)


def test_noise_decays_linearly_and_is_clipped():
    noise = GaussianNoise(0.5, 0.05, decay_episodes=600, seed=0)
    assert noise.std(0) == pytest.approx(0.5)
    assert noise.std(300) == pytest.approx(0.275)
    assert noise.std(600) == pytest.approx(0.05) and noise.std(5000) == pytest.approx(0.05)
    noisy = noise(np.full((3, 2), 0.99, np.float32), episode=0)
    assert noisy.max() <= 1.0 and noisy.min() >= -1.0 and noisy.dtype == np.float32
    assert GaussianNoise(1.0, 1.0, 0).std(9999) == 1.0  # the paper: N(0, 1) throughout


def test_noise_std_is_the_configured_one():
    noise = GaussianNoise(0.3, 0.3, 0, seed=1)
    samples = noise(np.zeros((20000, 2), np.float32), episode=0)
    assert samples.std() == pytest.approx(0.3, rel=0.03)


def test_paper_preset_is_the_paper():
    assert PAPER.buffer_size == 100_000
    assert PAPER.actor_lr == PAPER.critic_lr == 1e-3
    assert PAPER.gamma == 0.95 and PAPER.tau == 0.01
    assert PAPER.warmup_episodes == 30 and PAPER.episodes == 10_000
    assert PAPER.noise_std_start == PAPER.noise_std_end == 1.0 and PAPER.noise_decay_episodes == 0
    assert PAPER.actor_hidden == (256, 128) and PAPER.critic_hidden == (256, 128, 64)


def test_config_round_trip_and_validation():
    assert TrainConfig.from_dict(FAST.to_dict()) == FAST
    with pytest.raises(OptionError, match="tau"):
        dataclasses.replace(PAPER, tau=0.0)
    with pytest.raises(OptionError, match="bogus"):
        TrainConfig.from_dict({"bogus": 1})


def test_device_auto_is_cpu_without_cuda():
    if torch.cuda.is_available():
        assert resolve_device("auto").type == "cuda"
    else:
        assert resolve_device("auto") == torch.device("cpu")
        with pytest.raises(OptionError, match="CUDA is not available"):
            resolve_device("cuda")
