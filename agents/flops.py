"""The arithmetic floor of one MADDPG/MATD3 update: its matrix-product FLOPs and the machine's matmul rate.

:func:`update_flops` counts the multiply-adds of every matrix product one
:meth:`agents.maddpg.MADDPG.update` performs (forward and backward, the
target networks, the actor step once every ``policy_delay`` updates), from
the layer widths alone. :func:`matmul_rate` measures, on this machine and
thread count, the best FLOP/s that ``torch.bmm`` reaches on the update's own
layer shapes. Their ratio is the update's floor: the time it would take if
it did nothing but those products at that rate. ``weldcell bench learner``
prints the measured update time against it.

Not counted (so the floor is optimistic): elementwise work (bias, ReLU,
tanh, the loss), Adam, the soft target update and sampling.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

from agents.config import TrainConfig


def _macs(widths: Sequence[int]) -> int:
    """Multiply-adds per sample of an MLP's forward pass."""
    return sum(a * b for a, b in zip(widths, widths[1:]))


def _widths(config: TrainConfig, n_agents: int, obs_dim: int, act_dim: int, n_arcs: int | None) -> tuple[list[int], list[int]]:
    """Layer widths of one actor and one centralised critic, input to output."""
    from agents.maddpg import critic_obs_dim

    critic_in = critic_obs_dim(config, n_agents, obs_dim, n_arcs) + n_agents * act_dim
    return [obs_dim, *config.actor_hidden, act_dim], [critic_in, *config.critic_hidden, 1]


def update_flops(config: TrainConfig, n_agents: int, obs_dim: int, act_dim: int, n_arcs: int | None = None) -> float:
    """FLOPs (2 per multiply-add) of the matrix products of one update, averaged over ``policy_delay`` updates."""
    n, s, heads = n_agents, config.batch_size, config.critic_heads
    m = n if config.sample_per_agent else 1  # minibatches per update
    actor, critic = _widths(config, n_agents, obs_dim, act_dim, n_arcs)
    a, c = _macs(actor), _macs(critic)
    a_first, c_first = actor[0] * actor[1], critic[0] * critic[1]
    # Critic step: target actions of every robot on every minibatch, the target critics, then the
    # critics forward and backward (weight gradients everywhere, input gradients below the first layer).
    critic_step = n * m * s * a + heads * n * s * c + heads * n * s * (c + c + (c - c_first))
    # Actor step: actors forward, the first critic head forward, its input gradient (the first layer's
    # only for the action columns), then the actors' weight and input gradients.
    actor_step = n * s * (a + c + (c - c_first) + n * act_dim * critic[1] + a + (a - a_first))
    return 2.0 * (critic_step + actor_step / config.policy_delay)


def layer_shapes(config: TrainConfig, n_agents: int, obs_dim: int, act_dim: int, n_arcs: int | None = None) -> list[tuple[int, int, int, int]]:
    """(networks, batch, in, out) of every layer's batched product in an update."""
    n, s = n_agents, config.batch_size
    actor, critic = _widths(config, n_agents, obs_dim, act_dim, n_arcs)
    shapes = [(n, s, a, b) for a, b in zip(actor, actor[1:])]
    shapes += [(config.critic_heads * n, s, a, b) for a, b in zip(critic, critic[1:])]
    return shapes


def matmul_rate(shapes: Sequence[tuple[int, int, int, int]], seconds: float = 0.5) -> float:
    """The best FLOP/s ``torch.bmm`` reaches over ``shapes`` on this machine, with torch's current threads."""
    import torch

    best = 0.0
    for k, s, d_in, d_out in shapes:
        x, w = torch.randn(k, s, d_in), torch.randn(k, d_in, d_out)
        for _ in range(3):
            torch.bmm(x, w)
        done, start = 0, time.perf_counter()
        while time.perf_counter() - start < seconds:
            torch.bmm(x, w)
            done += 1
        best = max(best, 2.0 * k * s * d_in * d_out * done / (time.perf_counter() - start))
    return best
