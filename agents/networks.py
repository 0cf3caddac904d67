"""Actor and centralised critic networks (paper section 3), one per robot, stored side by side.

The paper ends both networks in a softmax, which cannot produce continuous
forces: the actor ends in tanh (actions in [-1, 1], the motors' ctrlrange) and
the critic in one linear unit (a Q-value). SPEC §5 records this change.

The N robots' networks are independent (no shared weights) but are kept as
stacked tensors with a leading robot dimension, so one batched matrix product
(``torch.baddbmm``) evaluates all N at once: the same numbers as N separate
``nn.Linear`` stacks, with a third of the calls. Row i is robot i's network.

With ``shared=True`` (``TrainConfig.share_weights``) there is one actor and one
critic per head for every robot: the robots' rows are folded into the batch
(N rows of B samples become one of N*B), so each update trains the shared
network on every robot's samples. The robots are alike and their observations
are egocentric (``weldcell.observations``), so the actor needs no robot index;
the critic tells robot i apart by its input, which the learner orders robot i
first (``agents.maddpg.MADDPG.joint``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn


class AgentLinear(nn.Module):
    """N independent linear layers: x (N, B, in) -> (N, B, out); initialised like ``nn.Linear``."""

    def __init__(self, n_agents: int, in_dim: int, out_dim: int) -> None:
        super().__init__()
        bound = 1.0 / math.sqrt(in_dim)  # nn.Linear's default: U(-1/sqrt(in), 1/sqrt(in))
        self.weight = nn.Parameter(torch.empty(n_agents, in_dim, out_dim).uniform_(-bound, bound))
        self.bias = nn.Parameter(torch.empty(n_agents, 1, out_dim).uniform_(-bound, bound))

    def forward(self, x: torch.Tensor, networks: int | None = None) -> torch.Tensor:
        """``networks``: evaluate only the first this many (rows ``:networks``; all when None)."""
        if networks is None:
            return torch.baddbmm(self.bias, x, self.weight)
        return torch.baddbmm(self.bias[:networks], x, self.weight[:networks])


def agent_mlp(n_agents: int, in_dim: int, hidden: Sequence[int], out_dim: int) -> nn.Sequential:
    """N MLPs side by side: widths ``hidden`` with ReLU between, then a linear output."""
    layers: list[nn.Module] = []
    width = in_dim
    for size in hidden:
        # In place: the ReLU's input (a fresh matmul result) is not needed by any backward, and a new
        # (N, batch, width) tensor per layer costs more in allocation than the ReLU itself.
        layers += [AgentLinear(n_agents, width, size), nn.ReLU(inplace=True)]
        width = size
    layers.append(AgentLinear(n_agents, width, out_dim))
    return nn.Sequential(*layers)


class Actors(nn.Module):
    """μ_1..μ_N: own observations (N, B, obs_dim) -> forces (N, B, act_dim) in [-1, 1].

    Robot i's actor sees only its own observation o_i (decentralised execution).
    ``shared``: one actor for every robot (row 0 of each weight), applied to each robot's row.
    """

    def __init__(self, n_agents: int, obs_dim: int, act_dim: int, hidden: Sequence[int] = (256, 128), shared: bool = False) -> None:
        super().__init__()
        self.shared = shared
        self.net = agent_mlp(1 if shared else n_agents, obs_dim, hidden, act_dim)

    def pre_activation(self, obs: torch.Tensor) -> torch.Tensor:
        """The outputs before tanh (for the optional saturation penalty)."""
        if self.shared:  # every robot's rows through the one network: (N, B, d) -> (1, N*B, d)
            n, b, d = obs.shape
            return self.net(obs.reshape(1, n * b, d)).view(n, b, -1)
        return self.net(obs)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.pre_activation(obs))


class Critics(nn.Module):
    """Q_1..Q_N over all observations x and all actions a (centralised training).

    ``joint_obs`` (M, B, N*obs_dim) and ``joint_act`` (M', B, N*act_dim), each with M = N
    (row i goes to Q_i) or M = 1 (every critic gets the same input) -> (H, N, B),
    H = ``n_heads`` independent critics per robot (1, or 2 for MATD3's clipped double-Q).

    The first layer is W_x x + W_a a + b. An input that all critics share (x always, a in the TD
    target) is passed to the batched product as a stride-0 view (``expand``), not copied per critic;
    the actor loss, whose actions differ per critic, multiplies only the small action part per critic.
    (One (B, in) x (in, K*out) product instead measured ~30 % slower with the next layer and the
    backward included: its weight must be copied into that shape and its output read transposed.)

    ``shared``: one network per head for every robot; its inputs must then be one row per robot
    (M = N), each ordered that robot first (``agents.maddpg.MADDPG.joint``).
    """

    def __init__(
        self, n_agents: int, joint_obs_dim: int, joint_act_dim: int, hidden: Sequence[int] = (256, 128, 64), n_heads: int = 1,
        shared: bool = False,
    ) -> None:
        super().__init__()
        self.n_agents, self.n_heads, self.joint_obs_dim, self.shared = n_agents, n_heads, joint_obs_dim, shared
        self.net = agent_mlp(n_heads * (1 if shared else n_agents), joint_obs_dim + joint_act_dim, hidden, 1)

    def forward(self, joint_obs: torch.Tensor, joint_act: torch.Tensor, heads: int | None = None) -> torch.Tensor:
        """``heads``: evaluate only the first this many heads of every robot (all when None) -> (heads, N, B).

        The actor loss needs head 0 alone; evaluating the twin too would double its critic work
        (forward and backward) for a value that is thrown away.
        """
        heads = self.n_heads if heads is None else heads
        if self.shared:
            return self._shared_forward(joint_obs, joint_act, heads)
        first = self.net[0]
        d = self.joint_obs_dim
        k = heads * self.n_agents  # networks h*N + i for h < heads come first
        weight, bias = first.weight[:k], first.bias[:k]
        # Network h*N + i is head h of robot i; input row i goes to robot i's heads.
        if joint_obs.shape[0] == 1 and joint_act.shape[0] == 1:  # one input for all critics
            h = torch.baddbmm(bias, torch.cat([joint_obs, joint_act], dim=-1).expand(k, -1, -1), weight)
        elif joint_obs.shape[0] == 1:  # the observations shared, the actions per critic (the actor loss)
            h = torch.baddbmm(bias, joint_obs.expand(k, -1, -1), weight[:, :d])
            h = torch.baddbmm(h, joint_act.repeat(heads, 1, 1), weight[:, d:])
        else:  # a row per critic (a minibatch per robot)
            m = max(joint_obs.shape[0], joint_act.shape[0])
            xa = torch.cat([joint_obs.expand(m, -1, -1), joint_act.expand(m, -1, -1)], dim=-1)
            h = torch.baddbmm(bias, xa.repeat(heads, 1, 1), weight)
        for layer in self.net[1:]:
            h = layer(h, k) if isinstance(layer, AgentLinear) else layer(h)
        return h.view(heads, self.n_agents, -1)

    def _shared_forward(self, joint_obs: torch.Tensor, joint_act: torch.Tensor, heads: int) -> torch.Tensor:
        """The shared heads over every robot's row: (N, B, ·) inputs -> (heads, N, B)."""
        n, b = self.n_agents, joint_obs.shape[1]
        if joint_obs.shape[0] != n or joint_act.shape[0] not in (1, n):
            raise ValueError(f"shared critics take one input row per robot ({n}), got {joint_obs.shape[0]} and {joint_act.shape[0]}")
        xa = torch.cat([joint_obs, joint_act.expand(n, -1, -1)], dim=-1)
        h = xa.reshape(1, n * b, -1).expand(heads, -1, -1)  # every robot's rows through each head
        for layer in self.net:
            h = layer(h, heads) if isinstance(layer, AgentLinear) else layer(h)
        return h.view(heads, n, b)
