"""A plain per-robot MADDPG/MATD3 update, for checking the batched one (``agents.maddpg``).

Every robot has its own ``nn.Sequential`` actor and critics, and every loss
is written out for one robot at a time with Python loops, the way Algorithm 1
reads (lines 12-15). With ``share_weights`` every robot gets a copy of the one
network (the batched learner's gradient is then the robots' mean), and critic
i's input lists robot i first; with ``critic_input`` state it is built from
the observation rows number by number (:meth:`ReferenceLearner.critic_x`). Nothing here is fast or used in training: the tests
copy the batched learner's weights into a :class:`ReferenceLearner`, feed
both the same minibatch and compare losses and gradients.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from agents.buffer import Batch
from agents.config import TrainConfig


def _mlp(stacked: nn.Sequential, row: int) -> nn.Sequential:
    """Row ``row`` of a stack of ``AgentLinear`` layers as ordinary ``nn.Linear`` layers (a copy)."""
    layers: list[nn.Module] = []
    for layer in stacked:
        if isinstance(layer, nn.ReLU):
            layers.append(nn.ReLU())
            continue
        weight, bias = layer.weight[row], layer.bias[row, 0]
        linear = nn.Linear(weight.shape[0], weight.shape[1], dtype=weight.dtype)
        with torch.no_grad():
            linear.weight.copy_(weight.T)
            linear.bias.copy_(bias)
        layers.append(linear)
    return nn.Sequential(*layers)


class ReferenceLearner:
    """Separate networks per robot, copied from a batched :class:`agents.maddpg.MADDPG`."""

    def __init__(self, learner) -> None:
        self.config: TrainConfig = learner.config
        n, heads = learner.n_agents, self.config.critic_heads
        self.n_agents, self.heads, self.n_arcs = n, heads, learner.n_arcs
        shared = self.config.share_weights
        self.actors = [_mlp(learner.actors.net, 0 if shared else i) for i in range(n)]
        self.target_actors = [_mlp(learner.target_actors.net, 0 if shared else i) for i in range(n)]
        # Network h*N + i of the stack is head h of robot i (shared: network h is head h of every robot).
        row = (lambda h, i: h) if shared else (lambda h, i: h * n + i)
        self.critics = [[_mlp(learner.critics.net, row(h, i)) for h in range(heads)] for i in range(n)]
        self.target_critics = [[_mlp(learner.target_critics.net, row(h, i)) for h in range(heads)] for i in range(n)]
        self.contact_multiplier = learner.contact_multiplier
        self.bc_q_filter = learner.bc_q_filter
        self.bc_weight_factor = learner.bc_weight_factor

    def target(self, i: int, b: Batch, target_noise: torch.Tensor | None = None) -> torch.Tensor:
        """y^j = r_i + γ (1 - terminated) min_h Q'_ih(x', a'_1..a'_N) for robot i's minibatch (line 12; γ^h for n-step rows)."""
        cfg = self.config
        with torch.no_grad():
            next_actions = []
            for k in range(self.n_agents):
                a = torch.tanh(self.target_actors[k](b.next_obs[:, k]))
                if target_noise is not None:  # TD3's smoothing, with the noise given
                    a = (a + target_noise[:, k]).clamp(-1.0, 1.0)
                next_actions.append(a * b.next_acting[:, k : k + 1])  # a welding robot's action is ignored
            xa = self.critic_x(i, b.next_obs, next_actions)
            next_q = torch.stack([q(xa).squeeze(-1) for q in self.target_critics[i]]).min(dim=0).values
            rewards = b.rewards + (self.contact_multiplier - 1.0) * b.costs  # k3 r_c weighs λ times
            reward = rewards.mean(dim=1) if cfg.shared_reward else rewards[:, i]
            gamma = cfg.gamma if cfg.n_step == 1 else cfg.gamma ** b.horizon  # an n-step row: γ^h
            return cfg.reward_scale * reward + gamma * (1.0 - b.terminated) * next_q

    def critic_loss(self, i: int, b: Batch, target_noise: torch.Tensor | None = None) -> torch.Tensor:
        """Σ_h mean_j (y^j - Q_ih(x^j, a^j))² (line 13)."""
        y = self.target(i, b, target_noise)
        xa = self.critic_x(i, b.obs, [b.actions[:, k] for k in range(self.n_agents)])
        return sum(((y - q(xa).squeeze(-1)) ** 2).mean() for q in self.critics[i])

    def actor_loss(self, i: int, b: Batch) -> torch.Tensor:
        """-mean_j Q_i1(x^j, a_1^j..μ_i(o_i^j)..a_N^j) over the samples where robot i acted (lines 14-15)."""
        pre = self.actors[i](b.obs[:, i])
        q = self._first_q_with_own(i, b, torch.tanh(pre))
        acting = b.acting[:, i]
        count = acting.sum().clamp(min=1.0)
        loss = -(q * acting).sum() / count
        if self.config.actor_action_l2 > 0.0:
            loss = loss + self.config.actor_action_l2 * (pre.pow(2).mean(dim=1) * acting).sum() / count
        if self.config.demo_bc_weight > 0.0:  # behaviour cloning on demonstration rows, behind the Q-filter while it is on
            with torch.no_grad():
                keep = b.demo * acting
                if self.bc_q_filter:
                    keep = keep * (self._first_q_with_own(i, b, b.expert[:, i]) > q).to(q.dtype)
                scale = (q.abs() * acting).sum() / count
            cloning = ((torch.tanh(pre) - b.expert[:, i]) ** 2).sum(dim=1)
            loss = loss + self.config.demo_bc_weight * self.bc_weight_factor * scale * (cloning * keep).sum() / count
        return loss

    def _first_q_with_own(self, i: int, b: Batch, own: torch.Tensor) -> torch.Tensor:
        """Q_i1(x, a_1..own..a_N): robot i's first critic with only a_i replaced by own (S, act_dim)."""
        actions = [own if k == i else b.actions[:, k] for k in range(self.n_agents)]
        return self.critics[i][0](self.critic_x(i, b.obs, actions)).squeeze(-1)

    def critic_x(self, i: int, obs: torch.Tensor, actions: Sequence[torch.Tensor]) -> torch.Tensor:
        """Critic i's input (S, ·) from observations (S, N, obs_dim) and each robot's actions (S, act_dim).

        The observations side by side, or with ``critic_input`` state: each robot's own 6 numbers, each arc's
        welded flag (robot 0's row), then for each robot whether it welds each arc now; then the actions.
        With ``share_weights`` the robots are listed i, i+1, .., i-1.
        """
        n = self.n_agents
        robots = [(i + k) % n for k in range(n)] if self.config.share_weights else list(range(n))
        if self.config.critic_input == "state":
            arc = [6 + 7 * j for j in range(self.n_arcs)]  # weldcell.observations: self 6, then 7 per arc
            parts = [obs[:, k, :6] for k in robots] + [obs[:, 0, [a + 4 for a in arc]]] + [obs[:, k, [a + 6 for a in arc]] for k in robots]
        else:
            parts = [obs[:, k] for k in robots]
        return torch.cat(parts + [actions[k] for k in robots], dim=1)

    def gradients(self, loss: torch.Tensor, networks: Sequence[nn.Module]) -> list[torch.Tensor]:
        """d loss / d parameters of ``networks``, in their order."""
        params = [p for net in networks for p in net.parameters()]
        return list(torch.autograd.grad(loss, params))
