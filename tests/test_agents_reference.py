"""The batched update (agents.maddpg) equals a plain per-robot loop (agents.reference): losses and gradients.

Float64 networks and random minibatches with random welding masks, terminal
flags and, for the paper preset, one minibatch per robot; MATD3's two heads,
the team reward and the action penalty too. The target policy smoothing is
random, so it is off here and checked by hand below.
"""

import dataclasses

import pytest
import torch

from agents.buffer import Batch
from agents.config import FAST, MATD3, PAPER
from agents.maddpg import MADDPG
from agents.reference import ReferenceLearner

N, OBS, ACT, S = 3, 5, 2, 7

CASES = {
    "fast": dataclasses.replace(FAST, target_noise_std=0.0),
    "matd3": dataclasses.replace(MATD3, target_noise_std=0.0),
    "paper (a minibatch per robot)": PAPER,
    "team reward, action penalty": dataclasses.replace(FAST, target_noise_std=0.0, shared_reward=True, actor_action_l2=0.1, reward_scale=0.5),
    "contact multiplier": dataclasses.replace(MATD3, target_noise_std=0.0, contact_multiplier_step=0.5),
    "demonstration cloning": dataclasses.replace(MATD3, target_noise_std=0.0, demo_episodes=20, demo_bc_weight=2.0,
                                                 demo_bc_q_filter=True, demo_bc_q_filter_start=0),
    "demonstration cloning, no Q-filter": dataclasses.replace(MATD3, target_noise_std=0.0, demo_episodes=20, demo_bc_weight=2.0,
                                                             demo_bc_q_filter=False),
}
MULTIPLIER = {"contact multiplier": 2.5}
"""λ of the cases that set one (k3 r_c of the stored costs then weighs 2.5 times in the TD target)."""


def _batch(seed: int, obs_dim: int = OBS) -> Batch:
    g = torch.Generator().manual_seed(seed)
    f64 = dict(generator=g, dtype=torch.float64)
    return Batch(
        obs=torch.randn(S, N, obs_dim, **f64),
        actions=torch.rand(S, N, ACT, **f64) * 2 - 1,
        rewards=torch.randn(S, N, **f64),
        next_obs=torch.randn(S, N, obs_dim, **f64),
        terminated=(torch.rand(S, **f64) < 0.3).double(),
        truncated=torch.zeros(S, dtype=torch.float64),
        acting=(torch.rand(S, N, **f64) < 0.7).double(),
        next_acting=(torch.rand(S, N, **f64) < 0.7).double(),
        costs=-(torch.rand(S, N, **f64) < 0.2).double(),
        demo=(torch.rand(S, **f64) < 0.6).double(),
        expert=torch.rand(S, N, ACT, **f64) * 2 - 1,
    )


def _learner(config, obs_dim: int = OBS, n_arcs: int | None = None) -> MADDPG:
    small = dataclasses.replace(config, actor_hidden=(6, 4), critic_hidden=(8, 5, 3), batch_size=S, buffer_size=S)
    default = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    try:
        torch.manual_seed(0)
        learner = MADDPG(N, obs_dim, ACT, small, n_arcs=n_arcs)
        # Targets different from the online networks, so the test sees which one each term reads.
        with torch.no_grad():
            for p in list(learner.target_actors.parameters()) + list(learner.target_critics.parameters()):
                p.add_(0.1 * torch.randn_like(p))
        return learner
    finally:
        torch.set_default_dtype(default)


def _row(grad: torch.Tensor, row: int) -> torch.Tensor:
    # AgentLinear stores weights (in, out) per network; nn.Linear stores (out, in).
    g = grad[row]
    return g.squeeze(0) if g.dim() == 2 and g.shape[0] == 1 else g.T


@pytest.mark.parametrize("name", list(CASES))
def test_batched_update_equals_the_per_robot_loop(name):
    config = CASES[name]
    learner = _learner(config)
    learner.contact_multiplier = MULTIPLIER.get(name, 1.0)
    reference = ReferenceLearner(learner)
    batches = [_batch(seed) for seed in range(N)] if config.sample_per_agent else [_batch(0)] * N
    stacked = learner._stack(batches if config.sample_per_agent else batches[0])

    _assert_equals_the_reference(config, learner, reference, batches, stacked)


def test_a_welding_robots_samples_give_its_actor_no_gradient():
    learner = _learner(CASES["fast"])
    b = _batch(0)
    b.acting[:, 1] = 0.0  # robot 1 welded in every sample: the env ignored its actions
    grads = torch.autograd.grad(learner.actor_losses(learner._stack(b))[1], list(learner.actors.parameters()))
    assert all(torch.all(g == 0) for g in grads)
    b.acting[3, 1] = 1.0  # one sample where it acted: only that one counts
    one = Batch(*(getattr(b, f)[3:4] for f in Batch.__dataclass_fields__))
    torch.testing.assert_close(learner.actor_losses(learner._stack(b))[1], learner.actor_losses(learner._stack(one))[1])


