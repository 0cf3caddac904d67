"""A trained MADDPG checkpoint as a weldcell Policy (deterministic actors, no noise).

The Policy protocol of ``weldcell.policies``: ``reset(env)`` once per episode
with the PettingZoo env, then ``act(observations) -> actions`` per step, both
keyed by agent name. That lets ``weldcell.evaluation`` and ``weldcell render``
run a trained policy and the scripted ones through the same code. With
``act_batch`` the rollout loop (``weldcell.rollout``) acts for every cell of a
batch in one forward pass (equal to ``act`` up to float32 rounding: a batched
matmul may use other BLAS kernels than a one-row one).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from agents.checkpoint import load_checkpoint
from agents.config import TrainConfig
from agents.entity import EntityActors, Layout
from agents.maddpg import build_actors, resolve_device
from agents.networks import Actors
from weldcell.errors import CheckpointError
from weldcell.observations import observation_size
from weldcell.shield import ShieldedPolicy


class MADDPGPolicy:
    """μ_i(o_i) for every robot, deterministic; robots are matched by their order in the scene.

    Fixed-slot actors (``arch`` mlp, the paper's) fit only a cell of the training size. Entity actors
    (``arch`` entity) have no weight that depends on the numbers of robots, arcs or obstacles, so
    :meth:`reset` reads them from each cell and the same checkpoint acts on any n >= 2, m >= 1, k >= 0.
    """

    name = "maddpg"

    def __init__(self, actors: Actors | EntityActors, agent_names: Sequence[str], obs_dim: int, device: torch.device | str = "cpu", source: str = "") -> None:
        self.actors = actors
        self.agent_names = list(agent_names)
        self.obs_dim = int(obs_dim)
        self.device = torch.device(device)
        self.source = source
        """Where the actors came from (a checkpoint path), for messages."""
        self._order: list[str] = list(agent_names)
        self.layout: Layout | None = None
        """Entity actors: the layout of the cell :meth:`reset` last read (None: the actors' own)."""

    @property
    def size_free(self) -> bool:
        """True for entity actors: the policy acts on cells of any size."""
        return isinstance(self.actors, EntityActors)

    def reset(self, env: Any) -> None:
        """Fit the policy to ``env``'s cell: entity actors read its size, fixed-slot ones check it is the training size."""
        agents = list(env.possible_agents)
        scene = getattr(env, "scene", None)  # weldcell's envs say their cell; another env is checked against the training size
        if self.size_free and scene is not None:  # the actors may be shared (the learner's in training): only this policy's layout changes
            self.layout = Layout(len(scene.robots), len(scene.arcs), len(scene.obstacles))
            self.obs_dim = observation_size(len(scene.robots), len(scene.arcs), len(scene.obstacles))
            self._order = agents
            return
        if len(agents) != len(self.agent_names):
            raise CheckpointError(
                f"{self.source or 'policy'}: trained for {len(self.agent_names)} robots, the scene has {len(agents)}; "
                "evaluate it on a scene with the same number of robots, or train with --arch entity for a policy "
                "that acts on cells of any size"
            )
        for name in agents:
            dim = int(np.prod(env.observation_space(name).shape))
            if dim != self.obs_dim:
                raise CheckpointError(
                    f"{self.source or 'policy'}: trained on observations of size {self.obs_dim}, robot {name} "
                    f"here has {dim} (another number of arcs, robots or obstacles); use a scene like the training one, "
                    "or train with --arch entity for a policy that acts on cells of any size"
                )
        self._order = agents

    @torch.no_grad()
    def act(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        # Robots missing from ``observations`` (not live) get zeros in, and no action out.
        obs = np.zeros((len(self._order), self.obs_dim), np.float32)
        for i, name in enumerate(self._order):
            if name in observations:
                obs[i] = observations[name]
        o = torch.as_tensor(obs, device=self.device).unsqueeze(1)
        actions = self._forward(o).squeeze(1).cpu().numpy().astype(np.float32)
        return {name: actions[i] for i, name in enumerate(self._order) if name in observations}


    @torch.no_grad()
    def act_batch(self, observations: np.ndarray) -> np.ndarray:
        """(B, n, obs_dim) observations of B cells -> (B, n, 2) actions, one forward pass (weldcell.rollout)."""
        o = torch.as_tensor(np.ascontiguousarray(np.swapaxes(observations, 0, 1), np.float32), device=self.device)  # (n, B, d)
        return np.swapaxes(self._forward(o).cpu().numpy(), 0, 1)

    def _forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.actors(obs, self.layout) if self.size_free else self.actors(obs)


def policy_from_payload(payload: dict[str, Any], device: torch.device | str = "cpu", source: str = "") -> MADDPGPolicy:
    """Build the deterministic policy from a loaded checkpoint payload."""
    config = TrainConfig.from_dict(payload["config"])
    obs_dim, act_dim = int(payload["obs_dim"]), int(payload["act_dim"])
    n_arcs = payload.get("n_arcs")  # written since the entity networks, which need it to read a row
    if config.arch == "entity" and n_arcs is None:
        raise CheckpointError(f"{source}: an entity policy's checkpoint without the scene's number of arcs (n_arcs); the file is inconsistent")
    try:
        actors = build_actors(config, len(payload["agents"]), obs_dim, act_dim, n_arcs, bool(payload.get("padded", False)))
    except ValueError as exc:
        raise CheckpointError(f"{source}: {exc}; the file is inconsistent") from None
    try:
        learner = payload["learner"]
        # The Polyak-averaged actors are the policy when the run kept them (policy_average_tau).
        actors.load_state_dict(learner["average_actors"] if "average_actors" in learner else learner["actors"])
    except (RuntimeError, KeyError) as exc:
        raise CheckpointError(f"{source}: actor weights do not fit the stored config ({type(exc).__name__}); the file is inconsistent") from None
    actors.to(device).eval()
    if torch.device(device).type == "cpu":
        # Acting is a few small matrix products per step, between MuJoCo's rollout threads: a second
        # OpenMP thread only spins against them (a batched 100-episode evaluation of `paper` took 186 s
        # with torch's default 2 threads on a busy 2-core machine, 7 s with 1).
        torch.set_num_threads(1)
    return MADDPGPolicy(actors, payload["agents"], obs_dim, device, source)


def acting_policy(payload: dict[str, Any], device: torch.device | str = "cpu", source: str = "",
                  shield: bool | None = None) -> MADDPGPolicy | ShieldedPolicy:
    """:func:`policy_from_payload`, through the clearance shield (weldcell.shield) when ``shield`` says so; None: as the
    run trained (TrainConfig.shield)."""
    policy = policy_from_payload(payload, device, source)
    wanted = bool(payload["config"].get("shield", False)) if shield is None else shield
    return ShieldedPolicy(policy) if wanted else policy


def load_policy(path: str | os.PathLike, device: str = "auto", shield: bool | None = None) -> MADDPGPolicy | ShieldedPolicy:
    """The deterministic actors of a checkpoint (a .pt file or a run folder) as a weldcell Policy.

    ``shield``: act through the clearance shield (weldcell.shield); None: as the run trained (TrainConfig.shield).
    On the CPU this sets torch to one thread for the process (see :func:`policy_from_payload`).
    """
    dev = resolve_device(device)
    return acting_policy(load_checkpoint(path, map_location=dev), dev, str(path), shield)
