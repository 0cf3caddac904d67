"""MADDPG (Lowe et al. 2017) as in the paper's Algorithm 1.

Per robot i: an actor μ_i(o_i), a centralised critic Q_i(x, a_1..a_N) and a
target copy of each. One call of :meth:`MADDPG.update` is lines 10-17 of
Algorithm 1 for every robot: a critic step on the TD target, an actor step on
the sampled policy gradient, then a soft update of all target networks.

The robots' networks are evaluated side by side (``agents.networks``): each
loss below is a vector with one entry per robot, and robot i's parameters get
the gradient of entry i only, exactly as in N separate updates. Adam works
elementwise, so one optimiser over the stacked parameters equals N optimisers.
"""

from __future__ import annotations

import contextlib
import copy
import os
from collections.abc import Iterator, Sequence

import numpy as np
import torch
from torch import nn

from agents.buffer import Batch
from agents.config import TrainConfig
from agents.entity import EntityActors, EntityCritics, Layout
from agents.networks import Actors, Critics
from weldcell.errors import OptionError
from weldcell.observations import ARC_SIZE, ARC_WELDED, ARC_WELDED_BY_ME, SELF_SIZE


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


def resolve_threads(threads: int) -> int:
    """Torch's CPU threads: ``threads``, or for 0 one per core this process may run on (its CPU affinity)."""
    if threads > 0:
        return threads
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # macOS, Windows: no affinity call
        return max(1, os.cpu_count() or 1)


_HEAP_KEPT = False


def keep_freed_memory() -> None:
    """Ask glibc's malloc to keep freed blocks for reuse instead of returning them to the OS (once per process).

    An update allocates and frees the same MB-sized activations every call; by
    default glibc serves blocks that large with mmap and unmaps them on free,
    so every update page-faults them in again (a ReLU over a (3, 1024, 256)
    tensor: 2.9 ms against 0.26 ms with the memory kept, on our 2-core Xeon).
    Elsewhere (macOS, musl, Windows) this does nothing.
    """
    global _HEAP_KEPT
    if _HEAP_KEPT:
        return
    _HEAP_KEPT = True
    try:
        import ctypes
        import ctypes.util

        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        m_trim_threshold, m_mmap_threshold = -1, -3  # glibc's <malloc.h>
        libc.mallopt(m_mmap_threshold, 256 << 20)  # blocks up to 256 MiB come from the heap ...
        libc.mallopt(m_trim_threshold, 1 << 30)  # ... which is trimmed only past 1 GiB of free memory at its top
    except (OSError, AttributeError):
        pass


_SUBNORMAL = 1e-39  # below float32's smallest normal number, 1.2e-38


def flush_denormals_in_process() -> bool:
    """Treat subnormal floats as zero from now on, in this thread and the CPU threads torch starts later; True where supported.

    For a process that exists to train (``weldcell train`` and ``pipeline``,
    ``weldcell bench learner``, the study's workers): called before torch
    starts its thread pool, every pool thread inherits the mode, which
    :func:`flushed_denormals` cannot give them. A 60-episode run on 2 threads:
    44.3 s against 51.9 s with the mode set on the calling thread only.
    """
    return bool(torch.set_flush_denormal(True))


@contextlib.contextmanager
def flushed_denormals() -> Iterator[None]:
    """Treat subnormal floats as zero inside the block, on this thread and torch's; the previous mode after it.

    Adam's moment estimates of weights whose gradient is (nearly) zero, e.g.
    dead ReLU units, decay geometrically into the subnormal range, where x86
    arithmetic falls off its fast path: in a 60-episode `matd3` run on `paper`
    the fused Adam step took 2.4 ms instead of 0.4 ms and the run 82.6 s
    instead of 61.8 s, with the same losses to the last digit (our 2-core
    Xeon). The mode is the CPU's, for the whole thread, so it is set only
    around a ``Trainer.train`` call and each ``MADDPG.update`` (nested, the
    inner one changes nothing): the caller's code keeps IEEE arithmetic.
    """
    probe = torch.tensor([_SUBNORMAL])
    was_flushing = bool((probe * 1.0).item() == 0.0)
    supported = torch.set_flush_denormal(True)
    try:
        yield
    finally:
        if supported and not was_flushing:
            torch.set_flush_denormal(False)