def test_cloning_pulls_only_demonstration_rows_the_critic_prefers():
    # The Q-filter: the cloning term counts the demonstration rows (where robot i acted) in which
    # Q_i1(x, a_demo) > Q_i1(x, μ(o)); on this batch some rows pass and some do not, so the check is real.
    config = CASES["demonstration cloning"]
    learner = _learner(config)
    b = learner._stack(_batch(0))
    plain = _learner(dataclasses.replace(config, demo_bc_weight=0.0))
    extra = learner.actor_losses(b) - plain.actor_losses(b)  # the same weights (seed 0): only the cloning term differs
    pre = learner.actors.pre_activation(learner._own(b.obs))
    mu = torch.where(learner._own_slot, torch.tanh(pre).unsqueeze(2), b.actions)
    demo = torch.where(learner._own_slot, learner._own(b.expert).unsqueeze(2), b.actions)
    q_mu = learner.critics(b.obs.flatten(2), mu.flatten(2), heads=1)[0]
    q_demo = learner.critics(b.obs.flatten(2), demo.flatten(2), heads=1)[0]
    acting = learner._own(b.acting)
    passed = b.demo.expand(N, -1) * acting * (q_demo > q_mu)
    assert 0 < passed.sum() < (b.demo.expand(N, -1) * acting).sum()
    count = acting.sum(dim=1)
    by_hand = 2.0 * (q_mu.abs() * acting).sum(dim=1) / count * (((torch.tanh(pre) - learner._own(b.expert)) ** 2).sum(dim=2) * passed).sum(dim=1) / count
    torch.testing.assert_close(extra, by_hand, rtol=1e-10, atol=1e-12)
    assert torch.all(extra >= 0) and torch.any(extra > 0)
    decaying = _learner(dataclasses.replace(config, demo_bc_weight_decay=True))  # the same weights (seed 0)
    decaying.set_lr_factor(0.5)  # demo_bc_weight_decay halfway down: half the cloning term
    torch.testing.assert_close(decaying.actor_losses(b) - plain.actor_losses(b), 0.5 * by_hand, rtol=1e-10, atol=1e-12)
    no_demo = Batch(**{**{f: getattr(b, f) for f in Batch.__dataclass_fields__}, "demo": torch.zeros_like(b.demo)})
    torch.testing.assert_close(learner.actor_losses(no_demo), plain.actor_losses(no_demo))
    # Without the filter every demonstration row a robot acted on is cloned, the rows the critic rejected too.
    unfiltered = _learner(dataclasses.replace(config, demo_bc_q_filter=False))
    every = b.demo.expand(N, -1) * acting
    by_hand = 2.0 * (q_mu.abs() * acting).sum(dim=1) / count * (((torch.tanh(pre) - learner._own(b.expert)) ** 2).sum(dim=2) * every).sum(dim=1) / count
    torch.testing.assert_close(unfiltered.actor_losses(b) - plain.actor_losses(b), by_hand, rtol=1e-10, atol=1e-12)
    assert torch.all(by_hand > extra - 1e-12) and torch.any(by_hand > extra + 1e-6)


