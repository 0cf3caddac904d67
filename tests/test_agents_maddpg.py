"""MADDPG update pieces against hand-computed numbers (Algorithm 1, lines 12-17)."""

import dataclasses

import numpy as np
import pytest
import torch
from torch import nn

from agents.buffer import Batch, ReplayBuffer
from agents.config import FAST, PAPER, TrainConfig
from agents.maddpg import MADDPG, clip_grad_norm_per_agent_, resolve_device, resolve_threads, soft_update, td_target
from agents.noise import GaussianNoise
from weldcell.errors import OptionError

# Small networks run fastest on one thread, and a second thread only fights the
# other jobs on a 2-core machine (oversubscribed OpenMP threads spin).
torch.set_num_threads(1)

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


def _constant(critics: nn.Module, values: list[float]) -> None:
    # Zero the last layer's weights: critic i outputs values[i] for every input.
    last = critics.net[-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.copy_(torch.tensor(values).view(-1, 1, 1))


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


def test_updates_flush_subnormal_floats_and_leave_the_mode_as_it_was():
    # Adam's moments of dead units decay into the subnormal range, where x86 is ~30x slower (agents.maddpg.flushed_denormals).
    if not torch.set_flush_denormal(False):
        pytest.skip("this CPU cannot flush subnormal floats")
    tiny = torch.tensor([1e-39])
    seen = []
    learner = MADDPG(2, 3, 2, SMALL)
    original = learner.critic_losses
    learner.critic_losses = lambda b: (seen.append((tiny * 1.0).item()), original(b))[1]
    learner.update(_batch())
    assert seen == [0.0]  # flushed inside the update
    assert (tiny * 1.0).item() > 0.0  # IEEE subnormals again after it: other code is not touched
    torch.set_flush_denormal(True)
    try:
        learner.update(_batch())
        assert (tiny * 1.0).item() == 0.0  # a caller who flushes keeps flushing
    finally:
        torch.set_flush_denormal(False)


def test_td_target_stops_at_termination_and_bootstraps_through_truncation():
    rewards = torch.tensor([1.0, 2.0, 3.0, -1.0])
    next_q = torch.tensor([10.0, 10.0, 10.0, -20.0])
    terminated = torch.tensor([0.0, 1.0, 0.0, 1.0])
    # Row 2 is truncated by the time limit: it is not terminal, so it bootstraps.
    y = td_target(rewards, next_q, terminated, gamma=0.9)
    torch.testing.assert_close(y, torch.tensor([1 + 9.0, 2.0, 3 + 9.0, -1.0]))


def test_critic_loss_uses_the_flags_as_computed_by_hand():
    learner = MADDPG(2, 3, 2, dataclasses.replace(SMALL, gamma=0.5, reward_scale=2.0, grad_clip_norm=0.0))
    _constant(learner.target_critics, [4.0, 4.0])  # Q'(x', a') = 4
    _constant(learner.critics, [1.0, 0.0])  # Q_0 = 1, Q_1 = 0
    batch = _batch()
    batch.rewards[:, 0] = torch.tensor([0.0, 0.0, 0.0, 0.0])
    batch.rewards[:, 1] = torch.tensor([1.0, 0.0, -1.0, 2.0])
    batch.terminated = torch.tensor([0.0, 1.0, 0.0, 0.0])
    batch.truncated = torch.tensor([0.0, 0.0, 1.0, 1.0])
    losses = learner.critic_losses(learner._stack(batch))
    # robot 1: y = 2r + 0.5*4*(1-term) = [4, 0, 0, 6]; loss = mean((y - 0)^2) = (16 + 0 + 0 + 36) / 4 = 13
    # robot 0: y = 0 + 2*(1-term) = [2, 0, 2, 2]; loss = mean((y - 1)^2) = (1 + 1 + 1 + 1) / 4 = 1
    torch.testing.assert_close(losses, torch.tensor([1.0, 13.0]))


def test_shared_reward_gives_every_critic_the_team_mean():
    learner = MADDPG(2, 3, 2, dataclasses.replace(SMALL, gamma=0.5, shared_reward=True))
    _constant(learner.target_critics, [2.0, 2.0])
    _constant(learner.critics, [0.0, 1.0])
    batch = _batch()
    batch.rewards[:, 0], batch.rewards[:, 1] = 1.0, 3.0  # team mean 2
    batch.terminated.zero_()
    losses = learner.critic_losses(learner._stack(batch))
    # y = 2 + 0.5 * 2 = 3 for both robots: (3 - 0)^2 = 9 and (3 - 1)^2 = 4.
    torch.testing.assert_close(losses, torch.tensor([9.0, 4.0]))


def test_the_contact_multiplier_rescales_only_the_stored_collision_part():
    learner = MADDPG(2, 3, 2, dataclasses.replace(SMALL, gamma=0.5, grad_clip_norm=0.0))
    _constant(learner.target_critics, [2.0, 2.0])
    _constant(learner.critics, [0.0, 0.0])
    batch = _batch()
    batch.rewards[:, 0], batch.rewards[:, 1] = 1.0, -3.0  # robot 1: r_w + r_d = -1, k3 r_c = -2
    batch.costs = torch.zeros_like(batch.rewards)
    batch.costs[:, 1] = -2.0
    batch.terminated.zero_()
    # λ = 1: y = r + 0.5 * 2 = [2, -2], losses 4 and 4.
    torch.testing.assert_close(learner.critic_losses(learner._stack(batch)), torch.tensor([4.0, 4.0]))
    # λ = 3: robot 1's r = -1 + 3 * (-2) = -7, y = -6, loss 36; robot 0 (no cost) unchanged.
    learner.contact_multiplier = 3.0
    torch.testing.assert_close(learner.critic_losses(learner._stack(batch)), torch.tensor([4.0, 36.0]))
    state = learner.state_dict()
    fresh = MADDPG(2, 3, 2, SMALL)
    fresh.load_state_dict(state)
    assert fresh.contact_multiplier == 3.0
    del state["contact_multiplier"]  # a checkpoint from before the constraint
    fresh.load_state_dict(state)
    assert fresh.contact_multiplier == 1.0


def test_twin_critics_bootstrap_from_the_smaller_target():
    learner = MADDPG(2, 3, 2, dataclasses.replace(SMALL, gamma=0.5, algo="matd3"))
    _constant(learner.target_critics, [4.0, 4.0, 2.0, 6.0])  # head 0: (4, 4), head 1: (2, 6)
    _constant(learner.critics, [0.0, 0.0, 1.0, 1.0])
    batch = _batch()
    batch.rewards.zero_()
    losses = learner.critic_losses(learner._stack(batch))
    # y = 0.5 * min(4, 2) = 1 for robot 0 and 0.5 * min(4, 6) = 2 for robot 1;
    # each head is fitted to y: robot 0: (1-0)^2 + (1-1)^2 = 1; robot 1: (2-0)^2 + (2-1)^2 = 5.
    torch.testing.assert_close(losses, torch.tensor([1.0, 5.0]))


def test_policy_delay_updates_actors_every_other_step():
    learner = MADDPG(2, 3, 2, dataclasses.replace(SMALL, policy_delay=2))
    actors, targets = _params(learner.actors), _params(learner.target_critics)
    first = learner.update(_batch(seed=1))
    assert "actor_loss" not in first and _same(learner.actors, actors) and _same(learner.target_critics, targets)
    second = learner.update(_batch(seed=2))
    assert "actor_loss" in second and not _same(learner.actors, actors) and not _same(learner.target_critics, targets)


def test_batched_networks_equal_separate_ones():
    # Row i of the stacked networks is robot i's own MLP: check it against plain matrix products.
    learner = MADDPG(3, 4, 2, SMALL)
    batch = learner._stack(_batch(n_agents=3, obs_dim=4))
    q = learner.critics(batch.obs.flatten(2), batch.actions.flatten(2))[0]
    first, last = learner.critics.net[0], learner.critics.net[-1]
    xa = torch.cat([batch.obs[0].flatten(1), batch.actions[0].flatten(1)], dim=1)
    for i in range(3):
        hidden = torch.relu(xa @ first.weight[i] + first.bias[i])
        torch.testing.assert_close(q[i], (hidden @ last.weight[i] + last.bias[i]).squeeze(-1))
    mu = learner.actors(batch.obs[0].transpose(0, 1))  # (3, S, 2): robot i's action from o_i
    a0, a1 = learner.actors.net[0], learner.actors.net[-1]
    for i in range(3):
        expected = torch.tanh(torch.relu(batch.obs[0, :, i] @ a0.weight[i] + a0.bias[i]) @ a1.weight[i] + a1.bias[i])
        torch.testing.assert_close(mu[i], expected)


def test_critics_of_the_first_head_only_equal_that_head_of_all():
    # The actor loss evaluates head 0 alone (heads=1): the same values as head 0 of the full twin
    # evaluation, on each input path (shared, actions per critic, a row per critic).
    learner = MADDPG(3, 4, 2, dataclasses.replace(SMALL, algo="matd3"))
    batch = learner._stack(_batch(n_agents=3, obs_dim=4))
    per_critic = batch.actions.flatten(2).expand(3, -1, -1) + torch.linspace(0.0, 0.2, 3).view(3, 1, 1)
    for obs, act in ((batch.obs.flatten(2), batch.actions.flatten(2)), (batch.obs.flatten(2), per_critic),
                     (batch.obs.flatten(2).expand(3, -1, -1), per_critic)):
        both = learner.critics(obs, act)
        first = learner.critics(obs, act, heads=1)
        assert both.shape[0] == 2 and first.shape == (1, *both.shape[1:])
        torch.testing.assert_close(first[0], both[0])
        assert not torch.allclose(both[1], both[0])  # the twin is another network


def test_actor_loss_of_a_robot_reaches_only_its_own_actor():
    learner = MADDPG(3, 3, 2, SMALL)
    batch = learner._stack(_batch(n_agents=3))
    params = list(learner.actors.parameters())
    grads = torch.autograd.grad(learner.actor_losses(batch)[1], params)
    for g in grads:
        assert g[1].abs().sum() > 0  # robot 1's actor moves ...
        assert torch.all(g[0] == 0) and torch.all(g[2] == 0)  # ... the others' do not
    # The other robots' actions in critic 1's input come from the buffer, not from their actors.
    critic_in = torch.where(learner._own_slot, learner.actors(learner._own(batch.obs)).unsqueeze(2), batch.actions)
    torch.testing.assert_close(critic_in[1, :, 0], batch.actions[0, :, 0])
    torch.testing.assert_close(critic_in[1, :, 2], batch.actions[0, :, 2])


def test_actor_step_leaves_the_critics_and_targets_alone():
    learner = MADDPG(3, 3, 2, SMALL)
    batch = learner._stack(_batch(n_agents=3))
    before = {name: _params(getattr(learner, name)) for name in ("actors", "critics", "target_actors", "target_critics")}
    learner._step(learner.actor_optim, learner.actors, learner.actor_losses(batch))
    assert not _same(learner.actors, before["actors"])
    for name in ("critics", "target_actors", "target_critics"):
        assert _same(getattr(learner, name), before[name]), name
    assert all(p.grad is None for p in learner.critics.parameters())  # no gradient leaked into the critics


def test_critic_loss_of_a_robot_reaches_only_its_own_critic():
    learner = MADDPG(2, 3, 2, SMALL)
    batch = learner._stack(_batch())
    grads = torch.autograd.grad(learner.critic_losses(batch)[0], list(learner.critics.parameters()))
    assert all(g[0].abs().sum() > 0 and torch.all(g[1] == 0) for g in grads)


def _params(module: nn.Module) -> list[torch.Tensor]:
    return [p.detach().clone() for p in module.parameters()]


def _same(module: nn.Module, before: list[torch.Tensor]) -> bool:
    return all(torch.equal(p, q) for p, q in zip(module.parameters(), before))


def test_full_update_moves_targets_by_tau():
    learner = MADDPG(2, 3, 2, dataclasses.replace(SMALL, tau=0.1))
    old_target = _params(learner.target_actors)
    learner.update(_batch())
    for t, s, o in zip(learner.target_actors.parameters(), learner.actors.parameters(), old_target):
        torch.testing.assert_close(t, 0.1 * s + 0.9 * o)
    assert learner.updates == 1


def test_per_agent_minibatches_are_accepted():
    learner = MADDPG(2, 3, 2, SMALL)
    losses = learner.update([_batch(seed=1), _batch(seed=2)])
    assert set(losses) == {"critic_loss", "actor_loss"} and np.isfinite(losses["critic_loss"])


def test_gradient_clipping_is_per_robot():
    learner = MADDPG(2, 3, 2, dataclasses.replace(SMALL, grad_clip_norm=1e-3))
    batch = _batch()
    batch.rewards[:, 0] *= 1e3  # robot 0: a huge TD error, a gradient norm far above 1e-3
    batch.rewards[:, 1] = 1e-5  # robot 1: a tiny one, a gradient norm below the limit
    _constant(learner.critics, [0.0, 0.0])
    _constant(learner.target_critics, [0.0, 0.0])
    params = list(learner.critics.parameters())
    learner.critic_losses(learner._stack(batch)).sum().backward(inputs=params)
    before = torch.sqrt(sum(p.grad.pow(2).flatten(1).sum(1) for p in params))
    assert before[0] > 1.0 and 0.0 < before[1] < 1e-3
    norms = clip_grad_norm_per_agent_(params, 1e-3)
    after = torch.sqrt(sum(p.grad.pow(2).flatten(1).sum(1) for p in params))
    torch.testing.assert_close(norms, before)
    assert after[0].item() == pytest.approx(1e-3, rel=1e-3)  # clipped to the limit
    torch.testing.assert_close(after[1], before[1])  # below the limit: untouched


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
    for _ in range(300):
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


def test_torch_threads_zero_is_one_per_usable_core(monkeypatch):
    import os

    assert resolve_threads(3) == 3
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 5, 7}, raising=False)
    assert resolve_threads(0) == 3
    with pytest.raises(OptionError, match="--torch-threads -1"):
        dataclasses.replace(PAPER, torch_threads=-1)