def critic_obs_dim(config: TrainConfig, n_agents: int, obs_dim: int, n_arcs: int | None = None) -> int:
    """Width of what a critic sees beside the actions: N obs_dim, or with ``critic_input`` state 6N + m + Nm."""
    if config.critic_input != "state":
        return n_agents * obs_dim
    if n_arcs is None:
        raise ValueError("critic_input state needs the scene's number of arcs (MADDPG(..., n_arcs=m))")
    return n_agents * SELF_SIZE + n_arcs * (n_agents + 1)


def build_actors(config: TrainConfig, n_agents: int, obs_dim: int, act_dim: int, n_arcs: int | None = None,
                 padded: bool = False) -> Actors | EntityActors:
    """The actors of ``config.arch`` (the learner's and a loaded policy's); the entity ones need the scene's arcs.

    ``padded``: rows of a distribution of sizes, padded to its largest (``agents.entity.Layout``); entity only."""
    if config.arch == "entity":
        if n_arcs is None:
            raise ValueError("arch entity needs the scene's number of arcs (MADDPG(..., n_arcs=m))")
        layout = Layout.of(n_agents, obs_dim, n_arcs, padded)
        return EntityActors(layout, act_dim, config.actor_hidden, config.entity_width, config.entity_heads)
    if padded:
        raise OptionError("a range of cell sizes (random:2-4,...) needs a size-free policy: train it with --arch entity")
    return Actors(n_agents, obs_dim, act_dim, config.actor_hidden, shared=config.share_weights)


def soft_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """θ' ← τθ + (1-τ)θ' for every parameter (Algorithm 1, line 17)."""
    with torch.no_grad():  # t + τ(s - t), one call over all tensors (as torch.optim's foreach paths do)
        torch._foreach_lerp_(list(target.parameters()), list(source.parameters()), tau)


def td_target(rewards: torch.Tensor, next_q: torch.Tensor, terminated: torch.Tensor, gamma: float | torch.Tensor) -> torch.Tensor:
    """y = r + γ (1 - terminated) Q'(x', a') (Algorithm 1, line 12); γ may be a per-row γ^h (n-step rows).

    Only a real terminal state (every arc welded) stops the bootstrap; a
    transition cut by the time limit (truncated) still bootstraps from x'.
    """
    return rewards + gamma * (1.0 - terminated) * next_q


def clip_grad_norm_per_agent_(params: Sequence[nn.Parameter], max_norm: float) -> torch.Tensor:
    """Clip each robot's network (row i of every parameter) to global L2 norm ``max_norm``.

    The same rule as ``torch.nn.utils.clip_grad_norm_`` applied to each robot's
    network on its own; returns the (N,) norms before clipping.
    """
    norms = torch.sqrt(sum(p.grad.pow(2).flatten(1).sum(1) for p in params))
    scale = (max_norm / (norms + 1e-6)).clamp(max=1.0)
    for p in params:
        p.grad.mul_(scale.view(-1, *([1] * (p.dim() - 1))))
    return norms