def test_matd3_target_smoothing_by_hand():
    # Target actors that output tanh(0) = 0 and tanh(20) ~ 1; noise of std 1e6 is always clipped to +-0.5.
    config = dataclasses.replace(MATD3, target_noise_std=1e6, target_noise_clip=0.5)
    learner = _learner(config)
    last = learner.target_actors.net[-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.zero_()
        last.bias[1] = 20.0  # robot 1's target action is ~ (1, 1)
    b = _batch(0)
    b.next_acting[:] = 1.0
    b.next_acting[0, 2] = 0.0  # robot 2 welds in x' of sample 0: its target action is 0
    torch.manual_seed(1)
    a = learner.target_actions(learner._stack(b).next_obs, learner._stack(b).next_acting).view(S, N, ACT)
    assert set(a[:, 0].flatten().tolist()) <= {-0.5, 0.5}  # 0 +- 0.5
    assert set(a[:, 1].flatten().round(decimals=6).tolist()) <= {0.5, 1.0}  # 1 - 0.5, or 1 + 0.5 clipped to 1
    assert torch.all(a[0, 2] == 0) and set(a[1:, 2].flatten().tolist()) <= {-0.5, 0.5}
    assert len(set(a[:, 0].flatten().tolist())) == 2  # the noise is drawn, not constant


ARCS = 2
OBS_CELL = 6 + 7 * ARCS + 6 * (N - 1)
"""An observation row of a cell with N robots, 2 arcs and no obstacle (weldcell.observations), for the state critic."""

INPUT_CASES = {
    "state critic": dataclasses.replace(MATD3, target_noise_std=0.0, critic_input="state"),
    "shared weights": dataclasses.replace(MATD3, target_noise_std=0.0, share_weights=True, actor_action_l2=0.1),
    "shared weights, a minibatch per robot": dataclasses.replace(PAPER, share_weights=True),
}


@pytest.mark.parametrize("name", list(INPUT_CASES))
def test_the_critic_inputs_and_shared_weights_equal_the_per_robot_loop(name):
    config = INPUT_CASES[name]
    learner = _learner(config, obs_dim=OBS_CELL, n_arcs=ARCS)
    reference = ReferenceLearner(learner)
    batches = [_batch(seed, OBS_CELL) for seed in range(N)] if config.sample_per_agent else [_batch(0, OBS_CELL)] * N
    for b in batches:  # 0/1 flags where the state reads the arcs' status (the rest stays noise)
        for j in range(ARCS):
            for col in (6 + 7 * j + 4, 6 + 7 * j + 6):
                b.obs[..., col] = (b.obs[..., col] > 0).double()
    stacked = learner._stack(batches if config.sample_per_agent else batches[0])
    _assert_equals_the_reference(config, learner, reference, batches, stacked)


def _assert_equals_the_reference(config, learner, reference, batches, stacked) -> None:
    """The batched losses and gradients against the per-robot loop's, robot by robot.

    A shared network (share_weights) steps on the robots' mean loss, so its gradient is compared with the mean
    over the robots of each robot's gradient on its own copy; separate networks, row by row.
    """
    critic_losses, actor_losses = learner.critic_losses(stacked), learner.actor_losses(stacked)
    total = (lambda losses: losses.mean()) if config.share_weights else (lambda losses: losses.sum())
    critic_grads = torch.autograd.grad(total(critic_losses), list(learner.critics.parameters()))
    actor_grads = torch.autograd.grad(total(actor_losses), list(learner.actors.parameters()))
    expected_critic = [reference.critic_loss(i, batches[i]) for i in range(N)]
    expected_actor = [reference.actor_loss(i, batches[i]) for i in range(N)]
    for i in range(N):
        torch.testing.assert_close(critic_losses[i], expected_critic[i], rtol=1e-12, atol=1e-12)
        torch.testing.assert_close(actor_losses[i], expected_actor[i], rtol=1e-12, atol=1e-12)
    ref_critic = [reference.gradients(expected_critic[i], reference.critics[i]) for i in range(N)]
    ref_actor = [reference.gradients(expected_actor[i], [reference.actors[i]]) for i in range(N)]
    heads, per_head = config.critic_heads, len(ref_critic[0]) // config.critic_heads
    # (row of the stacked parameters, the reference gradients it must equal, averaged over them)
    if config.share_weights:
        critic_rows = [(h, [(i, h) for i in range(N)]) for h in range(heads)]
        actor_rows = [(0, list(range(N)))]
    else:
        critic_rows = [(h * N + i, [(i, h)]) for h in range(heads) for i in range(N)]
        actor_rows = [(i, [i]) for i in range(N)]
    # The reference lists head 0's layers, then head 1's; each layer's weight then bias.
    for row, sources in critic_rows:
        for layer, (gw, gb) in enumerate(zip(critic_grads[0::2], critic_grads[1::2])):
            w = sum(ref_critic[i][h * per_head + 2 * layer] for i, h in sources) / len(sources)
            b = sum(ref_critic[i][h * per_head + 2 * layer + 1] for i, h in sources) / len(sources)
            torch.testing.assert_close(_row(gw, row), w, rtol=1e-10, atol=1e-12)
            torch.testing.assert_close(gb[row, 0], b, rtol=1e-10, atol=1e-12)
    for row, sources in actor_rows:
        for layer, (gw, gb) in enumerate(zip(actor_grads[0::2], actor_grads[1::2])):
            w = sum(ref_actor[i][2 * layer] for i in sources) / len(sources)
            b = sum(ref_actor[i][2 * layer + 1] for i in sources) / len(sources)
            torch.testing.assert_close(_row(gw, row), w, rtol=1e-10, atol=1e-12)
            torch.testing.assert_close(gb[row, 0], b, rtol=1e-10, atol=1e-12)