def test_importing_agents_makes_openmp_threads_sleep_unless_the_user_chose():
    """agents sets OMP_WAIT_POLICY=PASSIVE before torch loads libgomp (spinning threads thrash a shared machine)."""
    import os
    import subprocess
    import sys

    probe = "import sys, os, agents; assert 'torch' in sys.modules; print(os.environ['OMP_WAIT_POLICY'])"
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    out = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "PASSIVE"
    out = subprocess.run([sys.executable, "-c", probe], env={**env, "OMP_WAIT_POLICY": "ACTIVE"},
                         capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "ACTIVE"


def test_device_auto_is_cpu_without_cuda():
    if torch.cuda.is_available():
        assert resolve_device("auto").type == "cuda"
    else:
        assert resolve_device("auto") == torch.device("cpu")
        with pytest.raises(OptionError, match="CUDA is not available"):
            resolve_device("cuda")


def test_target_policy_smoothing_perturbs_within_the_clip():
    torch.manual_seed(0)
    plain = MADDPG(2, 3, 2, dataclasses.replace(SMALL, target_noise_std=0.0))
    smooth = MADDPG(2, 3, 2, dataclasses.replace(SMALL, target_noise_std=0.5, target_noise_clip=0.1))
    smooth.target_actors.load_state_dict(plain.target_actors.state_dict())
    next_obs = plain._stack(_batch(size=64)).next_obs
    a, b = plain.target_actions(next_obs), smooth.target_actions(next_obs)
    diff = (b - a).abs()
    assert diff.max() <= 0.1 + 1e-6 and diff.mean() > 0.05  # std 0.5 clipped to ±0.1: mostly at the clip
    assert b.abs().max() <= 1.0


def test_correlated_noise_keeps_the_std_and_has_the_lag_one_correlation():
    noise = GaussianNoise(0.4, 0.4, 0, seed=2, correlation=0.8)
    samples = np.stack([noise(np.zeros(2, np.float32), 0) for _ in range(20000)])  # one long episode
    assert samples.std() == pytest.approx(0.4, rel=0.05)
    lag1 = np.corrcoef(samples[:-1, 0], samples[1:, 0])[0, 1]
    assert lag1 == pytest.approx(0.8, abs=0.03)
    white = GaussianNoise(0.4, 0.4, 0, seed=2)
    w = np.stack([white(np.zeros(2, np.float32), 0) for _ in range(20000)])
    assert abs(np.corrcoef(w[:-1, 0], w[1:, 0])[0, 1]) < 0.03
    noise.reset()
    assert noise.state is None  # line 2: a fresh process each episode


def test_policy_average_follows_the_actors_at_its_own_rate():
    learner = MADDPG(2, 3, 2, dataclasses.replace(SMALL, policy_average_tau=0.25))
    assert learner.policy_actors is learner.average_actors
    before = [p.clone() for p in learner.average_actors.parameters()]
    learner.update(_batch(seed=1))
    # θ̄ ← 0.25 θ + 0.75 θ̄ with θ the actors just stepped (not the targets' τ = 0.01).
    for avg, old, new in zip(learner.average_actors.parameters(), before, learner.actors.parameters()):
        torch.testing.assert_close(avg, 0.25 * new + 0.75 * old)
    assert not _same(learner.average_actors, _params(learner.actors))
    # Without it the online actors are the policy, and nothing else is kept.
    plain = MADDPG(2, 3, 2, SMALL)
    assert plain.policy_actors is plain.actors and "average_actors" not in plain.state_dict()


def test_policy_average_round_trips_and_starts_from_the_actors_of_an_older_state():
    config = dataclasses.replace(SMALL, policy_average_tau=0.5)
    learner = MADDPG(2, 3, 2, config)
    learner.update(_batch(seed=1))
    copy = MADDPG(2, 3, 2, config)
    copy.load_state_dict(learner.state_dict())
    assert _same(copy.average_actors, _params(learner.average_actors))
    old = {k: v for k, v in MADDPG(2, 3, 2, SMALL).state_dict().items()}  # a run from before the option
    copy.load_state_dict(old)
    assert _same(copy.average_actors, _params(copy.actors))


def test_learning_rate_factor_scales_both_optimisers():
    learner = MADDPG(2, 3, 2, dataclasses.replace(SMALL, actor_lr=1e-3, critic_lr=2e-3))
    learner.set_lr_factor(0.25)
    assert [g["lr"] for g in learner.actor_optim.param_groups] == [2.5e-4]
    assert [g["lr"] for g in learner.critic_optim.param_groups] == [5e-4]
    # A zero rate leaves every weight where it is.
    learner.set_lr_factor(0.0)
    actors, critics = _params(learner.actors), _params(learner.critics)
    learner.update(_batch(seed=3))
    assert _same(learner.actors, actors) and _same(learner.critics, critics)


def test_lr_decay_schedule_by_hand():
    from agents.trainer import lr_factor

    # Off (0), before the start, and a run no longer than the start: full rate.
    assert lr_factor(0, 350, 400) == 1.0 and lr_factor(200, 199, 400) == 1.0 and lr_factor(400, 399, 400) == 1.0
    # From episode 200 of 400: (400 - e) / 200, so 1 at 200, 0.5 at 300, 1/200 in the last episode.
    assert lr_factor(200, 200, 400) == 1.0 and lr_factor(200, 300, 400) == 0.5 and lr_factor(200, 399, 400) == 1 / 200
    with pytest.raises(OptionError, match="--lr-decay-start"):
        TrainConfig(lr_decay_start=-1)
    with pytest.raises(OptionError, match="--policy-average-tau"):
        TrainConfig(policy_average_tau=1.5)


# --- one network for every robot (share_weights) ---

SHARED = dataclasses.replace(SMALL, algo="matd3", share_weights=True)


def test_shared_weights_keep_one_actor_and_one_critic_per_head():
    learner = MADDPG(3, 4, 2, SHARED)
    assert learner.actors.net[0].weight.shape == (1, 4, 8)
    assert learner.critics.net[0].weight.shape == (2, 3 * 4 + 3 * 2, 8)  # the twin heads, no robot axis
    obs = torch.randn(3, 5, 4)
    mu = learner.actors(obs)
    a0, a1 = learner.actors.net[0], learner.actors.net[-1]
    for i in range(3):  # every robot's rows go through row 0
        torch.testing.assert_close(mu[i], torch.tanh(torch.relu(obs[i] @ a0.weight[0] + a0.bias[0]) @ a1.weight[0] + a1.bias[0]))


def test_shared_critic_i_lists_robot_i_first():
    learner = MADDPG(3, 2, 2, SHARED)
    robots = torch.tensor([10.0, 20.0, 30.0]).view(1, 1, 3, 1).expand(1, 4, 3, 2)  # (M=1, S, N, d): robot k's value
    joint = learner.joint(robots)
    assert joint.shape == (3, 4, 6)
    for i, order in enumerate(([10, 20, 30], [20, 30, 10], [30, 10, 20])):
        assert joint[i, 0].tolist() == [v for v in order for _ in range(2)]
    per_robot = torch.arange(3.0).view(3, 1, 1, 1) + robots  # M = N: row i's own data (a minibatch per robot)
    assert learner.joint(per_robot)[1, 0, ::2].tolist() == [21.0, 31.0, 11.0]
    assert torch.equal(MADDPG(3, 2, 2, SMALL).joint(robots), robots.flatten(2))  # separate critics: index order


def test_shared_networks_give_a_relabelled_robot_the_same_values():
    # Renumbering the robots cyclically (robot k becomes k-1) moves each robot's actions and critic values
    # with it: one network, told apart by position alone, has no favourite robot.
    learner = MADDPG(3, 4, 2, dataclasses.replace(SHARED, target_noise_std=0.0))  # no noise: exact targets
    batch = learner._stack(_batch(n_agents=3, obs_dim=4))
    moved = Batch(*(t.roll(-1, dims=2) if f in ("obs", "actions", "rewards", "next_obs") else t
                    for f, t in ((f, getattr(batch, f)) for f in Batch.__dataclass_fields__)))
    q = learner.critics(learner.joint(batch.obs), learner.joint(batch.actions))
    q_moved = learner.critics(learner.joint(moved.obs), learner.joint(moved.actions))
    torch.testing.assert_close(q_moved, q.roll(-1, dims=1))
    torch.testing.assert_close(learner.critic_losses(moved), learner.critic_losses(batch).roll(-1))
    torch.testing.assert_close(learner.actor_losses(moved), learner.actor_losses(batch).roll(-1))
    unshared = MADDPG(3, 4, 2, dataclasses.replace(SHARED, share_weights=False))
    q_separate = unshared.critics(unshared.joint(batch.obs), unshared.joint(batch.actions))
    q_separate_moved = unshared.critics(unshared.joint(moved.obs), unshared.joint(moved.actions))
    assert not torch.allclose(q_separate_moved, q_separate.roll(-1, dims=1))  # separate networks do not


def test_a_shared_update_steps_the_one_network_by_the_robots_mean_gradient():
    learner = MADDPG(3, 4, 2, dataclasses.replace(SHARED, grad_clip_norm=0.0, policy_delay=1, target_noise_std=0.0))
    batch = learner._stack(_batch(n_agents=3, obs_dim=4))
    params = list(learner.actors.parameters())
    per_robot = [torch.autograd.grad(learner.actor_losses(batch)[i], params) for i in range(3)]
    assert all(g.abs().sum() > 0 for grads in per_robot for g in grads)  # every robot's samples train it
    learner._step(learner.actor_optim, learner.actors, learner.actor_losses(batch))
    for p, *gs in zip(params, *per_robot):
        torch.testing.assert_close(p.grad, sum(gs) / 3)
    losses = learner.update(batch)
    assert np.isfinite(losses["critic_loss"]) and np.isfinite(losses["actor_loss"])


# --- the critics' input: the local observations side by side, or the cell's state once (critic_input) ---


def test_the_state_critic_sees_each_robots_own_block_and_the_arcs_flags_once():
    from weldcell.observations import observation_layout

    n, m, k = 3, 2, 1
    layout = observation_layout(n, m, k)
    obs = torch.randn(1, 4, n, layout["obstacles"].stop)  # (M, S, N, d): noise where the state does not look
    for i in range(n):
        arcs = obs[0, :, i, layout["arcs"]].reshape(4, m, 7)
        arcs[..., 4] = torch.tensor([1.0, 0.0])  # arc 0 welded, arc 1 not: every robot sees the same flags
        arcs[..., 6] = torch.tensor([0.0, 1.0 if i == 2 else 0.0])  # robot 2 welds arc 1 now
        obs[0, :, i, layout["arcs"]] = arcs.flatten(1)
    learner = MADDPG(n, obs.shape[-1], 2, dataclasses.replace(SMALL, critic_input="state"), n_arcs=m)
    state = learner.critic_obs(obs)
    assert state.shape == (1, 4, 6 * n + m + n * m) == (1, 4, learner.critics.joint_obs_dim)
    torch.testing.assert_close(state[..., : 6 * n], obs[..., :6].flatten(2))  # x, y, vx, vy, welding, progress per robot
    assert state[0, 0, 6 * n :].tolist() == [1.0, 0.0] + [0.0, 0.0] + [0.0, 0.0] + [0.0, 1.0]  # welded; then robot i's arcs
    losses = learner.update(Batch(obs[0], torch.zeros(4, n, 2), torch.zeros(4, n), obs[0], torch.zeros(4), torch.zeros(4)))
    assert np.isfinite(losses["critic_loss"])
    assert learner.critics.net[0].weight.shape[1] == 6 * n + m + n * m + n * 2  # the first layer is that much narrower


def test_the_state_critic_needs_the_arcs_and_no_shared_weights():
    with pytest.raises(ValueError, match="n_arcs"):
        MADDPG(2, 3 + 6 + 7, 2, dataclasses.replace(SMALL, critic_input="state"))
    with pytest.raises(OptionError, match="--critic-input state and --share-weights do not go together"):
        dataclasses.replace(SMALL, critic_input="state", share_weights=True)
    with pytest.raises(OptionError, match="--critic-input global is out of range: give one of observations, state"):
        dataclasses.replace(SMALL, critic_input="global")
