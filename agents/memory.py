"""How much memory a run will allocate, and the refusal of one that would not fit (before anything is allocated)."""

from __future__ import annotations

import os

from agents.config import TrainConfig
from weldcell.errors import OptionError

MEMORY_FRACTION = 0.5
"""A run may plan to use at most this fraction of the machine's available memory."""


def _gb(n_bytes: float) -> str:
    return f"{n_bytes / 1e9:.2f} GB" if n_bytes < 1e11 else f"{n_bytes / 1e9:.0f} GB"


def _mlp_params(in_dim: int, hidden: tuple[int, ...], out_dim: int) -> int:
    widths = [in_dim, *hidden, out_dim]
    return sum(a * b + b for a, b in zip(widths, widths[1:]))


def estimate_memory(config: TrainConfig, n_agents: int, obs_dim: int, act_dim: int) -> dict[str, int]:
    """Bytes a run will allocate: replay buffer, networks (+ targets, gradients, Adam), one update's tensors."""
    n, f32 = n_agents, 4
    # x and x', a, r, the two acting masks and the costs per robot; terminated, truncated and the horizon per row.
    per_transition = (2 * n * obs_dim + n * act_dim + 4 * n + 3) * f32
    heads = config.critic_heads
    joint_in = n * (obs_dim + act_dim)
    params = n * _mlp_params(obs_dim, config.actor_hidden, act_dim) + heads * n * _mlp_params(joint_in, config.critic_hidden, 1)
    batches = n if config.sample_per_agent else 1
    # Every critic sees the joint input: (heads*N, batch, N*(obs+act)), built for Q, Q' and the actor loss.
    update = config.batch_size * (batches * per_transition + 3 * heads * n * (joint_in + sum(config.critic_hidden)) * f32)
    return {
        "replay buffer": config.buffer_size * per_transition,
        "networks": params * f32 * 5,  # weights, targets, gradients, Adam's two moments
        "one update": update,
    }


def available_memory_bytes() -> int | None:
    """MemAvailable of /proc/meminfo, else free physical pages (os.sysconf); None when unknown."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def check_memory(config: TrainConfig, n_agents: int, obs_dim: int, act_dim: int, available: int | None = None, where: str = "") -> int:
    """Refuse, before allocating, a run that would need more than half the available memory; returns the estimate."""
    parts = estimate_memory(config, n_agents, obs_dim, act_dim)
    total = sum(parts.values())
    available = available_memory_bytes() if available is None else available
    if available is None or total <= MEMORY_FRACTION * available:
        return total
    detail = ", ".join(f"{name} {_gb(b)}" for name, b in parts.items())
    per_row = parts["replay buffer"] / config.buffer_size
    fit = int(max(0.0, MEMORY_FRACTION * available - total + parts["replay buffer"]) / per_row)
    hint = f"--buffer-size {max(config.batch_size, fit // 1000 * 1000)}" if fit >= config.batch_size else "--buffer-size"
    raise OptionError(
        f"{where}training {n_agents} robots with observations of size {obs_dim} needs about {_gb(total)} ({detail}), "
        f"more than half of the {_gb(available)} of memory available; lower {hint}, --batch-size, "
        "--critic-hidden or --actor-hidden, or train on a scene with fewer robots and arcs"
    )


__all__ = ["MEMORY_FRACTION", "estimate_memory", "available_memory_bytes", "check_memory"]
