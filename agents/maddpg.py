"""MADDPG (Lowe et al. 2017) as in the paper's Algorithm 1.

Per robot i: an actor μ_i(o_i), a centralised critic Q_i(x, a_1..a_N) and a
target copy of each. One call of :meth:`MADDPG.update` is lines 10-17 of
Algorithm 1: for every agent a critic step on the TD target and an actor step
on the sampled policy gradient, then a soft update of all target networks.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence

import numpy as np
import torch
from torch import nn

from agents.buffer import Batch
from agents.config import TrainConfig
from agents.networks import Actor, Critic
from weldcell.errors import OptionError


def resolve_device(device: str) -> torch.device:
    """``auto`` -> CUDA where present, else CPU; anything else is passed to torch."""
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        resolved = torch.device(device)
    except RuntimeError:
        raise OptionError(f"--device {device!r} is not a torch device; use auto, cpu, cuda or cuda:N") from None
    if resolved.type == "cuda" and not torch.cuda.is_available():
        raise OptionError(f"--device {device}: CUDA is not available on this machine; use --device cpu or auto")
    return resolved


def soft_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """θ' ← τθ + (1-τ)θ' for every parameter (Algorithm 1, line 17)."""
    with torch.no_grad():
        for t, s in zip(target.parameters(), source.parameters()):
            t.lerp_(s, tau)  # t + τ(s - t)


def td_target(rewards: torch.Tensor, next_q: torch.Tensor, terminated: torch.Tensor, gamma: float) -> torch.Tensor:
    """y = r + γ (1 - terminated) Q'(x', a') (Algorithm 1, line 12).

    Only a real terminal state (every arc welded) stops the bootstrap; a
    transition cut by the time limit (truncated) still bootstraps from x'.
    """
    return rewards + gamma * (1.0 - terminated) * next_q


class MADDPG:
    """Actors, critics, their targets and optimisers for ``n_agents`` robots."""

    def __init__(self, n_agents: int, obs_dim: int, act_dim: int, config: TrainConfig, device: str | torch.device = "cpu") -> None:
        self.n_agents, self.obs_dim, self.act_dim = n_agents, obs_dim, act_dim
        self.config = config
        self.device = torch.device(device)
        joint_obs, joint_act = n_agents * obs_dim, n_agents * act_dim
        self.actors = nn.ModuleList(Actor(obs_dim, act_dim, config.actor_hidden) for _ in range(n_agents)).to(self.device)
        self.critics = nn.ModuleList(Critic(joint_obs, joint_act, config.critic_hidden) for _ in range(n_agents)).to(self.device)
        self.target_actors = copy.deepcopy(self.actors).requires_grad_(False)
        self.target_critics = copy.deepcopy(self.critics).requires_grad_(False)
        self.actor_optims = [torch.optim.Adam(a.parameters(), lr=config.actor_lr) for a in self.actors]
        self.critic_optims = [torch.optim.Adam(c.parameters(), lr=config.critic_lr) for c in self.critics]
        self.updates = 0
        """Number of completed calls of :meth:`update`."""

    # --- acting (Algorithm 1, line 5, without the noise) ---
    @torch.no_grad()
    def act(self, obs: np.ndarray) -> np.ndarray:
        """Deterministic actions μ_i(o_i) for observations (N, obs_dim) -> (N, act_dim)."""
        o = torch.as_tensor(obs, dtype=torch.float32, device=self.device)
        return torch.stack([actor(o[i]) for i, actor in enumerate(self.actors)]).cpu().numpy()

    # --- learning (Algorithm 1, lines 10-17) ---
    def update(self, batches: Batch | Sequence[Batch]) -> dict[str, float]:
        """One MADDPG update: a critic and an actor step per agent, then the soft target update.

        ``batches`` is one minibatch shared by all agents, or one per agent (line 11).
        """
        per_agent = not isinstance(batches, Batch)
        shared_next_actions = None if per_agent else self.target_actions(batches)
        critic_losses, actor_losses = [], []
        for i in range(self.n_agents):  # line 10
            batch = batches[i] if per_agent else batches
            next_actions = self.target_actions(batch) if per_agent else shared_next_actions
            critic_losses.append(self.critic_step(i, batch, next_actions))  # lines 12-13
            actor_losses.append(self.actor_step(i, batch))  # lines 14-15
        for i in range(self.n_agents):  # line 17
            soft_update(self.target_actors[i], self.actors[i], self.config.tau)
            soft_update(self.target_critics[i], self.critics[i], self.config.tau)
        self.updates += 1
        return {"critic_loss": float(np.mean(critic_losses)), "actor_loss": float(np.mean(actor_losses))}

    @torch.no_grad()
    def target_actions(self, batch: Batch) -> torch.Tensor:
        """a'_k = μ'_k(o'_k) for every agent k: (S, N*act_dim) (line 12)."""
        return torch.cat([mu(batch.next_obs[:, k]) for k, mu in enumerate(self.target_actors)], dim=-1)

    def critic_step(self, i: int, batch: Batch, next_actions: torch.Tensor) -> float:
        """Minimise L(θ_i) = mean (y - Q_i(x, a))² (line 13) with y from line 12."""
        with torch.no_grad():
            next_q = self.target_critics[i](batch.next_obs.flatten(1), next_actions)
            y = td_target(self.config.reward_scale * batch.rewards[:, i], next_q, batch.terminated, self.config.gamma)
        q = self.critics[i](batch.obs.flatten(1), batch.actions.flatten(1))
        loss = (y - q).pow(2).mean()
        self._step(self.critic_optims[i], self.critics[i], loss)
        return loss.item()

    def actor_step(self, i: int, batch: Batch) -> float:
        """Ascend ∇θ_i J ≈ mean ∇θ_i μ_i(o_i) ∇a_i Q_i(x, a)|a_i=μ_i(o_i) (lines 14-15).

        Only a_i is replaced by μ_i(o_i); the other robots' actions come from D,
        so the loss reaches no actor but agent i's.
        """
        pre = self.actors[i].pre_activation(batch.obs[:, i])
        actions = batch.actions.clone()
        actions[:, i] = torch.tanh(pre)
        loss = -self.critics[i](batch.obs.flatten(1), actions.flatten(1)).mean()
        if self.config.actor_action_l2 > 0.0:
            loss = loss + self.config.actor_action_l2 * pre.pow(2).mean()
        self._step(self.actor_optims[i], self.actors[i], loss)
        return loss.item()

    def _step(self, optim: torch.optim.Optimizer, net: nn.Module, loss: torch.Tensor) -> None:
        optim.zero_grad(set_to_none=True)
        # Gradients only for this network's parameters: the actor loss must not
        # touch the critic, and skipping the critic's weight gradients is faster.
        params = list(net.parameters())
        loss.backward(inputs=params)
        if self.config.grad_clip_norm > 0.0:
            nn.utils.clip_grad_norm_(params, self.config.grad_clip_norm)
        optim.step()

    # --- persistence ---
    def state_dict(self) -> dict:
        """Every network, target and optimiser state (for checkpoints)."""
        return {
            "actors": self.actors.state_dict(),
            "critics": self.critics.state_dict(),
            "target_actors": self.target_actors.state_dict(),
            "target_critics": self.target_critics.state_dict(),
            "actor_optims": [o.state_dict() for o in self.actor_optims],
            "critic_optims": [o.state_dict() for o in self.critic_optims],
            "updates": self.updates,
        }

    def load_state_dict(self, state: dict, actors_only: bool = False) -> None:
        """Inverse of :meth:`state_dict`; ``actors_only`` restores just what acting needs."""
        self.actors.load_state_dict(state["actors"])
        if actors_only:
            return
        self.critics.load_state_dict(state["critics"])
        self.target_actors.load_state_dict(state["target_actors"])
        self.target_critics.load_state_dict(state["target_critics"])
        for optim, s in zip(self.actor_optims, state["actor_optims"]):
            optim.load_state_dict(s)
        for optim, s in zip(self.critic_optims, state["critic_optims"]):
            optim.load_state_dict(s)
        self.updates = int(state["updates"])