class MADDPG:
    """Actors, critics, their targets and optimisers for ``n_agents`` robots."""

    def __init__(self, n_agents: int, obs_dim: int, act_dim: int, config: TrainConfig, device: str | torch.device = "cpu",
                 n_arcs: int | None = None, padded: bool = False) -> None:
        """``n_arcs``: the scene's arcs, needed with ``critic_input`` state (where each arc's flags sit in an observation)
        and the entity networks. ``padded``: rows of a distribution of sizes (``agents.entity.Layout``): n_agents,
        obs_dim and n_arcs are its largest cell's, and the robots a cell lacks are left out of every loss."""
        self.n_agents, self.obs_dim, self.act_dim, self.n_arcs = n_agents, obs_dim, act_dim, n_arcs
        self.config = config
        keep_freed_memory()
        self.device = torch.device(device)
        n = n_agents
        self.shared = config.shared_networks
        self.padded = padded
        self.actors = build_actors(config, n, obs_dim, act_dim, n_arcs, padded).to(self.device)
        heads = config.critic_heads
        critic_width = critic_obs_dim(config, n, obs_dim, n_arcs)  # raises for the state critic without n_arcs
        self._state_index = self._state_columns(n_arcs) if config.critic_input == "state" else None
        if config.arch == "entity":
            self.critics = EntityCritics(Layout.of(n, obs_dim, n_arcs, padded), act_dim, config.critic_hidden, heads,  # type: ignore[arg-type]
                                         config.entity_width, config.entity_heads).to(self.device)
        else:
            self.critics = Critics(n, critic_width, n * act_dim, config.critic_hidden, heads, shared=self.shared).to(self.device)
        self.target_actors = copy.deepcopy(self.actors).requires_grad_(False)
        self.target_critics = copy.deepcopy(self.critics).requires_grad_(False)
        # The policy that is evaluated, checkpointed as best.pt and shipped: the online actors, or a
        # slow Polyak average of them (policy_average_tau), which smooths the step-to-step swings.
        self.average_actors = copy.deepcopy(self.actors).requires_grad_(False) if config.policy_average_tau > 0.0 else None
        # Fused Adam: one kernel per step over all parameters instead of a few per tensor.
        self.actor_optim = torch.optim.Adam(self.actors.parameters(), lr=config.actor_lr, fused=True)
        self.critic_optim = torch.optim.Adam(self.critics.parameters(), lr=config.critic_lr, fused=True)
        self._index = torch.arange(n, device=self.device)
        # own_slot[i, :, k] is True when k == i: in critic i's input, robot i's action slot.
        self._own_slot = torch.eye(n, dtype=torch.bool, device=self.device).view(n, 1, n, 1)
        # _robot_order[i] = i, i+1, .., i-1 (mod N): the robots in shared critic i's input, robot i first. The
        # entity critics take the robots in index order and tell robot i by its token instead.
        self._robot_order = (self._index.view(n, 1) + self._index.view(1, n)) % n
        self._robot_first = self.shared and config.arch == "mlp"
        self.updates = 0
        """Number of completed calls of :meth:`update`."""
        self.lr_factor = 1.0
        """The learning rates' current fraction of the config's (:meth:`set_lr_factor`)."""
        self.contact_multiplier = 1.0
        """λ: the TD targets see r + (λ - 1) k3 r_c, the collision part rescaled (the trainer's contact constraint; 1: eq. 2 as stored)."""
        self.bc_q_filter = config.demo_bc_q_filter and config.demo_bc_q_filter_start == 0
        """The cloning term's Q-filter is on (the trainer turns it on at ``demo_bc_q_filter_start``)."""

    def _state_columns(self, n_arcs: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Where the state's numbers sit in an observation row (weldcell.observations): arc j's welded flag and its welded-by-me-now flag."""
        first = SELF_SIZE + ARC_SIZE * torch.arange(n_arcs, device=self.device)
        return first + ARC_WELDED, first + ARC_WELDED_BY_ME

    @property
    def policy_actors(self) -> Actors | EntityActors:
        """The actors a policy acts with: the Polyak average when ``policy_average_tau`` > 0, else the online ones."""
        return self.actors if self.average_actors is None else self.average_actors

    @property
    def bc_weight_factor(self) -> float:
        """The cloning weight's current fraction of ``demo_bc_weight``: the learning rates' with ``demo_bc_weight_decay``, else 1."""
        return self.lr_factor if self.config.demo_bc_weight_decay else 1.0

    def set_lr_factor(self, factor: float) -> None:
        """Scale both Adam learning rates to ``factor`` times the config's (the trainer's lr_decay_start schedule)."""
        self.lr_factor = float(factor)
        for optim, lr in ((self.actor_optim, self.config.actor_lr), (self.critic_optim, self.config.critic_lr)):
            for group in optim.param_groups:
                group["lr"] = lr * self.lr_factor

    # --- acting (Algorithm 1, line 5, without the noise) ---
    @torch.no_grad()
    def act(self, obs: np.ndarray) -> np.ndarray:
        """Deterministic actions μ_i(o_i) for observations (N, obs_dim) -> (N, act_dim)."""
        o = torch.as_tensor(obs, dtype=torch.float32, device=self.device)
        return self.actors(o.unsqueeze(1)).squeeze(1).cpu().numpy()

    # --- learning (Algorithm 1, lines 10-17) ---
    def update(self, batches: Batch | Sequence[Batch]) -> dict[str, float]:
        """One MADDPG update for every robot, then the soft target update.

        ``batches`` is one minibatch shared by all robots, or one per robot (line 11): a
        list of N, or one Batch with a leading axis of N (``ReplayBuffer.sample(minibatches=N)``).
        """
        batch = self._stack(batches)
        with flushed_denormals():  # nested in the trainer's: a no-op there
            critic_loss = self.critic_losses(batch)  # lines 12-13
            self._step(self.critic_optim, self.critics, critic_loss)
            self.updates += 1
            losses = {"critic_loss": critic_loss.mean().item()}
            if self.updates % self.config.policy_delay == 0:
                actor_loss = self.actor_losses(batch)  # lines 14-15
                self._step(self.actor_optim, self.actors, actor_loss)
                soft_update(self.target_actors, self.actors, self.config.tau)  # line 17
                soft_update(self.target_critics, self.critics, self.config.tau)
                if self.average_actors is not None:
                    soft_update(self.average_actors, self.actors, self.config.policy_average_tau)
                losses["actor_loss"] = actor_loss.mean().item()
        return losses

    def critic_losses(self, b: Batch) -> torch.Tensor:
        """L(θ_i) = mean_j (y^j - Q_i(x^j, a^j))² for every robot i -> (N,) (lines 12-13)."""
        with torch.no_grad():
            # With twin critics the smaller of the two target values (clipped double-Q).
            next_actions = self.target_actions(b.next_obs, b.next_acting).unflatten(2, (self.n_agents, self.act_dim))
            next_q = self.target_critics(self.critic_obs(b.next_obs), self.joint(next_actions)).min(dim=0).values
            rewards = b.rewards
            if self.contact_multiplier != 1.0:  # the contact constraint: k3 r_c (stored beside r) weighs λ times
                rewards = rewards + (self.contact_multiplier - 1.0) * b.costs
            # r_i of robot i's own minibatch, or the team's mean reward for every critic.
            there = self._robots_there(b.obs)  # (M, S, N) robots the row's cell has; None: all
            if self.config.shared_reward:
                team = rewards.mean(dim=2) if there is None else (rewards * there).sum(dim=2) / there.sum(dim=2)
                rewards = team.expand(self.n_agents, -1)
            else:
                rewards = self._own(rewards)
            rewards = self.config.reward_scale * rewards
            # An n-step row bootstraps with γ^h (h = its horizon, agents.nstep); one-step rows keep line 12 as it is.
            gamma = self.config.gamma if self.config.n_step == 1 else self.config.gamma ** b.horizon.expand(self.n_agents, -1)
            y = td_target(rewards, next_q, b.terminated.expand(self.n_agents, -1), gamma)
        q = self.critics(self.critic_obs(b.obs), self.joint(b.actions))  # (heads, N, S)
        if there is None:
            return (y - q).pow(2).mean(dim=2).sum(dim=0)
        own = self._own(there)  # (N, S): a robot a cell lacks has no value to learn there
        return ((y - q).pow(2) * own).sum(dim=2).div(own.sum(dim=1).clamp(min=1.0)).sum(dim=0)

    def _robots_there(self, obs: torch.Tensor) -> torch.Tensor | None:
        """Observations (M, S, N, d) -> (M, S, N) 1.0 for the robots each row's cell has (padded rows), else None."""
        if not self.padded:
            return None
        _, robots = self.critics.layout.presence(obs[:, :, 0])  # robot 0's row: every row carries the flags
        return robots.to(obs.dtype)

    def actor_losses(self, b: Batch) -> torch.Tensor:
        """-mean_j Q_i(x^j, a_1^j..μ_i(o_i^j)..a_N^j) for every robot i -> (N,) (lines 14-15).

        Only a_i is replaced by μ_i(o_i); the other robots' actions come from D,
        so robot i's loss reaches no actor but its own.
        """
        pre = self.actors.pre_activation(self._own(b.obs))  # (N, S, act_dim)
        q = self._first_q_with_own(b, torch.tanh(pre))
        # A welding robot's action is ignored by the env: those samples carry no gradient for its actor
        # (neither through Q nor through the pre-tanh penalty).
        acting = self._own(b.acting)
        count = acting.sum(dim=1).clamp(min=1.0)
        loss = -(q * acting).sum(dim=1) / count
        if self.config.actor_action_l2 > 0.0:
            loss = loss + self.config.actor_action_l2 * (pre.pow(2).mean(dim=2) * acting).sum(dim=1) / count
        if self.config.demo_bc_weight > 0.0:
            loss = loss + self._cloning_loss(b, pre, q, acting, count)
        return loss

    def _cloning_loss(self, b: Batch, pre: torch.Tensor, q: torch.Tensor, acting: torch.Tensor, count: torch.Tensor) -> torch.Tensor:
        """λ_BC mean|Q| mean_j keep_j (μ_i(o_i^j) - a_demo,i^j)² for every robot i -> (N,) (``demo_bc_weight``).

        keep_j: row j is a demonstration's, robot i acted, and (with ``bc_q_filter``) Q_i1 values the
        demonstrator's action above μ_i(o_i) (Nair et al. 2018's Q-filter), so the actor is pulled to the
        demonstrations only where its critic does not already prefer its own action. mean|Q| (as in TD3+BC) makes λ_BC unitless.
        """
        expert = self._own(b.expert)  # (N, S, act_dim)
        with torch.no_grad():
            keep = b.demo.expand(self.n_agents, -1) * acting
            if self.bc_q_filter:  # one more pass of the first critics, without gradient
                keep = keep * (self._first_q_with_own(b, expert) > q).to(q.dtype)
            scale = (q.abs() * acting).sum(dim=1) / count
        cloning = (torch.tanh(pre) - expert).pow(2).sum(dim=2)
        return self.config.demo_bc_weight * self.bc_weight_factor * scale * (cloning * keep).sum(dim=1) / count

    def _first_q_with_own(self, b: Batch, own: torch.Tensor) -> torch.Tensor:
        """Q_i1(x, a_1..own_i..a_N) for every robot i -> (N, S): only a_i is replaced, by own (N, S, act_dim)."""
        actions = torch.where(self._own_slot, own.unsqueeze(2), b.actions)  # (N, S, N, act_dim)
        return self.critics(self.critic_obs(b.obs), self.joint(actions), heads=1)[0]  # the first head only

    @torch.no_grad()
    def target_actions(self, next_obs: torch.Tensor, next_acting: torch.Tensor | None = None) -> torch.Tensor:
        """a'_k = μ'_k(o'_k) for every robot k: next_obs (M, S, N, obs_dim) -> (M, S, N*act_dim) (line 12).

        ``next_acting`` (M, S, N) zeroes a'_k of a robot welding in x': the env
        will ignore its action, and D stores zero for such actions too.
        """
        m, s, n, d = next_obs.shape
        per_robot = next_obs.permute(2, 0, 1, 3).reshape(n, m * s, d)  # robot k's observations in row k
        actions = self.target_actors(per_robot).reshape(n, m, s, self.act_dim)
        if self.config.target_noise_std > 0.0:  # target policy smoothing: Q' is not fooled by a sharp peak
            clip = self.config.target_noise_clip
            noise = (torch.randn_like(actions) * self.config.target_noise_std).clamp(-clip, clip)
            actions = (actions + noise).clamp(-1.0, 1.0)
        actions = actions.permute(1, 2, 0, 3)  # (M, S, N, act_dim)
        if next_acting is not None:
            actions = actions * next_acting.unsqueeze(-1)
        return actions.flatten(2)

    def critic_obs(self, obs: torch.Tensor) -> torch.Tensor:
        """What the critics see of observations (M, S, N, obs_dim): :meth:`joint` of them, or with ``critic_input``
        state (M, S, 6N + m + Nm): each robot's own block, each arc's welded flag (robot 0's copy: every robot's is
        the same) and, per robot, which arcs it welds now."""
        if self._state_index is None:
            return self.joint(obs)
        welded, mine = self._state_index
        return torch.cat([obs[..., :SELF_SIZE].flatten(2), obs[:, :, 0, welded], obs[..., mine].flatten(2)], dim=-1)

    def joint(self, t: torch.Tensor) -> torch.Tensor:
        """The critics' input from per-robot rows: (M, S, N, d) -> (M, S, N*d), the robots in index order;
        with shared MLP critics (M', S, N*d), M' = N, row i listing robot i first (i, i+1, .., i-1), so the one
        network tells robot i's value apart by position alone."""
        if not self._robot_first:
            return t.flatten(2)
        rows = self._index.view(-1, 1)
        rolled = t.expand(self.n_agents, *t.shape[1:])[rows, :, self._robot_order]  # (N, N, S, d): [i, k] is robot i+k
        return rolled.transpose(1, 2).flatten(2)

    def _own(self, t: torch.Tensor) -> torch.Tensor:
        """Robot i's entry of robot i's minibatch: (M, S, N, ...) -> (N, S, ...)."""
        return t.expand(self.n_agents, *t.shape[1:])[self._index, :, self._index]

    def _stack(self, batches: Batch | Sequence[Batch]) -> Batch:
        # A leading minibatch dimension M: 1 for a shared minibatch, N for one per robot.
        if isinstance(batches, Batch) and batches.obs.dim() == 4:  # already stacked (ReplayBuffer.sample(minibatches=N))
            if batches.obs.shape[0] not in (1, self.n_agents):
                raise ValueError(f"got {batches.obs.shape[0]} stacked minibatches for {self.n_agents} robots")
            return batches
        if isinstance(batches, Batch):
            return Batch(*(getattr(batches, f).unsqueeze(0) for f in Batch.__dataclass_fields__))
        if len(batches) != self.n_agents:
            raise ValueError(f"got {len(batches)} minibatches for {self.n_agents} robots")
        return Batch(*(torch.stack([getattr(b, f) for b in batches]) for f in Batch.__dataclass_fields__))

    def _step(self, optim: torch.optim.Optimizer, net: nn.Module, losses: torch.Tensor) -> None:
        optim.zero_grad(set_to_none=True)
        # Summing the per-robot losses gives each robot the gradient of its own
        # loss. inputs= keeps the actor loss out of the critics' gradients.
        params = list(net.parameters())
        # A shared network (share_weights) takes the robots' mean: the gradient of one robot's size, which the
        # clip below is set for; separate networks each get their own loss's gradient from the sum.
        (losses.mean() if self.shared else losses.sum()).backward(inputs=params)
        if self.config.grad_clip_norm > 0.0:
            if isinstance(net, (EntityActors, EntityCritics)):  # separate modules, not rows of stacked weights
                for network in net.networks():
                    nn.utils.clip_grad_norm_(network.parameters(), self.config.grad_clip_norm, foreach=True)
            else:
                clip_grad_norm_per_agent_(params, self.config.grad_clip_norm)
        optim.step()

    # --- persistence ---
    def state_dict(self) -> dict:
        """Every network, target and optimiser state (for checkpoints); ``average_actors`` only when kept."""
        state = {
            "actors": self.actors.state_dict(),
            "critics": self.critics.state_dict(),
            "target_actors": self.target_actors.state_dict(),
            "target_critics": self.target_critics.state_dict(),
            "actor_optim": self.actor_optim.state_dict(),
            "critic_optim": self.critic_optim.state_dict(),
            "updates": self.updates,
            "contact_multiplier": self.contact_multiplier,
        }
        if self.average_actors is not None:
            state["average_actors"] = self.average_actors.state_dict()
        return state

    def load_networks(self, state: dict) -> None:
        """Start from another run's networks (``weldcell train --init``): its policy (the averaged actors where it
        kept them) as the actors, their target and average, and its critics and their targets where it saved them
        (a policy checkpoint has actors only: the critics then start fresh). Optimisers and counters start anew."""
        policy = state.get("average_actors", state["actors"])
        for actors in (self.actors, self.target_actors, *([self.average_actors] if self.average_actors is not None else [])):
            actors.load_state_dict(policy)
        if "critics" in state:
            self.critics.load_state_dict(state["critics"])
            self.target_critics.load_state_dict(state.get("target_critics", state["critics"]))

    def load_state_dict(self, state: dict) -> None:
        """Inverse of :meth:`state_dict`."""
        self.actors.load_state_dict(state["actors"])
        self.critics.load_state_dict(state["critics"])
        self.target_actors.load_state_dict(state["target_actors"])
        self.target_critics.load_state_dict(state["target_critics"])
        self.actor_optim.load_state_dict(state["actor_optim"])
        self.critic_optim.load_state_dict(state["critic_optim"])
        if self.average_actors is not None:
            # A run that turns the average on at resume starts it from the online actors.
            self.average_actors.load_state_dict(state.get("average_actors", state["actors"]))
        self.updates = int(state["updates"])
        self.contact_multiplier = float(state.get("contact_multiplier", 1.0))  # checkpoints from before the constraint: 1
