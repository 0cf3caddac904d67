"""Actor and centralised critic networks (paper section 3).

The paper ends both networks in a softmax, which cannot produce continuous
forces: the actor ends in tanh (actions in [-1, 1], the motors' ctrlrange) and
the critic in one linear unit (a Q-value). SPEC §5 records this change.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn


def mlp(in_dim: int, hidden: Sequence[int], out_dim: int) -> nn.Sequential:
    """Linear layers of widths ``hidden`` with ReLU between them, then a linear output."""
    layers: list[nn.Module] = []
    width = in_dim
    for size in hidden:
        layers += [nn.Linear(width, size), nn.ReLU()]
        width = size
    layers.append(nn.Linear(width, out_dim))
    return nn.Sequential(*layers)


class Actor(nn.Module):
    """μ_i(o_i): one robot's observation (B, obs_dim) -> its force (B, act_dim) in [-1, 1]."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: Sequence[int] = (256, 128)) -> None:
        super().__init__()
        self.net = mlp(obs_dim, hidden, act_dim)

    def pre_activation(self, obs: torch.Tensor) -> torch.Tensor:
        """The output before tanh (used by the optional saturation penalty)."""
        return self.net(obs)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.net(obs))


class Critic(nn.Module):
    """Q_i(x, a_1..a_N): all observations (B, N*obs_dim) and all actions (B, N*act_dim) -> (B,)."""

    def __init__(self, joint_obs_dim: int, joint_act_dim: int, hidden: Sequence[int] = (256, 128, 64)) -> None:
        super().__init__()
        self.net = mlp(joint_obs_dim + joint_act_dim, hidden, 1)

    def forward(self, joint_obs: torch.Tensor, joint_act: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([joint_obs, joint_act], dim=-1)).squeeze(-1)
